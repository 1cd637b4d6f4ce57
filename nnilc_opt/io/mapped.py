"""MATLAB ``.mat`` import and the mapped import it shares with foreign CSV: the variables of a file turned
into a :class:`~nnilc_opt.io.campaign.CampaignLog` by a MAP file (:mod:`nnilc_opt.io.mapfile`)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from nnilc_opt.errors import LogFormatError
from nnilc_opt.resources import missing_data_hint

from . import mapfile as _mapfile
from .campaign import CampaignLog, REQUIRED_CHANNELS, TIME_RTOL, TrialLog, _fail, _file_context, _ordered_names, _where, check_log_file

__all__ = ['import_mat']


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
        raise _fail(None, "<file>", "does not exist or is not a regular file" + missing_data_hint(p), file)
    check_log_file(p)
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
