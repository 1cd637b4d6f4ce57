"""Training data of the effort network: converged ILC efforts and their nonlinear parts (paper Eq. 9).

:func:`converged_effort` runs a law to convergence on one reference (from zero) and
:func:`converged_efforts` on each of a list, returning the
learned signals :math:`u_\\infty`; :func:`split_efforts` splits them into the linear part
:math:`Q u_l` (:class:`~nnilc_opt.nn.seeding.LinearPart`) and the nonlinear part
:math:`u_n = u_\\infty - Q u_l` the network learns; :func:`train_effort_model` fits the network on
them and records its residual ratio on the lifted model. :func:`converged_effort` is what a sweep
calls per reference (one reference is one independent campaign, seeded by its index). No torch
here except in :func:`train_effort_model`, which trains.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..lifted import LiftedLoop
from ..loop import Schedule, run_campaign
from ..plant import Rig
from ..signals import Reference
from .seeding import LinearPart

__all__ = ["converged_effort", "converged_efforts", "split_efforts", "train_effort_model", "train_effort_models"]


def converged_effort(law, model: Rig, plant, reference: Reference, trials: int = 20, seed: int = 0,
                     index: int = 0) -> np.ndarray:
    """The learned signal :math:`u_\\infty` that ``law`` reaches on one reference, from zero.

    One campaign of ``trials`` trials (:func:`nnilc_opt.loop.run_campaign`, paper Sec. V: ILC run to
    convergence per reference) seeded with ``seed + 1000 * index``, so that reference ``index`` of a
    training set gets the same noise whichever process or worker computes it; returns the last
    record's ``u_next`` (a copy). :func:`converged_efforts` is this over a list of references.
    """
    c = run_campaign(law, model, plant, Schedule.single(reference, trials), seed=seed + 1000 * int(index))
    return c.records[-1].u_next.copy()


def converged_efforts(law, model: Rig, plant, references: Sequence[Reference], trials: int = 20,
                      seed: int = 0, progress: bool = False) -> list[np.ndarray]:
    """Run ``law`` to convergence on each reference (from zero) and return the learned signals u_∞:
    ``[converged_effort(law, model, plant, r_i, trials, seed, i) for i, r_i in enumerate(references)]``.

    ``progress``: a tqdm bar over the campaigns (only when stderr is a terminal).
    """
    from .progress import progress_bar

    out = []
    bar = progress_bar(len(references), "convergence campaigns", progress, unit="reference")
    for i, ref in enumerate(references):
        out.append(converged_effort(law, model, plant, ref, trials, seed, i))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return out


def split_efforts(model: Rig, references: Sequence[np.ndarray], efforts: Sequence[np.ndarray], q=None):
    """Split converged efforts into ``(u_l, u_n)`` lists (paper Eq. 9), ``u_l = Q`` times the linear part."""
    N = len(references[0])
    lp = LinearPart(model, N, q=q)
    ul = [lp(r) for r in references]
    un = [u - l for u, l in zip(efforts, ul)]
    return ul, un


def train_effort_model(model: Rig, references: Sequence[np.ndarray], efforts: Sequence[np.ndarray], settings=None,
                       q=None, labels: Sequence[str] | None = None, progress: bool = False):
    """Train the effort network on the nonlinear parts ``u_n = u_inf - Q u_l`` of converged efforts.

    ``q``: the law's Q-filter (see :class:`LinearPart`). The returned model's domain also holds
    ``lifted_residual_ratio`` :math:`\\kappa = \\sum_i \\|G(u_{n,i} - \\mathrm{NN}(r_i))\\|^2 / \\sum_i \\|G u_{n,i}\\|^2`
    over the training references (the share of the friction error its own training residuals
    leave on the lifted model) and ``linear_friction_mse_mm2``, the mean of
    :math:`\\mathrm{mse}(G u_{n,i})`, the error the friction leaves after a linear-part seed.
    """
    from .model import fit

    _, un = split_efforts(model, references, efforts, q=q)
    m = fit(list(references), un, model.ts, settings, labels=labels, progress=progress)
    return _with_lifted_residuals(model, references, un, [m])[0]


def train_effort_models(model: Rig, references: Sequence[np.ndarray], efforts: Sequence[np.ndarray], settings,
                        q=None, labels: Sequence[str] | None = None, progress: bool = False) -> list:
    """:func:`train_effort_model` for several network settings on the same data, trained in lock-step
    by :func:`~nnilc_opt.nn.fit_many` (about the cost of one; equal to separate training to rounding)."""
    from .model import fit_many

    _, un = split_efforts(model, references, efforts, q=q)
    ms = fit_many(list(references), un, model.ts, list(settings), labels=labels, progress=progress)
    return _with_lifted_residuals(model, references, un, ms)


def _with_lifted_residuals(model: Rig, references, un, models) -> list:
    """Each of ``models`` with ``lifted_residual_ratio`` and ``linear_friction_mse_mm2`` in its domain (see
    :func:`train_effort_model`); one lifted loop per reference length and one ``G u_n`` per reference
    serve all of them."""
    loops: dict[int, LiftedLoop] = {}
    g_un, den = [], 0.0
    for r, t in zip(references, un):
        if len(r) not in loops:
            loops[len(r)] = LiftedLoop.from_rig(model, len(r))
        g_un.append(loops[len(r)].G @ t)
        den += float(np.sum(g_un[-1] ** 2))
    out = []
    for m in models:
        num = sum(float(np.sum((g - loops[len(r)].G @ m.predict(r, model.ts)) ** 2)) for r, g in zip(references, g_un))
        out.append(m.with_domain(lifted_residual_ratio=num / den if den > 0 else 1.0,
                                 linear_friction_mse_mm2=den / sum(len(r) for r in references)))
    return out
