"""One entry point for rig logs as labs have them: HDF5 campaign logs, MATLAB ``.mat`` and CSV.

:func:`load_log` reads any of

* an HDF5 campaign log (``nnilc-rig-log``, recognised by the HDF5 signature,
  whatever its suffix), via :func:`~nnilc_opt.io.hdf5.read_campaign`;
* a MATLAB ``.mat`` file through a MAP file, via
  :func:`~nnilc_opt.io.mapped.import_mat`;
* a CSV file or folder: the toolkit's own CSV export without a map, a foreign
  CSV with one, via :func:`~nnilc_opt.io.csvlog.import_csv`;

and keeps the trials asked for. No parsing is duplicated here: the readers
and their validation live in :mod:`~nnilc_opt.io` and
:mod:`~nnilc_opt.io.mapfile`. Every error is a
:class:`~nnilc_opt.errors.LogFormatError` naming the file, the trial and the
field. The formats are specified in ``docs/log-format.md``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from nnilc_opt.errors import LogFormatError
from nnilc_opt.resources import missing_data_hint
from . import mapfile as _mapfile
from . import campaign as _campaign
from .csvlog import import_csv
from .campaign import check_log_file
from .hdf5 import read_campaign
from .mapped import import_mat

__all__ = ["load_log", "select_trials", "parse_trial_spec", "log_kind", "requires_map", "summary_line",
           "check_log_file", "trial_ranges", "SPEC_ITEMS_MAX"]

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_SPEC_ITEM = re.compile(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?\Z")

TrialSpec = str | int | Sequence[int] | None


def _fail(file: str, trial: object, fld: str, msg: str) -> LogFormatError:
    return _campaign._fail(trial, fld, msg, file)


def log_kind(path: str | Path) -> str:
    """What :func:`load_log` will read ``path`` as: ``"hdf5"``, ``"mat"``, ``"csv"`` or ``"csv-dir"``.

    HDF5 is recognised by its 8-byte signature at the start of the file (a
    MATLAB v7.3 file is HDF5 too; its ``.mat`` suffix wins, and
    :func:`~nnilc_opt.io.mapped.import_mat` refuses it with a clear
    message).

    Raises
    ------
    LogFormatError
        If the path does not exist or has an unknown type.
    """
    p = Path(path)
    file = str(p)
    check_log_file(p)
    if p.is_dir():
        return "csv-dir"
    suffix = p.suffix.lower()
    if suffix == ".mat":
        return "mat"
    if suffix == ".csv":
        return "csv"
    try:
        with open(p, "rb") as fh:
            head = fh.read(len(_HDF5_SIGNATURE))
    except OSError as exc:
        raise _fail(file, None, "<file>", f"cannot be read: {exc}") from None
    if head == _HDF5_SIGNATURE or suffix in (".h5", ".hdf5"):
        return "hdf5"
    raise _fail(file, None, "<file>", f"unknown log type (suffix {suffix!r}, not HDF5); expected an HDF5 "
                "campaign log, a .mat file or a .csv file/folder")


def requires_map(path: str | Path) -> bool:
    """``True`` when ``path`` can only be read with a MAP file (a ``.mat`` or a foreign CSV)."""
    kind = log_kind(path)
    if kind == "mat":
        return True
    if kind == "csv":
        try:
            with open(path, encoding="utf-8", errors="replace") as fh:
                first = fh.readline(4096)  # a bounded read: a huge file without line breaks is not read whole
        except OSError:
            return False
        return not first.startswith(_campaign.CSV_MAGIC)
    return False


#: Most items (``a`` or ``a-b``) in a trial selection string.
SPEC_ITEMS_MAX = 10_000


def trial_ranges(spec: TrialSpec, *, file: str = "<in-memory>") -> tuple[tuple[int, int], ...]:
    """The inclusive ranges ``(a, b)`` named by ``spec``, never expanded (``"0-999999999"`` is one pair).

    Raises
    ------
    LogFormatError
        For a malformed spec, an empty one, a reversed range or more than :data:`SPEC_ITEMS_MAX` items.
    """
    ranges: list[tuple[int, int]] = []
    if isinstance(spec, bool):
        raise _fail(file, None, "trials", f"is {spec!r}, expected '0-2', '1,3' or a sequence of ints")
    if isinstance(spec, int):
        if spec < 0:
            raise _fail(file, None, "trials", f"is {spec!r}, expected a non-negative integer index")
        ranges = [(spec, spec)]
    elif isinstance(spec, str):
        if not spec.strip():
            raise _fail(file, None, "trials", "is empty, expected e.g. '0-2' or '1,3'")
        if spec.count(",") >= SPEC_ITEMS_MAX:
            raise _fail(file, None, "trials", f"has more than {SPEC_ITEMS_MAX} items; give ranges such as '0-99'")
        for item in spec.split(","):
            m = _SPEC_ITEM.match(item)
            if not m:
                shown = item.strip() if len(item) <= 40 else item.strip()[:40] + "..."
                raise _fail(file, None, "trials", f"item {shown!r} is not an index or a range 'a-b' "
                            "(expected e.g. '0-2' or '1,3')")
            a = int(m.group(1))
            b = a if m.group(2) is None else int(m.group(2))
            if b < a:
                raise _fail(file, None, "trials", f"range {item.strip()!r} is reversed (expected a-b with a <= b)")
            ranges.append((a, b))
    elif isinstance(spec, Sequence):
        if len(spec) > SPEC_ITEMS_MAX:
            raise _fail(file, None, "trials", f"has {len(spec)} items, more than {SPEC_ITEMS_MAX}")
        for v in spec:
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise _fail(file, None, "trials", f"contains {v!r}, expected non-negative integer indices")
            ranges.append((int(v), int(v)))
        if not ranges:
            raise _fail(file, None, "trials", "is an empty sequence, expected at least one trial index")
    else:
        raise _fail(file, None, "trials", f"is {type(spec).__name__}, expected '0-2', '1,3' or a sequence of ints")
    return tuple(ranges)


def parse_trial_spec(spec: TrialSpec, available: Sequence[int], *, file: str = "<in-memory>") -> tuple[int, ...]:
    """Trial indices named by ``spec``, sorted, each checked against ``available``.

    The selection is kept as ranges (:func:`trial_ranges`) and intersected with the trials the log
    holds: its cost is bounded by the size of the log, whatever the numbers in ``spec``
    (``"0-999999999"`` names a billion trials; the first one the log lacks is reported).

    Parameters
    ----------
    spec : str, int or sequence of int
        ``"0-2"`` (inclusive range), ``"1,3"``, ``"0-1,3"``, a single index,
        or a sequence of ints. Indices are the trials' ``index`` j, not their
        positions.
    available : sequence of int
        Trial indices present in the log.
    file : str
        Named in error messages.

    Raises
    ------
    LogFormatError
        For a malformed spec, an empty selection, a reversed range or an
        index the log does not have.
    """
    import bisect

    have = sorted(set(int(j) for j in available))
    chosen: set[int] = set()
    for a, b in trial_ranges(spec, file=file):
        lo = bisect.bisect_left(have, a)
        hi = bisect.bisect_right(have, b)
        inside = have[lo:hi]
        if len(inside) != b - a + 1:  # the first index of [a, b] the log lacks
            missing = a
            for j in inside:
                if j != missing:
                    break
                missing += 1
            raise _fail(file, missing, "trials", f"no such trial in the log (trials: {have})")
        chosen.update(inside)
    return tuple(sorted(chosen))


def load_log(
    path: str | Path,
    map: str | Path | _mapfile.MapSpec | None = None,  # noqa: A002
    trials: TrialSpec = None,
    include_partial: bool = False,
) -> _campaign.CampaignLog:
    """Read a rig log (HDF5, ``.mat`` + MAP, CSV [+ MAP]) and keep the selected trials.

    Parameters
    ----------
    path : str or Path
        HDF5 campaign log, ``.mat`` file, CSV file or folder of CSV files.
    map : str, Path or MapSpec, optional
        MAP file (``docs/log-format.md``); required for ``.mat`` and foreign
        CSV, refused for HDF5 (the log describes itself).
    trials : str, int or sequence of int, optional
        Trial indices to keep (:func:`parse_trial_spec`); default: every
        complete trial.
    include_partial : bool
        Keep trials flagged ``complete=False`` (a record's short last piece).
        Without it a partial trial named in ``trials`` is an error, and
        partial trials are left out of the default selection.

    Returns
    -------
    CampaignLog
        The campaign with the selected trials (metadata, ``attrs`` such as the
        split, channel roles and import warnings unchanged). When every trial
        is kept it is the campaign as read.

    Raises
    ------
    LogFormatError
        Unreadable or malformed log, missing or superfluous map, bad trial
        selection; the message names file, trial and field.
    """
    if not isinstance(include_partial, bool):
        raise LogFormatError(f"include_partial is {include_partial!r}, expected True or False")
    p = Path(path)
    file = str(p)
    kind = log_kind(p)
    if kind == "hdf5":
        if map is not None:
            raise _fail(file, None, "map", "a MAP file was given for an HDF5 campaign log; HDF5 logs describe "
                        "themselves and need no map")
        campaign = read_campaign(p)
    elif kind == "mat":
        if map is None:
            raise _fail(file, None, "map", "a .mat file needs a MAP file saying which variables are which "
                        "channels (CLI: --map MAP; e.g. examples/emps_map.toml)")
        campaign = import_mat(p, map=map)
    else:
        if map is None and requires_map(p):
            raise _fail(file, None, "map", f"a CSV file not written by export_csv (no '{_campaign.CSV_MAGIC}' first "
                        "line) needs a MAP file saying which columns are which channels (CLI: --map MAP)")
        campaign = import_csv(p, map=map)
    return select_trials(campaign, trials, include_partial, file=file)


def select_trials(
    campaign: _campaign.CampaignLog, trials: TrialSpec = None, include_partial: bool = False, *, file: str = "<in-memory>"
) -> _campaign.CampaignLog:
    """The trial selection of :func:`load_log` applied to a campaign already read (``file`` names it in errors)."""
    if trials is None:
        keep = [tr.index for tr in campaign.trials if tr.complete or include_partial]
        if not keep:
            partial = [tr.index for tr in campaign.trials]
            raise _fail(file, partial[0], "complete", f"every trial of the log is partial (trials {partial}); "
                        "pass include_partial=True (CLI: --include-partial) to use them")
    else:
        keep = list(parse_trial_spec(trials, campaign.trial_indices, file=file))
        if not include_partial:
            for j in keep:
                tr = campaign.trial(j)
                if not tr.complete:
                    full = campaign.attrs.get("split", {}).get("trial_length") if isinstance(
                        campaign.attrs.get("split"), dict) else None
                    of = f" of {full}" if full else ""
                    raise _fail(file, j, "complete", f"trial {j} is partial ({tr.n_samples}{of} samples); pass "
                                "include_partial=True (CLI: --include-partial) to select it")
    if keep == list(campaign.trial_indices):
        return campaign
    return campaign.select(keep)


def summary_line(campaign: _campaign.CampaignLog, path: str | Path) -> str:
    """One line: file, trials (complete/partial), samples, sample time, channels with units and roles."""
    complete = [tr.index for tr in campaign.trials if tr.complete]
    partial = [tr.index for tr in campaign.trials if not tr.complete]
    samples = sum(tr.n_samples for tr in campaign.trials)
    roles = campaign.channel_roles
    chans = ", ".join(f"{c}[{campaign.units[c]}]" + (f"({roles[c]})" if c in roles else "")
                      for c in campaign.channel_names)
    part = f", partial {partial}" if partial else ""
    return (f"{path}: {len(campaign.trials)} trials (complete {complete}{part}), {samples} samples, "
            f"ts {campaign.ts:g} s, {campaign.architecture}, channels: {chans}")
