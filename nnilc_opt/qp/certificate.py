r"""The independent check of an answer: constraint violation, KKT residuals, the result record.

Nothing here trusts a solver beyond the candidate ``(w, mu)``: the states are simulated from
``w`` with the exact recursion (:func:`~nnilc_opt.qp.problem.simulate_states`), the costate
from the exact backward recursion, and every residual is relative to the size of the terms
it sums.  For this convex QP the KKT conditions are sufficient for optimality, so an answer
whose residuals are below a tolerance is *certified* (Boyd & Vandenberghe, *Convex
Optimization*, Sec. 5.5.3).  :func:`make_result` builds every backend's :class:`QPResult`
from ``w`` alone (states, objective and violation recomputed).

Conventions: constraint multipliers ``mu`` (shape ``(N, c)``) are positive where the upper
bound is active and negative where the lower bound is active,

.. math::

    \mathcal L = f + \sum_k p_{k+1}^\top (A x_k + B w_k - x_{k+1})
        + \sum_k \mu_k^\top (C_c x_k + D_c w_k - b_k).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, SignalError
from .problem import (QPData, QPResult, QPStructure, Status, as_float_array, as_vector, check_compatible,
                      constraint_values, cost_outputs, objective, scan, simulate_states)

__all__ = ["KKTResiduals", "kkt_residuals", "verify_kkt", "check_solution", "violation", "make_result"]


@dataclass(frozen=True)
class KKTResiduals:
    r"""Relative KKT residuals of a candidate ``(w, mu)`` (all dimensionless).

    Attributes
    ----------
    primal : float
        ``max(g - hi, lo - g, 0) / (1 + max(||g||_inf, t))`` with ``g`` simulated from ``w``
        and ``t = max_k (|C_c| |x_k| + |D_c| |w_k|)`` the size of the terms that sum to
        ``g`` (the rounding floor of the simulation is ``eps t``; ``t ~ ||g||`` unless the
        terms cancel).
    dual_sign : float
        Largest ``|mu|`` (relative) pointing at an infinite bound.
    complementarity : float
        ``max_i min(|mu_i| / mu_scale, gap_i / (1 + max(||g||_inf, t)))``, the gap measured to the
        bound that the sign of ``mu_i`` selects (a wrong sign sees the far bound).
    stationarity : float
        ``||Ww w + cw + D_z^T Wz (z - zref) + B^T p_{+} + D_c^T mu||_inf`` over the largest
        of its terms, with the costate ``p`` from the exact backward recursion.
    """

    primal: float
    dual_sign: float
    complementarity: float
    stationarity: float

    @property
    def max(self) -> float:
        """Largest of the four residuals."""
        return max(self.primal, self.dual_sign, self.complementarity, self.stationarity)


def violation(g: np.ndarray, data: QPData) -> float:
    """Largest bound violation ``max(g - hi, lo - g, 0)`` of constraint values ``g`` ``(N, c)``."""
    if g.size == 0:
        return 0.0
    with np.errstate(invalid="ignore"):
        v = np.maximum(g - data.hi, data.lo - g)
    return float(max(0.0, np.max(v)))


def check_solution(structure: QPStructure, data: QPData, w: np.ndarray, tol: float = 0.0) -> float:
    r"""Largest constraint violation of ``w``, by simulating the states from ``w``.

    .. math:: v = \max_{k,i}\, \max(g_{k,i} - h_{k,i},\; \ell_{k,i} - g_{k,i},\; 0)

    Parameters
    ----------
    structure, data : QPStructure, QPData
    w : (N,) array_like
    tol : float, optional
        Rounding slack: a violation ``<= tol`` is reported as ``0.0``.

    Returns
    -------
    float
        Violation in the constraint rows' units (``inf`` if ``w`` is not finite).
    """
    check_compatible(structure, data)
    w = as_vector("w", w, structure.N, SignalError)
    if not np.all(np.isfinite(w)):
        return math.inf
    if tol < 0:
        raise ConfigError(f"tol must be >= 0, got {tol}")
    g = constraint_values(structure, simulate_states(structure, w), w)
    v = violation(g, data)
    return 0.0 if v <= tol else v


def kkt_residuals(structure: QPStructure, data: QPData, w: np.ndarray, mu: np.ndarray, *,
                  x: np.ndarray | None = None) -> KKTResiduals:
    r"""Relative KKT residuals of the candidate primal ``w`` and multipliers ``mu``.

    States are simulated from ``w`` and the costate from the exact backward recursion

    .. math::

        p_N = 0,\quad p_k = A^\top p_{k+1} + C_z^\top W^z_k (z_k - z^\mathrm{ref}_k) + C_c^\top \mu_k,

    so nothing is taken from a solver but ``(w, mu)``.  Stationarity in ``w_k`` reads
    :math:`W^w_k w_k + c^w_k + D_z^\top W^z_k (z_k - z^\mathrm{ref}_k) + B^\top p_{k+1} + D_c^\top \mu_k = 0`.
    For a convex QP these conditions (with primal feasibility, the sign of ``mu`` and
    complementarity) are sufficient for optimality.

    Parameters
    ----------
    structure, data : QPStructure, QPData
    w : (N,) array_like
    mu : (N, c) array_like
        Multipliers, positive on an active upper bound, negative on an active lower bound.
    x : (N+1, n) ndarray, optional
        ``simulate_states(structure, w)`` when the caller has it already (saves one simulation);
        never a solver's states.

    Returns
    -------
    KKTResiduals
    """
    check_compatible(structure, data)
    N, c = structure.N, structure.c
    w = as_vector("w", w, N, SignalError)
    mu = as_float_array("mu", mu, SignalError)
    if mu.ndim == 1 and c == 1:
        mu = mu.reshape(-1, 1)
    if mu.shape != (N, c):
        raise SignalError(f"mu must have shape ({N}, {c}), got {mu.shape}")
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(mu))):
        return KKTResiduals(math.inf, math.inf, math.inf, math.inf)
    if x is None:
        x = simulate_states(structure, w)
    g = constraint_values(structure, x, w)
    ez = data.Wz * (cost_outputs(structure, x, w) - data.zref)  # W (z - zref), (N, p)
    # scale: the largest stationarity term, or the cost gradient at w = 0 (the optimum may
    # fit zref so well that every term is tiny)
    if np.any(structure.x0):
        z_free = scan(structure.scan_forward, structure.x0, np.zeros((N, structure.n)))[:N] @ structure.Cz.T
    else:
        z_free = np.zeros_like(data.zref)
    ez0 = data.Wz * (z_free - data.zref)
    # adjoints, both at once: p_k = A' p_{k+1} + s_k, s_k = Cz' ez_k + Cc' mu_k, p_N = 0
    src = np.stack([ez @ structure.Cz + mu @ structure.Cc, ez0 @ structure.Cz], axis=2)
    rev = scan(structure.scan_adjoint, np.zeros((structure.n, 2)), src[::-1])  # rev[j] = p_{N-j}
    p_next = rev[N - 1::-1]  # p_{k+1}, k = 0..N-1, shape (N, n, 2)
    terms = [data.Ww * w, data.cw, ez @ structure.Dz, p_next[:, :, 0] @ structure.B, mu @ structure.Dc]
    stat = np.abs(sum(terms))
    grad0 = data.cw + ez0 @ structure.Dz + p_next[:, :, 1] @ structure.B
    tscale = max(max(float(np.max(np.abs(t))) for t in terms), float(np.max(np.abs(grad0))), 1e-300)
    stationarity = float(np.max(stat)) / tscale
    # scale of the constraint rows: their values, or the terms they sum, whichever is larger.
    # Simulating g from w rounds at eps * max_k (|C_c| |x_k| + |D_c w_k|), which exceeds
    # eps * |g| when the active rows force an unstable zero dynamics (terms ~1e8 for g ~ 0.3
    # in the property-test example seed=9, n=2, c=1, N=20, residual floor ~2e-8 absolute)
    gterm = (float(np.max(np.abs(x[:N]) @ np.abs(structure.Cc).T + np.abs(w)[:, None] * np.abs(structure.Dc)[None, :]))
             if g.size else 0.0)
    gscale = 1.0 + (max(float(np.max(np.abs(g))), gterm) if g.size else 0.0)
    primal = violation(g, data) / gscale
    if c == 0:
        return KKTResiduals(primal, 0.0, 0.0, stationarity)
    row_norm = float(np.max(np.abs(np.c_[structure.Cc, structure.Dc]))) or 1.0
    mu_scale = max(float(np.max(np.abs(mu))), tscale / row_norm, 1e-300)
    amu = np.abs(mu) / mu_scale
    with np.errstate(invalid="ignore"):
        gap = np.where(mu > 0, data.hi - g, np.where(mu < 0, g - data.lo, 0.0))
    gap = np.where(np.isnan(gap), np.inf, gap)
    infinite_side = ((mu > 0) & np.isinf(data.hi)) | ((mu < 0) & np.isinf(data.lo))
    dual_sign = float(np.max(np.where(infinite_side, amu, 0.0)))
    comp = float(np.max(np.minimum(amu, np.abs(gap) / gscale)))
    return KKTResiduals(primal, dual_sign, comp, stationarity)


def verify_kkt(structure: QPStructure, data: QPData, w: np.ndarray, mu: np.ndarray, tol: float = 1e-7) -> bool:
    """``True`` if every relative KKT residual of ``(w, mu)`` is ``<= tol`` (see :func:`kkt_residuals`)."""
    return kkt_residuals(structure, data, w, mu).max <= tol


def make_result(
    structure: QPStructure,
    data: QPData,
    w: np.ndarray | None,
    status: Status,
    *,
    iterations: int,
    setup_time_s: float,
    solve_time_s: float,
    backend: str,
    multipliers: np.ndarray | None = None,
    kkt: float | None = None,
    message: str = "",
    compute_kkt: bool = True,
    x: np.ndarray | None = None,
) -> QPResult:
    """Assemble a :class:`QPResult`, recomputing states, objective and violation from ``w``."""
    N, n = structure.N, structure.n
    if w is None or not np.all(np.isfinite(w)):
        return QPResult(
            w=np.full(N, np.nan), x=np.full((N + 1, n), np.nan), status=status if status != "optimal" else "failed",
            objective=math.nan, max_violation=math.inf, iterations=iterations, setup_time_s=setup_time_s,
            solve_time_s=solve_time_s, backend=backend, kkt_residual=None, multipliers=None, message=message,
        )
    w = np.array(w, dtype=float)
    if x is None:
        x = simulate_states(structure, w)
    g = constraint_values(structure, x, w)
    if multipliers is not None and kkt is None and compute_kkt:
        kkt = kkt_residuals(structure, data, w, multipliers, x=x).max
    return QPResult(
        w=w, x=x, status=status, objective=objective(structure, data, w, x), max_violation=violation(g, data),
        iterations=int(iterations), setup_time_s=setup_time_s, solve_time_s=solve_time_s, backend=backend,
        kkt_residual=kkt, multipliers=None if multipliers is None else np.array(multipliers, dtype=float),
        message=message,
    )
