"""The effort networks the studies share, made once per ``reproduce`` run through its
:class:`~nnilc_opt.studycache.StudyCache` (in memory and on disk, so studies in other processes find them)."""

from __future__ import annotations

from pathlib import Path


#: The variants of the Fig. 10 network that ``nn_features`` compares (NNSettings fields over the ``[nn]``
#: table's); they train in lock-step with it, so the Fig. 10 network costs about nothing extra.
FEATURE_VARIANTS = {
    "pos+vel, linear 3rd layer": {"third_activation": "linear"},
    "pos+vel+sign(v)": {"features": ("position", "velocity", "sign_velocity")},
    "pos+vel+acc": {"features": ("position", "velocity", "acceleration")},
}


#: The quick form's reductions of the Fig. 10 network's ``[nn]`` table (CI): 6 training references instead
#: of 30, 8 trials to convergence, 20 epochs; every study that uses the network applies the same ones, so
#: the run makes it once.
QUICK_NN = {"train_frequencies_hz": {"start": 0.5, "stop": 0.9, "count": 6}, "epochs": 20, "train_trials": 8}


def fig10_config(quick: bool, schedule=None):
    """``examples/multi_task_nn.toml``, whose ``[nn]`` table makes the Fig. 10 network (shared through the
    run's cache), with ``schedule`` if given and, for ``quick``, the table reduced by :data:`QUICK_NN`."""
    from nnilc_opt.config import load_config
    from nnilc_opt.resources import example_path

    cfg = load_config(example_path("multi_task_nn.toml"))
    if schedule is not None:
        cfg = cfg.with_(schedule=schedule)
    if quick:
        cfg = cfg.with_(raw={**cfg.raw, "nn": {**cfg.raw["nn"], **QUICK_NN}})
    return cfg


def effort_group(cfg, spec, cache=None):
    """The ``[nn]`` table's network (``spec``, a training table) and its :data:`FEATURE_VARIANTS`, trained
    in lock-step (:func:`nnilc_opt.nn.fit_many`) on the table's converged efforts, exactly as
    :func:`~nnilc_opt.nn.workflow.obtain_effort_model` makes them (the table's law, ``seed + 7919``, its
    Q-filter); returns ``(models, info)``, ``models[0]`` the table's network, made once per run."""
    import dataclasses
    import time

    from nnilc_opt.config import build_law
    from nnilc_opt.nn import NNSettings, law_q

    ts = cfg.model.ts
    law = build_law(spec.train_law, ts, "nn.train_law")
    base = NNSettings(**spec.settings)
    settings = [base] + [dataclasses.replace(base, **kw) for kw in FEATURE_VARIANTS.values()]
    t0 = time.perf_counter()
    eff = efforts(cache, law, cfg.model, cfg.plant, spec.references, trials=spec.trials, seed=cfg.seed + 7919)
    t1 = time.perf_counter()
    R = [ref.samples(ts) for ref in spec.references]
    labels = [r.label for r in spec.references]
    models = trained_many(cache, cfg.model, R, eff, settings, q=law_q(law, ts), labels=labels)
    m = models[0]
    info = {"source": "trained (in lock-step with the nn_features variants)", "references": labels,
            # times to obtain them in this study: made here, or read from the run's cache when another
            # study made them first (then about 0 s)
            "obtain_efforts_s": t1 - t0, "obtain_networks_s": time.perf_counter() - t1, "settings": base.to_dict(),
            "final_loss": m.training.final_loss, "final_rmse": m.training.final_rmse,
            "domain": {k: v for k, v in m.domain.to_dict().items() if k in ("features", "lo", "hi", "bins", "extra")}}
    return models, info


def effort_model(cfg, spec, cache=None):
    """``(model, info)``: the ``[nn]`` table's network of :func:`effort_group` (Fig. 10, ``laws_compared``,
    ``stress``)."""
    models, info = effort_group(cfg, spec, cache)
    return models[0], info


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


def trained_many(cache, model, R, eff, settings, **kw):
    """``train_effort_models(model, R, eff, settings, **kw)`` (networks trained in lock-step), made once per
    run for the same data and settings; one cache entry per network, keyed by the whole group."""
    from nnilc_opt.nn import train_effort_models

    settings = list(settings)

    def make():
        return train_effort_models(model, R, eff, settings, **kw)

    if cache is None:
        return make()
    from nnilc_opt import nn

    def save(ms, path: Path) -> None:
        path.mkdir(parents=True, exist_ok=True)
        for i, m in enumerate(ms):
            m.save(path / f"network{i}.npz")

    def load(path: Path):
        return [nn.TrainedEffortModel.load(path / f"network{i}.npz") for i in range(len(settings))]

    return cache.get("effort-networks-lockstep", (model, list(R), eff, settings, kw), make, save=save, load=load)
