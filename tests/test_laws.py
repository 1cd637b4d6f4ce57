"""ILC laws: convergence properties on linear plants, agreement of implementations, safety fallbacks."""

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from nnilc_opt.errors import ParameterError, SamplingTimeError
from nnilc_opt.filters import QFilter
from nnilc_opt.laws import (ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PDTypeILC, PlantInversionILC)
from nnilc_opt.laws.base import Update
from nnilc_opt.loop import LinearPlant, Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import Actuator, Controller, Rig, Sensor, rig_preset
from nnilc_opt.signals import Reference, Trial
from tests.limits import requested_violations

TS = 1e-3


def linear_rig(M=1.0, C=60.0, Ks=200.0, gain=80.0, kp=0.12, ki=0.5e-3, arch="serial"):
    # tests of the algebra on a linear plant that never saturates: an ideal sensor without a range of its
    # own (stroke 1e5 mm) and an amplifier of +-100 V, so that the session's physical bounds on the learned
    # signal (serial |u| <= stroke, parallel |u| <= v_max - v_min) never shorten an exact step
    return Rig(actuator=Actuator(M, C, Ks, gain), friction=rig_preset(friction="none").friction,
               controller=Controller.pi(kp, ki), sensor=Sensor(0.0, 0, stroke_mm=1e5), architecture=arch,
               v_min=-100.0, v_max=100.0)


rigs = st.builds(
    linear_rig,
    M=st.floats(0.5, 3.0), C=st.floats(20.0, 120.0), Ks=st.floats(0.0, 500.0), gain=st.floats(40.0, 120.0),
    kp=st.floats(0.05, 0.15), ki=st.floats(1e-4, 1e-3), arch=st.sampled_from(["serial", "parallel"]),
)
HYP = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _disturbed_plant(rig, N, seed=0):
    """A linear plant with a repeating, friction-like output disturbance."""
    t = np.arange(N) * TS
    d = 0.5 * np.tanh(20 * np.cos(2 * np.pi * 1.0 * t)) * np.minimum(t / 0.1, 1.0)
    return LinearPlant(rig, N, d=d)


@HYP
@given(rig=rigs)
@example(rig=linear_rig(M=3.0, C=20.0, Ks=0.0, gain=40.0, kp=0.0625, ki=0.000864510953862113))  # needs u = 409 mm
@example(rig=linear_rig(M=3.0, C=20.0, Ks=0.0, gain=40.0, kp=0.125, ki=0.001, arch="parallel"))  # needs u = 4.3 V
def test_plant_inversion_exact_model_converges_in_one_trial(rig):
    N = 800
    sched = Schedule.single(Reference(frequency_hz=1.0, amplitude_mm=5.0, duration_s=N * TS), 2)
    c = run_campaign(PlantInversionILC(beta=1.0, q=None), rig, _disturbed_plant(rig, N), sched)
    e0, e1 = c.records[0].trial.e, c.records[1].trial.e
    # relative degree 1: sample 0 is not reachable by u (r[0] = 0, d[0] = 0 here)
    assert np.linalg.norm(e1) <= 1e-8 * np.linalg.norm(e0)


@HYP
@given(rig=rigs)
def test_noilc_error_norm_never_increases(rig):
    N = 600
    sched = Schedule.single(Reference(frequency_hz=1.5, amplitude_mm=5.0, duration_s=N * TS), 6)
    c = run_campaign(NormOptimalILC(we=1.0, wdu=1e-3), rig, _disturbed_plant(rig, N), sched)
    norms = [np.linalg.norm(r.trial.e) for r in c.records]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(norms, norms[1:]))
    assert norms[-1] < 0.5 * norms[0]


@pytest.mark.parametrize("arch", ["serial", "parallel"])
def test_riccati_and_lifted_noilc_agree(arch):
    rig = linear_rig(arch=arch)
    N = 400
    rng = np.random.default_rng(0)
    e = rng.standard_normal(N)
    u = rng.standard_normal(N) * 0.1
    for wu in (0.0, 1e-3):
        a = NormOptimalILC(we=1.0, wdu=1e-4, wu=wu, method="riccati")
        b = NormOptimalILC(we=1.0, wdu=1e-4, wu=wu, method="lifted")
        ua = a.update(a.prepare(rig, N), u, e).u
        ub = b.update(b.prepare(rig, N), u, e).u
        assert np.linalg.norm(ua - ub) <= 1e-8 * np.linalg.norm(ub)


def _v_within(c, lo, hi, tol):
    return all(r.trial.v.max() <= hi + tol and r.trial.v.min() >= lo - tol for r in c.records)


@HYP
@given(rig=rigs)
def test_constrained_noilc_respects_limits_and_weighted_error_never_increases(rig):
    N = 600
    amp = 8.0
    sched = Schedule.single(Reference(frequency_hz=1.5, amplitude_mm=amp, duration_s=N * TS), 6)
    plant = _disturbed_plant(rig, N)
    # limits chosen so that the unconstrained optimum would violate them
    free = run_campaign(NormOptimalILC(we=1.0, wdu=1e-4), rig, plant, sched)
    vmax_free = max(r.trial.max_abs_command_V for r in free.records[1:])
    v0 = free.records[0].trial.max_abs_command_V
    lim = max(v0 * 1.05, 0.85 * vmax_free)
    law = ConstrainedNormOptimalILC(we=1.0, wdu=1e-4, v_min=-lim, v_max=lim, margin_min_V=0.0, margin_V=0.0)
    c = run_campaign(law, rig, plant, sched)
    assert all(r.status == "optimal" for r in c.records)
    assert _v_within(c, -lim, lim, 1e-6)
    J = [np.sum(r.trial.e ** 2) for r in c.records]
    assert all(b <= a * (1 + 1e-7) + 1e-12 for a, b in zip(J, J[1:]))


def test_pd_and_gradient_baselines_converge_on_linear_plant():
    rig = linear_rig()
    N = 1000
    sched = Schedule.single(Reference(frequency_hz=1.0, amplitude_mm=5.0, duration_s=N * TS), 15)
    for law in (PDTypeILC(kp=0.5, q=QFilter.butterworth(2, 5.0, TS)), GradientILC(gamma=1.0)):
        c = run_campaign(law, rig, _disturbed_plant(rig, N), sched)
        m = c.series("mse_mm2")
        assert m[-1] < 0.2 * m[0], law.name


def test_stable_inverse_handles_nonminimum_phase_model():
    """A non-minimum-phase model (zero outside the unit circle) is inverted anticausally and stays bounded."""
    from nnilc_opt.laws import stable_inverse
    from nnilc_opt.plant import DiscreteSS

    # G(z) = (z - 1.5)(z + 0.5) / ((z - 0.5)(z - 0.8) z): relative degree 1, one zero outside
    import scipy.signal as sig

    num = np.polymul([1, -1.5], [1, 0.5])
    den = np.polymul(np.polymul([1, -0.5], [1, -0.8]), [1, 0])
    A, B, C, D = sig.tf2ss(num, den)
    sys = DiscreteSS(A, B, C, D, TS)
    inv = stable_inverse(sys)
    N = 400
    y = np.sin(np.linspace(0, 6 * np.pi, N)) * np.hanning(N)
    u = inv.apply(y)
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) < 100
    y_back = sys.simulate(u)[:, 0]
    # exact away from both ends: the anticausal part needs future samples (end) and its
    # pre-actuation before k = 0 is missing (a start transient, here decaying as 0.8^k)
    assert np.max(np.abs(y_back[150:300] - y[150:300])) < 1e-9
    assert np.max(np.abs(y_back[1:300] - y[1:300])) < 1e-3 * np.max(np.abs(y))


def test_law_settings_are_validated():
    with pytest.raises(ParameterError, match="beta"):
        PlantInversionILC(beta=0.0)
    with pytest.raises(ParameterError, match="beta"):
        PlantInversionILC(beta=2.5)
    with pytest.raises(ParameterError, match="wdu"):
        NormOptimalILC(wdu=0.0, wu=0.0)
    with pytest.raises(ParameterError, match="we"):
        ConstrainedNormOptimalILC(we=-1.0)
    with pytest.raises(SamplingTimeError, match="q.ts"):
        PlantInversionILC(q=QFilter.butterworth(4, 70.0, 2e-3)).prepare(rig_preset(), 100)
    with pytest.raises(SamplingTimeError, match="PDTypeILC.q.ts"):
        PDTypeILC(q=QFilter.butterworth(2, 5.0, 2e-3)).prepare(rig_preset(), 100)
    with pytest.raises(ParameterError, match="'lifted' builds an N×N matrix"):
        NormOptimalILC(method="lifted").prepare(rig_preset(), 6000)


# ----------------------------------------------------------------------------- safety


class _CorruptingPlant:
    """Wraps a plant and injects NaN into the measured output of one trial."""

    def __init__(self, inner, bad_trial):
        self.inner, self.rig, self.bad, self.j = inner, inner.rig, bad_trial, 0

    def run(self, r, u, seed):
        tr = self.inner.run(r, u, seed)
        j, self.j = self.j, self.j + 1
        if j == self.bad:
            y = tr.y.copy()
            y[1234 % y.size] = np.nan
            tr = Trial(tr.r, y, tr.y_true, tr.u, tr.v, tr.v_applied, tr.saturated, tr.meta)
        return tr


def _short_task(trials=4, N=1500):
    return Schedule.single(Reference(frequency_hz=1.0, amplitude_mm=20.0, duration_s=N * TS), trials)


def test_nan_measurement_is_rejected_and_last_safe_signal_kept():
    rig = rig_preset()
    law = ConstrainedNormOptimalILC()
    c = run_campaign(law, rig, _CorruptingPlant(SimulatedPlant(rig), bad_trial=1), _short_task())
    assert c.records[1].status.startswith("rejected-nonfinite-measurement")
    assert np.array_equal(c.records[1].u_next, c.records[1].trial.u)
    # the request (not the applied command, which the simulator clips itself) within the limits after the
    # first trial; the NaN trial's signal is kept, so its successor's request is the same plan's
    assert requested_violations(c, -1.5, 1.5, law.limit_tol_V) == []
    for rec in c.records:
        assert np.all(np.isfinite(rec.u_next))
    assert c.records[2].status == "optimal"


class _Amplified:
    """A deliberately broken law: a correct law's update, amplified (a mutant the checks must catch)."""

    def __init__(self, inner, gain):
        self.inner, self.gain = inner, gain
        self.name = f"broken-{inner.name}"

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def update(self, ws, u, e, trial=None):
        upd = self.inner.update(ws, u, e, trial)
        return Update(self.gain * upd.u, upd.status, upd.info)


def test_requested_command_check_catches_a_broken_law():
    # the same campaign as above with the constrained law's signal tripled: the requested command leaves the
    # limits (the applied command does not: the simulator clips it, which is why the tests check the request)
    rig = rig_preset()
    good = ConstrainedNormOptimalILC()
    task = Schedule.single(Reference(frequency_hz=1.0, amplitude_mm=60.0, duration_s=1500 * TS), 3)
    c_good = run_campaign(good, rig, SimulatedPlant(rig), task)
    c_bad = run_campaign(_Amplified(good, 3.0), rig, SimulatedPlant(rig), task)
    assert requested_violations(c_good, -1.5, 1.5, good.limit_tol_V) == []
    bad = requested_violations(c_bad, -1.5, 1.5, good.limit_tol_V)
    assert bad and all(excess > 0.1 for _, excess in bad)
    assert all(np.max(np.abs(rec.trial.v_applied)) <= 1.5 for rec in c_bad.records)  # clipped: no evidence


def test_forced_solver_failure_keeps_last_safe_signal(monkeypatch):
    from nnilc_opt import qp

    rig = rig_preset()
    law = ConstrainedNormOptimalILC()
    calls = {"n": 0}
    real_make = qp.make_solver

    def make(structure, backend, **kw):
        s = real_make(structure, backend, **kw)
        real_solve = s.solve

        def solve(data, warm_start=None):
            calls["n"] += 1
            res = real_solve(data, warm_start)
            if calls["n"] == 3:  # the first solve of the second update (constrained NOILC solves twice per update)
                return qp.QPResult(w=np.full_like(res.w, np.nan), x=res.x, status="failed", objective=np.nan,
                                   max_violation=np.inf, iterations=0, setup_time_s=0.0, solve_time_s=0.0,
                                   backend="forced-failure")
            return res

        s.solve = solve
        return s

    monkeypatch.setattr(qp, "make_solver", make)
    c = run_campaign(law, rig, SimulatedPlant(rig), _short_task())
    assert c.records[1].status == "fallback-failed"
    assert np.array_equal(c.records[1].u_next, c.records[1].trial.u)
    assert c.records[2].status == "optimal"
    assert all(np.max(np.abs(r.trial.v)) <= 1.5 for r in c.records)


def test_infeasible_constraint_set_falls_back():
    rig = rig_preset()
    # the PI alone already needs about 0.6 V; a +-0.1 V window minus its margin is empty
    law = ConstrainedNormOptimalILC(v_min=-0.1, v_max=0.1, margin_V=0.1)
    c = run_campaign(law, rig, SimulatedPlant(rig), _short_task(trials=2))
    assert c.records[0].status == "fallback-infeasible"
    assert np.array_equal(c.records[0].u_next, np.zeros_like(c.records[0].u_next))
    # u bounds that cannot be met together with the command limits: the solver reports infeasibility
    law2 = ConstrainedNormOptimalILC(v_min=-0.3, v_max=0.3, u_min=-1e-3, u_max=1e-3, margin_V=0.0, margin_min_V=0.0)
    c2 = run_campaign(law2, rig, SimulatedPlant(rig), _short_task(trials=2))
    assert c2.records[0].status.startswith("fallback-")
    assert np.all(c2.records[0].u_next == 0)


def test_nonfinite_law_output_is_rejected():
    class Broken:
        name = "broken"

        def prepare(self, model, N):
            return None

        def update(self, ws, u, e, trial=None):
            from nnilc_opt.laws import Update

            return Update(np.full_like(u, np.nan))

    rig = rig_preset()
    c = run_campaign(Broken(), rig, SimulatedPlant(rig), _short_task(trials=2))
    assert c.records[0].status == "rejected-nonfinite"
    assert np.all(c.records[1].trial.u == 0)
