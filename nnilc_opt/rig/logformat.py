"""Rig and simulator campaign logs: types, HDF5 file format, CSV and MATLAB import.

One HDF5 file holds one *campaign*: every trial of one experiment with the
same controller, sample time and units. Rig and simulator write the same
format, so every tool downstream (identification, replay, plots) reads one
thing. The file layout, the units rules and the checksum are specified in
``docs/log-format.md``; this module is its reference implementation.

Types
-----
:class:`TrialLog`
    One trial ``j``: channels ``reference`` r, ``measured_output`` y,
    ``command`` u (total actuator command), ``learned_signal`` (the ILC
    contribution) and optional extra channels, each a 1-D float64 array of
    length N, plus per-trial metadata.
:class:`CampaignLog`
    Campaign metadata plus a tuple of :class:`TrialLog`.

Both are frozen and validated on construction; a malformed value raises
:class:`~nnilc_opt.errors.LogFormatError` whose message names the file (or
``<in-memory>``), the trial and the field.

I/O
---
:func:`write_campaign` / :func:`read_campaign`
    Lossless HDF5: ``read_campaign(write_campaign(c)) == c`` bit for bit.
:func:`export_csv` / :func:`import_csv`
    Self-describing CSV (lossless too); with a MAP file, foreign CSV.
:func:`import_mat`
    A MATLAB ``.mat`` file through a MAP file (:mod:`nnilc_opt.rig.mapfile`).
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import datetime as _dt
import hashlib
import io
import json
import math
import os
import re
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from nnilc_opt.errors import LogFormatError
from nnilc_opt.rig import mapfile as _mapfile

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "CSV_MAGIC",
    "REQUIRED_CHANNELS",
    "POSITION_UNITS",
    "TIME_RTOL",
    "TrialLog",
    "CampaignLog",
    "write_campaign",
    "read_campaign",
    "export_csv",
    "import_csv",
    "import_mat",
    "content_digest",
]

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


# ---------------------------------------------------------------------------
# HDF5
# ---------------------------------------------------------------------------

def _h5py():
    import h5py

    return h5py


def write_campaign(path: str | Path, campaign: CampaignLog) -> Path:
    """Write ``campaign`` to an HDF5 file (format :data:`FORMAT_VERSION`).

    The file is written to a temporary name in the same folder, flushed to
    the disk (``os.fsync``) and renamed into place (``os.replace``), so a
    crash or an error never leaves a half-written log under ``path``: a file
    already there stays as it was.
    Datasets carry Fletcher-32 checksums, metadata carries HDF5's own
    checksums (``libver="latest"``) and the root holds
    :func:`content_digest`.

    Returns
    -------
    Path
        ``path``.
    """
    if not isinstance(campaign, CampaignLog):
        raise TypeError(f"campaign must be a CampaignLog, got {type(campaign).__name__}")
    h5py = _h5py()
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent or ".")
    os.close(fd)
    try:
        with h5py.File(tmp, "w", libver="latest") as f:
            hdr = campaign.header()
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = hdr["format_version"]
            f.attrs["ts"] = np.float64(hdr["ts"])
            f.attrs["architecture"] = hdr["architecture"]
            f.attrs["command_limits"] = np.asarray(hdr["command_limits"], dtype=np.float64)
            f.attrs["controller"] = json.dumps(hdr["controller"], sort_keys=True, allow_nan=False)
            f.attrs["units"] = json.dumps(hdr["units"], sort_keys=True)
            f.attrs["name"] = hdr["name"]
            f.attrs["source"] = hdr["source"]
            f.attrs["created"] = hdr["created"]
            f.attrs["attrs"] = json.dumps(hdr["attrs"], sort_keys=True, allow_nan=False)
            f.attrs["n_trials"] = np.int64(hdr["n_trials"])
            f.attrs["content_sha256"] = content_digest(campaign)
            grp = f.create_group("trials")
            for tr in campaign.trials:
                g = grp.create_group(f"trial_{tr.index:06d}")
                g.attrs["index"] = np.int64(tr.index)
                g.attrs["reference_id"] = tr.reference_id
                g.attrs["complete"] = np.bool_(tr.complete)
                g.attrs["t0"] = np.float64(tr.t0)
                g.attrs["timestamp"] = tr.timestamp
                g.attrs["attrs"] = json.dumps(dict(tr.attrs), sort_keys=True, allow_nan=False)
                g.attrs["n_samples"] = np.int64(tr.n_samples)
                items = ([("time", tr.time)] if tr.time is not None else []) + list(tr.channels.items())
                for name, arr in items:
                    ds = g.create_dataset(name, data=arr.astype("<f8"), chunks=True, fletcher32=True)
                    ds.attrs["unit"] = campaign.units[name]
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        _fsync_path(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename durable (not possible on every platform)
        _fsync_path(target.parent if str(target.parent) else Path("."), directory=True)
    return target


def _fsync_path(path: str | Path, *, directory: bool = False) -> None:
    """Flush a closed file (or a folder entry) to the disk: ``open`` + ``os.fsync``."""
    fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class _Loc:
    """Where the reader is, for wrapping unexpected h5py errors."""

    def __init__(self) -> None:
        self.trial: Any = None
        self.field = "<file>"


def read_campaign(path: str | Path) -> CampaignLog:
    """Read and validate an HDF5 campaign log.

    Every structural and numerical rule of ``docs/log-format.md`` is
    checked: format name and version, exactly the expected attributes and
    members, dtypes and shapes, equal channel lengths, finite values,
    strictly increasing and uniform time, units (dataset ``unit`` attribute
    equal to the campaign ``units`` and valid for the channel's role),
    command within limits, trial count, and finally the content checksum.
    Nothing is dropped, resampled or repaired.

    Raises
    ------
    LogFormatError
        On any violation, including unreadable/truncated/corrupt files (the
        h5py error is wrapped); the message names file, trial and field.
    """
    p = Path(path)
    file = str(p)
    if not p.is_file():
        raise _fail(None, "<file>", "does not exist or is not a regular file", file)
    h5py = _h5py()
    try:
        f = h5py.File(p, "r")
    except Exception as exc:  # h5py raises OSError for truncated/corrupt files
        raise _fail(None, "<file>", f"cannot be opened as HDF5 (truncated or corrupt?): {exc}", file) from None
    loc = _Loc()
    try:
        with f, _file_context(file):
            return _read_open_file(f, loc)
    except LogFormatError:
        raise
    except Exception as exc:  # any h5py/numpy failure on a damaged file
        raise _fail(loc.trial, loc.field, f"unreadable (truncated or corrupt file?): "
                    f"{type(exc).__name__}: {exc}", file) from None


def _attr(obj: Any, name: str, loc: _Loc) -> Any:
    loc.field = name
    if name not in obj.attrs:
        raise _fail(loc.trial, name, "missing attribute")
    return obj.attrs[name]


def _attr_str(obj: Any, name: str, loc: _Loc) -> str:
    v = _attr(obj, name, loc)
    if isinstance(v, bytes):
        try:
            v = v.decode("utf-8")
        except UnicodeDecodeError:
            raise _fail(loc.trial, name, "is not valid UTF-8 text") from None
    if not isinstance(v, str):
        raise _fail(loc.trial, name, f"is {v!r}, expected a string attribute")
    return v


def _attr_float(obj: Any, name: str, loc: _Loc) -> float:
    v = _attr(obj, name, loc)
    if not isinstance(v, (np.floating, float)) or isinstance(v, np.float16):
        raise _fail(loc.trial, name, f"is {v!r}, expected a float64 attribute")
    return float(v)


def _attr_int(obj: Any, name: str, loc: _Loc) -> int:
    v = _attr(obj, name, loc)
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (np.integer, int)):
        raise _fail(loc.trial, name, f"is {v!r}, expected an integer attribute")
    return int(v)


def _attr_json(obj: Any, name: str, loc: _Loc) -> Any:
    text = _attr_str(obj, name, loc)
    try:
        return json.loads(text)
    except ValueError:
        raise _fail(loc.trial, name, "is not valid JSON") from None


def _read_open_file(f: Any, loc: _Loc) -> CampaignLog:
    h5py = _h5py()
    if "format_version" not in f.attrs:
        raise _fail(None, "format_version", f"missing attribute (expected {FORMAT_VERSION!r}); "
                    "not an nnilc rig log or written by an unknown tool")
    version = _attr_str(f, "format_version", loc)
    if version not in SUPPORTED_VERSIONS:
        raise _fail(None, "format_version", f"is {version!r}, expected {FORMAT_VERSION!r}")
    fmt = _attr_str(f, "format", loc)
    if fmt != FORMAT_NAME:
        raise _fail(None, "format", f"is {fmt!r}, expected {FORMAT_NAME!r}")
    loc.field = "<attributes>"
    extra = sorted(set(f.attrs) - _ROOT_ATTRS)
    if extra:
        raise _fail(None, extra[0], f"unexpected root attribute (allowed: {sorted(_ROOT_ATTRS)})")
    ts = _attr_float(f, "ts", loc)
    architecture = _attr_str(f, "architecture", loc)
    lim = _attr(f, "command_limits", loc)
    if not isinstance(lim, np.ndarray) or lim.shape != (2,) or lim.dtype != np.float64:
        raise _fail(None, "command_limits", f"is {lim!r}, expected a float64 array of 2 values")
    controller = _attr_json(f, "controller", loc)
    units = _attr_json(f, "units", loc)
    if not isinstance(units, dict):
        raise _fail(None, "units", "expected a JSON object channel -> unit")
    name = _attr_str(f, "name", loc)
    source = _attr_str(f, "source", loc)
    created = _attr_str(f, "created", loc)
    attrs = _attr_json(f, "attrs", loc)
    n_trials = _attr_int(f, "n_trials", loc)
    digest = _attr_str(f, "content_sha256", loc)

    loc.field = "trials"
    members = sorted(f.keys())
    if members != ["trials"]:
        bad = [m for m in members if m != "trials"]
        raise _fail(None, bad[0] if bad else "trials",
                    f"root members are {members}, expected exactly ['trials']")
    grp = f["trials"]
    if not isinstance(grp, h5py.Group):
        raise _fail(None, "trials", "is not a group")
    if len(grp.attrs):
        raise _fail(None, "trials", f"unexpected attributes {sorted(grp.attrs)} on the trials group")
    names = sorted(grp.keys())
    if len(names) != n_trials:
        raise _fail(None, "n_trials", f"is {n_trials}, but the file holds {len(names)} trial groups "
                    "(truncated or edited file)")
    trials: list[TrialLog] = []
    for gname in names:
        loc.trial = gname
        loc.field = "<group>"
        m = _TRIAL_GROUP.match(gname)
        if not m:
            raise _fail(gname, "<group>", "unexpected member of 'trials' (expected 'trial_NNNNNN')")
        g = grp[gname]
        if not isinstance(g, h5py.Group):
            raise _fail(gname, "<group>", "is not a group")
        extra = sorted(set(g.attrs) - _TRIAL_ATTRS)
        if extra:
            raise _fail(gname, extra[0], f"unexpected trial attribute (allowed: {sorted(_TRIAL_ATTRS)})")
        index = _attr_int(g, "index", loc)
        if index != int(m.group(1)):
            raise _fail(gname, "index", f"is {index}, expected {int(m.group(1))} from the group name")
        loc.trial = index
        reference_id = _attr_str(g, "reference_id", loc)
        complete = _attr(g, "complete", loc)
        if not isinstance(complete, (bool, np.bool_)):
            raise _fail(index, "complete", f"is {complete!r}, expected a boolean attribute")
        t0 = _attr_float(g, "t0", loc)
        timestamp = _attr_str(g, "timestamp", loc)
        tattrs = _attr_json(g, "attrs", loc)
        n_samples = _attr_int(g, "n_samples", loc)
        chans: dict[str, np.ndarray] = {}
        time: np.ndarray | None = None
        for dname in sorted(g.keys()):
            loc.field = dname
            ds = g[dname]
            if not isinstance(ds, h5py.Dataset):
                raise _fail(index, dname, "is not a dataset")
            if ds.dtype != np.dtype("<f8") and ds.dtype != np.dtype(">f8"):
                raise _fail(index, dname, f"has dtype {ds.dtype}, expected float64")
            if ds.ndim != 1:
                raise _fail(index, dname, f"has shape {ds.shape}, expected a 1-D dataset")
            if set(ds.attrs) != {"unit"}:
                raise _fail(index, dname, f"dataset attributes are {sorted(ds.attrs)}, expected ['unit']")
            unit = _attr_str(ds, "unit", loc)
            loc.field = dname
            if dname not in units:
                raise _fail(index, dname, f"channel has no unit in the campaign 'units' {units}")
            if unit != units[dname]:
                raise _fail(index, dname, f"unit mismatch: dataset unit is {unit!r}, campaign 'units' says "
                            f"{units[dname]!r}")
            data = np.asarray(ds[()], dtype=np.float64)
            if dname == "time":
                time = data
            else:
                chans[dname] = data
        loc.field = "n_samples"
        trial = TrialLog(index=index, channels=chans, reference_id=reference_id, complete=bool(complete),
                         time=time, t0=t0 if time is None else None, timestamp=timestamp, attrs=tattrs)
        if trial.time is not None and trial.t0 != t0:
            raise _fail(index, "t0", f"is {t0!r}, expected time[0] = {trial.t0!r}")
        if trial.n_samples != n_samples:
            raise _fail(index, "n_samples", f"is {n_samples}, but the channels hold {trial.n_samples} samples")
        trials.append(trial)
    loc.trial = None
    loc.field = "<campaign>"
    campaign = CampaignLog(
        ts=ts, units=units, command_limits=(float(lim[0]), float(lim[1])), controller=controller,
        architecture=architecture, trials=tuple(trials), name=name, source=source, created=created,
        attrs=attrs, format_version=version,
    )
    if content_digest(campaign) != digest:
        raise _fail(None, "content_sha256", "the content does not match the stored checksum "
                    "(file modified or corrupt)")
    return campaign


# ---------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------

def _fmt(x: float) -> str:
    return repr(float(x))


def _csv_lines(campaign: CampaignLog, trials: Sequence[TrialLog], digest: str) -> Iterator[str]:
    yield f"{CSV_MAGIC} {FORMAT_VERSION}\n"
    yield f"# content_sha256 {digest}\n"
    yield "# campaign " + json.dumps(campaign.header(), sort_keys=True, allow_nan=False) + "\n"
    for tr in trials:
        yield "# trial " + json.dumps(_trial_header(tr), sort_keys=True, allow_nan=False) + "\n"
    names = list(campaign.channel_names)
    yield ",".join(["trial", "time[s]"] + [f"{n}[{campaign.units[n]}]" for n in names]) + "\n"
    for tr in trials:
        t = tr.time_axis(campaign.ts)
        cols = [t] + [tr.channels[n] for n in names]
        j = str(tr.index)
        for k in range(tr.n_samples):
            yield j + "," + ",".join(_fmt(c[k]) for c in cols) + "\n"


def export_csv(campaign: CampaignLog, path_or_dir: str | Path) -> list[Path]:
    """Export a campaign as self-describing CSV.

    A path ending in ``.csv`` receives one file with every trial (a
    ``trial`` column holds ``j``); any other path is a folder (created if
    needed) receiving ``trial_NNNNNN.csv`` per trial. Each file starts with
    ``# nnilc-rig-csv 1.0``, a ``# content_sha256 <hex>`` line (the
    :func:`content_digest` of the whole campaign, checked on import), a
    ``# campaign {json}`` line and one
    ``# trial {json}`` line per trial it holds, then a header row
    ``trial,time[s],reference[mm],...`` and the samples written with
    shortest round-trip ``repr`` (so :func:`import_csv` is bit-exact).
    When a trial stores no time, the ``time`` column shows ``t0 + k*ts``
    and is checked, not stored, on import.

    Returns
    -------
    list of Path
        The files written.
    """
    target = Path(path_or_dir)
    if target.suffix.lower() == ".csv":
        groups = [(target, list(campaign.trials))]
    else:
        target.mkdir(parents=True, exist_ok=True)
        groups = [(target / f"trial_{tr.index:06d}.csv", [tr]) for tr in campaign.trials]
    digest = content_digest(campaign)
    for path, trials in groups:
        with open(path, "w", encoding="utf-8", newline="") as fh:
            fh.writelines(_csv_lines(campaign, trials, digest))
    return [p for p, _ in groups]


def import_csv(path: str | Path, map: str | Path | _mapfile.MapSpec | None = None) -> CampaignLog:  # noqa: A002
    """Read a CSV log.

    Without ``map``: a file or folder written by :func:`export_csv`
    (bit-exact). With ``map``: a foreign CSV whose header row names the
    columns (optionally ``name[unit]``; a unit given there must equal the
    map's ``from_unit`` of the channel using that column alone); the MAP
    file says which columns are which channels, see :func:`import_mat`.

    Raises
    ------
    LogFormatError
        Naming file, trial and field, as :func:`read_campaign`.
    """
    p = Path(path)
    if map is not None:
        spec = map if isinstance(map, _mapfile.MapSpec) else _mapfile.load_map(map)
        if spec.fmt != "csv":
            raise LogFormatError(f"map file {spec.path!r}, key 'format': is {spec.fmt!r}, expected 'csv' "
                                 f"for {str(p)!r}")
        variables, col_units = _read_foreign_csv(p, spec.csv_delimiter)
        with _file_context(str(p)):
            return _campaign_from_variables(variables, spec, p, col_units=col_units)
    if p.is_dir():
        files = sorted(p.glob("trial_*.csv"))
        if not files:
            raise _fail(None, "<file>", "folder holds no trial_*.csv files", str(p))
    elif p.is_file():
        files = [p]
    else:
        raise _fail(None, "<file>", "does not exist", str(p))
    header: dict[str, Any] | None = None
    digest: str | None = None
    trials: list[TrialLog] = []
    for fp in files:
        with _file_context(str(fp)):
            hdr, dig, trs = _read_own_csv(fp)
            if header is None:
                header, digest = hdr, dig
            elif hdr != header or dig != digest:
                raise _fail(None, "campaign", f"campaign header or checksum differs from {str(files[0])!r}")
            trials.extend(trs)
    assert header is not None
    with _file_context(str(p)):
        if header.get("n_trials") != len(trials):
            raise _fail(None, "n_trials", f"is {header.get('n_trials')!r}, but {len(trials)} trials were read "
                        "(missing file or truncated export?)")
        campaign = _campaign_from_header(header, tuple(trials))
        if content_digest(campaign) != digest:
            raise _fail(None, "content_sha256", "the content does not match the stored checksum "
                        "(file modified or corrupt)")
        return campaign


_HDR_KEYS = {"format_version", "ts", "architecture", "command_limits", "controller", "units",
             "name", "source", "created", "attrs", "n_trials"}
_THDR_KEYS = {"index", "reference_id", "complete", "t0", "timestamp", "attrs", "n_samples", "channels", "has_time"}


def _campaign_from_header(h: Mapping[str, Any], trials: tuple[TrialLog, ...]) -> CampaignLog:
    lim = h["command_limits"]
    if not isinstance(lim, list) or len(lim) != 2:
        raise _fail(None, "command_limits", f"is {lim!r}, expected [low, high]")
    return CampaignLog(
        ts=h["ts"], units=h["units"], command_limits=(lim[0], lim[1]), controller=h["controller"],
        architecture=h["architecture"], trials=trials, name=h["name"], source=h["source"],
        created=h["created"], attrs=h["attrs"], format_version=h["format_version"],
    )


def _read_own_csv(fp: Path) -> tuple[dict[str, Any], str, list[TrialLog]]:
    try:
        text = fp.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(None, "<file>", f"cannot be read: {exc}") from None
    lines = text.splitlines()
    if not lines or not lines[0].startswith(CSV_MAGIC):
        raise _fail(None, "format_version", f"first line is not '{CSV_MAGIC} {FORMAT_VERSION}'; "
                    "give a MAP file to import a foreign CSV")
    version = lines[0][len(CSV_MAGIC):].strip()
    if version not in SUPPORTED_VERSIONS:
        raise _fail(None, "format_version", f"is {version!r}, expected {FORMAT_VERSION!r}")
    m = re.fullmatch(r"# content_sha256 ([0-9a-f]{64})", lines[1]) if len(lines) > 1 else None
    if not m:
        raise _fail(None, "content_sha256", "missing or malformed '# content_sha256 <hex>' line 2")
    digest = m.group(1)
    pos = 2
    if pos >= len(lines) or not lines[pos].startswith("# campaign "):
        raise _fail(None, "campaign", "missing '# campaign {json}' line")
    try:
        header = json.loads(lines[pos][len("# campaign "):])
    except ValueError:
        raise _fail(None, "campaign", "is not valid JSON") from None
    if not isinstance(header, dict) or set(header) != _HDR_KEYS:
        raise _fail(None, "campaign", f"keys are {sorted(header) if isinstance(header, dict) else header!r}, "
                    f"expected {sorted(_HDR_KEYS)}")
    if header["format_version"] != version:
        raise _fail(None, "format_version", f"header says {header['format_version']!r}, first line {version!r}")
    pos += 1
    theaders: list[dict[str, Any]] = []
    while pos < len(lines) and lines[pos].startswith("# trial "):
        try:
            th = json.loads(lines[pos][len("# trial "):])
        except ValueError:
            raise _fail(None, "trial", f"line {pos + 1}: trial header is not valid JSON") from None
        if not isinstance(th, dict) or set(th) != _THDR_KEYS:
            raise _fail(None, "trial", f"line {pos + 1}: trial header keys are not {sorted(_THDR_KEYS)}")
        theaders.append(th)
        pos += 1
    if pos >= len(lines):
        raise _fail(None, "<header>", "missing column header row")
    cols = lines[pos].split(",")
    pos += 1
    units = header["units"]
    if not isinstance(units, dict):
        raise _fail(None, "units", "expected a JSON object")
    names: list[str] = []
    for c in cols[2:]:
        m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)\[(.*)\]", c)
        if not m:
            raise _fail(None, c, "column header is not 'name[unit]'")
        names.append(m.group(1))
        if units.get(m.group(1)) != m.group(2):
            raise _fail(None, m.group(1), f"unit mismatch: column unit is {m.group(2)!r}, campaign 'units' "
                        f"says {units.get(m.group(1))!r}")
    if cols[:2] != ["trial", "time[s]"]:
        raise _fail(None, "time", f"first columns are {cols[:2]}, expected ['trial', 'time[s]']")
    rows: dict[int, list[list[float]]] = {int(th["index"]) if isinstance(th["index"], int) else -1: [] for th in theaders}
    ncol = len(cols)
    for lineno in range(pos, len(lines)):
        line = lines[lineno]
        if not line:
            continue
        parts = line.split(",")
        if len(parts) != ncol:
            raise _fail(None, "<row>", f"line {lineno + 1} has {len(parts)} values, expected {ncol} "
                        "(truncated file?)")
        try:
            j = int(parts[0])
            vals = [float(v) for v in parts[1:]]
        except ValueError:
            raise _fail(None, "<row>", f"line {lineno + 1} holds a non-number") from None
        if j not in rows:
            raise _fail(j, "trial", f"line {lineno + 1}: trial {j} has no '# trial' header line")
        rows[j].append(vals)
    trials: list[TrialLog] = []
    for th in theaders:
        j = th["index"]
        data = np.array(rows.get(j, []), dtype=np.float64).reshape(-1, ncol - 1)
        if data.shape[0] != th["n_samples"]:
            raise _fail(j, "n_samples", f"is {th['n_samples']!r}, but {data.shape[0]} rows were read "
                        "(truncated file?)")
        if th["channels"] != names:
            raise _fail(j, "channels", f"header lists {th['channels']}, columns are {names}")
        chans = {n: data[:, i + 1] for i, n in enumerate(names)}
        if th["has_time"]:
            tr = TrialLog(index=j, channels=chans, reference_id=th["reference_id"], complete=th["complete"],
                          time=data[:, 0], timestamp=th["timestamp"], attrs=th["attrs"])
            if tr.t0 != th["t0"]:
                raise _fail(j, "t0", f"is {th['t0']!r}, expected time[0] = {tr.t0!r}")
        else:
            tr = TrialLog(index=j, channels=chans, reference_id=th["reference_id"], complete=th["complete"],
                          t0=th["t0"], timestamp=th["timestamp"], attrs=th["attrs"])
            expect = tr.time_axis(float(header["ts"]))
            if not np.allclose(data[:, 0], expect, rtol=0, atol=TIME_RTOL * float(header["ts"])):
                raise _fail(j, "time", "time column differs from t0 + k*ts although the trial stores no time")
        trials.append(tr)
    return header, digest, trials


def _read_foreign_csv(p: Path, delimiter: str) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    file = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(None, "<file>", f"cannot be read: {exc}", file) from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise _fail(None, "<header>", "no header row", file)
    reader = csv.reader(io.StringIO("\n".join(lines)), delimiter=delimiter)
    rows = list(reader)
    header = [c.strip() for c in rows[0]]
    names: list[str] = []
    col_units: dict[str, str] = {}
    for c in header:
        m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[(.*)\])?", c)
        if not m:
            raise _fail(None, c, "column name is not an identifier (optionally 'name[unit]')", file)
        if m.group(1) in names:
            raise _fail(None, m.group(1), "column name appears twice", file)
        names.append(m.group(1))
        if m.group(2) is not None:
            col_units[m.group(1)] = m.group(2).strip()
    data = np.empty((len(rows) - 1, len(names)))
    for i, row in enumerate(rows[1:]):
        if len(row) != len(names):
            raise _fail(None, "<row>", f"data row {i + 1} has {len(row)} values, expected {len(names)}", file)
        try:
            data[i] = [float(v) for v in row]
        except ValueError:
            raise _fail(None, "<row>", f"data row {i + 1} holds a non-number", file) from None
    if data.shape[0] == 0:
        raise _fail(None, "<row>", "no data rows", file)
    return {n: data[:, i].copy() for i, n in enumerate(names)}, col_units


# ---------------------------------------------------------------------------
# MATLAB and the common mapped import
# ---------------------------------------------------------------------------

def import_mat(path: str | Path, map: str | Path | _mapfile.MapSpec) -> CampaignLog:  # noqa: A002
    """Import a MATLAB ``.mat`` file (v4-v7, via :func:`scipy.io.loadmat`) through a MAP file.

    The map (:mod:`nnilc_opt.rig.mapfile`, ``docs/log-format.md``) names
    the channel expressions (``measured_output = 1000*qm`` in mm, ``force =
    gtau*vir``...), the sample time, the command limits, the controller and
    the trial split. With ``split = "auto"`` the record is cut at the
    reference's exact repetition period (:func:`~nnilc_opt.rig.mapfile.detect_period`);
    a shorter final piece becomes a trial flagged ``complete=False``. The
    split is reported in ``attrs["split"]``. Channel roles of the map
    (``role = "known_input"`` / ``"disturbance"``) go to
    ``attrs["channel_roles"]``; file variables no expression names are listed
    in ``attrs["unmapped_variables"]`` and, with map constants no expression
    uses, as sentences in ``attrs["import_warnings"]``.

    Raises
    ------
    LogFormatError
        Unreadable file, unknown variable, length mismatch, NaN/inf,
        non-uniform time, unit mismatch; naming file, trial and field.
    """
    p = Path(path)
    file = str(p)
    spec = map if isinstance(map, _mapfile.MapSpec) else _mapfile.load_map(map)
    if spec.fmt != "mat":
        raise LogFormatError(f"map file {spec.path!r}, key 'format': is {spec.fmt!r}, expected 'mat' for {file!r}")
    if not p.is_file():
        raise _fail(None, "<file>", "does not exist or is not a regular file", file)
    import scipy.io

    try:
        raw = scipy.io.loadmat(str(p), squeeze_me=False)
    except NotImplementedError as exc:
        raise _fail(None, "<file>", f"MATLAB v7.3 (HDF5) files are not supported; save with -v7 ({exc})",
                    file) from None
    except Exception as exc:
        raise _fail(None, "<file>", f"cannot be read as a MATLAB file (truncated or corrupt?): {exc}",
                    file) from None
    variables = {k: v for k, v in raw.items() if not k.startswith("__")}
    with _file_context(file):
        return _campaign_from_variables(variables, spec, p)


def _record_signal(spec: _mapfile.ChannelSpec, lookup: Mapping[str, Any], n: int | None) -> np.ndarray | float:
    where = _where(None, spec.name)
    value = spec.expr.evaluate(lookup, where=where)
    if isinstance(value, np.ndarray):
        if n is not None and value.size != n:
            raise _fail(None, spec.name, f"has {value.size} samples, expected {n} like 'reference' "
                        "(length mismatch between channels)")
        out = value * spec.scale
        bad = ~np.isfinite(out)
        if bad.any():
            k = int(np.argmax(bad))
            raise _fail(None, spec.name, f"contains {float(out[k])!r} at sample {k} (expected finite values)")
        return out
    return value * spec.scale


def _campaign_from_variables(
    variables: Mapping[str, Any], spec: _mapfile.MapSpec, path: Path, *, col_units: Mapping[str, str] | None = None
) -> CampaignLog:
    both = sorted(set(variables) & set(spec.constants))
    if both:
        raise _fail(None, both[0], "is both a variable of the file and a map constant")
    lookup: dict[str, Any] = {**spec.constants, **variables}
    for name in REQUIRED_CHANNELS:
        if name not in spec.channels:
            raise _fail(None, name, f"missing channel: map file {spec.path!r} defines no [channels.{name}]")
    if col_units:
        for cs in [*spec.channels.values(), *([spec.time] if spec.time else [])]:
            if len(cs.expr.names) == 1 and cs.expr.names[0] in col_units and col_units[cs.expr.names[0]] != cs.from_unit:
                raise _fail(None, cs.name, f"unit mismatch: column {cs.expr.names[0]!r} is in "
                            f"{col_units[cs.expr.names[0]]!r}, the map says from_unit {cs.from_unit!r}")
    ref = _record_signal(spec.channels["reference"], lookup, None)
    if not isinstance(ref, np.ndarray):
        raise _fail(None, "reference", f"expression {spec.channels['reference'].expr.text!r} is a constant; "
                    "the reference must be a recorded signal")
    n = ref.size
    signals: dict[str, np.ndarray] = {}
    for name in _ordered_names(spec.channels):
        v = ref if name == "reference" else _record_signal(spec.channels[name], lookup, n)
        signals[name] = v if isinstance(v, np.ndarray) else np.full(n, float(v))
    time: np.ndarray | None = None
    if spec.time is not None:
        tv = _record_signal(spec.time, lookup, n)
        if not isinstance(tv, np.ndarray):
            raise _fail(None, "time", "expression is a constant; expected the recorded time")
        time = tv
        steps = np.diff(time)
        if steps.size and not np.all(steps > 0):
            k = int(np.argmax(~(steps > 0)))
            raise _fail(None, "time", f"is not strictly increasing at sample {k + 1}; non-monotonic time")
        if steps.size:
            dev = np.abs(steps - spec.ts)
            k = int(np.argmax(dev))
            if dev[k] > TIME_RTOL * spec.ts:
                raise _fail(None, "time", f"is non-uniform: step {k + 1} is {float(steps[k])!r} s, expected "
                            f"ts = {spec.ts!r} s (map 'sampling.ts') within {TIME_RTOL:g} relative")
    controller: dict[str, Any] = dict(spec.controller)
    for key, expr in spec.controller_parameters.items():
        val = expr.evaluate(lookup, where=_where(None, f"controller.{key}"))
        if isinstance(val, np.ndarray):
            raise _fail(None, f"controller.{key}", f"expression {expr.text!r} is a signal, expected a scalar")
        controller[key] = val

    # Trial split.
    split: dict[str, Any]
    if spec.trial_split == "auto":
        period = _mapfile.detect_period(ref)
        if period is None:
            raise _fail(None, "reference", "does not repeat exactly (no period of at least 2 samples with "
                        "two full repetitions); cannot split trials automatically. Give "
                        "'trials.trial_length' or 'trials.split = \"none\"' in the map")
        length = period
    elif spec.trial_split == "none":
        length = n
    else:
        length = int(spec.trial_split)
        if length > n:
            raise _fail(None, "trials.trial_length", f"is {length}, longer than the record ({n} samples)")
    starts = list(range(0, n, length))
    n_complete = n // length
    partial = n - n_complete * length
    split = {"method": spec.trial_split if isinstance(spec.trial_split, str) else "trial_length",
             "trial_length": length, "n_complete": n_complete, "partial_samples": partial,
             "record_samples": n}
    # Reference identifiers: trials whose reference agrees (over the common length) share one.
    groups: list[np.ndarray] = []
    gid: list[int] = []
    tol = _mapfile.PERIOD_RTOL * float(np.max(np.abs(ref)))
    for s in starts:
        r = ref[s:s + length]
        for g, rg in enumerate(groups):
            m = min(r.size, rg.size)
            if np.max(np.abs(r[:m] - rg[:m])) <= tol:
                gid.append(g)
                break
        else:
            groups.append(r)
            gid.append(len(groups) - 1)
    base = spec.reference_id
    trials: list[TrialLog] = []
    for j, s in enumerate(starts):
        e = min(s + length, n)
        rid = base if len(groups) == 1 else f"{base}#{gid[j]}"
        trials.append(TrialLog(
            index=j,
            channels={k: v[s:e] for k, v in signals.items()},
            reference_id=rid,
            complete=(e - s) == length,
            time=None if time is None else time[s:e],
            t0=s * spec.ts if time is None else None,
            attrs={"record_start_sample": s},
        ))
    units = {"time": "s", **{k: cs.unit for k, cs in spec.channels.items()}}
    used = spec.names_used()
    unmapped = sorted(set(variables) - used)
    unused_constants = sorted(set(spec.constants) - used)
    kind = "column" if col_units is not None else "variable"
    warnings = [f"map file {spec.path!r}: constant {c!r} is defined in [constants] but no expression uses it"
                for c in unused_constants]
    warnings += [f"file {str(path)!r}: {kind} {v!r} is named by no map entry and is not imported"
                 for v in unmapped]
    attrs = {**dict(spec.attrs), "imported_from": path.name, "map": Path(spec.path).name, "split": split,
             "continuous_record": len(trials) > 1, "unmapped_variables": unmapped,
             "import_warnings": warnings}
    if spec.channel_roles:
        attrs["channel_roles"] = spec.channel_roles
    return CampaignLog(
        ts=spec.ts, units=units, command_limits=spec.command_limits, controller=controller,
        architecture=spec.architecture, trials=tuple(trials), name=spec.name,
        source=spec.source or f"import:{path.name}", created="", attrs=attrs,
    )
