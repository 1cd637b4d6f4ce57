"""Constrained NOILC on hardware terms: the nonlinear LuGre simulator with tight limits, slew limits,
large amplitudes, both architectures and a reference change.

The guarantee tested is the one stated in ``nnilc_opt.laws.constrained.GUARANTEE``: the first trial is
feedback alone and is not constrained; from the first update on, a requested command (``trial.v``, not
the saturated one) leaves the limits by more than ``TOL_V`` only on a trial the law marks
``limit-missed``, and a prediction error above the reserved margin is marked ``prediction-unreliable``.
"""

import numpy as np
import pytest

from nnilc_opt.laws import ConstrainedNormOptimalILC
from nnilc_opt.laws.constrained import GUARANTEE
from nnilc_opt.loop import LinearPlant, Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import rig_preset
from nnilc_opt.signals import Reference

TS = 1e-3
N = 1500
TOL_V = 0.02  # the law's limit_tol_V: three noise floors of the requested command

MARKS = {"limit-missed", "prediction-unreliable"}


def _rig(lim=None, arch="serial"):
    rig = rig_preset("voice-coil", friction="default", architecture=arch)
    return rig if lim is None else rig.with_(v_min=-lim, v_max=lim)


def _ref(f=0.5, amp=20.0, n=N):
    return Reference(frequency_hz=f, amplitude_mm=amp, duration_s=n * TS)


def _excess(rec, lo, hi):
    v = rec.trial.v
    return float(max(np.max(v - hi), np.max(lo - v), 0.0))


def _check_honest(c, lo, hi, first=0):
    """Every status tells the truth about the trial it belongs to."""
    for rec in c.records[first + 1:]:
        missed = _excess(rec, lo, hi) > TOL_V
        assert rec.info["limit_missed"] == missed, rec.j
        assert (rec.status == "limit-missed") == (missed and rec.status != "holding"), (rec.j, rec.status)
        pe, m = rec.info["prediction_error_V"], rec.info["reserved_margin_V"]
        if pe is not None and m is not None and pe > m + 1e-12:
            assert rec.info["prediction_unreliable"], rec.j
        if rec.status == "optimal":
            assert not rec.info["limit_missed"] and not rec.info["prediction_unreliable"]


def test_guarantee_is_stated_once_in_the_same_words():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    flat = " ".join(GUARANTEE.split())
    for text in (ConstrainedNormOptimalILC.__doc__, (root / "docs" / "theory.md").read_text(),
                 (root / "README.md").read_text()):
        assert flat in " ".join(text.replace("`", "").split())


@pytest.mark.parametrize("lim,arch", [(0.6, "serial"), (0.8, "serial"), (1.0, "serial"), (0.8, "parallel"),
                                      (1.0, "parallel")])
def test_tight_limits_hold_after_the_first_trial(lim, arch):
    rig = _rig(lim, arch)
    c = run_campaign(ConstrainedNormOptimalILC(), rig, SimulatedPlant(rig), Schedule.single(_ref(), 8))
    for rec in c.records[1:]:
        assert _excess(rec, -lim, lim) <= TOL_V, (rec.j, rec.trial.max_abs_command_V, rec.status)
        assert rec.trial.saturated_fraction == 0.0
    m = c.series("mse_mm2")
    assert max(m) <= 1.01 * m[0]  # no divergence: never worse than feedback alone
    assert not any(s.startswith("holding") for s in c.series("status"))
    _check_honest(c, -lim, lim)
    if lim >= 0.8:
        assert m[-1] < 0.5 * m[0]  # and it learns


def _constrained_long_run(lim, trials):
    rig = _rig(lim)
    c = run_campaign(ConstrainedNormOptimalILC(), rig, SimulatedPlant(rig), Schedule.single(_ref(), trials))
    lin = run_campaign(ConstrainedNormOptimalILC(), rig, LinearPlant(rig, N), Schedule.single(_ref(), trials))
    return c, lin


def test_0p8_V_converges_to_the_error_the_limits_allow():
    """+-0.8 V: within the limits after trial 2 and converging; the bound to compare with is the linear
    QP optimum (a linear plant has no friction, so it needs less command: a lower bound)."""
    c, lin = _constrained_long_run(0.8, 16)
    m, ml = c.series("mse_mm2"), lin.series("mse_mm2")
    assert all(_excess(r, -0.8, 0.8) <= TOL_V for r in c.records[1:])
    assert m[-1] < 0.005 * m[0]  # 6.2 -> < 0.03 mm² (measured 0.004 at trial 16)
    assert ml[-1] <= m[-1]
    assert all(s in ("optimal", "prediction-unreliable") for s in c.series("status"))


@pytest.mark.slow
def test_0p6_V_is_safe_but_learns_slowly():
    """+-0.6 V: the feedback-alone command already peaks 0.013 V below the limit, so the measured
    error model leaves room only for very small steps. Safe and honest, but slow: recorded as such."""
    c, lin = _constrained_long_run(0.6, 20)
    m = c.series("mse_mm2")
    assert all(_excess(r, -0.6, 0.6) <= TOL_V for r in c.records[1:])
    assert m[-1] < m[0]
    _check_honest(c, -0.6, 0.6)


def test_large_amplitude_where_1p5_V_binds():
    """70 mm at 1 Hz: feedback alone needs 1.18 V; the learned command would go beyond 1.5 V
    (1.57 V on main's trial 2). Requested command within +-1.5 V + tol on every trial after the first."""
    rig = _rig()
    c = run_campaign(ConstrainedNormOptimalILC(), rig, SimulatedPlant(rig), Schedule.single(_ref(1.0, 70.0), 8))
    assert all(_excess(r, -1.5, 1.5) <= TOL_V for r in c.records[1:])
    m = c.series("mse_mm2")
    # slower than unconstrained learning (steps shrink to what the 0.1 V of room allows): measured
    # 27.1 -> 2.46 mm² in 8 trials, every MSE below the one before
    assert m[-1] < 0.15 * m[0] and all(b < a for a, b in zip(m, m[1:]))
    _check_honest(c, -1.5, 1.5)


def test_reference_change_with_a_kept_signal_stays_within_limits():
    rig = _rig()
    sched = Schedule(((_ref(1.0, 70.0), 5), (_ref(1.2, 60.0), 5)))
    c = run_campaign(ConstrainedNormOptimalILC(), rig, SimulatedPlant(rig), sched, seed=3)
    assert all(_excess(r, -1.5, 1.5) <= TOL_V for r in c.records[1:])
    m = c.series("mse_mm2")
    assert m[-1] < 0.3 * m[5]
    _check_honest(c, -1.5, 1.5)


def test_slew_limit_within_limit_plus_margin():
    """A slew limit above the noise floor (0.008-0.009 V/sample measured): after the first trials the
    measured slew stays within the limit plus its margin (first sample against v_{-1} = 0)."""
    rig = _rig()
    s = 0.05
    law = ConstrainedNormOptimalILC(slew_V_per_sample=s)
    c = run_campaign(law, rig, SimulatedPlant(rig), Schedule.single(_ref(1.0, 20.0), 6))
    for prev, rec in zip(c.records[1:], c.records[2:]):
        slew = np.max(np.abs(np.diff(rec.trial.v, prepend=0.0)))
        allowed = s + (prev.info.get("slew_margin_V") or 0.0)
        assert slew <= allowed + TOL_V, (rec.j, slew, allowed, rec.status)
    assert all(_excess(r, -1.5, 1.5) <= TOL_V for r in c.records[1:])


def test_marked_trials_raise_the_margin_and_the_law_holds():
    """A plant whose command departs by up to 1 V from the prediction on every trial: each trial is marked,
    the ratio estimate (so the margin of a given step) rises, and after max_marked_trials the law holds."""

    class Kicking:
        def __init__(self, inner):
            self.inner, self.rig, self.n = inner, inner.rig, 0

        def run(self, r, u, seed):
            from nnilc_opt.signals import Trial

            tr = self.inner.run(r, u, seed)
            self.n += 1
            if self.n == 1:
                return tr
            v = tr.v + 1.0 * np.sin(np.arange(tr.v.size) * 0.01 + 0.1 * self.n)
            return Trial(tr.r, tr.y, tr.y_true, tr.u, v, np.clip(v, -1.5, 1.5), (v > 1.5) | (v < -1.5), tr.meta)

    rig = _rig()
    law = ConstrainedNormOptimalILC(max_marked_trials=2)
    c = run_campaign(law, rig, Kicking(SimulatedPlant(rig)), Schedule.single(_ref(), 6))
    st = c.series("status")
    assert st[1] in MARKS and st[2] == "holding" and all(s == "holding" for s in st[2:])
    rho = c.series("ratio_estimate")
    assert rho[1] > rho[0]
    held = c.records[2].u_next
    assert all(np.array_equal(r.u_next, held) for r in c.records[3:])


def test_settings_are_validated():
    from nnilc_opt.errors import ParameterError

    with pytest.raises(ParameterError, match="max_marked_trials"):
        ConstrainedNormOptimalILC(max_marked_trials=0)
    with pytest.raises(ParameterError, match="margin_memory"):
        ConstrainedNormOptimalILC(margin_memory=1.5)
    with pytest.raises(ParameterError, match="ratio_prior"):
        ConstrainedNormOptimalILC(ratio_prior=-0.1)
    with pytest.raises(ParameterError, match="limit_tol_V"):
        ConstrainedNormOptimalILC(limit_tol_V=float("nan"))


def test_workspace_state_is_plain_data():
    """Everything but the built objects is numbers, strings, bools, None, arrays or containers of them."""
    rig = _rig()
    law = ConstrainedNormOptimalILC()
    ws = law.prepare(rig, 400)

    def plain(x):
        if x is None or isinstance(x, (bool, int, float, str, np.ndarray, np.floating, np.integer)):
            return True
        if isinstance(x, (list, tuple)):
            return all(plain(y) for y in x)
        if isinstance(x, dict):
            return all(isinstance(k, str) and plain(y) for k, y in x.items())
        return False

    plant, r, u = SimulatedPlant(rig), _ref(n=400).samples(TS), np.zeros(400)
    for j in range(3):
        tr = plant.run(r, u, j)
        u = law.update(ws, u, tr.e, tr).u
    import dataclasses

    built = {"law", "model", "loop", "structure", "solver", "last_result"}  # rebuilt by prepare on restore
    names = [f.name for f in dataclasses.fields(ws) if f.name not in built]
    assert len(names) >= 20  # every per-trial field of the typed workspace
    for k in names:
        assert plain(getattr(ws, k)), k
    assert ws.v_pred is not None and ws.pred_errors


def test_pass_one_answer_is_reused_only_when_it_is_the_pass_two_minimizer(monkeypatch):
    """When the trust-radius QP (pass 2) only tightens rows that pass 1's minimizer already meets, the
    law takes pass 1's answer instead of solving again: the same learned signals (the minimizer is
    unique) as a run that always solves pass 2, on a reference whose margins do not bind."""
    rig = _rig()
    sched = Schedule.single(Reference(kind="smooth-sine", frequency_hz=0.5, amplitude_mm=10.0, duration_s=N * TS), 6)
    law = ConstrainedNormOptimalILC()
    reuse = run_campaign(law, rig, LinearPlant(rig, N), sched)
    used = [rec.info.get("pass1_reused", False) for rec in reuse.records]
    assert sum(used) >= 2, used
    monkeypatch.setattr(ConstrainedNormOptimalILC, "_pass1_solves", lambda self, *a: False)
    solved = run_campaign(law, rig, LinearPlant(rig, N), sched)
    assert not any(rec.info.get("pass1_reused", False) for rec in solved.records)
    for a, b in zip(reuse.records, solved.records):
        scale = 1.0 + float(np.max(np.abs(b.u_next)))
        assert float(np.max(np.abs(a.u_next - b.u_next))) <= 1e-6 * scale
        assert a.status == b.status


@pytest.mark.parametrize("law_name", ["constrained-noilc", "plant-inversion"])
def test_a_seed_the_limits_leave_no_room_for_starts_from_feedback_alone(law_name):
    """Under binding limits a seed projected into limits tightened by a large margin can be distorted far
    beyond what it was (measured when this rule came in, on four binding reference changes: seeded first
    trials up to 37x the zero start's MSE, constrained NOILC still up to 40x after 10 trials). Where the projection would change the predicted
    output more than the zero signal would, the reference starts from the zero signal: the seeded trial is
    then the zero start's, bit for bit, and says so."""
    from nnilc_opt.filters import QFilter
    from nnilc_opt.laws import PlantInversionILC
    from nnilc_opt.nn import NNSeeder

    rig = rig_preset("voice-coil", friction="default").with_(v_min=-0.8, v_max=0.8)
    sched = Schedule(((Reference(frequency_hz=0.8, amplitude_mm=30.0, duration_s=1.0), 2),
                      (Reference(frequency_hz=0.6, amplitude_mm=40.0, duration_s=1.0), 1)))

    def law():
        return (ConstrainedNormOptimalILC() if law_name == "constrained-noilc"
                else PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, rig.ts)))

    seeded = run_campaign(law(), rig, SimulatedPlant(rig), sched, seeder=NNSeeder(rig, None, "linear"))
    zero = run_campaign(law(), rig, SimulatedPlant(rig), sched, on_reference_change="zero")
    rec = seeded.records[2]
    how = rec.info.get("seed_status", rec.info.get("seed_projection"))
    assert rec.seeded and how in ("seed-fallback-zero", "fallback-zero")
    assert np.array_equal(rec.trial.v, zero.records[2].trial.v)
    assert rec.trial.mse_mm2 == zero.records[2].trial.mse_mm2


def test_a_seed_with_room_is_projected_not_dropped():
    """The rule only drops a projection that the limits distort beyond the zero signal: the linear part of
    a sine (a velocity step at t = 0, far beyond the limits there) is projected (nonzero, within the
    tightened limits) while the limits leave room; only when the margin leaves less room than feedback
    alone needs does the same kind of seed fall back to the zero signal."""
    from nnilc_opt.nn import LinearPart
    from nnilc_opt.projection import LimitProjector, farther_than_zero

    rig = rig_preset("voice-coil", friction="default")
    N = 1500
    P = LimitProjector(rig, N)
    L = P.loop
    lp = LinearPart(rig, N)
    for amplitude, margin, expected in ((10.0, 0.15, "projected"), (10.0, 1.3, "projected"),
                                        (60.0, 0.15, "projected"), (60.0, 1.35, "fallback-zero")):
        r = Reference(frequency_hz=1.0, amplitude_mm=amplitude, duration_s=1.5).samples(rig.ts)
        u_c = lp(r)
        base_v, base_y = L.T_vr @ r, L.T_yr @ r
        out, st, info = P.project(u_c, base_v, base_y, margin)
        assert info["violation_before"] > 0.2 and st == expected, (amplitude, margin, st)
        if expected == "projected":
            assert np.any(out != 0) and P.violation(out, base_v, base_y, margin) <= 1e-6
            assert not farther_than_zero(L, out, u_c)
        else:
            assert not np.any(out)
