"""Constrained norm-optimal ILC: a structured QP on the total actuator command, with a
prediction-error model that shrinks the step where the linear prediction cannot be trusted."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..plant import Rig
from ..projection import farther_than_zero
from .base import Update, Workspace, check_weight, model_loop
from .linear import LinearUpdate
from .trust_region import TrustRegionSteps

__all__ = ["ConstrainedNormOptimalILC", "ConstrainedWorkspace", "GUARANTEE"]

#: The guarantee, stated once in the same words here, in ``docs/theory.md`` and in the README.
GUARANTEE = (
    "The first trial is feedback alone (or the signal a reference starts from) and is not constrained by the law. "
    "From the first update on, the requested command of every trial the law plans stays within the limits "
    "whenever the realized prediction error stays within the margin the law reserved for it; "
    "a trial where either fails is marked limit-missed or prediction-unreliable, the margin is raised, the next "
    "step starts again from the last trial that stayed within the limits, and after max_marked_trials marked "
    "trials in a row the law holds the last safe learned signal. The amplifier's saturation remains the hard "
    "bound: no applied command ever leaves the limits."
)


@dataclass(eq=False)
class ConstrainedWorkspace(Workspace):
    """What :meth:`ConstrainedNormOptimalILC.prepare` builds and what the law carries from trial to trial.

    Built once: ``structure`` (the QP's state-space structure), ``solver`` (the backend's solver object),
    ``setup_time_s``, the limits ``vmin``/``vmax`` (V) and the priors ``prior_margin`` (first-update margin,
    V) and ``seed_prior`` (the friction the nominal model knows of, as a command, V). Per trial (plain data,
    saved by the session after every trial): the rest.
    """

    structure: Any = None
    solver: Any = None
    setup_time_s: float = 0.0
    vmin: float = -1.5
    vmax: float = 1.5
    prior_margin: float = 0.05
    seed_prior: float = 0.0
    #: margins reserved on the command limits and on the slew limit, V
    margin: float = 0.05
    slew_margin: float = 0.0
    #: previous QP answer (warm start)
    last_result: Any = None
    #: predicted requested command of the next trial, V, and the margins reserved for it
    v_pred: np.ndarray | None = None
    reserved_margin: float | None = None
    reserved_slew_margin: float | None = None
    #: predicted output change ||G w||_inf of the step into the next trial, mm
    step_mm: float | None = None
    #: observed prediction errors (V) and their ratios to the step, per trial; the same for the slew row
    #: and for seeded start signals
    pred_errors: list = field(default_factory=list)
    ratios: list = field(default_factory=list)
    slew_errors: list = field(default_factory=list)
    slew_ratios: list = field(default_factory=list)
    seed_errors: list = field(default_factory=list)
    #: a seeded start signal awaits its first measurement; what happened to it
    pending_seed: bool = False
    seed_status: str | None = None
    #: consecutive marked (prediction-unreliable) trials; holding the last safe signal
    marked_in_row: int = 0
    holding: bool = False
    #: last trial within the limits on this reference: its learned signal, error and command
    safe_u: np.ndarray | None = None
    safe_e: np.ndarray | None = None
    safe_v: np.ndarray | None = None
    #: the signal this reference started from
    start_u: np.ndarray | None = None
    last_trial: Any = None
    last_u_applied: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class ConstrainedNormOptimalILC(TrustRegionSteps):
    r"""Norm-optimal ILC subject to limits on the total actuator command.

    .. math::

        u_{j+1} = u_b + \arg\min_w \; \|e_b - G w\|^2_{W_e} + \|w\|^2_{W_{\Delta u}}
        + \|u_b + w\|^2_{W_u}

        \text{s.t.}\quad v_{\min} + m(\delta) \le v_b + T_{vu} w \le v_{\max} - m(\delta),
        \quad |G w| \le \delta,

        \qquad |\Delta(v_b + T_{vu} w)_k| \le s_{\max} - m_s(\delta)\ \text{(optional)},
        \quad u_{\min} \le u_b + w \le u_{\max}\ \text{(optional)},

    where :math:`(u_b, e_b, v_b)` is the base trial: the trial just run, or, if its
    requested command left the limits, the last trial that stayed within them;
    :math:`v_b` is its **measured requested** command and :math:`T_{vu}` the lifted map
    from learned signal to total command of the nominal model, so that the next
    command is predicted as :math:`\hat v = v_b + T_{vu} w` (the last measured requested
    command plus the lifted increment).

    **Prediction-error model.** The friction responds to the change of *motion*, not of
    the command: on the voice coil (LuGre, serial) a step that changed the command by
    0.027 V moved the output by 2.9 mm and missed the command by 0.29 V. Measured
    against the predicted output change :math:`\|G w\|_\infty`, the error of
    :math:`\hat v` was 0.06-0.13 V/mm for first steps scaled by 0.02 .. 1 and on later
    trials, on top of a 0.006-0.007 V noise floor. Hence

    .. math::

        \max_k |v_{j+1} - \hat v_{j+1}| \lesssim \rho\,\delta + \varepsilon_0,\qquad
        m(\delta) = \kappa\,\hat\rho\,\delta + \varepsilon_0,

    with :math:`\delta` the trust radius on the predicted output change (mm),
    :math:`\varepsilon_0` = ``margin_min_V`` (noise floor), :math:`\kappa` =
    ``margin_factor``, and :math:`\hat\rho` the largest of the last ``margin_memory``
    observed ratios :math:`\rho_j = (\varepsilon_j - \varepsilon_0)^+ / \max(\|G w_{j-1}\|_\infty,
    0.1\,\text{mm})` (``ratio_prior`` before any; steps below 0.1 mm give no ratio).
    The slew rows have the same model with their own ratio, from the observed slew
    prediction error :math:`\max_k |\Delta v_k - \Delta\hat v_k|`. Nothing caps the
    margin below what was observed: where the room is too small for :math:`m(\delta)`,
    the radius shrinks. Per update: one QP with the floor margin :math:`\varepsilon_0`
    and no radius gives the step the law wants, :math:`\delta_1 = \|G w_1\|_\infty`; then
    one QP with radius :math:`\delta_1` if the base command leaves room for
    :math:`m(\delta_1)`, else with the largest radius whose margin the base command
    leaves room for (:math:`m(\delta) = R`, :math:`R` the smallest room), else (the base
    command must move inward) radii :math:`\delta_1 2^{-i}`, :math:`i = 0..4`, until one
    is feasible.

    The first-sample anchor of the slew rows: :math:`\Delta v_0 = v_0 - v_{-1}` with
    :math:`v_{-1} = 0` V, the rig at rest with zero command before the trial. The
    tightened slew limit never goes below a quarter of the limit (the noise floor of the
    slew alone is 0.008-0.009 V/sample on the voice coil: a 0.01 V/sample limit cannot be
    guaranteed; ``slew_margin_V`` says by how much it may be exceeded).

    Statuses (``Update.status``, flags in ``Update.info``): ``"optimal"``;
    ``"limit-missed"`` (the trial's requested command left the limits by more than
    ``limit_tol_V``); ``"prediction-unreliable"`` (its prediction error, of the command
    or of the slew, exceeded the margin reserved for it); ``"holding"`` (after
    ``max_marked_trials`` marked trials in a row: the last safe learned signal is kept
    until the next reference change); ``"fallback-<qp status>"``, ``"fallback-unverified"``,
    ``"fallback-infeasible"`` (the base signal is kept); the bounded fallbacks of an update
    whose QPs spent the work budget ``qp_max_factorizations``: ``"budget-scaled-step"`` (the
    pass-1 step scaled by the largest :math:`t \in (0, 1]` that meets every row of the step's
    QP, verified like any answer; ``info["budget_step_scale"]``) and ``"fallback-budget"`` (no
    such scale, or pass 1 itself spent the budget: the base signal is kept). The first trial is
    never marked (flags only).

    Guarantee. The first trial is feedback alone (or the signal a reference starts from)
    and is not constrained by the law. From the first update on, the requested command of
    every trial the law plans stays within the limits whenever the realized prediction
    error stays within the margin the law reserved for it; a trial where either fails is
    marked limit-missed or prediction-unreliable, the margin is raised, the next step
    starts again from the last trial that stayed within the limits, and after
    max_marked_trials marked trials in a row the law holds the last safe learned signal.
    The amplifier's saturation remains the hard bound: no applied command ever leaves the
    limits.

    On the nominal linear plant (zero prediction error) the weighted error
    :math:`\|e\|^2_{W_e} + \|u\|^2_{W_u}` does not increase, since :math:`w = 0` is
    feasible for every QP whose base command has room :math:`\varepsilon_0`. Every solver
    answer is checked against the limits and the radius with the lifted operators before
    it is used.

    The QP has the closed-loop states as variables (a banded KKT system, never an
    N×N Hessian) and is solved by :mod:`nnilc_opt.qp`.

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
        Margin of the first trial on a reference before any first-trial error has been
        observed (:meth:`on_reference_change`; default 0.05 V); ``None`` takes
        :math:`\kappa (F_s + |F_{off}|)/K`, the friction the nominal model knows of, as a
        command. The updates take their margin from the error model.
    margin_factor : float
        :math:`\kappa` (default 1.5).
    margin_min_V : float
        :math:`\varepsilon_0`, the noise floor of the prediction error (default 0.01 V;
        measured on the simulator: 0.006-0.007 V on the command, 0.008-0.009 V/sample on
        its slew).
    margin_max_V : float or None
        Largest margin the law reserves; the trust radius shrinks so that
        :math:`m(\delta)` fits (``None``: 95% of the half range).
    ratio_prior : float
        :math:`\hat\rho` before any observation, V per mm of predicted output change
        (default 0.15: above the 0.06-0.13 V/mm measured on the voice coil, serial and
        parallel).
    margin_memory : int
        Number of past ratios :math:`\hat\rho` is the largest of (default 3).
    limit_tol_V : float
        Tolerance of the ``limit-missed`` test (default 0.02 V, three noise floors).
    max_marked_trials : int
        Marked trials in a row after which the law holds (default 3).
    backend : str
        QP backend (see :mod:`nnilc_opt.qp`); ``"default"`` is the measured fastest exact one.
    verify_tol_V : float
        Tolerance of the independent limit check.
    qp_max_factorizations : int or None
        Work budget of one update on the banded backend: band LU factorizations over all its
        QP solves (deterministic, unlike a time limit; about 5-8 ms each at N = 6000 on an idle
        machine, so 8 bounds an update near 70 ms). Within it only the PDAS attempts run, never
        the interior-point crossover; past it the bounded fallbacks above. ``None`` (default):
        no bound, the exact answers (the crossover may run: 0.2-4 s at N = 6000; on binding
        tasks a budget of 8 makes most updates ``budget-scaled-step`` and learns more slowly,
        e.g. +-0.8 V, 20 mm at 0.5 Hz, N = 1500: 0.12 mm² after 16 trials against 0.004 exact).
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
    margin_max_V: float | None = None
    ratio_prior: float = 0.15
    margin_memory: int = 3
    limit_tol_V: float = 0.02
    max_marked_trials: int = 3
    backend: str = "default"
    verify_tol_V: float = 1e-6
    qp_max_factorizations: int | None = None
    name: str = "constrained-noilc"

    def __post_init__(self):
        own = "ConstrainedNormOptimalILC"
        check_weight(own, "we", self.we, positive=True)
        check_weight(own, "wdu", self.wdu)
        check_weight(own, "wu", self.wu)
        if self.wdu + self.wu <= 0:
            raise ParameterError(f"{own}.wdu: expected wdu + wu > 0")
        for f in ("margin_min_V", "verify_tol_V", "ratio_prior", "limit_tol_V"):
            check_weight(own, f, getattr(self, f))
        for f in ("margin_V", "margin_max_V"):
            if getattr(self, f) is not None:
                check_weight(own, f, getattr(self, f))
        check_weight(own, "margin_factor", self.margin_factor, positive=True)
        if self.qp_max_factorizations is not None:
            x = self.qp_max_factorizations
            if not isinstance(x, (int, np.integer)) or isinstance(x, bool) or x < 1:
                raise ParameterError(f"{own}.qp_max_factorizations: expected an integer >= 1 or None, got {x!r}")
        for f in ("margin_memory", "max_marked_trials"):
            x = getattr(self, f)
            if not isinstance(x, (int, np.integer)) or isinstance(x, bool) or x < 1:
                raise ParameterError(f"{own}.{f}: expected an integer >= 1, got {x!r}")
        if self.v_min is not None and self.v_max is not None and not self.v_min < self.v_max:
            raise ParameterError(f"{own}.v_max: expected > v_min = {self.v_min}, got {self.v_max}")
        if self.slew_V_per_sample is not None:
            check_weight(own, "slew_V_per_sample", self.slew_V_per_sample, positive=True)
        if self.u_min is not None and self.u_max is not None and not self.u_min < self.u_max:
            raise ParameterError(f"{own}.u_max: expected > u_min = {self.u_min}, got {self.u_max}")

    # ------------------------------------------------------------------ prepare
    def limits(self, model: Rig) -> tuple[float, float]:
        lo = model.v_min if self.v_min is None else self.v_min
        hi = model.v_max if self.v_max is None else self.v_max
        if not lo < hi:
            raise ParameterError(f"ConstrainedNormOptimalILC.v_max: expected > v_min = {lo}, got {hi}")
        return lo, hi

    def prepare(self, model: Rig, N: int) -> Workspace:
        """Build the QP structure and solver; the per-trial state is plain data (numbers,
        arrays, lists, ``None``) plus ``last_result``, so a session can save and restore it."""
        from .. import qp

        loop = model_loop(model, N)
        if not getattr(model, "has_command", True):
            raise ParameterError("ConstrainedNormOptimalILC: the model has no command maps (Gvr, Gvu); the command "
                                 "limits cannot be predicted. Build the problem with them "
                                 "(ILCProblem.from_closed_loops(..., Gvr=..., Gvu=...) or from_plant_controller)")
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
        rows_C.append(Cy)  # trust-region row: the predicted change of the output, G w
        rows_D.append(Dy)
        if self.u_min is not None or self.u_max is not None:
            rows_C.append(np.zeros(A.shape[0]))
            rows_D.append(1.0)
        structure = qp.QPStructure(A=A, B=Bu, Cz=Cy[None, :], Dz=np.array([Dy]), Cc=np.vstack(rows_C),
                                   Dc=np.asarray(rows_D, float), N=N)
        backend = qp.DEFAULT_BACKEND if self.backend == "default" else self.backend
        t0 = time.perf_counter()
        solver = qp.make_solver(structure, backend)
        if isinstance(solver, qp.BandedPDASSolver):
            # one throw-away solve (no active rows): the band matrix of these weights, which the solver
            # caches, and the first touch of its work arrays are paid here, not by the first update
            # (without it the shipped campaign's first update took 2.7-5.6x its median one)
            free = np.full((N, structure.c), np.inf)
            solver.solve_active_set(qp.QPData(zref=np.zeros(N), Wz=2.0 * self.we, Ww=2.0 * (self.wdu + self.wu),
                                              cw=np.zeros(N), lo=-free, hi=free),
                                    np.zeros((N, structure.c), dtype=np.int8))
        vmin, vmax = self.limits(model)
        prior = self.prior_margin(model, vmin, vmax)
        return ConstrainedWorkspace(self, model, loop, structure=structure, solver=solver,
                                    setup_time_s=time.perf_counter() - t0, vmin=float(vmin), vmax=float(vmax),
                                    prior_margin=float(prior), margin=float(prior),
                                    seed_prior=float(self.friction_margin(model, vmin, vmax)))

    def friction_margin(self, model: Rig, vmin: float, vmax: float) -> float:
        r""":math:`\kappa (F_s + |F_{off}|)/K`: the friction the nominal model knows of, as a command
        (0 for a model without friction or actuator description, e.g. an ILCProblem from python-control)."""
        fr = getattr(model, "friction", None)
        act = getattr(model, "actuator", None)
        if fr is None or act is None:
            return 0.0
        force = getattr(fr, "Fs", 0.0) + abs(getattr(fr, "offset", 0.0))
        return float(min(self.margin_factor * force / act.gain, 0.95 * 0.5 * (vmax - vmin)))

    def prior_margin(self, model: Rig, vmin: float, vmax: float) -> float:
        """The lower bound on the margin before any measurement (see ``margin_V``)."""
        if self.margin_V is not None:
            return float(self.margin_V)
        return self.friction_margin(model, vmin, vmax)

    # ------------------------------------------------------------------ linear form
    def unconstrained(self):
        """The unconstrained counterpart: :class:`~nnilc_opt.laws.NormOptimalILC` with the same weights."""
        from .norm_optimal import NormOptimalILC

        return NormOptimalILC(we=self.we, wdu=self.wdu, wu=self.wu, method="riccati")

    def linear_workspace(self, model: Rig, N: int) -> Workspace:
        """The workspace :meth:`linear_form` needs: the unconstrained counterpart's (no QP set-up)."""
        return self.unconstrained().prepare(model, N)

    def linear_form(self, ws: Workspace) -> LinearUpdate:
        """The unconstrained counterpart's linear form (the constraints inactive), marked ``constrained``."""
        from dataclasses import replace

        un = self.unconstrained()
        uws = ws if isinstance(ws.law, type(un)) else un.prepare(ws.model, ws.N)
        return replace(un.linear_form(uws), name=self.name, constrained=True,
                       notes=("constrained law analysed as its unconstrained counterpart (constraints inactive)",))

    # ------------------------------------------------------------------ update
    def update(self, ws: Workspace, u: np.ndarray, e: np.ndarray, trial=None) -> Update:
        if trial is None:
            raise ParameterError("ConstrainedNormOptimalILC.update: expected the measured trial (its command v)")
        v = np.asarray(trial.v, dtype=float)
        u = np.asarray(u, dtype=float)
        e = np.asarray(e, dtype=float)
        obs = self.observe(ws, v)
        excess = float(max(np.max(v - ws.vmax), np.max(ws.vmin - v), 0.0))
        missed = excess > self.limit_tol_V
        unreliable = False
        if obs["prediction_error_V"] is not None and ws.reserved_margin is not None:
            unreliable = obs["prediction_error_V"] > ws.reserved_margin + 1e-12
        if obs["slew_prediction_error_V"] is not None and ws.reserved_slew_margin is not None:
            unreliable |= obs["slew_prediction_error_V"] > ws.reserved_slew_margin + 1e-12
        first = ws.v_pred is None and ws.start_u is None
        if ws.start_u is None:
            ws.start_u = u.copy()
        marked = (missed or unreliable) and not first
        ws.marked_in_row = ws.marked_in_row + 1 if marked else 0
        if not missed:
            ws.safe_u, ws.safe_e, ws.safe_v = u.copy(), e.copy(), v.copy()
        ws.last_trial = (np.asarray(trial.r, float), v, u)
        ws.last_u_applied = np.asarray(trial.u, float)
        info = {**obs, "reserved_margin_V": ws.reserved_margin, "limit_excess_V": excess,
                "limit_missed": bool(missed), "prediction_unreliable": bool(unreliable),
                "marked_in_row": ws.marked_in_row, "ratio_estimate": self.ratio(ws)}
        if self.slew_V_per_sample is not None:
            info["slew_V_per_sample_max"] = float(np.max(np.abs(np.diff(v, prepend=0.0))))
            info["slew_ratio_estimate"] = self.ratio(ws, slew=True)
        # the status names the mark of a planned trial first (the first trial is feedback alone: flags only)
        mark = None if not marked else ("limit-missed" if missed else "prediction-unreliable")

        if ws.holding or ws.marked_in_row >= self.max_marked_trials:
            ws.holding = True
            return self._hold(ws, u, v, info)

        # base of the step: this trial, or the last one within the limits
        if missed and ws.safe_u is not None:
            u_b, e_b, v_b = ws.safe_u, ws.safe_e, ws.safe_v
            info["base"] = "last-safe-trial"
        else:
            u_b, e_b, v_b = u, e, v
            info["base"] = "this-trial"
        step = self._plan(ws, u_b, e_b, v_b, info)
        if step is None:
            status = info.pop("_fallback")
            ws.v_pred, ws.step_mm = v_b + 0.0, 0.0
            ws.reserved_margin = self.margin_min_V
            ws.reserved_slew_margin = None
            info["margin_V"] = ws.reserved_margin
            return Update(u_b.copy(), status=mark or status, info=info)
        w, v_pred, m, m_s, res = step
        ws.last_result = res
        ws.v_pred, ws.step_mm = v_pred, float(np.max(np.abs(ws.loop.G @ w)))
        ws.reserved_margin, ws.margin = m, m
        ws.reserved_slew_margin = m_s if self.slew_V_per_sample is not None else None
        ws.slew_margin = m_s
        ws.last_trial = (np.asarray(trial.r, float), v, u_b + w)
        info.update({"margin_V": m, "predicted_output_change_mm": ws.step_mm,
                     "predicted_max_abs_command_V": float(np.max(np.abs(v_pred)))})
        if self.slew_V_per_sample is not None:
            info["slew_margin_V"] = m_s
        return Update(u_b + w, status=mark or ("budget-scaled-step" if "budget_step_scale" in info else "optimal"),
                      info=info)

    def _hold(self, ws: Workspace, u: np.ndarray, v: np.ndarray, info: dict) -> Update:
        """Stop learning: keep the last learned signal whose trial stayed within the limits."""
        if ws.safe_u is not None:
            u_h, v_h = ws.safe_u, ws.safe_v
            info["held_signal"] = "last-safe-trial"
        else:
            u_h, v_h = ws.start_u, v
            info["held_signal"] = "reference-start"
        ws.v_pred, ws.step_mm = v_h + 0.0, 0.0
        ws.reserved_margin = None  # a held signal is not a planned step: no new marks from it
        ws.reserved_slew_margin = None
        info["margin_V"] = ws.margin
        return Update(u_h.copy(), status="holding", info=info)

    # ------------------------------------------------------------ reference change
    def on_reference_change(self, ws: Workspace, r_new: np.ndarray, u_candidate: np.ndarray) -> np.ndarray:
        r"""Project the learned signal a new reference starts from onto the command limits.

        The command of the first trial on ``r_new`` is predicted by the linear model,
        :math:`\hat v = T_{vr} r_{new} + T_{vu} u`, with the margin
        :math:`m = \max(m_j,\ \kappa \max_k |v_j - (T_{vr} r_j + T_{vu} u_j)|,\
        \kappa \max \varepsilon_{\text{first}})`: the running margin, the nonlinear residual
        (friction, noise) of the last measured command, and the largest prediction error
        observed on earlier first trials of a reference (before any trial:
        :math:`\max(` ``margin_V`` :math:`, \kappa (F_s + |F_{off}|)/K)`). It is not capped
        below these observations, only at 95% of the half range; then
        :math:`u = \arg\min \|u - u_c\|^2` s.t. the tightened limits. Used for NN seeds and
        for a kept learned signal alike. When that projection changes the candidate's predicted
        output more than the zero signal would, :math:`\|G(u - u_c)\| > \|G u_c\|` (the limits,
        tightened by a margin near the half range, leave too little room for the candidate),
        the new reference starts from the zero signal, feedback alone, as a campaign's first
        trial does (status ``seed-fallback-zero``). A new reference restarts the safe-trial
        history and ends a ``holding`` state.
        """
        from .. import qp

        N = ws.N
        u_c = np.asarray(u_candidate, float)
        L = ws.loop
        if ws.last_trial is None:
            u_prev = np.zeros(N)
            m = max(ws.prior_margin, ws.seed_prior)
        else:
            r_prev, v_prev, u_prev = ws.last_trial
            resid = float(np.max(np.abs(v_prev - (L.T_vr @ r_prev + L.T_vu @ ws.last_u_applied))))
            m = max(ws.margin, self.margin_factor * resid)
        if ws.seed_errors:
            m = max(m, self.margin_factor * max(ws.seed_errors))
        else:
            m = max(m, ws.prior_margin, ws.seed_prior)
        ws.margin = float(min(m, 0.95 * 0.5 * (ws.vmax - ws.vmin)))
        ws.pending_seed = True
        ws.safe_u = ws.safe_e = ws.safe_v = None
        ws.marked_in_row, ws.holding, ws.step_mm = 0, False, None
        ws.reserved_margin = ws.margin
        ws.reserved_slew_margin = None
        base = L.T_vr @ r_new + L.T_vu @ u_prev
        if ws.vmin + ws.margin >= ws.vmax - ws.margin:
            ws.seed_status = "fallback-infeasible"
            ws.v_pred = None
            ws.start_u = np.zeros(N)
            return np.zeros(N)
        lo, hi = self._bounds(ws, base, u_prev, ws.margin)
        data = qp.QPData(zref=np.zeros(N), Wz=0.0, Ww=2.0, cw=-2.0 * (u_c - u_prev), lo=lo, hi=hi)
        res = ws.solver.solve(data)
        if res.status != "optimal" or not np.all(np.isfinite(res.w)):
            ws.seed_status = f"seed-fallback-{res.status}"
            w = np.zeros(N)  # keep u_prev, the last verified signal
        else:
            ok, _, _ = self.verify(ws, base, res.w)
            w = res.w if ok else np.zeros(N)
            ws.seed_status = "seed-projected" if ok else "seed-fallback-unverified"
            if ok and farther_than_zero(L, u_prev + w, u_c):
                # the tightened limits leave so little room that the projection would change the predicted
                # output more than dropping the signal does: start from feedback alone, as a first trial does
                ws.seed_status = "seed-fallback-zero"
                w = -u_prev
        ws.v_pred = base + ws.loop.T_vu @ w
        ws.last_result = None  # the active set of the old reference is no warm start for the new one
        ws.start_u = u_prev + w
        return u_prev + w
