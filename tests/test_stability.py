"""Stability check: verdicts agree with simulation, structured == dense, paper Eq. 14 / Eq. 20, bad configs."""

import json
import tracemalloc

import numpy as np
import pytest

from nnilc_opt.errors import ParameterError, SamplingTimeError, StabilityConfigError
from nnilc_opt.filters import QFilter
from nnilc_opt.laws import ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PDTypeILC, PlantInversionILC
from nnilc_opt.lifted import LiftedLoop
from nnilc_opt.loop import LinearPlant, Schedule, run_campaign
from nnilc_opt.plant import Actuator, Controller, Rig, rig_preset
from nnilc_opt.session import SessionGuard
from nnilc_opt.signals import Reference
from nnilc_opt.stability import (
    LearningFilter,
    UncertaintySet,
    check,
    check_operators,
    freqresp,
    gain_interval,
    lanczos_svd,
    law_update,
    noilc_solver,
    trial_map,
)

TS = 1e-3


@pytest.fixture(scope="module")
def rig():
    return rig_preset("voice-coil", friction="none")


def _bw(zero_phase=True):
    return QFilter.butterworth(4, 70.0, TS, zero_phase=zero_phase)


def _campaign(law, model, plant, N, trials, u0=None, scale=1.0):
    """A linear-plant campaign; ``scale`` shrinks reference and ``u0`` (the loop is linear: ratios are unchanged)
    so that a diverging loop stays inside the session's learned-signal bounds (sensor range) for the whole run."""
    u0 = None if u0 is None else scale * np.asarray(u0)
    ref = Reference(kind="smooth-sine", frequency_hz=5.0, amplitude_mm=scale, duration_s=N * TS, ramp_s=0.05)
    # the session's divergence guard would hold the learned signal: these tests watch the loop diverge on purpose
    camp = run_campaign(law, model, LinearPlant(plant, N), Schedule.single(ref, trials), u0=u0,
                        guard=SessionGuard(on_divergence="continue"))
    E = np.array([r.trial.e_true for r in camp.records])
    U = np.array([r.trial.u for r in camp.records])
    return E, U


def _rel(a, b):
    return abs(a - b) / abs(b)


# ----------------------------------------------------------------------------- verdicts vs simulation
N_SIM = 300


@pytest.fixture(scope="module")
def u0():
    # broadband initial learned signal: excites every frequency of the trial map
    return np.random.default_rng(0).standard_normal(N_SIM)


def test_monotonic_verdict_matches_simulation(rig, u0):
    """Plant inversion, Q = 1, true mass -30 %: ||T|| < 1 and the error contracts by <= ||T|| every trial."""
    law, plant = PlantInversionILC(beta=0.8, q=None), rig.with_(actuator=Actuator(M=0.7))
    rep = check(rig, law, N_SIM, plant=plant)
    assert rep.verdict == "monotonic" and rep.asymptotic and rep.monotonic
    assert rep.lifted.spectral_radius_method == "diagonal" and rep.lifted.reduced
    # lower-triangular Toeplitz head block: the error map equals the trial map
    assert rep.lifted.error_map_norm == pytest.approx(rep.lifted_norm, rel=1e-12)
    E, _ = _campaign(law, rig, plant, N_SIM, 25, u0)
    dn = np.linalg.norm(np.diff(E, axis=0), axis=1)  # e_{j+1} - e_j = T (e_j - e_{j-1}) exactly
    ratios = dn[1:15] / dn[:14]
    assert np.all(ratios <= rep.lifted_norm * (1 + 1e-9))
    assert dn[-1] / dn[0] < 1e-6


def test_transient_growth_verdict_matches_simulation(rig, u0):
    """Plant inversion, Q = 1, true mass -50 %: rho < 1 <= ||T||: the error grows for tens of trials, then decays."""
    law, plant = PlantInversionILC(beta=0.8, q=None), rig.with_(actuator=Actuator(M=0.5))
    rep = check(rig, law, N_SIM, plant=plant)
    assert rep.asymptotic and not rep.monotonic
    assert rep.verdict.startswith("asymptotic")
    # exact: rho = |1 - beta h_1/h1_hat| (diagonal of the triangular trial map), and the dense diagonal agrees
    h_true = LiftedLoop.from_rig(plant, N_SIM).G.h[1]
    h_model = LiftedLoop.from_rig(rig, N_SIM).G.h[1]
    assert rep.spectral_radius == pytest.approx(abs(1 - 0.8 * h_true / h_model), rel=1e-9)
    assert rep.lifted.crosscheck["spectral_radius_rel_diff"] < 1e-9
    assert not rep.frequency_condition and rep.frequency_sup > 1
    E, _ = _campaign(law, rig, plant, N_SIM, 250, u0, scale=1e-6)
    dn = np.linalg.norm(np.diff(E, axis=0), axis=1)
    assert np.max(dn[1:] / dn[:-1]) > 1.0  # not monotonic
    assert dn.max() / dn[0] > 10.0  # real transient growth
    assert dn[-1] / dn[0] < 1e-3  # ... but asymptotically convergent


def test_divergent_verdict_matches_simulation(rig, u0):
    """Plant inversion, beta = 1.9 against a gain +60 % plant: rho = |1 - 1.9 * 1.6| > 1: diverges."""
    law, plant = PlantInversionILC(beta=1.9, q=None), rig.with_(actuator=Actuator(gain=128.0))
    rep = check(rig, law, N_SIM, plant=plant)
    assert rep.verdict == "divergent" and not rep.asymptotic
    assert rep.spectral_radius == pytest.approx(abs(1 - 1.9 * 1.6), rel=1e-6)
    assert rep.harte is not None and not rep.harte.condition
    E, _ = _campaign(law, rig, plant, N_SIM, 30, u0, scale=1e-30)
    dn = np.linalg.norm(np.diff(E, axis=0), axis=1)
    assert dn[-1] / dn[0] > 1e6
    assert np.all(dn[-10:] / dn[-11:-1] > 1.0)


def test_zero_phase_q_monotonic_in_the_learned_signal(rig, u0):
    """Default Q (4th-order 70 Hz zero-phase Butterworth), mass -20 %: ||u_{j+1}-u_j|| contracts by <= ||T||."""
    law, plant = PlantInversionILC(beta=0.8, q=_bw()), rig.with_(actuator=Actuator(M=0.8))
    rep = check(rig, law, N_SIM, plant=plant)
    assert rep.monotonic and not rep.lifted.reduced  # zero-phase Q couples the tail: the full T is analysed
    _, U = _campaign(law, rig, plant, N_SIM, 12, u0)
    du = np.linalg.norm(np.diff(U, axis=0), axis=1)
    assert np.all(du[1:] / du[:-1] <= rep.lifted_norm * (1 + 1e-9))


def test_trial_map_is_exactly_what_runs(rig, u0):
    """The trial map built from the law's own operators reproduces the loop's trial-to-trial change."""
    law, plant = PlantInversionILC(beta=0.8, q=_bw()), rig.with_(actuator=Actuator(M=0.8))
    _, U = _campaign(law, rig, plant, N_SIM, 4, u0)
    T = trial_map(LiftedLoop.from_rig(plant, N_SIM).G, law_update(law, law.prepare(rig, N_SIM)))
    dU = np.diff(U, axis=0)
    for j in range(2):
        assert np.linalg.norm(T.matvec(dU[j]) - dU[j + 1]) <= 1e-10 * np.linalg.norm(dU[j + 1])


def test_noilc_monotone_and_rate_bound(rig, u0):
    law = NormOptimalILC(we=1.0, wdu=1e-4)
    rep = check(rig, law, N_SIM)
    no = rep.norm_optimal
    assert no.guaranteed_monotonic and rep.monotonic and 0 < no.rate_bound < 1
    assert rep.lifted.spectral_radius_method == "closed-form"
    E, _ = _campaign(law, rig, rig, N_SIM, 10, u0)
    en = np.linalg.norm(E[:, 1:], axis=1)
    assert np.all(en[1:] <= en[:-1] * (1 + 1e-12))


def test_constrained_noilc_reports_conditions(rig):
    rep = check(rig, ConstrainedNormOptimalILC(we=1.0, wdu=1e-4), 200)
    ref = check(rig, NormOptimalILC(we=1.0, wdu=1e-4), 200)
    assert rep.norm_optimal.constrained
    assert any("feasible" in c for c in rep.norm_optimal.conditions)
    assert rep.lifted_norm == pytest.approx(ref.lifted_norm, rel=1e-12)


# ----------------------------------------------------------------------------- structured == dense at N = 500
N_D = 500


def _dense_T(law, model, plant, N):
    ws = law.prepare(model, N)
    G = LiftedLoop.from_rig(plant, N).G
    eye = np.eye(N)
    cols = [law.update(ws, eye[:, i], -(G @ eye[:, i])).u for i in range(N)]  # the law's own update, homogeneous part
    return np.column_stack(cols), G


@pytest.mark.parametrize("case", ["pi-zero-phase", "pi-mass", "pd-causal-q", "gradient", "noilc", "eq20-diverging"])
def test_structured_equals_dense_N500(rig, case):
    plant = rig
    if case == "pi-zero-phase":
        law = PlantInversionILC(beta=0.8, q=_bw())
    elif case == "pi-mass":
        law, plant = PlantInversionILC(beta=0.8, q=None), rig.with_(actuator=Actuator(M=0.5))
    elif case == "pd-causal-q":
        law = PDTypeILC(kp=1.0, kd=0.5, q=_bw(zero_phase=False))
    elif case == "gradient":
        law = GradientILC()
    elif case == "noilc":
        law = NormOptimalILC(we=1.0, wdu=1e-3, wu=1e-4)
    else:
        law = PlantInversionILC(beta=0.1, q=QFilter.paper_eq20())
    rep = check(rig, law, N_D, plant=plant, dense_max_n=0)  # structured only
    Td, G = _dense_T(law, rig, plant, N_D)
    d = int(np.flatnonzero(np.abs(G.h) > 0)[0])
    if rep.lifted.reduced:
        Td = Td[: N_D - d, : N_D - d]
    norm_d = np.linalg.norm(Td, 2)
    assert _rel(rep.lifted_norm, norm_d) < 1e-6
    if rep.lifted.spectral_radius_method == "diagonal":
        assert np.max(np.abs(np.triu(Td, 1))) < 1e-9 * np.max(np.abs(Td))
        rho_d = np.max(np.abs(np.diag(Td)))
    else:
        rho_d = np.max(np.abs(np.linalg.eigvals(Td)))
    if rep.lifted.spectral_radius_method == "arnoldi":
        # an estimate for a non-normal, non-triangular map (top of a tight eigenvalue cluster): bracketed
        assert rho_d * (1 - 1e-3) <= rep.spectral_radius <= rep.lifted.spectral_radius_upper * (1 + 1e-12)
        assert not rep.lifted.spectral_radius_exact
    else:
        assert rep.lifted.spectral_radius_method in ("diagonal", "symmetric", "closed-form", "arpack")
        assert _rel(rep.spectral_radius, rho_d) < 1e-6


def test_lanczos_svd_and_freqresp_match_dense(rig):
    L = LiftedLoop.from_rig(rig, N_D)
    s, res, _ = lanczos_svd(L.G, k=3, tol=1e-12)
    sd = np.linalg.svd(L.G.dense(), compute_uv=False)[:3]
    assert np.max(np.abs(s - sd) / sd) < 1e-10
    f = np.linspace(0, 500, 37)
    sys = L.siso("y", "u")
    zs = np.exp(2j * np.pi * f * sys.dt)  # the definition C (zI - A)^-1 B + D, one solve per frequency
    ref = np.array([(sys.C @ np.linalg.solve(z * np.eye(sys.nx) - sys.A, sys.B) + sys.D)[0, 0] for z in zs])
    assert np.max(np.abs(freqresp(sys, f) - ref)) < 1e-12
    assert np.array_equal(sys.freqresp(f), freqresp(sys, f))  # one frequency response in the package


def test_noilc_banded_solver_matches_riccati(rig):
    law = NormOptimalILC(we=2.0, wdu=1e-3, wu=0.0)
    ws = law.prepare(rig, 400)
    e = np.random.default_rng(3).standard_normal(400)
    solve = noilc_solver(ws.loop.siso("y", "u"), 400, 2.0, 1e-3)
    got = solve(2.0 * ws.loop.G.rmatvec(e))
    ref = law.delta(ws, np.zeros(400), e)
    assert np.linalg.norm(got - ref) < 1e-9 * np.linalg.norm(ref)


# ----------------------------------------------------------------------------- paper Eq. 14, Eq. 6, Eq. 20
def test_paper_eq14_passes_but_loop_diverges(rig):
    """Eq. 20's Q (DC gain 1.15, zero-phase 1.3225) with beta = 0.1: Eq. 14 and Harte's Eq. 6 hold, the loop diverges."""
    law = PlantInversionILC(beta=0.1, q=QFilter.paper_eq20(TS))
    rep = check(rig, law, N_SIM)
    assert rep.paper_eq14  # sup|1 - LG| = 0.9 < sup|1/Q| ~ 1e3
    assert rep.frequency.eq14_lhs == pytest.approx(0.9, rel=1e-6) and rep.frequency.eq14_rhs > 100
    assert rep.harte.condition  # Q = 1 condition: |1/beta - 1| = 9 < 10
    assert not rep.frequency_condition
    # |T| = |Q|^2 |1 - LG| is flat at DC (|T(f)| = |T(0)| (1 - c f^2) + ...), so the arg-max is where the
    # last bits of the vectorized math put it: any f in the first grid cell whose |T| ties |T(0)| to rounding
    # (seen: 0 Hz with AVX-512, 3.9e-5 Hz with AVX2). What matters: the supremum's value (well conditioned,
    # 1e-9), that it is attained at DC (|T(0)| equals it to 1e-9), and that the reported frequency is at the
    # low end: inside the first cell of the check's grid, far below Q's 76 Hz cut-off.
    fr = rep.frequency
    assert fr.freqs_hz[0] == 0.0 and 0.0 <= rep.worst_frequency_hz <= fr.freqs_hz[1]
    assert rep.frequency_sup == pytest.approx(1.3225 * 0.9, rel=1e-9)
    assert abs(fr.T[0]) == pytest.approx(rep.frequency_sup, rel=1e-9)
    assert not rep.asymptotic and rep.spectral_radius > 1.15
    assert any("Eq. 14" in n for n in rep.notes)
    E, _ = _campaign(law, rig, rig, N_SIM, 40)
    en = np.linalg.norm(E, axis=1)
    assert en[-1] / en[0] > 100
    assert en[-1] / en[-2] == pytest.approx(rep.spectral_radius, rel=0.05)


def test_eq20_q_sanity_and_converged_error(rig):
    """Eq. 20 as printed: DC 1.15 (zero-phase 1.3225), -3 dB at 75.85 Hz; the converged error keeps ~44 % of e_0."""
    law = PlantInversionILC(beta=0.8, q=QFilter.paper_eq20(TS))
    N = 2000
    rep = check(rig, law, N, dense_max_n=0, reference_hz=0.5)
    q = rep.q
    assert q.stable and not q.dc_gain_ok
    assert rep.q_dc_gain == pytest.approx(1.15, rel=1e-9)
    assert q.effective_dc_gain == pytest.approx(1.3225, rel=1e-9)
    assert q.bandwidth_hz == pytest.approx(75.85, abs=0.01)
    expect = 0.3225 / (1 - 1.3225 * 0.2)  # |1 - Q|/|1 - Q(1 - beta)| at DC, exact model
    assert q.e_inf_gain_dc == pytest.approx(expect, rel=1e-9)
    assert any("Eq. 11" in n for n in q.notes)
    ref = Reference(kind="smooth-sine", frequency_hz=0.5, amplitude_mm=20.0, duration_s=N * TS, ramp_s=0.25)
    # the error first falls, then rises to its converged value: the session's divergence guard would hold trial 1
    camp = run_campaign(law, rig, LinearPlant(rig, N), Schedule.single(ref, 30), guard=SessionGuard(on_divergence="continue"))
    e0, einf = camp.records[0].trial.e_true, camp.records[-1].trial.e_true
    assert np.linalg.norm(einf) / np.linalg.norm(e0) == pytest.approx(q.e_inf_gain_ref, rel=0.02)
    # with a unit-DC-gain Q the same loop converges to (almost) zero error
    rep_bw = check(rig, PlantInversionILC(beta=0.8, q=_bw()), N, dense_max_n=0)
    assert rep_bw.q.dc_gain_ok and rep_bw.q.e_inf_gain_ref < 1e-6


def test_harte_beta_range_exact_model(rig):
    rep = check(rig, PlantInversionILC(beta=0.8, q=None), 200)
    assert rep.harte.condition
    lo, hi = rep.harte.beta_range
    assert lo == 0.0 and hi == pytest.approx(2.0, rel=1e-6)


def test_gain_interval_closed_form():
    # Delta = 1, |Q| = 1: 0 < beta < 2; |Q| = 0.5 everywhere: |1 - beta| < 2 -> (0, 3)
    assert gain_interval(np.ones(5), np.ones(5)) == pytest.approx((0.0, 2.0))
    assert gain_interval(np.ones(5), 0.5 * np.ones(5)) == pytest.approx((0.0, 3.0))
    # |Q| > 1 where L G = 0: no gain helps
    assert gain_interval(np.array([0.0, 1.0]), np.array([1.2, 1.0])) is None
    # negative real part at some frequency with |Q| = 1: empty
    assert gain_interval(np.array([1.0, -0.5 + 0.1j]), np.ones(2)) is None


# ----------------------------------------------------------------------------- robustness
def test_robust_worst_case_and_beta_max(rig):
    law = PlantInversionILC(beta=0.8, q=_bw())
    unc = UncertaintySet(M=0.3, C=0.0, Ks=0.0, gain=0.3, max_delay=1)
    rep = check(rig, law, 400, uncertainty=unc)
    rb = rep.robust
    assert rb.n_members == 3 * 3 * 2
    assert not rb.robust_frequency and not rb.robust_monotonic
    assert rb.worst_lifted_norm >= rep.lifted_norm
    assert rb.margin == pytest.approx(1 - rb.worst_lifted_norm)
    # the worst member, checked directly as the plant, gives the same lifted norm
    wp = rb.worst_parameters
    act = Actuator(M=wp["M"], C=wp["C"], Ks=wp["Ks"], gain=wp["gain"])
    if wp["delay"] == 0:
        direct = check(rig, law, 400, plant=rig.with_(actuator=act))
        assert direct.lifted_norm == pytest.approx(rb.worst_lifted_norm, rel=1e-4)
    # beta_max: the frequency condition holds over the set just below it and fails just above it
    bmax = rb.beta_max
    assert 0 < bmax < 0.8
    below = check(rig, PlantInversionILC(beta=0.98 * bmax, q=_bw()), 400, uncertainty=unc, lifted_top_k=1)
    above = check(rig, PlantInversionILC(beta=1.02 * bmax, q=_bw()), 400, uncertainty=unc, lifted_top_k=1)
    assert below.robust.robust_frequency and not above.robust.robust_frequency
    assert rb.beta_max_lifted_norm < 1.0


def test_montecarlo_set_is_deterministic(rig):
    unc = UncertaintySet(M=0.2, C=0.2, Ks=0.2, gain=0.2, max_delay=2, method="montecarlo", n=12, seed=5)
    m1 = [m.params for m in unc.members(rig)]
    m2 = [m.params for m in unc.members(rig)]
    m3 = [m.params for m in UncertaintySet(M=0.2, C=0.2, Ks=0.2, gain=0.2, max_delay=2, method="montecarlo", n=12,
                                           seed=6).members(rig)]
    assert m1 == m2 and m1 != m3 and len(m1) == 13  # 12 draws + the nominal plant
    law = PlantInversionILC(beta=0.5, q=_bw())
    r1 = check(rig, law, 200, uncertainty=unc).robust
    r2 = check(rig, law, 200, uncertainty=unc).robust
    assert r1.worst_lifted_norm == r2.worst_lifted_norm and r1.worst_parameters == r2.worst_parameters


def test_input_delay_can_destabilize_the_feedback_loop(rig):
    unc = UncertaintySet(M=0.0, C=0.0, Ks=0.0, gain=0.0, max_delay=12, delay_location="input")
    rep = check(rig, PlantInversionILC(beta=0.5, q=_bw()), 200, uncertainty=unc, lifted_top_k=1)
    assert rep.robust.unstable_members >= 1 and not rep.robust.robust_monotonic
    assert rep.robust.worst_lifted_norm == float("inf")


def _no_timings(d):
    if isinstance(d, dict):
        return {k: _no_timings(v) for k, v in d.items() if k != "timings" and not k.endswith("_s")}
    return [_no_timings(v) for v in d] if isinstance(d, list) else d


def test_ilcproblem_with_its_rig_gets_the_robust_and_noise_analyses(rig):
    """An ILCProblem built from a rig is checked as the rig is (uncertainty set, noise in the problem's
    architecture); one without a rig cannot define the set's members and is refused."""
    from nnilc_opt.systems import ILCProblem

    law = PlantInversionILC(beta=0.8, q=_bw())
    unc = UncertaintySet(M=0.2, C=0.0, Ks=0.0, gain=0.2)
    a = check(rig, law, 300, uncertainty=unc, lifted_top_k=1)
    b = check(ILCProblem.from_rig(rig), law, 300, uncertainty=unc, lifted_top_k=1)
    assert b.robust.n_members == 9 and b.noise is not None
    assert _no_timings(a.to_json_dict(include_members=True)) == _no_timings(b.to_json_dict(include_members=True))
    # the same problem with the learned signal at the plant input: the noise analysis follows its loop
    par = check(ILCProblem.from_rig(rig).with_architecture("parallel"), law, 300).noise
    ref = check(rig.with_(architecture="parallel"), law, 300).noise
    assert (par.command_std_V, par.error_floor_mse_mm2) == (ref.command_std_V, ref.error_floor_mse_mm2)
    bare = ILCProblem(ILCProblem.from_rig(rig).loop, sensor=rig.sensor)
    with pytest.raises(StabilityConfigError, match="uncertainty: .*plant="):
        check(bare, law, 300, uncertainty=unc)


def test_stability_package_modules_are_small():
    """One module per concept, none above ~600 lines (issue 14)."""
    from pathlib import Path

    import nnilc_opt.stability as pkg

    sizes = {p.name: len(p.read_text().splitlines()) for p in Path(pkg.__file__).parent.glob("*.py")}
    assert len(sizes) >= 8 and max(sizes.values()) <= 600, sizes


# ----------------------------------------------------------------------------- custom operators
def test_learning_filter_agrees_with_pd_law(rig):
    """Two call forms: a PD-type law and the same L as a LearningFilter give the same numbers."""
    N = 300
    q = _bw(zero_phase=False)
    law = PDTypeILC(kp=0.8, kd=0.3, q=q)
    d = LiftedLoop.from_rig(rig, N).relative_degree(1e-12)
    # kp + kd (1 - z^-1) = (kp + kd) - kd z^-1  ->  b = [kp + kd, -kd], a = [1, 0] in descending powers of z
    L = LearningFilter(b=(1.1, -0.3), a=(1.0, 0.0), ts=TS, lead=d)
    r1 = check(rig, law, N)
    r2 = check(rig, L, N, q=q)
    r3 = check_operators(LiftedLoop.from_rig(rig, N).siso("y", "u"), L, q, N)
    for r in (r2, r3):
        assert r.lifted_norm == pytest.approx(r1.lifted_norm, rel=1e-9)
        assert r.spectral_radius == pytest.approx(r1.spectral_radius, rel=1e-9)
        assert r.frequency_sup == pytest.approx(r1.frequency_sup, rel=1e-9)


# ----------------------------------------------------------------------------- bad configurations
def test_bad_configs(rig):
    L = LearningFilter(b=(1.0,), a=(1.0,), ts=TS, lead=1)
    with pytest.raises(StabilityConfigError, match="unstable Q-filter"):
        check(rig, L, 100, q=((1.0,), (1.0, -1.2)))
    with pytest.raises(StabilityConfigError, match="poles strictly inside"):
        QFilter((0.1,), (1.0, -1.05), TS)
    with pytest.raises(StabilityConfigError, match="proper"):
        LearningFilter(b=(1.0, 0.0, 0.0), a=(1.0, 0.5), ts=TS)
    with pytest.raises(StabilityConfigError, match="q: invalid"):
        check(rig, L, 100, q=((1.0, 2.0, 3.0), (1.0, 0.5)))
    with pytest.raises(StabilityConfigError, match="L.a"):
        LearningFilter(b=(1.0,), a=(1.0, -1.5), ts=TS)
    # sampling times
    slow = Rig(controller=Controller.pi(ts=2e-3), ts=2e-3, friction=rig.friction)
    with pytest.raises(SamplingTimeError, match="plant.ts"):
        check(rig, PlantInversionILC(beta=0.8, q=None), 100, plant=slow)
    with pytest.raises(SamplingTimeError, match="q.ts"):
        check(rig, PDTypeILC(kp=0.5, q=QFilter.butterworth(4, 70.0, 2e-3)), 100)
    with pytest.raises(SamplingTimeError, match="L.ts"):
        check(rig, LearningFilter(b=(1.0,), a=(1.0,), ts=2e-3), 100)
    # beta <= 0
    with pytest.raises(ParameterError, match="beta"):
        PlantInversionILC(beta=0.0)
    with pytest.raises(StabilityConfigError, match="gain"):
        LearningFilter(b=(1.0,), a=(1.0,), ts=TS, gain=-1.0)
    # other ill-posed inputs
    with pytest.raises(StabilityConfigError, match="law"):
        check(rig, object(), 100)
    with pytest.raises(StabilityConfigError, match="architecture"):
        check(rig, PlantInversionILC(), 100, plant=rig.with_(architecture="parallel"))
    with pytest.raises(StabilityConfigError, match="q: only"):
        check(rig, PlantInversionILC(), 100, q=((1.0,), (1.0,)))
    with pytest.raises(StabilityConfigError, match="uncertainty.M"):
        UncertaintySet(M=1.5)
    with pytest.raises(StabilityConfigError, match="unknown key"):
        UncertaintySet.from_mapping({"mass": 0.1})
    with pytest.raises(StabilityConfigError, match="N"):
        check(rig, PlantInversionILC(), 1)


# ----------------------------------------------------------------------------- report, JSON, plots, memory
def test_json_report_has_the_required_keys(rig):
    rep = check(rig, PlantInversionILC(beta=0.8, q=_bw()), 300, uncertainty=UncertaintySet(M=0.1, C=0.0, Ks=0.0, gain=0.1))
    d = rep.to_json_dict()
    for k in ("asymptotic", "spectral_radius", "monotonic", "lifted_norm", "frequency_condition", "frequency_sup",
              "worst_frequency_hz", "q_dc_gain", "beta_range", "robust", "paper_eq14", "harte"):
        assert k in d
    assert isinstance(d["asymptotic"], bool) and isinstance(d["monotonic"], bool)
    assert {"worst_lifted_norm", "worst_parameters"} <= set(d["robust"])
    json.dumps(d, allow_nan=False)


def test_plot_report_writes_figures(rig, tmp_path):
    from nnilc_opt.stability import plot_report

    rep = check(rig, PlantInversionILC(beta=0.8, q=QFilter.paper_eq20(TS)), 200,
                uncertainty=UncertaintySet(M=0.1, C=0.0, Ks=0.0, gain=0.1), lifted_top_k=1)
    paths = plot_report(rep, tmp_path / "plots")
    assert [p.name for p in paths] == ["stability_bode.png", "stability_nyquist.png", "stability_singular_values.png",
                                       "stability_robust.png"]
    assert all(p.stat().st_size > 1000 for p in paths)


def test_structured_check_at_N6000_is_matrix_free(rig):
    law = PlantInversionILC(beta=0.8, q=_bw())
    tracemalloc.start()
    rep = check(rig, law, 6000)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 80 * 2 ** 20  # a dense 6000 x 6000 trial map alone is 275 MiB
    assert rep.monotonic and rep.lifted_norm == pytest.approx(0.2, rel=1e-3)


# ----------------------------------------------------------------------------- certified verdicts, robust headline
def _lr(**kw):
    from nnilc_opt.stability import LiftedResult

    base = dict(n=100, reduced=False, relative_degree=1, spectral_radius=1.0074, spectral_radius_method="arnoldi",
                spectral_radius_exact=False, spectral_radius_upper=1.48, tail_spectral_radius=None, lifted_norm=1.48,
                lifted_norm_residual=1e-6, singular_values=(1.48,), error_map_norm=None, asymptotic=False,
                monotonic=False, error_monotonic=None)
    base.update(kw)
    return LiftedResult(**base)


def test_certified_verdict_rule():
    """A verdict only from a norm, an exact rho or a power bound; an Arnoldi estimate alone is 'undetermined'."""
    from nnilc_opt.stability import certified_verdict

    v, why = certified_verdict(_lr())  # ||T|| = 1.48, rho estimated 1.0074: the old check said "divergent"
    assert v == "undetermined" and "not certified" in why
    v, why = certified_verdict(_lr(crosscheck={"norm_T^2": 1.2, "norm_T^2_residual": 0.0, "norm_T^8": 0.2,
                                              "norm_T^8_residual": 1e-6}))
    assert v.startswith("asymptotic") and "||T^8||" in why  # 0.2^(1/8) = 0.818 < 1: certified
    assert certified_verdict(_lr(spectral_radius=1.2, spectral_radius_method="diagonal",
                                 spectral_radius_exact=True))[0] == "divergent"
    assert certified_verdict(_lr(lifted_norm=0.9, lifted_norm_residual=0.01))[0] == "monotonic"
    assert certified_verdict(_lr(lifted_norm=0.995, lifted_norm_residual=0.01))[0] == "undetermined"
    # an ill-conditioned dense eigenvalue (exact flag false) is not a certificate either
    assert certified_verdict(_lr(spectral_radius=0.5, spectral_radius_method="dense"))[0] == "undetermined"


def test_estimated_rho_never_gives_a_verdict_the_dense_truth_contradicts(rig):
    """PD-type with a zero-phase Q (non-triangular, non-normal T): structured only at N = 400 vs the dense matrix."""
    law = PDTypeILC(kp=0.5, q=_bw())
    rep = check(rig, law, 400, dense_max_n=0, noise=None)
    Td, _ = _dense_T(law, rig, rig, 400)
    rho_d = np.max(np.abs(np.linalg.eigvals(Td)))
    assert rep.lifted.spectral_radius_method in ("arnoldi", "arpack") and not rep.lifted.spectral_radius_exact
    assert not rep.monotonic
    v = rep.nominal_verdict
    assert v in ("undetermined", "asymptotic (transient growth possible)")  # never "divergent" from an estimate
    if v.startswith("asymptotic"):
        assert rho_d < 1


def test_robust_verdict_is_the_top_level_one(rig):
    """The paper's loop (70 Hz Q, beta = 0.8) is monotonic on its model but not over +-20 %: the verdict says so."""
    law = PlantInversionILC(beta=0.8, q=_bw())
    unc = UncertaintySet(M=0.2, C=0.2, Ks=0.2, gain=0.2, max_delay=1)
    rep = check(rig, law, 1000, uncertainty=unc, noise=None)
    assert rep.nominal_verdict == "monotonic"
    assert rep.verdict == rep.robust.verdict != "monotonic" and not rep.go
    assert rep.robust.worst_lifted_norm > 1.0 and rep.robust.beta_max < 0.8
    d = rep.to_json_dict()
    assert d["verdict"] == rep.robust.verdict and d["nominal_verdict"] == "monotonic" and d["go"] is False
    assert d["verdict_scope"].startswith("robust") and d["robust"]["q_cutoff_max_hz"] == rep.robust.q_cutoff_max_hz
    # the safe cut-off: robust below it, not above it (same family: 4th-order zero-phase Butterworth)
    fq = rep.robust.q_cutoff_max_hz
    assert 5.0 < fq < 70.0 and rep.robust.q_cutoff_hz == 70.0
    below = check(rig, PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 0.97 * fq, TS)), 1000, uncertainty=unc,
                  lifted_top_k=1, noise=None)
    above = check(rig, PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 1.05 * fq, TS)), 1000, uncertainty=unc,
                  lifted_top_k=1, noise=None)
    assert below.robust.robust_frequency and not above.robust.robust_frequency
    assert below.robust.verdict == "monotonic" and below.go
    # the safe beta: robust below beta_max
    safe = check(rig, PlantInversionILC(beta=0.97 * rep.robust.beta_max, q=_bw()), 1000, uncertainty=unc,
                 lifted_top_k=1, noise=None)
    assert safe.verdict == "monotonic"


@pytest.mark.slow
def test_default_laws_do_not_diverge_on_the_shipped_rigs():
    """Default settings of every law, nominal model = plant, both architectures, both rigs: never 'divergent'."""
    from nnilc_opt.laws import ConstrainedNormOptimalILC as CN

    for name in ("voice-coil", "emps"):
        for arch in ("serial", "parallel"):
            r = rig_preset(name, architecture=arch)
            for L in (PlantInversionILC, NormOptimalILC, CN, PDTypeILC, GradientILC):
                if L is PDTypeILC and arch == "parallel":
                    with pytest.raises(ParameterError, match="no default in the parallel"):
                        L().prepare(r, 600)  # refused with the reason: kp is in V/mm there
                    continue
                rep = check(r, L(), 600, noise=None)
                assert rep.nominal_verdict != "divergent", (name, arch, L.__name__)
            assert check(r, PlantInversionILC(), 600).go  # the default plant inversion is a go, noise included
