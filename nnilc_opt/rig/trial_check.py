r"""One check of a trial that ran on a rig, for every path that brings one in.

A logged trial (``nnilc-opt session next``, ``replay``: :func:`~nnilc_opt.rig.session_io.trial_from_log`)
and a streamed one (``nnilc-opt rig run``: :func:`~nnilc_opt.rig.serial.runner.run_rig_campaign`)
pass through :func:`check_trial` **before** the session learns from it or the trial is journaled;
a program that drives its own hardware through :class:`~nnilc_opt.session.ILCSession` in-process
calls it before ``session.end(trial)`` the same way (the simulated plant of ``nnilc-opt run`` is the
toolkit's own model and is not checked: its trials are consistent by construction).
In this order (the first failure is the message, so that it names the real cause):

1. every channel finite (reference, measured output, learned signal, requested and applied
   command);
2. sample flags: a sample the rig flags ``SENSOR_RANGE`` (the reading is at the end of the
   sensor's range: the position is unknown) or ``FAULT``;
3. the applied command within the command limits (the amplifier never leaves them; a rig that
   reports another value lies or runs another configuration);
4. the measured output within the sensor's range (``±stroke_mm/2`` for a quantizing sensor,
   which cannot read beyond it; ``±stroke_mm`` otherwise);
5. an applied command at a limit while no requested command is known (the request, hence the
   next command, would be underestimated);
6. controller consistency: the requested command equals what the configured controller computes
   from the reference, learned signal and measured output, within
   :meth:`LogCheck.tolerance` (after fitting the controller's unknown initial state).

Every refusal is one :class:`~nnilc_opt.errors.LogFormatError` or
:class:`~nnilc_opt.errors.SafetyError` naming the source (the file, or the rig's stream), the
trial, the field, the sample and the number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, LogFormatError, SafetyError

__all__ = ["LogCheck", "check_trial", "check_issued", "decimal_rounding", "TrialRefused", "SENSOR_RANGE_FLAG",
           "FAULT_FLAG", "SIGNAL_REL_TOL", "ROUNDING_REL_MAX", "CONSISTENCY_REL_TOL"]

#: Bits of the rig protocol's sample flags (``docs/rig-protocol.md``) the check reads.
FAULT_FLAG = 0x0002
SENSOR_RANGE_FLAG = 0x0008

#: "The logged reference / learned signal is the issued table": every sample within
#: ``SIGNAL_REL_TOL * max(1, max |issued|)`` of the issued value (in the channel's unit: mm, or V for a
#: parallel learned signal). A log of doubles (HDF5, float64 ``.mat``) or of 7 significant digits passes.
SIGNAL_REL_TOL = 1e-6
#: The coarsest decimal rounding of a logged reference / learned signal that is accepted (with a note):
#: a rounding half-step of at most ``ROUNDING_REL_MAX * max(1, max |issued|)``, i.e. 5 significant digits
#: (``%.5g``) or a fixed-point format as fine at the channel's peak. Accepted only when every logged value
#: lies on that decimal grid and equals the issued value rounded to it (within the half-step); the session
#: then learns from the issued table, not the rounded copy.
ROUNDING_REL_MAX = 5e-5
#: Default tolerance of the controller-consistency check, relative to the command span (0.2 %).
CONSISTENCY_REL_TOL = 2e-3


@dataclass(frozen=True)
class LogCheck:
    """Tolerances of the trial checks.

    Parameters
    ----------
    consistency_tol_V : float or None
        Largest admissible difference between the logged requested command and the
        configured controller's command recomputed from the logged signals (V).
        ``None`` (default): 0.2 % of the command span (6 mV on the ±1.5 V voice coil,
        40 mV on the ±10 V EMPS drive, whose real dSPACE log differs from the configured
        cascade controller by at most 12.3 mV, measured on DATA_EMPS.mat). A simulated log
        agrees to ~1e-12 V; a unit error or a corrupted learned-signal channel is off by
        orders of magnitude more.
    signal_rel_tol : float
        Relative tolerance of "the logged reference/learned signal is the issued one": every sample
        within ``signal_rel_tol * max(1, max |issued|)`` (:data:`SIGNAL_REL_TOL`; a decimally rounded
        log: :func:`check_issued`).
    """

    consistency_tol_V: float | None = None
    signal_rel_tol: float = SIGNAL_REL_TOL

    def tolerance(self, model) -> float:
        """The command tolerance for ``model`` (V): at most 5 % of the command span (a larger one would
        accept a log of another controller or a wrong unit; the real EMPS log needs 0.06 %)."""
        span = model.v_max - model.v_min
        if self.consistency_tol_V is None:
            return CONSISTENCY_REL_TOL * span
        if self.consistency_tol_V > 0.05 * span:
            raise ConfigError(f"--consistency-tol: expected a tolerance in (0, {0.05 * span:g}] V (5 % of the command "
                              f"span [{model.v_min:g}, {model.v_max:g}] V), got {self.consistency_tol_V:g}")
        return float(self.consistency_tol_V)

    def __post_init__(self):
        for f in ("consistency_tol_V", "signal_rel_tol"):
            v = getattr(self, f)
            if v is None and f == "consistency_tol_V":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ConfigError(f"{f}: expected a finite number > 0, got {v!r}")


class TrialRefused(SafetyError, LogFormatError):
    """A trial that fails :func:`check_trial`: never learned from, never journaled."""


def _fail(source, trial, fld, msg, exc=LogFormatError):
    return exc(f"{source}, trial {trial}, field {fld!r}: {msg}")


def position_range(model) -> float:
    """Largest plausible ``|y|`` of the model's sensor (mm): half the stroke for a quantizing sensor
    (it reads nothing beyond), the whole stroke otherwise; ``inf`` without a sensor description."""
    sensor = getattr(model, "sensor", None)
    if sensor is None:
        return float("inf")
    return sensor.stroke_mm / 2.0 + sensor.lsb_mm if sensor.bits else float(sensor.stroke_mm)


def check_trial(model, *, r, y, u, v_applied, v_requested=None, flags=None, source: str, j,
                check: LogCheck = LogCheck()) -> tuple[np.ndarray, list[str]]:
    """Check one trial (see the module docstring); return ``(v, notes)``: the requested command
    (the applied one when no request is known and none sits at a limit) and notes.

    ``source`` names where the trial comes from in the messages, e.g. ``"file 'rig.h5'"`` or
    ``"the rig's stream on '/dev/ttyACM0'"``.
    """
    notes: list[str] = []
    chans = [("reference", r), ("measured_output", y), ("command", v_applied), ("learned_signal", u)]
    if v_requested is not None:
        chans.append(("requested_command", v_requested))
    for nm, x in chans:
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise _fail(source, j, nm, f"non-finite value at sample {int(bad[0])} ({x[bad[0]]})", TrialRefused)
    if flags is not None:
        flags = np.asarray(flags)
        for bit, nm, why in ((FAULT_FLAG, "FAULT", "the firmware was in FAULT"),
                             (SENSOR_RANGE_FLAG, "SENSOR_RANGE", "the position reading is at the end of the "
                                                                 "sensor's range: the position is unknown")):
            at = np.flatnonzero(flags & bit)
            if at.size:
                raise _fail(source, j, "flags", f"{nm} on {at.size} sample(s) (first {int(at[0])}): {why}; "
                            "the trial is not learned from", TrialRefused)
    lo, hi = model.v_min, model.v_max
    span = hi - lo
    out_applied = float(max(np.max(v_applied - hi), np.max(lo - v_applied), 0.0))
    if out_applied > 1e-6:
        k = int(np.argmax(np.maximum(v_applied - hi, lo - v_applied)))
        raise _fail(source, j, "command", f"the applied command is {v_applied[k]:.6g} V at sample {k}, outside "
                    f"[{lo:g}, {hi:g}] V by {out_applied:.4g} V: not a trial of this rig's configuration", TrialRefused)
    half = position_range(model)
    at = np.flatnonzero(np.abs(y) > half)
    if at.size:
        k = int(at[0])
        raise _fail(source, j, "measured_output", f"{y[k]:.6g} mm at sample {k} ({at.size} sample(s)), beyond the "
                    f"sensor's range ±{half:g} mm (stroke {model.sensor.stroke_mm:g} mm): wrong unit, a sensor fault "
                    "or another rig", TrialRefused)
    if v_requested is not None:
        v = np.asarray(v_requested, float)
    else:
        at = np.flatnonzero((v_applied >= hi - 1e-9 * span) | (v_applied <= lo + 1e-9 * span))
        if at.size:
            raise _fail(source, j, "requested_command", f"the applied command sits at a limit on {at.size} samples "
                        f"(first {int(at[0])}: {v_applied[at[0]]:.6g} V) and no requested command was logged: the "
                        "request, hence the next command, cannot be known; log the requested command", SafetyError)
        v = np.asarray(v_applied, float)
    _check_controller(model, r, y, u, v, source, j, check, notes)
    return v, notes


def _check_controller(model, r, y, u, v, source, j, check: LogCheck, notes: list[str]) -> None:
    c = model.controller
    lo, hi = model.v_min, model.v_max
    N = r.size
    with np.errstate(over="ignore", invalid="ignore"):
        if model.architecture == "serial":
            v_ctl = c.requested_command(r + u, y, lo, hi)
        else:
            v_ctl = c.requested_command(r, y, lo, hi, v_add=u)
    if not np.all(np.isfinite(v_ctl)):
        k = int(np.flatnonzero(~np.isfinite(v_ctl))[0])
        raise _fail(source, j, "requested_command", f"the configured controller's command from the logged signals "
                    f"overflows at sample {k}: the learned signal or measured output is absurd", SafetyError)
    # a trial cut from a continuous recording starts from an unknown controller state x0: its
    # free response C_c A_c^k x0 is fitted (n_c unknowns, least squares) before the comparison
    Ac = np.atleast_2d(np.asarray(c.Ac, float))
    Cc = np.asarray(c.Cc, float).reshape(-1)
    Phi = np.empty((N, Ac.shape[0]))
    row = Cc.copy()
    for kk in range(N):
        Phi[kk] = row
        row = row @ Ac
    d = v - v_ctl
    x0 = np.linalg.lstsq(Phi, d, rcond=None)[0] if np.any(Phi) else np.zeros(Ac.shape[0])
    dev = np.abs(d - Phi @ x0)
    tol = check.tolerance(model)
    if np.any(np.abs(Phi @ x0) > 0.1 * tol):
        notes.append(f"the controller's initial state was not zero (fitted {np.round(x0, 6).tolist()})")
    k = int(np.argmax(dev))
    if not dev[k] <= tol:  # NaN-proof: a NaN deviation is refused too
        coarse = [f"{nm} to {d} significant digits" for nm, x in (("requested_command", v), ("measured_output", y),
                                                                   ("reference", r), ("learned_signal", u))
                  if (d := _sig_digits(x)) is not None and d <= 4]
        hint = (f"; the log is rounded ({', '.join(coarse)}): a likely cause; log every channel with at least "
                "7 significant digits (float64 is exact)" if coarse else "")
        raise _fail(source, j, "requested_command", f"the logged command differs from the configured controller's "
                    f"command (from the logged reference, learned signal and measured output) by {dev[k]:.4g} V at "
                    f"sample {k} (tolerance {tol:g} V): wrong unit, corrupted channel or another controller{hint}",
                    SafetyError)


# --------------------------------------------------------------------------- the issued tables, and rounded logs
def _round_sig(x: np.ndarray, d: int) -> np.ndarray:
    """``x`` rounded to ``d`` significant decimal digits (as ``%.{d}g`` writes it)."""
    return np.array([float(f"{v:.{d - 1}e}") for v in x.tolist()])


def _half_step_sig(x: np.ndarray, d: int) -> np.ndarray:
    """Half the step of the ``d``-significant-digit grid at each value (0 at 0)."""
    with np.errstate(divide="ignore"):
        e = np.floor(np.log10(np.abs(x)))
    return np.where(np.isfinite(e), 0.5 * 10.0 ** (e - d + 1), 0.0)


def _sig_digits(x, most: int = 12) -> int | None:
    """The fewest significant digits ``d <= most`` whose grid holds every value of ``x`` (``None``: none;
    a channel of fewer than 8 distinct values says nothing)."""
    x = np.asarray(x, float)
    if x.size == 0 or not np.all(np.isfinite(x)) or np.unique(x).size < 8:
        return None
    for d in range(1, most + 1):
        if np.all(np.abs(x - _round_sig(x, d)) <= 1e-6 * _half_step_sig(x, d) + 4 * np.finfo(float).eps * np.abs(x)):
            return d
    return None


def decimal_rounding(logged, issued) -> tuple[str, float] | None:
    """The finest decimal rounding that explains ``logged`` as a rounded copy of ``issued``: every logged
    value on that grid and within its half-step of the issued value. ``(description, half-step at the
    peak)`` — e.g. ``("5 significant digits", 5e-4)`` or ``("3 decimals", 5e-4)`` — or ``None``."""
    logged, issued = np.asarray(logged, float), np.asarray(issued, float)
    if logged.shape != issued.shape or not (np.all(np.isfinite(logged)) and np.all(np.isfinite(issued))):
        return None
    dev = np.abs(logged - issued)
    slack = 4 * np.finfo(float).eps * np.maximum(np.abs(issued), np.abs(logged))
    peak = float(np.max(np.abs(issued), initial=0.0))
    best = None
    for d in range(15, 0, -1):  # significant digits, finest first
        half = _half_step_sig(np.maximum(np.abs(issued), np.abs(logged)), d)
        on_grid = np.all(np.abs(logged - _round_sig(logged, d)) <= 1e-6 * half + slack)
        if on_grid and np.all(dev <= half * (1 + 1e-9) + slack):
            best = (f"{d} significant digits",
                    float(0.5 * 10.0 ** (np.floor(np.log10(peak)) - d + 1)) if peak > 0 else 0.0)
            break
    for p in range(15, -4, -1):  # fixed decimals, finest first
        half = 0.5 * 10.0 ** (-p)
        on_grid = np.all(np.abs(logged - np.round(logged, p)) <= 1e-6 * half + slack)
        if on_grid and np.all(dev <= half * (1 + 1e-9) + slack):
            if best is None or half < best[1]:
                best = (f"{p} decimals" if p >= 0 else f"a step of {10.0 ** -p:g}", half)
            break
    return best


def check_issued(name: str, logged, issued, *, unit: str, source: str, j,
                 check: LogCheck = LogCheck()) -> tuple[np.ndarray, list[str]]:
    r"""Check that a logged reference or learned signal is the table the session issued; return
    ``(values to learn from, notes)``.

    Every sample must be within ``check.signal_rel_tol * max(1, max |issued|)`` of the issued value
    (:data:`SIGNAL_REL_TOL`). A log written with fewer digits (a CSV of ``%.5g``) is recognised: when
    every logged value lies on a decimal grid and equals the issued value rounded to it, the table was
    run and only its copy in the log is coarse. With a half-step of at most :data:`ROUNDING_REL_MAX`
    times the channel's peak (5 significant digits or finer) the trial is **accepted** with a note and
    the issued table (exact) is returned for the session to learn from; coarser, it is refused naming
    the rounding as the likely cause and the precision needed. A difference that no rounding explains
    is refused: the rig did not run the issued table.
    """
    logged, issued = np.asarray(logged, float), np.asarray(issued, float)
    if logged.size != issued.size:
        raise _fail(source, j, name, f"{logged.size} samples, the session issued {issued.size}")
    peak = float(np.max(np.abs(issued), initial=0.0))
    rel = check.signal_rel_tol
    tol = rel * max(1.0, peak)
    dev = np.abs(logged - issued)
    k = int(np.argmax(dev)) if dev.size else 0
    if dev.size == 0 or dev[k] <= tol:
        return logged, []
    terms = (f"tolerance {tol:.3g} {unit} = {rel:g} x max(1, {peak:.6g} {unit}, the issued {name}'s largest "
             "magnitude)")
    head = f"differs from the one this session issued for trial {j} by {dev[k]:.4g} {unit} at sample {k} ({terms})"
    rounding = decimal_rounding(logged, issued)
    if rounding is None:
        raise _fail(source, j, name, f"{head}: the rig did not run the issued table")
    what, half = rounding
    coarsest = ROUNDING_REL_MAX * max(1.0, peak)
    exact = f"log it with at least 7 significant digits (%.7g, or float64: exact) for the {rel:g} check"
    need = (f"{exact}; 5 significant digits (a half-step <= {ROUNDING_REL_MAX:g} x the peak) are accepted with "
            "a note")
    if half > coarsest * (1 + 1e-9):
        raise _fail(source, j, name, f"{head}: the log is rounded to {what} (every value lies on that grid and "
                    f"equals the issued one rounded): the likely cause is the logger's number format, not the rig; "
                    f"that rounding (half-step {half:.3g} {unit}) is coarser than the {coarsest:.3g} {unit} the "
                    f"check can accept; {need}")
    note = (f"{name}: the log is rounded to {what} (largest difference {dev[k]:.3g} {unit}, within the rounding's "
            f"half-step {half:.3g} {unit}, beyond the {terms}); every value is the issued one rounded, so the "
            f"trial ran the issued table and the session learns from the issued values; {exact}")
    return issued.copy(), [note]


def check_table(model, r, u, v_pred, allow_violation: bool = False, j: int = 0, *, law=None,
                status: str | None = None, action: str = "not uploaded") -> None:
    """The checks of every learned signal before it leaves the host (``session next`` writes it, ``rig
    run`` uploads it): finite, within its physical bound, predicted command within the limits
    (:class:`~nnilc_opt.errors.SafetyError` naming the real cause)."""
    from ..session import learned_signal_bounds

    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v_pred))):
        raise SafetyError(f"learned_signal: trial {j}: non-finite values; {action}")
    lo_u, hi_u = learned_signal_bounds(model, r)
    ex = float(max(np.max(u - hi_u), np.max(lo_u - u), 0.0))
    if ex > 0:
        ex0 = float(max(np.max(-hi_u), np.max(lo_u), 0.0))  # the excess of a zero learned signal
        if ex0 > 0 and model.architecture == "serial":
            k = int(np.argmax(np.abs(r)))
            raise SafetyError(f"reference: trial {j}: {r[k]:.6g} mm at sample {k} leaves the sensor's range "
                              f"(stroke {model.sensor.stroke_mm:g} mm) by {ex0:.4g} mm; {action}")
        raise SafetyError(f"learned_signal: trial {j}: leaves its physical bound by {ex:.4g} {model.u_unit}; {action}")
    lo, hi = model.v_min, model.v_max
    viol = float(max(np.max(v_pred - hi), np.max(lo - v_pred), 0.0))
    if viol > 1e-6 and not allow_violation:
        k = int(np.argmax(np.maximum(v_pred - hi, lo - v_pred)))
        if law is not None and hasattr(law, "margin_min_V"):  # a constrained law: its own guarantee did not hold
            hint = (f"the constrained law did not keep it within the limits (status {status!r}); "
                    "--allow-violation writes it anyway (the amplifier will saturate)")
        else:
            hint = "use a constrained law, or --allow-violation (the amplifier will saturate)"
        raise SafetyError(f"predicted_command: trial {j}: leaves [{lo:g}, {hi:g}] V by {viol:.4g} V at sample {k} "
                          f"({v_pred[k]:.4g} V); {action}: {hint}")
