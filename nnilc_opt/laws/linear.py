r"""The linear form of an ILC law: what one update is on the linear loop, as data a checker reads.

Every law in :mod:`nnilc_opt.laws` owns its linear form (``law.linear_form(ws)``): on the
linear loop one update is the affine map :math:`u_{j+1} = A u_j + B e_j + c`, and its
homogeneous part, with the adjoint and the frequency responses, is a :class:`LinearUpdate`.
The convergence checker (:mod:`nnilc_opt.stability`) consumes this interface only, so a new
law written in one file is checked with no edit to the checker.

For the laws :math:`u_{j+1} = Q(u_j + L e_j)` (paper Eq. 3) the trial map is
:math:`T = Q(I - LG)` (Bristow, Tharayil, Alleyne, IEEE CSM 26(3), 2006); :func:`filter_update`
builds the :class:`LinearUpdate` of that form from ``L`` (its forward map, adjoint and frequency
response) and ``Q``. This module is below the laws and the checker: it imports neither.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from ..errors import SolverError, StabilityConfigError
from ..filters import QFilter
from ..validation import integer, real
from ..plant import freqresp  # noqa: F401 - re-exported: the one frequency response lives with DiscreteSS

__all__ = [
    "LinearUpdate",
    "LearningFilter",
    "BackwardForwardQFilter",
    "filter_update",
    "scaled_update",
    "pick_adjoint",
    "dot_test",
    "freqresp",
    "noilc_solver",
    "advance",
    "advance_adjoint",
    "delay",
    "causal_filter",
    "anticausal_filter",
]


# =============================================================================
# elementary finite-horizon operators and their adjoints
# =============================================================================
def advance(e: np.ndarray, d: int, fill: str) -> np.ndarray:
    """``es[:N-d] = e[d:]``; the last ``d`` samples zero (``fill="zero"``) or held at ``e[-1]``."""
    if d == 0:
        return np.array(e, dtype=float, copy=True)
    N = e.shape[-1]
    es = np.zeros_like(e, dtype=float)
    es[: N - d] = e[d:]
    if fill == "hold":
        es[N - d:] = e[-1]
    return es


def advance_adjoint(z: np.ndarray, d: int, fill: str) -> np.ndarray:
    """Adjoint of :func:`advance`."""
    if d == 0:
        return np.array(z, dtype=float, copy=True)
    N = z.shape[-1]
    r = np.zeros_like(z, dtype=float)
    r[d:] = z[: N - d]
    if fill == "hold":
        r[N - 1] += np.sum(z[N - d:])
    return r


def delay(x: np.ndarray, d: int) -> np.ndarray:
    """``y[d:] = x[:N-d]`` (a pure delay of ``d`` samples, zeros first)."""
    if d == 0:
        return np.array(x, dtype=float, copy=True)
    y = np.zeros_like(x, dtype=float)
    y[d:] = x[: x.shape[-1] - d]
    return y


def causal_filter(b, a, x):
    """Causal filtering with zero initial conditions (lower-triangular Toeplitz)."""
    from scipy.signal import lfilter  # lazy: scipy.signal costs ~0.5 s of import (docs/install.md)

    return lfilter(b, a, x)


def anticausal_filter(b, a, x):
    """Time-reversed causal filtering: the transpose of :func:`causal_filter`."""
    from scipy.signal import lfilter  # lazy: scipy.signal costs ~0.5 s of import (docs/install.md)

    return lfilter(b, a, x[::-1])[::-1]


def dot_test(apply, rapply, n: int, seed: int = 12345, pairs: int = 2) -> float:
    """Largest relative mismatch of :math:`\\langle Ax, y\\rangle - \\langle x, A^T y\\rangle` over seeded random pairs."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(pairs):
        x, y = rng.standard_normal(n), rng.standard_normal(n)
        ax, aty = apply(x), rapply(y)
        scale = max(np.linalg.norm(ax) * np.linalg.norm(y), np.linalg.norm(x) * np.linalg.norm(aty), 1e-300)
        worst = max(worst, abs(float(ax @ y - x @ aty)) / scale)
    return worst


def pick_adjoint(apply, candidates: dict, N: int, who: str) -> Callable:
    """The first candidate adjoint of ``apply`` that passes the dot-product test (relative 1e-9)."""
    errs = {}
    for k, rap in candidates.items():
        err = dot_test(apply, rap, N)
        errs[k] = err
        if err < 1e-9:
            return rap
    raise SolverError(
        f"{who}: no adjoint matches the law's learning operator (dot-product test mismatch {errs}); "
        "the law's implementation changed: update its linear_form")


def _poly_zinv(c, zinv):
    """``c[0] + c[1] z^-1 + ...`` for coefficients in descending powers of z (equal-length form)."""
    return np.polyval(np.asarray(c, float)[::-1], zinv)


# =============================================================================
# the linear form
# =============================================================================
@dataclass(frozen=True, eq=False)
class LinearUpdate:
    r"""The homogeneous linear part of one ILC update, :math:`u_{j+1} = A u_j + B e_j`.

    Attributes
    ----------
    step : callable ``(u, e) -> u_next``
        Exactly the law's update (its own operators) with the affine terms removed.
    step_adjoint : callable ``y -> (A^T y, B^T y)``
    A_freq, L_freq : callable ``freqs_hz -> complex array``
        :math:`A(e^{j\omega})` (the effective Q) and :math:`L` with :math:`B = A L`.
    lead : int
        Time advance of ``L`` (samples): ``(L e)_k`` depends on ``e`` up to ``k + lead``
        when ``causal_L``.
    causal_L, causal_A : bool
        Structure: L causal after the advance; A lower-triangular (causal or no Q).
    gain, gain_name : float or None, str
        The scalar learning gain ``L = gain * L1`` (β, or the PD gain scale) if any.
    q : QFilter or None
    name : str
    noilc : tuple or None
        ``(we, wdu, wu)`` for norm-optimal laws (closed-form rate bound).
    notes : tuple of str
    inverse_based : bool
        ``L`` is β times an inverse of the nominal model: Harte's condition (paper Eq. 6) applies.
    constrained : bool
        The law adds constraints the linear form leaves out (analysed with them inactive).
    """

    step: Callable
    step_adjoint: Callable
    A_freq: Callable
    L_freq: Callable
    lead: int
    causal_L: bool
    causal_A: bool
    gain: float | None
    gain_name: str
    q: QFilter | None
    name: str
    noilc: tuple | None = None
    notes: tuple = ()
    inverse_based: bool = False
    constrained: bool = False


@dataclass(frozen=True)
class LearningFilter:
    r"""A user-supplied causal LTI learning filter, applied with a time advance.

    .. math::

        (L e)_k = \text{gain}\cdot\bigl[b(z)/a(z)\bigr]\, e_{k + \text{lead}},

    with ``b``, ``a`` in descending powers of z (``len(b) <= len(a)``: proper), zero
    initial conditions, and the advanced signal zero beyond the horizon. ``lead`` is
    usually the relative degree of ``G`` (what :class:`~nnilc_opt.laws.PDTypeILC` does).

    Raises
    ------
    StabilityConfigError
        Non-proper filter (``len(b) > len(a)``), a pole on/outside the unit circle,
        ``gain <= 0``, non-finite coefficients.
    """

    b: tuple
    a: tuple
    ts: float
    lead: int = 0
    gain: float = 1.0
    name: str = "custom L"

    def __post_init__(self):
        try:
            b = np.atleast_1d(np.asarray(self.b, dtype=float))
            a = np.atleast_1d(np.asarray(self.a, dtype=float))
        except (TypeError, ValueError):
            raise StabilityConfigError(f"L.b/L.a: expected sequences of numbers, got {self.b!r}, {self.a!r}") from None
        if b.ndim != 1 or a.ndim != 1 or b.size == 0 or a.size == 0 or not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))):
            raise StabilityConfigError(f"L.b/L.a: expected non-empty finite 1-D coefficient sequences, got {self.b!r}, {self.a!r}")
        if a[0] == 0:
            raise StabilityConfigError(f"L.a[0]: expected a non-zero leading denominator coefficient, got a = {a.tolist()}")
        if b.size > a.size:
            raise StabilityConfigError(
                f"L: expected a proper learning filter, len(b) <= len(a) in descending powers of z, got len(b) = {b.size} "
                f"> len(a) = {a.size}; express a non-causal advance with lead=")
        poles = np.roots(a)
        if poles.size and np.max(np.abs(poles)) >= 1.0:
            raise StabilityConfigError(
                f"L.a: expected all poles strictly inside the unit circle, largest modulus {np.max(np.abs(poles)):.6g}")
        real("L.ts", self.ts, lo=0.0, lo_open=True, error=StabilityConfigError)
        integer("L.lead", self.lead, lo=0, error=StabilityConfigError)
        real("L.gain (beta)", self.gain, lo=0.0, lo_open=True, error=StabilityConfigError)
        object.__setattr__(self, "b", tuple(b.tolist()))
        object.__setattr__(self, "a", tuple(a.tolist()))

    def _ba(self):
        a = np.asarray(self.a, float)
        b = np.zeros_like(a)
        b[a.size - len(self.b):] = self.b
        return b, a

    def apply(self, e: np.ndarray) -> np.ndarray:
        b, a = self._ba()
        return self.gain * causal_filter(b, a, advance(np.asarray(e, float), self.lead, "zero"))

    def rapply(self, z: np.ndarray) -> np.ndarray:
        b, a = self._ba()
        return self.gain * advance_adjoint(anticausal_filter(b, a, np.asarray(z, float)), self.lead, "zero")

    def frequency_response(self, freqs_hz) -> np.ndarray:
        b, a = self._ba()
        w = 2 * np.pi * np.asarray(freqs_hz, float) * self.ts
        zinv = np.exp(-1j * w)
        return self.gain * _poly_zinv(b, zinv) / _poly_zinv(a, zinv) * np.exp(1j * w * self.lead)


@dataclass(frozen=True)
class BackwardForwardQFilter(QFilter):
    r"""A zero-phase Q applied backward first, then forward: :math:`u \mapsto T_q J T_q J u = T_q T_q^{\mathsf T} u`.

    :class:`~nnilc_opt.filters.QFilter` with ``zero_phase=True`` filters forward first
    (:math:`T_q^{\mathsf T} T_q`). IterativeLearningControl2.jl's ``lsim_zerophase`` filters
    the reversed signal, reverses and filters again, with zero initial conditions in both
    passes and the second output *not* reversed: :math:`T_q J T_q J`. Both are symmetric
    positive semi-definite with the effective response :math:`|Q|^2`; they differ only by
    the end effects at the two ends of the horizon (which end is transient-free). This type
    exists to reproduce the peer's numbers (``docs/problem.md``); ``zero_phase`` must be True.
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.zero_phase:
            raise StabilityConfigError("BackwardForwardQFilter.zero_phase: expected True (it is a two-pass filter)")

    def apply(self, x: np.ndarray) -> np.ndarray:
        """:math:`T_q J T_q J x` (time on the last axis, zero initial conditions)."""
        x = np.asarray(x, dtype=float)
        if x.ndim not in (1, 2) or x.size == 0 or not np.all(np.isfinite(x)):
            from ..errors import SignalError

            raise SignalError(f"x: expected a non-empty finite 1-D or 2-D signal, got shape {x.shape}")
        return self._causal(self._causal_adjoint(x))

    def rapply(self, x: np.ndarray) -> np.ndarray:
        """The operator is symmetric: the adjoint is :meth:`apply`."""
        return self.apply(x)

    def dense(self, N: int) -> np.ndarray:
        """The explicit ``N x N`` matrix :math:`T_q T_q^{\\mathsf T}` (small ``N`` only)."""
        Tq = QFilter(self.b, self.a, self.ts, zero_phase=False).dense(N)
        return Tq @ Tq.T

    def lifted(self, N: int):
        from scipy.sparse.linalg import LinearOperator

        return LinearOperator((N, N), matvec=self.apply, rmatvec=self.apply, dtype=np.float64)


def filter_update(L, q: QFilter | None, *, rapply: Callable | None = None,
                  L_freq: Callable | None = None, lead: int = 0, causal_L: bool = False, gain: float | None = None,
                  gain_name: str = "", name: str = "", inverse_based: bool = False) -> LinearUpdate:
    r"""The update :math:`u_{j+1} = Q(u_j + L e_j)` (paper Eq. 3) as a :class:`LinearUpdate`.

    ``L`` is a :class:`LearningFilter` or a callable ``e -> L e``; for a callable give its
    adjoint ``rapply`` and frequency response ``L_freq``.
    """
    if isinstance(L, LearningFilter):
        apply, rapply, L_freq = L.apply, L.rapply, L.frequency_response
        lead, causal_L, gain, gain_name, name = L.lead, True, L.gain, "gain", name or L.name
    else:
        apply = L
        if rapply is None or L_freq is None:
            raise StabilityConfigError("L: a callable learning operator needs its adjoint (rapply=) and L_freq=")
    if q is None:
        def step(u, e):
            return u + apply(e)

        def step_adjoint(y):
            return y, rapply(y)

        def A_freq(f):
            return np.ones(np.shape(f), dtype=complex)
    else:
        def step(u, e):
            return q.apply(u + apply(e))

        def step_adjoint(y):
            z = q.rapply(y)
            return z, rapply(z)

        A_freq = q.effective_frequency_response
    return LinearUpdate(step, step_adjoint, A_freq, L_freq, int(lead), bool(causal_L),
                        q is None or not q.zero_phase, gain, gain_name, q, name or "Q(u + L e)",
                        inverse_based=bool(inverse_based))


def scaled_update(upd: LinearUpdate, gain: float) -> LinearUpdate:
    """The same update with the learning gain set to ``gain`` (``L -> (gain / upd.gain) L``), any gain > 0."""
    if not upd.gain:
        raise StabilityConfigError(f"{upd.name}: the law has no scalar learning gain")
    s = float(gain) / float(upd.gain)
    step, step_adj, lfreq = upd.step, upd.step_adjoint, upd.L_freq
    return replace(upd, step=lambda u, e: step(u, s * np.asarray(e, float)),
                   step_adjoint=lambda y: (lambda ab: (ab[0], s * ab[1]))(step_adj(y)),
                   L_freq=lambda f: s * lfreq(f), gain=float(gain))


# =============================================================================
# norm-optimal: the banded direct solver of (we G'G + rho I) w = y
# =============================================================================
def noilc_solver(sys, N: int, we: float, rho: float) -> Callable[[np.ndarray], np.ndarray]:
    r"""A direct solver of :math:`(w_e G^{\mathsf T} G + \rho I)\,w = y` for the lifted ``G`` of ``sys``.

    The optimality conditions of :math:`\min_w \tfrac{w_e}{2}\|Gw\|^2 + \tfrac{\rho}{2}\|w\|^2 - y^{\mathsf T}w`
    with the state recursion :math:`x_{k+1} = A x_k + B w_k`, :math:`z_k = C x_k + D w_k`, :math:`x_0 = 0`:

    .. math::

        \lambda_k = A^{\mathsf T}\lambda_{k+1} + w_e C^{\mathsf T} z_k,\quad \lambda_N = 0, \qquad
        \rho\, w_k + w_e D z_k + B^{\mathsf T}\lambda_{k+1} = y_k,

    form a sparse banded system in :math:`(x_k, w_k, \lambda_k)` of size :math:`N(2n + 1)`, factored once
    (SuperLU) and solved in :math:`O(N n^2)` per right-hand side. Same solution as the Riccati
    recursion of :func:`nnilc_opt.laws.norm_optimal.riccati_solve` (the law's linear form checks this).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    A, B, C = sys.A, sys.B[:, 0], sys.C[0]
    D = float(sys.D[0, 0])
    n = A.shape[0]
    bs = 2 * n + 1
    rows, cols, vals = [], [], []

    def add(r, c, v):
        rows.append(r)
        cols.append(c)
        vals.append(v)

    for k in range(N):
        b = k * bs
        xk, wk, lk = b, b + n, b + n + 1
        # E1: x_k - A x_{k-1} - B w_{k-1} = 0   (x_0 = 0)
        for i in range(n):
            add(xk + i, xk + i, 1.0)
            if k > 0:
                pb = (k - 1) * bs
                for j in range(n):
                    if A[i, j] != 0.0:
                        add(xk + i, pb + j, -A[i, j])
                if B[i] != 0.0:
                    add(xk + i, pb + n, -B[i])
        # E2: lambda_k - A' lambda_{k+1} - we C' (C x_k + D w_k) = 0
        for i in range(n):
            add(lk + i, lk + i, 1.0)
            if k + 1 < N:
                nb = (k + 1) * bs + n + 1
                for j in range(n):
                    if A[j, i] != 0.0:
                        add(lk + i, nb + j, -A[j, i])
            for j in range(n):
                v = we * C[i] * C[j]
                if v != 0.0:
                    add(lk + i, xk + j, -v)
            if C[i] * D != 0.0:
                add(lk + i, wk, -we * C[i] * D)
        # E3: (rho + we D^2) w_k + we D C x_k + B' lambda_{k+1} = y_k
        add(wk, wk, rho + we * D * D)
        for j in range(n):
            if D * C[j] != 0.0:
                add(wk, xk + j, we * D * C[j])
        if k + 1 < N:
            nb = (k + 1) * bs + n + 1
            for j in range(n):
                if B[j] != 0.0:
                    add(wk, nb + j, B[j])
    K = sp.csc_matrix((vals, (rows, cols)), shape=(N * bs, N * bs))
    lu = splu(K, permc_spec="COLAMD")
    widx = np.arange(N) * bs + n

    def solve(y):
        rhs = np.zeros(N * bs)
        rhs[widx] = np.asarray(y, float).reshape(-1)
        return lu.solve(rhs)[widx]

    return solve
