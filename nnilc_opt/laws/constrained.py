"""Constrained norm-optimal ILC: a structured QP on the total actuator command."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import ParameterError
from ..plant import Rig
from .base import Update, Workspace, check_weight, model_loop

__all__ = ["ConstrainedNormOptimalILC"]


@dataclass(frozen=True, eq=False)
class ConstrainedNormOptimalILC:
    r"""Norm-optimal ILC subject to limits on the total actuator command.

    .. math::

        u_{j+1} = \arg\min_u \; \|e_j - G(u - u_j)\|^2_{W_e} + \|u - u_j\|^2_{W_{\Delta u}}
        + \|u\|^2_{W_u}

        \text{s.t.}\quad v_{\min} + m_j \le v_j + T_{vu}(u - u_j) \le v_{\max} - m_j,
        \quad |\Delta v_k| \le s_{\max}\ \text{(optional)},\quad u_{\min} \le u \le u_{\max}\ \text{(optional)},

    where :math:`v_j` is the **measured** (requested) command of the last trial,
    :math:`T_{vu}` the lifted map from learned signal to total command of the
    nominal model, and :math:`m_j` a margin that covers what the linear prediction
    misses (friction, noise, mismatch):
    :math:`m_{j} = \min(m_{\max}, \max(m_{\min}, \kappa\, \max_k |v_j - \hat v_j|))`,
    with :math:`\hat v_j` the command predicted for trial ``j`` by the previous update.

    The QP has the closed-loop states as variables (a banded KKT system, never an
    N×N Hessian) and is solved by :mod:`nnilc_opt.qp`.

    Guarantee: on the nominal linear plant the command satisfies the limits to
    solver tolerance on every trial and the weighted error
    :math:`\|e\|^2_{W_e} + \|u\|^2_{W_u}` does not increase (the previous input is
    feasible for the next QP). On the real plant the limit holds whenever the
    trial-to-trial change of the unmodelled part of the command stays below the
    margin; the amplifier's saturation remains the hard bound in every case. Every
    solver answer is checked against the limits with the lifted operator before it
    is used; an infeasible, failed or unverified solve keeps the last learned signal
    and marks the trial.

    Parameters
    ----------
    we, wdu, wu : float
        Weights as in :class:`NormOptimalILC`.
    v_min, v_max : float or None
        Command limits; ``None`` takes the model rig's limits.
    slew_V_per_sample : float or None
        Optional limit on :math:`|v_k - v_{k-1}|`.
    u_min, u_max : float or None
        Optional bounds on the learned signal.
    margin_V : float or None
        Margin used before any prediction error has been observed (default 0.05 V).
        ``None`` derives it from the nominal model as :math:`\kappa (F_s + |F_{off}|)/K`
        (the friction force the model knows of, as a command), at most 95% of the half
        range. Choose it from the rig: on the voice coil the default suffices (first
        prediction error 0.49 V, but the first update stays far from the limits); on the
        EMPS ball screw the first update drives the command to the limit and its Coulomb
        friction makes the first prediction error 0.86 V, so its config uses 1.0 V.
    margin_factor, margin_min_V, margin_max_V : float
        :math:`\kappa`, :math:`m_{\min}`, :math:`m_{\max}`.
    backend : str
        QP backend (see :mod:`nnilc_opt.qp`); ``"default"`` is the measured fastest exact one.
    verify_tol_V : float
        Tolerance of the independent limit check.
    """

    we: float = 1.0
    wdu: float = 1e-4
    wu: float = 0.0
    v_min: float | None = None
    v_max: float | None = None
    slew_V_per_sample: float | None = None
    u_min: float | None = None
    u_max: float | None = None
    margin_V: float | None = 0.05
    margin_factor: float = 1.5
    margin_min_V: float = 0.01
    margin_max_V: float = 0.5
    backend: str = "default"
    verify_tol_V: float = 1e-6
    name: str = "constrained-noilc"

    def __post_init__(self):
        check_weight("ConstrainedNormOptimalILC", "we", self.we, positive=True)
        check_weight("ConstrainedNormOptimalILC", "wdu", self.wdu)
        check_weight("ConstrainedNormOptimalILC", "wu", self.wu)
        if self.wdu + self.wu <= 0:
            raise ParameterError("ConstrainedNormOptimalILC.wdu: expected wdu + wu > 0")
        for f in ("margin_min_V", "margin_max_V", "verify_tol_V"):
            check_weight("ConstrainedNormOptimalILC", f, getattr(self, f))
        if self.margin_V is not None:
            check_weight("ConstrainedNormOptimalILC", "margin_V", self.margin_V)
        check_weight("ConstrainedNormOptimalILC", "margin_factor", self.margin_factor, positive=True)
        if self.v_min is not None and self.v_max is not None and not self.v_min < self.v_max:
            raise ParameterError(f"ConstrainedNormOptimalILC.v_max: expected > v_min = {self.v_min}, got {self.v_max}")
        if self.slew_V_per_sample is not None:
            check_weight("ConstrainedNormOptimalILC", "slew_V_per_sample", self.slew_V_per_sample, positive=True)
        if self.u_min is not None and self.u_max is not None and not self.u_min < self.u_max:
            raise ParameterError(f"ConstrainedNormOptimalILC.u_max: expected > u_min = {self.u_min}, got {self.u_max}")

    # ------------------------------------------------------------------ prepare
    def limits(self, model: Rig) -> tuple[float, float]:
        lo = model.v_min if self.v_min is None else self.v_min
        hi = model.v_max if self.v_max is None else self.v_max
        if not lo < hi:
            raise ParameterError(f"ConstrainedNormOptimalILC.v_max: expected > v_min = {lo}, got {hi}")
        return lo, hi

    def prepare(self, model: Rig, N: int) -> Workspace:
        from .. import qp

        loop = model_loop(model, N)
        ss = loop.ss
        A, Bu = ss.A, ss.B[:, 1]
        Cy, Cv = ss.C[0], ss.C[1]
        Dy, Dv = ss.D[0, 1], ss.D[1, 1]
        n = A.shape[0]
        if self.slew_V_per_sample is not None:
            # augment the state with s_k = delta v_{k-1}; slew row: delta v_k - s_k
            A = np.block([[A, np.zeros((n, 1))], [Cv[None, :], np.zeros((1, 1))]])
            Bu, Cy, Cv = np.r_[Bu, Dv], np.r_[Cy, 0.0], np.r_[Cv, 0.0]
            rows_C, rows_D = [Cv, Cv - np.r_[np.zeros(n), 1.0]], [Dv, Dv]
        else:
            rows_C, rows_D = [Cv], [Dv]
        if self.u_min is not None or self.u_max is not None:
            rows_C.append(np.zeros(A.shape[0]))
            rows_D.append(1.0)
        structure = qp.QPStructure(A=A, B=Bu, Cz=Cy[None, :], Dz=np.array([Dy]), Cc=np.vstack(rows_C),
                                   Dc=np.asarray(rows_D, float), N=N)
        backend = qp.DEFAULT_BACKEND if self.backend == "default" else self.backend
        t0 = time.perf_counter()
        solver = qp.make_solver(structure, backend)
        vmin, vmax = self.limits(model)
        prior = self.prior_margin(model, vmin, vmax)
        return Workspace(self, model, loop, structure=structure, solver=solver, vmin=vmin, vmax=vmax,
                         margin=prior, prior_margin=prior, seed_prior=self.friction_margin(model, vmin, vmax), last_result=None, v_pred=None, pred_errors=[], last_trial=None,
                         seed_errors=[], pending_seed=False, last_u_applied=None,
                         setup_time_s=time.perf_counter() - t0)

    def friction_margin(self, model: Rig, vmin: float, vmax: float) -> float:
        r""":math:`\kappa (F_s + |F_{off}|)/K`: the friction the nominal model knows of, as a command."""
        fr = model.friction
        force = getattr(fr, "Fs", 0.0) + abs(getattr(fr, "offset", 0.0))
        return float(min(self.margin_factor * force / model.actuator.gain, 0.95 * 0.5 * (vmax - vmin)))

    def prior_margin(self, model: Rig, vmin: float, vmax: float) -> float:
        """The margin before any measurement (see ``margin_V``)."""
        if self.margin_V is not None:
            return float(self.margin_V)
        return self.friction_margin(model, vmin, vmax)

    # ------------------------------------------------------------------ update
    def observe(self, ws: Workspace, v_measured: np.ndarray) -> float | None:
        """Record the prediction error of the trial just run and adapt the margin."""
        if ws.v_pred is None:
            return None
        err = float(np.max(np.abs(v_measured - ws.v_pred)))
        ws.pred_errors.append(err)
        if ws.pending_seed:
            ws.seed_errors.append(err)
            ws.pending_seed = False
        recent = max(ws.pred_errors[-3:])
        ws.margin = float(min(self.margin_max_V, max(self.margin_min_V, self.margin_factor * recent)))
        return err

    def qp_data(self, ws: Workspace, u: np.ndarray, e: np.ndarray, v: np.ndarray):
        from .. import qp

        lo, hi = self._bounds(ws, v, u)
        rho = self.wdu + self.wu
        return qp.QPData(zref=e, Wz=2.0 * self.we, r=2.0 * rho, q=2.0 * self.wu * u, lo=lo, hi=hi)

    def _bounds(self, ws: Workspace, v_base: np.ndarray, u_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the constraint rows on the change ``w``: tightened command limits around
        ``v_base``, optional slew rate, optional bounds on ``u_base + w``."""
        N = ws.N
        m = ws.margin
        lo = [np.full(N, ws.vmin + m) - v_base]
        hi = [np.full(N, ws.vmax - m) - v_base]
        if self.slew_V_per_sample is not None:
            dv = np.diff(v_base, prepend=0.0)
            lo.append(-self.slew_V_per_sample - dv)
            hi.append(self.slew_V_per_sample - dv)
        if self.u_min is not None or self.u_max is not None:
            lo.append(np.full(N, -np.inf if self.u_min is None else self.u_min) - u_base)
            hi.append(np.full(N, np.inf if self.u_max is None else self.u_max) - u_base)
        return np.column_stack(lo), np.column_stack(hi)

    def verify(self, ws: Workspace, v: np.ndarray, w: np.ndarray) -> tuple[bool, np.ndarray, float]:
        """Independent check of the predicted command with the lifted operator."""
        v_pred = v + ws.loop.T_vu @ w
        viol = float(max(np.max(v_pred - (ws.vmax - ws.margin)), np.max((ws.vmin + ws.margin) - v_pred), 0.0))
        ok = bool(np.all(np.isfinite(v_pred))) and viol <= self.verify_tol_V
        return ok, v_pred, viol

    def update(self, ws: Workspace, u: np.ndarray, e: np.ndarray, trial=None) -> Update:
        if trial is None:
            raise ParameterError("ConstrainedNormOptimalILC.update: expected the measured trial (its command v)")
        v = np.asarray(trial.v, dtype=float)
        pred_err = self.observe(ws, v)
        if ws.vmin + ws.margin >= ws.vmax - ws.margin:
            ws.v_pred = v + 0.0
            return Update(u.copy(), status="fallback-infeasible",
                          info={"margin_V": ws.margin, "prediction_error_V": pred_err,
                                "reason": "the margin leaves no admissible command range"})
        data = self.qp_data(ws, u, e, v)
        res = ws.solver.solve(data, warm_start=ws.last_result)
        info = {"margin_V": ws.margin, "prediction_error_V": pred_err, "qp_status": res.status,
                "qp_iterations": res.iterations, "qp_solve_time_s": res.solve_time_s, "qp_backend": res.backend,
                "qp_max_violation": res.max_violation}
        ws.last_trial = (np.asarray(trial.r, float), v, u)
        ws.last_u_applied = np.asarray(trial.u, float)
        if res.status != "optimal" or not np.all(np.isfinite(res.w)):
            ws.v_pred = v + 0.0  # keeping u keeps the command (up to noise)
            return Update(u.copy(), status=f"fallback-{res.status}", info=info)
        ok, v_pred, viol = self.verify(ws, v, res.w)
        info["verified_violation_V"] = viol
        if not ok:
            ws.v_pred = v + 0.0
            return Update(u.copy(), status="fallback-unverified", info=info)
        ws.last_result = res
        ws.last_trial = (np.asarray(trial.r, float), v, u + res.w)
        ws.last_u_applied = np.asarray(trial.u, float)
        ws.v_pred = v_pred
        info["predicted_max_abs_command_V"] = float(np.max(np.abs(v_pred)))
        return Update(u + res.w, status="optimal", info=info)

    # ------------------------------------------------------------ reference change
    def on_reference_change(self, ws: Workspace, r_new: np.ndarray, u_candidate: np.ndarray) -> np.ndarray:
        r"""Project the learned signal a new reference starts from onto the command limits.

        The command of the first trial on ``r_new`` is predicted by the linear model,
        :math:`\hat v = T_{vr} r_{new} + T_{vu} u`, and the margin is raised to
        :math:`\kappa \max_k |v_j - (T_{vr} r_j + T_{vu} u_j)|`, the nonlinear residual
        (friction, noise) of the last measured command, and to :math:`\kappa` times the
        largest prediction error observed on earlier first trials of a reference
        (until one has been observed: :math:`\kappa (F_s + |F_{off}|)/K`, the friction the
        nominal model knows of, as a command: the linear prediction misses the breakaway);
        then :math:`u = \arg\min \|u - u_c\|^2` s.t. the tightened limits. Used for NN
        seeds and for a kept learned signal alike, so the law respects its limits from
        the first trial on a new reference.
        """
        from .. import qp

        N = ws.N
        u_c = np.asarray(u_candidate, float)
        L = ws.loop
        if ws.last_trial is None:
            # nothing measured yet: the unmodelled part of the command is unknown
            u_prev, resid = np.zeros(N), max(ws.prior_margin, ws.seed_prior)
        else:
            r_prev, v_prev, u_prev = ws.last_trial
            # nonlinear residual of the last measured command w.r.t. the linear prediction
            resid = float(np.max(np.abs(v_prev - (L.T_vr @ r_prev + L.T_vu @ ws.last_u_applied))))
        base = L.T_vr @ r_new + L.T_vu @ u_prev
        # margin of the first trial on the new reference: the larger of the running margin, the
        # residual of the last command, and the prediction errors seen on earlier first trials
        # (an observed first-trial error is honoured even above margin_max_V, up to the half range)
        cand = [ws.margin] + ([self.margin_factor * resid] if ws.last_trial is not None else [resid])
        m = min(self.margin_max_V, max(cand))
        if ws.seed_errors:
            m = max(m, self.margin_factor * max(ws.seed_errors))
        else:
            m = max(m, ws.prior_margin, ws.seed_prior)
        ws.margin = float(min(m, 0.95 * 0.5 * (ws.vmax - ws.vmin)))
        ws.pending_seed = True
        if ws.vmin + ws.margin >= ws.vmax - ws.margin:
            ws.seed_status = "fallback-infeasible"
            ws.v_pred = None
            return np.zeros(N)
        lo, hi = self._bounds(ws, base, u_prev)
        data = qp.QPData(zref=np.zeros(N), Wz=0.0, r=2.0, q=-2.0 * (u_c - u_prev), lo=lo, hi=hi)
        res = ws.solver.solve(data)
        if res.status != "optimal" or not np.all(np.isfinite(res.w)):
            ws.seed_status = f"seed-fallback-{res.status}"
            w = np.zeros(N)  # keep u_prev, the last verified signal
        else:
            ok, _, _ = self.verify(ws, base, res.w)
            w = res.w if ok else np.zeros(N)
            ws.seed_status = "seed-projected" if ok else "seed-fallback-unverified"
        ws.v_pred = base + ws.loop.T_vu @ w
        ws.last_result = None  # the active set of the old reference is no warm start for the new one
        return u_prev + w
