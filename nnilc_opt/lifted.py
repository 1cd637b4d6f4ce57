"""Lifted (supervector) operators of discrete LTI systems.

Over a trial of ``N`` samples a causal SISO system with Markov parameters
:math:`h_0, h_1, \\dots` acts on a signal as the lower-triangular **Toeplitz**
matrix

.. math::

    G = \\begin{bmatrix} h_0 & & & \\\\ h_1 & h_0 & & \\\\ \\vdots & & \\ddots & \\\\
        h_{N-1} & \\cdots & h_1 & h_0 \\end{bmatrix},
    \\qquad y = G u \\;\\Leftrightarrow\\; y_k = \\sum_{i=0}^{k} h_{k-i} u_i

(Bristow, Tharayil, Alleyne, IEEE CSM 26(3), 2006, Sec. "Lifted-system
representation"). :class:`ToeplitzOperator` stores only the ``N`` Markov
parameters and applies ``G`` and ``G^T`` by FFT in :math:`O(N \\log N)`; a dense
matrix is built only by :meth:`ToeplitzOperator.dense`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.fft as sfft
import scipy.linalg as sla
from scipy.sparse.linalg import LinearOperator

from .errors import ParameterError, SamplingTimeError, SignalError
from .plant import DiscreteSS, Rig

__all__ = [
    "as_discrete_ss",
    "markov_parameters",
    "relative_degree",
    "ToeplitzOperator",
    "LiftedLoop",
    "structural_siso",
]


def as_discrete_ss(sys, dt: float | None = None) -> DiscreteSS:
    """Accept a python-control system, a scipy ``dlti``, a :class:`DiscreteSS`, or ``(A, B, C, D, dt)``.

    Parameters
    ----------
    sys : object
    dt : float, optional
        Expected sampling time; a mismatch raises :class:`SamplingTimeError`.
    """
    if isinstance(sys, DiscreteSS):
        out = sys
    elif isinstance(sys, tuple) and len(sys) == 5:
        out = DiscreteSS(*sys)
    else:
        out = None
        try:
            import control as ct

            if isinstance(sys, (ct.StateSpace, ct.TransferFunction)):
                if not sys.isdtime(strict=True) or sys.dt is True:
                    raise SamplingTimeError("sys.dt: expected a discrete-time system with a numeric sampling time")
                s = ct.ss(sys)
                out = DiscreteSS(s.A, s.B, s.C, s.D, float(s.dt))
        except ImportError:  # pragma: no cover - control is a dependency
            pass
        if out is None:
            import scipy.signal as ss

            if isinstance(sys, ss.dlti):
                s = sys.to_ss()
                if s.dt is None:
                    raise SamplingTimeError("sys.dt: expected a discrete-time dlti with a sampling time")
                out = DiscreteSS(s.A, s.B, s.C, s.D, float(s.dt))
        if out is None:
            raise ParameterError(
                f"sys: expected a python-control discrete system, scipy dlti, DiscreteSS or (A, B, C, D, dt), got {type(sys).__name__}"
            )
    if dt is not None and abs(out.dt - dt) > 1e-12 * dt:
        raise SamplingTimeError(f"sys.dt: expected {dt}, got {out.dt}")
    return out


def markov_parameters(sys, N: int, out: int = 0, inp: int = 0) -> np.ndarray:
    """First ``N`` Markov parameters :math:`h_0 = D, h_k = C A^{k-1} B` of ``sys``.

    Computed by block doubling (:math:`\\log_2 N` matrix products), not by a
    per-sample loop. Note that python-control's discrete ``impulse_response``
    scales by ``1/dt``; these are the raw unit-pulse responses.
    """
    s = as_discrete_ss(sys)
    if not isinstance(N, (int, np.integer)) or N < 1:
        raise ParameterError(f"N: expected a positive integer, got {N!r}")
    A = s.A
    b = s.B[:, [inp]]
    c = s.C[[out], :]
    n = A.shape[0]
    h = np.empty(N)
    h[0] = s.D[out, inp]
    if N == 1:
        return h
    # K = [B, AB, A^2 B, ...] grown by doubling: K_{2m} = [K_m, A^m K_m]
    K = b.copy()
    Am = A.copy()
    while K.shape[1] < N - 1:
        K = np.hstack([K, Am @ K])
        Am = Am @ Am
    h[1:] = (c @ K[:, : N - 1]).ravel()
    if not np.all(np.isfinite(h)):
        raise ParameterError("sys: Markov parameters overflow over the horizon (unstable system?)")
    return h


def relative_degree(h: np.ndarray, tol: float = 1e-12) -> int:
    r"""Relative degree of a SISO map from its Markov parameters ``h``: the index of the first one whose modulus
    exceeds ``tol`` times the largest (``h.size`` when all are zero: the input never reaches the output).

    A ZOH loop of relative degree ``d`` has :math:`h_0 = \dots = h_{d-1} = 0`; ``tol`` separates structural zeros
    from round-off. The one relative degree of the package (the laws' workspaces, the stability check).
    """
    h = np.asarray(h)
    scale = np.max(np.abs(h)) if h.size else 0.0
    nz = np.flatnonzero(np.abs(h) > tol * scale) if scale > 0 else np.array([], int)
    return int(nz[0]) if nz.size else int(h.size)


def structural_siso(ss: DiscreteSS, out: int, inp: int) -> DiscreteSS:
    """The channel ``inp -> out`` of ``ss`` without the states that structurally cannot matter.

    A state is kept when it is reachable from the input through the sparsity graph of
    ``A`` (an edge ``j -> i`` where ``A[i, j] != 0``) and reaches the output. This is exact
    (no tolerance: a structural zero is an exact zero) and removes, e.g., the other blocks of
    a block-diagonal realization (:meth:`nnilc_opt.systems.ILCProblem.from_closed_loops`).
    When every state is kept the result is ``ss.siso(out, inp)`` itself.
    """
    full = ss.siso(out, inp)
    n = ss.nx
    if n == 0:
        return full
    adj = ss.A != 0

    def closure(seed: np.ndarray, M: np.ndarray) -> np.ndarray:
        seen = seed.copy()
        frontier = seed.copy()
        while frontier.any():
            nxt = M[:, frontier].any(axis=1) & ~seen
            seen |= nxt
            frontier = nxt
        return seen

    reach = closure(full.B[:, 0] != 0, adj)
    obs = closure(full.C[0] != 0, adj.T)
    keep = reach & obs
    if keep.all():
        return full
    k = np.flatnonzero(keep)
    return DiscreteSS(full.A[np.ix_(k, k)], full.B[k], full.C[:, k], full.D, full.dt)


class ToeplitzOperator(LinearOperator):
    """Lower-triangular Toeplitz operator of a causal SISO system over ``N`` samples.

    Parameters
    ----------
    h : array_like, shape (N,)
        Markov parameters :math:`h_0 .. h_{N-1}`.
    dt : float
        Sampling time (kept for provenance and composition checks).

    Notes
    -----
    ``matvec`` is the truncated linear convolution :math:`y_k = \\sum_{i\\le k} h_{k-i} u_i`,
    computed by a real FFT of length ``next_fast_len(2N - 1)``; ``rmatvec`` uses
    :math:`G^T = J G J` with the reversal :math:`J`. Memory is :math:`O(N)`.
    Works on 1-D signals and on ``(N, B)`` blocks (``matmat``).
    """

    def __init__(self, h, dt: float = 1.0):
        h = np.asarray(h, dtype=float).reshape(-1)
        if h.size == 0 or not np.all(np.isfinite(h)):
            raise SignalError("h: expected a non-empty finite Markov-parameter sequence")
        N = h.size
        super().__init__(dtype=np.float64, shape=(N, N))
        self.h = h
        self.dt = float(dt)
        self._nfft = sfft.next_fast_len(2 * N - 1, real=True)
        self._H = sfft.rfft(h, self._nfft)

    @classmethod
    def from_system(cls, sys, N: int, out: int = 0, inp: int = 0) -> "ToeplitzOperator":
        s = as_discrete_ss(sys)
        return cls(markov_parameters(s, N, out, inp), s.dt)

    @property
    def N(self) -> int:
        return self.shape[0]

    def _conv(self, x, axis=0):
        X = sfft.rfft(x, self._nfft, axis=axis)
        H = self._H if x.ndim == 1 else self._H[:, None]
        return sfft.irfft(X * H, self._nfft, axis=axis)[: self.N]

    def _matvec(self, x):
        x = np.asarray(x, dtype=float).reshape(-1)
        return self._conv(x)

    def _rmatvec(self, x):
        x = np.asarray(x, dtype=float).reshape(-1)
        return self._conv(x[::-1])[::-1]

    def _matmat(self, X):
        return self._conv(np.asarray(X, dtype=float), axis=0)

    def _rmatmat(self, X):
        X = np.asarray(X, dtype=float)
        return self._conv(X[::-1], axis=0)[::-1]

    def _adjoint(self):
        return _TransposedToeplitz(self)

    def dense(self) -> np.ndarray:
        """The explicit N×N matrix (only on request: O(N²) memory)."""
        return sla.toeplitz(self.h, np.zeros(self.N))

    def compose(self, other: "ToeplitzOperator") -> "ToeplitzOperator":
        """``self @ other`` as a Toeplitz operator (causal systems in series)."""
        if not isinstance(other, ToeplitzOperator) or other.N != self.N:
            raise ParameterError("other: expected a ToeplitzOperator of the same size")
        if abs(other.dt - self.dt) > 1e-12 * max(self.dt, 1e-300):
            raise SamplingTimeError(f"other.dt: expected {self.dt}, got {other.dt}")
        return ToeplitzOperator(self._conv(other.h), self.dt)

    def __matmul__(self, other):
        if isinstance(other, ToeplitzOperator):
            return self.compose(other)
        return super().__matmul__(other)


class _TransposedToeplitz(LinearOperator):
    def __init__(self, T: ToeplitzOperator):
        super().__init__(dtype=np.float64, shape=T.shape)
        self.T = T

    def _matvec(self, x):
        return self.T._rmatvec(x)

    def _rmatvec(self, x):
        return self.T._matvec(x)

    def _matmat(self, X):
        return self.T._rmatmat(X)

    def _rmatmat(self, X):
        return self.T._matmat(X)

    def _adjoint(self):
        return self.T

    def dense(self):
        return self.T.dense().T


@dataclass(frozen=True, eq=False)
class LiftedLoop:
    """The lifted maps of a linear closed loop (a rig's or an :class:`~nnilc_opt.systems.ILCProblem`'s) for one architecture.

    Attributes
    ----------
    ss : DiscreteSS
        Closed loop with inputs ``[r, u]`` and outputs ``[y, v]`` (see :func:`nnilc_opt.plant.closed_loop`).
    N : int
    architecture : {"serial", "parallel"}
    """

    ss: DiscreteSS
    N: int
    architecture: str

    @classmethod
    def from_rig(cls, rig: Rig, N: int, architecture: str | None = None) -> "LiftedLoop":
        """From anything with ``closed_loop(architecture)`` and ``architecture``: a :class:`Rig` or an ILCProblem."""
        arch = architecture or rig.architecture
        return cls(rig.closed_loop(arch), int(N), arch)

    @property
    def dt(self) -> float:
        return self.ss.dt

    @cached_property
    def G(self) -> ToeplitzOperator:
        """Learned signal -> output (mm/mm serial, mm/V parallel)."""
        return ToeplitzOperator.from_system(self.ss, self.N, out=0, inp=1)

    @cached_property
    def T_vu(self) -> ToeplitzOperator:
        """Learned signal -> total actuator command (V per unit of u)."""
        return ToeplitzOperator.from_system(self.ss, self.N, out=1, inp=1)

    @cached_property
    def T_yr(self) -> ToeplitzOperator:
        """Reference -> output (the complementary sensitivity of the feedback loop)."""
        return ToeplitzOperator.from_system(self.ss, self.N, out=0, inp=0)

    @cached_property
    def T_vr(self) -> ToeplitzOperator:
        """Reference -> total actuator command."""
        return ToeplitzOperator.from_system(self.ss, self.N, out=1, inp=0)

    def siso(self, out: str, inp: str) -> DiscreteSS:
        """State-space of one channel: ``out`` in {"y", "v"}, ``inp`` in {"r", "u"} (see :func:`structural_siso`)."""
        return structural_siso(self.ss, {"y": 0, "v": 1}[out], {"r": 0, "u": 1}[inp])

    def relative_degree(self, tol: float = 0.0) -> int:
        """Index of the first nonzero Markov parameter of ``G`` (:func:`relative_degree` with ``tol``)."""
        return relative_degree(self.G.h, tol)
