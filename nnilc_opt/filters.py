r"""Q-filter design and (zero-phase) application, with the exact lifted form.

The ILC update of the paper (Eq. 3/5),

.. math::

    u_{j+1} = Q\,\bigl(u_j + L\,e_j\bigr),

is robustified by a low-pass filter :math:`Q`. This module holds one immutable
filter type, :class:`QFilter`, that designs :math:`Q` (paper Eq. 20 verbatim,
or a digital Butterworth low-pass), applies it to finite-horizon signals in a
causal or a zero-phase (forward-backward) mode, and returns the *exact* lifted
matrix of what :meth:`QFilter.apply` does, as a matrix-free
:class:`scipy.sparse.linalg.LinearOperator` or, on request, a dense array.

Lifted form
-----------
Let :math:`q_0, q_1, \dots` be the Markov parameters (impulse response) of the
causal :math:`Q(z)` and :math:`T_q \in \mathbb{R}^{N\times N}` the
lower-triangular Toeplitz matrix :math:`(T_q)_{kl} = q_{k-l}` for
:math:`k \ge l`. With zero initial conditions and no padding,

.. math::

    \text{causal:}\quad u \mapsto T_q u, \qquad
    \text{zero-phase:}\quad u \mapsto J T_q J\, T_q u = T_q^{\mathsf T} T_q u,

where :math:`J` is the exchange (flip) matrix and :math:`J T_q J = T_q^{\mathsf T}`
because :math:`T_q` is Toeplitz. The zero-phase operator is therefore symmetric
positive semi-definite and its frequency response is :math:`|Q(e^{j\omega t_s})|^2`
(away from the two ends of the horizon).

We deliberately use zero initial conditions in both passes. Gustafsson (1996)
shows how to choose the initial states of the forward and backward passes to
remove the end transients (this is what :func:`scipy.signal.filtfilt` does
approximately with padding); doing so makes the operator affine in the data
and its lifted matrix no longer :math:`T_q^{\mathsf T} T_q`. Exactness of the
lifted form is what the ILC convergence analysis needs, so we keep zero ICs.

References
----------
.. [1] Paper, Eq. 20 (the fourth-order Q-filter used with the Kalman filter).
.. [2] S. Butterworth, "On the theory of filter amplifiers", *Wireless
   Engineer* 7, 536-541, 1930; digital design by the bilinear transform with
   pre-warping as in :func:`scipy.signal.butter`.
.. [3] F. Gustafsson, "Determining the initial states in forward-backward
   filtering", *IEEE Trans. Signal Processing* 44(4), 988-992, 1996.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg
from scipy.sparse.linalg import LinearOperator

from nnilc_opt.errors import ParameterError, SignalError, StabilityConfigError
from nnilc_opt.validation import integer, sampling_time

__all__ = [
    "paper_eq20_coefficients",
    "butterworth_coefficients",
    "QFilter",
]

#: Number of grid points on (0, Nyquist] used to bracket the -3 dB crossing
#: before it is refined with :func:`scipy.optimize.brentq`.
_BANDWIDTH_GRID = 8192

#: Half-power ratio: "3 dB" means exactly :math:`1/\sqrt{2}` (3.0103 dB).
_HALF_POWER = 1.0 / math.sqrt(2.0)


# --------------------------------------------------------------------------- #
# validation helpers
# --------------------------------------------------------------------------- #
def _as_signal(x: object, name: str = "x") -> np.ndarray:
    """Return ``x`` as a finite float64 array of shape (N,) or (B, N)."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SignalError(f"{name} must be a real float array of shape (N,) or (B, N): {exc}") from None
    if arr.ndim not in (1, 2):
        raise SignalError(f"{name} must have shape (N,) or (B, N), got shape {arr.shape}")
    if arr.shape[-1] < 1:
        raise SignalError(f"{name} must have at least one sample on its last axis, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        n_bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise SignalError(f"{name} must be finite, got {n_bad} NaN/inf value(s)")
    return arr


def _as_freqs(freqs_hz: object) -> np.ndarray:
    try:
        f = np.asarray(freqs_hz, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SignalError(f"freqs_hz must be a real float array in Hz: {exc}") from None
    if not np.all(np.isfinite(f)):
        raise SignalError("freqs_hz must be finite")
    return f


def _as_coeffs(c: object, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(c, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a 1-D sequence of real floats: {exc}") from None
    if arr.ndim != 1 or arr.size < 1:
        raise ParameterError(f"{name} must be a non-empty 1-D sequence of floats, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must contain only finite coefficients, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


# --------------------------------------------------------------------------- #
# coefficient factories
# --------------------------------------------------------------------------- #
def paper_eq20_coefficients() -> tuple[np.ndarray, np.ndarray]:
    r"""Return the Q-filter of paper Eq. 20 as ``(b, a)``, descending powers of z.

    .. math::

        Q(z) = 10^{-2}\,
        \frac{0.3 z^4 + z^3 + 2 z^2 + z + 0.3}
             {z^4 - 2.61 z^3 + 2.72 z^2 - 1.31 z + 0.24}

    Returns
    -------
    b : ndarray, shape (5,)
        ``1e-2 * [0.3, 1, 2, 1, 0.3]``.
    a : ndarray, shape (5,)
        ``[1, -2.61, 2.72, -1.31, 0.24]``.

    Notes
    -----
    Numbers computed from the printed coefficients at :math:`t_s = 1` ms:

    * DC gain :math:`Q(1) = \sum b / \sum a = 0.046 / 0.04 = 1.15` (exactly,
      up to rounding). It is *above one*: the printed filter amplifies low
      frequencies by 1.21 dB. Because :math:`\sum a = 0.04` is a small
      difference of O(1) numbers, the DC gain is very sensitive to the
      2-decimal rounding of the denominator (a change of 0.005 in one
      coefficient moves it by about 12 %).
    * Poles: :math:`|p| = 0.8156` (complex pair), 0.6771, 0.5328, so the
      filter is stable.
    * Causal -3 dB (half-power, :math:`|Q| = |Q(1)|/\sqrt 2`) frequency:
      75.85 Hz. The magnitude is monotonically non-increasing from DC.
    * Zero-phase (forward-backward) effective response :math:`|Q|^2`:
      DC gain 1.3225, -3 dB frequency 50.48 Hz.

    The paper calls this "a fourth-order low-pass Butterworth filter", but
    the numerator is not the binomial :math:`(z+1)^4` of a bilinear-transform
    Butterworth design; the coefficients are used here exactly as printed.

    Source: paper Eq. 20.

    Examples
    --------
    >>> b, a = paper_eq20_coefficients()
    >>> round(float(b.sum() / a.sum()), 6)
    1.15
    """
    b = 1e-2 * np.array([0.3, 1.0, 2.0, 1.0, 0.3])
    a = np.array([1.0, -2.61, 2.72, -1.31, 0.24])
    return b, a


def butterworth_coefficients(order: int, cutoff_hz: float, ts: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Digital low-pass Butterworth filter ``(b, a)``, descending powers of z.

    Designed with :func:`scipy.signal.butter` (bilinear transform with
    frequency pre-warping), so that the causal filter satisfies exactly

    .. math::

        Q(1) = 1, \qquad |Q(e^{j 2\pi f_c t_s})| = 1/\sqrt{2}.

    Parameters
    ----------
    order : int
        Filter order, ``>= 1``.
    cutoff_hz : float
        Half-power (-3 dB) frequency of the causal filter in Hz,
        ``0 < cutoff_hz < 1 / (2 ts)``.
    ts : float
        Sampling time in s, ``> 0``.

    Returns
    -------
    b, a : ndarray, shape (order + 1,)
        Numerator and denominator coefficients.

    Raises
    ------
    ParameterError
        If ``order``, ``cutoff_hz`` or ``ts`` is out of range; the message
        names the field.

    Notes
    -----
    Applied zero-phase, the effective response is :math:`|Q|^2`, whose
    half-power point lies *below* ``cutoff_hz`` (the causal -3 dB point is
    the effective -6 dB point).
    """
    if isinstance(order, bool) or not isinstance(order, numbers.Integral) or int(order) < 1:
        raise ParameterError(f"order must be an integer >= 1, got {order!r}")
    ts = sampling_time(ts)
    nyquist = 0.5 / ts
    if isinstance(cutoff_hz, bool) or not isinstance(cutoff_hz, numbers.Real):
        raise ParameterError(f"cutoff_hz must be a float in (0, {nyquist:g}) Hz, got {cutoff_hz!r}")
    fc = float(cutoff_hz)
    if not (math.isfinite(fc) and 0.0 < fc < nyquist):
        raise ParameterError(
            f"cutoff_hz must be in (0, Nyquist = {nyquist:g}) Hz for ts = {ts:g} s, got {cutoff_hz!r}"
        )
    from scipy.signal import butter  # lazy: scipy.signal costs ~0.5 s of import (docs/install.md)

    b, a = butter(int(order), fc, btype="lowpass", analog=False, output="ba", fs=1.0 / ts)
    return np.asarray(b, dtype=np.float64), np.asarray(a, dtype=np.float64)


# --------------------------------------------------------------------------- #
# the filter type
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class QFilter:
    r"""An immutable, stable, proper discrete Q-filter and how it is applied.

    .. math::

        Q(z) = \frac{b_0 z^m + b_1 z^{m-1} + \dots + b_m}
                    {a_0 z^n + a_1 z^{n-1} + \dots + a_n}, \qquad m \le n.

    Parameters
    ----------
    b, a : tuple of float
        Numerator and denominator in *descending powers of z* (the
        convention of paper Eq. 20). If ``len(b) < len(a)`` the filter has a
        pure delay of ``len(a) - len(b)`` samples (``b`` is left-padded with
        zeros before it is handed to :func:`scipy.signal.lfilter`).
        Sequences and arrays are accepted and stored as tuples.
    ts : float
        Sampling time in s.
    zero_phase : bool, default True
        If True, :meth:`apply` filters forward then backward (effective
        response :math:`|Q|^2`, lifted matrix :math:`T_q^{\mathsf T} T_q`);
        if False, it filters causally (lifted matrix :math:`T_q`).
    name : str, default ""
        Free label, e.g. ``"paper Eq. 20"``.

    Raises
    ------
    ParameterError
        Non-finite coefficients, ``a[0] == 0``, an improper filter
        (``len(b) > len(a)``) or ``ts <= 0``.
    StabilityConfigError
        A pole on or outside the unit circle (the message gives the largest
        pole modulus).

    Notes
    -----
    Frequency responses are those of the *causal* :math:`Q(e^{j\omega t_s})`
    unless the method name says ``effective`` (the response of the operator
    :meth:`apply` actually implements, ignoring end effects of the finite
    horizon).

    Examples
    --------
    >>> q = QFilter.paper_eq20(ts=1e-3)
    >>> round(q.dc_gain(), 6), round(q.effective_dc_gain(), 6)
    (1.15, 1.3225)
    >>> x = np.ones(300)
    >>> bool(np.allclose(q.apply(x), q.dense(300) @ x))
    True
    """

    b: tuple[float, ...]
    a: tuple[float, ...]
    ts: float
    zero_phase: bool = True
    name: str = ""

    def __post_init__(self) -> None:
        b = _as_coeffs(self.b, "b")
        a = _as_coeffs(self.a, "a")
        if a[0] == 0.0:
            raise ParameterError(f"a[0] (leading denominator coefficient) must be non-zero, got a = {list(a)}")
        if len(b) > len(a):
            raise ParameterError(
                f"Q must be proper: len(b) <= len(a) (descending powers of z), got len(b) = {len(b)}, "
                f"len(a) = {len(a)}"
            )
        ts = sampling_time(self.ts)
        if not isinstance(self.zero_phase, (bool, np.bool_)):
            raise ParameterError(f"zero_phase must be a bool, got {self.zero_phase!r}")
        if not isinstance(self.name, str):
            raise ParameterError(f"name must be a str, got {self.name!r}")
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "ts", ts)
        object.__setattr__(self, "zero_phase", bool(self.zero_phase))
        poles = np.roots(np.asarray(a))
        if poles.size:
            rho = float(np.max(np.abs(poles)))
            if not rho < 1.0:
                raise StabilityConfigError(
                    f"Q must have all poles strictly inside the unit circle; largest pole modulus is "
                    f"{rho:.6g} (>= 1) for a = {list(a)}"
                )

    # ----------------------------------------------------------------- factories
    @classmethod
    def paper_eq20(cls, ts: float = 1e-3, zero_phase: bool = True) -> QFilter:
        """The Q-filter of paper Eq. 20 (see :func:`paper_eq20_coefficients`).

        The coefficients were designed for ``ts = 1e-3`` s; another ``ts``
        keeps the coefficients and rescales every frequency in Hz.
        """
        b, a = paper_eq20_coefficients()
        return cls(b=tuple(b), a=tuple(a), ts=ts, zero_phase=zero_phase, name="paper Eq. 20")

    @classmethod
    def butterworth(cls, order: int, cutoff_hz: float, ts: float, zero_phase: bool = True) -> QFilter:
        """A digital Butterworth low-pass (see :func:`butterworth_coefficients`)."""
        b, a = butterworth_coefficients(order, cutoff_hz, ts)
        return cls(
            b=tuple(b),
            a=tuple(a),
            ts=ts,
            zero_phase=zero_phase,
            name=f"Butterworth order {int(order)}, {float(cutoff_hz):g} Hz",
        )

    @classmethod
    def identity(cls, ts: float) -> QFilter:
        """:math:`Q = 1` (no filtering); both modes give the identity operator."""
        return cls(b=(1.0,), a=(1.0,), ts=ts, zero_phase=False, name="identity")

    # ----------------------------------------------------------------- internals
    def _ba(self) -> tuple[np.ndarray, np.ndarray]:
        """``(b, a)`` in the equal-length form :func:`scipy.signal.lfilter` expects."""
        a = np.asarray(self.a, dtype=np.float64)
        b = np.zeros_like(a)
        b[len(a) - len(self.b):] = self.b
        return b, a

    def _causal(self, x: np.ndarray) -> np.ndarray:
        from scipy.signal import lfilter  # lazy: scipy.signal costs ~0.5 s of import (docs/install.md)

        b, a = self._ba()
        return lfilter(b, a, x, axis=-1)

    def _causal_adjoint(self, x: np.ndarray) -> np.ndarray:
        # T_q' = J T_q J
        return np.flip(self._causal(np.flip(x, axis=-1)), axis=-1)

    # ----------------------------------------------------------------- application
    def apply(self, x: np.ndarray) -> np.ndarray:
        r"""Filter ``x`` along its last axis with zero initial conditions.

        .. math::

            \text{causal: } y = T_q x, \qquad
            \text{zero-phase: } y = \operatorname{flip}\bigl(\operatorname{lfilter}
            (b, a, \operatorname{flip}(\operatorname{lfilter}(b, a, x)))\bigr)
            = T_q^{\mathsf T} T_q x.

        No padding and zero initial conditions in both passes, so the map is
        exactly linear and equals ``self.dense(N) @ x``.

        Parameters
        ----------
        x : array_like, shape (N,) or (B, N)
            Finite signal(s); time on the last axis.

        Returns
        -------
        ndarray, same shape as ``x``, float64

        Raises
        ------
        SignalError
            Wrong number of dimensions, empty, or non-finite input.
        """
        x = _as_signal(x, "x")
        y = self._causal(x)
        if self.zero_phase:
            y = self._causal_adjoint(y)
        return y

    def rapply(self, x: np.ndarray) -> np.ndarray:
        r"""Apply the adjoint (transpose) of :meth:`apply`.

        .. math::

            \text{causal: } y = T_q^{\mathsf T} x = J T_q J x, \qquad
            \text{zero-phase: } y = (T_q^{\mathsf T} T_q)^{\mathsf T} x
            = \text{apply}(x).

        So that :math:`\langle \mathrm{apply}(x), y\rangle =
        \langle x, \mathrm{rapply}(y)\rangle` for all ``x, y``.

        Parameters
        ----------
        x : array_like, shape (N,) or (B, N)

        Returns
        -------
        ndarray, same shape as ``x``
        """
        if self.zero_phase:
            return self.apply(x)
        x = _as_signal(x, "x")
        return self._causal_adjoint(x)

    # ----------------------------------------------------------------- lifted form
    def impulse_response(self, N: int) -> np.ndarray:
        r"""First ``N`` Markov parameters :math:`q_0, \dots, q_{N-1}` of the causal Q.

        Returns
        -------
        ndarray, shape (N,)
        """
        N = integer("N", N, lo=1)
        impulse = np.zeros(N)
        impulse[0] = 1.0
        return self._causal(impulse)

    def lifted(self, N: int) -> LinearOperator:
        r"""Matrix-free lifted form of :meth:`apply` on a horizon of ``N`` samples.

        ``matvec`` is :meth:`apply`, ``rmatvec`` is :meth:`rapply`; memory is
        O(N). It equals :meth:`dense` to rounding.

        Returns
        -------
        scipy.sparse.linalg.LinearOperator, shape (N, N), dtype float64
        """
        N = integer("N", N, lo=1)

        def matvec(v: np.ndarray) -> np.ndarray:
            return self.apply(np.ravel(v))

        def rmatvec(v: np.ndarray) -> np.ndarray:
            return self.rapply(np.ravel(v))

        def matmat(V: np.ndarray) -> np.ndarray:
            return self.apply(np.asarray(V).T).T

        def rmatmat(V: np.ndarray) -> np.ndarray:
            return self.rapply(np.asarray(V).T).T

        return LinearOperator(
            shape=(N, N), matvec=matvec, rmatvec=rmatvec, matmat=matmat, rmatmat=rmatmat, dtype=np.float64
        )

    def dense(self, N: int) -> np.ndarray:
        r"""Explicit lifted matrix of :meth:`apply` (O(N^2) memory; on request only).

        .. math::

            \text{causal: } T_q, \qquad \text{zero-phase: } T_q^{\mathsf T} T_q,
            \qquad (T_q)_{kl} = q_{k-l}\ (k \ge l),\ 0 \text{ otherwise}.

        Returns
        -------
        ndarray, shape (N, N)
        """
        h = self.impulse_response(N)
        Tq = scipy.linalg.toeplitz(h, np.zeros(N))
        if self.zero_phase:
            return Tq.T @ Tq
        return Tq

    # ----------------------------------------------------------------- frequency domain
    def frequency_response(self, freqs_hz: np.ndarray) -> np.ndarray:
        r"""Complex :math:`Q(e^{j 2\pi f t_s})` of the causal filter at ``freqs_hz``.

        Returns
        -------
        ndarray, complex128, same shape as ``freqs_hz``
        """
        f = _as_freqs(freqs_hz)
        b, a = self._ba()
        zinv = np.exp(-2j * np.pi * f * self.ts)
        # Q = (b0 + b1 z^-1 + ...) / (a0 + a1 z^-1 + ...), Horner in z^-1
        num = np.polyval(b[::-1], zinv)
        den = np.polyval(a[::-1], zinv)
        return num / den

    def effective_frequency_response(self, freqs_hz: np.ndarray) -> np.ndarray:
        r"""Frequency response of the operator :meth:`apply` implements.

        .. math::

            \text{zero-phase: } |Q(e^{j\omega t_s})|^2 \ (\text{real}), \qquad
            \text{causal: } Q(e^{j\omega t_s}).

        End effects of the finite horizon (zero initial conditions) are not
        represented.

        Returns
        -------
        ndarray, complex128, same shape as ``freqs_hz``
            Always complex so the return type does not depend on the mode;
            for a zero-phase filter the imaginary part is exactly zero (take
            ``.real``).
        """
        h = self.frequency_response(freqs_hz)
        if self.zero_phase:
            return (np.abs(h) ** 2).astype(np.complex128)
        return h

    def dc_gain(self) -> float:
        r"""DC gain of the causal filter, :math:`Q(1) = \sum_i b_i / \sum_i a_i`."""
        return float(math.fsum(self.b) / math.fsum(self.a))

    def effective_dc_gain(self) -> float:
        r"""DC gain of :meth:`apply`: :math:`Q(1)^2` if zero-phase, else :math:`Q(1)`."""
        dc = self.dc_gain()
        return dc * dc if self.zero_phase else dc

    def bandwidth_hz(self, of: Literal["effective", "causal"] = "effective") -> float:
        r"""Half-power (-3 dB) frequency in Hz.

        Definition: the *smallest* :math:`f \in (0, 1/(2 t_s)]` with

        .. math::

            |H(e^{j 2\pi f t_s})| = |H(1)| / \sqrt{2},

        where :math:`H = |Q|^2` for the effective response of a zero-phase
        filter (``of="effective"``, the default) and :math:`H = Q` for the
        causal filter (``of="causal"``, or any causal filter). The crossing is
        bracketed on a grid of 8192 points up to Nyquist and refined with
        :func:`scipy.optimize.brentq` (``xtol = 1e-10`` Hz).

        Parameters
        ----------
        of : {"effective", "causal"}
            Which response the bandwidth refers to.

        Returns
        -------
        float
            The frequency in Hz, or ``inf`` if the magnitude never falls to
            half power below Nyquist (e.g. :meth:`identity`).

        Raises
        ------
        ParameterError
            If ``of`` is not one of the two choices, or if the DC gain is zero
            (bandwidth undefined).

        Examples
        --------
        >>> q = QFilter.paper_eq20(ts=1e-3)
        >>> round(q.bandwidth_hz("causal"), 2), round(q.bandwidth_hz(), 2)
        (75.85, 50.48)
        """
        if of not in ("effective", "causal"):
            raise ParameterError(f"of must be 'effective' or 'causal', got {of!r}")
        power = 2 if (self.zero_phase and of == "effective") else 1
        dc = abs(self.dc_gain()) ** power
        if dc == 0.0:
            raise ParameterError("bandwidth is undefined: the DC gain of Q is 0")
        target = dc * _HALF_POWER

        def g(f: float) -> float:
            return float(np.abs(self.frequency_response(np.array([f]))[0]) ** power) - target

        nyquist = 0.5 / self.ts
        grid = np.linspace(0.0, nyquist, _BANDWIDTH_GRID + 1)
        vals = np.abs(self.frequency_response(grid)) ** power - target
        below = np.nonzero(vals <= 0.0)[0]
        if below.size == 0:
            return math.inf
        i = int(below[0])
        if vals[i] == 0.0:
            return float(grid[i])
        from scipy.optimize import brentq  # lazy, as scipy.signal

        return float(brentq(g, grid[i - 1], grid[i], xtol=1e-10, rtol=4 * np.finfo(float).eps))

    def poles(self) -> np.ndarray:
        """Poles of Q (roots of ``a``), complex, shape (len(a) - 1,)."""
        return np.roots(np.asarray(self.a)).astype(np.complex128)

    def is_stable(self) -> bool:
        """True if every pole lies strictly inside the unit circle (always, after validation)."""
        p = self.poles()
        return bool(p.size == 0 or np.max(np.abs(p)) < 1.0)
