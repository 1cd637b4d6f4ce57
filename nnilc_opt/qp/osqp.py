"""The ``"osqp"`` backend: OSQP 1.x (ADMM) on the sparse OCP form, set up once, updated per trial.

Stellato et al., "OSQP: an operator splitting solver for quadratic programs", Math. Prog.
Comp. 12, 2020.  Fast, but only to its tolerance (``eps = 1e-3`` by default: about 1e-3 V of
constraint violation on the rig problem); the banded backend uses it to certify
infeasibility when PIQP does not.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from .certificate import make_result
from .problem import QPData, QPResult, QPStructure, Status, check_compatible
from .sparse_ocp import SparseOCP

__all__ = ["OSQPSolver"]


class OSQPSolver:
    """OSQP 1.x on the sparse OCP formulation, set up once; ``update`` per trial.

    The first ``n`` constraint rows fix ``x_0``; the weights are written into ``P`` with
    ``update(Px=...)`` only when ``Wz`` or ``Ww`` changed since the previous solve.
    """

    DEFAULTS: dict[str, Any] = {"eps_abs": 1e-3, "eps_rel": 1e-3, "max_iter": 4000, "polishing": False, "time_limit": 0.0}
    backend = "osqp"

    def __init__(self, structure: QPStructure, *, eps_abs: float, eps_rel: float, max_iter: int, polishing: bool,
                 time_limit: float) -> None:
        import osqp

        t0 = time.perf_counter()
        self.structure = structure
        self._osqp = osqp
        self.ocp = ocp = SparseOCP(structure)
        n = structure.n
        x0rows = sp.csc_matrix((np.ones(n), (np.arange(n), np.arange(n))), shape=(n, ocp.nv))
        self.A = sp.vstack([x0rows, ocp.A_con], format="csc")
        self.A.sort_indices()
        self._inf = float(osqp.constant("OSQP_INFTY"))
        # a placeholder data set: unit weights, no bounds
        N, p, c = structure.N, structure.p, structure.c
        dummy = QPData(zref=np.zeros((N, p)), Wz=np.ones((N, p)), Ww=np.ones(N), cw=np.zeros(N),
                       lo=-np.inf * np.ones((N, c)), hi=np.inf * np.ones((N, c)))
        Hb = ocp.hessian_blocks(dummy)
        P = ocp.h_triu[0].copy()
        P.data = ocp.H_triu_values(Hb)
        l, u = self._bounds(dummy)
        self.solver = osqp.OSQP()
        settings = dict(eps_abs=float(eps_abs), eps_rel=float(eps_rel), max_iter=int(max_iter), polishing=bool(polishing),
                        verbose=False, warm_starting=True)
        if time_limit:
            settings["time_limit"] = float(time_limit)
        try:
            self.solver.setup(P=P, q=ocp.gradient(dummy), A=self.A, l=l, u=u, **settings)
        except Exception as err:  # noqa: BLE001 - osqp raises its own exception types
            raise SolverError(f"OSQP set-up failed for this structure: {err}") from err
        self._weights: tuple[np.ndarray, np.ndarray] | None = (dummy.Wz, dummy.Ww)
        self._last: tuple[QPResult, np.ndarray, np.ndarray] | None = None
        self.setup_time_s = time.perf_counter() - t0

    def _bounds(self, data: QPData) -> tuple[np.ndarray, np.ndarray]:
        lba, uba = self.ocp.bounds(data)
        x0s = self.ocp.x0s
        l = np.clip(np.r_[x0s, lba], -self._inf, self._inf)
        u = np.clip(np.r_[x0s, uba], -self._inf, self._inf)
        return l, u

    def solve(self, data: QPData, warm_start: QPResult | None = None) -> QPResult:
        """Update ``q, l, u`` (and ``Px`` if the weights changed), warm start, solve."""
        check_compatible(self.structure, data)
        st, ocp = self.structure, self.ocp
        t0 = time.perf_counter()
        try:
            if self._weights is None or not (np.array_equal(self._weights[0], data.Wz)
                                             and np.array_equal(self._weights[1], data.Ww)):
                self.solver.update(Px=ocp.H_triu_values(ocp.hessian_blocks(data)))
                self._weights = (data.Wz, data.Ww)
            l, u = self._bounds(data)
            self.solver.update(q=ocp.gradient(data), l=l, u=u)
            if warm_start is not None and np.all(np.isfinite(warm_start.w)):
                if self._last is not None and self._last[0] is warm_start:
                    xv, yv = self._last[1], self._last[2]
                else:
                    xv = ocp.primal_vector(warm_start.w, warm_start.x)
                    yv = np.zeros(self.A.shape[0])
                    if warm_start.multipliers is not None:
                        yv[st.n + ocp.con_rows] = warm_start.multipliers.ravel()
                self.solver.warm_start(x=xv, y=yv)
            else:
                self.solver.warm_start(x=np.zeros(ocp.nv), y=np.zeros(self.A.shape[0]))
            res = self.solver.solve(raise_error=False)
        except Exception as err:  # noqa: BLE001
            return make_result(st, data, None, "failed", iterations=0, setup_time_s=self.setup_time_s,
                               solve_time_s=time.perf_counter() - t0, backend=self.backend, message=f"osqp: {err}")
        S = self._osqp.SolverStatus
        sv = res.info.status_val
        if sv == S.OSQP_SOLVED:
            status: Status = "optimal"
        elif sv in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            status = "infeasible"
        elif sv in (S.OSQP_MAX_ITER_REACHED, S.OSQP_SOLVED_INACCURATE, S.OSQP_TIME_LIMIT_REACHED):
            status = "max_iter"
        else:
            status = "failed"
        elapsed = time.perf_counter() - t0
        if status == "infeasible" or res.x is None or not np.all(np.isfinite(res.x)):
            return make_result(st, data, None, status if status != "optimal" else "failed",
                               iterations=res.info.iter, setup_time_s=self.setup_time_s, solve_time_s=elapsed,
                               backend=self.backend, message=f"osqp: {res.info.status}")
        mu = np.asarray(res.y)[st.n + ocp.con_rows].reshape(st.N, st.c)
        out = make_result(st, data, ocp.split(res.x), status, iterations=res.info.iter,
                          setup_time_s=self.setup_time_s, solve_time_s=elapsed, backend=self.backend,
                          multipliers=mu, message=f"osqp: {res.info.status}")
        self._last = (out, np.array(res.x), np.array(res.y))
        return out
