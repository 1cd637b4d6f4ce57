"""``nnilc-opt session ...`` and ``nnilc-opt replay``: the real-rig path (see :mod:`nnilc_opt.rig.session_io`)."""

from __future__ import annotations

from ..jsonout import dumps


def _check(args):
    from ..rig.session_io import LogCheck

    return LogCheck(consistency_tol_V=args.consistency_tol)


def _print(doc) -> int:
    print(dumps(doc, indent=2))
    return 0


def _cmd_init(args) -> int:
    from ..rig.session_io import session_init

    return _print(session_init(args.config, args.session, args.out, variant=args.variant, force=args.force))


def _cmd_next(args) -> int:
    from ..rig.session_io import session_next

    return _print(session_next(args.log, args.session, args.out, config_path=args.config, variant=args.variant,
                               map_path=args.map, allow_violation=args.allow_violation, check=_check(args)))


def _cmd_emulate(args) -> int:
    from ..rig.session_io import emulate_trial

    return _print(emulate_trial(args.session, args.signal, args.log, config_path=args.config))


def _cmd_show(args) -> int:
    from ..session import read_session_file

    st = read_session_file(args.session)
    ws = st["workspace"]
    doc = {"next_trial": st["j"], "awaiting_log": st["issued"], "reference": st["label"], "holding": st["holding"],
           "seeded": st["seeded"], "seeder": st["seeder_identity"],
           "mse_mm2_segment": st["seg_mse"], "max_abs_command_V_segment": st["seg_vmax"],
           "workspace": {k: v for k, v in ws.items() if isinstance(v, (int, float, str, bool, type(None)))}}
    return _print(doc)


def _cmd_replay(args) -> int:
    from ..rig.session_io import replay_once

    if args.session:  # with a session, replay is `session next`
        return _cmd_next(args)
    return _print(replay_once(args.log, args.config, args.out, variant=args.variant, map_path=args.map,
                              allow_violation=args.allow_violation, check=_check(args), trials=args.trials,
                              include_partial=args.include_partial))


def _log_opts(p) -> None:
    p.add_argument("--map", default=None, help="MAP.toml for a .mat or CSV log")
    p.add_argument("--variant", default=None)
    p.add_argument("--allow-violation", action="store_true",
                   help="write a table whose predicted command leaves the limits (never a non-finite one)")
    p.add_argument("--consistency-tol", type=float, default=None, metavar="V",
                   help="largest logged-vs-controller command difference accepted (default 0.2%% of the command span)")


def register(sub) -> None:
    """Add ``session`` and ``replay`` to the ``nnilc-opt`` parser."""
    s = sub.add_parser("session", help="a persistent ILC session across real trials (init, next, emulate-trial, show)")
    ss = s.add_subparsers(dest="session_cmd", required=True)
    p = ss.add_parser("init", help="start a session: writes the first trial's learned signal and the session file")
    p.add_argument("config")
    p.add_argument("--session", required=True, help="session state file (written atomically after every trial)")
    p.add_argument("--out", required=True, help="CSV of the learned signal to load into the rig (+ .json sidecar)")
    p.add_argument("--variant", default=None)
    p.add_argument("--force", action="store_true", help="overwrite an existing session file")
    p.set_defaults(func=_cmd_init)

    p = ss.add_parser("next", help="observe the logged trial the session issued; write the next learned signal")
    p.add_argument("log")
    p.add_argument("--session", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--config", default=None, help="default: the configuration the session was started with")
    _log_opts(p)
    p.set_defaults(func=_cmd_next)

    p = ss.add_parser("emulate-trial", help="run the issued trial on the simulator (as if it were the rig); append it to LOG")
    p.add_argument("--session", required=True)
    p.add_argument("--signal", required=True, help="the CSV written by 'session init' or 'session next'")
    p.add_argument("--log", required=True, help="HDF5 campaign log to append the trial to")
    p.add_argument("--config", default=None)
    p.set_defaults(func=_cmd_emulate)

    p = ss.add_parser("show", help="print the session state (trial, margin, guards)")
    p.add_argument("--session", required=True)
    p.set_defaults(func=_cmd_show)

    p = sub.add_parser("replay", help="next trial's learned signal from a logged trial (with --session: continues it)")
    p.add_argument("log")
    p.add_argument("--config", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--session", default=None, help="continue this session (see 'nnilc-opt session')")
    p.add_argument("--trials", default=None, metavar="SPEC",
                   help="trials of the log to consider, e.g. 0-2 or 1,3 (the last selected one is replayed)")
    p.add_argument("--include-partial", action="store_true", help="allow partial trials in the selection")
    _log_opts(p)
    p.set_defaults(func=_cmd_replay)
