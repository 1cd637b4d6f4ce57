"""Test problems and benchmarks of :mod:`nnilc_opt.qp`.

Two problem families:

- :func:`realistic_structure` / :func:`realistic_data`: the voice-coil loop, plant
  ``80 / (s^2 + 60 s + 200)`` V -> m (output in mm) ZOH-discretized at ``ts = 1e-3`` s,
  PI controller ``C(z) = 0.12 + 0.5e-3 / (z - 1)`` on the mm error, the learned signal
  ``w`` added to the reference.  Cost output ``y`` (mm), constraint row the actuator
  command ``v`` (V) with ``|v_base + v| <= 1.5`` around a base command
  ``v_base = 1.3 sin(2 pi t / T)``.
- :func:`random_structure` / :func:`random_data`: seeded random stable systems.

:func:`benchmark_cases` returns the headline ratios; :func:`backend_table` the full
per-backend timing table (slow: minutes).
"""

from __future__ import annotations

import math
import time
import tracemalloc
from typing import Any

import numpy as np
from scipy.linalg import expm

from .qp import DEFAULT_BACKEND, QPData, QPResult, QPStructure, condensed_cvxpy_solve, make_solver

__all__ = [
    "TS",
    "realistic_structure",
    "realistic_data",
    "random_structure",
    "random_data",
    "benchmark_cases",
    "backend_table",
]

TS = 1e-3  # s
KP = 0.12  # V / mm
KI = 0.5e-3  # V / mm per sample
V_LIMIT = 1.5  # V
V_BASE_AMPLITUDE = 1.3  # V


def realistic_structure(N: int) -> QPStructure:
    r"""Closed loop ``w -> (y, v)`` of the rig model, ``n = 3``, ``p = 1``, ``c = 1``.

    Plant (controllable canonical form, ZOH at ``TS``):
    :math:`\dot\xi = \begin{bmatrix}-60 & -200\\ 1 & 0\end{bmatrix}\xi + \begin{bmatrix}1\\0\end{bmatrix} v`,
    :math:`y = 1000 \cdot 80\, \xi_2` mm.  PI: :math:`x^c_{k+1} = x^c_k + e_k`,
    :math:`v_k = K_p e_k + K_i x^c_k`, :math:`e_k = w_k - y_k` (reference offsets live in
    the QP data).  State ``x = [xi_1, xi_2, x^c]``.
    """
    Ac = np.array([[-60.0, -200.0], [1.0, 0.0]])
    Bc = np.array([[1.0], [0.0]])
    M = expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * TS)
    Ap, Bp = M[:2, :2], M[:2, 2]
    Cp = np.array([0.0, 80.0 * 1000.0])
    A = np.zeros((3, 3))
    A[:2, :2] = Ap - KP * np.outer(Bp, Cp)
    A[:2, 2] = KI * Bp
    A[2, :2] = -Cp
    A[2, 2] = 1.0
    B = np.r_[KP * Bp, 1.0]
    Cz = np.r_[Cp, 0.0][None, :]
    Dz = np.zeros(1)
    Cc = np.r_[-KP * Cp, KI][None, :]
    Dc = np.array([KP])
    return QPStructure(A, B, Cz, Dz, Cc, Dc, N)


def realistic_data(N: int, *, r: float = 1e-6, amplitude: float = 17.0, period_s: float = 1.0,
                   perturb: float = 0.0, seed: int = 0) -> QPData:
    """Data of the realistic problem: a reference demanding more than the actuator allows.

    ``zref`` (mm) is a multi-sine (3, 7 and 13 periods per ``period_s``) of amplitude
    ``amplitude`` whose tracking needs more command than the ``1.5 - |v_base|`` head-room:
    with the defaults 32-38 % of the samples are active at the optimum
    (36 % at N = 1000 and 6000, r = 1e-6; 35 % at r = 1e-3).
    ``perturb`` scales ``zref`` by ``1 + perturb * xi`` with a seeded smooth random
    ``xi`` in ``[-1, 1]``, to imitate the next trial.
    """
    t = np.arange(N) * TS
    f = 1.0 / period_s
    zref = amplitude * (np.sin(2 * np.pi * 3 * f * t) + 0.6 * np.sin(2 * np.pi * 7 * f * t + 0.4)
                        + 0.3 * np.sin(2 * np.pi * 13 * f * t + 1.1))
    if perturb:
        rng = np.random.default_rng(seed)
        phases = rng.uniform(0, 2 * np.pi, 3)
        xi = np.mean([np.sin(2 * np.pi * (j + 1) * f * t + ph) for j, ph in enumerate(phases)], axis=0)
        zref = zref * (1.0 + perturb * xi)
    v_base = V_BASE_AMPLITUDE * np.sin(2 * np.pi * f * t)
    lo = (-V_LIMIT - v_base)[:, None]
    hi = (V_LIMIT - v_base)[:, None]
    return QPData(zref[:, None], np.ones((N, 1)), np.full(N, r), np.zeros(N), lo, hi)


def random_structure(seed: int, N: int, n: int = 4, p: int = 1, c: int = 2, *, rho: float = 0.95) -> QPStructure:
    """A seeded random stable system: ``A`` with spectral radius ``rho``."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= rho / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal(n)
    Cz = rng.standard_normal((p, n))
    Dz = 0.1 * rng.standard_normal(p)
    Cc = rng.standard_normal((c, n))
    Dc = rng.standard_normal(c)
    x0 = 0.1 * rng.standard_normal(n)
    return QPStructure(A, B, Cz, Dz, Cc, Dc, N, x0)


def random_data(structure: QPStructure, seed: int, *, r: float = 1e-2, bound: float = 0.5) -> QPData:
    """Seeded random data whose unconstrained optimum violates the bounds ``|g| <= bound`` in places."""
    rng = np.random.default_rng(seed)
    N, p, c = structure.N, structure.p, structure.c
    t = np.linspace(0, 1, N)
    zref = np.stack([np.sin(2 * np.pi * rng.uniform(1, 4) * t + rng.uniform(0, 6)) for _ in range(p)], axis=1)
    Wz = rng.uniform(0.5, 1.5, (N, p))
    rr = r * rng.uniform(0.5, 2.0, N)
    q = 0.01 * rng.standard_normal(N)
    lo = -bound * rng.uniform(0.8, 1.2, (N, c))
    hi = bound * rng.uniform(0.8, 1.2, (N, c))
    return QPData(zref, Wz, rr, q, lo, hi)


def _median_time(fn, repeats: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def benchmark_cases(repeats: int = 5) -> list[dict[str, Any]]:
    """Headline ratios of the default backend (runs in about 15-30 s).

    1. Default backend, warm (previous trial's answer, ``zref`` perturbed by 3 %), at
       ``N = 6000``, for ``r = 1e-3`` and ``r = 1e-6``, vs the unconstrained problem
       solved by the same banded KKT with no active rows (baseline
       ``"unconstrained-banded"``).
    2. Default backend, cold, at ``N = 1000`` vs :func:`condensed_cvxpy_solve` (dense
       lifted matrices, cvxpy's default solver).

    Returns
    -------
    list of dict
        ``{"name", "n", "median_s", "baseline", "baseline_median_s", "ratio"}`` with
        ``ratio = median_s / baseline_median_s`` (plus ``status`` and ``backend`` of the
        answer, for the record).
    """
    cases = []
    N = 6000
    st = realistic_structure(N)
    for r in (1e-3, 1e-6):
        solver = make_solver(st, DEFAULT_BACKEND)
        prev = solver.solve(realistic_data(N, r=r))
        nxt = realistic_data(N, r=r, perturb=0.03, seed=1)
        med, res = _median_time(lambda: solver.solve(nxt, warm_start=prev), repeats)
        banded = make_solver(st, "banded")
        S0 = np.zeros((N, st.c), dtype=np.int8)
        med_u, _ = _median_time(lambda: banded.solve_active_set(nxt, S0), repeats)
        cases.append({"name": f"{DEFAULT_BACKEND}-warm-r{r:.0e}", "n": N, "median_s": med,
                      "baseline": "unconstrained-banded", "baseline_median_s": med_u, "ratio": med / med_u,
                      "status": res.status, "backend": res.backend, "iterations": res.iterations})
    N = 1000
    st = realistic_structure(N)
    solver = make_solver(st, DEFAULT_BACKEND)
    data = realistic_data(N)
    med, res = _median_time(lambda: solver.solve(data), repeats)
    med_c, res_c = _median_time(lambda: condensed_cvxpy_solve(st, data), 1)
    cases.append({"name": f"{DEFAULT_BACKEND}-cold", "n": N, "median_s": med, "baseline": "condensed-cvxpy",
                  "baseline_median_s": med_c, "ratio": med / med_c, "status": res.status, "backend": res.backend,
                  "baseline_status": res_c.status,
                  "baseline_rel_dobj": abs(res_c.objective - res.objective) / abs(res.objective)})
    return cases


def backend_table(Ns: tuple[int, ...] = (1000, 3000, 6000), backends: tuple[str, ...] = (
        "banded", "osqp", "casadi-piqp", "casadi-hpipm", "cvxpy"), repeats: int = 3,
        perturbs: tuple[float, ...] = (0.01, 0.03, 0.05), r: float = 1e-6) -> list[dict[str, Any]]:
    """Set-up, cold and warm median solve times, peak memory and accuracy per backend and N.

    Warm: solve trial data ``zref * (1 + perturb * xi)`` starting from the previous
    answer, for each ``perturb`` in ``perturbs`` (median over them and ``repeats``).
    Slow (minutes); the numbers go in the report, never in a test.
    """
    rows = []
    for N in Ns:
        st = realistic_structure(N)
        base = realistic_data(N, r=r)
        ref = make_solver(st, "banded").solve(base)
        for be in backends:
            tracemalloc.start()
            t0 = time.perf_counter()
            try:
                solver = make_solver(st, be)
            except Exception as err:  # noqa: BLE001 - report and go on
                tracemalloc.stop()
                rows.append({"N": N, "backend": be, "error": str(err)})
                continue
            setup = time.perf_counter() - t0
            cold, res = _median_time(lambda: solver.solve(base), repeats)
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            warm_times, warm_res = [], []
            for j, pt in enumerate(perturbs):
                nxt = realistic_data(N, r=r, perturb=pt, seed=j + 1)
                tm, wr = _median_time(lambda: solver.solve(nxt, warm_start=res), repeats)
                warm_times.append(tm)
                warm_res.append(wr)
            dw = float(np.max(np.abs(res.w - ref.w)) / np.max(np.abs(ref.w))) if np.all(np.isfinite(res.w)) else math.inf
            rows.append({
                "N": N, "backend": be, "setup_s": setup, "cold_s": cold, "warm_s": float(np.median(warm_times)),
                "status": res.status, "used": res.backend, "iters": res.iterations,
                "warm_iters": [r.iterations for r in warm_res], "max_violation": res.max_violation,
                "rel_dw_vs_banded": dw, "rel_dobj": abs(res.objective - ref.objective) / abs(ref.objective),
                "kkt": res.kkt_residual, "active_frac": float(np.mean(ref.multipliers != 0)),
                "peak_mem_MB": peak / 2**20,
            })
    return rows


def slew_limited_structure(rig, N: int) -> QPStructure:
    r"""The constrained-NOILC QP structure with a slew limit, as ``ConstrainedNormOptimalILC.prepare``
    built it at commit 904fbb9: the rig's closed loop ``w -> (y, v)`` with the state augmented by
    :math:`s_k = \Delta v_{k-1}`, rows ``[v_k, v_k - s_k]`` (command change and its slew),
    anchored at :math:`\hat v_{-1} = 0` (``x_0 = 0``)."""
    from .lifted import LiftedLoop

    ss = LiftedLoop.from_rig(rig, N).ss
    A, Bu = ss.A, ss.B[:, 1]
    Cy, Cv = ss.C[0], ss.C[1]
    Dy, Dv = ss.D[0, 1], ss.D[1, 1]
    n = A.shape[0]
    A = np.block([[A, np.zeros((n, 1))], [Cv[None, :], np.zeros((1, 1))]])
    Bu, Cy, Cv = np.r_[Bu, Dv], np.r_[Cy, 0.0], np.r_[Cv, 0.0]
    Cc = np.vstack([Cv, Cv - np.r_[np.zeros(n), 1.0]])
    return QPStructure(A=A, B=Bu, Cz=Cy[None, :], Dz=np.array([Dy]), Cc=Cc, Dc=np.array([Dv, Dv]), N=N)


def slew_limited_data(e: np.ndarray, v: np.ndarray, *, v_limit: float, slew_V_per_sample: float = 0.01,
                      margin_V: float = 0.05, we: float = 1.0, wdu: float = 1e-4) -> QPData:
    r"""Data of the slew-limited constrained-NOILC QP on a measured trial ``(e, v)``:
    :math:`\min \|e - G w\|^2_{w_e} + \|w\|^2_{w_{\Delta u}}` s.t.
    :math:`|v + T_{vu} w| \le v_{lim} - m` and :math:`|\Delta(v + T_{vu} w)_k| \le s` (with
    :math:`v_{-1} = 0`), the bounds of ``ConstrainedNormOptimalILC._bounds`` at 904fbb9."""
    v = np.asarray(v, dtype=float)
    N = v.size
    dv = np.diff(v, prepend=0.0)
    lo = np.column_stack([np.full(N, -v_limit + margin_V) - v, -slew_V_per_sample - dv])
    hi = np.column_stack([np.full(N, v_limit - margin_V) - v, slew_V_per_sample - dv])
    return QPData(zref=np.asarray(e, float), Wz=2.0 * we, r=2.0 * wdu, q=0.0, lo=lo, hi=hi)


def slew_limited_problems(N: int, v_limit: float, trials: int = 3, *, seed: int = 0,
                          amplitude_mm: float = 20.0, frequency_hz: float = 0.5) -> tuple[QPStructure, list[QPData]]:
    """Slew-limited QPs (``0.01 V/sample``) on the trials of a campaign on the nonlinear simulator.

    The trials come from unconstrained Riccati NOILC (``we = 1``, ``wdu = 1e-4``) on
    ``rig_preset("voice-coil", friction="default")`` with ``SimulatedPlant`` (LuGre friction,
    sensor noise; ``seed`` seeds the campaign), a ``amplitude_mm`` sine reference; each
    measured trial ``(e, v)`` gives one QP (:func:`slew_limited_data`).  About 70-80 % of the
    slew rows are active at the optimum (N = 1000, ±1.5 V).
    """
    from .laws import NormOptimalILC
    from .loop import Schedule, SimulatedPlant, run_campaign
    from .plant import rig_preset
    from .signals import Reference

    rig = rig_preset("voice-coil", friction="default")
    ref = Reference(frequency_hz=frequency_hz, amplitude_mm=amplitude_mm, duration_s=N * rig.ts)
    c = run_campaign(NormOptimalILC(we=1.0, wdu=1e-4), rig, SimulatedPlant(rig), Schedule.single(ref, trials), seed=seed)
    st = slew_limited_structure(rig, N)
    return st, [slew_limited_data(r.trial.e, r.trial.v, v_limit=v_limit) for r in c.records]
