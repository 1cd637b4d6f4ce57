"""Campaign logs in memory: :class:`TrialLog`, :class:`CampaignLog`, their validation and checksum.

One campaign is every trial of one experiment with the same controller, sample time and units; rig and
simulator write the same thing, so every tool downstream (identification, replay, the session) reads one
type. Both types are frozen and validated on construction; a malformed value raises
:class:`~nnilc_opt.errors.LogFormatError` whose message names the file (or ``<in-memory>``), the trial and
the field. The format is specified in ``docs/log-format.md``.
"""

from __future__ import annotations

import contextlib
import contextvars
import datetime as _dt
import hashlib
import json
import math
import os
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from nnilc_opt.errors import LogFormatError

from . import mapfile as _mapfile

__all__ = ['FORMAT_NAME', 'FORMAT_VERSION', 'SUPPORTED_VERSIONS', 'CSV_MAGIC', 'REQUIRED_CHANNELS', 'POSITION_UNITS', 'TIME_RTOL', 'TrialLog', 'CampaignLog', 'content_digest']


FORMAT_NAME = "nnilc-rig-log"
FORMAT_VERSION = "1.0"
SUPPORTED_VERSIONS = ("1.0",)
CSV_MAGIC = "# nnilc-rig-csv"

#: Channels every trial must have.
REQUIRED_CHANNELS = ("reference", "measured_output", "command", "learned_signal")
#: Allowed units of the position channels (both must use the same one).
POSITION_UNITS = ("mm", "m")
#: Time is uniform when every step is within ``TIME_RTOL * ts`` of ``ts``.
#: Rig clocks stored in single precision jitter (EMPS: 2.4e-5 relative); a
#: dropped or repeated sample is a 100 % deviation.
TIME_RTOL = 1e-3

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_TRIAL_GROUP = re.compile(r"trial_(\d{6})\Z")
_ROOT_ATTRS = frozenset(
    {
        "format", "format_version", "ts", "architecture", "command_limits", "controller",
        "units", "name", "created", "source", "attrs", "n_trials", "content_sha256",
    }
)
_TRIAL_ATTRS = frozenset({"index", "reference_id", "complete", "t0", "timestamp", "attrs", "n_samples"})

# File named in error messages raised while validating; the readers set it.
_FILE: contextvars.ContextVar[str] = contextvars.ContextVar("_FILE", default="<in-memory>")


def _where(trial: Any, fld: str, file: str | None = None) -> str:
    f = _FILE.get() if file is None else file
    t = "n/a" if trial is None else trial
    return f"file {f!r}, trial {t}, field {fld!r}"


def _fail(trial: Any, fld: str, msg: str, file: str | None = None) -> LogFormatError:
    return LogFormatError(f"{_where(trial, fld, file)}: {msg}")


def check_log_file(path: str | Path) -> None:
    """Refuse, from ``os.stat`` alone (nothing is opened), a log path that is missing, a FIFO, a device or a
    socket, or a file larger than :data:`~nnilc_opt.validation.LOG_MAX_BYTES` (a log is read whole)."""
    from ..validation import LOG_MAX_BYTES, _node_kind, _size

    file = str(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        from ..resources import missing_data_hint

        raise _fail(None, "<file>", "does not exist" + missing_data_hint(path), file) from None
    except OSError as exc:
        raise _fail(None, "<file>", f"cannot be read: {exc.strerror or exc}", file) from None
    node = _node_kind(st.st_mode)
    if node is not None and node != "a directory":
        raise _fail(None, "<file>", f"is {node}, expected a log file or a folder of CSV files", file)
    if node is None and st.st_size > LOG_MAX_BYTES:
        raise _fail(None, "<file>", f"{_size(st.st_size)}, larger than a log can be (at most "
                    f"{_size(LOG_MAX_BYTES)}: a log is read whole into memory)", file)


@contextlib.contextmanager
def _file_context(file: str) -> Iterator[None]:
    token = _FILE.set(file)
    try:
        yield
    finally:
        _FILE.reset(token)


def _json_normalize(obj: Any, trial: Any, fld: str) -> dict[str, Any]:
    """JSON round trip: the stored form *is* the value, so equality survives I/O."""
    if not isinstance(obj, Mapping):
        raise _fail(trial, fld, f"is {type(obj).__name__}, expected a JSON object (dict)")
    try:
        text = json.dumps(dict(obj), allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise _fail(trial, fld, f"is not JSON-serialisable with finite numbers ({exc})") from None
    return json.loads(text)


def _canonical_json(obj: Any) -> bytes:
    return json.dumps(obj, allow_nan=False, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()


def _check_timestamp(value: Any, trial: Any, fld: str) -> str:
    if not isinstance(value, str):
        raise _fail(trial, fld, f"is {value!r}, expected an ISO 8601 string or ''")
    if value:
        try:
            _dt.datetime.fromisoformat(value)
        except ValueError:
            raise _fail(trial, fld, f"is {value!r}, expected an ISO 8601 timestamp such as "
                        "'2024-05-01T12:00:00+00:00' or ''") from None
    return value


def _check_signal(arr: Any, trial: Any, fld: str) -> np.ndarray:
    a = np.asarray(arr)
    if a.dtype.kind not in "fiu" or a.dtype.kind == "f" and a.dtype.itemsize > 8:
        raise _fail(trial, fld, f"has dtype {a.dtype}, expected float64")
    if a.ndim != 1:
        raise _fail(trial, fld, f"has shape {a.shape}, expected a 1-D array")
    if a.size == 0:
        raise _fail(trial, fld, "is empty, expected at least one sample")
    a = np.array(a, dtype=np.float64, copy=True)
    bad = ~np.isfinite(a)
    if bad.any():
        k = int(np.argmax(bad))
        raise _fail(trial, fld, f"contains {float(a[k])!r} at sample {k} (expected finite values)")
    a.setflags(write=False)
    return a


def _ordered_names(names: Iterable[str]) -> list[str]:
    names = list(names)
    return [c for c in REQUIRED_CHANNELS if c in names] + sorted(c for c in names if c not in REQUIRED_CHANNELS)


def _arrays_equal(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@dataclass(frozen=True, eq=False)
class TrialLog:
    """One trial of a campaign.

    Parameters
    ----------
    index : int
        Trial index ``j`` (0-based, unique and increasing within a campaign).
    channels : mapping of str to 1-D float64 array
        ``reference``, ``measured_output``, ``command``, ``learned_signal``
        and any extra channels (e.g. ``disturbance``), all of length N. Stored
        as read-only copies; the units are the campaign's.
    reference_id : str
        Identifier of the reference this trial tracked; trials sharing it
        share the reference.
    complete : bool
        ``False`` for a trial cut short (e.g. the last, partial repetition
        of a record). A partial trial is kept and flagged, never dropped.
    time : 1-D float64 array or None
        Measured sample times, s. ``None`` means ``t0 + k * ts``.
    t0 : float or None
        Start time, s. Derived from ``time[0]`` when ``time`` is given (and
        must equal it if both are given); defaults to 0.0 otherwise.
    timestamp : str
        Wall-clock start of the trial, ISO 8601, or ``""`` if unknown.
    attrs : mapping
        Free-form JSON attributes of the trial.

    Raises
    ------
    LogFormatError
        Missing required channel, length mismatch, NaN/inf, non-monotonic
        time, bad metadata; the message names file, trial and field.
    """

    index: int
    channels: Mapping[str, np.ndarray]
    reference_id: str
    complete: bool = True
    time: np.ndarray | None = None
    t0: float | None = None
    timestamp: str = ""
    attrs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        idx = self.index
        if isinstance(idx, (bool, np.bool_)) or not isinstance(idx, (int, np.integer)) or idx < 0:
            raise _fail(idx, "index", f"is {idx!r}, expected a non-negative integer")
        j = int(idx)
        object.__setattr__(self, "index", j)
        if not isinstance(self.channels, Mapping):
            raise _fail(j, "channels", f"is {type(self.channels).__name__}, expected a mapping of name to array")
        for name in REQUIRED_CHANNELS:
            if name not in self.channels:
                raise _fail(j, name, f"missing channel (required: {', '.join(REQUIRED_CHANNELS)})")
        chans: dict[str, np.ndarray] = {}
        n: int | None = None
        for name in _ordered_names(self.channels):
            if not isinstance(name, str) or not _NAME.match(name) or name == "time":
                raise _fail(j, str(name), "is not a valid channel name (letters, digits, '_'; not 'time')")
            a = _check_signal(self.channels[name], j, name)
            if n is None:
                n = a.size
            elif a.size != n:
                raise _fail(j, name, f"has {a.size} samples, expected {n} like channel 'reference' "
                            "(length mismatch between channels)")
            chans[name] = a
        object.__setattr__(self, "channels", MappingProxyType(chans))
        assert n is not None
        if self.time is not None:
            t = _check_signal(self.time, j, "time")
            if t.size != n:
                raise _fail(j, "time", f"has {t.size} samples, expected {n} like the channels "
                            "(length mismatch between channels)")
            steps = np.diff(t)
            if steps.size and not np.all(steps > 0):
                k = int(np.argmax(~(steps > 0)))
                raise _fail(j, "time", f"is not strictly increasing at sample {k + 1} "
                            f"({float(t[k])!r} -> {float(t[k + 1])!r}); non-monotonic time")
            object.__setattr__(self, "time", t)
            if self.t0 is not None and (not isinstance(self.t0, (int, float, np.floating)) or float(self.t0) != t[0]):
                raise _fail(j, "t0", f"is {self.t0!r}, expected time[0] = {float(t[0])!r}")
            object.__setattr__(self, "t0", float(t[0]))
        else:
            t0 = 0.0 if self.t0 is None else self.t0
            if isinstance(t0, (bool, np.bool_)) or not isinstance(t0, (int, float, np.floating)) or not math.isfinite(t0):
                raise _fail(j, "t0", f"is {t0!r}, expected a finite number of seconds")
            object.__setattr__(self, "t0", float(t0))
        if not isinstance(self.reference_id, str) or not self.reference_id:
            raise _fail(j, "reference_id", f"is {self.reference_id!r}, expected a non-empty string")
        if not isinstance(self.complete, (bool, np.bool_)):
            raise _fail(j, "complete", f"is {self.complete!r}, expected True or False")
        object.__setattr__(self, "complete", bool(self.complete))
        _check_timestamp(self.timestamp, j, "timestamp")
        object.__setattr__(self, "attrs", MappingProxyType(_json_normalize(self.attrs, j, "attrs")))

    # -- convenience -------------------------------------------------------
    @property
    def n_samples(self) -> int:
        """Trial length N."""
        return int(self.channels["reference"].size)

    def time_axis(self, ts: float) -> np.ndarray:
        """Sample times: the measured ``time`` or ``t0 + k*ts``."""
        if self.time is not None:
            return self.time
        return self.t0 + ts * np.arange(self.n_samples, dtype=np.float64)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrialLog):
            return NotImplemented
        return (
            self.index == other.index
            and self.reference_id == other.reference_id
            and self.complete == other.complete
            and self.t0 == other.t0
            and self.timestamp == other.timestamp
            and dict(self.attrs) == dict(other.attrs)
            and list(self.channels) == list(other.channels)
            and all(_arrays_equal(self.channels[k], other.channels[k]) for k in self.channels)
            and _arrays_equal(self.time, other.time)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class CampaignLog:
    """A campaign: metadata plus every trial.

    Parameters
    ----------
    ts : float
        Sample time, s.
    units : mapping of str to str
        Unit of every channel and of ``time`` (always ``"s"``).
        ``reference`` and ``measured_output`` use one of
        :data:`POSITION_UNITS`; ``command`` is ``"V"``; ``learned_signal``
        is in the position unit for the ``"serial"`` architecture (the ILC
        signal shifts the reference) and ``"V"`` for ``"parallel"`` (it is
        added to the controller output).
    command_limits : (float, float)
        Actuator limits (V); every logged command lies inside them.
    controller : mapping
        JSON description of the feedback controller (type, gains, units).
    architecture : {"serial", "parallel"}
        Where the learned signal enters the loop.
    trials : tuple of TrialLog
        At least one trial, indices strictly increasing, same channels.
    name, source : str
        Campaign name and provenance (``"rig"``, ``"simulator"``,
        ``"import:DATA_EMPS.mat"``...).
    created : str
        ISO 8601 creation time or ``""``.
    attrs : mapping
        Free-form JSON attributes of the campaign.
    format_version : str
        Must be :data:`FORMAT_VERSION`.
    """

    ts: float
    units: Mapping[str, str]
    command_limits: tuple[float, float]
    controller: Mapping[str, Any]
    architecture: Literal["serial", "parallel"]
    trials: tuple[TrialLog, ...]
    name: str = ""
    source: str = ""
    created: str = ""
    attrs: Mapping[str, Any] = field(default_factory=dict)
    format_version: str = FORMAT_VERSION

    def __post_init__(self) -> None:
        if self.format_version not in SUPPORTED_VERSIONS:
            raise _fail(None, "format_version", f"is {self.format_version!r}, expected {FORMAT_VERSION!r}")
        ts = self.ts
        if isinstance(ts, (bool, np.bool_)) or not isinstance(ts, (int, float, np.floating)) or not (math.isfinite(ts) and ts > 0):
            raise _fail(None, "ts", f"is {ts!r}, expected a positive number of seconds")
        object.__setattr__(self, "ts", float(ts))
        if self.architecture not in ("serial", "parallel"):
            raise _fail(None, "architecture", f"is {self.architecture!r}, expected 'serial' or 'parallel'")
        lim = self.command_limits
        try:
            lo, hi = (float(v) for v in lim)
        except (TypeError, ValueError):
            raise _fail(None, "command_limits", f"is {lim!r}, expected (low, high)") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise _fail(None, "command_limits", f"is {lim!r}, expected finite (low, high) with low < high")
        object.__setattr__(self, "command_limits", (lo, hi))
        object.__setattr__(self, "controller", MappingProxyType(_json_normalize(self.controller, None, "controller")))
        object.__setattr__(self, "attrs", MappingProxyType(_json_normalize(self.attrs, None, "attrs")))
        for key in ("name", "source"):
            if not isinstance(getattr(self, key), str):
                raise _fail(None, key, f"is {getattr(self, key)!r}, expected a string")
        _check_timestamp(self.created, None, "created")

        trials = tuple(self.trials) if isinstance(self.trials, (tuple, list)) else self.trials
        if not isinstance(trials, tuple) or not trials:
            raise _fail(None, "trials", "expected a non-empty tuple of TrialLog")
        for tr in trials:
            if not isinstance(tr, TrialLog):
                raise _fail(None, "trials", f"contains {type(tr).__name__}, expected TrialLog")
        object.__setattr__(self, "trials", trials)
        names = list(trials[0].channels)
        prev = -1
        for tr in trials:
            if tr.index <= prev:
                raise _fail(tr.index, "index", f"is {tr.index}, expected > {prev} (indices strictly increasing)")
            prev = tr.index
            if list(tr.channels) != names:
                missing = sorted(set(names) - set(tr.channels))
                extra = sorted(set(tr.channels) - set(names))
                fld = (missing or extra)[0]
                raise _fail(tr.index, fld, f"channel set differs from trial {trials[0].index}: "
                            f"missing {missing}, extra {extra} (every trial has the same channels)")

        units = self.units
        if not isinstance(units, Mapping):
            raise _fail(None, "units", f"is {type(units).__name__}, expected a mapping channel -> unit")
        units = dict(units)
        for name in ["time", *names]:
            u = units.get(name)
            if not isinstance(u, str) or not u:
                raise _fail(None, name, f"has no unit in 'units' (got {u!r}); every channel needs one")
        unused = sorted(set(units) - {"time", *names})
        if unused:
            raise _fail(None, unused[0], "has a unit in 'units' but no trial has that channel")
        if units["time"] != "s":
            raise _fail(None, "time", f"unit mismatch: unit is {units['time']!r}, expected 's'")
        pos = units["reference"]
        if pos not in POSITION_UNITS:
            raise _fail(None, "reference", f"unit mismatch: unit is {pos!r}, expected one of {POSITION_UNITS}")
        if units["measured_output"] != pos:
            raise _fail(None, "measured_output", f"unit mismatch: unit is {units['measured_output']!r}, "
                        f"expected {pos!r} like 'reference'")
        if units["command"] != "V":
            raise _fail(None, "command", f"unit mismatch: unit is {units['command']!r}, expected 'V'")
        want = pos if self.architecture == "serial" else "V"
        if units["learned_signal"] != want:
            raise _fail(None, "learned_signal", f"unit mismatch: unit is {units['learned_signal']!r}, "
                        f"expected {want!r} for the {self.architecture!r} architecture")
        object.__setattr__(self, "units", MappingProxyType({k: units[k] for k in ["time", *names]}))
        roles = self.attrs.get("channel_roles")
        if roles is not None:
            if not isinstance(roles, Mapping):
                raise _fail(None, "attrs.channel_roles", f"is {roles!r}, expected a JSON object channel -> role")
            for cname, role in roles.items():
                if cname not in names or cname in REQUIRED_CHANNELS:
                    raise _fail(None, "attrs.channel_roles", f"names {cname!r}, which is not an extra channel "
                                f"of the trials (extra channels: {[c for c in names if c not in REQUIRED_CHANNELS]})")
                if role not in _mapfile.CHANNEL_ROLES:
                    raise _fail(None, "attrs.channel_roles", f"role of {cname!r} is {role!r}, expected one of "
                                f"{sorted(_mapfile.CHANNEL_ROLES)}")
                if units[cname] != _mapfile.CHANNEL_ROLES[role]:
                    raise _fail(None, cname, f"unit mismatch: unit is {units[cname]!r}, a {role!r} channel "
                                f"must be in {_mapfile.CHANNEL_ROLES[role]!r}")

        for tr in trials:
            if tr.time is not None and tr.time.size > 1:
                dev = np.abs(np.diff(tr.time) - self.ts)
                k = int(np.argmax(dev))
                if dev[k] > TIME_RTOL * self.ts:
                    raise _fail(tr.index, "time", f"is non-uniform: step {k + 1} is "
                                f"{float(tr.time[k + 1] - tr.time[k])!r} s, expected ts = {self.ts!r} s "
                                f"within {TIME_RTOL:g} relative")
            u = tr.channels["command"]
            out = (u < lo) | (u > hi)
            if out.any():
                k = int(np.argmax(out))
                raise _fail(tr.index, "command", f"is {float(u[k])!r} V at sample {k}, outside "
                            f"command_limits [{lo!r}, {hi!r}]")

    # -- convenience -------------------------------------------------------
    @property
    def channel_names(self) -> tuple[str, ...]:
        """Channel names, required ones first."""
        return tuple(self.trials[0].channels)

    @property
    def position_unit(self) -> str:
        """Unit of ``reference`` and ``measured_output`` (``"mm"`` or ``"m"``)."""
        return self.units["reference"]

    @property
    def channel_roles(self) -> dict[str, str]:
        """``{channel: role}`` from ``attrs["channel_roles"]`` (see :data:`~nnilc_opt.rig.mapfile.CHANNEL_ROLES`)."""
        return dict(self.attrs.get("channel_roles", {}))

    def channels_with_role(self, role: str) -> tuple[str, ...]:
        """Channels declaring ``role`` (``"known_input"`` or ``"disturbance"``), in channel order."""
        roles = self.channel_roles
        return tuple(c for c in self.channel_names if roles.get(c) == role)

    @property
    def import_warnings(self) -> tuple[str, ...]:
        """Warnings recorded by a mapped import (``attrs["import_warnings"]``): unused map constants,
        file variables no map entry names."""
        return tuple(self.attrs.get("import_warnings", ()))

    @property
    def trial_indices(self) -> tuple[int, ...]:
        return tuple(tr.index for tr in self.trials)

    def trial(self, index: int) -> TrialLog:
        """The trial with index ``index``."""
        for tr in self.trials:
            if tr.index == index:
                return tr
        raise _fail(index, "index", f"no such trial (have {list(self.trial_indices)})")

    def select(self, indices: Sequence[int]) -> CampaignLog:
        """A campaign with only the trials whose index is in ``indices``."""
        wanted = sorted(set(int(i) for i in indices))
        trials = tuple(self.trial(i) for i in wanted)
        return CampaignLog(
            ts=self.ts, units=self.units, command_limits=self.command_limits,
            controller=self.controller, architecture=self.architecture, trials=trials,
            name=self.name, source=self.source, created=self.created, attrs=self.attrs,
            format_version=self.format_version,
        )

    def complete_trials(self) -> tuple[TrialLog, ...]:
        return tuple(tr for tr in self.trials if tr.complete)

    def header(self) -> dict[str, Any]:
        """Campaign metadata as a JSON object (what the file stores besides the trials)."""
        return {
            "format_version": self.format_version,
            "ts": self.ts,
            "architecture": self.architecture,
            "command_limits": list(self.command_limits),
            "controller": dict(self.controller),
            "units": dict(self.units),
            "name": self.name,
            "source": self.source,
            "created": self.created,
            "attrs": dict(self.attrs),
            "n_trials": len(self.trials),
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CampaignLog):
            return NotImplemented
        return self.header() == other.header() and self.trials == other.trials

    __hash__ = None  # type: ignore[assignment]


def _trial_header(tr: TrialLog) -> dict[str, Any]:
    return {
        "index": tr.index,
        "reference_id": tr.reference_id,
        "complete": tr.complete,
        "t0": tr.t0,
        "timestamp": tr.timestamp,
        "attrs": dict(tr.attrs),
        "n_samples": tr.n_samples,
        "channels": list(tr.channels),
        "has_time": tr.time is not None,
    }


def content_digest(campaign: CampaignLog) -> str:
    """SHA-256 of the campaign content, stored as the ``content_sha256`` attribute.

    The digest covers, in order: the bytes ``b"nnilc-rig-log\\n"``; the
    canonical JSON (sorted keys, ``(",", ":")`` separators, ASCII) of
    :meth:`CampaignLog.header`; then for each trial the canonical JSON of its
    header (index, reference_id, complete, t0, timestamp, attrs, n_samples,
    channel names, has_time) followed by the little-endian float64 bytes of
    ``time`` (if stored) and of each channel in the listed order.
    """
    h = hashlib.sha256(b"nnilc-rig-log\n")
    h.update(_canonical_json(campaign.header()))
    for tr in campaign.trials:
        h.update(_canonical_json(_trial_header(tr)))
        if tr.time is not None:
            h.update(tr.time.astype("<f8", copy=False).tobytes())
        for name in tr.channels:
            h.update(tr.channels[name].astype("<f8", copy=False).tobytes())
    return h.hexdigest()


