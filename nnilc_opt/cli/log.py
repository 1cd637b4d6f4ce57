"""``nnilc-opt log``: convert foreign rig logs to HDF5 campaign logs, and validate logs.

``nnilc-opt log convert IN --map MAP --out LOG.h5 [--trials SPEC] [--include-partial]``
    Reads ``IN`` (``.mat`` or CSV with a MAP file, or an HDF5 log) with
    :func:`nnilc_opt.io.load.load_log` and writes the selected trials with
    :func:`nnilc_opt.io.write_campaign` (temporary file in the
    output's folder, ``fsync``, ``os.replace``: a file already at ``--out`` is
    never left half-written). ``--out`` may not be an input (the log, the MAP
    file), and replaces only an earlier campaign log (:mod:`nnilc_opt.outputs`).
``nnilc-opt log validate LOG [--map MAP]``
    Reads every trial (partial ones included) and prints one line: trials,
    samples, channels.

Warnings of a mapped import (map constants no expression uses, file
variables no map entry names) go to stderr, one ``warning:`` line each.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["register"]


def _same_file(a: Path, b: Path) -> bool:
    if a.resolve() == b.resolve():
        return True
    try:
        return b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _warn(campaign) -> None:
    for w in campaign.import_warnings:
        print(f"warning: {w}", file=sys.stderr)


def _cmd_convert(args) -> int:
    from ..errors import ConfigError
    from ..io.load import load_log, select_trials, summary_line
    from ..io import write_campaign

    src, out = Path(args.input), Path(args.out)
    if _same_file(src, out):
        raise ConfigError(f"--out {str(out)!r} is the input file; give another output path "
                          "(convert never overwrites its input)")
    if out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a folder, expected a file path such as LOG.h5")
    if not out.parent.is_dir():
        raise ConfigError(f"--out {str(out)!r}: folder {str(out.parent)!r} does not exist")
    from ..outputs import Output, check_outputs

    inputs = {"IN": src, "--map": args.map}
    if src.is_dir():  # a folder of CSV trials: each is an input
        inputs.update({f"IN/{f.name}": f for f in sorted(src.glob("trial_*.csv"))})
    check_outputs([Output(out, "campaign-log", "--out")], inputs)
    full = load_log(src, args.map, include_partial=True)
    campaign = select_trials(full, args.trials, args.include_partial, file=str(src))
    _warn(campaign)
    left = [tr.index for tr in full.trials if not tr.complete and tr.index not in campaign.trial_indices]
    write_campaign(out, campaign)
    note = f"; partial trials left out: {left} (--include-partial keeps them)" if left and args.trials is None else ""
    print(f"wrote {summary_line(campaign, out)}{note}")
    return 0


def _cmd_validate(args) -> int:
    from ..io.load import load_log, summary_line

    campaign = load_log(args.log, args.map, include_partial=True)
    _warn(campaign)
    print(f"ok {summary_line(campaign, args.log)}")
    return 0


def _cmd_identify(args) -> int:
    from ..errors import ConfigError
    from ..rig.identify import IdentificationOptions, identify_main
    from ..io.load import requires_map

    for log, flag, given in ((args.log, "--map", args.map), (args.validate, "--validate-map", args.validate_map)):
        if log is not None and given is None and requires_map(log):
            raise ConfigError(f"{log!r} needs a MAP file saying which variables are which channels: give it "
                              f"with {flag} MAP (e.g. examples/emps_map.toml)")
    opts = IdentificationOptions(friction=args.friction)
    identify_main(args.log, args.map, json_out=args.json, validate_path=args.validate,
                  validate_map=args.validate_map, options=opts)
    return 0


def register(sub) -> None:
    """Add ``log convert`` and ``log validate`` to the ``nnilc-opt`` parser."""
    p = sub.add_parser("log", help="convert .mat / CSV rig logs to HDF5 campaign logs; validate logs")
    lsub = p.add_subparsers(dest="log_cmd", required=True)

    c = lsub.add_parser("convert", help="read a log (.mat / CSV with --map, or HDF5) and write an HDF5 campaign log")
    c.add_argument("input", metavar="IN")
    c.add_argument("--map", default=None, help="MAP.toml for .mat / foreign CSV input")
    c.add_argument("--out", required=True, metavar="LOG.h5")
    c.add_argument("--trials", default=None, metavar="SPEC", help="trial indices: '0-2', '1,3' (default: all complete)")
    c.add_argument("--include-partial", action="store_true", help="keep trials flagged complete = false")
    c.set_defaults(func=_cmd_convert)

    v = lsub.add_parser("validate", help="read and check a log; print trials, samples, channels")
    v.add_argument("log", metavar="LOG")
    v.add_argument("--map", default=None, help="MAP.toml for .mat / foreign CSV logs")
    v.set_defaults(func=_cmd_validate)

    p = sub.add_parser("identify", help="identify a rigid-body + friction model from a campaign log")
    p.add_argument("log")
    p.add_argument("--map", default=None, help="MAP.toml for .mat / CSV logs")
    p.add_argument("--json", action="store_true")
    p.add_argument("--friction", default="symmetric", choices=["symmetric", "asymmetric", "stribeck"])
    p.add_argument("--validate", default=None, help="second log for cross-validation")
    p.add_argument("--validate-map", default=None)
    p.set_defaults(func=_cmd_identify)
