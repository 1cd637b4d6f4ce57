"""Run a configuration: every variant on the task, metrics.json and figures."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .config import RunConfig
from .loop import SimulatedPlant, run_campaign
from .signals import Campaign

__all__ = ["run_config", "run_variant"]


def run_variant(cfg: RunConfig, variant, seeder=None, progress=None) -> Campaign:
    """Run one variant of ``cfg`` on the nonlinear simulated plant."""
    return run_campaign(variant.law, cfg.model, SimulatedPlant(cfg.plant), cfg.schedule, seed=cfg.seed,
                        filter=variant.filter, seeder=seeder, on_reference_change=variant.on_reference_change,
                        progress=progress, label=variant.name)


def _changes(cfg: RunConfig) -> list[int]:
    out, k = [], 0
    for _, n in cfg.schedule.segments[:-1]:
        k += n
        out.append(k)
    return out


def run_config(cfg: RunConfig, out: str | Path, quiet: bool = False, seeders: dict | None = None) -> dict:
    """Run every variant of ``cfg``; write ``out/metrics.json`` and figures; return the metrics."""
    from .errors import ConfigError
    from .plotting import plot_mse, plot_trial

    if cfg.schedule is None:
        raise ConfigError(f"{cfg.path}: missing [task] table: nothing to run")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    nn_info = None
    if seeders is None and any(v.seeding for v in cfg.variants):
        from .nn_workflow import build_seeders, obtain_effort_model, parse_nn

        spec = parse_nn(cfg)
        if spec is None:
            raise ConfigError(f"{cfg.path}: a variant has a seeding table but there is no [nn] table")
        if not quiet:
            print(f"[nn] obtaining the effort network ({'training on ' + str(len(spec.references)) + ' references' if spec.train_law else spec.model})",
                  file=sys.stderr)
        effort, nn_info = obtain_effort_model(cfg, spec, base_dir=Path(cfg.path).parent)
        effort.save(out / "effort_model.nnilc")
        seeders = build_seeders(cfg, effort)
    for v in cfg.variants:
        def prog(j, rec, name=v.name):
            if not quiet:
                print(f"[{name}] trial {j + 1}/{cfg.schedule.trials}: MSE {rec.mse_mm2:.4g} mm², "
                      f"max|v| {rec.trial.max_abs_command_V:.3f} V, {rec.status}", file=sys.stderr)
        seeder = (seeders or {}).get(v.name)
        camp = run_variant(cfg, v, seeder=seeder, progress=prog)
        results[v.name] = camp
        from .rig.logformat import write_campaign
        from .rig.next_trial import campaign_to_log

        write_campaign(out / f"{v.name}.h5", campaign_to_log(camp, cfg.plant, name=v.name))
        plot_trial(camp.records[-1].trial, out / f"{v.name}_last_trial.png", title=f"{v.name}: trial {camp.trials}",
                   ts=cfg.model.ts, limits=(cfg.plant.v_min, cfg.plant.v_max))
    plot_mse({k: c.series("mse_mm2") for k, c in results.items()}, out / "mse.png", changes=_changes(cfg),
             title="MSE per trial")
    metrics = {k: c.metrics() for k, c in results.items()}
    if cfg.single:
        doc = dict(next(iter(metrics.values())))
    else:
        doc = {"variants": metrics, "trials": cfg.schedule.trials}
    doc["config"] = cfg.path
    if nn_info is not None:
        doc["nn"] = nn_info
    doc["reference_changes_after_trial"] = _changes(cfg)
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    return doc
