"""Seeding a new reference from the network (paper Sec. II-B and V): the linear part, the seeder, the rule.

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
:math:`Q u_l(r_{new}) + Q\\,(w \\odot \\mathrm{NN}(r_{new}))` (:class:`NNSeeder`), with the law's
filter ``Q`` and a per-sample trust weight ``w`` from the network's training domain
(:class:`nnilc_opt.nn.TrainingDomain`): 1 where the reference's inputs lie where the network
was trained, 0 outside. This module does not import torch; a seeder
whose mode uses the network imports it when it predicts.

**The seeding rule** (``domain_policy="blend"``, the default). On the lifted nominal model the
first trial of a seed ``u`` errs by :math:`e(u) = r - T_{yr} r - G u + G u_n^*`, where
:math:`u_n^*` (unknown) is the input-equivalent of the friction. The network claims
:math:`u_n^* \\approx \\mathrm{NN}(r)` inside its domain, with the error its training residuals
showed: on its own training references it left the fraction
:math:`\\kappa = \\sum \\|G(u_n - \\mathrm{NN})\\|^2 / \\sum \\|G u_n\\|^2` of the friction error
(``domain.extra["lifted_residual_ratio"]``). With :math:`m = G Q(w \\odot \\mathrm{NN})` and
:math:`e_l = e(Q u_l)` on the friction-free model, the predicted first-trial MSEs are

.. math::

    P_{lin} = \\mathrm{mse}(e_l + m), \\qquad P_{seed} = \\mathrm{mse}(e_l) + \\kappa\\, \\mathrm{mse}(m),

(friction outside the domain, :math:`G (1-w) u_n^*`, is the same for both and left out) and the
seed is used only when :math:`P_{seed} \\le P_{lin}`; otherwise the linear part alone
(``seed_source = "linear:fallback-prediction"``). A seeded first trial is thus never
*predicted* worse than the linear-part seed. Measured in ``studies/nn_generalization.py``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..errors import ConfigError
from ..laws.plant_inversion import StableInverse, stable_inverse
from ..lifted import LiftedLoop
from ..plant import Rig

__all__ = ["LinearPart", "NNSeeder", "OnlineNNSeeder", "law_q", "DOMAIN_POLICIES"]

#: What :class:`NNSeeder` does with a reference outside the network's training domain.
DOMAIN_POLICIES = ("blend", "fallback", "ignore")


def law_q(law, ts: float):
    """The Q-filter a law applies to its learned signals: ``law.resolved_q(ts)`` where it exists,
    else ``law.q`` when that is a :class:`~nnilc_opt.filters.QFilter`, else None."""
    from ..filters import QFilter

    if law is None:
        return None
    q = law.resolved_q(ts) if hasattr(law, "resolved_q") else getattr(law, "q", None)
    return q if isinstance(q, QFilter) else None


class LinearPart:
    """:math:`u_l(r) = Q \\hat G^{-1}(I - T_{yr}) r` for a nominal model (O(N) per reference).

    Parameters
    ----------
    model : Rig
    N : int
    q : QFilter, optional
        The law's Q-filter. Without it the causal stable inverse rings at a sampling zero near
        :math:`z = -1` (EMPS: :math:`-0.99929`, 1400-sample time constant: 10.67 mm rms
        linear part, worse than no seed); the law's learned signals are always Q-filtered, so
        the linear part a seed or a training target uses must be too.
    """

    def __init__(self, model: Rig, N: int, q=None):
        self.model = model
        self.q = q
        self.loop = LiftedLoop.from_rig(model, N)
        self.inverse: StableInverse = stable_inverse(self.loop.siso("y", "u"))

    def __call__(self, r: np.ndarray) -> np.ndarray:
        r = np.asarray(r, float)
        u = self.inverse.apply(r - self.loop.T_yr @ r)
        return self.q.apply(u) if self.q is not None else u

    def predicted_error(self, r: np.ndarray, u: np.ndarray) -> np.ndarray:
        """First-trial error on the friction-free lifted model, :math:`r - T_{yr} r - G u`."""
        r = np.asarray(r, float)
        return r - self.loop.T_yr @ r - self.loop.G @ np.asarray(u, float)


@dataclass
class NNSeeder:
    """Seeder for :func:`nnilc_opt.loop.run_campaign` (and :class:`nnilc_opt.session.ILCSession`).

    ``mode``: ``"linear+nn"`` (the paper's method), ``"linear"`` (u_l alone, the
    ablation), ``"nn"`` (the network's u_n alone), ``"zero"``. The linear part is filtered by
    the law's Q (``context["law"]``, :func:`law_q`), and so is the network's part.

    ``domain_policy`` (modes with the network), decided before the trial from the reference
    alone (see the module docstring for the rule):

    * ``"blend"`` (default): per-sample weight ``w`` = the coverage flags of the reference's
      inputs (:meth:`nnilc_opt.nn.TrainedEffortModel.assess`) smoothed over ``blend_window_s``;
      the network's part is ``w * NN``; then the lifted prediction rule;
    * ``"fallback"``: ``w = 1`` when the coverage is at least ``min_coverage``, else the
      linear part alone; then the lifted prediction rule;
    * ``"ignore"``: ``w = 1`` always, no rule (the paper's method, for comparisons only).

    After every call, :attr:`last_info` holds ``seed_source`` (what was issued and why),
    ``seed_coverage``, ``seed_range_distance``, ``seed_nn_weight``, ``seed_predicted_mse_mm2``
    and ``seed_predicted_linear_mse_mm2``, and :attr:`decisions` keeps one such dict per call.
    """

    model: Rig
    effort_model: object | None
    mode: Literal["linear+nn", "linear", "nn", "zero"] = "linear+nn"
    domain_policy: Literal["blend", "fallback", "ignore"] = "blend"
    min_coverage: float = 0.9
    blend_window_s: float = 0.05
    _lp: LinearPart | None = field(default=None, repr=False)
    last_info: dict = field(default_factory=dict, repr=False)
    decisions: list = field(default_factory=list, repr=False)
    announce: str | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.mode not in ("linear+nn", "linear", "nn", "zero"):
            raise ConfigError(f"seeding.mode: expected 'linear+nn', 'linear', 'nn' or 'zero', got {self.mode!r}")
        if "nn" in self.mode and self.effort_model is None:
            raise ConfigError(f"seeding.mode {self.mode!r}: needs a trained effort model")
        if self.domain_policy not in DOMAIN_POLICIES:
            raise ConfigError(f"seeding.domain_policy: expected one of {list(DOMAIN_POLICIES)}, got {self.domain_policy!r}")
        c = self.min_coverage
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not (0.0 <= c <= 1.0):
            raise ConfigError(f"seeding.min_coverage: expected a number in [0, 1], got {c!r}")
        b = self.blend_window_s
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not np.isfinite(b) or b < 0:
            raise ConfigError(f"seeding.blend_window_s: expected a number >= 0 (s), got {b!r}")

    def _part(self, N: int, q) -> LinearPart:
        if self._lp is None or self._lp.loop.N != N or self._lp.q is not q:
            self._lp = LinearPart(self.model, N, q=q)
        return self._lp

    def _linear(self, r, q=None):
        return self._part(r.size, q)(r)

    def _weight(self, covered: np.ndarray, ts: float) -> np.ndarray:
        w = covered.astype(float)
        n = int(round(self.blend_window_s / ts))
        if n >= 2 and w.size > n:
            # w = 1 only where the whole window is covered: erode, then a raised-cosine smoothing
            k = np.hanning(n + 2)[1:-1]
            k /= k.sum()
            w = np.convolve(np.pad(w, (n // 2, n - 1 - n // 2), mode="edge"), k, mode="valid")
            w = np.clip((w - 0.5) * 2.0, 0.0, 1.0)
            w[w > 1.0 - 1e-9] = 1.0  # rounding of the kernel's sum
        return w

    def decide(self, r: np.ndarray, ts: float, q=None) -> tuple[np.ndarray, dict]:
        """The seed for ``r`` and its diagnostics (see the class docstring), without the side effects of a call."""
        r = np.asarray(r, float)
        info: dict = {"seed_mode": self.mode, "seed_domain_policy": self.domain_policy}
        if self.mode == "zero":
            return np.zeros_like(r), {**info, "seed_source": "zero"}
        lp = self._part(r.size, q)
        ul = lp(r) if "linear" in self.mode else np.zeros_like(r)
        if "nn" not in self.mode:
            return ul, {**info, "seed_source": "linear"}
        em = self.effort_model
        if not hasattr(em, "assess"):  # a duck-typed network without a recorded domain: nothing to check against
            a = {"coverage": float("nan"), "range_distance": float("nan"), "covered": np.ones(r.size, bool)}
        else:
            a = em.assess(r, ts)
        info.update(seed_coverage=a["coverage"], seed_range_distance=a["range_distance"])
        if self.domain_policy == "blend":
            w = self._weight(a["covered"], ts)
        elif self.domain_policy == "fallback":
            w = np.full(r.size, 1.0 if a["coverage"] >= self.min_coverage else 0.0)
        else:
            w = np.ones(r.size)
        info["seed_nn_weight"] = float(np.mean(w))
        un = em.predict(r, ts) * w
        if q is not None:
            un = q.apply(un)
        e_l = lp.predicted_error(r, ul)
        m = lp.loop.G @ un
        dom = getattr(em, "domain", None)
        kappa = float(dom.extra.get("lifted_residual_ratio", 1.0)) if dom is not None else 1.0
        p_lin = float(np.mean((e_l + m) ** 2))
        p_seed = float(np.mean(e_l ** 2) + kappa * np.mean(m ** 2))
        info.update(seed_predicted_mse_mm2=p_seed, seed_predicted_linear_mse_mm2=p_lin, seed_lifted_residual_ratio=kappa)
        if self.domain_policy != "ignore":
            if not np.any(w > 0):
                why = "coverage" if self.domain_policy == "fallback" else "no-covered-sample"
                return ul, {**info, "seed_source": f"linear:fallback-{why}", "seed_predicted_mse_mm2": p_lin}
            if p_seed > p_lin:
                return ul, {**info, "seed_source": "linear:fallback-prediction", "seed_predicted_mse_mm2": p_lin}
        src = self.mode if np.all(w >= 1.0) else f"{self.mode}:blended"
        return ul + un, {**info, "seed_source": src}

    def __call__(self, r: np.ndarray, ts: float, context: dict) -> np.ndarray:
        q = law_q((context or {}).get("law"), ts)
        u, info = self.decide(r, ts, q)
        info["seed_q_filtered"] = q is not None
        if context and "j" in context:
            info["trial"] = int(context["j"])
        self.last_info = info
        self.decisions.append(info)
        if self.announce is not None:
            import sys

            print(f"{self.announce} {self._line(info)}", file=sys.stderr)
        return u

    def summary(self) -> str:
        """One line per seeding decision (for the CLI output)."""
        return "\n".join(self._line(d) for d in self.decisions)

    @staticmethod
    def _line(d: dict) -> str:
        line = f"seed at trial {d.get('trial', '?')}: {d['seed_source']}"
        if "seed_coverage" in d:
            line += (f" (coverage {d['seed_coverage']:.2f}, range distance {d['seed_range_distance']:.2f}, "
                     f"NN weight {d['seed_nn_weight']:.2f}, predicted MSE {d['seed_predicted_mse_mm2']:.3g} mm² "
                     f"vs linear part {d['seed_predicted_linear_mse_mm2']:.3g} mm²)")
        return line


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
            un = u_prev - self._linear(r_prev, law_q(context.get("law"), ts))
            t0 = time.perf_counter()
            extra = self.effort_model.domain.extra
            self.effort_model = self.effort_model.fine_tune([r_prev], [un], epochs=self.epochs,
                                                            time_budget_s=self.time_budget_s, ts=ts,
                                                            labels=[str(last.reference_label)])
            if extra:  # the lifted residual ratio of the original training set is kept
                self.effort_model = self.effort_model.with_domain(**extra)
            self.log.append({"trial": int(context.get("j", -1)), "fine_tune_s": time.perf_counter() - t0,
                             "reference": last.reference_label})
        return super().__call__(r, ts, context)
