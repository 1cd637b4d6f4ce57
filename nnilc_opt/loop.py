"""The single trial loop: any law, any plant, a reference schedule, optional filtering and seeding.

.. code-block:: text

    for j in trials:
        r_j            <- schedule (a reference change may call the seeder)
        trial_j        <- plant.run(r_j, u_j, seed_j)          (simulator, linear model, real rig)
        y_f            <- filter(trial_j)                       (none, Kalman, RTS)
        e_j            <- r_j - y_f
        u_{j+1}        <- law.update(ws, u_j, e_j, trial_j)     (checked: finite, within limits)

Plant-model mismatch is nothing more than a plant built from another rig than
the model handed to ``law.prepare``. The loop never knows which law it runs.

Safety: every learned signal that leaves the loop towards a plant is checked to
be finite; the plant (simulator or hardware adapter) saturates the command to
the rig's limits, so no command outside them is ever applied. A non-finite or
otherwise rejected update keeps the last safe learned signal and marks the trial.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Literal, Protocol, Sequence

import numpy as np

from .errors import ConfigError, ParameterError, SignalError
from .lifted import LiftedLoop
from .plant import Rig
from .signals import Campaign, Reference, SampledReference, Trial, TrialRecord, as_signal
from .sim import SimOptions, simulate_trial

__all__ = [
    "Plant",
    "SimulatedPlant",
    "LinearPlant",
    "Schedule",
    "FilterSettings",
    "Seeder",
    "run_campaign",
]


class Plant(Protocol):
    """What the loop needs from a plant: one trial for a reference and a learned signal."""

    rig: Rig

    def run(self, r: np.ndarray, u: np.ndarray, seed: int) -> Trial: ...


@dataclass(frozen=True, eq=False)
class SimulatedPlant:
    """The nonlinear simulator of :mod:`nnilc_opt.sim` as a plant."""

    rig: Rig
    options: SimOptions = SimOptions()

    def run(self, r, u, seed):
        return simulate_trial(self.rig, r, u, seed, options=self.options)


class LinearPlant:
    """A linear closed loop (a rig's without friction, or any :class:`~nnilc_opt.systems.ILCProblem`'s)
    through its lifted operators.

    ``y = T_yr r + G u + d`` with an optional repeating output disturbance ``d``
    (mm) and seeded white measurement noise of ``noise_std_mm``. The command is
    the linear prediction ``v = T_vr r + T_vu u`` (the applied command is its
    saturation; the output is linear, i.e. as if the amplifier did not saturate).

    ``rig`` is a :class:`Rig` or an ILCProblem (built from python-control or scipy systems,
    e.g. ``ILCProblem.from_plant_controller(P_true, C, dt)``): the plant-model mismatch of a
    campaign is a ``LinearPlant`` of another problem than the model handed to the law.
    """

    def __init__(self, rig: Rig, N: int, d=None, noise_std_mm: float = 0.0):
        from .laws.base import is_model

        if not is_model(rig):
            raise ParameterError(f"LinearPlant.rig: expected a Rig or an ILCProblem, got {type(rig).__name__}")
        self.rig = rig
        self.loop = LiftedLoop.from_rig(rig, N)
        self.d = np.zeros(N) if d is None else as_signal(d, "d", N)
        self.noise_std_mm = float(noise_std_mm)

    def run(self, r, u, seed):
        L = self.loop
        y_true = L.T_yr @ r + L.G @ u + self.d
        y = y_true + (self.noise_std_mm * np.random.default_rng(seed).standard_normal(r.size) if self.noise_std_mm else 0.0)
        v = L.T_vr @ r + L.T_vu @ u
        return Trial(r=np.asarray(r, float), y=y, y_true=y_true, u=np.asarray(u, float), v=v,
                     v_applied=np.clip(v, self.rig.v_min, self.rig.v_max),
                     saturated=(v > self.rig.v_max) | (v < self.rig.v_min), meta={"plant": "linear"})


@dataclass(frozen=True)
class Schedule:
    """A reference schedule: ``(reference, number of trials)`` segments, run in order.

    Example: ``Schedule(((Reference(frequency_hz=0.6), 10), (Reference(frequency_hz=0.7), 10)))``.
    """

    segments: tuple

    def __post_init__(self):
        if not self.segments:
            raise ConfigError("schedule: expected at least one (reference, trials) segment")
        for i, seg in enumerate(self.segments):
            if len(seg) != 2 or not isinstance(seg[0], (Reference, SampledReference)) \
                    or not isinstance(seg[1], (int, np.integer)) or seg[1] < 1:
                raise ConfigError(f"schedule.segments[{i}]: expected (Reference, trials >= 1), got {seg!r}")
        d = {round(seg[0].duration_s, 9) for seg in self.segments}
        if len(d) != 1:
            raise ConfigError(f"schedule: every reference must have the same duration, got {sorted(d)}")

    @classmethod
    def single(cls, ref: Reference, trials: int) -> "Schedule":
        return cls(((ref, int(trials)),))

    @property
    def trials(self) -> int:
        return int(sum(n for _, n in self.segments))

    def expand(self) -> list[Reference]:
        return [ref for ref, n in self.segments for _ in range(n)]


@dataclass(frozen=True)
class FilterSettings:
    """Filtering of the measured output before the update (paper Sec. II-C; ``docs/kalman.md``).

    ``mode``: ``"none"``, ``"kalman"`` (causal, as on the rig) or ``"rts"``
    (whole-trial Rauch-Tung-Striebel smoother, zero lag). ``model``:

    * ``"actuator"``: the nominal actuator (position mm, velocity mm/s) driven by the
      applied command (paper Table 2's filter);
    * ``"kinematic"``: a constant-velocity model with no input (the velocity a random walk);
    * ``"disturbance"``: the actuator plus a force state ``d`` (N) against the motion
      (friction), a random walk or a first-order Gauss-Markov process (``disturbance``,
      ``tau_s``), increment variance ``Qd`` (N² per sample);
    * ``"trial-to-trial"``: the disturbance model with the previous trial's smoothed force
      estimate as a known input; ``d`` is then the trial-to-trial change. The previous
      estimate is read from ``trial.meta["disturbance_prior_N"]`` (set by whoever holds the
      trials: see ``docs/kalman.md``); without it (the first trial) the prior is zero.

    ``Qn`` (2x2 for position and velocity: mm², (mm/s)² per sample) and ``R`` (mm²): None
    (the default) is paper Table 2 (``diag(1e-5, 1e4)``, 1 mm²) for the actuator and kinematic
    models, and ``diag(0, 1)`` with ``R`` = the model rig's sensor variance (noise² + LSB²/12)
    for the disturbance models. ``gain``: the optimal time-varying gains from ``P0 = 0`` or the
    steady-state (DARE) gain.
    """

    mode: Literal["none", "kalman", "rts"] = "none"
    Qn: tuple | None = None
    R: float | None = None
    model: Literal["actuator", "kinematic", "disturbance", "trial-to-trial"] = "actuator"
    Qd: float = 1.0
    disturbance: Literal["random-walk", "gauss-markov"] = "random-walk"
    tau_s: float = 0.05
    gain: Literal["time-varying", "steady-state"] = "time-varying"

    def __post_init__(self):
        import math

        from .estimation import KalmanSettings

        if self.mode not in ("none", "kalman", "rts"):
            raise ConfigError(f"filter.mode: expected 'none', 'kalman' or 'rts', got {self.mode!r}")
        if self.model not in FILTER_MODELS:
            raise ConfigError(f"filter.model: expected one of {', '.join(repr(m) for m in FILTER_MODELS)}, "
                              f"got {self.model!r}")
        if self.disturbance not in ("random-walk", "gauss-markov"):
            raise ConfigError(f"filter.disturbance: expected 'random-walk' or 'gauss-markov', got {self.disturbance!r}")
        if self.gain not in ("time-varying", "steady-state"):
            raise ConfigError(f"filter.gain: expected 'time-varying' or 'steady-state', got {self.gain!r}")
        for name, lo_open in (("Qd", False), ("tau_s", True)):
            v = getattr(self, name)
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) \
                and (v > 0 if lo_open else v >= 0)
            if not ok:
                unit = "N² per sample, >= 0" if name == "Qd" else "s, > 0"
                raise ConfigError(f"filter.{name}: expected a finite number ({unit}), got {v!r}")
        if self.Qn is None:
            object.__setattr__(self, "Qn", TABLE2_QN if self.model in ("actuator", "kinematic") else DISTURBANCE_QN)
        try:
            ks = KalmanSettings(Qn=self.Qn, R=1.0 if self.R is None else self.R)
        except ParameterError as exc:
            raise ConfigError(f"filter: {exc}") from None
        if ks.n != 2:
            raise ConfigError(f"filter.Qn: expected a 2x2 matrix (position mm², velocity (mm/s)²), got {ks.n}x{ks.n}")
        object.__setattr__(self, "Qn", ks.Qn)
        if self.R is not None:
            object.__setattr__(self, "R", ks.R)

    def r_for(self, model: Rig) -> float:
        """The measurement variance used with ``model`` (mm²): ``R``, or its default (class docstring)."""
        if self.R is not None:
            return float(self.R)
        if self.model in ("actuator", "kinematic"):
            return 1.0
        s = model.sensor
        return float(s.noise_std_mm ** 2 + s.lsb_mm ** 2 / 12.0) or 1e-12


#: The filter models of :class:`FilterSettings`.
FILTER_MODELS = ("actuator", "kinematic", "disturbance", "trial-to-trial")
#: Paper Table 2's process noise (mm², (mm/s)² per sample): the default of the actuator and kinematic models.
TABLE2_QN = ((1e-5, 0.0), (0.0, 1e4))
#: Default position/velocity process noise of the disturbance models (mm², (mm/s)² per sample).
DISTURBANCE_QN = ((0.0, 0.0), (0.0, 1.0))


#: Seeder hook: (new reference r, ts, context dict) -> initial learned signal for it.
Seeder = Callable[[np.ndarray, float, dict], np.ndarray]


@lru_cache(maxsize=32)
def _filter_model(fs: FilterSettings, model: Rig):
    """(F, B, H, KalmanSettings) of the filter: built once per (settings, model), not per trial.

    B has one column (the command, V) for the actuator model, none used for the kinematic one,
    and two (command V, known force N) for the disturbance and trial-to-trial models, whose
    process noise is ``blockdiag(Qn, Qd)``.
    """
    from .estimation import KalmanSettings, actuator_disturbance_model, actuator_two_state_model

    if fs.model != "kinematic" and getattr(model, "linear", None) is not None:
        model.require_rigid_body(f"the Kalman filter model {fs.model!r} (filter.model; \"kinematic\" works with any "
                                 "plant)")
    a = model.actuator
    if fs.model == "kinematic":
        ks = KalmanSettings(Qn=fs.Qn, R=fs.r_for(model))
        return np.array([[1.0, model.ts], [0.0, 1.0]]), np.zeros((2, 1)), np.array([[1.0, 0.0]]), ks
    if fs.model == "actuator":
        return (*actuator_two_state_model(a.M, a.C, a.Ks, a.gain, model.ts), KalmanSettings(Qn=fs.Qn, R=fs.r_for(model)))
    gm = fs.disturbance == "gauss-markov"
    F, B, H = actuator_disturbance_model(a.M, a.C, a.Ks, a.gain, model.ts, tau_s=fs.tau_s if gm else None)
    Qn = np.zeros((3, 3))
    Qn[:2, :2] = np.asarray(fs.Qn, float)
    Qn[2, 2] = float(fs.Qd)
    return F, B, H, KalmanSettings(Qn=Qn, R=fs.r_for(model))


def _filter_output(fs: FilterSettings, model: Rig, trial: Trial) -> np.ndarray:
    """The position the update sees (mm): ``trial.y`` filtered as ``fs`` says.

    For the disturbance and trial-to-trial models the force estimate is recorded in
    ``trial.meta["disturbance_estimate_N"]`` (this mode's estimate) and
    ``trial.meta["disturbance_smoothed_N"]`` (the RTS estimate, what the next trial's
    trial-to-trial filter takes as its known input ``trial.meta["disturbance_prior_N"]``).
    """
    if fs.mode == "none":
        return trial.y
    from .estimation import estimate_states

    F, B, H, ks = _filter_model(fs, model)
    N = trial.y.size
    if fs.model == "kinematic":
        return estimate_states(trial.y, np.zeros(N), F, B, H, ks, mode=fs.mode, gain=fs.gain)[:, 0].copy()
    if fs.model == "actuator":
        return estimate_states(trial.y, trial.v_applied, F, B, H, ks, mode=fs.mode, gain=fs.gain)[:, 0].copy()
    prior = np.zeros(N)
    if fs.model == "trial-to-trial":
        p = trial.meta.get("disturbance_prior_N")
        if p is not None:
            prior = as_signal(p, "trial.meta['disturbance_prior_N']", N)
    U = np.column_stack([trial.v_applied, prior])
    X = estimate_states(trial.y, U, F, B, H, ks, mode=fs.mode, gain=fs.gain)
    Xs = X if fs.mode == "rts" else estimate_states(trial.y, U, F, B, H, ks, mode="rts", gain=fs.gain)
    trial.meta["disturbance_estimate_N"] = X[:, 2] + prior
    trial.meta["disturbance_smoothed_N"] = Xs[:, 2] + prior
    return X[:, 0].copy()


def run_campaign(law, model: Rig, plant: Plant, schedule: Schedule, *, seed: int = 0,
                 filter: FilterSettings = FilterSettings(), seeder: Seeder | None = None,
                 on_reference_change: Literal["keep", "zero"] = "keep", u0=None,
                 progress: Callable[[int, TrialRecord], None] | None = None, label: str | None = None,
                 guard=None, resume: tuple | None = None,
                 checkpoint: Callable[[int, TrialRecord, "ILCSession"], None] | None = None) -> Campaign:
    """Run ``law`` for ``schedule.trials`` trials against ``plant``, through an :class:`~nnilc_opt.session.ILCSession`.

    Parameters
    ----------
    law : Law
        Any ILC law (``prepare`` / ``update``).
    model : Rig
        The nominal model the law may know.
    plant : Plant
        What the trials run on (its rig may differ from ``model``: mismatch).
    schedule : Schedule
    seed : int
        Trial ``j`` uses noise seed ``seed + j``.
    filter : FilterSettings
    seeder : Seeder, optional
        Called at every reference change (and at the start) to give the learned
        signal the new reference starts from; without it the loop keeps the
        last learned signal (``on_reference_change="keep"``) or resets it.
    u0 : array_like, optional
        Initial learned signal of the first trial (default zero).
    guard : SessionGuard, optional
        Divergence guard of the session (default :class:`~nnilc_opt.session.SessionGuard`).
    resume : (state, records), optional
        Continue a campaign from a saved session state and the records of its finished trials.
    checkpoint : callable, optional
        ``checkpoint(j, record, session)`` after every trial (e.g. to journal it durably).

    Returns
    -------
    Campaign
    """
    from .session import ILCSession, SessionGuard

    refs = schedule.expand()
    N = int(round(refs[0].duration_s / model.ts))
    if abs(plant.rig.ts - model.ts) > 1e-12:
        raise ParameterError(f"plant.rig.ts: expected the model's ts = {model.ts}, got {plant.rig.ts}")
    if plant.rig.architecture != model.architecture:
        raise ParameterError(
            f"plant.rig.architecture: expected the model's {model.architecture!r}, got {plant.rig.architecture!r}")
    t0 = time.perf_counter()
    sess = ILCSession(law, model, N, filter=filter, seeder=seeder, on_reference_change=on_reference_change, u0=u0,
                      guard=SessionGuard() if guard is None else guard)
    prep_time = time.perf_counter() - t0
    start = 0
    if resume is not None:
        state, done = resume
        sess.restore(state)
        sess.records = list(done)
        start = sess.j
        if len(done) != start:
            raise ParameterError(f"resume: the state is at trial {start} but {len(done)} records were given")
    for j in range(start, len(refs)):
        ref = refs[j]
        u = sess.begin(ref.samples(model.ts), ref.label)
        trial = plant.run(sess.r, u, seed + j)
        rec = sess.end(trial)
        if checkpoint is not None:
            checkpoint(j, rec, sess)
        if progress is not None:
            progress(j, rec)
    return Campaign(law=label or getattr(law, "name", type(law).__name__), records=tuple(sess.records),
                    meta={"prepare_time_s": prep_time, "model": model.name, "plant": plant.rig.name,
                          "architecture": model.architecture, "filter": filter.mode, "seed": seed})
