"""The ``"cvxpy"`` backend (the readable reference, solved by Clarabel) and the condensed baseline.

:class:`CvxpySolver` states the QP as one reads it (states as variables, Parameters written
per trial); :func:`condensed_cvxpy_solve` is the naive dense lifted formulation, kept only as
the benchmark baseline (``O(N^2)`` memory).  Clarabel: Goulart & Chen, "Clarabel: an
interior-point solver for conic programs with quadratic objectives", arXiv:2405.12762, 2024.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .certificate import make_result
from .problem import QPData, QPResult, QPStructure, Status, check_compatible, scan

__all__ = ["CvxpySolver", "condensed_cvxpy_solve"]


class CvxpySolver:
    """The readable reference: cvxpy with Parameters, solved by Clarabel.

    One ``cvxpy.Problem`` is built per pattern of finite bounds (normally one for the
    whole campaign); each solve only writes the Parameters.
    """

    DEFAULTS: dict[str, Any] = {"tol": 1e-9, "max_iter": 200}
    backend = "cvxpy"

    def __init__(self, structure: QPStructure, *, tol: float, max_iter: int) -> None:
        import cvxpy as cp

        t0 = time.perf_counter()
        self.structure = structure
        self._cp = cp
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self._problems: dict[bytes, tuple[Any, ...]] = {}
        st = structure
        self.s = st.state_scale
        self.As = st.A * self.s[None, :] / self.s[:, None]
        self.Bs = st.B / self.s
        self.Czs = st.Cz * self.s[None, :]
        self.Ccs = st.Cc * self.s[None, :]
        # build the problem for the commonest pattern (all bounds finite) up front
        self._problem(np.ones((st.N, st.c), bool), np.ones((st.N, st.c), bool))
        self.setup_time_s = time.perf_counter() - t0

    def _problem(self, lo_fin: np.ndarray, hi_fin: np.ndarray):
        key = lo_fin.tobytes() + hi_fin.tobytes()
        if key in self._problems:
            return self._problems[key]
        cp, st = self._cp, self.structure
        N, n, p = st.N, st.n, st.p
        w = cp.Variable(N, name="w")
        X = cp.Variable((N + 1, n), name="x_scaled")
        sW = cp.Parameter((N, p), nonneg=True, name="sqrt_Wz")
        sWz = cp.Parameter((N, p), name="sqrt_Wz_zref")
        sr = cp.Parameter(N, nonneg=True, name="sqrt_Ww")
        cw = cp.Parameter(N, name="cw")
        x0 = cp.Parameter(n, name="x0_scaled")
        wcol = cp.reshape(w, (N, 1), order="C")
        Z = X[:-1] @ self.Czs.T + wcol @ st.Dz[None, :]
        cost = 0.5 * cp.sum_squares(cp.multiply(sW, Z) - sWz) + 0.5 * cp.sum_squares(cp.multiply(sr, w)) + cw @ w
        cons = [X[0] == x0, X[1:] == X[:-1] @ self.As.T + wcol @ self.Bs[None, :]]
        lo_p = hi_p = None
        c_lo = c_hi = None
        if st.c:
            G = X[:-1] @ self.Ccs.T + wcol @ st.Dc[None, :]
            if hi_fin.any():
                hi_p = cp.Parameter(int(hi_fin.sum()), name="hi")
                c_hi = G[hi_fin] <= hi_p
                cons.append(c_hi)
            if lo_fin.any():
                lo_p = cp.Parameter(int(lo_fin.sum()), name="lo")
                c_lo = G[lo_fin] >= lo_p
                cons.append(c_lo)
        prob = cp.Problem(cp.Minimize(cost), cons)
        # canonicalize now (cvxpy otherwise does it lazily on the first solve); the
        # compiled problem is cached inside ``prob`` and reused by every solve
        for par in (sW, sWz, sr, cw, x0, lo_p, hi_p):
            if par is not None:
                par.value = np.ones(par.shape)
        prob.get_problem_data(cp.CLARABEL)
        entry = (prob, w, sW, sWz, sr, cw, x0, lo_p, hi_p, c_lo, c_hi)
        self._problems[key] = entry
        return entry

    def solve(self, data: QPData, warm_start: QPResult | None = None) -> QPResult:
        """Write the Parameters and solve with Clarabel (an interior-point method: no warm start)."""
        check_compatible(self.structure, data)
        st, cp = self.structure, self._cp
        t0 = time.perf_counter()
        lo_fin, hi_fin = np.isfinite(data.lo), np.isfinite(data.hi)
        try:
            prob, w, sW, sWz, sr, cw, x0, lo_p, hi_p, c_lo, c_hi = self._problem(lo_fin, hi_fin)
            sqW = np.sqrt(data.Wz)
            sW.value = sqW
            sWz.value = sqW * data.zref
            sr.value = np.sqrt(data.Ww)
            cw.value = np.array(data.cw)
            x0.value = st.x0 / self.s
            if lo_p is not None:
                lo_p.value = data.lo[lo_fin]
            if hi_p is not None:
                hi_p.value = data.hi[hi_fin]
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=self.tol, tol_gap_rel=self.tol, tol_feas=self.tol,
                       tol_ktratio=1e-8, max_iter=self.max_iter)
        except Exception as err:  # noqa: BLE001 - cvxpy.SolverError and friends
            return make_result(st, data, None, "failed", iterations=0, setup_time_s=self.setup_time_s,
                               solve_time_s=time.perf_counter() - t0, backend=self.backend, message=f"cvxpy: {err}")
        elapsed = time.perf_counter() - t0
        stt = prob.status
        iters = int(getattr(prob.solver_stats, "num_iters", 0) or 0)
        if stt in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return make_result(st, data, None, "infeasible", iterations=iters, setup_time_s=self.setup_time_s,
                               solve_time_s=elapsed, backend=self.backend, message=f"cvxpy/clarabel: {stt}")
        if stt == cp.OPTIMAL:
            status: Status = "optimal"
        elif stt == cp.OPTIMAL_INACCURATE:
            status = "max_iter"
        else:
            return make_result(st, data, None, "failed", iterations=iters, setup_time_s=self.setup_time_s,
                               solve_time_s=elapsed, backend=self.backend, message=f"cvxpy/clarabel: {stt}")
        mu = np.zeros((st.N, st.c))
        if c_hi is not None:
            mu[hi_fin] += np.asarray(c_hi.dual_value).ravel()
        if c_lo is not None:
            mu[lo_fin] -= np.asarray(c_lo.dual_value).ravel()
        return make_result(st, data, np.asarray(w.value).ravel(), status, iterations=iters,
                           setup_time_s=self.setup_time_s, solve_time_s=elapsed, backend=self.backend,
                           multipliers=mu, message=f"cvxpy/clarabel: {stt}")


def condensed_cvxpy_solve(structure: QPStructure, data: QPData) -> QPResult:
    r"""The naive condensed formulation: dense lifted matrices, cvxpy's default solver.

    .. math::

        z = G_z w + z^\mathrm{free},\quad g = G_c w + g^\mathrm{free},\qquad
        (G_z)_{(k,i),j} = \begin{cases} C_{z,i} A^{k-1-j} B & j < k \\ D_{z,i} & j = k \\ 0 & j > k\end{cases}

    built from the Markov parameters.  Benchmark baseline only (``O(N^2)`` memory and
    ``O(N^3)`` time); use :func:`make_solver` for real work.
    """
    import cvxpy as cp
    from scipy.linalg import toeplitz

    check_compatible(structure, data)
    st = structure
    N, p, c = st.N, st.p, st.c
    t0 = time.perf_counter()
    free = scan(st.scan_forward, st.x0, np.zeros((N, st.n)))
    X_imp = scan(st.scan_forward, np.zeros(st.n), np.r_[st.B[None, :], np.zeros((N - 1, st.n))])
    # Markov parameters of each output row: h_0 = D, h_j = C A^{j-1} B
    def lifted(C: np.ndarray, D: np.ndarray) -> list[np.ndarray]:
        mats = []
        for i in range(C.shape[0]):
            h = np.r_[D[i], X_imp[1:N] @ C[i]]
            mats.append(toeplitz(h, np.r_[h[0], np.zeros(N - 1)]))
        return mats
    Gz, Gc = lifted(st.Cz, st.Dz), lifted(st.Cc, st.Dc)
    zfree, gfree = free[:N] @ st.Cz.T, free[:N] @ st.Cc.T
    w = cp.Variable(N)
    cost = 0.5 * cp.sum_squares(cp.multiply(np.sqrt(data.Ww), w)) + data.cw @ w
    for i in range(p):
        cost += 0.5 * cp.sum_squares(cp.multiply(np.sqrt(data.Wz[:, i]), Gz[i] @ w + zfree[:, i] - data.zref[:, i]))
    cons = []
    for i in range(c):
        gi = Gc[i] @ w + gfree[:, i]
        fh, fl = np.isfinite(data.hi[:, i]), np.isfinite(data.lo[:, i])
        if fh.any():
            cons.append(gi[fh] <= data.hi[fh, i])
        if fl.any():
            cons.append(gi[fl] >= data.lo[fl, i])
    prob = cp.Problem(cp.Minimize(cost), cons)
    setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    try:
        prob.solve()
    except Exception as err:  # noqa: BLE001
        return make_result(st, data, None, "failed", iterations=0, setup_time_s=setup,
                           solve_time_s=time.perf_counter() - t1, backend="condensed-cvxpy", message=str(err))
    stt = prob.status
    status: Status = ("optimal" if stt == cp.OPTIMAL else "infeasible" if stt in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
                      else "max_iter" if stt == cp.OPTIMAL_INACCURATE else "failed")
    wv = None if w.value is None or status == "infeasible" else np.asarray(w.value).ravel()
    return make_result(st, data, wv, status, iterations=int(getattr(prob.solver_stats, "num_iters", 0) or 0),
                       setup_time_s=setup, solve_time_s=time.perf_counter() - t1, backend="condensed-cvxpy",
                       message=f"cvxpy default solver {getattr(prob.solver_stats, 'solver_name', '')}: {stt}")
