r"""Structured quadratic programs of constrained norm-optimal ILC, and their solvers.

One trial of constrained norm-optimal ILC reduces to the QP

.. math::

    \min_{w, x}\; \sum_{k=0}^{N-1} \tfrac12 \lVert z_k - z^\mathrm{ref}_k \rVert^2_{W_k}
        + \tfrac12 r_k w_k^2 + q_k w_k
    \quad\text{s.t.}\quad
    x_{k+1} = A x_k + B w_k,\; x_0 = \bar x_0,\;
    z_k = C_z x_k + D_z w_k,\;
    \ell_k \le C_c x_k + D_c w_k \le h_k,

with a scalar input ``w`` (the learned signal), an ``n``-dimensional state, ``p`` cost
outputs and ``c`` constraint rows per sample.  The system matrices are time invariant
(:class:`QPStructure`); the signals change from trial to trial (:class:`QPData`).

Every backend keeps the states as variables, so its matrices are banded or sparse with
``O(N)`` non-zeros; no backend builds a dense ``N x N`` matrix, except the benchmark
baseline :func:`condensed_cvxpy_solve`.

Backends (``make_solver(structure, backend, **options)``):

``"banded"``
    Exact primal-dual active-set method (Hintermüller, Ito & Kunisch, SIAM J. Optim.
    13(3), 2002) on the KKT system kept in LAPACK band storage with a fixed dimension;
    the answer is certified by an independent KKT check.  PDAS is only locally
    convergent for general constraint rows, so a cold start or a failed warm start goes
    through a crossover (active set and multipliers read from a ``casadi-piqp`` solve,
    finished by a proximal augmented-Lagrangian active-set loop on the same band LU), and
    only if that fails too is the piqp answer returned (``result.backend`` says so).
``"osqp"``
    OSQP 1.x (ADMM), set up once, ``update(q=, l=, u=)`` per trial.
``"cvxpy"``
    The readable reference: cvxpy with Parameters, solved by Clarabel.
``"casadi-piqp"``, ``"casadi-hpipm"``
    ``casadi.conic`` with the sparse OCP structure.

Conventions: constraint multipliers ``mu`` (shape ``(N, c)``) are positive where the
upper bound is active and negative where the lower bound is active,

.. math::

    \mathcal L = f + \sum_k p_{k+1}^\top (A x_k + B w_k - x_{k+1})
        + \sum_k \mu_k^\top (C_c x_k + D_c w_k - b_k).

Units follow the caller: for the rig, ``w`` and ``z`` in mm and constraint rows in V.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal, Protocol, get_args

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

from .errors import ConfigError, SignalError, SolverError

__all__ = [
    "Backend",
    "Status",
    "BACKENDS",
    "DEFAULT_BACKEND",
    "QPStructure",
    "QPData",
    "QPResult",
    "KKTResiduals",
    "Solver",
    "make_solver",
    "simulate_states",
    "constraint_values",
    "cost_outputs",
    "objective",
    "check_solution",
    "kkt_residuals",
    "verify_kkt",
    "condensed_cvxpy_solve",
    "BandedPDASSolver",
    "OSQPSolver",
    "CvxpySolver",
    "CasadiSolver",
]

Backend = Literal["banded", "osqp", "cvxpy", "casadi-piqp", "casadi-hpipm"]
Status = Literal["optimal", "infeasible", "failed", "max_iter"]
BACKENDS: tuple[str, ...] = get_args(Backend)

#: Fastest exact backend by measurement (``nnilc_opt.qp_bench``, realistic rig problem,
#: ~35 % active, N = 6000, warm after a 1-5 % change of zref): banded 17-30 ms at
#: r = 1e-3 (piqp 200 ms, hpipm 240 ms, cvxpy/Clarabel 330 ms; OSQP 76 ms but only to
#: ~1e-3); at r = 1e-6, 30-80 ms, and ~0.3 s when PDAS needs the crossover.
#: Its answers are certified by the KKT check to ~1e-14.
DEFAULT_BACKEND: Backend = "banded"

_SCAN_BLOCK = 32  # block length of the chunked linear recursion in simulate_states
#: PDAS gives up after this many iterations without reducing its number of active-set
#: changes below the best so far (it cycles on chains of coupled rows, e.g. slew limits)
_PDAS_STALL = 3
_CROSSOVER_LABEL = "crossover (augmented-Lagrangian active set) from casadi-piqp"
_SKIP_NOTE = "warm PDAS failed on the warm start's own solve: crossover directly"


# ----------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------


def _to_float(name: str, value: Any, exc: type[Exception]) -> np.ndarray:
    if value is None:
        raise exc(f"{name} is required (got None)")
    if np.iscomplexobj(value):
        raise exc(f"{name} must be real, got a complex array")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise exc(f"{name} must be a real numeric array, got {type(value).__name__}") from None
    return arr


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


def _require_finite(name: str, arr: np.ndarray, exc: type[Exception]) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise exc(f"{name} must be finite; first non-finite entry at index {tuple(int(i) for i in bad)}")


def _vector(name: str, value: Any, length: int, exc: type[Exception], *, column_ok: bool = True) -> np.ndarray:
    """A length-``length`` vector; ``(length, 1)`` is accepted and flattened."""
    arr = _to_float(name, value, exc)
    if arr.ndim == 0 and length == 1:
        arr = arr.reshape(1)
    if column_ok and arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 1 or arr.shape[0] != length:
        raise exc(f"{name} must have shape ({length},), got {arr.shape}")
    return arr


# ----------------------------------------------------------------------------------
# problem description
# ----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class QPStructure:
    r"""The time-invariant part of the ILC QP: dynamics, outputs and horizon.

    .. math::

        x_{k+1} = A x_k + B w_k,\quad z_k = C_z x_k + D_z w_k,\quad
        g_k = C_c x_k + D_c w_k,\qquad k = 0, \dots, N-1,\; x_0 = \bar x_0 .

    Parameters
    ----------
    A : (n, n) array_like
        State matrix.
    B : (n,) array_like
        Input vector of the scalar input ``w`` (``(n, 1)`` accepted).
    Cz : (p, n) array_like
        Cost-output matrix (a 1-D ``(n,)`` row is read as ``p = 1``).
    Dz : (p,) array_like
        Cost-output feedthrough.
    Cc : (c, n) array_like
        Constraint-row matrix; ``c = 0`` (shape ``(0, n)``) means unconstrained.
    Dc : (c,) array_like
        Constraint-row feedthrough.
    N : int
        Horizon (number of inputs ``w_0 .. w_{N-1}``), ``N >= 2``.
    x0 : (n,) array_like, optional
        Initial state, zeros by default.

    Raises
    ------
    ConfigError
        Naming the field, on a wrong shape, a non-finite entry or a bad horizon.
    """

    A: np.ndarray
    B: np.ndarray
    Cz: np.ndarray
    Dz: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    N: int
    x0: np.ndarray | None = None

    def __post_init__(self) -> None:
        A = _to_float("A", self.A, ConfigError)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
            raise ConfigError(f"A must be a square (n, n) matrix with n >= 1, got shape {A.shape}")
        _require_finite("A", A, ConfigError)
        n = A.shape[0]
        B = _vector("B", self.B, n, ConfigError)
        _require_finite("B", B, ConfigError)
        Cz = _to_float("Cz", self.Cz, ConfigError)
        if Cz.ndim == 1:
            Cz = Cz.reshape(1, -1)
        if Cz.ndim != 2 or Cz.shape[1] != n or Cz.shape[0] < 1:
            raise ConfigError(f"Cz must have shape (p, {n}) with p >= 1, got {Cz.shape}")
        _require_finite("Cz", Cz, ConfigError)
        p = Cz.shape[0]
        Dz = _vector("Dz", self.Dz, p, ConfigError)
        _require_finite("Dz", Dz, ConfigError)
        Cc = _to_float("Cc", self.Cc, ConfigError)
        if Cc.ndim == 1 and Cc.shape[0] == n:
            Cc = Cc.reshape(1, -1)
        if Cc.ndim != 2 or Cc.shape[1] != n:
            raise ConfigError(f"Cc must have shape (c, {n}) (c = 0 allowed), got {Cc.shape}")
        _require_finite("Cc", Cc, ConfigError)
        c = Cc.shape[0]
        Dc = _to_float("Dc", self.Dc, ConfigError)
        if Dc.ndim == 0 and c == 1:
            Dc = Dc.reshape(1)
        if Dc.ndim == 2 and Dc.shape[1] == 1:
            Dc = Dc[:, 0]
        if Dc.ndim != 1 or Dc.shape[0] != c:
            raise ConfigError(f"Dc must have shape ({c},), got {Dc.shape}")
        _require_finite("Dc", Dc, ConfigError)
        N = self.N
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 2:
            raise ConfigError(f"N must be an integer >= 2, got {N!r}")
        x0 = np.zeros(n) if self.x0 is None else _vector("x0", self.x0, n, ConfigError)
        _require_finite("x0", x0, ConfigError)
        for name, arr in (("A", A), ("B", B), ("Cz", Cz), ("Dz", Dz), ("Cc", Cc), ("Dc", Dc), ("x0", x0)):
            object.__setattr__(self, name, _readonly(arr))
        object.__setattr__(self, "N", int(N))

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def p(self) -> int:
        """Number of cost outputs."""
        return self.Cz.shape[0]

    @property
    def c(self) -> int:
        """Number of constraint rows per sample."""
        return self.Cc.shape[0]

    @cached_property
    def _scan_forward(self) -> tuple[np.ndarray, np.ndarray]:
        return _scan_operators(self.A, _SCAN_BLOCK)

    @cached_property
    def _scan_adjoint(self) -> tuple[np.ndarray, np.ndarray]:
        return _scan_operators(self.A.T.copy(), _SCAN_BLOCK)

    @cached_property
    def state_scale(self) -> np.ndarray:
        r"""Diagonal state scaling ``s`` used by the sparse backends (``x = diag(s) x_s``).

        ``s_i`` is the root of the i-th diagonal entry of the discrete controllability
        Gramian of ``(A, B)`` over ``N`` samples, floored at ``1e-8`` of its largest entry,
        so that every scaled state answers a unit input with a unit-size response.
        """
        U = np.zeros((self.N, self.n))
        U[0] = self.B
        X = _scan(self._scan_forward, np.zeros(self.n), U)
        s = np.sqrt(np.sum(X**2, axis=0))
        top = float(np.max(s)) if np.max(s) > 0 else 1.0
        return _readonly(np.maximum(s, 1e-8 * top))


@dataclass(frozen=True, eq=False)
class QPData:
    r"""The per-trial signals of the ILC QP.

    Parameters
    ----------
    zref : (N, p) array_like
        Reference of the cost outputs (``(N,)`` read as ``p = 1``).
    Wz : (N, p) array_like or float
        Non-negative output weights (a scalar is broadcast).
    r : (N,) array_like or float
        Positive input weights (a scalar is broadcast).
    q : (N,) array_like or float
        Linear input cost (a scalar is broadcast).
    lo, hi : (N, c) array_like
        Bounds of the constraint rows, ``lo <= hi``; entries may be ``-inf`` / ``+inf``
        (``(N,)`` read as ``c = 1``).

    Raises
    ------
    SignalError
        Naming the field, on a shape mismatch, a non-finite entry (other than an
        infinite bound), ``lo > hi``, ``r <= 0`` or ``Wz < 0``.
    """

    zref: np.ndarray
    Wz: np.ndarray
    r: np.ndarray
    q: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        zref = _to_float("zref", self.zref, SignalError)
        if zref.ndim == 1:
            zref = zref.reshape(-1, 1)
        if zref.ndim != 2 or zref.shape[0] < 2 or zref.shape[1] < 1:
            raise SignalError(f"zref must have shape (N, p) with N >= 2, p >= 1, got {zref.shape}")
        _require_finite("zref", zref, SignalError)
        N, p = zref.shape
        Wz = _to_float("Wz", self.Wz, SignalError)
        if Wz.ndim == 0:
            Wz = np.full((N, p), float(Wz))
        elif Wz.ndim == 1 and p == 1:
            Wz = Wz.reshape(-1, 1)
        if Wz.shape != (N, p):
            raise SignalError(f"Wz must have shape ({N}, {p}) like zref (or be a scalar), got {Wz.shape}")
        _require_finite("Wz", Wz, SignalError)
        if np.any(Wz < 0):
            raise SignalError(f"Wz must be >= 0, got min {Wz.min():.3g}")
        r = _to_float("r", self.r, SignalError)
        if r.ndim == 0:
            r = np.full(N, float(r))
        r = _vector("r", r, N, SignalError)
        _require_finite("r", r, SignalError)
        if np.any(r <= 0):
            raise SignalError(f"r must be > 0 at every sample, got min {r.min():.3g}")
        q = _to_float("q", self.q, SignalError)
        if q.ndim == 0:
            q = np.full(N, float(q))
        q = _vector("q", q, N, SignalError)
        _require_finite("q", q, SignalError)
        bounds = []
        for name in ("lo", "hi"):
            b = _to_float(name, getattr(self, name), SignalError)
            if b.ndim == 1:
                b = b.reshape(-1, 1)
            if b.ndim != 2 or b.shape[0] != N:
                raise SignalError(f"{name} must have shape ({N}, c), got {b.shape}")
            if np.any(np.isnan(b)):
                raise SignalError(f"{name} must not contain NaN")
            bounds.append(b)
        lo, hi = bounds
        if lo.shape != hi.shape:
            raise SignalError(f"lo and hi must have the same shape, got lo {lo.shape} and hi {hi.shape}")
        if np.any(lo == np.inf):
            raise SignalError("lo must not be +inf")
        if np.any(hi == -np.inf):
            raise SignalError("hi must not be -inf")
        if np.any(lo > hi):
            k, i = np.argwhere(lo > hi)[0]
            raise SignalError(f"lo must be <= hi; lo[{k}, {i}] = {lo[k, i]:.6g} > hi[{k}, {i}] = {hi[k, i]:.6g}")
        for name, arr in (("zref", zref), ("Wz", Wz), ("r", r), ("q", q), ("lo", lo), ("hi", hi)):
            object.__setattr__(self, name, _readonly(arr))

    @property
    def N(self) -> int:
        """Horizon."""
        return self.zref.shape[0]


def _check_compatible(structure: QPStructure, data: QPData) -> None:
    if not isinstance(structure, QPStructure):
        raise ConfigError(f"structure must be a QPStructure, got {type(structure).__name__}")
    if not isinstance(data, QPData):
        raise SignalError(f"data must be a QPData, got {type(data).__name__}")
    if data.N != structure.N:
        raise SignalError(f"zref has N = {data.N} samples, but the structure has N = {structure.N}")
    if data.zref.shape[1] != structure.p:
        raise SignalError(f"zref has p = {data.zref.shape[1]} columns, but the structure has p = {structure.p} cost outputs")
    if data.lo.shape[1] != structure.c:
        raise SignalError(f"lo/hi have c = {data.lo.shape[1]} columns, but the structure has c = {structure.c} constraint rows")


@dataclass(frozen=True, eq=False)
class QPResult:
    """Solution of one QP.

    Attributes
    ----------
    w : (N,) ndarray
        Optimal input (NaN where the solver produced none, e.g. when infeasible).
    x : (N+1, n) ndarray
        States simulated from ``w`` (never taken from the solver).
    status : {"optimal", "infeasible", "failed", "max_iter"}
        ``"max_iter"`` also covers OSQP's "solved inaccurate" (iteration limit hit).
    objective : float
        Cost of ``w`` including the constant ``1/2 sum W zref^2``, recomputed.
    max_violation : float
        Largest bound violation of the simulated constraint rows (constraint units).
    iterations : int
        Solver iterations (PDAS iterations for ``"banded"``).
    setup_time_s, solve_time_s : float
        One-off set-up time of the solver object, and this solve's wall time.
    backend : str
        The backend that produced the answer (after a fallback, the fallback's name).
    kkt_residual : float or None
        Largest relative KKT residual (see :func:`kkt_residuals`) where multipliers exist.
    multipliers : (N, c) ndarray or None
        Constraint multipliers, positive on an active upper bound.
    message : str
        Free-text diagnostics (fallback reasons, solver status strings).
    """

    w: np.ndarray
    x: np.ndarray
    status: Status
    objective: float
    max_violation: float
    iterations: int
    setup_time_s: float
    solve_time_s: float
    backend: str
    kkt_residual: float | None = None
    multipliers: np.ndarray | None = None
    message: str = ""

    def __post_init__(self) -> None:
        if self.status not in get_args(Status):
            raise ConfigError(f"status must be one of {get_args(Status)}, got {self.status!r}")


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
        ``||r w + q + D_z^T W (z - zref) + B^T p_{+} + D_c^T mu||_inf`` over the largest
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


# ----------------------------------------------------------------------------------
# functional core: simulation, objective, KKT check
# ----------------------------------------------------------------------------------


def _scan_operators(A: np.ndarray, L: int) -> tuple[np.ndarray, np.ndarray]:
    """Powers ``A^1..A^L`` and the block-Toeplitz map of one chunk of inputs to its states."""
    n = A.shape[0]
    P = np.empty((L + 1, n, n))
    P[0] = np.eye(n)
    for j in range(1, L + 1):
        P[j] = A @ P[j - 1]
    # x_{s+j} = A^j x_s + sum_{i<j} A^{j-1-i} u_{s+i},  j = 1..L
    M = np.zeros((L, n, L, n))
    for j in range(1, L + 1):
        for i in range(j):
            M[j - 1, :, i, :] = P[j - 1 - i]
    return P[1:], M.reshape(L * n, L * n)


def _scan(ops: tuple[np.ndarray, np.ndarray], x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    r"""States of :math:`x_{k+1} = A x_k + u_k`, ``k = 0..N-1``; returns ``(N+1, n)``.

    ``U`` may carry a trailing batch axis, ``(N, n, r)`` with ``x0`` of shape ``(n, r)``.
    The recursion runs over chunks of ``L`` samples: inside a chunk the forced response is
    one matrix product with the block-Toeplitz chunk map, and only the chunk boundaries
    are propagated sequentially (``N / L`` small steps). Exact up to rounding.
    """
    Apow, M = ops
    L, n = Apow.shape[0], Apow.shape[1]
    N = U.shape[0]
    batch = U.shape[2:]
    rb = int(np.prod(batch)) if batch else 1
    nb = -(-N // L)
    Up = np.zeros((nb * L, n, rb))
    Up[:N] = U.reshape(N, n, rb)
    F = np.matmul(M, Up.reshape(nb, L * n, rb)).reshape(nb, L, n, rb)
    AL = Apow[-1]
    starts = np.empty((nb, n, rb))
    xs = np.array(x0, dtype=float).reshape(n, rb)
    Fl = F[:, -1]
    for b in range(nb):
        starts[b] = xs
        xs = AL @ xs + Fl[b]
    X = np.matmul(Apow[None, :, :, :], starts[:, None, :, :]) + F  # (nb, L, n, rb)
    out = np.empty((N + 1, n, rb))
    out[0] = np.asarray(x0, dtype=float).reshape(n, rb)
    out[1:] = X.reshape(nb * L, n, rb)[:N]
    return out.reshape((N + 1, n) + batch)


def simulate_states(structure: QPStructure, w: np.ndarray) -> np.ndarray:
    r"""States ``x_0 .. x_N`` of :math:`x_{k+1} = A x_k + B w_k` from ``x_0 = \bar x_0``.

    Parameters
    ----------
    structure : QPStructure
    w : (N,) array_like

    Returns
    -------
    (N+1, n) ndarray
    """
    w = _vector("w", w, structure.N, SignalError)
    return _scan(structure._scan_forward, structure.x0, w[:, None] * structure.B[None, :])


def cost_outputs(structure: QPStructure, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``z_k = C_z x_k + D_z w_k`` for ``k = 0..N-1``; shape ``(N, p)``."""
    return x[: structure.N] @ structure.Cz.T + w[:, None] * structure.Dz[None, :]


def constraint_values(structure: QPStructure, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``g_k = C_c x_k + D_c w_k`` for ``k = 0..N-1``; shape ``(N, c)``."""
    return x[: structure.N] @ structure.Cc.T + w[:, None] * structure.Dc[None, :]


def objective(structure: QPStructure, data: QPData, w: np.ndarray, x: np.ndarray | None = None) -> float:
    r"""Cost :math:`\sum_k \tfrac12\lVert z_k - z^\mathrm{ref}_k\rVert^2_{W_k} + \tfrac12 r_k w_k^2 + q_k w_k`.

    ``x`` is simulated from ``w`` when not given.
    """
    w = np.asarray(w, dtype=float)
    if x is None:
        x = simulate_states(structure, w)
    ez = cost_outputs(structure, x, w) - data.zref
    return float(0.5 * np.sum(data.Wz * ez**2) + 0.5 * np.sum(data.r * w**2) + np.sum(data.q * w))


def _violation(g: np.ndarray, data: QPData) -> float:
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
    _check_compatible(structure, data)
    w = _vector("w", w, structure.N, SignalError)
    if not np.all(np.isfinite(w)):
        return math.inf
    if tol < 0:
        raise ConfigError(f"tol must be >= 0, got {tol}")
    g = constraint_values(structure, simulate_states(structure, w), w)
    v = _violation(g, data)
    return 0.0 if v <= tol else v


def kkt_residuals(structure: QPStructure, data: QPData, w: np.ndarray, mu: np.ndarray, *,
                  _x: np.ndarray | None = None) -> KKTResiduals:
    r"""Relative KKT residuals of the candidate primal ``w`` and multipliers ``mu``.

    States are simulated from ``w`` and the costate from the exact backward recursion

    .. math::

        p_N = 0,\quad p_k = A^\top p_{k+1} + C_z^\top W_k (z_k - z^\mathrm{ref}_k) + C_c^\top \mu_k,

    so nothing is taken from a solver but ``(w, mu)``.  Stationarity in ``w_k`` reads
    :math:`r_k w_k + q_k + D_z^\top W_k (z_k - z^\mathrm{ref}_k) + B^\top p_{k+1} + D_c^\top \mu_k = 0`.
    For a convex QP these conditions (with primal feasibility, the sign of ``mu`` and
    complementarity) are sufficient for optimality.

    Parameters
    ----------
    structure, data : QPStructure, QPData
    w : (N,) array_like
    mu : (N, c) array_like
        Multipliers, positive on an active upper bound, negative on an active lower bound.

    Returns
    -------
    KKTResiduals
    """
    _check_compatible(structure, data)
    N, c = structure.N, structure.c
    w = _vector("w", w, N, SignalError)
    mu = _to_float("mu", mu, SignalError)
    if mu.ndim == 1 and c == 1:
        mu = mu.reshape(-1, 1)
    if mu.shape != (N, c):
        raise SignalError(f"mu must have shape ({N}, {c}), got {mu.shape}")
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(mu))):
        return KKTResiduals(math.inf, math.inf, math.inf, math.inf)
    x = simulate_states(structure, w) if _x is None else _x
    g = constraint_values(structure, x, w)
    ez = data.Wz * (cost_outputs(structure, x, w) - data.zref)  # W (z - zref), (N, p)
    # scale: the largest stationarity term, or the cost gradient at w = 0 (the optimum may
    # fit zref so well that every term is tiny)
    if np.any(structure.x0):
        z_free = _scan(structure._scan_forward, structure.x0, np.zeros((N, structure.n)))[:N] @ structure.Cz.T
    else:
        z_free = np.zeros_like(data.zref)
    ez0 = data.Wz * (z_free - data.zref)
    # adjoints, both at once: p_k = A' p_{k+1} + s_k, s_k = Cz' ez_k + Cc' mu_k, p_N = 0
    src = np.stack([ez @ structure.Cz + mu @ structure.Cc, ez0 @ structure.Cz], axis=2)
    rev = _scan(structure._scan_adjoint, np.zeros((structure.n, 2)), src[::-1])  # rev[j] = p_{N-j}
    p_next = rev[N - 1::-1]  # p_{k+1}, k = 0..N-1, shape (N, n, 2)
    terms = [data.r * w, data.q, ez @ structure.Dz, p_next[:, :, 0] @ structure.B, mu @ structure.Dc]
    stat = np.abs(sum(terms))
    grad0 = data.q + ez0 @ structure.Dz + p_next[:, :, 1] @ structure.B
    tscale = max(max(float(np.max(np.abs(t))) for t in terms), float(np.max(np.abs(grad0))), 1e-300)
    stationarity = float(np.max(stat)) / tscale
    # scale of the constraint rows: their values, or the terms they sum, whichever is larger.
    # Simulating g from w rounds at eps * max_k (|C_c| |x_k| + |D_c w_k|), which exceeds
    # eps * |g| when the active rows force an unstable zero dynamics (terms ~1e8 for g ~ 0.3
    # in the property-test example seed=9, n=2, c=1, N=20, residual floor ~2e-8 absolute)
    gterm = (float(np.max(np.abs(x[:N]) @ np.abs(structure.Cc).T + np.abs(w)[:, None] * np.abs(structure.Dc)[None, :]))
             if g.size else 0.0)
    gscale = 1.0 + (max(float(np.max(np.abs(g))), gterm) if g.size else 0.0)
    primal = _violation(g, data) / gscale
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


def _make_result(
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
        kkt = kkt_residuals(structure, data, w, multipliers, _x=x).max
    return QPResult(
        w=w, x=x, status=status, objective=objective(structure, data, w, x), max_violation=_violation(g, data),
        iterations=int(iterations), setup_time_s=setup_time_s, solve_time_s=solve_time_s, backend=backend,
        kkt_residual=kkt, multipliers=None if multipliers is None else np.array(multipliers, dtype=float),
        message=message,
    )


# ----------------------------------------------------------------------------------
# solver protocol and factory
# ----------------------------------------------------------------------------------


class Solver(Protocol):
    """Set up once for a :class:`QPStructure`; :meth:`solve` updates only the data."""

    backend: str
    structure: QPStructure
    setup_time_s: float

    def solve(self, data: QPData, warm_start: QPResult | None = None) -> QPResult:  # pragma: no cover - protocol
        ...


def _pop_options(backend: str, options: dict[str, Any], allowed: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"unknown option(s) {unknown} for backend {backend!r}; allowed: {sorted(allowed)}")
    out = dict(allowed)
    out.update(options)
    return out


def make_solver(structure: QPStructure, backend: Backend = DEFAULT_BACKEND, **options: Any) -> Solver:
    """Build a solver for ``structure``, doing all set-up once.

    Parameters
    ----------
    structure : QPStructure
    backend : {"banded", "osqp", "cvxpy", "casadi-piqp", "casadi-hpipm"}
    **options
        Backend options (unknown names raise :class:`ConfigError`):

        - ``banded``: ``max_iter`` (25, warm), ``cold_iter`` (6), ``kkt_tol`` (1e-7),
          ``fallback`` (True).
        - ``osqp``: ``eps_abs`` (1e-3), ``eps_rel`` (1e-3), ``max_iter`` (4000),
          ``polishing`` (False), ``time_limit`` (0 = none).
        - ``cvxpy``: ``tol`` (1e-9, Clarabel's gap and feasibility tolerances), ``max_iter`` (200).
        - ``casadi-piqp``: ``eps_abs`` (1e-9), ``eps_rel`` (1e-10), ``max_iter`` (250).
        - ``casadi-hpipm``: ``tol`` (1e-6, HPIPM's absolute residual bounds; 1e-8 is never
          reached on the rig problem), ``max_iter`` (100), ``inf`` (1e8), ``mode`` ("balance").

    Returns
    -------
    Solver
    """
    if not isinstance(structure, QPStructure):
        raise ConfigError(f"structure must be a QPStructure, got {type(structure).__name__}")
    if backend == "banded":
        return BandedPDASSolver(structure, **_pop_options(backend, options, BandedPDASSolver.DEFAULTS))
    if backend == "osqp":
        return OSQPSolver(structure, **_pop_options(backend, options, OSQPSolver.DEFAULTS))
    if backend == "cvxpy":
        return CvxpySolver(structure, **_pop_options(backend, options, CvxpySolver.DEFAULTS))
    if backend == "casadi-piqp":
        return CasadiSolver(structure, "piqp", **_pop_options(backend, options, CasadiSolver.DEFAULTS["piqp"]))
    if backend == "casadi-hpipm":
        return CasadiSolver(structure, "hpipm", **_pop_options(backend, options, CasadiSolver.DEFAULTS["hpipm"]))
    raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")


# ----------------------------------------------------------------------------------
# sparse OCP-ordered formulation shared by osqp / casadi (states scaled)
# ----------------------------------------------------------------------------------


class _SparseOCP:
    r"""Sparse QP in the OCP ordering ``v = [x_0, w_0, x_1, w_1, ..., x_{N-1}, w_{N-1}, x_N]``.

    States are scaled, ``x = diag(s) x_s`` (:attr:`QPStructure.state_scale`).  Rows:
    per stage ``k`` the dynamics gap ``A_s x_k + B_s w_k - x_{k+1} = 0`` (``n`` rows),
    then the constraint rows ``C_c x_k + D_c w_k`` (``c`` rows).  The Hessian is block
    diagonal, one dense ``(n+1) x (n+1)`` block per stage.
    """

    def __init__(self, structure: QPStructure) -> None:
        st = structure
        self.structure = st
        N, n, c = st.N, st.n, st.c
        s = st.state_scale
        self.s = s
        self.As = st.A * s[None, :] / s[:, None]
        self.Bs = st.B / s
        self.Czs = st.Cz * s[None, :]
        self.Ccs = st.Cc * s[None, :]
        self.x0s = st.x0 / s
        nb = n + 1
        self.nv = N * nb + n
        self.nb = nb
        # Hessian pattern: dense block per stage (full and upper-triangular versions)
        kk, ii, jj = np.meshgrid(np.arange(N), np.arange(nb), np.arange(nb), indexing="ij")
        rows = (kk * nb + ii).ravel()
        cols = (kk * nb + jj).ravel()
        self._h_full = _csc_with_map(rows, cols, self.nv, self.nv)
        up = (ii <= jj).ravel()
        self._h_up_mask = up
        self._h_triu = _csc_with_map(rows[up], cols[up], self.nv, self.nv)
        # constraint matrix (constant)
        nr = n + c
        self.nr_stage = nr
        self.m = N * nr
        k = np.arange(N)
        r_list, c_list, v_list = [], [], []
        a_i, a_j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        r_list.append((k[:, None] * nr + a_i.ravel()[None, :]).ravel())
        c_list.append((k[:, None] * nb + a_j.ravel()[None, :]).ravel())
        v_list.append(np.tile(self.As.ravel(), N))
        r_list.append((k[:, None] * nr + np.arange(n)[None, :]).ravel())
        c_list.append(np.repeat(k * nb + n, n))
        v_list.append(np.tile(self.Bs, N))
        r_list.append((k[:, None] * nr + np.arange(n)[None, :]).ravel())
        c_list.append(((k + 1)[:, None] * nb + np.arange(n)[None, :]).ravel())
        v_list.append(-np.ones(N * n))
        if c:
            g_i, g_j = np.meshgrid(np.arange(c), np.arange(n), indexing="ij")
            r_list.append((k[:, None] * nr + n + g_i.ravel()[None, :]).ravel())
            c_list.append((k[:, None] * nb + g_j.ravel()[None, :]).ravel())
            v_list.append(np.tile(self.Ccs.ravel(), N))
            r_list.append((k[:, None] * nr + n + np.arange(c)[None, :]).ravel())
            c_list.append(np.repeat(k * nb + n, c))
            v_list.append(np.tile(st.Dc, N))
        self.A_con = sp.csc_matrix(
            (np.concatenate(v_list), (np.concatenate(r_list), np.concatenate(c_list))), shape=(self.m, self.nv)
        )
        self.A_con.sort_indices()
        self.gap_rows = (k[:, None] * nr + np.arange(n)[None, :]).ravel()
        self.con_rows = (k[:, None] * nr + n + np.arange(c)[None, :]).ravel()
        self.x_idx = (np.arange(N + 1)[:, None] * nb + np.arange(n)[None, :])  # (N+1, n)
        self.w_idx = k * nb + n

    def hessian_blocks(self, data: QPData) -> np.ndarray:
        """Stage Hessian blocks ``[[Cz'WCz, Cz'WDz], [Dz'WCz, Dz'WDz + r]]`` (scaled), ``(N, n+1, n+1)``."""
        Cz, Dz = self.Czs, self.structure.Dz
        E = np.concatenate([Cz, Dz[:, None]], axis=1)  # (p, n+1): z = E [x; w]
        Hb = np.einsum("pi,kp,pj->kij", E, data.Wz, E)
        Hb[:, -1, -1] += data.r
        return Hb

    def gradient(self, data: QPData) -> np.ndarray:
        E = np.concatenate([self.Czs, self.structure.Dz[:, None]], axis=1)
        gb = -(data.Wz * data.zref) @ E  # (N, n+1)
        gb[:, -1] += data.q
        g = np.zeros(self.nv)
        g[: self.structure.N * self.nb] = gb.ravel()
        return g

    def H_full_values(self, Hb: np.ndarray) -> np.ndarray:
        return Hb.ravel()[self._h_full[1]]

    def H_triu_values(self, Hb: np.ndarray) -> np.ndarray:
        return Hb.ravel()[self._h_up_mask][self._h_triu[1]]

    def bounds(self, data: QPData) -> tuple[np.ndarray, np.ndarray]:
        lba = np.zeros(self.m)
        uba = np.zeros(self.m)
        lba[self.con_rows] = data.lo.ravel()
        uba[self.con_rows] = data.hi.ravel()
        return lba, uba

    def primal_vector(self, w: np.ndarray, x: np.ndarray) -> np.ndarray:
        v = np.zeros(self.nv)
        v[self.w_idx] = w
        v[self.x_idx] = x / self.s[None, :]
        return v

    def split(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v, dtype=float).ravel()[self.w_idx]


def _csc_with_map(rows: np.ndarray, cols: np.ndarray, nr: int, nc: int) -> tuple[sp.csc_matrix, np.ndarray]:
    """A CSC pattern with explicit entries at ``(rows, cols)`` and the map value-order -> CSC order."""
    ids = np.arange(1, rows.size + 1, dtype=float)
    M = sp.coo_matrix((ids, (rows, cols)), shape=(nr, nc)).tocsc()
    M.sort_indices()
    perm = M.data.astype(np.int64) - 1
    return M, perm


# ----------------------------------------------------------------------------------
# banded primal-dual active-set solver
# ----------------------------------------------------------------------------------


class _BandedKKT:
    r"""The KKT system of the QP for a given active set, in LAPACK band storage.

    Unknowns are ordered by time block, ``[mu_k (c), x_k (n), w_k, p_{k+1} (n)]``
    (``m = c + 2n + 1`` per block, ``N`` blocks, fixed dimension ``N m``), equations
    likewise (constraint row, stationarity in ``x_k``, in ``w_k``, dynamics ``k -> k+1``):

    .. math::

        \begin{bmatrix}
          0 & C_c & D_c & 0\\ C_c^\top & Q^{xx}_k & Q^{xw}_k & A^\top \\
          D_c^\top & Q^{wx}_k & Q^{ww}_k + r_k & B^\top \\ 0 & A & B & 0
        \end{bmatrix},
        \quad -I \text{ couples } p_{k+1} \leftrightarrow x_{k+1}.

    An inactive constraint row ``(k, i)`` keeps its place as the trivial equation
    ``mu_{k,i} = 0`` (unit row and column).  ``x_0 = x0`` and ``p_N = 0`` are unit rows
    too.  The band half-width is ``max(2n, n + c)``.  A symmetric diagonal (Ruiz)
    scaling, the same for every block, equilibrates the rows and columns.
    """

    def __init__(self, structure: QPStructure) -> None:
        st = structure
        self.st = st
        n, c, N = st.n, st.c, st.N
        self.m = m = c + 2 * n + 1
        self.imu = np.arange(c)
        self.ix = c + np.arange(n)
        self.iw = c + n
        self.ip = c + n + 1 + np.arange(n)
        self.dim = N * m
        # structural pattern of the diagonal block
        pat = np.zeros((m, m), dtype=bool)
        pat[np.ix_(self.imu, self.ix)] = pat[np.ix_(self.imu, [self.iw])] = True
        pat[np.ix_(self.ix, self.ix)] = pat[np.ix_(self.ix, [self.iw])] = True
        pat[self.iw, self.iw] = True
        pat[np.ix_(self.ix, self.ip)] = pat[np.ix_([self.iw], self.ip)] = True
        pat |= pat.T
        pat |= np.eye(m, dtype=bool)
        self.kl = self.ku = max(2 * n, n + c, 1)
        I, J = np.nonzero(pat)
        assert np.all(np.abs(I - J) <= self.kl)
        self.I, self.J = I, J
        self.R = 2 * self.kl + self.ku + 1
        self.off = n + c  # distance of the -I couplings from the diagonal
        base = np.zeros((m, m))
        base[np.ix_(self.imu, self.ix)] = st.Cc
        base[self.imu, self.iw] = st.Dc
        base[np.ix_(self.ip, self.ix)] = st.A
        base[self.ip, self.iw] = st.B
        base = base + base.T
        self.base = base
        self.Ez = np.concatenate([st.Cz, st.Dz[:, None]], axis=1)  # z = Ez [x; w]
        self._cache: dict[str, Any] | None = None

    def blocks(self, data: QPData) -> np.ndarray:
        """Unscaled diagonal blocks ``(N, m, m)`` with all constraint rows active."""
        st = self.st
        xw = np.r_[self.ix, self.iw]
        K = np.broadcast_to(self.base, (st.N, self.m, self.m)).copy()
        K[:, xw[:, None], xw[None, :]] += np.einsum("pi,kp,pj->kij", self.Ez, data.Wz, self.Ez)
        K[:, self.iw, self.iw] += data.r
        return K

    def scaling(self, data: QPData, iters: int = 12) -> np.ndarray:
        """Symmetric Ruiz scaling of a representative block (largest weights, median r)."""
        st = self.st
        m = self.m
        K = self.base.copy()
        xw = np.r_[self.ix, self.iw]
        K[np.ix_(xw, xw)] += self.Ez.T @ np.diag(np.max(data.Wz, axis=0)) @ self.Ez
        K[self.iw, self.iw] += float(np.median(data.r))
        absK = np.abs(K)
        d = np.ones(m)
        for _ in range(iters):
            S = d[:, None] * absK * d[None, :]
            rn = S.max(axis=1)
            cpl = d[self.ix] * d[self.ip]  # the -I couplings, on x rows and p rows
            rn[self.ix] = np.maximum(rn[self.ix], cpl)
            rn[self.ip] = np.maximum(rn[self.ip], cpl)
            rn[rn == 0] = 1.0
            d = d / np.sqrt(rn)
        return d

    def rhs(self, data: QPData) -> np.ndarray:
        """Right-hand side without the bound entries ``(N, m)``."""
        st = self.st
        b = np.zeros((st.N, self.m))
        wz = data.Wz * data.zref  # (N, p)
        b[:, self.ix] = wz @ st.Cz
        b[:, self.iw] = wz @ st.Dz - data.q
        return b

    def _matrix(self, data: QPData) -> dict[str, Any]:
        """Scaled band matrix with every constraint row active (depends on ``Wz`` and ``r`` only)."""
        st = self.st
        N, m = st.N, self.m
        K = self.blocks(data)
        d = self.scaling(data)
        K0x = K[0][:, self.ix].copy()  # x_0 columns, moved to the right-hand side
        K[0][:, self.ix] = 0.0
        K[0][self.ix, :] = 0.0
        # p_N = 0: drop its columns, unit rows
        K[N - 1][:, self.ip] = 0.0
        K[N - 1][self.ip, :] = 0.0
        Ks = K * d[None, :, None] * d[None, None, :]
        Ks[0, self.ix, self.ix] = 1.0
        Ks[N - 1, self.ip, self.ip] = 1.0
        # band storage (as the transpose, so that the LAPACK array is Fortran-ordered)
        abT = np.zeros((self.dim, self.R))
        kk = self.kl + self.ku
        abT.reshape(N, m, self.R)[:, self.J, kk + self.I - self.J] = Ks[:, self.I, self.J]
        cpl = -d[self.ix] * d[self.ip]
        # row (k+1)m + ix_a, column k m + ip_a  (k = 0..N-2): x_{k+1} rows, p_{k+1} columns
        cols_lo = (np.arange(N - 1)[:, None] * m + self.ip[None, :]).ravel()
        abT[cols_lo, kk + self.off] = np.tile(cpl, N - 1)
        # row k m + ip_a, column (k+1) m + ix_a: dynamics rows, x_{k+1} columns
        cols_up = ((np.arange(N - 1) + 1)[:, None] * m + self.ix[None, :]).ravel()
        abT[cols_up, kk - self.off] = np.tile(cpl, N - 1)
        return {"abT": abT, "d": d, "K0x": K0x, "Wz": data.Wz, "r": data.r}

    def prepare(self, data: QPData) -> dict[str, Any]:
        """Scaled band matrix and right-hand side, boundary rows fixed (active set free).

        The matrix depends on the data only through ``Wz`` and ``r``; it is cached and
        rebuilt only when they change (an ILC campaign normally keeps them fixed).
        """
        st = self.st
        mat = self._cache
        if mat is None or not (np.array_equal(mat["Wz"], data.Wz) and np.array_equal(mat["r"], data.r)):
            mat = self._cache = self._matrix(data)
        d = mat["d"]
        b = self.rhs(data)
        b[0] -= mat["K0x"] @ st.x0
        bs = b * d[None, :]
        bs[0, self.ix] = st.x0 / d[self.ix]
        bs[st.N - 1, self.ip] = 0.0
        # constraint rows of sample 0 get their bound minus C_c x_0 (added in solve)
        return {"abT": mat["abT"], "bs": bs, "d": d, "mu0_shift": -(st.Cc @ st.x0)}

    def _mask_rows(self, abT: np.ndarray, keep: np.ndarray) -> None:
        """Turn the multiplier unknowns of the rows ``~keep`` (``(N, c)``) into ``mu = 0`` in place.

        Row and column of each such unknown are zeroed and its diagonal set to 1:
        ``K_S = P K P + (I - P)`` with ``P`` the 0/1 diagonal of kept unknowns, applied to the
        transposed band storage ``abT[j, kl + ku + i - j] = K[i, j]`` one band diagonal at a
        time (``O(N m b)``, no fancy indexing).
        """
        N, m = self.st.N, self.m
        dim, kk = self.dim, self.kl + self.ku
        p = np.ones((N, m))
        p[:, self.imu] = keep
        p = p.reshape(-1)
        abT *= p[:, None]
        for r in range(self.kl, abT.shape[1]):
            o = r - kk  # K[j + o, j] sits in column r
            if o > 0:
                abT[: dim - o, r] *= p[o:]
            elif o < 0:
                abT[-o:, r] *= p[: dim + o]
        idx = (np.arange(N)[:, None] * m + self.imu[None, :])[~keep]
        abT[idx, kk] = 1.0

    def factor(self, prep: dict[str, Any], S: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray, int]:
        r"""Band LU of the dual-regularized KKT matrix of the active set ``S``.

        .. math::

            \begin{bmatrix} H & G_A^\top \\ G_A & -\delta I \end{bmatrix} \quad (\text{scaled units}),

        non-singular for every active set (dependent rows included) when ``delta > 0``.
        Returns LAPACK's ``(lu, piv, info)``.
        """
        abT = prep["abT"].copy()
        act = S != 0
        if not np.all(act):
            self._mask_rows(abT, act)
        idx = (np.arange(self.st.N)[:, None] * self.m + self.imu[None, :])[act]
        abT[idx, self.kl + self.ku] = -float(delta)
        return lapack.dgbtrf(abT.T, self.kl, self.ku, overwrite_ab=1)

    def backsolve(self, prep: dict[str, Any], fac: tuple[np.ndarray, np.ndarray, int], S: np.ndarray, data: QPData,
                  y: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        r"""Solve with a :meth:`factor` LU for the multiplier estimate ``y`` (``(N, c)``).

        The active rows read :math:`G_i u - (\delta / d_i^2)(\mu_i - y_i) = b_i` (``d_i`` the
        row scaling), i.e. the Newton step of the augmented Lagrangian with penalty
        :math:`\sigma_i = d_i^2 / \delta` at multiplier ``y``.  Returns ``(w, x, mu)`` or
        ``None`` if LAPACK fails.
        """
        st = self.st
        d = prep["d"]
        dmu = d[self.imu][None, :]
        bs = prep["bs"].copy()
        bnd = np.where(S > 0, data.hi, np.where(S < 0, data.lo, 0.0))
        bnd = np.where(S == 0, 0.0, bnd)
        bnd[0] = np.where(S[0] == 0, 0.0, bnd[0] + prep["mu0_shift"])
        bs[:, self.imu] = np.where(S == 0, 0.0, bnd * dmu - float(delta) * y / dmu)
        sol, info = lapack.dgbtrs(fac[0], self.kl, self.ku, bs.reshape(-1, 1), fac[1])
        if info != 0 or not np.all(np.isfinite(sol)):
            return None
        u = sol.reshape(st.N, self.m) * d[None, :]
        return u[:, self.iw].copy(), u[:, self.ix].copy(), np.where(S == 0, 0.0, u[:, self.imu])

    def solve(self, prep: dict[str, Any], S: np.ndarray, data: QPData, *, reg: float = 0.0,
              mu_init: np.ndarray | None = None, refine: int = 0) -> "_ActiveSolve":
        r"""Solve the KKT system for the active set ``S`` (``(N, c)`` in {-1, 0, +1}).

        With ``reg = 0`` this is one band LU of the exact KKT matrix (singular when the
        active rows are linearly dependent).  With ``reg = delta > 0`` the dual block of
        the active rows gets ``-delta`` on its diagonal (in scaled units), which makes the
        matrix non-singular for any active set, and the answer is refined by the proximal
        method of multipliers (Rockafellar, Math. Oper. Res. 1(2), 1976) on the same LU:

        .. math::

            \begin{bmatrix} H & G_A^\top \\ G_A & -\delta I \end{bmatrix}
            \begin{bmatrix} u^{j+1} \\ \mu^{j+1} \end{bmatrix}
            = \begin{bmatrix} -g \\ b_A - \delta \mu^{j} \end{bmatrix},
            \qquad G_A u^{j+1} - b_A = \delta (\mu^{j+1} - \mu^{j}),

        which converges to a solution of the exact system whenever the active rows are
        consistent (the multipliers of dependent rows are then one of the many valid
        splits); for inconsistent rows the primal residual stalls at the least-squares
        mismatch and is reported.

        Returns
        -------
        _ActiveSolve
            ``w (N,)``, ``x (N, n)`` (``x_0 .. x_{N-1}``), ``mu (N, c)``, LAPACK's info,
            the largest residual of the active rows ``|G_A u - b_A|`` (scaled units, 0 when
            ``reg = 0``) and the number of refinement solves.
        """
        st = self.st
        N, m, c = st.N, self.m, st.c
        d = prep["d"]
        abT = prep["abT"].copy()
        bs = prep["bs"].copy()
        kk = self.kl + self.ku
        ga = np.zeros(0, dtype=np.int64)
        if c:
            inactive = S == 0
            bnd = np.where(S > 0, data.hi, np.where(S < 0, data.lo, 0.0))
            bnd = np.where(inactive, 0.0, bnd)
            bnd[0] = np.where(inactive[0], 0.0, bnd[0] + prep["mu0_shift"])
            bs[:, self.imu] = bnd * d[self.imu][None, :]
            if np.any(inactive):
                self._mask_rows(abT, ~inactive)
            kac, iac = np.nonzero(~inactive)
            ga = kac * m + self.imu[iac]
        delta = 0.0
        lu, piv, info = lapack.dgbtrf(abT.T, self.kl, self.ku, overwrite_ab=0)
        if info != 0 and reg and ga.size:
            # dependent active rows: the exact matrix is singular; regularize its dual block
            delta = float(reg)
            abT[ga, kk] = -delta
            lu, piv, info = lapack.dgbtrf(abT.T, self.kl, self.ku, overwrite_ab=1)
        if info != 0:
            return _ActiveSolve(None, None, None, int(info), math.inf, 0)
        b = bs.reshape(-1)
        y_old = np.zeros(ga.size)
        if delta and mu_init is not None:
            y_old = (np.asarray(mu_init, float)[kac, iac] / d[self.imu][iac])
            b = b.copy()
            b[ga] = bs.reshape(-1)[ga] - delta * y_old
        y, info = lapack.dgbtrs(lu, self.kl, self.ku, b.reshape(-1, 1), piv)
        if info != 0:
            return _ActiveSolve(None, None, None, int(info), math.inf, 0)
        y = y.ravel()
        resid, solves = 0.0, 1
        if delta:
            resid = float(np.max(delta * np.abs(y[ga] - y_old)))
            floor = 1e-15 * (1.0 + float(np.max(np.abs(bs.reshape(-1)[ga]))))
            stalls = 0
            for _ in range(refine):
                if resid <= floor:
                    break
                y_old = y[ga].copy()
                b = bs.reshape(-1).copy()
                b[ga] -= delta * y_old
                y_new, info = lapack.dgbtrs(lu, self.kl, self.ku, b.reshape(-1, 1), piv)
                if info != 0:
                    return _ActiveSolve(None, None, None, int(info), math.inf, solves)
                solves += 1
                y_new = y_new.ravel()
                r_new = float(np.max(delta * np.abs(y_new[ga] - y_old)))
                y = y_new
                stalls = stalls + 1 if r_new > 0.5 * resid else 0
                resid = r_new
                if stalls >= 2:
                    break
        u = y.reshape(N, m) * d[None, :]
        return _ActiveSolve(u[:, self.iw].copy(), u[:, self.ix].copy(), u[:, self.imu].copy(), 0, resid, solves)


@dataclass(frozen=True, eq=False)
class _ActiveSolve:
    """Answer of :meth:`_BandedKKT.solve` for one active set (arrays ``None`` on a LAPACK failure)."""

    w: np.ndarray | None
    x: np.ndarray | None
    mu: np.ndarray | None
    info: int
    residual: float
    solves: int


def _pdas_update(S: np.ndarray, mu: np.ndarray, g: np.ndarray, data: QPData, eq: np.ndarray,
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


def _exact_line_search(a0: float, a1: float, sigma: np.ndarray, dg: np.ndarray, eh: np.ndarray,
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


def _active_set_from_primal_dual(structure: QPStructure, data: QPData, w: np.ndarray, mu: np.ndarray) -> np.ndarray:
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


def _fixed_rows(structure: QPStructure) -> np.ndarray:
    """Constraint rows that no input can move: ``k = 0`` rows with ``D_c = 0`` (fixed by
    ``x_0``) and identically zero rows; shape ``(N, c)``."""
    st = structure
    fixed = np.zeros((st.N, st.c), dtype=bool)
    if st.c:
        fixed[0] = st.Dc == 0
        fixed[:, np.all(st.Cc == 0, axis=1) & (st.Dc == 0)] = True
    return fixed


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
       (:func:`_active_set_from_primal_dual`) and its multipliers, and finish with the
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
        self.kkt = _BandedKKT(structure)
        self._fixed = _fixed_rows(structure)
        _ = structure._scan_forward, structure._scan_adjoint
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
        are the active set.  Any other result is read with :func:`_active_set_from_primal_dual`.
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
            S = _active_set_from_primal_dual(st, data, warm_start.w, mu)
        return self._admissible(S, data)

    def _admissible(self, S: np.ndarray, data: QPData) -> np.ndarray:
        S = S.copy()
        S[(S > 0) & ~np.isfinite(data.hi)] = 0
        S[(S < 0) & ~np.isfinite(data.lo)] = 0
        S[data.lo == data.hi] = 1
        S[self._fixed] = 0
        return S

    def solve(self, data: QPData, warm_start: QPResult | None = None) -> QPResult:
        """Solve one QP; see the class docstring."""
        _check_compatible(self.structure, data)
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
                return _make_result(st, data, None, "infeasible", iterations=0, setup_time_s=self.setup_time_s,
                                    solve_time_s=time.perf_counter() - t0, backend=self.backend,
                                    message=f"row {i} at sample {k} is fixed by x0 at {g_fixed[k, i]:.6g}, "
                                            f"outside [{data.lo[k, i]:.6g}, {data.hi[k, i]:.6g}]")
        prep = self.kkt.prepare(data)
        S0 = self.initial_active_set(data, warm_start)
        cap = self.max_iter
        if S0 is None:
            S0 = self._admissible(np.zeros((st.N, st.c), dtype=np.int8), data)
            cap = self.cold_iter
        total = 0
        notes = []

        def certified(w, mu, it: int, reason: str, label: str, unit: str) -> QPResult | None:
            # an answer is used only with its KKT certificate on the original problem
            if w is not None:
                x = simulate_states(st, w)
                res = kkt_residuals(st, data, w, mu, _x=x)
                if res.max <= self.kkt_tol:
                    return _make_result(st, data, w, "optimal", iterations=total, setup_time_s=self.setup_time_s,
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
        # rows) goes to the crossover directly: another warm attempt would fail again after
        # 4-9 iterations and make warm slower than cold
        skip = (self.fallback and warm_start is not None and warm_start.backend == self.backend
                and ("warm PDAS: " in warm_start.message or _SKIP_NOTE in warm_start.message))
        if skip:
            notes.append(_SKIP_NOTE)
            out = None
        else:
            out = attempt(S0, cap, "warm PDAS" if cap == self.max_iter else "cold PDAS")
        if out is not None:
            return out
        if not self.fallback:
            return _make_result(st, data, None, "max_iter" if "max_iter" in notes[-1] else "failed",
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
            S = self._admissible(_active_set_from_primal_dual(st, data, ref.w, ref.multipliers), data)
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
            if st.c == 0:
                return w, mu, it, ""
            g = x @ st.Cc.T + w[:, None] * st.Dc[None, :]
            S_new = _pdas_update(S, mu, g, data, eq, tol_p)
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
        steps (one :meth:`_BandedKKT.factor` per active set, the active set being the rows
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
            a0 = float(np.sum(data.Wz * (z - data.zref) * dz) + np.sum((data.r * w + data.q) * dw))
            a1 = float(np.sum(data.Wz * dz**2) + np.sum(data.r * dw**2))
            t = _exact_line_search(a0, a1, sigma, dg, gh + y / sigma, gl + y / sigma)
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
        _check_compatible(self.structure, data)
        S = np.asarray(S, dtype=np.int8).reshape(self.structure.N, self.structure.c)
        sol = self.kkt.solve(self.kkt.prepare(data), S, data, reg=self.dual_reg, refine=self.refine)
        if sol.info != 0:
            raise SolverError(f"band LU of the KKT system is singular (LAPACK info {sol.info})")
        return sol.w, sol.mu


# ----------------------------------------------------------------------------------
# OSQP
# ----------------------------------------------------------------------------------


class OSQPSolver:
    """OSQP 1.x on the sparse OCP formulation, set up once; ``update`` per trial.

    The first ``n`` constraint rows fix ``x_0``; the weights are written into ``P`` with
    ``update(Px=...)`` only when ``Wz`` or ``r`` changed since the previous solve.
    """

    DEFAULTS: dict[str, Any] = {"eps_abs": 1e-3, "eps_rel": 1e-3, "max_iter": 4000, "polishing": False, "time_limit": 0.0}
    backend = "osqp"

    def __init__(self, structure: QPStructure, *, eps_abs: float, eps_rel: float, max_iter: int, polishing: bool,
                 time_limit: float) -> None:
        import osqp

        t0 = time.perf_counter()
        self.structure = structure
        self._osqp = osqp
        self.ocp = ocp = _SparseOCP(structure)
        n = structure.n
        x0rows = sp.csc_matrix((np.ones(n), (np.arange(n), np.arange(n))), shape=(n, ocp.nv))
        self.A = sp.vstack([x0rows, ocp.A_con], format="csc")
        self.A.sort_indices()
        self._inf = float(osqp.constant("OSQP_INFTY"))
        # a placeholder data set: unit weights, no bounds
        N, p, c = structure.N, structure.p, structure.c
        dummy = QPData(np.zeros((N, p)), np.ones((N, p)), np.ones(N), np.zeros(N), -np.inf * np.ones((N, c)),
                       np.inf * np.ones((N, c)))
        Hb = ocp.hessian_blocks(dummy)
        P = ocp._h_triu[0].copy()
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
        self._weights: tuple[np.ndarray, np.ndarray] | None = (dummy.Wz, dummy.r)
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
        _check_compatible(self.structure, data)
        st, ocp = self.structure, self.ocp
        t0 = time.perf_counter()
        try:
            if self._weights is None or not (np.array_equal(self._weights[0], data.Wz)
                                             and np.array_equal(self._weights[1], data.r)):
                self.solver.update(Px=ocp.H_triu_values(ocp.hessian_blocks(data)))
                self._weights = (data.Wz, data.r)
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
            return _make_result(st, data, None, "failed", iterations=0, setup_time_s=self.setup_time_s,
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
            return _make_result(st, data, None, status if status != "optimal" else "failed",
                                iterations=res.info.iter, setup_time_s=self.setup_time_s, solve_time_s=elapsed,
                                backend=self.backend, message=f"osqp: {res.info.status}")
        mu = np.asarray(res.y)[st.n + ocp.con_rows].reshape(st.N, st.c)
        out = _make_result(st, data, ocp.split(res.x), status, iterations=res.info.iter,
                           setup_time_s=self.setup_time_s, solve_time_s=elapsed, backend=self.backend,
                           multipliers=mu, message=f"osqp: {res.info.status}")
        self._last = (out, np.array(res.x), np.array(res.y))
        return out


# ----------------------------------------------------------------------------------
# casadi.conic (piqp, hpipm)
# ----------------------------------------------------------------------------------


class CasadiSolver:
    """``casadi.conic`` on the sparse OCP formulation (``x_0`` fixed by ``lbx = ubx``).

    ``"piqp"`` takes any sparsity; ``"hpipm"`` gets the OCP structure options ``N``,
    ``nx``, ``nu``, ``ng`` (the variable order ``[x0 u0 x1 u1 ... xN]`` and row order
    ``[gap0 lincon0 gap1 ...]`` of :class:`_SparseOCP` are the ones it requires).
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
        self.ocp = ocp = _SparseOCP(structure)
        Hpat, self._hperm = ocp._h_full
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
        _check_compatible(self.structure, data)
        st, ocp, ca = self.structure, self.ocp, self._ca
        t0 = time.perf_counter()
        try:
            H = ca.DM(self._Hsp, ocp.H_full_values(ocp.hessian_blocks(data)))
            lba, uba = ocp.bounds(data)
            sol = self.solver(h=H, g=ocp.gradient(data), a=self._A_dm, lba=lba, uba=uba, lbx=self._lbx, ubx=self._ubx)
            stats = self.solver.stats()
        except Exception as err:  # noqa: BLE001
            return _make_result(st, data, None, "failed", iterations=0, setup_time_s=self.setup_time_s,
                                solve_time_s=time.perf_counter() - t0, backend=self.backend,
                                message=f"{self.backend}: {err}")
        elapsed = time.perf_counter() - t0
        rs = str(stats.get("return_status", ""))
        iters = max(int(stats.get("iter_count", 0) or 0), 0)  # casadi's piqp reports -1
        status = _casadi_status(self.plugin, rs, bool(stats.get("success", False)))
        v = np.asarray(sol["x"]).ravel()
        if status == "infeasible" or not np.all(np.isfinite(v)):
            return _make_result(st, data, None, status if status != "optimal" else "failed", iterations=iters,
                                setup_time_s=self.setup_time_s, solve_time_s=elapsed, backend=self.backend,
                                message=f"{self.backend}: {rs}")
        mu = np.asarray(sol["lam_a"]).ravel()[ocp.con_rows].reshape(st.N, st.c)
        return _make_result(st, data, ocp.split(v), status, iterations=iters, setup_time_s=self.setup_time_s,
                            solve_time_s=elapsed, backend=self.backend, multipliers=mu, message=f"{self.backend}: {rs}")


def _casadi_status(plugin: str, rs: str, success: bool) -> Status:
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


# ----------------------------------------------------------------------------------
# cvxpy reference
# ----------------------------------------------------------------------------------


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
        sr = cp.Parameter(N, nonneg=True, name="sqrt_r")
        q = cp.Parameter(N, name="q")
        x0 = cp.Parameter(n, name="x0_scaled")
        wcol = cp.reshape(w, (N, 1), order="C")
        Z = X[:-1] @ self.Czs.T + wcol @ st.Dz[None, :]
        cost = 0.5 * cp.sum_squares(cp.multiply(sW, Z) - sWz) + 0.5 * cp.sum_squares(cp.multiply(sr, w)) + q @ w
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
        for par in (sW, sWz, sr, q, x0, lo_p, hi_p):
            if par is not None:
                par.value = np.ones(par.shape)
        prob.get_problem_data(cp.CLARABEL)
        entry = (prob, w, sW, sWz, sr, q, x0, lo_p, hi_p, c_lo, c_hi)
        self._problems[key] = entry
        return entry

    def solve(self, data: QPData, warm_start: QPResult | None = None) -> QPResult:
        """Write the Parameters and solve with Clarabel (an interior-point method: no warm start)."""
        _check_compatible(self.structure, data)
        st, cp = self.structure, self._cp
        t0 = time.perf_counter()
        lo_fin, hi_fin = np.isfinite(data.lo), np.isfinite(data.hi)
        try:
            prob, w, sW, sWz, sr, q, x0, lo_p, hi_p, c_lo, c_hi = self._problem(lo_fin, hi_fin)
            sqW = np.sqrt(data.Wz)
            sW.value = sqW
            sWz.value = sqW * data.zref
            sr.value = np.sqrt(data.r)
            q.value = np.array(data.q)
            x0.value = st.x0 / self.s
            if lo_p is not None:
                lo_p.value = data.lo[lo_fin]
            if hi_p is not None:
                hi_p.value = data.hi[hi_fin]
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=self.tol, tol_gap_rel=self.tol, tol_feas=self.tol,
                       tol_ktratio=1e-8, max_iter=self.max_iter)
        except Exception as err:  # noqa: BLE001 - cvxpy.SolverError and friends
            return _make_result(st, data, None, "failed", iterations=0, setup_time_s=self.setup_time_s,
                                solve_time_s=time.perf_counter() - t0, backend=self.backend, message=f"cvxpy: {err}")
        elapsed = time.perf_counter() - t0
        stt = prob.status
        iters = int(getattr(prob.solver_stats, "num_iters", 0) or 0)
        if stt in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return _make_result(st, data, None, "infeasible", iterations=iters, setup_time_s=self.setup_time_s,
                                solve_time_s=elapsed, backend=self.backend, message=f"cvxpy/clarabel: {stt}")
        if stt == cp.OPTIMAL:
            status: Status = "optimal"
        elif stt == cp.OPTIMAL_INACCURATE:
            status = "max_iter"
        else:
            return _make_result(st, data, None, "failed", iterations=iters, setup_time_s=self.setup_time_s,
                                solve_time_s=elapsed, backend=self.backend, message=f"cvxpy/clarabel: {stt}")
        mu = np.zeros((st.N, st.c))
        if c_hi is not None:
            mu[hi_fin] += np.asarray(c_hi.dual_value).ravel()
        if c_lo is not None:
            mu[lo_fin] -= np.asarray(c_lo.dual_value).ravel()
        return _make_result(st, data, np.asarray(w.value).ravel(), status, iterations=iters,
                            setup_time_s=self.setup_time_s, solve_time_s=elapsed, backend=self.backend,
                            multipliers=mu, message=f"cvxpy/clarabel: {stt}")


# ----------------------------------------------------------------------------------
# condensed baseline
# ----------------------------------------------------------------------------------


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

    _check_compatible(structure, data)
    st = structure
    N, p, c = st.N, st.p, st.c
    t0 = time.perf_counter()
    free = _scan(st._scan_forward, st.x0, np.zeros((N, st.n)))
    X_imp = _scan(st._scan_forward, np.zeros(st.n), np.r_[st.B[None, :], np.zeros((N - 1, st.n))])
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
    cost = 0.5 * cp.sum_squares(cp.multiply(np.sqrt(data.r), w)) + data.q @ w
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
        return _make_result(st, data, None, "failed", iterations=0, setup_time_s=setup,
                            solve_time_s=time.perf_counter() - t1, backend="condensed-cvxpy", message=str(err))
    stt = prob.status
    status: Status = ("optimal" if stt == cp.OPTIMAL else "infeasible" if stt in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
                      else "max_iter" if stt == cp.OPTIMAL_INACCURATE else "failed")
    wv = None if w.value is None or status == "infeasible" else np.asarray(w.value).ravel()
    return _make_result(st, data, wv, status, iterations=int(getattr(prob.solver_stats, "num_iters", 0) or 0),
                        setup_time_s=setup, solve_time_s=time.perf_counter() - t1, backend="condensed-cvxpy",
                        message=f"cvxpy default solver {getattr(prob.solver_stats, 'solver_name', '')}: {stt}")
