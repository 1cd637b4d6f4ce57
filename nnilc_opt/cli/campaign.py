"""``nnilc-opt simulate | run | bench``: one trial of a preset, a configured campaign, the benchmarks."""

from __future__ import annotations

import sys
from pathlib import Path

from ..jsonout import dumps
from .types import duration_s, output_dir, seed


def _cmd_simulate(args) -> int:
    from ..plant import rig_preset
    from ..plotting import plot_trial
    from ..signals import Reference
    from ..sim import simulate_trial

    from ..atomic import atomic_write_text
    from ..outputs import Output, check_outputs

    if args.config is not None:  # the configuration's true plant ([plant], else [rig]) stands in for a rig
        from ..config.parse import load_rig

        if args.preset is not None or args.friction is not None:
            from ..errors import ConfigError

            raise ConfigError("--config: the rig is the configuration's; --preset and --friction are not allowed with it")
        plant = load_rig(args.config, "plant")
        rig = plant if args.architecture is None else plant.with_(architecture=args.architecture)
        name = Path(args.config).stem
    else:
        rig = rig_preset(args.preset or "voice-coil", args.friction, args.architecture or "serial")
        name = args.preset or "voice-coil"
    ref = Reference.parse(args.reference, args.duration)
    r = ref.samples(rig.ts)
    out = Path(args.out)
    outs = [Output(out / "metrics.json", "json", "--out"), Output(out / "trial.png", "figure", "--out")]
    if args.log is not None:
        outs.append(Output(Path(args.log), "campaign-log", "--log"))
    check_outputs(outs, {"--reference": ref.source if hasattr(ref, "source") else None, "--config": args.config})
    tr = simulate_trial(rig, r, seed=args.seed)
    out.mkdir(parents=True, exist_ok=True)
    if args.log is not None:
        _write_log(Path(args.log), tr, rig, ref.label, name)
    # peak velocity of the sine, m/s
    diag = rig.diagnostic(velocity_scale_m_s=2 * 3.141592653589793 * ref.frequency_hz * ref.amplitude_mm * 1e-3,
                          stroke_mm=ref.amplitude_mm)
    m = {
        "preset": name,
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
    atomic_write_text(out / "metrics.json", dumps(m, indent=2), what="--out")
    plot_trial(tr, out / "trial.png", title=f"{name} / {m['friction']}: {ref.label} (feedback only)", ts=rig.ts,
               limits=(rig.v_min, rig.v_max))
    print(dumps({k: m[k] for k in ("rmse_mm", "max_abs_command_V", "saturated_fraction")}))
    for w in diag.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _write_log(path: Path, trial, rig, label: str, name: str) -> None:
    """The feedback-only trial as a one-trial campaign log (HDF5), as a rig writes it (``docs/log-format.md``)."""
    from ..io import write_campaign
    from ..rig.identify.loop import trials_to_log

    write_campaign(path, trials_to_log([trial], rig, [label], name=f"simulated {name}"))


def _cmd_run(args) -> int:
    from ..config import load_config
    from ..run import run_config

    cfg = load_config(args.config)
    doc = run_config(cfg, args.out, quiet=args.quiet, resume=args.resume)
    summary = {k: v["mse_mm2"][-1] for k, v in doc["variants"].items()} if "variants" in doc else {doc["law"]: doc["mse_mm2"][-1]}
    print(dumps({"final_mse_mm2": summary, "out": str(args.out)}))
    return 0


def _cmd_bench(args) -> int:
    from ..benchmarks import run_benchmarks

    cases = run_benchmarks(quick=args.quick, only=args.only)
    if args.json:
        print(dumps(cases, indent=2))
    else:
        for c in cases:
            print(f"{c['name']:<48} n={c['n']:<6} {c['median_s'] * 1e3:10.3f} ms   vs {c['baseline']:<36}"
                  f" {c['baseline_median_s'] * 1e3:10.3f} ms   ratio {c['ratio']:.1f}x")
    return 0


def register(sub) -> None:
    """Add ``simulate``, ``run`` and ``bench``."""
    from ..friction import FRICTION_PRESETS
    from ..signals import REFERENCE_FORMS

    s = sub.add_parser("simulate", help="one feedback-only trial (u = 0) of a rig preset or of a configuration's "
                                        "plant on the nonlinear simulator")
    s.add_argument("--preset", default=None, help="rig preset: `voice-coil` (the paper's rig, the default) or `emps` (the EMPS benchmark rig); not with --config")
    s.add_argument("--config", default=None,
                   help="simulate this configuration's true plant ([plant], else [rig]: its controller, ts, limits)")
    s.add_argument("--log", default=None, metavar="LOG.h5",
                   help="also write the trial as a campaign log (HDF5), as a rig logs it: input of identify and "
                        "commission")
    s.add_argument("--friction", default=None,
                   help=f"friction preset of the simulated plant: {', '.join(f'`{k}`' for k in sorted(FRICTION_PRESETS))} "
                        "(default: the preset's own: `default`, the calibrated LuGre, on voice-coil; the identified "
                        "static friction on emps)")
    s.add_argument("--architecture", default=None, choices=["serial", "parallel"],
                   help="where the learned signal enters (no learning runs here: it fixes the loop); default: serial, or the "
                        "configuration's")
    forms = [f for f in REFERENCE_FORMS if not f.startswith("csv:")]  # Reference.parse: no sampled references
    s.add_argument("--reference", default="sine:0.5:20",
                   help=f"reference (mm, Hz, s), one of {', '.join(f'`{f}`' for f in forms)} (`docs/config.md`; a `csv:` reference "
                        "needs a run configuration)")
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
