r"""The ``"banded"`` backend: an exact primal-dual active-set method on the banded KKT system.

Each iteration solves the equality-constrained QP of the current active set with one band LU
(:class:`~nnilc_opt.qp.banded_kkt.BandedKKT`) and updates the active set from the multipliers
and the constraint values (Hintermüller, Ito & Kunisch, SIAM J. Optim. 13(3), 2002).  PDAS is
only locally convergent for general constraint rows, so a cold start or a failed warm start
goes through a crossover (active set and multipliers read from a ``casadi-piqp`` solve,
finished by a proximal augmented-Lagrangian active-set loop on the same band LU), and only if
that fails too is the piqp answer returned (``result.backend`` says so).  Every answer is
certified by the independent KKT check (:func:`~nnilc_opt.qp.certificate.kkt_residuals`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ..errors import ConfigError, SolverError
from .banded_kkt import BandedKKT
from .casadi import CasadiSolver
from .certificate import kkt_residuals, make_result
from .osqp import OSQPSolver
from .problem import QPData, QPResult, QPStructure, check_compatible, constraint_values, simulate_states

__all__ = ["BandedPDASSolver", "BUDGET_NOTE", "pdas_update", "exact_line_search", "active_set_from_primal_dual", "fixed_rows"]

#: PDAS gives up after this many iterations without reducing its number of active-set
#: changes below the best so far (it cycles on chains of coupled rows, e.g. slew limits)
_PDAS_STALL = 3
_CROSSOVER_LABEL = "crossover (augmented-Lagrangian active set) from casadi-piqp"
_SKIP_NOTE = "warm PDAS failed on the warm start's own solve: cold PDAS, then the crossover"
#: Iterations of the cold PDAS tried after a failed warm one (both measured rescues took 1; on the
#: slew-limited QPs, where it fails, more would only add work before the crossover)
_COLD_RETRY = 2
#: The message of a solve that spent its work budget (``max_factorizations``) without an answer
BUDGET_NOTE = "no answer within the work budget"


def pdas_update(S: np.ndarray, mu: np.ndarray, g: np.ndarray, data: QPData, eq: np.ndarray,
                tol_p: np.ndarray) -> np.ndarray:
    r"""Hintermüller-Ito-Kunisch active-set update (with the constant :math:`c \to \infty`).

    Upper bound active where :math:`\mu + c (g - h) > 0`, lower where
    :math:`\mu + c (g - \ell) < 0`.  With ``mu = 0`` on the inactive set and ``g`` on its
    bound on the active set, and ``c`` large, this keeps an active row while its multiplier
    has the right sign (else frees it) and activates an inactive row that is violated by
    more than ``tol_p``.  Equality rows (``lo == hi``) stay active.
    """
    with np.errstate(invalid="ignore"):
        up = np.where(S == 1, mu > 0, (S == 0) & (g > data.hi + tol_p))
        low = np.where(S == -1, mu < 0, (S == 0) & (g < data.lo - tol_p))
    S_new = np.where(up, 1, np.where(low, -1, 0)).astype(np.int8)
    S_new[eq] = 1
    return S_new


def exact_line_search(a0: float, a1: float, sigma: np.ndarray, dg: np.ndarray, eh: np.ndarray,
                      el: np.ndarray) -> float:
    r"""Minimizer ``t > 0`` of the convex piecewise quadratic :math:`\varphi(u + t d)` of :meth:`BandedPDASSolver._alm`.

    .. math::

        \varphi'(t) = a_0 + a_1 t + \sum_i \sigma_i\, \Delta g_i
            \big(\max(e^h_i + t \Delta g_i, 0) + \min(e^\ell_i + t \Delta g_i, 0)\big)

    is non-decreasing and piecewise linear, with breakpoints where a row enters or leaves its
    bound; sort them and walk (``O(M log M)`` for ``M`` rows).  Returns 0 when
    :math:`\varphi'(0) \ge 0`.
    """
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        sd2 = sigma * dg * dg
        psi = np.maximum(eh, 0.0) + np.minimum(el, 0.0)
        v0 = a0 + float(np.sum(np.where(np.isfinite(psi), sigma * dg * psi, 0.0)))
        if not v0 < 0:
            return 0.0
        s0 = a1 + float(np.sum(np.where((eh > 0) | (el < 0), sd2, 0.0)))
        th, tl = -eh / dg, -el / dg
        nz = dg != 0
        mh = nz & np.isfinite(th) & (th > 0)
        ml = nz & np.isfinite(tl) & (tl > 0)
    # crossing an upper breakpoint switches the row on when dg > 0 (off when dg < 0); lower: reverse
    T = np.concatenate([th[mh], tl[ml]])
    D = np.concatenate([np.where(dg[mh] > 0, sd2[mh], -sd2[mh]), np.where(dg[ml] < 0, sd2[ml], -sd2[ml])])
    order = np.argsort(T, kind="stable")
    T, D = T[order], D[order]
    slopes = s0 + np.concatenate([[0.0], np.cumsum(D)])  # slope on [Tp[j], Tp[j+1])
    Tp = np.concatenate([[0.0], T])
    vals = v0 + np.concatenate([[0.0], np.cumsum(slopes[:-1] * np.diff(Tp))])  # phi'(Tp[j])
    hit = vals >= 0
    k = (int(np.argmax(hit)) if hit.any() else vals.size) - 1
    if slopes[k] <= 0:
        return float(Tp[k])
    return float(Tp[k] - vals[k] / slopes[k])


def active_set_from_primal_dual(structure: QPStructure, data: QPData, w: np.ndarray, mu: np.ndarray) -> np.ndarray:
    r"""Active set of an approximate (interior-point) primal-dual pair.

    Row ``(k, i)`` is taken as upper-active when ``mu > 0`` and the multiplier is larger
    than the slack in normalized units, :math:`\mu / \lVert\mu\rVert_\infty > (h - g) / (1 + \lVert g\rVert_\infty)`,
    and lower-active likewise; the standard indicator for interior-point iterates.
    """
    S = np.zeros((structure.N, structure.c), dtype=np.int8)
    if structure.c == 0 or mu is None or not np.all(np.isfinite(mu)) or not np.all(np.isfinite(w)):
        return S
    g = constraint_values(structure, simulate_states(structure, w), w)
    top = float(np.max(np.abs(mu)))
    if top == 0:
        return S
    gs = 1.0 + float(np.max(np.abs(g)))
    with np.errstate(invalid="ignore"):
        S[(mu > 0) & (mu / top > (data.hi - g) / gs)] = 1
        S[(mu < 0) & (-mu / top > (g - data.lo) / gs)] = -1
    return S


def fixed_rows(structure: QPStructure) -> np.ndarray:
    """Constraint rows that no input can move: ``k = 0`` rows with ``D_c = 0`` (fixed by
    ``x_0``) and identically zero rows; shape ``(N, c)``."""
    st = structure
    fixed = np.zeros((st.N, st.c), dtype=bool)
    if st.c:
        fixed[0] = st.Dc == 0
        fixed[:, np.all(st.Cc == 0, axis=1) & (st.Dc == 0)] = True
    return fixed


#: Least uniform violation (relative to 1 + the largest finite bound) above which the phase-1 LP
#: (:func:`~nnilc_opt.qp.feasibility.least_violation`) reports a QP infeasible (HiGHS solves to ~1e-7).
_PHASE1_TOL = 1e-6


class BandedPDASSolver:
    r"""Exact primal-dual active-set solver on the banded KKT system.

    Each iteration solves the equality-constrained QP of the current active set with one
    LAPACK band LU (``dgbtrf``/``dgbtrs``, cost ``O(N m b^2)``), then updates the active
    set from the multipliers and the constraint values (Hintermüller, Ito & Kunisch,
    "The primal-dual active set strategy as a semismooth Newton method", SIAM J. Optim.
    13(3):865-888, 2002).  It stops when the active set repeats, then verifies the KKT
    conditions independently (:func:`kkt_residuals`) to ``kkt_tol``.

    Strategy per solve:

    1. *Warm* (``warm_start`` has multipliers): PDAS from the previous active set, at most
       ``max_iter`` iterations.  *Cold*: PDAS from the empty set, at most ``cold_iter``
       iterations (PDAS is only locally convergent for general constraint rows: cold on the
       realistic rig problem at ``r <= 1e-3`` it cycles, see the module report).
    2. If that cycles, stalls or fails verification: *crossover* -- solve with
       ``casadi-piqp`` (``eps_abs = 1e-9``), read its active set
       (:func:`active_set_from_primal_dual`) and its multipliers, and finish with the
       proximal augmented-Lagrangian active-set loop :meth:`_alm` on the same band LU
       (1-3 factorizations on the slew-limited QPs), verified again.  Its multipliers keep
       their signs, so dependent active rows (a slew row and the limit rows of its chain,
       where the split of the multipliers is not unique) get a valid split; the PDAS
       crossover it replaces cycled on that split (measured: 2 of 3 slew-limited QPs at
       +-0.8 V, N = 1500, fell back to PIQP; now none).  The answer is still the banded,
       exact one.  A looser piqp seed (1e-7 and above) does not work: the finishing loop
       then needs more than 40 factorizations on those QPs.
    3. Last resort (``fallback=True``): the ``casadi-piqp`` answer at tight tolerance,
       with ``backend = "casadi-piqp"`` in the result.  Infeasibility is reported from
       piqp's certificate, or, when piqp only runs out of iterations, from OSQP's
       (status ``"infeasible"``, ``backend = "osqp"``).  Rows fixed by ``x0`` that violate
       their bounds are reported infeasible before any solve.
    """

    DEFAULTS: dict[str, Any] = {"max_iter": 25, "cold_iter": 6, "kkt_tol": 1e-7, "fallback": True,
                                "dual_reg": 1e-10, "refine": 30}
    backend = "banded"

    def __init__(self, structure: QPStructure, *, max_iter: int = 25, cold_iter: int = 6, kkt_tol: float = 1e-7,
                 fallback: bool = True, dual_reg: float = 1e-10, refine: int = 30) -> None:
        t0 = time.perf_counter()
        for name, val in (("max_iter", max_iter), ("cold_iter", cold_iter)):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
                raise ConfigError(f"{name} must be a positive integer, got {val!r}")
        if isinstance(kkt_tol, bool) or not isinstance(kkt_tol, (int, float)) or not kkt_tol > 0:
            raise ConfigError(f"kkt_tol must be a positive float, got {kkt_tol!r}")
        if isinstance(dual_reg, bool) or not isinstance(dual_reg, (int, float)) or not 0 <= dual_reg < 1e-2:
            raise ConfigError(f"dual_reg must be a float in [0, 1e-2) (0 = exact LU), got {dual_reg!r}")
        if isinstance(refine, bool) or not isinstance(refine, (int, np.integer)) or refine < 0:
            raise ConfigError(f"refine must be a non-negative integer, got {refine!r}")
        self.structure = structure
        self.max_iter = int(max_iter)
        self.cold_iter = int(cold_iter)
        self.kkt_tol = float(kkt_tol)
        self.fallback = bool(fallback)
        self.dual_reg = float(dual_reg)
        self.refine = int(refine)
        self._solves = 0
        self.kkt = BandedKKT(structure)
        self._fixed = fixed_rows(structure)
        _ = structure.scan_forward, structure.scan_adjoint
        self._iterate: np.ndarray | None = None  # the last PDAS iterate of the current solve
        self._piqp: CasadiSolver | None = None
        self._osqp: OSQPSolver | None = None
        self.setup_time_s = time.perf_counter() - t0

    def _piqp_solver(self) -> CasadiSolver:
        if self._piqp is None:
            self._piqp = CasadiSolver(self.structure, "piqp", **CasadiSolver.DEFAULTS["piqp"])
        return self._piqp

    def initial_active_set(self, data: QPData, warm_start: QPResult | None) -> np.ndarray | None:
        """Active set ``S (N, c)`` in {-1, 0, +1} from a previous result, or ``None`` without one.

        A banded result has exact zeros off its active set: the signs of its multipliers
        are the active set.  Any other result is read with :func:`active_set_from_primal_dual`.
        """
        st = self.structure
        if warm_start is None or warm_start.multipliers is None or warm_start.multipliers.shape != (st.N, st.c):
            return None
        mu = warm_start.multipliers
        if not np.all(np.isfinite(mu)):
            return None
        if warm_start.backend == self.backend:
            S = np.sign(mu).astype(np.int8)
        else:
            S = active_set_from_primal_dual(st, data, warm_start.w, mu)
        return self._admissible(S, data)

    def _admissible(self, S: np.ndarray, data: QPData) -> np.ndarray:
        S = S.copy()
        S[(S > 0) & ~np.isfinite(data.hi)] = 0
        S[(S < 0) & ~np.isfinite(data.lo)] = 0
        S[data.lo == data.hi] = 1
        S[self._fixed] = 0
        return S

    def solve(self, data: QPData, warm_start: QPResult | None = None, *,
              max_factorizations: int | None = None) -> QPResult:
        """Solve one QP; see the class docstring.

        ``max_factorizations`` bounds the work of this solve (band LU factorizations, PDAS
        iterations and crossover factorizations alike; deterministic, unlike a wall-time limit):
        within it only the PDAS attempts run (warm, then cold), the interior-point crossover
        (unbounded: 0.2-1.7 s at N = 6000) never does, and a solve that needs more returns status
        ``"max_iter"`` with :data:`BUDGET_NOTE` in its message.  ``None`` (default): no bound.
        """
        check_compatible(self.structure, data)
        if max_factorizations is not None and (isinstance(max_factorizations, bool) or not isinstance(
                max_factorizations, (int, np.integer)) or max_factorizations < 1):
            raise ConfigError(f"max_factorizations must be a positive integer or None, got {max_factorizations!r}")
        t0 = time.perf_counter()
        st = self.structure
        if np.any(self._fixed):
            # rows no input can move (fixed by x0): infeasible if they violate their bounds
            g_fixed = constraint_values(st, simulate_states(st, np.zeros(st.N)), np.zeros(st.N))
            with np.errstate(invalid="ignore"):
                bad = self._fixed & ((g_fixed > data.hi + 1e-9 * (1 + np.abs(g_fixed)))
                                     | (g_fixed < data.lo - 1e-9 * (1 + np.abs(g_fixed))))
            if np.any(bad):
                k, i = np.argwhere(bad)[0]
                return make_result(st, data, None, "infeasible", iterations=0, setup_time_s=self.setup_time_s,
                                   solve_time_s=time.perf_counter() - t0, backend=self.backend,
                                   message=f"row {i} at sample {k} is fixed by x0 at {g_fixed[k, i]:.6g}, "
                                           f"outside [{data.lo[k, i]:.6g}, {data.hi[k, i]:.6g}]")
        prep = self.kkt.prepare(data)
        self._iterate = None
        S0 = self.initial_active_set(data, warm_start)
        cap = self.max_iter
        # a cold PDAS after a failed warm one is a different attempt only from a non-empty warm set
        retry_cold = S0 is not None and bool(np.any(S0 != 0))
        if S0 is None:
            S0 = self._admissible(np.zeros((st.N, st.c), dtype=np.int8), data)
            cap = self.cold_iter
        total = 0
        notes = []

        def certified(w, mu, it: int, reason: str, label: str, unit: str) -> QPResult | None:
            # an answer is used only with its KKT certificate on the original problem
            if w is not None:
                x = simulate_states(st, w)
                res = kkt_residuals(st, data, w, mu, x=x)
                if res.max <= self.kkt_tol:
                    return make_result(st, data, w, "optimal", iterations=total, setup_time_s=self.setup_time_s,
                                       solve_time_s=time.perf_counter() - t0, backend=self.backend,
                                       multipliers=mu, kkt=res.max, message="; ".join(notes + [label]), x=x)
                reason = (f"KKT check failed after {it} {unit} (primal {res.primal:.1e}, dual {res.dual_sign:.1e}, "
                          f"compl. {res.complementarity:.1e}, stat. {res.stationarity:.1e})")
            notes.append(f"{label}: {reason}")
            return None

        def attempt(S: np.ndarray, cap: int, label: str, stall: int | None = _PDAS_STALL) -> QPResult | None:
            nonlocal total
            w, mu, it, reason = self._pdas(prep, data, S, cap, stall)
            total += it
            return certified(w, mu, it, reason, label, "iterations")

        def finish(S: np.ndarray, y: np.ndarray, label: str) -> QPResult | None:
            # the augmented-Lagrangian active-set loop from a primal-dual estimate: its
            # multipliers keep their signs, so dependent active rows get a valid split
            nonlocal total
            w, mu, it, reason = self._alm(prep, data, S, y, self.max_iter)
            total += it
            return certified(w, mu, it, reason, label, "factorizations")

        # a warm start whose own warm PDAS failed (PDAS wanders on that problem family, e.g.
        # slew-limited commands, where consecutive trials' active sets differ in ~500 of 1000
        # rows) goes to a cold PDAS, then the crossover: another warm attempt would likely fail
        # again after 4-9 iterations. Only for one solve: from a crossover answer, warm PDAS is tried
        # again (a skip that carried on forever made every later solve pay the piqp crossover,
        # 0.13 s against 0.02-0.04 s for a warm PDAS of 1-3 iterations: constrained NOILC on the
        # Fig. 10 task, N = 6000, 8.4 s -> 3.9 s per 30-trial campaign, the same answers). Not
        # when the cold PDAS rescued the failed warm one: the warm start is then a PDAS answer
        skip = (self.fallback and warm_start is not None and warm_start.backend == self.backend
                and "warm PDAS: " in warm_start.message and _CROSSOVER_LABEL in warm_start.message)
        budget = math.inf if max_factorizations is None else int(max_factorizations)
        if skip:
            notes.append(_SKIP_NOTE)
            out = None
        else:
            out = attempt(S0, int(min(cap, budget)), "warm PDAS" if cap == self.max_iter else "cold PDAS")
        if out is not None:
            return out
        if (retry_cold or skip) and budget - total >= 1:
            # a failed (or skipped) warm start: PDAS from the empty set before the crossover. Measured on
            # the shipped constrained campaign (N = 6000, wdu = 1e-4): the warm PDAS of its last update
            # stalled after 4 iterations and the crossover's piqp ran to max_iter (1.6-4.3 s), where the
            # cold PDAS solves the same QP in 1 iteration; a skipped warm start cost a 0.26 s crossover
            # that the cold PDAS does in 1
            out = attempt(self._admissible(np.zeros((st.N, st.c), dtype=np.int8), data),
                          int(min(self.cold_iter, _COLD_RETRY, budget - total)), "cold PDAS")
            if out is not None:
                return out
        if max_factorizations is not None:
            # w: the last PDAS iterate (the minimizer on its active set, not feasible in general), a
            # direction for a caller's bounded fallback; status "max_iter" says it is no answer
            notes.append(f"{BUDGET_NOTE} of {max_factorizations} factorizations (no crossover)")
            it_w = self._iterate if self._iterate is not None and np.all(np.isfinite(self._iterate)) else None
            return make_result(st, data, it_w, "max_iter", iterations=total, setup_time_s=self.setup_time_s,
                               solve_time_s=time.perf_counter() - t0, backend=self.backend, message="; ".join(notes))
        if not self.fallback:
            return make_result(st, data, None, "max_iter" if "max_iter" in notes[-1] else "failed",
                               iterations=total, setup_time_s=self.setup_time_s,
                               solve_time_s=time.perf_counter() - t0, backend=self.backend, message="; ".join(notes))
        ref = self._piqp_solver().solve(data)
        if ref.status == "infeasible":
            return self._wrap(ref, total, t0, notes)
        if np.all(np.isfinite(ref.w)) and ref.multipliers is not None:
            # (also from an iterate piqp stopped at max_iter: the PDAS answer is certified anyway)
            # crossover: the active set of the interior-point answer, then exact PDAS steps.  At
            # eps_abs = 1e-9 the identification also holds on long chains of coupled rows (slew
            # limits), which a looser answer (1e-6/1e-7) misidentifies; piqp costs about the same
            S = self._admissible(active_set_from_primal_dual(st, data, ref.w, ref.multipliers), data)
            out = finish(S, ref.multipliers, _CROSSOVER_LABEL)
            if out is not None:
                return out
        if ref.status != "optimal":
            # piqp (through casadi) does not always certify infeasibility; OSQP does
            if self._osqp is None:
                self._osqp = OSQPSolver(st, **{**OSQPSolver.DEFAULTS, "eps_abs": 1e-6, "eps_rel": 1e-6,
                                               "max_iter": 20000})
            check = self._osqp.solve(data)
            if check.status == "infeasible":
                notes.append(f"casadi-piqp: {ref.message}")
                return self._wrap(check, total, t0, notes)
            # neither certified it: the phase-1 LP tells an infeasible QP from a hard one
            from .feasibility import least_violation

            t = least_violation(st, data)
            fin = np.concatenate([data.lo[np.isfinite(data.lo)], data.hi[np.isfinite(data.hi)]])
            if t is not None and t > _PHASE1_TOL * (1.0 + float(np.max(np.abs(fin), initial=0.0))):
                notes.append(f"casadi-piqp: {ref.message}; osqp: {check.status}")
                return make_result(st, data, None, "infeasible", iterations=total + ref.iterations,
                                   setup_time_s=self.setup_time_s, solve_time_s=time.perf_counter() - t0,
                                   backend=self.backend, message="; ".join(
                                       notes + [f"phase-1 LP: every input violates a constraint row by at least {t:.3g}"]))
        return self._wrap(ref, total, t0, notes)

    def _wrap(self, fb: QPResult, it: int, t0: float, notes: list[str]) -> QPResult:
        setup = self.setup_time_s + (self._piqp.setup_time_s if self._piqp is not None else 0.0)
        return QPResult(
            w=fb.w, x=fb.x, status=fb.status, objective=fb.objective, max_violation=fb.max_violation,
            iterations=it + fb.iterations, setup_time_s=setup, solve_time_s=time.perf_counter() - t0,
            backend=fb.backend, kkt_residual=fb.kkt_residual, multipliers=fb.multipliers,
            message="; ".join(notes + [f"fallback {fb.message}"]),
        )

    def _pdas(self, prep: dict[str, Any], data: QPData, S: np.ndarray, cap: int, stall: int | None = _PDAS_STALL):
        st = self.structure
        kkt = self.kkt
        eq = (data.lo == data.hi) & ~self._fixed
        tol_p = 1e-10 * (1.0 + np.where(np.isfinite(data.hi), np.abs(data.hi), 0.0)
                         + np.where(np.isfinite(data.lo), np.abs(data.lo), 0.0))
        seen = {S.tobytes()}
        w = mu = None
        fewest, stalled = S.size + 1, 0
        for it in range(1, cap + 1):
            sol = kkt.solve(prep, S, data, reg=self.dual_reg, mu_init=mu, refine=self.refine)
            if sol.info != 0:
                return None, None, it, f"band LU singular (LAPACK info {sol.info}) at iteration {it}"
            w, x, mu = sol.w, sol.x, sol.mu
            self._solves += sol.solves
            self._iterate = w
            if st.c == 0:
                return w, mu, it, ""
            g = x @ st.Cc.T + w[:, None] * st.Dc[None, :]
            S_new = pdas_update(S, mu, g, data, eq, tol_p)
            S_new[self._fixed] = 0
            if np.array_equal(S_new, S):
                return w, mu, it, ""
            key = S_new.tobytes()
            if key in seen:
                return None, None, it, f"active set cycled at iteration {it}"
            seen.add(key)
            changes = int(np.count_nonzero(S_new != S))
            if changes < fewest:
                fewest, stalled = changes, 0
            else:
                stalled += 1
                if stall is not None and stalled >= stall:
                    return None, None, it, (f"no progress at iteration {it} (the active set still changes in {changes} "
                                            f"rows, at best {fewest})")
            S = S_new
        return None, None, cap, f"max_iter = {cap} reached"

    def _alm(self, prep: dict[str, Any], data: QPData, S0: np.ndarray, y0: np.ndarray, cap: int):
        r"""Proximal augmented-Lagrangian active-set loop around the regularized band LU.

        With :math:`\sigma_i = d_i^2/\delta` (``delta = dual_reg``, ``d_i`` the row scaling) and
        multiplier estimate ``y``, the inner problem

        .. math::

            \min_{u:\,Eu = e}\; \varphi(u) = f(u) + \sum_i \tfrac{\sigma_i}{2}
                \operatorname{dist}^2\!\big(G_i u + y_i/\sigma_i,\, [\ell_i, h_i]\big)

        is strongly convex and piecewise quadratic; it is minimized by semismooth Newton
        steps (one :meth:`BandedKKT.factor` per active set, the active set being the rows
        with :math:`G_i u + y_i/\sigma_i \notin [\ell_i, h_i]`) with an exact line search on
        :math:`\varphi` (Hintermüller, Ito & Kunisch 2002; Hermans, Themelis & Patrinos,
        "QPALM", Math. Prog. Comp. 14, 2022), and the outer update
        :math:`y \leftarrow \sigma (G u + y/\sigma - \Pi_{[\ell,h]}(G u + y/\sigma))` is the
        proximal point method on the dual (Rockafellar, Math. Oper. Res. 1(2), 1976).  With
        an unchanged active set the outer update only needs a new right-hand side on the
        same LU.  The multipliers it returns have the sign of their bound *by construction*
        (:math:`\mu_i = \sigma_i \,\psi_i \ge 0` on an upper bound), so dependent active rows
        (a slew row and the limit rows of its chain) get a sign-consistent split, which a
        fixed-active-set solve does not guarantee.  Stops when the active set is stable and
        the active rows are met to :math:`10^{-15}(1 + |b|)`.

        Returns ``(w, mu, factorizations, reason)`` (``w = mu = None`` with a reason on failure).
        """
        st, kkt = self.structure, self.kkt
        # (dual_reg = 0 asks for exact LUs in PDAS; the augmented Lagrangian needs delta > 0)
        delta = self.dual_reg if self.dual_reg > 0 else float(self.DEFAULTS["dual_reg"])
        sigma = np.broadcast_to((prep["d"][kkt.imu] ** 2 / delta)[None, :], (st.N, st.c))
        fixed = self._fixed
        lo, hi = data.lo, data.hi
        with np.errstate(invalid="ignore"):
            span = hi - lo
        eqm = (lo == hi) & ~fixed
        Cc, Dc, Cz, Dz = st.Cc, st.Dc, st.Cz, st.Dz
        y = np.where(S0 == 0, 0.0, y0)

        def gaps(S, mu, g, y):
            # g - h and g - l; on the rows of S exactly from the linear system: g - b = (mu - y) / sigma
            with np.errstate(invalid="ignore"):
                r = (mu - y) / sigma
                gh = np.where(S > 0, r, np.where(S < 0, r - span, g - hi))
                gl = np.where(S > 0, r + span, np.where(S < 0, r, g - lo))
            return np.where(fixed, -np.inf, gh), np.where(fixed, np.inf, gl)

        def active(eh, el):
            S = np.zeros(eh.shape, np.int8)
            S[eh > 0] = 1
            S[el < 0] = -1
            S[eqm] = np.where(el[eqm] < 0, -1, 1)
            return S

        S = S0.copy()
        fac = kkt.factor(prep, S, delta)
        sol = kkt.backsolve(prep, fac, S, data, y, delta) if fac[2] == 0 else None
        if sol is None:
            return None, None, 1, f"band LU failed (LAPACK info {fac[2]})"
        w, x, mu = sol
        nfac, nsolve = 1, 1
        g = x @ Cc.T + w[:, None] * Dc[None, :]
        gh, gl = gaps(S, mu, g, y)
        scale = 1.0 + float(np.max(np.abs(np.where(np.isfinite(hi), hi, 0.0)), initial=0.0)
                            + np.max(np.abs(np.where(np.isfinite(lo), lo, 0.0)), initial=0.0))
        while True:
            Sn = active(gh + y / sigma, gl + y / sigma)
            if np.array_equal(Sn, S):
                # inner minimum reached: stop, or the outer (multiplier) update on the same LU
                r = float(np.max(np.where(S != 0, np.abs(mu - y) / sigma, 0.0), initial=0.0))
                if r <= 1e-15 * scale:
                    return w, mu, nfac, ""
                if nsolve >= 4 * cap:
                    return None, None, nfac, f"{nsolve} solves without meeting the active rows (residual {r:.1e})"
                y = mu
                Sn = active(gh + y / sigma, gl + y / sigma)
            if not np.array_equal(Sn, S):
                if nfac >= cap:
                    return None, None, nfac, f"max_iter = {cap} reached"
                S = Sn
                fac = kkt.factor(prep, S, delta)
                nfac += 1
                if fac[2] != 0:
                    return None, None, nfac, f"band LU failed (LAPACK info {fac[2]})"
            sol = kkt.backsolve(prep, fac, S, data, y, delta)
            nsolve += 1
            if sol is None:
                return None, None, nfac, "band solve failed"
            wN, xN, muN = sol
            gN = xN @ Cc.T + wN[:, None] * Dc[None, :]
            ghN, glN = gaps(S, muN, gN, y)
            if np.array_equal(active(ghN + y / sigma, glN + y / sigma), S):
                w, x, mu, g, gh, gl = wN, xN, muN, gN, ghN, glN
                continue
            # the full step leaves the pieces of phi it was computed on: exact line search
            dw, dx, dg = wN - w, xN - x, gN - g
            z = x @ Cz.T + w[:, None] * Dz[None, :]
            dz = dx @ Cz.T + dw[:, None] * Dz[None, :]
            a0 = float(np.sum(data.Wz * (z - data.zref) * dz) + np.sum((data.Ww * w + data.cw) * dw))
            a1 = float(np.sum(data.Wz * dz**2) + np.sum(data.Ww * dw**2))
            t = exact_line_search(a0, a1, sigma, dg, gh + y / sigma, gl + y / sigma)
            if not (t > 0 and math.isfinite(t)):
                return None, None, nfac, f"line search found no decrease (t = {t:.3g})"
            w, x, g = w + t * dw, x + t * dx, g + t * dg
            gh, gl = gh + t * dg, gl + t * dg
            eh, el = gh + y / sigma, gl + y / sigma
            mu = np.where(fixed, 0.0, sigma * (np.maximum(eh, 0.0) + np.minimum(el, 0.0)))

    def solve_active_set(self, data: QPData, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Solve the equality-constrained QP of a fixed active set ``S``; returns ``(w, mu)``.

        With ``S = 0`` everywhere this is the unconstrained problem on the same banded KKT.
        """
        check_compatible(self.structure, data)
        S = np.asarray(S, dtype=np.int8).reshape(self.structure.N, self.structure.c)
        sol = self.kkt.solve(self.kkt.prepare(data), S, data, reg=self.dual_reg, refine=self.refine)
        if sol.info != 0:
            raise SolverError(f"band LU of the KKT system is singular (LAPACK info {sol.info})")
        return sol.w, sol.mu
