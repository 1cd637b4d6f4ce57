r"""The step planning of constrained norm-optimal ILC (:class:`~nnilc_opt.laws.ConstrainedNormOptimalILC`):
the prediction-error model (margins that follow the observed prediction error), the QP of one step on
the total command, and the trust-region line search that shrinks the step until its predicted command
is verified within the limits.

.. math::

    m(\delta) = \kappa \hat\rho\, \delta + \varepsilon_0, \qquad
    \min_w\; \|e - G w\|^2_{w_e} + \|w\|^2_{w_{du}} \;\text{s.t.}\;
    v_{\min} + m \le v + T_{vu} w \le v_{\max} - m,\; |G w| \le \delta

(the command limits tightened by the margin around the base trial's command ``v``, the trust radius
``delta`` on the predicted output change). :class:`TrustRegionSteps` holds these as methods of the law
(it has no fields of its own: the settings are the law's).
"""

from __future__ import annotations

import numpy as np

from ..errors import SignalError
from .base import Workspace

__all__ = ["TrustRegionSteps", "RATIO_MIN_STEP_MM", "NO_RADIUS_MM"]

#: Smallest output change a ratio is divided by (mm): ten times the sensor's noise (0.01 mm),
#: so that noise on a near-zero step does not pass for a large ratio.
RATIO_MIN_STEP_MM = 0.1

#: The trust radius that stands for "none" (mm): far beyond any stroke.
NO_RADIUS_MM = 1e6


class TrustRegionSteps:
    """The error model, the step QP and the trust-region search of the constrained law (a mixin of
    :class:`~nnilc_opt.laws.ConstrainedNormOptimalILC`, whose fields it reads)."""

    # ------------------------------------------------------------------ error model
    def _max_margin(self, ws: Workspace) -> float:
        half = 0.95 * 0.5 * (ws.vmax - ws.vmin)
        return half if self.margin_max_V is None else min(half, float(self.margin_max_V))

    def ratio(self, ws: Workspace, slew: bool = False) -> float:
        r""":math:`\hat\rho`: the largest of the last ``margin_memory`` observed ratios (``ratio_prior`` before any)."""
        hist = ws.slew_ratios if slew else ws.ratios
        return float(max(hist[-self.margin_memory:])) if hist else float(self.ratio_prior)

    def margin_for(self, ws: Workspace, delta: float, slew: bool = False) -> float:
        r""":math:`m(\delta) = \kappa\hat\rho\,\delta + \varepsilon_0`: the predicted error of a step of radius
        :math:`\delta` (mm of output change) with the safety factor on its step part."""
        return float(self.margin_factor * self.ratio(ws, slew) * delta + self.margin_min_V)

    def observe(self, ws: Workspace, v_measured: np.ndarray) -> dict:
        """Record the prediction errors of the trial just run (command and slew) and their ratios."""
        out = {"prediction_error_V": None, "slew_prediction_error_V": None}
        if ws.pending_seed and getattr(ws, "seed_status", None):
            out["seed_status"] = ws.seed_status  # how this reference's first trial started
        if ws.v_pred is None:
            return out
        err = float(np.max(np.abs(v_measured - ws.v_pred)))
        ws.pred_errors.append(err)
        out["prediction_error_V"] = err
        if self.slew_V_per_sample is not None:
            serr = float(np.max(np.abs(np.diff(v_measured, prepend=0.0) - np.diff(ws.v_pred, prepend=0.0))))
            ws.slew_errors.append(serr)
            out["slew_prediction_error_V"] = serr
        if ws.pending_seed:
            # first trial on a reference: predicted by the linear model, not as an increment
            ws.seed_errors.append(err)
            ws.pending_seed = False
        elif ws.step_mm is not None and ws.step_mm >= RATIO_MIN_STEP_MM:
            eps0, step = self.margin_min_V, max(ws.step_mm, RATIO_MIN_STEP_MM)
            ws.ratios.append(max(err - eps0, 0.0) / step)
            if self.slew_V_per_sample is not None:
                ws.slew_ratios.append(max(out["slew_prediction_error_V"] - eps0, 0.0) / step)
        return out

    # ------------------------------------------------------------------ QP pieces
    def qp_data(self, ws: Workspace, u: np.ndarray, e: np.ndarray, v: np.ndarray, *, margin: float | None = None,
                radius: float = np.inf, slew_margin: float = 0.0):
        """QP data of one step from the base trial ``(u, e, v)`` (margin defaults to ``ws.margin``)."""
        from .. import qp

        lo, hi = self._bounds(ws, v, u, ws.margin if margin is None else margin, radius, slew_margin)
        rho = self.wdu + self.wu
        return qp.QPData(zref=e, Wz=2.0 * self.we, Ww=2.0 * rho, cw=2.0 * self.wu * u, lo=lo, hi=hi)

    def _slew_bound(self, slew_margin: float) -> float:
        """Tightened slew limit; never below a quarter of the limit."""
        return max(self.slew_V_per_sample - slew_margin, 0.25 * self.slew_V_per_sample)

    def _bounds(self, ws: Workspace, v_base: np.ndarray, u_base: np.ndarray, m: float, radius: float = np.inf,
                slew_margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the constraint rows on the change ``w``: command limits tightened by ``m``
        around ``v_base`` and intersected with the trust radius, optional slew rate (first-sample
        anchor ``v_{-1} = 0``), optional bounds on ``u_base + w``."""
        N = ws.N
        lo = [np.full(N, ws.vmin + m) - v_base]
        hi = [np.full(N, ws.vmax - m) - v_base]
        if self.slew_V_per_sample is not None:
            s = self._slew_bound(slew_margin)
            dv = np.diff(v_base, prepend=0.0)
            lo.append(-s - dv)
            hi.append(s - dv)
        radius = min(radius, NO_RADIUS_MM)  # finite: some backends treat huge bounds as absent rows
        lo.append(np.full(N, -radius))
        hi.append(np.full(N, radius))
        if self.u_min is not None or self.u_max is not None:
            lo.append(np.full(N, -np.inf if self.u_min is None else self.u_min) - u_base)
            hi.append(np.full(N, np.inf if self.u_max is None else self.u_max) - u_base)
        lo, hi = np.column_stack(lo), np.column_stack(hi)
        tiny = (lo > hi) & (lo - hi <= 1e-9)  # the edge of the consistent radius interval, to rounding
        lo[tiny] = hi[tiny]
        return lo, hi

    def verify(self, ws: Workspace, v: np.ndarray, w: np.ndarray, m: float | None = None,
               radius: float = np.inf) -> tuple[bool, np.ndarray, float]:
        """Independent check of the predicted command with the lifted operator."""
        m = ws.margin if m is None else m
        v_pred = v + ws.loop.T_vu @ w
        dy = np.max(np.abs(ws.loop.G @ w)) - radius if np.isfinite(radius) else 0.0
        viol = float(max(np.max(v_pred - (ws.vmax - m)), np.max((ws.vmin + m) - v_pred), dy, 0.0))
        ok = bool(np.all(np.isfinite(v_pred))) and viol <= self.verify_tol_V
        return ok, v_pred, viol

    def _radius_bounds(self, ws: Workspace, v_base: np.ndarray) -> tuple[float, float]:
        r"""Largest radius whose margin leaves a window, and the largest for which ``w = 0`` is feasible.

        The window needs :math:`m(\delta) <` the largest margin (``margin_max_V``, at most
        95% of the half range); ``w = 0`` stays feasible while :math:`m(\delta) \le R`, the
        smallest room :math:`\min_k \min(v_{\max} - v_k, v_k - v_{\min})` of the base command.
        Either is :math:`-1` when no radius achieves it.
        """
        a = self.margin_factor * self.ratio(ws)
        c = self.margin_for(ws, 0.0)
        room = float(np.min(np.minimum(ws.vmax - v_base, v_base - ws.vmin)))

        def solve(limit):
            if limit < c:
                return -1.0
            return np.inf if a <= 0 else (limit - c) / a

        return float(solve(self._max_margin(ws))), float(solve(room))

    def _solve(self, ws, u_b, e_b, v_b, m, radius, m_s, warm, budget: float = np.inf):
        """One QP; ``None`` when a row's box is empty (no step of this radius can meet it).

        ``budget``: the band factorizations this solve may spend (the banded backend only; the
        other backends have no deterministic work bound and ignore it)."""
        try:
            data = self.qp_data(ws, u_b, e_b, v_b, margin=m, radius=radius, slew_margin=m_s)
        except SignalError:
            return None
        from ..qp.banded import BandedPDASSolver

        if np.isfinite(budget) and isinstance(ws.solver, BandedPDASSolver):
            return ws.solver.solve(data, warm_start=warm, max_factorizations=max(int(budget), 1))
        return ws.solver.solve(data, warm_start=warm)

    @staticmethod
    def _budget_spent(res) -> bool:
        from ..qp.banded import BUDGET_NOTE

        return res is not None and res.status == "max_iter" and BUDGET_NOTE in res.message

    def _scaled_step(self, ws, u_b, v_b, w_dir):
        r"""The bounded fallback of an update whose QPs spent the work budget: a direction scaled into the rows.

        ``w_dir`` is the pass-1 answer, or, when pass 1 itself spent the budget, the last PDAS iterate
        (the minimizer on its active set). The step :math:`w = t\, w_{dir}` has the output change
        :math:`\|G w\|_\infty = t\, d` (:math:`d = \|G w_{dir}\|_\infty`), so its own margin is
        :math:`m(t d) = \kappa\hat\rho\, t d + \varepsilon_0`, and every command row
        :math:`v_{\min} + m(t d) \le v_b + t\, T_{vu} w_{dir} \le v_{\max} - m(t d)` is linear in
        :math:`t`; :math:`t^\star \in [0, 1]` is the largest scale meeting them, ``margin_max_V``, the
        slew rows at the slew margin of :math:`t^\star d` and the bounds on ``u`` (a ratio test). The step is
        then verified independently like any QP answer.

        Returns ``(w, v_pred, m, m_s, radius, t)``, or ``None`` when :math:`t^\star = 0` (the base command
        has no room for the margin in the step's direction) or the check fails.
        """
        if w_dir is None or not np.all(np.isfinite(w_dir)):
            return None
        d = float(np.max(np.abs(ws.loop.G @ w_dir)))
        if not d > 0:
            return None
        eps0, a = self.margin_min_V, self.margin_factor * self.ratio(ws)
        dv = ws.loop.T_vu @ w_dir

        def largest(rhs, slope):
            # the largest t in [0, 1] with t * slope <= rhs on every row (rhs >= 0 needed at t = 0)
            if np.any(rhs < 0):
                return 0.0
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(slope > 0, rhs / slope, np.inf)
            return float(min(1.0, np.min(lim)))

        t = min(largest(ws.vmax - eps0 - v_b, dv + a * d), largest(v_b - ws.vmin - eps0, -dv + a * d),
                largest(np.array([self._max_margin(ws) - eps0]), np.array([a * d])))
        if self.u_min is not None:
            t = min(t, largest(u_b - self.u_min, -w_dir))
        if self.u_max is not None:
            t = min(t, largest(self.u_max - u_b, w_dir))
        m_s = 0.0
        if self.slew_V_per_sample is not None and t > 0:
            m_s = self.margin_for(ws, t * d, slew=True)
            sb = self._slew_bound(m_s)  # looser for any smaller t: meeting it at the new t is enough
            dvb, ddv = np.diff(v_b, prepend=0.0), np.diff(dv, prepend=0.0)
            t = min(t, largest(sb - dvb, ddv), largest(sb + dvb, -ddv))
        t *= 1.0 - 1e-9
        if not t > 0:
            return None
        w = t * w_dir
        m = self.margin_for(ws, t * d)
        ok, v_pred, _ = self.verify(ws, v_b, w, m, t * d * (1.0 + 1e-12))
        if self.slew_V_per_sample is not None:
            ok &= bool(np.max(np.abs(np.diff(v_pred, prepend=0.0))) <= self._slew_bound(m_s) + self.verify_tol_V)
        return (w, v_pred, m, m_s, t * d, t) if ok else None

    def _budget_fallback(self, ws, u_b, v_b, w_dir, warm, info, tried):
        """The update's QPs spent the work budget: :meth:`_scaled_step` of ``w_dir``
        (status ``budget-scaled-step``), else the base signal (status ``fallback-budget``)."""
        info["radii_tried"] = tried
        info["qp_status"] = "max_iter"
        sc = self._scaled_step(ws, u_b, v_b, w_dir)
        if sc is None:
            info["_fallback"] = "fallback-budget"
            info["reason"] = ("the QPs spent the work budget (qp_max_factorizations) and no scale of the best step "
                              "found leaves room for its margin: the base signal is kept")
            return None
        w, v_pred, m, m_s, radius, t = sc
        info["budget_step_scale"] = t
        info["trust_radius_mm"] = radius
        info["verified_violation_V"] = 0.0
        return w, v_pred, m, m_s, warm

    def _pass1_solves(self, ws, u_b, e_b, v_b, res1, pass1, pass2) -> bool:
        r"""Whether pass 1's minimizer is also the minimizer of the pass-2 QP ``(m, d, m_s)``, so that
        solving it again can be skipped.

        Pass 2 only tightens pass 1's rows (a margin :math:`m \ge m_1`, a slew margin
        :math:`m_s \ge m_{s,1}`, a finite radius ``d``; the same objective), so its feasible set lies in
        pass 1's; a minimizer over the larger set that is feasible in the smaller one (to ``1e-9``,
        checked on the QP's own rows with :func:`nnilc_opt.qp.check_solution`) minimizes over it too, and
        the strictly convex objective makes it *the* minimizer. The step is then verified like any other.
        """
        from .. import qp

        (m1, ms1), (m, d, m_s) = pass1, pass2
        if not (m >= m1 and m_s >= ms1 and np.isfinite(d)):
            return False
        try:
            data = self.qp_data(ws, u_b, e_b, v_b, margin=m, radius=d, slew_margin=m_s)
        except SignalError:
            return False
        return qp.check_solution(ws.structure, data, res1.w, tol=1e-9) == 0.0

    def _plan(self, ws, u_b, e_b, v_b, info):
        """Trust-region line search; returns ``(w, v_pred, m, m_s, result)`` or ``None`` (reason in info)."""
        eps0 = self.margin_min_V
        d_max, d_zero = self._radius_bounds(ws, v_b)
        info["radius_max_mm"] = d_max if np.isfinite(d_max) else None
        if d_max < 0:
            info["_fallback"] = "fallback-infeasible"
            info["reason"] = "the margin leaves no admissible command range"
            return None
        # pass 1: the step the law wants if the prediction were exact (floor margins, no radius)
        m1 = min(self.margin_for(ws, 0.0), self._max_margin(ws))
        ms1 = eps0 if self.slew_V_per_sample is not None else 0.0
        # the work budget of this update (band factorizations over all its QP solves)
        left = np.inf if self.qp_max_factorizations is None else float(self.qp_max_factorizations)
        info["qp_budget"] = self.qp_max_factorizations
        res1 = self._solve(ws, u_b, e_b, v_b, m1, np.inf, ms1, ws.last_result, left)
        if res1 is None:
            info["_fallback"] = "fallback-infeasible"
            info["reason"] = "a constraint row has an empty box"
            return None
        left -= res1.iterations
        info.update({"qp_status": res1.status, "qp_iterations": res1.iterations, "qp_solve_time_s": res1.solve_time_s,
                     "qp_backend": res1.backend, "qp_max_violation": res1.max_violation,
                     "qp_paths": [res1.message]})
        if res1.status != "optimal" or not np.all(np.isfinite(res1.w)):
            if self._budget_spent(res1):
                return self._budget_fallback(ws, u_b, v_b, res1.w, ws.last_result, info, [])
            info["_fallback"] = f"fallback-{res1.status}"
            return None
        d1 = float(np.max(np.abs(ws.loop.G @ res1.w)))
        info["wanted_change_mm"] = d1
        # radii to try, largest first: the wanted step, its halvings, and the largest radius
        # for which w = 0 stays feasible (always feasible when the base trial has room)
        if d_zero >= d1:
            cands = [min(d1, d_max)]                 # the wanted step fits the room it leaves
        elif d_zero > 0:
            cands = [min(d_zero, d_max)]             # the largest step whose margin the last command fits
        else:                                        # the base command must move inward: shrink until feasible
            cands = sorted({min(d1 / 2 ** i, d_max) for i in range(5)}, reverse=True)
        cands = [d for d in cands if d > 0]
        best, tried, solves = None, [], 1
        for d in cands:
            m = self.margin_for(ws, d)
            m_s = self.margin_for(ws, d, slew=True) if self.slew_V_per_sample is not None else 0.0
            if self._pass1_solves(ws, u_b, e_b, v_b, res1, (m1, ms1), (m, d, m_s)):
                res = res1
                info["pass1_reused"] = True
            else:
                res = None
                if left >= 1:
                    res = self._solve(ws, u_b, e_b, v_b, m, d, m_s, res1, left)
                    if res is None:
                        tried.append((d, "infeasible", None))
                        continue
                    solves += 1
                    left -= res.iterations
                    info["qp_solve_time_s"] += res.solve_time_s
                    info["qp_iterations"] += res.iterations
                    info["qp_paths"].append(res.message)
                if res is None or self._budget_spent(res):
                    tried.append((d, "budget", None))
                    info["qp_solves"] = solves
                    return self._budget_fallback(ws, u_b, v_b, res1.w, res1, info, tried)
            tried.append((d, res.status, float(res.objective) if np.isfinite(res.objective) else None))
            if res.status != "optimal" or not np.all(np.isfinite(res.w)):
                continue
            ok, v_pred, viol = self.verify(ws, v_b, res.w, m, d)
            if not ok:
                info["verified_violation_V"] = viol
                continue
            best = (res.w, v_pred, m, m_s, res, d)
            break
        info["qp_solves"] = solves
        info["radii_tried"] = tried
        if best is None:
            st = [t[1] for t in tried]
            info["_fallback"] = ("fallback-unverified" if "optimal" in st else
                                 f"fallback-{st[0]}" if st else "fallback-infeasible")
            info["qp_status"] = st[0] if st else res1.status
            return None
        info["trust_radius_mm"] = best[5]
        info["qp_status"] = "optimal"
        info["verified_violation_V"] = 0.0
        return best[:5]
