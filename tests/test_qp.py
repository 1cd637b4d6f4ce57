"""Tests of nnilc_opt.qp: validation, simulation identities, backend agreement, warm = cold,
KKT certification, infeasibility, and a property test banded == piqp."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as hst

from nnilc_opt.errors import ConfigError, SignalError
from nnilc_opt.qp import (
    BACKENDS,
    DEFAULT_BACKEND,
    QPData,
    QPResult,
    QPStructure,
    check_solution,
    condensed_cvxpy_solve,
    constraint_values,
    kkt_residuals,
    make_solver,
    objective,
    simulate_states,
    verify_kkt,
)
from nnilc_opt.qp.examples import random_data, random_structure, realistic_data, realistic_structure

N_REAL = 400


@pytest.fixture(scope="module")
def real():
    st = realistic_structure(N_REAL)
    data = realistic_data(N_REAL, amplitude=17.0, Ww=1e-3)
    return st, data


@pytest.fixture(scope="module")
def real_ref(real):
    st, data = real
    return make_solver(st, "banded").solve(data)


@pytest.fixture(scope="module")
def rand():
    st = random_structure(7, 300, n=4, p=2, c=2)
    return st, random_data(st, 8)


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


# ---------------------------------------------------------------- validation


def test_structure_validation_names_field():
    A, B, Cz, Dz, Cc, Dc = np.eye(2) * 0.5, np.ones(2), np.ones((1, 2)), np.zeros(1), np.ones((1, 2)), np.ones(1)
    QPStructure(A, B, Cz, Dz, Cc, Dc, 10)  # fine
    with pytest.raises(ConfigError, match="A must be a square"):
        QPStructure(np.ones((2, 3)), B, Cz, Dz, Cc, Dc, 10)
    with pytest.raises(ConfigError, match=r"B must have shape \(2,\)"):
        QPStructure(A, np.ones(3), Cz, Dz, Cc, Dc, 10)
    with pytest.raises(ConfigError, match=r"Cz must have shape \(p, 2\)"):
        QPStructure(A, B, np.ones((1, 3)), Dz, Cc, Dc, 10)
    with pytest.raises(ConfigError, match=r"Dc must have shape \(1,\)"):
        QPStructure(A, B, Cz, Dz, Cc, np.ones(2), 10)
    with pytest.raises(ConfigError, match="N must be an integer >= 2"):
        QPStructure(A, B, Cz, Dz, Cc, Dc, 1)
    with pytest.raises(ConfigError, match="A must be finite"):
        QPStructure(np.array([[np.nan, 0], [0, 0.5]]), B, Cz, Dz, Cc, Dc, 10)
    with pytest.raises(ConfigError, match=r"x0 must have shape \(2,\)"):
        QPStructure(A, B, Cz, Dz, Cc, Dc, 10, x0=np.zeros(3))


def test_data_validation_names_field():
    N = 5
    ok = dict(zref=np.zeros((N, 1)), Wz=1.0, Ww=1e-3, cw=0.0, lo=-np.ones((N, 1)), hi=np.ones((N, 1)))
    d = QPData(**ok)
    assert d.Wz.shape == (N, 1) and d.Ww.shape == (N,)
    with pytest.raises(SignalError, match="zref must be finite"):
        QPData(**{**ok, "zref": np.r_[np.zeros(N - 1), np.nan]})
    with pytest.raises(SignalError, match="Wz must be >= 0"):
        QPData(**{**ok, "Wz": -1.0})
    with pytest.raises(SignalError, match="Ww must be > 0"):
        QPData(**{**ok, "Ww": 0.0})
    with pytest.raises(SignalError, match=r"lo must be <= hi; lo\[2, 0\]"):
        lo = -np.ones((N, 1))
        lo[2] = 2.0
        QPData(**{**ok, "lo": lo})
    with pytest.raises(SignalError, match=r"hi must have shape \(5, c\)"):
        QPData(**{**ok, "hi": np.ones((N + 1, 1))})
    with pytest.raises(SignalError, match="lo and hi must have the same shape"):
        QPData(**{**ok, "hi": np.ones((N, 2))})
    with pytest.raises(SignalError, match="hi must not be -inf"):
        QPData(**{**ok, "lo": -np.inf * np.ones((N, 1)), "hi": -np.inf * np.ones((N, 1))})
    # infinite bounds are allowed
    QPData(**{**ok, "lo": -np.inf * np.ones((N, 1)), "hi": np.inf * np.ones((N, 1))})


def test_solver_rejects_mismatched_data_and_options(real):
    st, data = real
    solver = make_solver(st, "banded")
    bad = QPData(np.zeros((N_REAL, 2)), 1.0, 1e-3, 0.0, data.lo, data.hi)
    with pytest.raises(SignalError, match="zref has p = 2 columns"):
        solver.solve(bad)
    short = realistic_data(N_REAL - 1)
    with pytest.raises(SignalError, match="zref has N = 399 samples"):
        solver.solve(short)
    with pytest.raises(ConfigError, match="unknown option"):
        make_solver(st, "osqp", eps=1e-3)
    with pytest.raises(ConfigError, match="backend must be one of"):
        make_solver(st, "gurobi")
    assert DEFAULT_BACKEND in BACKENDS


# ---------------------------------------------------------------- identities


def test_realistic_example_is_the_voice_coil_loop():
    """The example built from rig_preset's closed loop is the voice-coil problem its docstring states:
    80/(s^2 + 60 s + 200) V -> m (x 1000 mm), ZOH by scipy's cont2discrete (not the package's), PI
    0.12 + 0.5e-3/(z - 1) on the error w - y; y and v by a plain recursion, against the QP's rows."""
    from scipy.signal import cont2discrete, tf2ss

    N = 300
    st = realistic_structure(N)
    Ad, Bd, Cd, _, _ = cont2discrete(tf2ss([80.0 * 1000.0], [1.0, 60.0, 200.0]), 1e-3, method="zoh")
    kp, ki = 0.12, 0.5e-3
    w = np.random.default_rng(5).standard_normal(N)
    xp, xc = np.zeros((2, 1)), 0.0
    y, v = np.empty(N), np.empty(N)
    for k in range(N):
        y[k] = (Cd @ xp).item()
        e = w[k] - y[k]
        v[k] = kp * e + ki * xc
        xp = Ad @ xp + Bd * v[k]
        xc += e
    x = simulate_states(st, w)
    z = x[:N] @ st.Cz.T + w[:, None] * st.Dz[None, :]
    np.testing.assert_allclose(z[:, 0], y, rtol=0, atol=1e-9 * np.max(np.abs(y)))
    np.testing.assert_allclose(constraint_values(st, x, w)[:, 0], v, rtol=0, atol=1e-9 * np.max(np.abs(v)))
    assert np.max(np.abs(y)) > 1e-3  # the comparison is not of two zero signals


def test_simulation_matches_plain_recursion(rand):
    st, _ = rand
    w = np.random.default_rng(0).standard_normal(st.N)
    x = np.empty((st.N + 1, st.n))
    x[0] = st.x0
    for k in range(st.N):
        x[k + 1] = st.A @ x[k] + st.B * w[k]
    np.testing.assert_allclose(simulate_states(st, w), x, rtol=1e-12, atol=1e-12 * np.max(np.abs(x)))


def test_check_solution_measures_violation(real):
    st, data = real
    w = np.zeros(st.N)
    g = constraint_values(st, simulate_states(st, w), w)
    expected = max(0.0, float(np.max(np.maximum(g - data.hi, data.lo - g))))
    assert check_solution(st, data, w) == pytest.approx(expected, abs=1e-15)
    w_big = np.full(st.N, 100.0)
    v = check_solution(st, data, w_big)
    assert v > 1.0
    assert check_solution(st, data, w_big, tol=2 * v) == 0.0


# ---------------------------------------------------------------- backends agree


def test_realistic_problem_has_active_constraints(real, real_ref):
    assert real_ref.status == "optimal" and real_ref.backend == "banded"
    frac = float(np.mean(real_ref.multipliers != 0))
    assert 0.2 <= frac <= 0.5
    assert real_ref.max_violation <= 1e-9
    assert real_ref.kkt_residual <= 1e-9


@pytest.mark.parametrize("backend", ["casadi-piqp", "cvxpy", "casadi-hpipm", "osqp-tight"])
def test_backends_agree_realistic(real, real_ref, backend):
    st, data = real
    if backend == "osqp-tight":
        solver = make_solver(st, "osqp", eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True)
    else:
        solver = make_solver(st, backend)
    res = solver.solve(data)
    assert res.status == "optimal", res.message
    assert _rel(res.w, real_ref.w) <= 1e-4
    assert abs(res.objective - real_ref.objective) <= 1e-4 * abs(real_ref.objective)
    if backend in ("casadi-piqp", "cvxpy", "casadi-hpipm"):
        assert res.max_violation <= 1e-6


def test_backends_agree_random(rand):
    st, data = rand
    ref = make_solver(st, "banded").solve(data)
    assert ref.status == "optimal" and ref.backend == "banded", ref.message
    assert np.any(ref.multipliers != 0)
    for be in ("casadi-piqp", "cvxpy"):
        res = make_solver(st, be).solve(data)
        assert res.status == "optimal"
        assert _rel(res.w, ref.w) <= 1e-4
        assert res.max_violation <= 1e-6
        assert abs(res.objective - ref.objective) <= 1e-6 * abs(ref.objective)


def test_osqp_default_tolerance_is_loose(real, real_ref):
    """OSQP at its default eps = 1e-3 gives a visibly different answer; report, don't hide."""
    st, data = real
    res = make_solver(st, "osqp").solve(data)
    assert res.status == "optimal"
    assert res.max_violation > 1e-6  # loose: about 1e-3 V here
    assert _rel(res.w, real_ref.w) > 1e-4


def test_condensed_baseline_agrees(real, real_ref):
    st, data = real
    res = condensed_cvxpy_solve(st, data)
    assert res.status == "optimal"
    assert abs(res.objective - real_ref.objective) <= 1e-5 * abs(real_ref.objective)


def test_objective_is_recomputed(real, real_ref):
    st, data = real
    assert real_ref.objective == pytest.approx(objective(st, data, real_ref.w), rel=1e-14)
    np.testing.assert_array_equal(real_ref.x, simulate_states(st, real_ref.w))


# ---------------------------------------------------------------- warm start


def test_banded_warm_equals_cold(real, real_ref):
    st, _ = real
    solver = make_solver(st, "banded")
    nxt = realistic_data(N_REAL, amplitude=17.0, Ww=1e-3, perturb=0.03, seed=1)
    cold = solver.solve(nxt)
    warm = solver.solve(nxt, warm_start=real_ref)
    assert cold.status == warm.status == "optimal"
    assert warm.backend == "banded" and "warm PDAS" in warm.message
    assert _rel(warm.w, cold.w) <= 1e-10
    np.testing.assert_array_equal(np.sign(warm.multipliers), np.sign(cold.multipliers))


def test_osqp_warm_equals_cold(real):
    st, data = real
    opts = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=100000, polishing=True)
    solver = make_solver(st, "osqp", **opts)
    first = solver.solve(data)
    nxt = realistic_data(N_REAL, amplitude=17.0, Ww=1e-3, perturb=0.03, seed=1)
    warm = solver.solve(nxt, warm_start=first)
    cold = make_solver(st, "osqp", **opts).solve(nxt)
    assert warm.status == cold.status == "optimal"
    assert _rel(warm.w, cold.w) <= 1e-4
    assert abs(warm.objective - cold.objective) <= 1e-7 * abs(cold.objective)


# ---------------------------------------------------------------- KKT certificate


def test_kkt_verification_catches_perturbation(real, real_ref):
    st, data = real
    w, mu = real_ref.w, real_ref.multipliers
    assert verify_kkt(st, data, w, mu, tol=1e-9)
    # a primal perturbation far below plotting resolution
    w_bad = w.copy()
    w_bad[N_REAL // 3] += 1e-4 * np.max(np.abs(w))
    assert not verify_kkt(st, data, w_bad, mu, tol=1e-7)
    assert kkt_residuals(st, data, w_bad, mu).stationarity > 1e-7
    # a multiplier with the wrong sign
    mu_bad = mu.copy()
    k = int(np.flatnonzero(mu[:, 0])[0])
    mu_bad[k, 0] = -mu_bad[k, 0]
    res = kkt_residuals(st, data, w, mu_bad)
    assert res.complementarity > 1e-3 or res.stationarity > 1e-3
    # dropping all multipliers breaks stationarity
    assert kkt_residuals(st, data, w, np.zeros_like(mu)).stationarity > 1e-3


def test_banded_without_fallback_reports_failure(real):
    st, data = real
    res = make_solver(st, "banded", cold_iter=1, fallback=False).solve(data)
    assert res.status in ("failed", "max_iter")
    assert np.all(np.isnan(res.w))


# ---------------------------------------------------------------- infeasible


def _contradictory(N=150):
    base = random_structure(1, N, n=3, c=1)
    st = QPStructure(base.A, base.B, base.Cz, base.Dz, np.vstack([base.Cc, base.Cc]), np.r_[base.Dc, base.Dc], N, base.x0)
    d = random_data(st, 2)
    lo, hi = d.lo.copy(), d.hi.copy()
    lo[50:60, 0], hi[50:60, 0] = 1.0, 2.0  # the same value >= 1 ...
    lo[50:60, 1], hi[50:60, 1] = -1.0, 0.0  # ... and <= 0
    return st, QPData(d.zref, d.Wz, d.Ww, d.cw, lo, hi)


@pytest.mark.parametrize("backend", ["banded", "osqp", "cvxpy", "casadi-piqp"])
def test_infeasible_is_reported(backend):
    st, data = _contradictory()
    res = make_solver(st, backend).solve(data)
    assert res.status == "infeasible", res.message
    assert np.all(np.isnan(res.w))


def test_infeasible_row_fixed_by_x0():
    base = random_structure(3, 100, n=3, c=1)
    st = QPStructure(base.A, base.B, base.Cz, base.Dz, base.Cc, [0.0], 100, base.x0)
    d = random_data(st, 4)
    g0 = float(st.Cc[0] @ st.x0)
    lo, hi = d.lo.copy(), d.hi.copy()
    lo[0, 0], hi[0, 0] = g0 + 1.0, g0 + 2.0  # lo above anything achievable at k = 0
    res = make_solver(st, "banded").solve(QPData(d.zref, d.Wz, d.Ww, d.cw, lo, hi))
    assert res.status == "infeasible"
    assert "fixed by x0" in res.message


# ---------------------------------------------------------------- unconstrained & misc


def test_unconstrained_active_set_matches_infinite_bounds(real):
    st, data = real
    free = QPData(data.zref, data.Wz, data.Ww, data.cw, -np.inf * np.ones_like(data.lo), np.inf * np.ones_like(data.hi))
    solver = make_solver(st, "banded")
    res = solver.solve(free)
    assert res.status == "optimal" and res.iterations == 1
    w_u, mu_u = solver.solve_active_set(data, np.zeros((st.N, st.c), dtype=np.int8))
    assert _rel(w_u, res.w) <= 1e-10
    assert np.all(mu_u == 0)


def test_result_status_is_checked():
    with pytest.raises(ConfigError, match="status must be one of"):
        QPResult(np.zeros(2), np.zeros((3, 1)), "solved", 0.0, 0.0, 0, 0.0, 0.0, "x")


# ---------------------------------------------------------------- property test


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=hst.integers(0, 10_000), n=hst.integers(2, 4), c=hst.integers(1, 2), N=hst.integers(20, 60))
# found by Hypothesis: the active rows force an unstable zero dynamics (|lambda| = 2.7), w reaches
# 1e7 and the terms of g 1e8 for |g| ~ 0.3; the KKT residual was 5.5e-9 relative to |g| (the
# rounding floor of simulating g from w), 2e-16 relative to the terms
@example(seed=9, n=2, c=1, N=20)
def test_property_banded_equals_piqp(seed, n, c, N):
    """banded == piqp to 1e-6 on w; where piqp's own KKT certificate is poor (degenerate
    constraints: its residual reaches ~1e-5), the reference is polished OSQP instead."""
    st = random_structure(seed, N, n=n, p=1, c=c, rho=0.9)
    data = random_data(st, seed + 1, Ww=0.05, bound=0.3)
    res = make_solver(st, "banded").solve(data)
    ref = make_solver(st, "casadi-piqp").solve(data)
    if ref.status != "optimal" or ref.kkt_residual > 1e-8:
        ref = make_solver(st, "osqp", eps_abs=1e-10, eps_rel=1e-10, max_iter=100000, polishing=True).solve(data)
    if res.status == "infeasible":
        assert ref.status in ("infeasible", "max_iter"), ref.message
        return
    assert res.status == "optimal", res.message
    # certified by the independent KKT check (a rare piqp fallback is looser)
    assert res.kkt_residual <= (1e-9 if res.backend == "banded" else 1e-5)
    if ref.status == "optimal":
        assert _rel(res.w, ref.w) <= 1e-6
        assert abs(res.objective - ref.objective) <= 1e-8 * max(abs(ref.objective), 1.0)


def test_no_constraint_rows():
    base = random_structure(3, 100, n=3, c=1)
    st = QPStructure(base.A, base.B, base.Cz, base.Dz, np.zeros((0, 3)), np.zeros(0), 100, base.x0)
    data = QPData(np.sin(np.arange(100) / 10), 1.0, 1e-2, 0.0, np.zeros((100, 0)), np.zeros((100, 0)))
    ref = make_solver(st, "banded").solve(data)
    res = make_solver(st, "cvxpy").solve(data)
    assert ref.status == res.status == "optimal" and ref.iterations == 1
    assert _rel(res.w, ref.w) <= 1e-8
    assert ref.max_violation == 0.0


# ---------------------------------------------------------------- degenerate active sets


def test_dependent_active_rows_are_solved_by_the_banded_backend():
    """Two identical constraint rows with the same bounds: whenever one is active both are, so the
    active rows are linearly dependent and the exact KKT matrix is singular (LAPACK info > 0);
    the dual-regularized solve handles them with no fallback and a tight certificate."""
    base = realistic_structure(N_REAL)
    st = QPStructure(base.A, base.B, base.Cz, base.Dz, np.vstack([base.Cc, base.Cc]), np.r_[base.Dc, base.Dc], N_REAL)
    d1 = realistic_data(N_REAL, amplitude=17.0, Ww=1e-3)
    data = QPData(d1.zref, d1.Wz, d1.Ww, d1.cw, np.c_[d1.lo, d1.lo], np.c_[d1.hi, d1.hi])
    solver = make_solver(st, "banded")
    S = np.zeros((N_REAL, 2), dtype=np.int8)
    S[100:110] = 1
    prep = solver.kkt.prepare(data)
    assert solver.kkt.solve(prep, S, data, reg=0.0).info > 0  # the exact matrix is singular
    sol = solver.kkt.solve(prep, S, data, reg=solver.dual_reg, refine=solver.refine)
    assert sol.info == 0 and sol.residual <= 1e-13
    res = solver.solve(data)
    assert res.status == "optimal" and res.backend == "banded", res.message
    assert "fallback" not in res.message
    assert res.kkt_residual <= 1e-12
    single = make_solver(base, "banded").solve(d1)
    assert _rel(res.w, single.w) <= 1e-9


@pytest.fixture(scope="module")
def slew_15():
    """Slew-limited (0.01 V/sample) constrained-NOILC QPs on three trials of a campaign on the
    nonlinear simulator (voice coil, LuGre friction, 20 mm 0.5 Hz sine, N = 1000, +-1.5 V)."""
    from nnilc_opt.qp.examples import slew_limited_problems

    return slew_limited_problems(1000, 1.5, 3)


def test_slew_limited_qps_solved_by_default_backend(slew_15):
    st, problems = slew_15
    solver = make_solver(st)
    prev = None
    cold_it, warm_it = [], []
    for data in problems:
        res = solver.solve(data)
        assert res.status == "optimal", res.message
        assert res.backend == DEFAULT_BACKEND and "fallback" not in res.message, res.message
        assert res.kkt_residual <= 1e-12
        assert res.max_violation <= 1e-9
        assert np.mean(res.multipliers[:, 1] != 0) > 0.5  # the slew rows bind on most samples
        if prev is not None:
            warm = solver.solve(data, warm_start=prev)
            assert warm.status == "optimal" and warm.backend == DEFAULT_BACKEND, warm.message
            assert _rel(warm.w, res.w) <= 1e-9
            cold_it.append(res.iterations)
            warm_it.append(warm.iterations)
            prev = warm
        else:
            prev = res
    # warm is not more work than cold over the campaign (PDAS iterations, not wall time)
    assert sum(warm_it) <= sum(cold_it), (warm_it, cold_it)


def test_slew_limited_qp_agrees_with_clarabel(slew_15):
    st, problems = slew_15
    data = problems[-1]
    res = make_solver(st).solve(data)
    ref = make_solver(st, "cvxpy").solve(data)
    assert ref.status == "optimal", ref.message
    # Clarabel's own certificate is ~1e-7 here (the banded one ~1e-14; Clarabel's point violates
    # the rows by ~1e-8, so its cost may be lower by ~1e-12): the objectives agree to 1e-8 and
    # w agrees to Clarabel's accuracy
    assert abs(res.objective - ref.objective) <= 1e-8 * abs(ref.objective)
    assert _rel(res.w, ref.w) <= 2e-3
    assert ref.kkt_residual > res.kkt_residual


@pytest.fixture(scope="module")
def slew_08():
    from nnilc_opt.qp.examples import slew_limited_problems

    return slew_limited_problems(1500, 0.8, 2)


def test_slew_limited_tight_limit_optimal_and_agrees(slew_08):
    """+-0.8 V, N = 1500: the slew chains run into the command limit (limit and slew rows active
    together). Every QP is solved optimally and agrees with PIQP."""
    st, problems = slew_08
    solver = make_solver(st)
    for data in problems:
        res = solver.solve(data)
        ref = make_solver(st, "casadi-piqp").solve(data)
        assert res.status == ref.status == "optimal", res.message
        assert res.kkt_residual <= 1e-9
        assert abs(res.objective - ref.objective) <= 1e-8 * abs(ref.objective)


@pytest.fixture(scope="module")
def slew_06():
    from nnilc_opt.qp.examples import slew_limited_problems

    return slew_limited_problems(1500, 0.6, 3)


@pytest.mark.parametrize("level", ["slew_08", "slew_06"])
def test_slew_limited_tight_limit_no_fallback(level, request):
    """+-0.8 V and +-0.6 V, N = 1500: limit rows and slew rows active together (dependent rows,
    multipliers not unique). Measured before the augmented-Lagrangian crossover: 2 of 3 QPs at
    +-0.8 V and 2 of 3 at +-0.6 V fell back to PIQP (the crossover PDAS cycled on the split).
    Now every QP, cold and warm, is the banded answer with a tight certificate and PIQP's cost,
    and the dependent blocks really occur (the exact KKT matrix of the optimal active set is singular)."""
    st, problems = request.getfixturevalue(level)
    solver = make_solver(st)
    prev = None
    dependent = 0
    for data in problems:
        for warm in ([None] if prev is None else [None, prev]):
            res = solver.solve(data, warm_start=warm)
            assert res.status == "optimal", res.message
            assert res.backend == DEFAULT_BACKEND and "fallback" not in res.message, res.message
            assert res.kkt_residual <= 1e-12
            assert res.max_violation <= 1e-9
            # dependent active rows: the exact KKT matrix of the optimal active set is singular
            S = np.sign(res.multipliers).astype(np.int8)
            dependent += int(solver.kkt.solve(solver.kkt.prepare(data), S, data, reg=0.0).info > 0)
        prev = res
    ref = make_solver(st, "casadi-piqp").solve(problems[-1])
    assert abs(res.objective - ref.objective) <= 1e-8 * abs(ref.objective)
    assert dependent > 0, dependent


def test_exact_line_search_finds_the_minimizer_of_the_piecewise_quadratic():
    """The augmented-Lagrangian line search against a direct minimization of
    phi(t) = a0 t + a1 t^2 / 2 + sum sigma/2 (max(eh + t dg, 0)^2 + min(el + t dg, 0)^2)."""
    from scipy.optimize import minimize_scalar

    from nnilc_opt.qp.banded import exact_line_search

    rng = np.random.default_rng(3)
    for _ in range(20):
        M = 200
        sigma = 10.0 ** rng.uniform(-2, 4, M)
        dg = rng.standard_normal(M)
        el = rng.uniform(-1, 1, M)
        eh = el - rng.uniform(0.0, 1.5, M)  # eh <= el (l <= h)
        a1 = rng.uniform(0.1, 2.0)
        psi0 = np.maximum(eh, 0) + np.minimum(el, 0)
        a0 = -abs(rng.standard_normal()) * 50 - float(np.sum(sigma * dg * psi0))  # descent: phi'(0) < 0

        def phi(t):
            return (a0 * t + 0.5 * a1 * t**2
                    + 0.5 * np.sum(sigma * (np.maximum(eh + t * dg, 0) ** 2 + np.minimum(el + t * dg, 0) ** 2)))

        t = exact_line_search(a0, a1, sigma, dg, eh, el)
        ref = minimize_scalar(phi, bounds=(0.0, 1e3), method="bounded", options={"xatol": 1e-12})
        assert t > 0
        assert phi(t) <= ref.fun + 1e-9 * max(1.0, abs(ref.fun))
        assert abs(t - ref.x) <= 1e-6 * max(1.0, abs(ref.x))
    # no descent: zero step
    assert exact_line_search(1.0, 1.0, np.ones(3), np.ones(3), -np.ones(3), np.ones(3)) == 0.0
