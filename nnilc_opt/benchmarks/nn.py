"""Benchmarks of the effort network (group ``nn``): training and prediction speed, on one thread.

Every case runs on one intra-op thread against a baseline on one thread in the same run:

1. ``train_epoch``: one epoch of :func:`nnilc_opt.nn.fit` on the default path (autograd +
   ``torch.optim.Adam``, median of ``repeats``) against one epoch of the loop a user would write:
   ``DataLoader(TensorDataset(x, y), batch_size=128, shuffle=True, num_workers=0)`` +
   ``nn.Sequential`` + autograd + ``torch.optim.Adam`` (float64, ``zero_grad()``, ``loss.backward()``,
   ``step()``), same data, batch size and seed;
2. ``train_{epochs}_epochs``: the full default :func:`~nnilc_opt.nn.fit` (measured, target 20 s for the
   paper's 100 epochs on 180,000 rows) against ``epochs`` x the baseline epoch (extrapolated);
   The ``train_epoch`` case also carries ``step_us``, the per-step breakdown of :func:`step_breakdown`;
3. ``fit_many_4_networks_2_epochs``: :func:`~nnilc_opt.nn.fit_many` of the four networks of
   :data:`LOCKSTEP_GROUP` (2 epochs each, after a warm-up call) against the four ``fit`` one after
   the other;
4. ``predict_6000``: :meth:`~nnilc_opt.nn.TrainedEffortModel.predict` on a 6000-sample trial (median
   of 200) against features + normalization + ``nn.Sequential`` forward with autograd enabled.

Training cases also record ``cpu_s``, the thread's CPU time (``time.thread_time``), which a loaded
machine inflates less than the wall time. The training set is the paper's size (Sec. V: the first reference and 29 more, 6 s at 1 kHz each):
30 references x 6000 samples = 180,000 rows, 1407 mini-batches of 128 per epoch.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from typing import Any

import numpy as np

from . import median_time

__all__ = ["GROUPS", "LOCKSTEP_GROUP", "bench_cases", "synthetic_campaign"]

#: The networks of the lock-step case: the ``nn_features`` study's four (the paper's network and its
#: three input/activation variants, ``studies/_nn.py``).
LOCKSTEP_GROUP = (
    {},
    {"third_activation": "linear"},
    {"features": ("position", "velocity", "sign_velocity")},
    {"features": ("position", "velocity", "acceleration")},
)


def synthetic_campaign(n_refs: int, n_samples: int, ts: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Sines of several frequencies (0.3-1.0 Hz) and amplitudes (10, 20, 30 mm) and a static friction
    map target ``0.3 tanh(v / 0.5) + 0.002 v`` (V, v in mm/s)."""
    t = np.arange(n_samples) * ts
    refs, tgts = [], []
    for j in range(n_refs):
        f = 0.3 + 0.7 * (j % 10) / 9.0
        a = 10.0 + 10.0 * (j // 10)
        r = a * np.sin(2 * np.pi * f * t)
        v = 2 * np.pi * f * a * np.cos(2 * np.pi * f * t)
        refs.append(r)
        tgts.append(0.3 * np.tanh(v / 0.5) + 0.002 * v)
    return refs, tgts


def _baseline_epoch(x: Any, y: Any, settings: Any, cap_s: float = 60.0) -> tuple[float, int, int]:
    """One epoch of the plain loop (see the module docstring), on the calling thread's settings.

    Returns ``(epoch_seconds, batches_run, batches_per_epoch)``; past ``cap_s`` (a heavily loaded
    machine) it stops and extrapolates the epoch from the batches run.
    """
    import torch
    from torch.utils.data import DataLoader, TensorDataset

    gen = torch.Generator().manual_seed(settings.seed)
    torch.manual_seed(settings.seed)  # nn.Linear's own initialization, as a user's script would seed it
    layers: list[torch.nn.Module] = []
    sizes = settings.layer_sizes()
    for l, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(torch.nn.Linear(n_in, n_out, dtype=torch.float64))
        if settings.activations[l] == "relu":
            layers.append(torch.nn.ReLU())
    net = torch.nn.Sequential(*layers)
    optim = torch.optim.Adam(net.parameters(), lr=settings.learning_rate)
    loader = DataLoader(TensorDataset(x, y), batch_size=settings.batch_size, shuffle=True, generator=gen,
                        num_workers=0)
    n_batches, done = len(loader), 0
    t0 = time.perf_counter()
    for xb, yb in loader:
        optim.zero_grad()
        loss = torch.nn.functional.mse_loss(net(xb), yb)
        loss.backward()
        optim.step()
        done += 1
        if time.perf_counter() - t0 > cap_s:
            break
    return (time.perf_counter() - t0) * n_batches / done, done, n_batches


def step_breakdown(x: Any, y: Any, settings: Any, steps: int = 1407) -> dict[str, float]:
    """Where one default training step's time goes, in microseconds on one thread.

    ``kernel``: a step as the trainer takes it, in the TorchScript loop of :mod:`nnilc_opt.nn.epoch`
    (``steps`` steps in one call, divided by ``steps``, median of three calls). The other keys time the
    same step taken from Python (:meth:`~nnilc_opt.nn.train.AutogradStep.__call__`'s arithmetic with an
    ``mse_loss`` node; median over ``steps`` steps): ``forward`` (``addmm`` per layer, activations,
    ``mse_loss``), ``backward`` (zeroing the flat gradient and ``loss.backward()``), ``adam``
    (``torch.optim.Adam``'s fused step), ``python_total`` (the three, plus the batch slicing), measured
    with ``time.perf_counter`` around the phases of the trainer's own
    :class:`~nnilc_opt.nn.train.AutogradStep`.
    """
    import torch

    from ..nn.train import AutogradStep, new_state, torch_session

    sizes, acts, b = settings.layer_sizes(), settings.activations, settings.batch_size
    n = x.shape[0]
    clock = time.perf_counter
    parts: dict[str, list[float]] = {"forward": [], "backward": [], "adam": [], "python_total": []}
    with torch_session(1), torch.enable_grad():
        step = AutogradStep(new_state(sizes, settings.seed), sizes, acts, settings.learning_rate)
        for k in range(2 * steps):
            i = (k * b) % max(n - b, 1)
            t0 = clock()
            xb, yb = x[i : i + b], y[i : i + b]
            t1 = clock()
            loss = step.loss(xb, yb)
            t2 = clock()
            step.backward(loss)
            t3 = clock()
            step.update()
            t4 = clock()
            if k >= steps:  # the first half warms up
                parts["forward"].append(t2 - t1)
                parts["backward"].append(t3 - t2)
                parts["adam"].append(t4 - t3)
                parts["python_total"].append(t4 - t0)
        stop = min(steps, max(n // b, 1)) * b
        res = torch.empty_like(y)
        kernel = []
        for _ in range(4):
            t0 = clock()
            done = step.batches(x, y, res, 0, stop, b)
            kernel.append((clock() - t0) / done)
    out = {k: 1e6 * statistics.median(v) for k, v in parts.items()}
    out["kernel"] = 1e6 * statistics.median(kernel[1:])  # the first call warms up
    return out


def bench_cases(n_refs: int = 30, n_samples: int = 6000, epochs: int = 100, repeats: int = 3) -> list[dict[str, Any]]:
    """The cases of the module docstring; each ``{"name", "n", "median_s", "baseline", "baseline_median_s",
    "ratio", "path"}`` with ``ratio = baseline_median_s / median_s`` (a speed-up)."""
    import torch

    from ..nn import NNSettings, Normalizer, fit, fit_many, reference_features
    from ..nn.features import training_rows

    ts = 1e-3
    refs, tgts = synthetic_campaign(n_refs, n_samples, ts)
    paper = NNSettings(epochs=epochs, num_threads=1)
    one = dataclasses.replace(paper, epochs=1)
    fit(refs[:1], tgts[:1], ts, one)  # warm-up: torch's first-call initialization

    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        fit(refs, tgts, ts, one)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    ours_epoch, ours_cpu = statistics.median(times), statistics.median(cpu)

    x_raw, y_raw, _ = training_rows(refs, tgts, ts, paper, allow_empty=False)
    norm = Normalizer.from_data(x_raw, y_raw)
    x = torch.from_numpy(np.ascontiguousarray(norm.normalize_features(x_raw)))
    y = torch.from_numpy(np.ascontiguousarray(norm.normalize_targets(y_raw)).reshape(-1, 1))
    prev = torch.get_num_threads()
    rng = torch.random.get_rng_state()
    try:
        torch.set_num_threads(1)
        c0 = time.thread_time()
        base_epoch, base_done, base_total = _baseline_epoch(x, y, paper)
        base_cpu = (time.thread_time() - c0) * base_total / base_done
    finally:
        torch.set_num_threads(prev)
        torch.random.set_rng_state(rng)
    base_note = "" if base_done == base_total else f", extrapolated from {base_done}/{base_total} batches"
    breakdown = step_breakdown(x, y, paper, steps=min(1407, max(1, x.shape[0] // paper.batch_size)))

    t0, c0 = time.perf_counter(), time.thread_time()
    model = fit(refs, tgts, ts, paper)
    ours_full, full_cpu = time.perf_counter() - t0, time.thread_time() - c0

    group = [dataclasses.replace(one, epochs=2, **kw) for kw in LOCKSTEP_GROUP]
    fit_many(refs, tgts, ts, group[:1])  # warm-up: the lock-step loop's first call
    t0 = time.perf_counter()
    fit_many(refs, tgts, ts, group)
    ours_many = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in group:
        fit(refs, tgts, ts, s)
    base_many = time.perf_counter() - t0

    r = refs[min(7, n_refs - 1)]
    module = model.to_module()

    def baseline_predict() -> np.ndarray:
        xf = reference_features(r, ts, model.features, model.settings.v_smooth_mm_s)
        z = torch.from_numpy(np.ascontiguousarray(model.normalizer.normalize_features(xf)))
        out = module(z)
        return model.normalizer.denormalize_targets(out.detach().numpy()[:, 0])

    ours_pred = median_time(lambda: model.predict(r, ts), repeat=200)
    prev = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        base_pred = median_time(baseline_predict, repeat=200)
    finally:
        torch.set_num_threads(prev)
    n_rows = x_raw.shape[0]
    path = "autograd + torch.optim.Adam (fused, one flat leaf), TorchScript batch loop, 1 thread"
    baseline = f"DataLoader(TensorDataset, num_workers=0) + nn.Sequential + autograd + torch.optim.Adam, 1 thread{base_note}"
    return [
        {"name": "train_epoch", "n": n_rows, "median_s": ours_epoch, "baseline": baseline + ", 1 epoch",
         "baseline_median_s": base_epoch, "ratio": base_epoch / ours_epoch, "path": path,
         "step_us": {k: round(v, 1) for k, v in breakdown.items()}, "cpu_s": ours_cpu, "baseline_cpu_s": base_cpu},
        {"name": f"train_{epochs}_epochs", "n": n_rows, "median_s": ours_full,
         "baseline": f"{epochs} x the DataLoader baseline epoch (1 thread, extrapolated)",
         "baseline_median_s": epochs * base_epoch, "ratio": epochs * base_epoch / ours_full, "path": path,
         "target_s": 20.0, "final_loss": model.training.final_loss, "cpu_s": full_cpu},
        {"name": f"fit_many_{len(group)}_networks_2_epochs", "n": n_rows, "median_s": ours_many,
         "baseline": f"{len(group)} x fit, one after the other, 1 thread", "baseline_median_s": base_many,
         "ratio": base_many / ours_many, "path": "nn.fit_many: lock-step TorchScript loop, 1 thread"},
        {"name": f"predict_{r.shape[0]}", "n": r.shape[0], "median_s": ours_pred,
         "baseline": "features + nn.Sequential forward with autograd, 1 thread",
         "baseline_median_s": base_pred, "ratio": base_pred / ours_pred},
    ]


def _cases(quick: bool) -> list[dict]:
    return bench_cases(repeats=1 if quick else 3)


GROUPS = [("nn", _cases)]
