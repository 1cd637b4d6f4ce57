"""``nnilc-opt rig run`` and ``nnilc-opt rig emulate``: a campaign on a serial rig, and an emulated rig on a
pseudo-terminal (see :mod:`nnilc_opt.rig.serial` and ``docs/rig-protocol.md``)."""

from __future__ import annotations

from ..jsonout import dumps
import sys


def _cmd_run(args) -> int:
    from ..config import load_config
    from ..errors import ConfigError
    from ..rig.serial.runner import LinkSettings, port_from_file, run_rig_campaign

    if not (args.port_wait >= 0 and args.port_wait <= 3600):
        raise ConfigError(f"--port-wait: expected a number of seconds in [0, 3600], got {args.port_wait!r}")
    cfg = load_config(args.config)
    st = LinkSettings(timeout_s=args.timeout, max_lag_s=args.max_lag)
    port = args.port if args.port is not None else port_from_file(args.port_file, args.port_wait)
    doc = run_rig_campaign(cfg, port, args.out, trials=args.trials, variant=args.variant, settings=st,
                           allow_violation=args.allow_violation, quiet=args.quiet, resume=args.resume,
                           port_wait_s=args.port_wait)
    print(dumps({"final_mse_mm2": doc["mse_mm2"][-1], "trials": doc["trials"], "out": str(args.out)}))
    return 0


def _cmd_emulate(args) -> int:
    import os
    import signal
    import threading

    from ..atomic import atomic_write_text
    from ..errors import ConfigError
    from ..plant import rig_preset
    from ..rig.serial.emulator import FaultPlan, RigEmulator, open_pty
    from ..rig.serial.protocol import PROTOCOL_VERSION

    if args.config is not None:
        from ..config import load_config

        cfg = load_config(args.config)
        rig, seed = cfg.plant, cfg.seed if args.seed is None else args.seed
    else:
        rig, seed = rig_preset(), 0 if args.seed is None else args.seed
    if args.speed < 0:
        raise ConfigError(f"--speed: expected a number >= 0, got {args.speed!r}")
    from ..outputs import Output, check_outputs

    check_outputs([Output(args.port_file, "port-file", "--port-file")]
                  + ([Output(args.state_file, "json", "--state-file")] if args.state_file else []),
                  {"--config": args.config})
    fault = FaultPlan(kind=args.fault, trial=args.fault_trial, frame=args.fault_frame, delay_s=args.delay_s,
                      link_bytes_per_s=args.link_bytes_per_s)
    emu = RigEmulator(rig, seed=seed, speed=args.speed, fault=fault, state_file=args.state_file)
    master, slave, path = open_pty()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    # the port file is written atomically once the pty is open (raw): a client that reads it can open the
    # port at once (what it sends before serve() starts reading waits in the pty); removed again at exit
    atomic_write_text(args.port_file, path + "\n", what="--port-file")
    print(f"[rig emulate] serving protocol v{PROTOCOL_VERSION} on {path} (speed {args.speed:g}, fault {args.fault})", file=sys.stderr)
    try:
        why = emu.serve(master, stop)
    finally:
        try:
            if open(args.port_file, encoding="utf-8").read().strip() == path:
                os.unlink(args.port_file)
        except OSError:
            pass
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass
    print(f"[rig emulate] {why}", file=sys.stderr)
    return 3 if why.startswith("died") else 0


def fw_config_c(rig, name: str = "my rig") -> str:
    """The firmware's ``fw_config_t`` (``firmware/app/trial.h``) for ``rig``, as a C99 initializer: what
    its RIG_INFO must report for ``nnilc-opt rig run`` to accept it (doubles printed exactly, ``%.17g``)."""
    from ..rig.serial.emulator import controller_flat, u_abs_max_for
    from ..rig.serial.protocol import INTEGRATOR_NONE, controller_matrices

    n, flat, integ = controller_flat(rig.controller)
    m = controller_matrices(n, flat)

    def f(x):
        return repr(float(x))

    def vec(a):
        return "{" + ", ".join(f(x) for x in a) + "}"

    ac = "{" + ", ".join(vec(row) for row in m["Ac"]) + "}"
    integ_c = "FW_NO_INTEGRATOR" if integ == INTEGRATOR_NONE else str(integ)
    return (f"/* {rig.controller.name}: {rig.controller.description or 'the configuration controller'} */\n"
            f"static const fw_config_t RIG = {{\n"
            f"    .ts = {f(rig.ts)}, .v_min = {f(rig.v_min)}, .v_max = {f(rig.v_max)},\n"
            f"    .stroke_mm = {f(rig.sensor.stroke_mm)}, .u_abs_max = {f(u_abs_max_for(rig))},\n"
            f"    .architecture = {0 if rig.architecture == 'serial' else 1}, /* {rig.architecture} */\n"
            f"    .n_c = {n}, .Ac = {ac},\n"
            f"    .Br = {vec(m['Br'])}, .By = {vec(m['By'])}, .Cc = {vec(m['Cc'])},\n"
            f"    .Dr = {f(m['Dr'][0])}, .Dy = {f(m['Dy'][0])}, .integrator = {integ_c},\n"
            f"    .name = {dumps(name)},\n"
            f"}};\n")


def _cmd_info(args) -> int:
    from ..config import load_config
    from ..rig.serial.emulator import rig_info_for

    cfg = load_config(args.config)
    if args.c:
        sys.stdout.write(fw_config_c(cfg.model))
        return 0
    info = rig_info_for(cfg.model, cfg.N, 1.0, name="")
    m = info.controller_matrices()
    doc = {"version": info.version, "architecture": cfg.model.architecture, "ts": info.ts, "v_min": info.v_min,
           "v_max": info.v_max, "stroke_mm": info.stroke_mm, "u_abs_max": info.u_abs_max, "n_max_at_least": cfg.N,
           "n_c": info.n_c,
           "controller": {k: (float(v[0]) if k in ("Dr", "Dy") else v.tolist()) for k, v in m.items()},
           "integrator": None if info.integrator == 0xFF else info.integrator}
    print(dumps(doc, indent=2))
    return 0


def register(sub) -> None:
    """Add ``rig run`` and ``rig emulate`` to the ``nnilc-opt`` parser."""
    from .types import output_dir, seed
    from ..rig.serial.emulator import FAULT_KINDS

    p = sub.add_parser("rig", help="drive a rig over the serial protocol (run), emulate one on a pty (emulate), "
                                   "or print what a rig must report (info)")
    rs = p.add_subparsers(dest="rig_cmd", required=True)

    r = rs.add_parser("run", help="run a campaign on a serial rig: session, uploads, checks, log trial by trial")
    r.add_argument("config", help="TOML run configuration (`docs/config.md`); the rig must match its [rig] table")
    where = r.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="serial port of the rig (e.g. /dev/ttyACM0, or the emulator's pty)")
    where.add_argument("--port-file", metavar="FILE",
                       help="file naming the port (as `rig emulate --port-file FILE` writes it); waited for")
    r.add_argument("--port-wait", type=float, default=10.0, metavar="S",
                   help="longest wait for a --port (or --port-file and the port it names) that does not exist yet (s)")
    r.add_argument("--trials", type=int, default=None, help="number of trials (default: the [task] schedule's)")
    r.add_argument("--out", required=True, type=output_dir,
                   help="run folder: run.json, journal/, the campaign log VARIANT.h5, metrics.json (stop.json on a stop)")
    r.add_argument("--variant", default=None, help="variant of the configuration to run (default: the first)")
    r.add_argument("--timeout", type=float, default=2.0, metavar="S",
                   help="longest silence of the rig while an answer or a sample frame is due (s)")
    r.add_argument("--max-lag", type=float, default=0.25, metavar="S",
                   help="largest lag of the sample stream behind the rig's clock before the link counts as too slow (s)")
    r.add_argument("--allow-violation", action="store_true",
                   help="upload a table whose predicted command leaves the limits (never a non-finite one)")
    r.add_argument("--quiet", action="store_true", help="do not print one line per trial")
    r.add_argument("--resume", action="store_true",
                   help="continue the stopped or killed run in --out from its last completed trial")
    r.set_defaults(func=_cmd_run)

    i = rs.add_parser("info", help="print the RIG_INFO a rig must report for this configuration (JSON, or --c)")
    i.add_argument("config", help="TOML run configuration")
    i.add_argument("--c", action="store_true",
                   help="print the firmware's fw_config_t (firmware/app/trial.h) as a C initializer instead")
    i.set_defaults(func=_cmd_info)

    e = rs.add_parser("emulate", help="serve the rig protocol on a pseudo-terminal, running the nonlinear simulator")
    e.add_argument("--port-file", required=True, help="file the pty's path is written to once the rig is ready")
    e.add_argument("--config", default=None, help="TOML configuration whose plant is emulated (default: the voice coil)")
    e.add_argument("--speed", type=float, default=1.0,
                   help="pace of the sample stream against real time (0: as fast as possible)")
    e.add_argument("--seed", type=seed, default=None, help="noise seed of trial 0 (default: the configuration's seed)")
    e.add_argument("--state-file", default=None, help="JSON file rewritten on every state change (what the rig holds)")
    e.add_argument("--fault", default="none", choices=FAULT_KINDS, help="fault to inject (once)")
    e.add_argument("--fault-trial", type=int, default=1, help="trial (or the upload before it) the fault hits")
    e.add_argument("--fault-frame", type=int, default=3, help="SAMPLES frame or table chunk the fault hits")
    e.add_argument("--delay-s", type=float, default=1.0, help="delay of the delayed frame / silence of the timeout (s)")
    e.add_argument("--link-bytes-per-s", type=float, default=20000.0,
                   help="throughput of the slow link (bytes per real second)")
    e.set_defaults(func=_cmd_emulate)
