"""The NN's training data on the sweep engine: converged ILC efforts on many references, as batches of members.

:func:`converged_efforts_sweep` returns exactly what :func:`nnilc_opt.nn.converged_efforts` returns
(the learned signal after ``trials`` trials from zero on each reference, campaign ``i`` with noise seed
``seed + 1000 i``), computed as members of a sweep on Dask workers: member ``i`` is reference ``i``. The
results are equal to the bit (``tests/test_sweep.py``): every member runs the same code on the same
inputs, whichever worker runs it. ``nnilc-opt train-nn --workers K`` uses it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["TrainingContext", "converged_efforts_sweep", "converged_batch"]


@dataclass(frozen=True, eq=False)
class TrainingContext:
    """What a worker needs to converge ILC on references: the law, the model it knows, the plant, the trials."""

    law: object
    model: object
    plant: object
    references: tuple
    trials: int
    seed: int


def converged_batch(ctx: TrainingContext, start: int, stop: int) -> list[tuple[int, np.ndarray]]:
    """``(i, u_inf)`` for references ``start .. stop-1``: :func:`nnilc_opt.nn.data.converged_effort` of each."""
    from ..nn.data import converged_effort

    return [(i, converged_effort(ctx.law, ctx.model, ctx.plant, ctx.references[i], ctx.trials, ctx.seed, i))
            for i in range(start, stop)]


def _warm_up(ctx: TrainingContext) -> None:
    """Build (or load) the plant's simulator kernel once per worker, before the first task."""
    from ..sim import simulate_trial

    rig = getattr(ctx.plant, "rig", None)
    if rig is not None and hasattr(ctx.plant, "options"):
        simulate_trial(rig, np.zeros(16), seed=0, options=ctx.plant.options)


def converged_efforts_sweep(law, model, plant, references: Sequence, trials: int = 20, seed: int = 0, *,
                            workers: int | None = None, scheduler: str | None = None, batch_size: int | None = None,
                            progress: bool = False) -> list[np.ndarray]:
    """Run ``law`` to convergence on each reference on Dask workers; the list of learned signals u_∞.

    Parameters are those of :func:`nnilc_opt.nn.converged_efforts` plus ``workers`` (local worker
    processes, default: the CPUs available) or ``scheduler`` (an address), and ``batch_size`` (references
    per task, default about four tasks per worker). ``progress``: a tqdm bar (terminal only).
    """
    from .engine import _progress, cluster_client, default_batch_size, default_workers, map_batches

    refs = tuple(references)
    if not refs:
        return []
    n_workers = default_workers() if workers is None else int(workers)
    bs = batch_size or default_batch_size(len(refs), n_workers)
    batches = [(i, a, min(a + bs, len(refs))) for i, a in enumerate(range(0, len(refs), bs))]
    ctx = TrainingContext(law, model, plant, refs, int(trials), int(seed))
    got: dict[int, np.ndarray] = {}
    bar = _progress(len(refs), 0, progress)

    def on_result(_batch, res):
        for i, u in res:
            got[i] = u
        if bar is not None:
            bar.update(len(res))

    try:
        with cluster_client(workers, scheduler) as client:
            failed = map_batches(client, converged_batch, ctx, batches, on_result, "nnilc-training", warm_up=_warm_up)
    finally:
        if bar is not None:
            bar.close()
    if failed:
        from ..errors import SolverError

        raise SolverError(f"training data: {len(failed)} batch(es) failed on the workers, first: {failed[0]['error']}")
    return [got[i] for i in range(len(refs))]
