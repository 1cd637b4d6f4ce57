"""Signals, references and the trial result types.

Conventions (see ``docs/notation.md``):

* positions (reference ``r``, output ``y``, error ``e = r - y``) are in **mm**;
* the actuator command ``v`` is in **V**;
* the learned signal ``u`` is in mm (serial architecture, added to the reference)
  or in V (parallel architecture, added to the controller output);
* a signal is a 1-D ``float64`` array of length ``N``; a batch is ``(B, N)``
  with time on the last axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .errors import SignalError

__all__ = [
    "as_signal",
    "Reference",
    "SampledReference",
    "Trial",
    "TrialRecord",
    "Campaign",
    "mse",
]

Architecture = Literal["serial", "parallel"]


def as_signal(x, name: str, n: int | None = None, *, allow_batch: bool = False) -> np.ndarray:
    """Validate and convert ``x`` to a float64 signal.

    Parameters
    ----------
    x : array_like
        The signal.
    name : str
        Field name used in error messages.
    n : int, optional
        Required length (last axis).
    allow_batch : bool
        Accept a 2-D ``(B, N)`` batch as well as a 1-D signal.

    Raises
    ------
    SignalError
        If ``x`` is not numeric, has the wrong shape or length, or holds NaN/inf.
    """
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SignalError(f"{name}: expected a real numeric array, got {type(x).__name__}") from exc
    if a.ndim == 0:
        raise SignalError(f"{name}: expected a 1-D signal, got a scalar")
    if a.ndim > 2 or (a.ndim == 2 and not allow_batch):
        raise SignalError(f"{name}: expected a 1-D signal{' or a 2-D batch' if allow_batch else ''}, got shape {a.shape}")
    if n is not None and a.shape[-1] != n:
        raise SignalError(f"{name}: expected length {n}, got {a.shape[-1]}")
    if a.shape[-1] == 0:
        raise SignalError(f"{name}: expected a non-empty signal")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a.reshape(-1)))[0]) % a.shape[-1]
        raise SignalError(f"{name}: expected finite values, found NaN or inf at sample {bad}")
    return a


def mse(e: np.ndarray) -> float:
    """Mean squared value of an error signal, in its unit squared (mm²)."""
    e = np.asarray(e, dtype=float)
    return float(np.mean(e * e))


@dataclass(frozen=True)
class Reference:
    """A reference trajectory specification.

    The paper's references are sines :math:`r(t) = A \\sin(2\\pi f t)` over a
    6 s trial at 1 kHz (paper Sec. IV). ``kind="sine"`` is that signal verbatim.
    ``kind="smooth-sine"`` multiplies the amplitude by a raised-cosine fade-in of
    ``ramp_s`` seconds, so that the trial starts at rest (no velocity step at
    ``t = 0``).

    Parameters
    ----------
    kind : {"sine", "smooth-sine"}
    frequency_hz : float
        Sine frequency, > 0.
    amplitude_mm : float
        Amplitude, > 0.
    duration_s : float
        Trial length (default 6 s, paper Sec. IV).
    ramp_s : float
        Fade-in length for ``smooth-sine``.
    """

    kind: Literal["sine", "smooth-sine"] = "sine"
    frequency_hz: float = 0.5
    amplitude_mm: float = 20.0
    duration_s: float = 6.0
    ramp_s: float = 0.25

    def __post_init__(self):
        if self.kind not in ("sine", "smooth-sine"):
            raise SignalError(f"reference.kind: expected 'sine' or 'smooth-sine', got {self.kind!r}")
        for f in ("frequency_hz", "amplitude_mm", "duration_s"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise SignalError(f"reference.{f}: expected a finite number > 0, got {v!r}")
        if not (np.isfinite(self.ramp_s) and 0 <= self.ramp_s < self.duration_s):
            raise SignalError(f"reference.ramp_s: expected 0 <= ramp_s < duration_s, got {self.ramp_s!r}")

    @classmethod
    def parse(cls, text: str, duration_s: float = 6.0) -> "Reference":
        """Parse ``"sine:FREQ_HZ:AMP_MM"`` or ``"smooth-sine:FREQ_HZ:AMP_MM"``."""
        parts = str(text).split(":")
        if len(parts) != 3 or parts[0] not in ("sine", "smooth-sine"):
            raise SignalError(f"reference: expected 'sine:FREQ_HZ:AMP_MM', got {text!r}")
        try:
            f, a = float(parts[1]), float(parts[2])
        except ValueError as exc:
            raise SignalError(f"reference: FREQ_HZ and AMP_MM must be numbers, got {text!r}") from exc
        return cls(kind=parts[0], frequency_hz=f, amplitude_mm=a, duration_s=duration_s)

    @property
    def label(self) -> str:
        return f"{self.kind}:{self.frequency_hz:g}:{self.amplitude_mm:g}"

    def samples(self, ts: float) -> np.ndarray:
        """The reference sampled at ``k * ts``, ``k = 0..N-1``, in mm."""
        n = int(round(self.duration_s / ts))
        t = np.arange(n) * ts
        r = self.amplitude_mm * np.sin(2.0 * np.pi * self.frequency_hz * t)
        if self.kind == "smooth-sine" and self.ramp_s > 0:
            w = np.ones(n)
            m = t < self.ramp_s
            w[m] = 0.5 - 0.5 * np.cos(np.pi * t[m] / self.ramp_s)
            r = r * w
        return r


@dataclass(frozen=True, eq=False)
class SampledReference:
    """A reference given sample by sample (e.g. a measured rig reference), in mm.

    Parameters
    ----------
    values : array_like
        The reference at ``k * ts``, ``k = 0..N-1`` (mm).
    ts : float
        Its sampling time; :meth:`samples` refuses another one.
    name : str
        Label used in results (reference identifier).
    """

    values: np.ndarray
    ts: float
    name: str = "sampled"

    def __post_init__(self):
        object.__setattr__(self, "values", as_signal(self.values, "reference.values").copy())
        if not (np.isfinite(self.ts) and self.ts > 0):
            raise SignalError(f"reference.ts: expected a finite number > 0, got {self.ts!r}")

    @property
    def label(self) -> str:
        return self.name

    @property
    def duration_s(self) -> float:
        return self.values.size * self.ts

    def samples(self, ts: float) -> np.ndarray:
        if abs(ts - self.ts) > 1e-12 * self.ts:
            from .errors import SamplingTimeError

            raise SamplingTimeError(f"reference.ts: expected {ts} (the model's), got {self.ts}; nothing is resampled")
        return self.values.copy()


@dataclass(frozen=True, eq=False)
class Trial:
    """Result of one closed-loop trial on a plant.

    Attributes
    ----------
    r : ndarray
        Reference, mm.
    y : ndarray
        Measured output (noise and quantization included), mm.
    y_true : ndarray
        True position, mm (NaN-free; equals ``y`` on a plant without a sensor model).
    u : ndarray
        Learned signal applied in this trial (mm serial, V parallel).
    v : ndarray
        Requested total actuator command, V (before the amplifier's saturation).
    v_applied : ndarray
        Command after saturation, V: what the actuator received.
    saturated : ndarray of bool
        Samples where the request exceeded the limits.
    e : ndarray
        Measured tracking error ``r - y``, mm.
    meta : dict
        Provenance (rig name, architecture, seed, timings).
    """

    r: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    u: np.ndarray
    v: np.ndarray
    v_applied: np.ndarray
    saturated: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def e(self) -> np.ndarray:
        return self.r - self.y

    @property
    def e_true(self) -> np.ndarray:
        return self.r - self.y_true

    @property
    def N(self) -> int:
        return int(self.r.shape[-1])

    @property
    def mse_mm2(self) -> float:
        """MSE of the true tracking error, mm² (the figure of merit of paper Figs. 6, 9, 10)."""
        return mse(self.e_true)

    @property
    def rmse_mm(self) -> float:
        return float(np.sqrt(self.mse_mm2))

    @property
    def max_abs_command_V(self) -> float:
        return float(np.max(np.abs(self.v)))

    @property
    def saturated_fraction(self) -> float:
        return float(np.mean(self.saturated))


@dataclass(frozen=True, eq=False)
class TrialRecord:
    """One trial of a campaign: the plant's trial plus what the loop did with it."""

    j: int
    trial: Trial
    y_filtered: np.ndarray
    u_next: np.ndarray
    reference_label: str
    status: str
    update_time_s: float
    seeded: bool = False
    info: dict = field(default_factory=dict)

    @property
    def mse_mm2(self) -> float:
        return self.trial.mse_mm2


@dataclass(frozen=True, eq=False)
class Campaign:
    """A sequence of trials run by :func:`nnilc_opt.loop.run_campaign`."""

    law: str
    records: tuple[TrialRecord, ...]
    meta: dict = field(default_factory=dict)

    @property
    def trials(self) -> int:
        return len(self.records)

    def series(self, name: str) -> list:
        """Per-trial list of a scalar metric (``mse_mm2``, ``max_abs_command_V``, ...)."""
        out = []
        for rec in self.records:
            if name == "status":
                out.append(rec.status)
            elif name == "update_time_s":
                out.append(rec.update_time_s)
            elif name in rec.info:
                out.append(rec.info[name])
            else:
                out.append(getattr(rec.trial, name))
        return out

    def metrics(self) -> dict:
        """The per-trial lists written to ``metrics.json``.

        Besides the fixed keys, every numeric diagnostic a law reports in its update info
        (e.g. constrained NOILC's ``prediction_error_V`` and ``margin_V``) becomes a per-trial
        list (``None`` on trials that did not report it).
        """
        extra = sorted({k for rec in self.records for k, v in rec.info.items()
                        if isinstance(v, (int, float)) and not isinstance(v, bool)})
        info = {k: [(float(rec.info[k]) if isinstance(rec.info.get(k), (int, float)) else None)
                    for rec in self.records] for k in extra}
        return {**info, **{
            "law": self.law,
            "trials": self.trials,
            "mse_mm2": [float(x) for x in self.series("mse_mm2")],
            "max_abs_command_V": [float(x) for x in self.series("max_abs_command_V")],
            "saturated_fraction": [float(x) for x in self.series("saturated_fraction")],
            "status": self.series("status"),
            "update_time_s": [float(x) for x in self.series("update_time_s")],
            "reference": [rec.reference_label for rec in self.records],
            "seeded": [bool(rec.seeded) for rec in self.records],
        }}
