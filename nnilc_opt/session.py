r"""The persistent ILC session: one object, one code path, for the simulator and the real rig.

An :class:`ILCSession` is built once (law, nominal model, trial length, filter, seeding,
guards). Between two trials it does exactly this:

.. code-block:: text

    u_j, v̂_j   <- session.begin(r_j, label)     seed at a reference change, predict the command
    trial_j    <- plant or rig runs (r_j, u_j)
    record_j   <- session.end(trial_j)          filter, e = r - y, law update, checks, guards

and its whole state (the law's workspace state such as constrained NOILC's margin and
last prediction, the trial index, the reference segment, the last measured trial, the
guards' history and the identity of the seeding network) can be saved after every trial
to a session file (checksummed, written atomically) and restored in another process.
:func:`nnilc_opt.loop.run_campaign` drives the simulated plant through this class; the
``nnilc-opt session`` commands drive a real rig with it, one process per trial. Same
inputs give bit-identical learned signals either way.

Predicted command (every law)
    :math:`\hat v_{j+1} = v_j + T_{vu}(u_{j+1} - u_j)`: the last **requested** command plus
    the lifted increment, so its error is the trial-to-trial change of what the linear
    model misses (friction, noise), not the friction itself. Before the first trial and at a
    reference change it is the linear prediction :math:`T_{vr} r + T_{vu} u` (the friction
    residual follows the motion and does not carry over to another reference). Its error is
    reported on every trial after the first (``command_prediction_error_V``).

Guards (every law)
    * a learned signal that is non-finite or of the wrong shape is never issued: the last
      safe signal is kept and the trial marked; one outside its physical bound
      (:func:`learned_signal_bounds`: serial, :math:`r + u` within the sensor range;
      parallel, :math:`|u|` within the command span) is never issued either: the step is
      shrunk, :math:`u_j + a (u_{law} - u_j)` with the largest :math:`a \le 1` within the
      bound (status ``step-limited``, ``info["step_scale"]``);
    * divergence: the MSE, or the requested command beyond the limits, growing on
      ``divergence_trials`` consecutive trials by a factor of at least
      ``divergence_growth`` (the command only while the MSE does not fall) is reported
      with the evidence, and (``on_divergence="hold"``,
      the default) learning stops and the learned signal of the best trial is kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np

from .atomic import sha256_bytes
from .errors import ConfigError, ParameterError, SignalError
from .laws.base import reference_change_hook
from .plant import Rig
from .signals import Trial, TrialRecord, as_signal
from .statefile import (SessionFileError, UnregisteredStateType, pack_state, read_state_file, unpack_state,
                        write_state_file)

__all__ = ["SessionGuard", "ILCSession", "SessionFileError", "pack_state", "unpack_state",
           "write_state_file", "read_state_file", "predicted_command", "learned_signal_bounds", "check_state",
           "read_session_file"]


def _is_plain(v) -> bool:
    return v is None or isinstance(v, (bool, int, float, str, np.integer, np.floating, np.bool_))


# --------------------------------------------------------------------------- the saved state's shape
def _vec(N):
    return lambda v: isinstance(v, np.ndarray) and v.ndim == 1 and v.dtype.kind in "biuf" and (N is None or v.size == N)


def _opt(f):
    return lambda v: v is None or f(v)


def _tup(*fs):
    return lambda v: isinstance(v, tuple) and len(v) == len(fs) and all(f(x) for f, x in zip(fs, v))


def _floats(v) -> bool:
    return isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def _state_schema(N: int | None) -> dict[str, tuple[Callable, str]]:
    vec = _vec(N)
    num = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)  # noqa: E731
    return {
        "fingerprint": (lambda v: isinstance(v, str), "a string"),
        "seeder_identity": (_opt(lambda v: isinstance(v, str)), "a string or null"),
        "j": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "an integer >= 0"),
        "u": (vec, f"a signal of {N or 'N'} samples"),
        "r": (_opt(vec), "a signal or null"),
        "label": (_opt(lambda v: isinstance(v, str)), "a string or null"),
        "seeded": (lambda v: isinstance(v, bool), "true or false"),
        "v_pred": (_opt(vec), "a signal or null"),
        "last": (_opt(_tup(vec, vec, vec)), "(r, u, v) or null"),
        "last_y": (_opt(vec), "a signal or null"),
        "seed_info": (lambda v: isinstance(v, dict), "an object"),
        "seed_errors": (_floats, "a list of numbers"),
        "pending_seed": (lambda v: isinstance(v, bool), "true or false"),
        "dist_prior": (_opt(_tup(_opt(lambda v: isinstance(v, str)), _vec(None))), "(label, force) or null"),
        "seg_mse": (_floats, "a list of numbers"),
        "seg_vmax": (_floats, "a list of numbers"),
        "best": (_opt(_tup(num, vec)), "(mse, u) or null"),
        "holding": (_opt(lambda v: isinstance(v, str)), "a string or null"),
        "issued": (lambda v: isinstance(v, bool), "true or false"),
        "workspace": (lambda v: isinstance(v, dict), "an object"),
    }


def check_state(state, where: str, N: int | None = None) -> dict:
    """Refuse a saved session state of the wrong shape (one :class:`SessionFileError` naming
    ``where`` and the field); return it."""
    if not isinstance(state, dict):
        raise SessionFileError(f"{where}: the session state is {type(state).__name__}, expected an object")
    schema = _state_schema(N)
    for k, (ok, want) in schema.items():
        if k not in state:
            raise SessionFileError(f"{where}: field {k!r}: missing from the session state")
        if not ok(state[k]):
            raise SessionFileError(f"{where}: field {k!r}: expected {want}, got {type(state[k]).__name__}")
    extra = sorted(set(state) - set(schema))
    if extra:
        raise SessionFileError(f"{where}: field {extra[0]!r}: not a field of a session state")
    return state


def read_session_file(path: str | Path) -> dict:
    """The state saved in a session file, checked for shape (see :func:`check_state`)."""
    return check_state(read_state_file(path, "session"), f"session: {path}")


# --------------------------------------------------------------------------- guards and helpers
@dataclass(frozen=True)
class SessionGuard:
    """Guards the session applies to every law.

    Parameters
    ----------
    divergence_trials : int
        ``K``: consecutive growing trials that make a divergence (>= 2).
    divergence_growth : float
        Overall growth factor over those ``K`` trials that counts (> 1).
    on_divergence : {"hold", "continue"}
        ``"hold"`` stops learning and keeps the learned signal of the best trial of the
        segment; ``"continue"`` only reports.
    """

    divergence_trials: int = 3
    divergence_growth: float = 2.0
    on_divergence: Literal["hold", "continue"] = "hold"

    def __post_init__(self):
        if isinstance(self.divergence_trials, bool) or not isinstance(self.divergence_trials, int) \
                or self.divergence_trials < 2:
            raise ConfigError(f"guard.divergence_trials: expected an integer >= 2, got {self.divergence_trials!r}")
        if isinstance(self.divergence_growth, bool) or not isinstance(self.divergence_growth, (int, float)) \
                or not np.isfinite(self.divergence_growth) or self.divergence_growth <= 1.0:
            raise ConfigError(f"guard.divergence_growth: expected a finite number > 1, got {self.divergence_growth!r}")
        if self.on_divergence not in ("hold", "continue"):
            raise ConfigError(f"guard.on_divergence: expected 'hold' or 'continue', got {self.on_divergence!r}")


def learned_signal_bounds(model: Rig, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Physical bounds of a learned signal: serial, ``r + u`` within the sensor's range
    (``±stroke_mm/2`` mm; a sensor without quantization has no range of its own, and then
    ``|u| <= stroke_mm``); parallel, ``|u|`` within the command span (V)."""
    sensor = getattr(model, "sensor", None)
    if model.architecture == "serial":
        if sensor is None:  # a model without a sensor description: no position bound of its own
            return np.full(r.size, -np.inf), np.full(r.size, np.inf)
        if sensor.bits:
            half = sensor.stroke_mm / 2.0
            return -half - r, half - r
        return np.full(r.size, -sensor.stroke_mm), np.full(r.size, sensor.stroke_mm)
    span = model.v_max - model.v_min
    return np.full(r.size, -span), np.full(r.size, span)


def predicted_command(loop, r_new, u_new, last: tuple | None) -> np.ndarray:
    r""":math:`\hat v = v_j + T_{vr}(r_{new} - r_j) + T_{vu}(u_{new} - u_j)`, or the linear
    :math:`T_{vr} r + T_{vu} u` when ``last = (r_j, u_j, v_j)`` is None."""
    if last is None:
        return loop.T_vr @ r_new + loop.T_vu @ u_new
    r_j, u_j, v_j = last
    return v_j + loop.T_vr @ (r_new - r_j) + loop.T_vu @ (u_new - u_j)


def _step_within(u: np.ndarray, u_new: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest ``a`` in [0, 1] with ``lo <= u + a (u_new - u) <= hi`` (0 when ``u`` itself is outside)."""
    if np.any(u > hi) or np.any(u < lo):
        return 0.0
    d = u_new - u
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(d > 0, (hi - u) / d, np.inf)
        dn = np.where(d < 0, (lo - u) / d, np.inf)
    return float(np.clip(min(np.min(up), np.min(dn), 1.0), 0.0, 1.0))


def _why_unsafe(u: Any, N: int) -> str | None:
    if u is None:
        return "rejected-none"
    u = np.asarray(u)
    if u.shape != (N,):
        return "rejected-shape"
    if not np.issubdtype(u.dtype, np.number) or not np.all(np.isfinite(u)):
        return "rejected-nonfinite"
    return None


_BUILT = "_session_built"

#: Margin of a projected start signal before any start trial was observed, as a fraction of
#: the command's half range (0.15 V on the ±1.5 V voice coil, 1 V on the ±10 V EMPS drive).
SEED_MARGIN_PRIOR = 0.1


def workspace_state(ws) -> dict:
    """The per-trial state of a law workspace: every serializable attribute except the
    arrays ``prepare`` built (those are rebuilt by ``prepare`` on restore)."""
    if not hasattr(ws, "__dict__"):
        return {}
    built = getattr(ws, _BUILT, {})
    out = {}
    for k, v in vars(ws).items():
        if k == _BUILT or k in ("law", "model", "loop", "N"):
            continue
        if isinstance(v, np.ndarray) and built.get(k) is v:
            continue  # unchanged array built by prepare
        try:
            pack_state(v, {}, k)
        except UnregisteredStateType:
            raise
        except TypeError:
            continue  # a built object (solver, factorization, ...)
        out[k] = v
    return out


def _check_workspace_entry(ws, k: str, v, where: str) -> None:
    """A saved workspace attribute may only replace per-trial state of the same kind, never the
    workspace's law, model, loop or a built object (solver, factorization)."""
    if not k.isidentifier() or k.startswith("__") or k in (_BUILT, "law", "model", "loop", "N"):
        raise SessionFileError(f"{where}: field 'workspace.{k}': not a per-trial state of the law's workspace")
    if not hasattr(ws, "__dict__"):
        raise SessionFileError(f"{where}: field 'workspace.{k}': this law's workspace holds no state")
    if k in vars(ws):
        cur = vars(ws)[k]
        try:
            pack_state(cur, {}, k)
        except TypeError:
            raise SessionFileError(f"{where}: field 'workspace.{k}': would replace a built "
                                   f"{type(cur).__name__}") from None
        if cur is not None and v is not None and isinstance(cur, np.ndarray) != isinstance(v, np.ndarray):
            raise SessionFileError(f"{where}: field 'workspace.{k}': is {type(v).__name__}, the workspace holds "
                                   f"{type(cur).__name__}")


def _mark_built(ws) -> None:
    try:
        setattr(ws, _BUILT, {k: v for k, v in vars(ws).items() if isinstance(v, np.ndarray)})
    except (AttributeError, TypeError):  # a workspace without __dict__ (None, slots): nothing is marked
        pass


def _fingerprint(law, model: Rig, N: int, filt, guard) -> str:
    """SHA-256 of the settings' reprs (frozen dataclasses); object addresses are masked so the
    same configuration gives the same fingerprint in every process."""
    import re

    text = re.sub(r" at 0x[0-9a-fA-F]+", " at 0x?", repr((law, model, int(N), filt, guard)))
    return sha256_bytes(text.encode("utf-8"))


# --------------------------------------------------------------------------- the session
class ILCSession:
    r"""A persistent ILC session (see the module docstring).

    Parameters
    ----------
    law : Law
        Any law with ``prepare(model, N)`` and ``update(ws, u, e, trial)``; an optional
        ``on_reference_change(ws, r_new, u_candidate)`` hook is called at a reference change.
    model : Rig
        The nominal model.
    N : int
        Trial length (samples).
    filter : FilterSettings, optional
        Filtering of the measured output before the update.
    seeder : callable, optional
        ``seeder(r, ts, context) -> u``: the learned signal a new reference starts from. Its
        ``identity`` attribute (e.g. the effort network's checksum), if any, is saved with the
        state and checked on restore.
    on_reference_change : {"keep", "zero"}
        Without a seeder: keep the last learned signal or restart from zero.
    u0 : array_like, optional
        Learned signal of the first trial (default zero).
    guard : SessionGuard
    project_seeds : bool
        Project the signal a new reference starts from onto the command and stroke limits
        (:class:`~nnilc_opt.projection.LimitProjector`) for a law without its own
        ``on_reference_change`` projection (default True).
    """

    def __init__(self, law, model: Rig, N: int, *, filter=None, seeder: Callable | None = None,
                 on_reference_change: Literal["keep", "zero"] = "keep", u0=None,
                 guard: SessionGuard = SessionGuard(), project_seeds: bool = True):
        from .loop import FilterSettings

        if on_reference_change not in ("keep", "zero"):
            raise ConfigError(f"on_reference_change: expected 'keep' or 'zero', got {on_reference_change!r}")
        if not isinstance(guard, SessionGuard):
            raise ConfigError(f"guard: expected a SessionGuard, got {type(guard).__name__}")
        self.law, self.model, self.N = law, model, int(N)
        self.filter = FilterSettings() if filter is None else filter
        self.seeder, self.on_reference_change, self.guard = seeder, on_reference_change, guard
        self.ws = law.prepare(model, self.N)
        _mark_built(self.ws)
        loop = getattr(self.ws, "loop", None)
        if loop is None:
            from .lifted import LiftedLoop

            loop = LiftedLoop.from_rig(model, self.N)
        self.loop = loop
        self.fingerprint = _fingerprint(law, model, self.N, self.filter, (guard, bool(project_seeds)))
        self.j = 0
        self.u = np.zeros(self.N) if u0 is None else as_signal(u0, "u0", self.N).copy()
        self.r: np.ndarray | None = None            # reference of the issued trial
        self.label: str | None = None               # its label
        self.seeded = False                          # was the issued signal seeded
        self.v_pred: np.ndarray | None = None       # predicted command of the issued trial
        self.last: tuple | None = None               # (r, u, v requested) of the last measured trial
        self.last_y: np.ndarray | None = None        # its measured output
        self.seed_info: dict = {}                    # projection of the signal a reference starts from
        self.dist_prior: tuple | None = None         # (label, smoothed force) for the trial-to-trial filter
        self.project_seeds = project_seeds and reference_change_hook(law) is None
        self.seed_errors: list[float] = []           # command prediction errors of projected start trials
        self.pending_seed = False
        self._projector = None
        self.seg_mse: list[float] = []
        self.seg_vmax: list[float] = []
        self.best: tuple | None = None               # (mse, u) of the best trial of the segment
        self.holding: str | None = None              # why learning stopped, if it did
        self.records: list[TrialRecord] = []        # in-process only (not part of the saved state)
        self.issued = False

    # ---------------------------------------------------------------- identity
    @property
    def seeder_identity(self) -> str | None:
        if self.seeder is None:
            return None
        ident = getattr(self.seeder, "identity", None)
        return str(ident) if ident is not None else type(self.seeder).__name__

    # ---------------------------------------------------------------- begin a trial
    def begin(self, r, label: str) -> np.ndarray:
        """The learned signal for the next trial on reference ``r`` (seeded at a reference change).

        Returns a copy; the session remembers what it issued and its predicted command
        (:attr:`v_pred`).
        """
        r = as_signal(r, "r", self.N)
        if self.issued:
            raise ParameterError(f"session: trial {self.j} was issued and not yet observed (call end(trial) first)")
        self.seeded = False
        changed = label != self.label
        if changed:
            if self.label is not None or self.seeder is not None:
                if self.seeder is not None:
                    cand = self.seeder(r, self.model.ts, {"law": self.law, "workspace": self.ws, "model": self.model,
                                                          "records": self.records, "previous_u": self.u, "j": self.j})
                    why = _why_unsafe(cand, self.N)
                    if why is not None:
                        raise SignalError(f"seeder: returned an unusable learned signal ({why})")
                    self.u = np.asarray(cand, float).copy()
                    self.seeded = True
                elif self.on_reference_change == "zero":
                    self.u = np.zeros(self.N)
                hook = reference_change_hook(self.law)
                if hook is not None:
                    self.u = np.asarray(hook(self.ws, r, self.u), float)
                elif self.project_seeds:
                    self.u = self._project(r, self.u)
                diag = getattr(self.seeder, "last_info", None) if self.seeded else None
                if isinstance(diag, dict):  # the seeder's own decision (domain coverage, fallback), into the record
                    plain = {k: v for k, v in diag.items() if k.startswith("seed_") and _is_plain(v)}
                    self.seed_info = {**plain, **self.seed_info}
                if self.label is not None:
                    self.seg_mse, self.seg_vmax, self.best = [], [], None
            self.label = label
        self.r = r.copy()
        # across a reference change the last trial's residual does not carry over: linear prediction
        same = self.last is not None and not changed
        self.v_pred = predicted_command(self.loop, self.r, self.u, self.last if same else None)
        self.issued = True
        return self.u.copy()

    def _project(self, r: np.ndarray, u_c: np.ndarray) -> np.ndarray:
        """The start signal of a new reference within the limits (see :mod:`nnilc_opt.projection`)."""
        from .projection import LimitProjector

        if self._projector is None:
            self._projector = LimitProjector(self.model, self.N, self.loop)
        L = self.loop
        half = 0.5 * (self.model.v_max - self.model.v_min)
        # the linear prediction: the last trial's friction residual does not carry over to another
        # reference (it follows the motion, measured: up to 1.6 V of error on the voice coil when
        # carried over, against 0.6 V for the linear prediction)
        base_v, base_y = L.T_vr @ r, L.T_yr @ r
        # margin: 1.5 x the largest command prediction error seen on earlier start trials, and at
        # least 10 % of the half range (before any start trial was seen: not guaranteed)
        m = max(SEED_MARGIN_PRIOR * half, 1.5 * max(self.seed_errors, default=0.0))
        m = min(m, 0.95 * half)
        u, st, info = self._projector.project(u_c, base_v, base_y, m)
        self.pending_seed = True
        self.seed_info = {"seed_projection": st, **{f"seed_{k}": v for k, v in info.items()}}
        return u

    # ---------------------------------------------------------------- end a trial
    def end(self, trial: Trial) -> TrialRecord:
        """Observe the trial that ran with the issued signal; return its record (the next
        learned signal is :attr:`u`)."""
        import time

        from .loop import _filter_output

        if not self.issued:
            raise ParameterError(f"session: no trial was issued for trial {self.j} (call begin(r, label) first)")
        j, u = self.j, self.u
        self.issued = False
        self.j += 1
        bad = [nm for nm in ("y", "v") if not np.all(np.isfinite(getattr(trial, nm)))]
        info: dict = dict(self.seed_info)
        self.seed_info = {}
        if self.v_pred is not None and not bad:
            info["command_prediction_error_V"] = float(np.max(np.abs(trial.v - self.v_pred)))
            if self.pending_seed:
                self.seed_errors.append(info["command_prediction_error_V"])
        self.pending_seed = False
        if bad:
            rec = TrialRecord(j=j, trial=trial, y_filtered=trial.y, u_next=u.copy(), reference_label=self.label,
                              status=f"rejected-nonfinite-measurement:{','.join(bad)}", update_time_s=0.0,
                              seeded=self.seeded, info=info)
            self.records.append(rec)
            return rec
        # the trial-to-trial filter knows the previous trial's smoothed force on the same reference
        if self.dist_prior is not None and self.dist_prior[0] == self.label and isinstance(trial.meta, dict):
            trial.meta.setdefault("disturbance_prior_N", self.dist_prior[1])
        y_f = _filter_output(self.filter, self.model, trial)
        d_s = trial.meta.get("disturbance_smoothed_N") if isinstance(trial.meta, dict) else None
        self.dist_prior = (self.label, np.asarray(d_s, float).copy()) if d_s is not None else None
        e = self.r - y_f
        mse_j, vmax_j = float(trial.mse_mm2), float(trial.max_abs_command_V)
        self.seg_mse.append(mse_j)
        self.seg_vmax.append(vmax_j)
        if self.best is None or mse_j < self.best[0]:
            self.best = (mse_j, np.asarray(trial.u, float).copy())
        self.last = (self.r.copy(), np.asarray(trial.u, float).copy(), np.asarray(trial.v, float).copy())
        self.last_y = np.asarray(trial.y, float).copy()
        dt = 0.0
        if self.holding is None:
            div = self._divergence()
            if div is not None:
                info["divergence"] = div
                if self.guard.on_divergence == "hold":
                    self.holding = f"diverged at trial {j}: {div}"
        if self.holding is not None:
            u_next = self.best[1].copy() if self.best is not None else u.copy()
            status = "holding-diverged" if "divergence" in info else "holding"
            info["holding"] = self.holding
        else:
            t1 = time.perf_counter()
            upd = self.law.update(self.ws, u, e, trial)
            dt = time.perf_counter() - t1
            info.update(upd.info)
            status = upd.status
            why = _why_unsafe(upd.u, self.N)
            u_next = u.copy()
            if why is None:
                lo, hi = learned_signal_bounds(self.model, self.r)
                un = np.asarray(upd.u, float)
                out = float(max(np.max(un - hi), np.max(lo - un), 0.0))
                if out > 0:
                    # shrink the step u + a (u_law - u) to the largest a in (0, 1] within the bound
                    info["learned_signal_excess"] = out
                    a = _step_within(u, un, lo, hi)
                    if a > 0:
                        u_next, status, info["step_scale"] = u + a * (un - u), "step-limited", a
                    else:
                        why = "rejected-learned-signal-bound"
                else:
                    u_next = un.copy()
            if why is not None:
                status = why
        v_next = predicted_command(self.loop, self.r, u_next, self.last)
        lo_v, hi_v = self.model.v_min, self.model.v_max
        info["predicted_max_abs_command_V"] = float(np.max(np.abs(v_next)))
        info["predicted_violation_V"] = float(max(np.max(v_next - hi_v), np.max(lo_v - v_next), 0.0))
        self.u = u_next
        rec = TrialRecord(j=j, trial=trial, y_filtered=y_f, u_next=u_next.copy(), reference_label=self.label,
                          status=status, update_time_s=dt, seeded=self.seeded, info=info)
        self.records.append(rec)
        return rec

    def _divergence(self) -> str | None:
        K, g = self.guard.divergence_trials, self.guard.divergence_growth
        for name, hist, unit, need_out in (("MSE", self.seg_mse, "mm²", False),
                                           ("max requested command", self.seg_vmax, "V", True)):
            if len(hist) < K + 1:
                continue
            w = hist[-(K + 1):]
            growing = all(b > a * (1 + 1e-9) for a, b in zip(w, w[1:])) and w[-1] >= g * w[0]
            if need_out:
                # a command that grows while the error falls is learning, not diverging
                m = self.seg_mse[-(K + 1):]
                growing = growing and w[-1] > max(abs(self.model.v_min), abs(self.model.v_max)) and m[-1] >= m[0]
            if growing:
                trials = f"{self.j - K - 1}-{self.j - 1}"
                return f"{name} grew on {K} consecutive trials ({trials}): " + " -> ".join(f"{x:.4g}" for x in w) + f" {unit}"
        return None

    # ---------------------------------------------------------------- persistence
    def state(self) -> dict:
        """The whole state as plain data (see :func:`pack_state`)."""
        return {"fingerprint": self.fingerprint, "seeder_identity": self.seeder_identity, "j": self.j,
                "u": self.u, "r": self.r, "label": self.label, "seeded": self.seeded, "v_pred": self.v_pred,
                "last": self.last, "last_y": self.last_y, "seed_info": self.seed_info, "seed_errors": list(self.seed_errors),
                "pending_seed": self.pending_seed, "dist_prior": self.dist_prior, "seg_mse": list(self.seg_mse), "seg_vmax": list(self.seg_vmax),
                "best": self.best, "holding": self.holding, "issued": self.issued,
                "workspace": workspace_state(self.ws)}

    def restore(self, state: dict, where: str = "session") -> "ILCSession":
        """Restore a :meth:`state` (refused when it was made with another law, model, N or seeder,
        or when it is not of a session state's shape)."""
        check_state(state, where, self.N)
        if state.get("fingerprint") != self.fingerprint:
            raise SessionFileError(f"{where}: the saved session was made with another law, model, trial length, "
                                   "filter or guard than this configuration")
        if state.get("seeder_identity") != self.seeder_identity:
            raise SessionFileError(f"{where}: the saved session was seeded by {state.get('seeder_identity')!r}, "
                                   f"this configuration by {self.seeder_identity!r} (effort network differs)")
        for k in ("j", "u", "r", "label", "seeded", "v_pred", "last", "last_y", "seed_info", "pending_seed", "best",
                  "holding", "issued", "dist_prior"):
            setattr(self, k, state[k])
        self.seg_mse, self.seg_vmax = list(state["seg_mse"]), list(state["seg_vmax"])
        self.seed_errors = list(state["seed_errors"])
        ws_state = state["workspace"]
        for k, v in ws_state.items():
            _check_workspace_entry(self.ws, k, v, where)
        for k, v in ws_state.items():
            setattr(self.ws, k, v)
        return self

    def save(self, path: str | Path) -> Path:
        """Write the state to ``path`` atomically (checksummed)."""
        return write_state_file(path, self.state(), "session")

    def load(self, path: str | Path) -> "ILCSession":
        """Restore the state saved in ``path``."""
        return self.restore(read_state_file(path, "session"), where=f"session: {path}")
