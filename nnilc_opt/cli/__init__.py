"""The ``nnilc-opt`` command."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from .errors import NnilcError

__all__ = ["main", "output_dir", "seed", "duration_s"]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, ``PROG: error: MESSAGE``, exit status 2."""

    def error(self, message):  # noqa: D102 - argparse API
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see {self.prog} --help)\n")


def _one_line(text) -> str:
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def output_dir(text: str) -> str:
    """Argument type of an output directory: it exists as a directory or can be created, and is writable.

    Checked before any work is done, without creating anything: the path must not be an existing
    file, no component of it may be a file, and the nearest existing ancestor must be a writable
    directory.
    """
    if not text:
        raise argparse.ArgumentTypeError("expected a directory path, got ''")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} exists and is not a directory")
    anc = p
    while not anc.exists():
        if anc.parent == anc:
            break
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: the path component {str(anc)!r} is a file, not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        what = "is not writable" if anc == p else f"cannot be created: {str(anc)!r} is not writable"
        raise argparse.ArgumentTypeError(f"{text!r} {what}")
    return text


def seed(text: str) -> int:
    """Argument type of a seed: an integer in [0, 2**32)."""
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 4294967295], got {text!r}") from None
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 4294967295], got {text!r}")
    return v


def duration_s(text: str) -> float:
    """Argument type of a trial duration in s: finite, > 0, at most the configuration's limit."""
    from .config import N_MAX

    hi = N_MAX * 1e-3
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and 0 < v <= hi):
        raise argparse.ArgumentTypeError(f"expected a number of seconds in (0, {hi:g}] (at most {N_MAX} samples at "
                                         f"1 kHz), got {text!r}")
    return v


def _cmd_simulate(args) -> int:
    from .plant import rig_preset
    from .plotting import plot_trial
    from .signals import Reference
    from .sim import simulate_trial

    rig = rig_preset(args.preset, args.friction, args.architecture)
    ref = Reference.parse(args.reference, args.duration)
    r = ref.samples(rig.ts)
    tr = simulate_trial(rig, r, seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # peak velocity of the sine, m/s
    diag = rig.diagnostic(velocity_scale_m_s=2 * 3.141592653589793 * ref.frequency_hz * ref.amplitude_mm * 1e-3,
                          stroke_mm=ref.amplitude_mm)
    m = {
        "preset": args.preset,
        "friction": rig.friction.kind if args.friction is None else args.friction,
        "architecture": rig.architecture,
        "reference": ref.label,
        "rmse_mm": tr.rmse_mm,
        "mse_mm2": tr.mse_mm2,
        "max_abs_command_V": tr.max_abs_command_V,
        "max_abs_applied_command_V": float(abs(tr.v_applied).max()),
        "saturated_fraction": tr.saturated_fraction,
        "position_range_mm": float(tr.y_true.max() - tr.y_true.min()),
        "sim_time_s": tr.meta["sim_time_s"],
        "friction_diagnostic": diag.to_dict(),
    }
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    plot_trial(tr, out / "trial.png", title=f"{args.preset} / {m['friction']}: {ref.label} (PI only)", ts=rig.ts,
               limits=(rig.v_min, rig.v_max))
    print(json.dumps({k: m[k] for k in ("rmse_mm", "max_abs_command_V", "saturated_fraction")}))
    for w in diag.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _cmd_run(args) -> int:
    from .config import load_config
    from .run import run_config

    cfg = load_config(args.config)
    doc = run_config(cfg, args.out, quiet=args.quiet, resume=args.resume)
    summary = {k: v["mse_mm2"][-1] for k, v in doc["variants"].items()} if "variants" in doc else {doc["law"]: doc["mse_mm2"][-1]}
    print(json.dumps({"final_mse_mm2": summary, "out": str(args.out)}))
    return 0


def _cmd_bench(args) -> int:
    from .benchmarks import run_benchmarks

    cases = run_benchmarks(quick=args.quick, only=args.only)
    if args.json:
        print(json.dumps(cases, indent=2))
    else:
        for c in cases:
            print(f"{c['name']:<48} n={c['n']:<6} {c['median_s'] * 1e3:10.3f} ms   vs {c['baseline']:<36}"
                  f" {c['baseline_median_s'] * 1e3:10.3f} ms   ratio {c['ratio']:.1f}x")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="nnilc-opt", description="Neural-network-augmented, optimization-centric ILC.")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("simulate", help="one PI-only trial of a rig preset on the nonlinear simulator")
    s.add_argument("--preset", default="voice-coil")
    s.add_argument("--friction", default=None, help="none | paper-table1 | default | static")
    s.add_argument("--architecture", default="serial", choices=["serial", "parallel"])
    s.add_argument("--reference", default="sine:0.5:20", help="sine:FREQ_HZ:AMP_MM")
    s.add_argument("--duration", type=duration_s, default=6.0)
    s.add_argument("--seed", type=seed, default=0)
    s.add_argument("--out", required=True, type=output_dir)
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("run", help="run a TOML configuration (every variant) and write metrics.json")
    r.add_argument("config")
    r.add_argument("--out", required=True, type=output_dir)
    r.add_argument("--quiet", action="store_true")
    r.add_argument("--resume", action="store_true", help="continue the killed (incomplete) run in --out")
    r.set_defaults(func=_cmd_run)

    b = sub.add_parser("bench", help="benchmarks, each with its ratio against a baseline measured in the same run")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.add_argument("--only", default=None, help="run only benchmarks whose name contains this text")
    b.set_defaults(func=_cmd_bench)

    _extra_commands(sub)
    return p


def _extra_commands(sub) -> None:
    """Commands whose modules are imported lazily (stability, NN, rig logs, reproduction)."""
    from . import cli_extra, cli_log, cli_rig, cli_session, cli_sweep

    cli_extra.register(sub)
    cli_log.register(sub)
    cli_session.register(sub)
    cli_rig.register(sub)
    cli_sweep.register(sub)


def main(argv=None) -> int:
    """Run ``nnilc-opt``; every expected error is one line ``nnilc-opt CMD: error: ...`` and exit status 2.

    Expected errors: bad input (every :class:`~nnilc_opt.errors.NnilcError`), bad arguments (argparse),
    and operating-system errors on a named file (an unreadable input, an unwritable output). Any other
    exception is a bug and keeps its traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # the reader of our output went away (``nnilc-opt session show | head``): not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except NnilcError as exc:
        print(f"nnilc-opt {args.cmd}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.filename is None:
            raise
        names = exc.filename if exc.filename2 is None else f"{exc.filename} -> {exc.filename2}"
        print(f"nnilc-opt {args.cmd}: error: {names}: {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
