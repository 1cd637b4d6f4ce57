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


_EMPS_FRICTION = ("symmetric", "asymmetric", "stribeck")
_LOOP_FRICTION = ("none", "offset", "coulomb", "static", "stribeck")


def _cmd_identify(args) -> int:
    from ..errors import ConfigError
    from ..io.load import requires_map

    if args.config is not None:
        return _cmd_identify_loop(args)
    from ..rig.identify import IdentificationOptions, identify_main

    if len(args.log) != 1:
        raise ConfigError(f"identify: the EMPS path (no --config) takes one LOG, got {len(args.log)}; give "
                          "--config BASE to identify a loop from several logs")
    for flag in ("--out", "--plot"):
        if getattr(args, flag[2:]) is not None:
            raise ConfigError(f"{flag}: needs --config BASE (the loop identification); the EMPS path prints only")
    log = args.log[0]
    friction = args.friction or "symmetric"
    if friction not in _EMPS_FRICTION:
        raise ConfigError(f"--friction: {friction!r} is a loop-identification model (with --config); the EMPS path "
                          f"takes one of {list(_EMPS_FRICTION)}")
    for lg, flag, given in ((log, "--map", args.map), (args.validate, "--validate-map", args.validate_map)):
        if lg is not None and given is None and requires_map(lg):
            raise ConfigError(f"{lg!r} needs a MAP file saying which variables are which channels: give it "
                              f"with {flag} MAP (e.g. examples/emps_map.toml)")
    opts = IdentificationOptions(friction=friction)
    identify_main(log, args.map, json_out=args.json, validate_path=args.validate,
                  validate_map=args.validate_map, options=opts)
    return 0


def _base_rig(path: str):
    """The ``[rig]`` table of the configuration file ``path`` as a Rig (no [law] or [task] needed)."""
    from ..config.parse import load_rig

    return load_rig(path, "rig")


def _cmd_identify_loop(args) -> int:
    from ..errors import ConfigError
    from ..io.load import load_log, requires_map
    from ..jsonout import dumps
    from ..outputs import Output, check_outputs
    from ..rig.identify.loop import identify_loop

    friction = args.friction or "static"
    if friction not in _LOOP_FRICTION:
        raise ConfigError(f"--friction: {friction!r} is an EMPS model (without --config); with --config give one "
                          f"of {list(_LOOP_FRICTION)}")
    if args.validate is not None:
        raise ConfigError("--validate: the EMPS path only (without --config)")
    inputs: dict = {"--config": args.config, "--map": args.map}
    inputs.update({f"LOG {lg}": lg for lg in args.log})
    outs = []
    if args.out is not None:
        outs.append(Output(Path(args.out), "config", "--out"))
    if args.plot is not None:
        outs.append(Output(Path(args.plot) / "identify_frf.png", "figure", "--plot"))
    check_outputs(outs, inputs)
    for lg in args.log:
        if args.map is None and requires_map(lg):
            raise ConfigError(f"{lg!r} needs a MAP file saying which variables are which channels: give it with "
                              "--map MAP")
    rig = _base_rig(args.config)
    logs = []
    for lg in args.log:
        c = load_log(lg, args.map)
        _warn(c)
        logs.append(c)
    res = identify_loop(logs, rig, friction=friction)
    toml_text = res.rig_toml()
    written = []
    if args.out is not None:
        from ..atomic import atomic_write_text

        atomic_write_text(Path(args.out), toml_text)
        written.append(str(args.out))
    if args.plot is not None:
        if res.frf is None:
            print("warning: --plot: no periodic trial (e.g. a multisine reference) in the logs: no frequency "
                  "response to plot", file=sys.stderr)
        else:
            from ..rig.identify.frf import plot_frf

            Path(args.plot).mkdir(parents=True, exist_ok=True)
            written.append(str(plot_frf(res.frf, Path(args.plot) / "identify_frf.png", model=res.rig.plant())))
    if args.json:
        doc = res.to_json_dict()
        doc["logs"] = [str(x) for x in args.log]
        doc["config"] = str(args.config)
        doc["written"] = written
        print(dumps(doc, indent=2, sort_keys=False))
    else:
        print(res.summary())
        print()
        print(toml_text, end="")
        for w in written:
            print(f"wrote {w}")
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

    p = sub.add_parser("identify", help="identify a rigid-body + friction model from campaign logs (the EMPS cascade "
                                        "with --map, any known controller with --config BASE)")
    p.add_argument("log", nargs="+", metavar="LOG", help="campaign log(s); several only with --config")
    p.add_argument("--config", default=None, metavar="BASE",
                   help="base configuration: its [rig] gives ts, the controller, series dynamics, delay and gain; "
                        "identifies the loop (docs/identification.md, 'The common lab loop')")
    p.add_argument("--map", default=None, help="MAP.toml for .mat / CSV logs")
    p.add_argument("--json", action="store_true")
    p.add_argument("--friction", default=None, choices=sorted(set(_EMPS_FRICTION) | set(_LOOP_FRICTION)),
                   help="EMPS path: symmetric (default), asymmetric, stribeck; with --config: none, offset, coulomb, "
                        "static (default), stribeck")
    p.add_argument("--out", default=None, metavar="FILE.toml", help="with --config: write the identified [rig] table")
    p.add_argument("--plot", default=None, metavar="DIR",
                   help="with --config: write DIR/identify_frf.png (measured frequency response, band, model)")
    p.add_argument("--validate", default=None, help="second log for cross-validation (EMPS path)")
    p.add_argument("--validate-map", default=None)
    p.set_defaults(func=_cmd_identify)
