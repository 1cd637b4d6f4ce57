"""NN augmentation of ILC (paper Sec. II-B and V): training data, seeding, online updates.

The converged learned signal of a reference is split as in paper Eq. 9,

.. math::

    u_\\infty = u_l + u_n ,

where :math:`u_l` is the **linear part**: the learned signal that makes the *nominal
linear* closed loop track ``r`` exactly,

.. math::

    G u_l = r - T_{yr} r \\quad\\Rightarrow\\quad u_l = \\hat G^{-1} (I - T_{yr})\\, r

(serial: :math:`u_l = (\\hat T^{-1} - 1) r`, the paper's :math:`(\\hat G^{-1} - 1) y_d`;
parallel: :math:`u_l = \\hat G^{-1} S r`), computed with the same stable inverse as the
plant-inversion law, and :math:`u_n` is the **nonlinear part** (friction, mismatch) that
the network learns from the reference's position and velocity.

At a reference change the loop starts the new reference from
:math:`u_l(r_{new}) + \\mathrm{NN}(r_{new})` (:class:`NNSeeder`). This module imports
torch only through :mod:`nnilc_opt.nn`, and only when a network is trained or used.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from .errors import ConfigError
from .laws.plant_inversion import StableInverse, stable_inverse
from .lifted import LiftedLoop
from .loop import Schedule, run_campaign
from .plant import Rig
from .signals import Reference

__all__ = ["LinearPart", "converged_efforts", "split_efforts", "train_effort_model", "NNSeeder", "OnlineNNSeeder"]


class LinearPart:
    """:math:`u_l(r) = \\hat G^{-1}(I - T_{yr}) r` for a nominal model (O(N) per reference)."""

    def __init__(self, model: Rig, N: int):
        self.model = model
        self.loop = LiftedLoop.from_rig(model, N)
        self.inverse: StableInverse = stable_inverse(self.loop.siso("y", "u"))

    def __call__(self, r: np.ndarray) -> np.ndarray:
        r = np.asarray(r, float)
        return self.inverse.apply(r - self.loop.T_yr @ r)


def converged_efforts(law, model: Rig, plant, references: Sequence[Reference], trials: int = 20,
                      seed: int = 0) -> list[np.ndarray]:
    """Run ``law`` to convergence on each reference (from zero) and return the learned signals u_∞."""
    out = []
    for i, ref in enumerate(references):
        c = run_campaign(law, model, plant, Schedule.single(ref, trials), seed=seed + 1000 * i)
        out.append(c.records[-1].u_next.copy())
    return out


def split_efforts(model: Rig, references: Sequence[np.ndarray], efforts: Sequence[np.ndarray]):
    """Split converged efforts into ``(u_l, u_n)`` lists (paper Eq. 9)."""
    N = len(references[0])
    lp = LinearPart(model, N)
    ul = [lp(r) for r in references]
    un = [u - l for u, l in zip(efforts, ul)]
    return ul, un


def train_effort_model(model: Rig, references: Sequence[np.ndarray], efforts: Sequence[np.ndarray], settings=None):
    """Train the effort network on the nonlinear parts ``u_n`` of converged efforts."""
    from . import nn

    _, un = split_efforts(model, references, efforts)
    return nn.fit(list(references), un, model.ts, settings)


@dataclass
class NNSeeder:
    """Seeder for :func:`nnilc_opt.loop.run_campaign`.

    ``mode``: ``"linear+nn"`` (the paper's method), ``"linear"`` (u_l alone, the
    ablation), ``"nn"`` (the network's u_n alone), ``"zero"``.
    """

    model: Rig
    effort_model: object | None
    mode: Literal["linear+nn", "linear", "nn", "zero"] = "linear+nn"
    _lp: LinearPart | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.mode not in ("linear+nn", "linear", "nn", "zero"):
            raise ConfigError(f"seeding.mode: expected 'linear+nn', 'linear', 'nn' or 'zero', got {self.mode!r}")
        if "nn" in self.mode and self.effort_model is None:
            raise ConfigError(f"seeding.mode {self.mode!r}: needs a trained effort model")

    def _linear(self, r):
        if self._lp is None or self._lp.loop.N != r.size:
            self._lp = LinearPart(self.model, r.size)
        return self._lp(r)

    def __call__(self, r: np.ndarray, ts: float, context: dict) -> np.ndarray:
        if self.mode == "zero":
            return np.zeros_like(r)
        u = np.zeros_like(r)
        if "linear" in self.mode:
            u = u + self._linear(r)
        if "nn" in self.mode:
            u = u + self.effort_model.predict(r, ts)
        return u


@dataclass
class OnlineNNSeeder(NNSeeder):
    """:class:`NNSeeder` that learns online (paper Sec. V).

    At every reference change, the learned signal the loop reached on the previous
    reference (its last update) joins the training set as a converged effort and
    the network is fine-tuned for at most ``epochs`` epochs or ``time_budget_s``
    seconds, before it predicts the seed of the new reference.
    """

    epochs: int = 20
    time_budget_s: float = 5.0
    log: list = field(default_factory=list)

    def __call__(self, r: np.ndarray, ts: float, context: dict) -> np.ndarray:
        recs = context.get("records") or []
        if recs and self.effort_model is not None:
            last = recs[-1]
            r_prev = last.trial.r
            u_prev = last.u_next
            un = u_prev - self._linear(r_prev)
            t0 = time.perf_counter()
            self.effort_model = self.effort_model.fine_tune([r_prev], [un], epochs=self.epochs,
                                                            time_budget_s=self.time_budget_s, ts=ts)
            self.log.append({"trial": int(context.get("j", -1)), "fine_tune_s": time.perf_counter() - t0,
                             "reference": last.reference_label})
        return super().__call__(r, ts, context)
