"""CSV campaign logs: :func:`export_csv` / :func:`import_csv` (the toolkit's self-describing CSV, lossless),
and foreign CSV files through a MAP file (:mod:`nnilc_opt.io.mapfile`)."""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nnilc_opt.errors import LogFormatError

from . import mapfile as _mapfile
from .campaign import CSV_MAGIC, CampaignLog, FORMAT_VERSION, SUPPORTED_VERSIONS, TIME_RTOL, TrialLog, _fail, _file_context, _trial_header, content_digest
from .mapped import _campaign_from_variables

__all__ = ['export_csv', 'import_csv']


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
    from ..atomic import atomic_write_bytes, default_mode

    for path, trials in groups:  # atomically: a CSV log is never left half-written, nor written over a FIFO
        atomic_write_bytes(path, "".join(_csv_lines(campaign, trials, digest)).encode("utf-8"), what="path",
                           mode=default_mode())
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


def _read_csv_text(p: Path) -> str:
    """A CSV log's text through the bounded reader (regular file, at most a log's size, UTF-8 with or without
    a byte-order mark); a refusal names the file."""
    from ..validation import LOG_MAX_BYTES, read_text

    try:
        return read_text(p, LogFormatError, "", "CSV log", max_bytes=LOG_MAX_BYTES)
    except LogFormatError as exc:
        msg, head = str(exc), f"{p}: "
        raise _fail(None, "<file>", msg[len(head):] if msg.startswith(head) else msg, str(p)) from None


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
    text = _read_csv_text(fp)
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
    text = _read_csv_text(p)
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


