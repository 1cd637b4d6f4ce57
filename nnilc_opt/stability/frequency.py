r"""Frequency-domain conditions: the pointwise condition, paper Eq. 14 and Eq. 6, the gain range, Q sanity.

* :func:`frequency_analysis`: :math:`\sup_\omega |Q(1 - LG)| < 1` (Bristow et al. 2006;
  Norrlöf and Gunnarsson, IJC 75(14), 2002) and paper Eq. 14 as printed;
* :func:`harte_condition`: Harte's condition, paper Eq. 6 (Harte, Hätönen, Owens, IJC 78(8), 2005);
* :func:`gain_interval`: the learning gains for which the pointwise condition holds (closed form);
* :func:`q_sanity`: poles, DC gain and bandwidth of Q and the converged error it leaves (paper Eq. 11).

Every response is the law's own (``upd.A_freq``, ``upd.L_freq``) and the plant's
(:func:`nnilc_opt.plant.freqresp`), on :func:`frequency_grid` refined near the maxima.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..filters import QFilter
from ..laws.linear import LinearUpdate
from ._common import jsonify

__all__ = ["FrequencyResult", "HarteResult", "QSanity", "frequency_grid", "frequency_parts", "frequency_analysis",
           "harte_condition", "gain_interval", "q_sanity"]


@dataclass(frozen=True, eq=False)
class FrequencyResult:
    r"""Frequency-domain conditions on a grid of ``freqs_hz`` (refined near the maxima).

    Attributes
    ----------
    frequency_condition : bool
        :math:`\sup_\omega |Q(1 - LG)| < 1` (Q the effective response: :math:`|Q|^2` when zero-phase).
    frequency_sup, worst_frequency_hz, frequency_margin : float
        The supremum, where it is attained, and ``1 - sup``.
    paper_eq14 : bool
        Paper Eq. 14 as printed: :math:`\sup|1 - LG| < \sup|1/Q|`.
    eq14_lhs, eq14_rhs : float
        :math:`\sup|1 - LG|` and :math:`\sup|1/Q|` (``inf`` when Q has a zero on the unit circle).
    freqs_hz, G, L, Q, T : ndarray
        The curves (``T = Q (1 - L G)``), kept for plotting; not in the JSON.
    """

    frequency_condition: bool
    frequency_sup: float
    worst_frequency_hz: float
    frequency_margin: float
    paper_eq14: bool
    eq14_lhs: float
    eq14_rhs: float
    freqs_hz: np.ndarray
    G: np.ndarray
    L: np.ndarray
    Q: np.ndarray
    T: np.ndarray

    def to_json_dict(self) -> dict:
        return jsonify({k: getattr(self, k) for k in (
            "frequency_condition", "frequency_sup", "worst_frequency_hz", "frequency_margin", "paper_eq14",
            "eq14_lhs", "eq14_rhs")})


@dataclass(frozen=True)
class HarteResult:
    r"""Harte's condition, paper Eq. 6: :math:`\sup_\omega|1/\beta - \hat G^{-1}G| < 1/\beta`.

    Equivalent to :math:`|1 - \beta\Delta(\omega)| < 1` for all ω with
    :math:`\Delta = \hat G^{-1} G`, i.e. :math:`0 < \beta < \min_\omega 2\,\mathrm{Re}\,\Delta/|\Delta|^2`
    (requires :math:`\mathrm{Re}\,\Delta > 0` at every ω). It is the ``Q = 1`` condition.
    """

    condition: bool
    lhs: float
    rhs: float
    worst_frequency_hz: float
    beta_range: tuple | None

    def to_json_dict(self) -> dict:
        return jsonify(self.__dict__)


@dataclass(frozen=True)
class QSanity:
    r"""Q-filter sanity: poles, DC gain, bandwidth and the converged error it implies.

    ``e_inf_gain_dc`` and ``e_inf_gain_ref`` are
    :math:`|E_\infty/(R - D)| = |(1 - Q)/(1 - Q(1 - LG))|` (paper Eq. 11) at DC and at
    the reference frequency, with Q the effective response; ``R - D`` is the error of
    the feedback loop alone.
    """

    name: str
    zero_phase: bool
    stable: bool
    max_pole_modulus: float
    dc_gain: float
    effective_dc_gain: float
    bandwidth_hz: float
    effective_bandwidth_hz: float
    dc_gain_ok: bool
    e_inf_gain_dc: float
    e_inf_gain_ref: float
    reference_hz: float
    notes: tuple = ()

    def to_json_dict(self) -> dict:
        return jsonify(self.__dict__)


def frequency_grid(ts: float, n: int) -> np.ndarray:
    """``n + 1`` equally spaced frequencies on :math:`[0, 1/(2 t_s)]` Hz, DC and Nyquist included."""
    return np.linspace(0.0, 0.5 / ts, int(n) + 1)


def frequency_parts(G_freq: Callable, upd: LinearUpdate, ff, ts: float):
    """``(G, L, A, T = A (1 - L G))`` at ``ff``; removable singularities are evaluated just inside the band.

    A pole of L that cancels a zero of G (the plant inverse of the parallel loop has a pole at
    z = 1 where G has its zero) gives ``inf * 0`` on the grid point itself; the limit is
    taken as the value 1e-7 Hz inside [0, Nyquist].
    """
    ff = np.atleast_1d(np.asarray(ff, float))
    with np.errstate(all="ignore"):
        g, a, lf = G_freq(ff), upd.A_freq(ff), upd.L_freq(ff)
        bad = ~(np.isfinite(lf * g) & np.isfinite(a))
        if np.any(bad):
            eps = 1e-7
            fb = ff[bad]
            fb = np.where(fb < 0.25 / ts, fb + eps, fb - eps)
            g, a, lf = g.astype(complex), a.astype(complex), lf.astype(complex)
            g[bad], a[bad], lf[bad] = G_freq(fb), upd.A_freq(fb), upd.L_freq(fb)
        tf = a * (1 - lf * g)
    return g, lf, a, tf


def _refine_max(fun: Callable, grid: np.ndarray, vals: np.ndarray) -> tuple[float, float]:
    """Maximum of ``fun`` (scalar in Hz) near the grid maximum, refined by bounded Brent.

    The refined point replaces the grid point only where it is larger by more than rounding
    (relative 1e-12): at a flat maximum (|T| at DC, say) the arg-max would otherwise be wherever
    the last bits of the vectorized math put it, and differ from one CPU to the next.
    """
    i = int(np.argmax(vals))
    best_f, best_v = float(grid[i]), float(vals[i])
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if hi > lo:
        from scipy.optimize import minimize_scalar  # lazy, as scipy.signal

        r = minimize_scalar(lambda f: -float(fun(np.array([f]))[0]), bounds=(lo, hi), method="bounded",
                                           options={"xatol": 1e-9 * (hi - lo) + 1e-12})
        if -r.fun > best_v + 1e-12 * abs(best_v):
            best_f, best_v = float(r.x), float(-r.fun)
    return best_f, best_v


def frequency_analysis(G_freq: Callable, upd: LinearUpdate, ts: float, *, n_freq: int = 2048) -> FrequencyResult:
    r"""Pointwise frequency condition, paper Eq. 14 as printed, and the curves.

    .. math::

        \text{condition: } \sup_{\omega\in[0,\pi/t_s]} |Q(e^{j\omega})(1 - L(e^{j\omega})G(e^{j\omega}))| < 1,
        \qquad \text{Eq. 14: } \sup_\omega|1 - LG| < \sup_\omega |1/Q| .

    ``Q`` is the effective response of what runs (:math:`|Q|^2` for a zero-phase Q).
    Eq. 14 compares two suprema taken at different frequencies, so it is implied by, but
    much weaker than, the pointwise condition: a low-pass Q makes :math:`\sup|1/Q|`
    huge (infinite for a Butterworth with its zeros at z = -1).
    """
    f = frequency_grid(ts, n_freq)

    def parts(ff):
        return frequency_parts(G_freq, upd, ff, ts)

    g, lf, a, tf = parts(f)
    absT = np.abs(tf)
    wf, sup = _refine_max(lambda ff: np.abs(parts(ff)[3]), f, absT)
    one_m = np.abs(1 - lf * g)
    _, lhs = _refine_max(lambda ff: np.abs(1 - parts(ff)[1] * parts(ff)[0]), f, one_m)
    absA = np.abs(a)
    if np.any(absA == 0):
        rhs = math.inf
    else:
        _, inv_max = _refine_max(lambda ff: 1.0 / np.maximum(np.abs(upd.A_freq(ff)), 1e-300), f, 1.0 / absA)
        rhs = inv_max if inv_max < 1e300 else math.inf
    return FrequencyResult(frequency_condition=bool(sup < 1.0), frequency_sup=float(sup), worst_frequency_hz=float(wf),
                           frequency_margin=float(1.0 - sup), paper_eq14=bool(lhs < rhs), eq14_lhs=float(lhs),
                           eq14_rhs=float(rhs), freqs_hz=f, G=g, L=lf, Q=a, T=tf)


def gain_interval(delta: np.ndarray, qabs: np.ndarray) -> tuple[float, float] | None:
    r"""Gains β with :math:`|Q(\omega)|\,|1 - \beta\Delta(\omega)| < 1` at every ω (closed form).

    At each ω the condition is :math:`|\Delta|^2\beta^2 - 2\,\mathrm{Re}\Delta\,\beta + 1 - 1/|Q|^2 < 0`,
    an open interval :math:`(\beta_-, \beta_+)`,
    :math:`\beta_\pm = (\mathrm{Re}\Delta \pm \sqrt{(\mathrm{Re}\Delta)^2 - |\Delta|^2(1 - 1/|Q|^2)})/|\Delta|^2`;
    the admissible set is their intersection with :math:`\beta > 0`. With ``qabs = 1``
    this is Harte's range :math:`0 < \beta < \min 2\,\mathrm{Re}\Delta/|\Delta|^2`.

    Returns
    -------
    (lo, hi) or None
        ``None`` if no β > 0 satisfies the condition at every frequency.
    """
    delta = np.asarray(delta, complex)
    q = np.abs(np.asarray(qabs, float))
    lo, hi = 0.0, math.inf
    a = np.abs(delta) ** 2
    b = delta.real
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(q > 0, 1.0 - 1.0 / q ** 2, -np.inf)
    for ai, bi, ci in zip(a, b, c):
        if ci == -np.inf:
            continue  # Q = 0: no constraint
        if ai == 0.0:
            if ci >= 0:
                return None  # |Q| >= 1 where L G = 0: no gain helps
            continue
        disc = bi * bi - ai * ci
        if disc <= 0:
            return None
        r = math.sqrt(disc)
        bm, bp = (bi - r) / ai, (bi + r) / ai
        lo, hi = max(lo, bm), min(hi, bp)
        if hi <= lo:
            return None
    if hi <= 0:
        return None
    lo = 0.0 if lo <= 1e-10 * max(hi, 1.0) else lo
    return (float(lo), float(hi))


def harte_condition(delta: np.ndarray, beta: float, freqs_hz: np.ndarray) -> HarteResult:
    r"""Harte's condition, paper Eq. 6, on :math:`\Delta = \hat G^{-1} G` sampled at ``freqs_hz``.

    .. math::

        \sup_\omega |1/\beta - \Delta(\omega)| < 1/\beta

    (Harte, Hätönen, Owens, IJC 78(8), 2005), with the admissible gain range
    :func:`gain_interval` of :math:`\Delta` for ``Q = 1``. Non-finite values of
    :math:`|1/\beta - \Delta|` count as ``inf``.
    """
    D = delta
    with np.errstate(all="ignore"):
        lhs_vals = np.abs(1.0 / beta - D)
    lhs_vals = np.where(np.isfinite(lhs_vals), lhs_vals, np.inf)
    i = int(np.argmax(lhs_vals))
    return HarteResult(condition=bool(lhs_vals[i] < 1.0 / beta), lhs=float(lhs_vals[i]), rhs=float(1.0 / beta),
                       worst_frequency_hz=float(freqs_hz[i]), beta_range=gain_interval(D, np.ones(D.size)))


def q_sanity(q: QFilter | None, upd: LinearUpdate, G_freq: Callable, ts: float, reference_hz: float = 0.5) -> QSanity:
    r"""Poles, DC gain, bandwidth of Q and the converged error its DC gain leaves.

    From paper Eq. 11, the converged error is
    :math:`E_\infty = \frac{1 - Q}{1 - Q(1 - LG)}\,(R - D)`: it vanishes at a frequency
    only where the effective :math:`Q = 1`. A DC gain above one also lowers the
    margin :math:`1 - |Q(1 - LG)|` at low frequency and, with a weak learning gain,
    destroys convergence there.
    """
    f = np.array([0.0, float(reference_hz)])
    g, lf, a, _ = frequency_parts(G_freq, upd, f, ts)
    with np.errstate(all="ignore"):
        gain = np.abs((1 - a) / (1 - a * (1 - lf * g)))
    notes = []
    if q is None:
        if upd.noilc is not None:
            return QSanity(name="none (norm-optimal: implicit Q = (we|G|^2 + wdu)/(we|G|^2 + wdu + wu))", zero_phase=False,
                           stable=True, max_pole_modulus=0.0, dc_gain=float(np.real(a[0])),
                           effective_dc_gain=float(np.real(a[0])), bandwidth_hz=math.inf, effective_bandwidth_hz=math.inf,
                           dc_gain_ok=bool(abs(a[0] - 1) < 1e-9), e_inf_gain_dc=float(gain[0]),
                           e_inf_gain_ref=float(gain[1]), reference_hz=float(reference_hz),
                           notes=("wu > 0 acts as a Q with DC gain < 1: the converged error is not zero",)
                           if abs(a[0] - 1) >= 1e-9 else ())
        return QSanity(name="none (Q = 1)", zero_phase=False, stable=True, max_pole_modulus=0.0, dc_gain=1.0,
                       effective_dc_gain=1.0, bandwidth_hz=math.inf, effective_bandwidth_hz=math.inf, dc_gain_ok=True,
                       e_inf_gain_dc=float(gain[0]), e_inf_gain_ref=float(gain[1]), reference_hz=float(reference_hz))
    poles = q.poles()
    mp = float(np.max(np.abs(poles))) if poles.size else 0.0
    dc, edc = q.dc_gain(), q.effective_dc_gain()
    bw_c = q.bandwidth_hz("causal")
    bw_e = q.bandwidth_hz("effective")
    ok = abs(edc - 1.0) <= 1e-3
    if not ok:
        notes.append(
            f"Q(1) = {dc:.6g} (effective {edc:.6g}, {'zero-phase' if q.zero_phase else 'causal'}): the converged error "
            f"is E_inf = (1 - Q)/(1 - Q(1 - LG)) (R - D) (paper Eq. 11), i.e. {gain[0]:.4g} of the feedback-only error "
            f"at DC and {gain[1]:.4g} at {reference_hz:g} Hz instead of 0")
        if edc > 1.0:
            notes.append(f"a DC gain above 1 needs |1 - L G(1)| < {1.0 / edc:.4g} for convergence at low frequency")
    return QSanity(name=q.name or "Q", zero_phase=q.zero_phase, stable=bool(mp < 1.0), max_pole_modulus=mp,
                   dc_gain=float(dc), effective_dc_gain=float(edc), bandwidth_hz=float(bw_c),
                   effective_bandwidth_hz=float(bw_e), dc_gain_ok=bool(ok), e_inf_gain_dc=float(gain[0]),
                   e_inf_gain_ref=float(gain[1]), reference_hz=float(reference_hz), notes=tuple(notes))
