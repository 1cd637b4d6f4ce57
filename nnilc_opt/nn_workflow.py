"""The ``[nn]`` table of a configuration: obtain an effort network and the per-variant seeders.

```toml
[nn]
model = "effort.nnilc"            # load a trained model, or train one:
train_law = { type = "plant-inversion", beta = 0.8, q = { type = "butterworth", order = 4, cutoff_hz = 70.0 } }
train_frequencies_hz = { start = 0.5, stop = 0.9, count = 30 }   # or train_references = ["sine:0.5:20", ...]
train_amplitude_mm = 20.0
train_trials = 15                 # trials to convergence per training reference
epochs = 100                      # NNSettings fields: epochs, batch_size, learning_rate, seed,
third_activation = "relu"         #   third_activation, features, hidden, v_smooth_mm_s, num_threads

[variants.NAME.seeding]
mode = "linear+nn"                # "linear+nn" (paper), "linear" (ablation), "nn", "zero"
online = false                    # fine-tune at every reference change
online_epochs = 20
online_time_budget_s = 5.0
```

Torch is imported (through :mod:`nnilc_opt.nn`) only when a network is trained or loaded.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import RunConfig, build_law, load_config
from .errors import ConfigError
from .loop import SimulatedPlant
from .signals import Reference

__all__ = ["NNSpec", "parse_nn", "obtain_effort_model", "build_seeders", "train_main", "training_references"]

_NN_SETTINGS = {"epochs", "batch_size", "learning_rate", "seed", "third_activation", "features", "hidden",
                "v_smooth_mm_s", "num_threads"}
_KEYS = {"model", "train_law", "train_frequencies_hz", "train_references", "train_amplitude_mm", "train_trials",
         "exclude_frequencies_hz", "exclude_width_hz"} | _NN_SETTINGS
_SEED_KEYS = {"mode", "online", "online_epochs", "online_time_budget_s"}


@dataclass(frozen=True, eq=False)
class NNSpec:
    model: str | None
    train_law: dict | None
    references: tuple
    trials: int
    settings: dict = field(default_factory=dict)


def training_references(spec: dict, duration_s: float) -> tuple[Reference, ...]:
    """The training references of an ``[nn]`` table (sines), optionally with excluded bands."""
    amp = float(spec.get("train_amplitude_mm", 20.0))
    if "train_references" in spec:
        refs = [Reference.parse(s, duration_s) for s in spec["train_references"]]
    else:
        f = spec.get("train_frequencies_hz", {"start": 0.5, "stop": 0.9, "count": 30})
        try:
            freqs = np.linspace(float(f["start"]), float(f["stop"]), int(f["count"]))
        except (KeyError, TypeError) as exc:
            raise ConfigError("nn.train_frequencies_hz: expected {start, stop, count}") from exc
        excl = [float(x) for x in spec.get("exclude_frequencies_hz", [])]
        w = float(spec.get("exclude_width_hz", 0.0))
        freqs = [fr for fr in freqs if all(abs(fr - x) > w for x in excl)]
        refs = [Reference(frequency_hz=float(round(fr, 6)), amplitude_mm=amp, duration_s=duration_s) for fr in freqs]
    if not refs:
        raise ConfigError("nn: no training references left")
    return tuple(refs)


def parse_nn(cfg: RunConfig) -> NNSpec | None:
    raw = cfg.raw.get("nn")
    if raw is None:
        return None
    unknown = set(raw) - _KEYS
    if unknown:
        raise ConfigError(f"nn: unknown key(s) {sorted(unknown)}; expected some of {sorted(_KEYS)}")
    if "model" not in raw and "train_law" not in raw:
        raise ConfigError("nn: give either 'model' (a saved effort model) or 'train_law' (train one)")
    dur = cfg.schedule.segments[0][0].duration_s if cfg.schedule is not None else 6.0
    settings = {k: (tuple(v) if isinstance(v, list) else v) for k, v in raw.items() if k in _NN_SETTINGS}
    refs = training_references(raw, dur) if "train_law" in raw else ()
    return NNSpec(raw.get("model"), raw.get("train_law"), refs, int(raw.get("train_trials", 15)), settings)


def obtain_effort_model(cfg: RunConfig, spec: NNSpec, base_dir: Path | None = None, progress=None):
    """Load or train the effort network of ``spec``; returns ``(model, info)``."""
    from . import nn
    from .augment import converged_efforts, train_effort_model

    if spec.model is not None and spec.train_law is None:
        p = Path(spec.model)
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        m = nn.TrainedEffortModel.load(p)
        return m, {"source": str(p)}
    law = build_law(spec.train_law, cfg.model.ts, "nn.train_law")
    t0 = time.perf_counter()
    eff = converged_efforts(law, cfg.model, SimulatedPlant(cfg.plant), spec.references, trials=spec.trials,
                            seed=cfg.seed + 7919)
    t1 = time.perf_counter()
    R = [ref.samples(cfg.model.ts) for ref in spec.references]
    settings = nn.NNSettings(**spec.settings)
    m = train_effort_model(cfg.model, R, eff, settings)
    t2 = time.perf_counter()
    info = {"source": "trained", "references": [r.label for r in spec.references], "convergence_s": t1 - t0,
            "training_s": t2 - t1, "settings": settings.to_dict()}
    return m, info


def build_seeders(cfg: RunConfig, effort_model) -> dict:
    """A seeder per variant that has a ``seeding`` table (see the module docstring)."""
    from .augment import NNSeeder, OnlineNNSeeder

    out = {}
    for v in cfg.variants:
        s = v.seeding
        if not s:
            continue
        unknown = set(s) - _SEED_KEYS
        if unknown:
            raise ConfigError(f"variants.{v.name}.seeding: unknown key(s) {sorted(unknown)}; expected some of {sorted(_SEED_KEYS)}")
        mode = s.get("mode", "linear+nn")
        if s.get("online", False):
            out[v.name] = OnlineNNSeeder(cfg.model, effort_model, mode, epochs=int(s.get("online_epochs", 20)),
                                         time_budget_s=float(s.get("online_time_budget_s", 5.0)))
        else:
            out[v.name] = NNSeeder(cfg.model, effort_model, mode)
    return out


def train_main(config_path, out) -> dict:
    """CLI body of ``nnilc-opt train-nn``: train, save ``out/effort_model.nnilc`` and a summary."""
    from .augment import split_efforts

    cfg = load_config(config_path)
    spec = parse_nn(cfg)
    if spec is None or spec.train_law is None:
        raise ConfigError(f"{config_path}: needs an [nn] table with 'train_law' to train a network")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model, info = obtain_effort_model(cfg, spec)
    path = out / "effort_model.nnilc"
    model.save(path)
    run = model.training.runs[-1]
    doc = {"model": str(path), **info, "final_loss": getattr(run, "final_loss", None),
           "epochs": getattr(run, "epochs_completed", None)}
    (out / "training.json").write_text(json.dumps(doc, indent=2, default=str))
    return doc
