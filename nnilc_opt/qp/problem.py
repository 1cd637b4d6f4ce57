r"""The QP of one constrained norm-optimal ILC trial (stated in :mod:`nnilc_opt.qp`): its structure, its data,
its answer.

:class:`QPStructure` holds the time-invariant matrices, :class:`QPData` the signals of one
trial (``zref``, ``Wz``, ``Ww``, ``cw``, ``lo``, ``hi``), :class:`QPResult` the answer of a
backend. :func:`simulate_states` is the exact forward recursion every backend's answer is
re-simulated with (states are never taken from a solver).

The validators at the top (:func:`as_float_array`, :func:`as_vector`, :func:`require_finite`,
:func:`readonly`) take the exception type to raise, so that structure errors are
:class:`~nnilc_opt.errors.ConfigError` and signal errors :class:`~nnilc_opt.errors.SignalError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal, get_args

import numpy as np

from ..errors import ConfigError, SignalError

__all__ = [
    "Status",
    "QPStructure",
    "QPData",
    "QPResult",
    "check_compatible",
    "simulate_states",
    "cost_outputs",
    "constraint_values",
    "objective",
    "scan",
    "scan_operators",
    "as_float_array",
    "as_vector",
    "require_finite",
    "readonly",
]

Status = Literal["optimal", "infeasible", "failed", "max_iter"]

_SCAN_BLOCK = 32  # block length of the chunked linear recursion in simulate_states


# ----------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------


def as_float_array(name: str, value: Any, exc: type[Exception]) -> np.ndarray:
    """``value`` as a real float64 array; ``exc`` naming ``name`` if it is None, complex or not numeric."""
    if value is None:
        raise exc(f"{name} is required (got None)")
    if np.iscomplexobj(value):
        raise exc(f"{name} must be real, got a complex array")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise exc(f"{name} must be a real numeric array, got {type(value).__name__}") from None
    return arr


def readonly(arr: np.ndarray) -> np.ndarray:
    """A C-contiguous, write-protected ``arr`` (the arrays a frozen dataclass keeps)."""
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


def require_finite(name: str, arr: np.ndarray, exc: type[Exception]) -> None:
    """Raise ``exc`` naming ``name`` and the first non-finite entry of ``arr``."""
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise exc(f"{name} must be finite; first non-finite entry at index {tuple(int(i) for i in bad)}")


def as_vector(name: str, value: Any, length: int, exc: type[Exception], *, column_ok: bool = True) -> np.ndarray:
    """A length-``length`` vector; ``(length, 1)`` is accepted and flattened."""
    arr = as_float_array(name, value, exc)
    if arr.ndim == 0 and length == 1:
        arr = arr.reshape(1)
    if column_ok and arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 1 or arr.shape[0] != length:
        raise exc(f"{name} must have shape ({length},), got {arr.shape}")
    return arr


def _output_rows(cname: str, C: Any, dname: str, D: Any, n: int, *, empty: bool) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``(C, D)`` of outputs ``C x + D w`` of an ``n``-state system, shapes ``(m, n)`` and ``(m,)``.

    A 1-D ``C`` is one row (with ``empty``, only if it has ``n`` entries; ``empty`` allows ``m = 0``).
    """
    C = as_float_array(cname, C, ConfigError)
    if C.ndim == 1 and (not empty or C.shape[0] == n):
        C = C.reshape(1, -1)
    if C.ndim != 2 or C.shape[1] != n or (C.shape[0] < 1 and not empty):
        rows = "(c, {n}) (c = 0 allowed)" if empty else "(p, {n}) with p >= 1"
        raise ConfigError(f"{cname} must have shape {rows.format(n=n)}, got {C.shape}")
    require_finite(cname, C, ConfigError)
    D = as_vector(dname, D, C.shape[0], ConfigError)
    require_finite(dname, D, ConfigError)
    return C, D


def _per_sample(name: str, value: Any, N: int) -> np.ndarray:
    """A finite ``(N,)`` signal; a scalar is broadcast (:class:`SignalError` naming ``name``)."""
    arr = as_float_array(name, value, SignalError)
    if arr.ndim == 0:
        arr = np.full(N, float(arr))
    arr = as_vector(name, arr, N, SignalError)
    require_finite(name, arr, SignalError)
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
        A = as_float_array("A", self.A, ConfigError)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
            raise ConfigError(f"A must be a square (n, n) matrix with n >= 1, got shape {A.shape}")
        require_finite("A", A, ConfigError)
        n = A.shape[0]
        B = as_vector("B", self.B, n, ConfigError)
        require_finite("B", B, ConfigError)
        Cz, Dz = _output_rows("Cz", self.Cz, "Dz", self.Dz, n, empty=False)
        Cc, Dc = _output_rows("Cc", self.Cc, "Dc", self.Dc, n, empty=True)
        N = self.N
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 2:
            raise ConfigError(f"N must be an integer >= 2, got {N!r}")
        x0 = np.zeros(n) if self.x0 is None else as_vector("x0", self.x0, n, ConfigError)
        require_finite("x0", x0, ConfigError)
        for name, arr in (("A", A), ("B", B), ("Cz", Cz), ("Dz", Dz), ("Cc", Cc), ("Dc", Dc), ("x0", x0)):
            object.__setattr__(self, name, readonly(arr))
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
    def scan_forward(self) -> tuple[np.ndarray, np.ndarray]:
        """Chunk operators of the forward recursion ``x_{k+1} = A x_k + u_k`` (see :func:`scan`)."""
        return scan_operators(self.A, _SCAN_BLOCK)

    @cached_property
    def scan_adjoint(self) -> tuple[np.ndarray, np.ndarray]:
        """Chunk operators of the costate recursion ``p_k = A^T p_{k+1} + s_k``, run backwards (see :func:`scan`)."""
        return scan_operators(self.A.T.copy(), _SCAN_BLOCK)

    @cached_property
    def state_scale(self) -> np.ndarray:
        r"""Diagonal state scaling ``s`` used by the sparse backends (``x = diag(s) x_s``).

        ``s_i`` is the root of the i-th diagonal entry of the discrete controllability
        Gramian of ``(A, B)`` over ``N`` samples, floored at ``1e-8`` of its largest entry,
        so that every scaled state answers a unit input with a unit-size response.
        """
        U = np.zeros((self.N, self.n))
        U[0] = self.B
        X = scan(self.scan_forward, np.zeros(self.n), U)
        s = np.sqrt(np.sum(X**2, axis=0))
        top = float(np.max(s)) if np.max(s) > 0 else 1.0
        return readonly(np.maximum(s, 1e-8 * top))


@dataclass(frozen=True, eq=False)
class QPData:
    r"""The per-trial signals of the ILC QP.

    The two input-cost fields are named for the QP input ``w`` (``Ww`` beside the output
    weight ``Wz``; ``cw`` its linear cost), so that neither reads as the reference ``r`` or
    the Q-filter ``Q`` of ``docs/notation.md``.  Constrained NOILC
    (:class:`~nnilc_opt.laws.ConstrainedNormOptimalILC`) sets ``zref = e_j``,
    ``Wz = 2 w_e``, ``Ww = 2 (w_du + w_u)`` and ``cw = 2 w_u u_j``.

    Parameters
    ----------
    zref : (N, p) array_like
        Reference of the cost outputs (``(N,)`` read as ``p = 1``).
    Wz : (N, p) array_like or float
        Non-negative output weights (a scalar is broadcast).
    Ww : (N,) array_like or float
        Positive quadratic weights :math:`W^w_k` of the input ``w`` (a scalar is broadcast).
    cw : (N,) array_like or float
        Linear cost :math:`c^w_k` of the input ``w`` (a scalar is broadcast).
    lo, hi : (N, c) array_like
        Bounds of the constraint rows, ``lo <= hi``; entries may be ``-inf`` / ``+inf``
        (``(N,)`` read as ``c = 1``).

    Raises
    ------
    SignalError
        Naming the field, on a shape mismatch, a non-finite entry (other than an
        infinite bound), ``lo > hi``, ``Ww <= 0`` or ``Wz < 0``.
    """

    zref: np.ndarray
    Wz: np.ndarray
    Ww: np.ndarray
    cw: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        zref = as_float_array("zref", self.zref, SignalError)
        if zref.ndim == 1:
            zref = zref.reshape(-1, 1)
        if zref.ndim != 2 or zref.shape[0] < 2 or zref.shape[1] < 1:
            raise SignalError(f"zref must have shape (N, p) with N >= 2, p >= 1, got {zref.shape}")
        require_finite("zref", zref, SignalError)
        N, p = zref.shape
        Wz = as_float_array("Wz", self.Wz, SignalError)
        if Wz.ndim == 0:
            Wz = np.full((N, p), float(Wz))
        elif Wz.ndim == 1 and p == 1:
            Wz = Wz.reshape(-1, 1)
        if Wz.shape != (N, p):
            raise SignalError(f"Wz must have shape ({N}, {p}) like zref (or be a scalar), got {Wz.shape}")
        require_finite("Wz", Wz, SignalError)
        if np.any(Wz < 0):
            raise SignalError(f"Wz must be >= 0, got min {Wz.min():.3g}")
        Ww, cw = (_per_sample(name, getattr(self, name), N) for name in ("Ww", "cw"))
        if np.any(Ww <= 0):
            raise SignalError(f"Ww must be > 0 at every sample, got min {Ww.min():.3g}")
        bounds = []
        for name in ("lo", "hi"):
            b = as_float_array(name, getattr(self, name), SignalError)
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
        for name, arr in (("zref", zref), ("Wz", Wz), ("Ww", Ww), ("cw", cw), ("lo", lo), ("hi", hi)):
            object.__setattr__(self, name, readonly(arr))

    @property
    def N(self) -> int:
        """Horizon."""
        return self.zref.shape[0]


def check_compatible(structure: QPStructure, data: QPData) -> None:
    """Raise (:class:`ConfigError` / :class:`SignalError`) unless ``data`` fits ``structure`` (``N``, ``p``, ``c``)."""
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


# ----------------------------------------------------------------------------------
# the exact forward recursion and the cost
# ----------------------------------------------------------------------------------


def scan_operators(A: np.ndarray, L: int) -> tuple[np.ndarray, np.ndarray]:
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


def scan(ops: tuple[np.ndarray, np.ndarray], x0: np.ndarray, U: np.ndarray) -> np.ndarray:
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
    w = as_vector("w", w, structure.N, SignalError)
    return scan(structure.scan_forward, structure.x0, w[:, None] * structure.B[None, :])


def cost_outputs(structure: QPStructure, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``z_k = C_z x_k + D_z w_k`` for ``k = 0..N-1``; shape ``(N, p)``."""
    return x[: structure.N] @ structure.Cz.T + w[:, None] * structure.Dz[None, :]


def constraint_values(structure: QPStructure, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``g_k = C_c x_k + D_c w_k`` for ``k = 0..N-1``; shape ``(N, c)``."""
    return x[: structure.N] @ structure.Cc.T + w[:, None] * structure.Dc[None, :]


def objective(structure: QPStructure, data: QPData, w: np.ndarray, x: np.ndarray | None = None) -> float:
    r"""Cost :math:`\sum_k \tfrac12\lVert z_k - z^\mathrm{ref}_k\rVert^2_{W^z_k} + \tfrac12 W^w_k w_k^2 + c^w_k w_k`.

    ``x`` is simulated from ``w`` when not given.
    """
    w = np.asarray(w, dtype=float)
    if x is None:
        x = simulate_states(structure, w)
    ez = cost_outputs(structure, x, w) - data.zref
    return float(0.5 * np.sum(data.Wz * ez**2) + 0.5 * np.sum(data.Ww * w**2) + np.sum(data.cw * w))
