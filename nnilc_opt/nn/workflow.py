"""The ``[nn]`` table of a configuration: obtain an effort network and the per-variant seeders.

```toml
[nn]
preset = "default"                # training design without train_*: "default" (wide) or "paper" (PRESETS)
model = "effort.nnilc"            # load a trained model, or train one:
train_law = { type = "plant-inversion", beta = 0.8, q = { type = "butterworth", order = 4, cutoff_hz = 70.0 } }
train_frequencies_hz = { start = 0.5, stop = 0.9, count = 30 }   # or train_references = ["sine:0.5:20", ...]
train_amplitude_mm = 20.0
train_trials = 15                 # trials to convergence per training reference
epochs = 100                      # NNSettings fields: epochs, batch_size, learning_rate, seed,
third_activation = "relu"         #   third_activation, features, hidden, v_smooth_mm_s, num_threads,
                                  #   activation ("relu", "tanh", ...)

[variants.NAME.seeding]
mode = "linear+nn"                # "linear+nn" (paper), "linear" (ablation), "nn", "zero"
online = false                    # fine-tune at every reference change
online_epochs = 20
online_time_budget_s = 5.0
domain_policy = "blend"           # reference outside the network's training domain: "blend" (default),
min_coverage = 0.9                #   "fallback" (linear part below min_coverage), "ignore" (paper)
blend_window_s = 0.05
```

The network's targets are ``u_inf - Q u_l`` with the training law's Q, and the seeders filter
the linear part with the running law's Q (:class:`nnilc_opt.nn.seeding.LinearPart`).

Torch is imported (by :mod:`nnilc_opt.nn.train`) only when a network is trained or loaded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..jsonout import dumps
from ..config import RunConfig, as_int, as_list, as_str, build_law, load_config, take
from .table import (EPOCH_SECONDS_PER_SAMPLE, NN, REFERENCES_MAX, TRAIN_FREQUENCIES, TRAINING_BUDGET_S,
                    TRIAL_SECONDS_PER_SAMPLE)
from ..errors import ConfigError, ModelFileError, NnilcError
from ..loop import SimulatedPlant
from ..signals import Reference

__all__ = ["PRESETS", "wide_training_references", "NNSpec", "parse_nn", "validate_nn", "check_loaded_model", "obtain_effort_model", "build_seeders", "train_main", "training_references",
           "plot_training_curve"]

_NN_SETTINGS = {"epochs", "batch_size", "learning_rate", "seed", "third_activation", "features", "hidden",
                "v_smooth_mm_s", "num_threads", "activation"}
_TRAIN_KEYS = {"train_law", "train_frequencies_hz", "train_references", "train_amplitude_mm", "train_trials",
               "exclude_frequencies_hz", "exclude_width_hz"}
_KEYS = {"model", "preset"} | _TRAIN_KEYS | _NN_SETTINGS

#: Named training designs of a training ``[nn]`` table; keys the table gives override them.
#: ``"paper"``: 30 sines 0.5-0.9 Hz at 20 mm (paper Sec. V). ``"default"``: the wide design of
#: :func:`wide_training_references` (20 sines 0.4-1.0 Hz x 8-24 mm and 6 rounded triangles).
#: Both use the paper's network and inputs (position, velocity): on the held-out references of
#: ``studies/nn_generalization.py`` the wide design's default seed has a first-trial MSE of 0.19x
#: the linear part's (geometric mean over 9 references; at most 0.91x) against 0.64x (at most
#: 1.0x) for the paper's design; adding the acceleration made the wide design worse (0.28x).
PRESETS = {
    "paper": {"settings": {}, "references": "paper"},
    "default": {"settings": {}, "references": "wide"},
}
WIDE_FREQUENCIES_HZ = (0.4, 0.55, 0.7, 0.85, 1.0)
WIDE_AMPLITUDES_MM = (8.0, 13.0, 18.0, 24.0)
WIDE_TRIANGLES = ((0.45, 10.0), (0.6, 22.0), (0.75, 15.0), (0.9, 9.0), (0.5, 18.0), (0.95, 24.0))


def wide_training_references(duration_s: float, frequencies_hz=WIDE_FREQUENCIES_HZ,
                             amplitudes_mm=WIDE_AMPLITUDES_MM, triangles=WIDE_TRIANGLES) -> tuple[Reference, ...]:
    """The default training design: sines on a frequency x amplitude grid (phases 37 degrees
    apart, so the trials do not all start at the same point) and rounded triangles."""
    pairs = [(f, a) for f in frequencies_hz for a in amplitudes_mm]
    refs = [Reference(frequency_hz=float(f), amplitude_mm=float(a), duration_s=duration_s, phase_deg=(37.0 * i) % 360)
            for i, (f, a) in enumerate(pairs)]
    refs += [Reference(kind="triangle", frequency_hz=float(f), amplitude_mm=float(a), duration_s=duration_s)
             for f, a in triangles]
    return tuple(refs)


_SEED_KEYS = {"mode", "online", "online_epochs", "online_time_budget_s", "domain_policy", "min_coverage",
              "blend_window_s"}
#: Bytes per training sample and feature column kept while training (raw and normalized features, the
#: target, the converged effort, float64 torch copies): counted from ``nn.data``/``nn.fit``, not measured.
_NN_BYTES_PER_SAMPLE_COLUMN = 8 * 4


@dataclass(frozen=True, eq=False)
class NNSpec:
    model: str | None
    train_law: dict | None
    references: tuple
    trials: int
    settings: dict = field(default_factory=dict)


def _settings(raw: dict, where: str = "nn") -> dict:
    """The NNSettings keys of an ``[nn]`` table, typed and range-checked by the table :data:`~nnilc_opt.nn.table.NN`
    (names of features are checked by :class:`nnilc_opt.nn.NNSettings` when the network is built)."""
    out: dict = {}
    for k in sorted(set(raw) & _NN_SETTINGS):
        v, w = raw[k], f"{where}.{k}"
        if k == "hidden":
            out[k] = tuple(as_int(h, f"{w}[{i}]", 1, 1024) for i, h in enumerate(as_list(v, w, "layer widths", 1, 16)))
        elif k == "features":
            out[k] = tuple(as_str(f, f"{w}[{i}]") for i, f in enumerate(as_list(v, w, "feature names", 1, 4)))
        else:
            out[k] = NN.parse(k, v, where)
    return out


def validate_nn(raw, cfg: RunConfig, where: str = "nn") -> int:
    """Check the types and ranges of an ``[nn]`` table; return the training set's memory estimate (bytes).

    A table with ``model`` loads a saved network: then no training key may be given, and the network
    settings given must match what the file stores (checked when it is loaded, see
    :func:`obtain_effort_model`).
    """
    raw = take(raw, where, _KEYS)
    if "preset" in raw:
        NN.parse("preset", raw["preset"], where)
    if "model" in raw and "train_law" in raw:
        raise ConfigError(f"{where}: give either 'model' (load a saved effort model) or 'train_law' (train one), not both")
    if "model" not in raw and "train_law" not in raw:
        raise ConfigError(f"{where}: give either 'model' (a saved effort model) or 'train_law' (train one)")
    if "model" in raw:
        NN.parse("model", raw["model"], where)
        stray = sorted(set(raw) & ((_TRAIN_KEYS | {"preset"}) - {"train_law"}))
        if stray:
            raise ConfigError(f"{where}.{stray[0]}: only used to train a network (with {where}.train_law); "
                              f"{where}.model loads a trained one")
    settings = _settings(raw, where)
    if "train_law" not in raw:
        return 0
    build_law(raw["train_law"], cfg.model.ts, f"{where}.train_law")
    ts = cfg.model.ts
    nyq = 0.5 / ts
    if "train_references" in raw and "train_frequencies_hz" in raw:
        raise ConfigError(f"{where}: give either train_references or train_frequencies_hz, not both")
    if "train_references" in raw:
        refs = as_list(raw["train_references"], f"{where}.train_references", "reference strings", 1, REFERENCES_MAX)
        for i, r in enumerate(refs):
            as_str(r, f"{where}.train_references[{i}]")
        for k in ("train_amplitude_mm", "exclude_frequencies_hz", "exclude_width_hz"):
            if k in raw:
                raise ConfigError(f"{where}.{k}: applies to train_frequencies_hz, not to train_references")
        count = len(refs)
    else:
        w = f"{where}.train_frequencies_hz"
        f = take(raw.get("train_frequencies_hz", {}), w, TRAIN_FREQUENCIES.allowed())
        for k in ("start", "stop", "count"):
            if "train_frequencies_hz" in raw and k not in f:
                raise ConfigError(f"{w}.{k}: required (expected {{start, stop, count}})")
        start = TRAIN_FREQUENCIES.get(f, "start", w, hi=nyq)
        stop = TRAIN_FREQUENCIES.get(f, "stop", w, hi=nyq)
        if stop < start:
            raise ConfigError(f"{w}.stop: expected a value >= start = {start:g} Hz, got {stop:g}")
        count = TRAIN_FREQUENCIES.get(f, "count", w)
        for k in ("train_amplitude_mm", "exclude_frequencies_hz", "exclude_width_hz"):
            if k in raw:
                NN.parse(k, raw[k], where)
    if "train_trials" in raw:
        NN.parse("train_trials", raw["train_trials"], where)
    dur = cfg.schedule.segments[0][0].duration_s if cfg.schedule is not None else 6.0
    N = int(round(dur / ts))
    trials = int(raw.get("train_trials", 15))
    epochs = int(settings.get("epochs", 100))
    est = count * N * (trials * TRIAL_SECONDS_PER_SAMPLE + epochs * EPOCH_SECONDS_PER_SAMPLE)
    if est > TRAINING_BUDGET_S:
        raise ConfigError(f"{where}: estimated training time {est / 3600:.3g} h ({count} references × {N} samples × "
                          f"({trials} trials × {TRIAL_SECONDS_PER_SAMPLE * 1e6:g} µs + {epochs} epochs × "
                          f"{EPOCH_SECONDS_PER_SAMPLE * 1e6:g} µs)) exceeds the budget of "
                          f"{TRAINING_BUDGET_S / 3600:g} h; reduce the training references, {where}.train_trials, "
                          f"{where}.epochs or task.duration_s")
    n_feat = len(settings.get("features", ("position", "velocity")))
    return count * N * (n_feat + 2) * _NN_BYTES_PER_SAMPLE_COLUMN


def training_references(spec: dict, duration_s: float) -> tuple[Reference, ...]:
    """The training references of an ``[nn]`` table (sines), optionally with excluded bands.

    Without ``train_references`` and ``train_frequencies_hz``: the preset's design
    (``"default"``: :func:`wide_training_references`; ``"paper"``: 30 sines 0.5-0.9 Hz at 20 mm).
    """
    amp = float(spec.get("train_amplitude_mm", 20.0))
    preset = PRESETS[spec.get("preset", "default")]
    if "train_references" not in spec and "train_frequencies_hz" not in spec and "train_amplitude_mm" not in spec \
            and preset["references"] == "wide" and not spec.get("exclude_frequencies_hz"):
        return wide_training_references(duration_s)
    if "train_references" in spec:
        refs = []
        for i, s in enumerate(spec["train_references"]):
            try:
                refs.append(Reference.parse(s, duration_s))
            except NnilcError as exc:
                raise ConfigError(f"nn.train_references[{i}]: {exc}") from None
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
    """The ``[nn]`` table of ``cfg`` (validated by :func:`validate_nn`), or None without one."""
    raw = cfg.raw.get("nn")
    if raw is None:
        return None
    validate_nn(raw, cfg)
    dur = cfg.schedule.segments[0][0].duration_s if cfg.schedule is not None else 6.0
    settings = _settings(raw)
    if "train_law" in raw:  # a network to train: the preset's settings unless the table gives them
        settings = {**PRESETS[raw.get("preset", "default")]["settings"], **settings}
    refs = training_references(raw, dur) if "train_law" in raw else ()
    return NNSpec(raw.get("model"), raw.get("train_law"), refs, int(raw.get("train_trials", 15)), settings)


def check_loaded_model(model, spec: NNSpec, ts: float, source: str) -> None:
    """Refuse a loaded network whose stored settings disagree with the ``[nn]`` table.

    Compared: every NNSettings key the table gives (architecture ``hidden``, ``third_activation``; inputs
    ``features``; the sign feature's normalization ``v_smooth_mm_s``; the training settings a fine-tune
    would reuse), and the sampling time the network was trained at against the rig's.

    Raises
    ------
    ModelFileError
        Naming the first differing ``nn.KEY``, the stored and the configured value.
    """
    stored = model.settings.to_dict()
    for k, want in sorted(spec.settings.items()):
        have = stored[k]
        have_c = tuple(have) if isinstance(have, list) else have
        if have_c != want:
            shown = list(want) if isinstance(want, tuple) else want
            raise ModelFileError(f"nn.{k}: the model file {source} stores {k} = {have!r}, the configuration says "
                                 f"{shown!r}; remove nn.{k} or make it match (a loaded network is not rebuilt)")
    if abs(model.ts - ts) > 1e-12 * ts:
        raise ModelFileError(f"nn.model: the model file {source} was trained at ts = {model.ts:g} s, the rig's "
                             f"ts is {ts:g} s")


def obtain_effort_model(cfg: RunConfig, spec: NNSpec, base_dir: Path | None = None, progress=None,
                        workers: int | None = None):
    """Load or train the effort network of ``spec``; returns ``(model, info)``.

    ``progress``: True shows tqdm bars (terminal only) for the convergence campaigns and the
    training epochs. The targets are ``u_inf - Q u_l`` with the training law's Q. ``workers``: the
    convergence campaigns run as sweep members on that many Dask workers (the same arrays,
    :func:`nnilc_opt.sweep.training.converged_efforts_sweep`).
    """
    from .data import converged_efforts, train_effort_model
    from .model import TrainedEffortModel, require_torch
    from .seeding import law_q
    from .settings import NNSettings

    if spec.model is not None and spec.train_law is None:
        p = Path(spec.model)
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        m = TrainedEffortModel.load(p)
        check_loaded_model(m, spec, cfg.model.ts, str(p))
        return m, {"source": str(p)}
    law = build_law(spec.train_law, cfg.model.ts, "nn.train_law")
    try:  # before the (long) convergence runs: e.g. an unknown feature name is refused at once
        settings = NNSettings(**spec.settings)
    except NnilcError as exc:
        raise ConfigError(f"nn: {exc}") from None
    require_torch()  # before the convergence runs: without torch, fail now with the one-line message
    t0 = time.perf_counter()
    if workers is None:
        eff = converged_efforts(law, cfg.model, SimulatedPlant(cfg.plant), spec.references, trials=spec.trials,
                                seed=cfg.seed + 7919, progress=bool(progress))
    else:
        from ..sweep.training import converged_efforts_sweep

        eff = converged_efforts_sweep(law, cfg.model, SimulatedPlant(cfg.plant), spec.references, trials=spec.trials,
                                      seed=cfg.seed + 7919, workers=workers, progress=bool(progress))
    t1 = time.perf_counter()
    R = [ref.samples(cfg.model.ts) for ref in spec.references]
    m = train_effort_model(cfg.model, R, eff, settings, q=law_q(law, cfg.model.ts),
                           labels=[r.label for r in spec.references], progress=bool(progress))
    t2 = time.perf_counter()
    info = {"source": "trained", "references": [r.label for r in spec.references], "convergence_s": t1 - t0,
            "training_s": t2 - t1, "settings": settings.to_dict(), "final_loss": m.training.final_loss,
            "final_rmse": m.training.final_rmse, "domain": {k: v for k, v in m.domain.to_dict().items()
                                                           if k in ("features", "lo", "hi", "bins", "extra")}}
    return m, info


def build_seeders(cfg: RunConfig, effort_model, announce: bool = False) -> dict:
    """A seeder per variant that has a ``seeding`` table (see the module docstring).

    ``announce``: every seeder prints its decision (source, coverage, range distance, predicted
    MSEs) to stderr when it seeds a reference (``nnilc-opt run`` without ``--quiet``).
    """
    from .seeding import NNSeeder, OnlineNNSeeder

    out = {}
    for v in cfg.variants:
        s = v.seeding
        if not s:
            continue
        unknown = set(s) - _SEED_KEYS
        if unknown:
            raise ConfigError(f"variants.{v.name}.seeding: unknown key(s) {sorted(unknown)}; expected some of {sorted(_SEED_KEYS)}")
        mode = s.get("mode", "linear+nn")
        dom = {k: s[k] for k in ("domain_policy", "min_coverage", "blend_window_s") if k in s}
        if s.get("online", False):
            out[v.name] = OnlineNNSeeder(cfg.model, effort_model, mode, **dom, epochs=int(s.get("online_epochs", 20)),
                                         time_budget_s=float(s.get("online_time_budget_s", 5.0)))
        else:
            out[v.name] = NNSeeder(cfg.model, effort_model, mode, **dom)
        out[v.name].announce = f"[{v.name}]" if announce else None
    return out


def plot_training_curve(model, path: Path, title: str = "effort network: training curve") -> Path:
    """Plot ``model.training.loss_curve`` (normalized MSE per epoch, log scale) to ``path``."""
    from matplotlib.figure import Figure  # no pyplot: plotting changes no global state

    curve = model.training.loss_curve
    fig = Figure(figsize=(6, 3.5))
    ax = fig.subplots()
    ax.semilogy(np.arange(1, len(curve) + 1), curve, lw=1.5, label="epoch loss (before each step)")
    ax.axhline(model.training.final_loss, color="k", ls="--", lw=1,
               label=f"final loss {model.training.final_loss:.3g} (whole set, after training)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("normalized MSE")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    from ..atomic import save_figure

    return save_figure(fig, path, dpi=110)


def train_main(config_path, out, quiet: bool = False, workers: int | None = None) -> dict:
    """CLI body of ``nnilc-opt train-nn``: train, save ``out/effort_model.nnilc``, ``training.json``
    (final loss, training curve, domain) and ``training_curve.png``.

    Progress bars (tqdm) for the convergence campaigns and the epochs unless ``quiet`` or stderr
    is not a terminal. ``workers``: the convergence campaigns on that many Dask workers.
    """
    cfg = load_config(config_path)
    spec = parse_nn(cfg)
    if spec is None or spec.train_law is None:
        raise ConfigError(f"{config_path}: needs an [nn] table with 'train_law' to train a network")
    from ..atomic import atomic_write_text
    from ..outputs import Output, check_outputs, config_inputs

    out = Path(out)
    check_outputs([Output(out / "effort_model.nnilc", "nn-model", "--out"),
                   Output(out / "training.json", "json", "--out"),
                   Output(out / "training_curve.png", "figure", "--out")], config_inputs(cfg))
    out.mkdir(parents=True, exist_ok=True)
    model, info = obtain_effort_model(cfg, spec, progress=not quiet, workers=workers)
    path = out / "effort_model.nnilc"
    model.save(path)
    run = model.training.runs[-1]
    curve = plot_training_curve(model, out / "training_curve.png")
    doc = {"model": str(path), **info, "final_loss": model.training.final_loss,
           "final_rmse": model.training.final_rmse, "epochs": run.epochs_completed,
           "loss_curve": list(model.training.loss_curve), "training_curve": curve.name}
    atomic_write_text(out / "training.json", dumps(doc, indent=2), what="--out")
    return doc
