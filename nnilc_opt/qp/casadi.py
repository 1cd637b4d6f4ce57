"""The ``"casadi-piqp"`` and ``"casadi-hpipm"`` backends: ``casadi.conic`` on the sparse OCP form.

PIQP (Schwan, Jiang, Kuhn & Jones, "PIQP: a proximal interior-point quadratic programming
solver", IEEE CDC 2023) takes any sparsity and is the banded backend's crossover seed and last
resort; HPIPM (Frison & Diehl, IFAC 2020) gets the OCP structure options.  Interior-point
methods: no warm start.
"""

from __future__ import annotations

import time
from typing import Any, Literal

import numpy as np

from ..errors import SolverError
from .certificate import make_result
from .problem import QPData, QPResult, QPStructure, Status, check_compatible
from .sparse_ocp import SparseOCP

__all__ = ["CasadiSolver", "casadi_status"]


class CasadiSolver:
    """``casadi.conic`` on the sparse OCP formulation (``x_0`` fixed by ``lbx = ubx``).

    ``"piqp"`` takes any sparsity; ``"hpipm"`` gets the OCP structure options ``N``,
    ``nx``, ``nu``, ``ng`` (the variable order ``[x0 u0 x1 u1 ... xN]`` and row order
    ``[gap0 lincon0 gap1 ...]`` of :class:`SparseOCP` are the ones it requires).
    """

    DEFAULTS: dict[str, dict[str, Any]] = {
        "piqp": {"eps_abs": 1e-9, "eps_rel": 1e-10, "max_iter": 250},
        "hpipm": {"tol": 1e-6, "max_iter": 100, "inf": 1e8, "mode": "balance"},
    }

    def __init__(self, structure: QPStructure, plugin: Literal["piqp", "hpipm"], **options: Any) -> None:
        import casadi as ca

        t0 = time.perf_counter()
        self.structure = structure
        self.plugin = plugin
        self.backend = f"casadi-{plugin}"
        self._ca = ca
        self.ocp = ocp = SparseOCP(structure)
        Hpat, self._hperm = ocp.h_full
        self._Hsp = ca.Sparsity(ocp.nv, ocp.nv, Hpat.indptr.tolist(), Hpat.indices.tolist())
        A = ocp.A_con
        self._Asp = ca.Sparsity(ocp.m, ocp.nv, A.indptr.tolist(), A.indices.tolist())
        self._A_dm = ca.DM(self._Asp, A.data)
        N, n, c = structure.N, structure.n, structure.c
        if plugin == "piqp":
            opts = {"piqp": {"eps_abs": float(options["eps_abs"]), "eps_rel": float(options["eps_rel"]),
                             "max_iter": int(options["max_iter"]), "verbose": False}}
        else:
            opts = {"N": N, "nx": [n] * (N + 1), "nu": [1] * N + [0], "ng": [c] * N + [0], "inf": float(options["inf"]),
                    "hpipm": {"iter_max": int(options["max_iter"]), "res_g_max": float(options["tol"]),
                              "res_b_max": float(options["tol"]), "res_d_max": float(options["tol"]),
                              "res_m_max": float(options["tol"]), "mode": str(options["mode"]), "warm_start": 0}}
        opts["error_on_fail"] = False
        opts["print_time"] = False
        try:
            self.solver = ca.conic("ilc_qp", plugin, {"h": self._Hsp, "a": self._Asp}, opts)
        except Exception as err:  # noqa: BLE001 - casadi raises RuntimeError with its own text
            raise SolverError(f"casadi conic {plugin!r} set-up failed for this structure: {err}") from err
        lbx = -np.inf * np.ones(ocp.nv)
        ubx = np.inf * np.ones(ocp.nv)
        lbx[ocp.x_idx[0]] = ubx[ocp.x_idx[0]] = ocp.x0s
        self._lbx, self._ubx = lbx, ubx
        self.setup_time_s = time.perf_counter() - t0

    def solve(self, data: QPData, warm_start: QPResult | None = None) -> QPResult:
        """Pass ``H, g, lba, uba`` and solve; an interior-point method ignores ``warm_start``."""
        check_compatible(self.structure, data)
        st, ocp, ca = self.structure, self.ocp, self._ca
        t0 = time.perf_counter()
        try:
            H = ca.DM(self._Hsp, ocp.H_full_values(ocp.hessian_blocks(data)))
            lba, uba = ocp.bounds(data)
            sol = self.solver(h=H, g=ocp.gradient(data), a=self._A_dm, lba=lba, uba=uba, lbx=self._lbx, ubx=self._ubx)
            stats = self.solver.stats()
        except Exception as err:  # noqa: BLE001
            return make_result(st, data, None, "failed", iterations=0, setup_time_s=self.setup_time_s,
                               solve_time_s=time.perf_counter() - t0, backend=self.backend,
                               message=f"{self.backend}: {err}")
        elapsed = time.perf_counter() - t0
        rs = str(stats.get("return_status", ""))
        iters = max(int(stats.get("iter_count", 0) or 0), 0)  # casadi's piqp reports -1
        status = casadi_status(self.plugin, rs, bool(stats.get("success", False)))
        v = np.asarray(sol["x"]).ravel()
        if status == "infeasible" or not np.all(np.isfinite(v)):
            return make_result(st, data, None, status if status != "optimal" else "failed", iterations=iters,
                               setup_time_s=self.setup_time_s, solve_time_s=elapsed, backend=self.backend,
                               message=f"{self.backend}: {rs}")
        mu = np.asarray(sol["lam_a"]).ravel()[ocp.con_rows].reshape(st.N, st.c)
        return make_result(st, data, ocp.split(v), status, iterations=iters, setup_time_s=self.setup_time_s,
                           solve_time_s=elapsed, backend=self.backend, multipliers=mu, message=f"{self.backend}: {rs}")


def casadi_status(plugin: str, rs: str, success: bool) -> Status:
    """Map a casadi conic return status to :data:`Status` (HPIPM reports its integer code)."""
    low = rs.strip().lower()
    if plugin == "hpipm" and low.isdigit():
        # HPIPM: 0 success, 1 max iterations, 2 minimum step, 3 NaN, 4 inconsistent equalities
        return {"0": "optimal", "1": "max_iter", "4": "infeasible"}.get(low, "failed")
    if "infeas" in low:
        return "infeasible"
    if "max" in low and "iter" in low:
        return "max_iter"
    if success or low in ("solved", "success"):
        return "optimal"
    return "failed"
