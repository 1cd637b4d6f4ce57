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
    "parse_reference",
    "REFERENCE_FORMS",
    "Trial",
    "TrialRecord",
    "Campaign",
    "mse",
]

Architecture = Literal["serial", "parallel"]


def as_signal(x, name: str, n: int | None = None, *, allow_batch: bool = False, min_n: int = 1) -> np.ndarray:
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
    min_n : int
        Fewest samples accepted (default 1: non-empty).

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
    if a.shape[-1] < min_n:
        raise SignalError(f"{name}: expected at least {min_n} samples, got {a.shape[-1]}")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a.reshape(-1)))[0]) % a.shape[-1]
        raise SignalError(f"{name}: expected finite values, found NaN or inf at sample {bad}")
    return a


def mse(e: np.ndarray) -> float:
    """Mean squared value of an error signal, in its unit squared (mm²)."""
    e = np.asarray(e, dtype=float)
    return float(np.mean(e * e))


REFERENCE_FORMS = (
    "sine:FREQ_HZ:AMP_MM[:PHASE_DEG[:OFFSET_MM]]",
    "smooth-sine:FREQ_HZ:AMP_MM[:PHASE_DEG[:OFFSET_MM]]",
    "triangle:FREQ_HZ:AMP_MM[:PHASE_DEG[:OFFSET_MM]]",
    "multisine:F1:A1,F2:A2[,...]",
    "p2p:STROKE_MM:MOVE_S:DWELL_S",
    "csv:PATH[:COLUMN]",
)
_KINDS = ("sine", "smooth-sine", "triangle", "multisine", "p2p")


def _forms() -> str:
    return ", ".join(repr(f) for f in REFERENCE_FORMS)


@dataclass(frozen=True)
class Reference:
    r"""A reference trajectory specification (positions in mm).

    The paper's references are sines :math:`r(t) = A \sin(2\pi f t)` over a 6 s trial at
    1 kHz (paper Sec. IV). Kinds:

    ``"sine"``
        :math:`o + A \sin(2\pi f t + \varphi)`, verbatim (with :math:`\varphi = 0` it starts
        with a velocity step of :math:`2\pi f A`: see :attr:`warnings`).
    ``"smooth-sine"``
        the sine (offset included) with a raised-cosine fade-in of ``ramp_s`` seconds, so the
        trial starts at rest at 0 (recommended for hardware).
    ``"triangle"``
        a triangle wave of period :math:`1/f` and amplitude :math:`A` with rounded corners,
        :math:`o + A \frac{\arcsin(c \sin(2\pi f t + \varphi))}{\arcsin c}`, ``c = 1 - corner``
        (``corner`` = 0.02: the velocity turns round within about 6 % of a period).
    ``"multisine"``
        :math:`\sum_i A_i \sin(2\pi f_i t)` with the same fade-in as ``smooth-sine``
        (``components`` = ((f1, A1), (f2, A2), ...)).
    ``"p2p"``
        point-to-point moves 0 → ``amplitude_mm`` → 0 ..., each a quintic (minimum-jerk)
        profile of ``move_s`` seconds (zero velocity and acceleration at both ends), with a
        dwell of ``dwell_s`` seconds after each move.

    Parameters
    ----------
    kind : {"sine", "smooth-sine", "triangle", "multisine", "p2p"}
    frequency_hz : float
        Frequency, > 0 (multisine: its highest component; p2p: 1 / (2 (move_s + dwell_s))).
    amplitude_mm : float
        Amplitude (p2p: the stroke), > 0.
    duration_s : float
        Trial length (default 6 s, paper Sec. IV).
    ramp_s : float
        Fade-in length for ``smooth-sine`` and ``multisine``.
    phase_deg, offset_mm : float
        Phase and offset of ``sine``, ``smooth-sine`` and ``triangle``.
    components : tuple of (float, float)
        ``multisine`` components ``(frequency_hz, amplitude_mm)``.
    move_s, dwell_s : float
        ``p2p`` move and dwell times.
    """

    kind: Literal["sine", "smooth-sine", "triangle", "multisine", "p2p"] = "sine"
    frequency_hz: float = 0.5
    amplitude_mm: float = 20.0
    duration_s: float = 6.0
    ramp_s: float = 0.25
    phase_deg: float = 0.0
    offset_mm: float = 0.0
    components: tuple = ()
    move_s: float = 0.0
    dwell_s: float = 0.0

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise SignalError(f"reference.kind: expected one of {list(_KINDS)}, got {self.kind!r}")
        if self.kind == "multisine":
            comps = tuple((float(f), float(a)) for f, a in self.components)
            if not comps or not all(np.isfinite(f) and f > 0 and np.isfinite(a) and a > 0 for f, a in comps):
                raise SignalError(f"reference.components: expected (frequency_hz > 0, amplitude_mm > 0) pairs, "
                                  f"got {self.components!r}")
            object.__setattr__(self, "components", comps)
            object.__setattr__(self, "frequency_hz", max(f for f, _ in comps))
            object.__setattr__(self, "amplitude_mm", float(sum(a for _, a in comps)))
        if self.kind == "p2p":
            for f in ("move_s", "dwell_s"):
                v = getattr(self, f)
                if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= (0 if f == "dwell_s" else 1e-9)):
                    raise SignalError(f"reference.{f}: expected a finite number {'>= 0' if f == 'dwell_s' else '> 0'}, "
                                      f"got {v!r}")
            object.__setattr__(self, "frequency_hz", 1.0 / (2.0 * (self.move_s + self.dwell_s)))
        for f in ("frequency_hz", "amplitude_mm", "duration_s"):
            v = getattr(self, f)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise SignalError(f"reference.{f}: expected a finite number > 0, got {v!r}")
        for f in ("phase_deg", "offset_mm"):
            v = getattr(self, f)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and np.isfinite(v)):
                raise SignalError(f"reference.{f}: expected a finite number, got {v!r}")
        if not (np.isfinite(self.ramp_s) and 0 <= self.ramp_s < self.duration_s):
            raise SignalError(f"reference.ramp_s: expected 0 <= ramp_s < duration_s, got {self.ramp_s!r}")

    @classmethod
    def parse(cls, text: str, duration_s: float = 6.0) -> "Reference":
        """Parse one of :data:`REFERENCE_FORMS` except ``csv:`` (see :func:`parse_reference`)."""
        text = str(text)
        kind, _, rest = text.partition(":")
        parts = rest.split(":") if rest else []

        def num(x, what):
            try:
                v = float(x)
            except ValueError:
                raise SignalError(f"reference: {what} must be a number, got {x!r} in {text!r}") from None
            if not np.isfinite(v):
                raise SignalError(f"reference: {what} must be finite, got {x!r} in {text!r}")
            return v

        if kind in ("sine", "smooth-sine", "triangle") and 2 <= len(parts) <= 4:
            f, a = num(parts[0], "FREQ_HZ"), num(parts[1], "AMP_MM")
            ph = num(parts[2], "PHASE_DEG") if len(parts) > 2 else 0.0
            off = num(parts[3], "OFFSET_MM") if len(parts) > 3 else 0.0
            return cls(kind=kind, frequency_hz=f, amplitude_mm=a, duration_s=duration_s, phase_deg=ph, offset_mm=off)
        if kind == "multisine" and rest:
            comps = []
            for item in rest.split(","):
                fa = item.split(":")
                if len(fa) != 2:
                    raise SignalError(f"reference: expected 'multisine:F1:A1,F2:A2[,...]', got {text!r}")
                comps.append((num(fa[0], "F"), num(fa[1], "A")))
            return cls(kind="multisine", components=tuple(comps), duration_s=duration_s)
        if kind == "p2p" and len(parts) == 3:
            return cls(kind="p2p", amplitude_mm=num(parts[0], "STROKE_MM"), move_s=num(parts[1], "MOVE_S"),
                       dwell_s=num(parts[2], "DWELL_S"), duration_s=duration_s)
        raise SignalError(f"reference: expected one of {_forms()}, got {text!r}")

    @property
    def label(self) -> str:
        if self.kind == "multisine":
            return "multisine:" + ",".join(f"{f:g}:{a:g}" for f, a in self.components)
        if self.kind == "p2p":
            return f"p2p:{self.amplitude_mm:g}:{self.move_s:g}:{self.dwell_s:g}"
        extra = ""
        if self.phase_deg or self.offset_mm:
            extra = f":{self.phase_deg:g}" + (f":{self.offset_mm:g}" if self.offset_mm else "")
        return f"{self.kind}:{self.frequency_hz:g}:{self.amplitude_mm:g}{extra}"

    @property
    def warnings(self) -> list[str]:
        """What a careful user should know before running this reference on hardware."""
        out = []
        if self.kind in ("sine", "triangle"):
            ts = min(1e-4, 0.01 / self.frequency_hz)
            r = Reference(**{**self.__dict__, "duration_s": 2 * ts, "ramp_s": 0.0}).samples(ts)
            v0, x0 = abs(r[1] - r[0]) / ts, float(r[0])
            if v0 > 1e-6 * self.amplitude_mm * self.frequency_hz or abs(x0) > 1e-9:
                out.append(f"{self.label}: starts with a step (velocity {v0:.4g} mm/s, position {x0:.4g} mm) at t = 0; "
                           "the seeded first trial and the feedback loop see it as a jump: use 'smooth-sine:' on hardware")
        return out

    def _fade(self, t: np.ndarray) -> np.ndarray:
        w = np.ones(t.size)
        if self.ramp_s > 0:
            m = t < self.ramp_s
            w[m] = 0.5 - 0.5 * np.cos(np.pi * t[m] / self.ramp_s)
        return w

    def samples(self, ts: float) -> np.ndarray:
        """The reference sampled at ``k * ts``, ``k = 0..N-1``, in mm."""
        n = int(round(self.duration_s / ts))
        t = np.arange(n) * ts
        ph = np.deg2rad(self.phase_deg)
        if self.kind in ("sine", "smooth-sine"):
            r = self.amplitude_mm * np.sin(2.0 * np.pi * self.frequency_hz * t + ph) + self.offset_mm
            return r * self._fade(t) if self.kind == "smooth-sine" else r
        if self.kind == "triangle":
            c = 1.0 - 0.02
            return self.offset_mm + self.amplitude_mm * np.arcsin(c * np.sin(2 * np.pi * self.frequency_hz * t + ph)) \
                / np.arcsin(c)
        if self.kind == "multisine":
            r = sum(a * np.sin(2 * np.pi * f * t) for f, a in self.components)
            return np.asarray(r, float) * self._fade(t)
        # p2p: 0 -> S (move), dwell, S -> 0 (move), dwell, ...
        T = self.move_s + self.dwell_s
        k = np.floor(t / T).astype(int)
        tau = np.clip((t - k * T) / self.move_s, 0.0, 1.0)
        s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)  # minimum-jerk (quintic) profile
        up = (k % 2) == 0
        return self.amplitude_mm * np.where(up, s, 1.0 - s)


#: Bound of a ``csv:`` reference file's size: header and comments, then each of its N rows (a row of
#: twenty ``%.17g`` columns is 500 bytes).
REFERENCE_CSV_HEAD_BYTES = 2**20
REFERENCE_CSV_ROW_BYTES = 512


def csv_reference_path(text: str, base_dir: str | None = None):
    """``(path, column)`` of a ``csv:PATH[:COLUMN]`` reference (``column`` ``None`` when not given); ``PATH``
    relative to ``base_dir``."""
    from pathlib import Path

    body = str(text)[4:]
    path, col = body, None
    if ":" in body:
        head, _, tail = body.rpartition(":")
        if head and "/" not in tail and "\\" not in tail:
            path, col = head, tail
    p = Path(path)
    if base_dir is not None and not p.is_absolute():
        p = Path(base_dir) / p
    return p, col


def parse_reference(text: str, duration_s: float = 6.0, ts: float | None = None,
                    base_dir: str | None = None) -> "Reference | SampledReference":
    """Any of :data:`REFERENCE_FORMS`; ``csv:PATH[:COLUMN]`` gives a :class:`SampledReference`.

    A CSV reference is read in mm, one value per sample at ``ts`` (a header line is allowed;
    ``COLUMN`` is a 0-based index or a header name); ``PATH`` is relative to ``base_dir``. It
    must hold exactly ``duration_s / ts`` samples: nothing is resampled or cut.
    """
    text = str(text)
    if not text.startswith("csv:"):
        return Reference.parse(text, duration_s)
    if ts is None:
        raise SignalError(f"reference: a 'csv:' reference needs the sampling time, got {text!r}")
    p, col = csv_reference_path(text, base_dir)
    from .validation import read_text

    n = int(round(duration_s / ts))
    lines = read_text(p, SignalError, f"reference: {text!r}: ", "reference CSV file",
                      max_bytes=REFERENCE_CSV_HEAD_BYTES + n * REFERENCE_CSV_ROW_BYTES).splitlines()
    rows = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    header = None
    try:
        float(rows[0].split(",")[0])
    except (ValueError, IndexError):
        header, rows = (rows[0].split(",") if rows else []), rows[1:]
    idx = 0
    if col is not None:
        if col.isdigit():
            idx = int(col)
        elif header is not None and col in [h.strip() for h in header]:
            idx = [h.strip() for h in header].index(col)
        else:
            raise SignalError(f"reference: {text!r}: no column {col!r} in {p} (header {header})")
    try:
        vals = np.array([float(r.split(",")[idx]) for r in rows])
    except (ValueError, IndexError):
        raise SignalError(f"reference: {text!r}: {p} column {idx} must hold one number per row") from None
    if vals.size != n:
        raise SignalError(f"reference: {text!r}: {p} holds {vals.size} samples, the trial has {n} "
                          f"(duration_s {duration_s:g} s at ts {ts:g} s); nothing is resampled")
    return SampledReference(values=vals, ts=ts, name=f"csv:{p.name}" + (f":{col}" if col is not None else ""),
                            source=str(p))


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
    source : str, optional
        The file it was read from (``csv:PATH``): an input no command may overwrite.
    """

    values: np.ndarray
    ts: float
    name: str = "sampled"
    source: str | None = None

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
