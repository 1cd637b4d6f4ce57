"""Benchmarks of the QP backends (group ``qp``) on the named problems of :mod:`nnilc_opt.qp.examples`.

:func:`cases` gives the headline ratios (``nnilc-opt bench --only qp``); :func:`backend_table`
the full per-backend timing table (slow: minutes; its numbers go in the report, never in a test).
"""

from __future__ import annotations

import math
import time
import tracemalloc
from typing import Any

import numpy as np

from . import case

__all__ = ["GROUPS", "cases", "benchmark_cases", "backend_table"]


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
       ``N = 6000``, for ``Ww = 1e-3`` and ``Ww = 1e-6`` (case names ``...-r1e-03`` and
       ``...-r1e-06``, kept from before the field was renamed), vs the unconstrained problem
       solved by the same banded KKT with no active rows (baseline ``"unconstrained-banded"``).
    2. Default backend, cold, at ``N = 1000`` vs :func:`~nnilc_opt.qp.condensed_cvxpy_solve`
       (dense lifted matrices, cvxpy's default solver).

    Returns
    -------
    list of dict
        :func:`nnilc_opt.benchmarks.case` records (``ratio = baseline_median_s / median_s``),
        plus ``status``, ``backend`` and ``iterations`` of the answer, for the record.
    """
    from ..qp import DEFAULT_BACKEND, condensed_cvxpy_solve, make_solver
    from ..qp.examples import realistic_data, realistic_structure

    out = []
    N = 6000
    st = realistic_structure(N)
    for Ww in (1e-3, 1e-6):
        solver = make_solver(st, DEFAULT_BACKEND)
        prev = solver.solve(realistic_data(N, Ww=Ww))
        nxt = realistic_data(N, Ww=Ww, perturb=0.03, seed=1)
        med, res = _median_time(lambda: solver.solve(nxt, warm_start=prev), repeats)
        banded = make_solver(st, "banded")
        S0 = np.zeros((N, st.c), dtype=np.int8)
        med_u, _ = _median_time(lambda: banded.solve_active_set(nxt, S0), repeats)
        out.append(case(f"{DEFAULT_BACKEND}-warm-r{Ww:.0e}", N, med, "unconstrained-banded", med_u,
                        status=res.status, backend=res.backend, iterations=res.iterations))
    N = 1000
    st = realistic_structure(N)
    solver = make_solver(st, DEFAULT_BACKEND)
    data = realistic_data(N)
    med, res = _median_time(lambda: solver.solve(data), repeats)
    med_c, res_c = _median_time(lambda: condensed_cvxpy_solve(st, data), 1)
    out.append(case(f"{DEFAULT_BACKEND}-cold", N, med, "condensed-cvxpy", med_c, status=res.status,
                    backend=res.backend, iterations=res.iterations, baseline_status=res_c.status,
                    baseline_rel_dobj=abs(res_c.objective - res.objective) / abs(res.objective)))
    return out


def cases(quick: bool) -> list[dict[str, Any]]:
    """The ``qp`` group: :func:`benchmark_cases` (the same repetitions with or without ``--quick``)."""
    return benchmark_cases()


def backend_table(Ns: tuple[int, ...] = (1000, 3000, 6000), backends: tuple[str, ...] = (
        "banded", "osqp", "casadi-piqp", "casadi-hpipm", "cvxpy"), repeats: int = 3,
        perturbs: tuple[float, ...] = (0.01, 0.03, 0.05), Ww: float = 1e-6) -> list[dict[str, Any]]:
    """Set-up, cold and warm median solve times, peak memory and accuracy per backend and N.

    Warm: solve trial data ``zref * (1 + perturb * xi)`` starting from the previous
    answer, for each ``perturb`` in ``perturbs`` (median over them and ``repeats``).
    Slow (minutes); the numbers go in the report, never in a test.
    """
    from ..qp import make_solver
    from ..qp.examples import realistic_data, realistic_structure

    rows = []
    for N in Ns:
        st = realistic_structure(N)
        base = realistic_data(N, Ww=Ww)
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
                nxt = realistic_data(N, Ww=Ww, perturb=pt, seed=j + 1)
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


GROUPS = [("qp", cases)]
