r"""Non-parametric frequency response of the plant from periodic closed-loop trials.

A periodic reference (the toolkit's ``multisine:F1:A1,...`` repeats with period
:math:`1/\gcd(f_i)`; any periodic reference works) drives the loop. After the fade-in and one
period of transient, the record holds :math:`P` whole periods; with :math:`Y_p(f), V_p(f)` the
DFTs of period :math:`p` of the measured position and of the applied command,

.. math::

    \hat G(f) = \frac{\bar Y(f)}{\bar V(f)}, \qquad \bar Y = \frac1P \sum_p Y_p,\ \bar V = \frac1P\sum_p V_p,

at the excited lines (the DFT bins where the reference has energy). In closed loop both
:math:`y` and :math:`v` are driven by :math:`r` (:math:`Y = G S C R`, :math:`V = S C R`, with
:math:`S` the sensitivity), so the ratio estimates the plant :math:`G` from the applied command
to the position (delay, series dynamics and actuator), **assuming** that the sensor noise is
not periodic with the reference (it averages out over the periods) and that the loop is linear
at the excitation level: with friction, :math:`\hat G` is the best linear approximation at that
amplitude (Pintelon & Schoukens, *System Identification: A Frequency Domain Approach*, 2nd ed.,
2012, sections 2.5 and 7.2). The band is the standard deviation of the mean of the period-wise
ratios :math:`G_p = Y_p/V_p`, :math:`\sigma_G = \operatorname{std}_p(G_p)/\sqrt{P}` (absolute,
mm/V); it needs :math:`P \ge 2`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from nnilc_opt.errors import ParameterError, SignalError

__all__ = ["FrequencyResponse", "loop_frf", "frf_from_periods", "steady_period", "plot_frf"]

#: A line is excited when the reference's DFT magnitude there exceeds this fraction of its largest.
_EXCITED = 1e-3


@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """A measured frequency response with its band and a model on the same lines.

    Attributes
    ----------
    freqs_hz : ndarray
        Excited lines, Hz.
    G : ndarray of complex
        Measured plant response, mm/V.
    band : ndarray
        Absolute standard deviation of ``G`` (mm/V), from the period-to-period variation.
    model_G : ndarray of complex or None
        The identified model's response on the same lines.
    periods : int
        Periods averaged.
    period_samples : int
        Period length, samples.
    trials : tuple of int
        Indices (in the trial list) of the trials used.
    """

    freqs_hz: np.ndarray
    G: np.ndarray
    band: np.ndarray
    model_G: np.ndarray | None
    periods: int
    period_samples: int
    trials: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        f = np.asarray(self.freqs_hz, float)
        if f.ndim != 1 or not f.size:
            raise SignalError("freqs_hz: expected a non-empty 1-D array")
        for nm in ("G", "band", "model_G"):
            v = getattr(self, nm)
            if v is None:
                continue
            a = np.asarray(v, complex if nm != "band" else float)
            if a.shape != f.shape:
                raise SignalError(f"{nm}: expected {f.size} values like freqs_hz, got shape {a.shape}")
            object.__setattr__(self, nm, a)
        object.__setattr__(self, "freqs_hz", f)

    def relative_error(self) -> np.ndarray:
        """:math:`|G_{model} - \\hat G| / |\\hat G|` per line."""
        if self.model_G is None:
            raise ParameterError("model_G: no model response to compare")
        return np.abs(self.model_G - self.G) / np.abs(self.G)

    def within_band(self, k: float = 3.0) -> np.ndarray:
        """Lines where the model lies within ``k`` standard deviations of the measurement."""
        if self.model_G is None:
            raise ParameterError("model_G: no model response to compare")
        return np.abs(self.model_G - self.G) <= k * self.band

    def to_json_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "freqs_hz": self.freqs_hz.tolist(), "mag_mm_per_V": np.abs(self.G).tolist(),
            "phase_deg": np.angle(self.G, deg=True).tolist(), "band_mm_per_V": self.band.tolist(),
            "periods": self.periods, "period_samples": self.period_samples, "trials": list(self.trials)}
        if self.model_G is not None:
            d["model_mag_mm_per_V"] = np.abs(self.model_G).tolist()
            d["model_phase_deg"] = np.angle(self.model_G, deg=True).tolist()
        return d

    def summary(self) -> str:
        s = (f"frequency response: {self.freqs_hz.size} excited lines {self.freqs_hz.min():.4g}-"
             f"{self.freqs_hz.max():.4g} Hz, {self.periods} periods of {self.period_samples} samples")
        if self.model_G is not None:
            e = self.relative_error()
            s += (f"; model vs measured: median {100 * np.median(e):.3g} %, max {100 * e.max():.3g} % "
                  f"(band median {100 * np.median(self.band / np.abs(self.G)):.3g} %)")
        return s


def steady_period(r: np.ndarray, period: int | None = None) -> tuple[int, int] | None:
    """``(start, period)``: the period of ``r`` and the first sample from which it repeats exactly.

    The period is detected on the last half of the record
    (:func:`nnilc_opt.io.mapfile.detect_period`) unless given; ``start`` is the earliest
    multiple of the period counted back from the end after which ``r`` is periodic (the
    fade-in of a multisine is not). ``None`` when the record holds fewer than three periods.
    """
    from nnilc_opt.io.mapfile import detect_period

    r = np.asarray(r, float)
    n = r.size
    if period is None:
        period = detect_period(r[n // 2:])
        if period is None:
            return None
    if isinstance(period, bool) or not isinstance(period, (int, np.integer)) or period < 4:
        raise ParameterError(f"period: expected an integer number of samples >= 4, got {period!r}")
    P = int(period)
    tol = 1e-9 * max(float(np.max(np.abs(r))), 1e-300)
    end = n - (n % P) if n % P else n
    # walk back period by period while period k equals period k+1
    start = end - P
    while start - P >= 0 and np.max(np.abs(r[start - P:start] - r[start:start + P])) <= tol:
        start -= P
    if (end - start) // P < 3:
        return None
    return start, P


def frf_from_periods(y: np.ndarray, v: np.ndarray, r: np.ndarray, start: int, P: int, ts: float,
                     skip: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """``(freqs_hz, G, band, periods)`` from whole periods ``start + skip*P ...`` of one record."""
    n_per = (y.size - start) // P - skip
    if n_per < 2:
        raise SignalError(f"the record has {n_per} periods after the transient; need at least 2")
    s = start + skip * P
    Y = np.fft.rfft(np.reshape(y[s:s + n_per * P], (n_per, P)), axis=1)
    V = np.fft.rfft(np.reshape(v[s:s + n_per * P], (n_per, P)), axis=1)
    R = np.fft.rfft(r[s:s + P])
    mag = np.abs(R)
    lines = np.flatnonzero(mag > _EXCITED * mag.max())
    lines = lines[lines > 0]
    if not lines.size:
        raise SignalError("the reference excites no line above DC")
    Gp = Y[:, lines] / V[:, lines]
    G = Y[:, lines].mean(axis=0) / V[:, lines].mean(axis=0)
    band = np.std(Gp, axis=0, ddof=1) / math.sqrt(n_per)
    return lines / (P * ts), G, band, n_per


def loop_frf(trials: Sequence[Any], commands: Sequence[np.ndarray], ts: float, model=None,
             period: int | None = None) -> "FrequencyResponse | None":
    """The frequency response from the periodic trials of ``trials`` (``.r``, ``.y`` in mm).

    Each trial whose reference repeats at least three times (:func:`steady_period`) gives the
    ratio estimate of the module docstring at its excited lines; several trials with the same
    lines are combined by inverse-variance weighting. Returns ``None`` when no trial is periodic.
    ``model`` is a :class:`~nnilc_opt.plant.DiscreteSS` (V -> mm) evaluated on the same lines.
    """
    found: dict[tuple, list] = {}
    for i, (tr, v) in enumerate(zip(trials, commands)):
        sp = steady_period(tr.r, period)
        if sp is None:
            continue
        start, P = sp
        try:
            f, G, band, n_per = frf_from_periods(tr.y, v, tr.r, start, P, ts)
        except SignalError:
            continue
        found.setdefault((P, tuple(np.round(f, 9))), []).append((i, f, G, band, n_per))
    if not found:
        return None
    key = max(found, key=lambda k: (len(found[k]), len(k[1])))
    items = found[key]
    f = items[0][1]
    w = np.array([1.0 / np.maximum(it[3], 1e-300) ** 2 for it in items])
    G = np.sum([wi * it[2] for wi, it in zip(w, items)], axis=0) / w.sum(axis=0)
    band = 1.0 / np.sqrt(w.sum(axis=0))
    model_G = None if model is None else model.freqresp(f)
    return FrequencyResponse(freqs_hz=f, G=G, band=band, model_G=model_G, periods=sum(it[4] for it in items),
                             period_samples=key[0], trials=tuple(it[0] for it in items))


def plot_frf(frf: FrequencyResponse, path: str | Path, title: str = "", model=None) -> Path:
    """Magnitude (dB) and phase (deg) of the measured response with ±2σ error bars, and the model.

    ``model`` (a :class:`~nnilc_opt.plant.DiscreteSS`, V -> mm) is drawn on a dense grid; without it
    ``frf.model_G`` is drawn on the measured lines.
    """
    from matplotlib.figure import Figure

    from nnilc_opt.atomic import save_figure

    fig = Figure(figsize=(7.0, 5.5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    f, G, b = frf.freqs_hz, frf.G, frf.band
    mag = np.abs(G)
    db = 20 * np.log10(mag)
    ddb_hi = 20 * np.log10((mag + 2 * b) / mag)
    ddb_lo = db - 20 * np.log10(np.maximum(mag - 2 * b, mag * 1e-3))
    ph = np.degrees(np.unwrap(np.angle(G)))
    dph = np.degrees(np.arcsin(np.minimum(2 * b / mag, 1.0)))
    ax1.errorbar(f, db, yerr=[ddb_lo, ddb_hi], fmt="o", color="C0", ms=4, capsize=3,
                 label="measured (period average, ±2σ)")
    ax2.errorbar(f, ph, yerr=dph, fmt="o", color="C0", ms=4, capsize=3)
    if model is not None:
        fd = np.logspace(np.log10(f.min() / 2), np.log10(min(f.max() * 2, 0.5 / model.dt)), 400)
        Gd = model.freqresp(fd)
        mph = np.degrees(np.unwrap(np.angle(Gd)))
        ref = np.degrees(np.angle(model.freqresp(f[:1])))[0]
        mph += 360.0 * np.round((ph[0] - ref) / 360.0)
        ax1.semilogx(fd, 20 * np.log10(np.abs(Gd)), "-", color="C1", label="identified model")
        ax2.semilogx(fd, mph, "-", color="C1")
    elif frf.model_G is not None:
        mph = np.degrees(np.unwrap(np.angle(frf.model_G)))
        mph += 360.0 * np.round((ph[0] - mph[0]) / 360.0)
        ax1.semilogx(f, 20 * np.log10(np.abs(frf.model_G)), "s-", color="C1", ms=3, label="identified model")
        ax2.semilogx(f, mph, "s-", color="C1", ms=3)
    ax1.set_xscale("log")
    ax1.set_ylabel("|G| (dB re 1 mm/V)")
    ax2.set_ylabel("phase (deg)")
    ax2.set_xlabel("frequency (Hz)")
    ax1.grid(True, which="both", alpha=0.3)
    ax2.grid(True, which="both", alpha=0.3)
    ax1.legend(loc="best", fontsize=8)
    ax1.set_title(title or "plant frequency response (applied command -> position)")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
