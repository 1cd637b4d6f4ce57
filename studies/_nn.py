"""The effort networks the studies share, made once per ``reproduce`` run through its
:class:`~nnilc_opt.studycache.StudyCache` (in memory and on disk, so studies in other processes find them)."""

from __future__ import annotations

import json
from pathlib import Path


def effort_model(cfg, spec, cache=None):
    """``obtain_effort_model(cfg, spec)`` (``(model, info)``), made once per training design and settings."""
    from nnilc_opt.nn.workflow import obtain_effort_model

    if cache is None:
        return obtain_effort_model(cfg, spec)

    def save(value, path: Path) -> None:
        model, info = value
        path.mkdir(parents=True, exist_ok=True)
        model.save(path / "model.npz")
        (path / "info.json").write_text(json.dumps(info, default=float))

    def load(path: Path):
        from nnilc_opt import nn

        return nn.TrainedEffortModel.load(path / "model.npz"), json.loads((path / "info.json").read_text())

    key = (spec, cfg.model, cfg.plant, cfg.seed)
    return cache.get("effort-model", key, lambda: obtain_effort_model(cfg, spec), save=save, load=load)


def efforts(cache, law, model, plant, refs, trials: int, seed: int):
    """``converged_efforts(law, model, SimulatedPlant(plant), refs, trials, seed)``, made once per run."""
    import numpy as np

    from nnilc_opt.nn import converged_efforts
    from nnilc_opt.loop import SimulatedPlant

    def make():
        return np.asarray(converged_efforts(law, model, SimulatedPlant(plant), refs, trials=trials, seed=seed))

    arr = make() if cache is None else cache.arrays("converged-efforts", (law, model, plant, tuple(refs), int(trials),
                                                                          int(seed)), make)
    return [row.copy() for row in arr]


def trained(cache, model, R, eff, settings, **kw):
    """``train_effort_model(model, R, eff, settings, **kw)``, made once per run for the same data and settings."""
    from nnilc_opt.nn import train_effort_model

    def make():
        return train_effort_model(model, R, eff, settings, **kw)

    if cache is None:
        return make()

    def load(path: Path):
        from nnilc_opt import nn

        return nn.TrainedEffortModel.load(path)

    return cache.get("effort-network", (model, list(R), eff, settings, kw), make,
                     save=lambda m, p: m.save(p), load=load, suffix=".npz")
