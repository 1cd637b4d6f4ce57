"""The HDF5 campaign log (``nnilc-rig-log``): :func:`write_campaign` / :func:`read_campaign`, lossless
(``read_campaign(write_campaign(c)) == c`` bit for bit), written atomically. Layout in ``docs/log-format.md``."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from nnilc_opt.errors import LogFormatError

from .campaign import CampaignLog, FORMAT_NAME, FORMAT_VERSION, SUPPORTED_VERSIONS, TrialLog, _ROOT_ATTRS, _TRIAL_ATTRS, _TRIAL_GROUP, _fail, _file_context, check_log_file, content_digest

__all__ = ['write_campaign', 'read_campaign']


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
    from ..atomic import atomic_path

    target = Path(path)
    with atomic_path(target, "--out") as tmp:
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
        # atomic_path fsyncs the file, refuses a FIFO/device/folder at the target, renames, fsyncs the folder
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
    check_log_file(p)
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


