"""Rigid-body + friction identification from a campaign log (IDIM-LS), and its closed-loop check.

The inverse dynamic identification model (IDIM) of Janot, Gautier & Brunot
(2019), "Data Set and Reference Models of EMPS", eqs. (1), (2), (8)-(10):

.. math::

    \\tau_k = g_\\tau u_k + d_k = M \\hat{\\ddot q}_k + F_v \\hat{\\dot q}_k
             + F_c \\operatorname{sign}(\\hat{\\dot q}_k) + \\text{offset} + v_k
           = \\varphi_k \\theta + v_k,
    \\qquad \\hat\\theta = (\\Phi_{F_p}^\\top \\Phi_{F_p})^{-1} \\Phi_{F_p}^\\top y_{F_p}

where :math:`\\hat q` is the measured position low-passed by a zero-phase
Butterworth filter (``filtfilt``) and :math:`\\hat{\\dot q}, \\hat{\\ddot q}`
its central differences (the "bandpass filtering" of section 3.1), and
:math:`F_p` is the parallel decimation of every column and of the force
(section 3.2). Defaults follow the benchmark's own script: the closed loop's
bandwidth is :math:`\\omega_{dyn} = 20` Hz, the Butterworth is 4th order at
:math:`\\omega_{fq} = 5 \\omega_{dyn} = 100` Hz, 50 samples at each segment edge are
dropped, and the decimation factor is
:math:`n_d = \\operatorname{round}(0.8 f_{nyq} / (2 \\omega_{dyn})) = 10`
(:func:`scipy.signal.decimate`, order-8 Chebyshev I at :math:`0.8 f_{nyq}/n_d`
= 40 Hz, zero phase).

Friction models (``IdentificationOptions.friction``):

* ``"symmetric"`` — eq. (1), :math:`\\theta = [M, F_v, F_c, \\text{offset}]`.
* ``"asymmetric"`` — eq. (12), :math:`\\theta = [M, F_v^+, F_c^+, F_v^-, F_c^-]`;
  the offset is not identifiable next to :math:`F_c^\\pm` (the columns are
  collinear) and is absorbed, as in the benchmark's ``Script_IDIM_LS_Asym_Fric``.
* ``"stribeck"`` — symmetric plus
  :math:`(F_s - F_c) \\operatorname{sign}(\\dot q) e^{-(|\\dot q|/v_s)^\\delta}`;
  separable nonlinear least squares: linear LS for every :math:`v_s`, bounded
  scalar search on :math:`\\log v_s`.

The identified body is then *simulated in closed loop* with the logged
controller (:mod:`nnilc_opt.rig.replay`) under the measured reference, from
the measured initial position, and compared with the measurement:

.. math::

    \\text{position\\_fit\\_rel} = \\frac{\\|q^{sim} - q^m\\|}{\\|q^m\\|}, \\qquad
    \\text{error\\_trace\\_fit\\_rel} = \\frac{\\|(r - q^{sim}) - (r - q^m)\\|}{\\|r - q^m\\|}.
"""

from __future__ import annotations

import json
import math
import dataclasses
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import scipy.optimize
import scipy.signal

from nnilc_opt.errors import ConfigError, SignalError
from nnilc_opt import io as _lf
from nnilc_opt.io.mapfile import unit_scale
from nnilc_opt.rig.replay import CascadeController, controller_from_log, simulate_loop
from nnilc_opt.sim.stickslip import RigidBodyFriction

__all__ = [
    "IdentificationOptions",
    "IdentificationResult",
    "identify",
    "simulate_campaign",
    "closed_loop_fits",
    "emps_rig_parameters",
    "identify_main",
]

#: EMPS closed-loop (position loop) bandwidth, Hz (benchmark section 1.3).
EMPS_BANDWIDTH_HZ = 20.0


@dataclass(frozen=True)
class IdentificationOptions:
    """Settings of :func:`identify`.

    Attributes
    ----------
    friction : {"symmetric", "asymmetric", "stribeck"}
        Friction model of the IDIM (see the module docstring).
    cutoff_hz : float
        Butterworth cut-off of the position filter, Hz; default
        ``5 * 20 Hz`` (rule :math:`\\omega_{fq} \\ge 5 \\omega_{dyn}`).
    filter_order : int
        Butterworth order (applied forward and backward, so the magnitude
        response is squared and the phase is zero).
    decimation : int
        Parallel decimation factor :math:`n_d` (1 disables it); default 10
        keeps 0.8 f_nyq/10 = 40 Hz = 2 ω_dyn (rule :math:`\\omega_{F_p} \\ge 2\\omega_{dyn}`).
    border : int
        Samples dropped at each segment edge (filter and difference transients).
    include_partial : bool
        Use trials flagged ``complete=False`` too (default: complete only).
    segments : {"auto", "trial"}
        ``"auto"`` joins consecutive trials of a campaign marked
        ``attrs["continuous_record"]`` whose times are contiguous into one
        segment (they are pieces of one record, filtered and simulated
        without restarts); ``"trial"`` treats every trial separately.
    disturbance_channels : tuple of str
        Channels (unit N) of known force added to ``gtau * command`` in the
        IDIM and in the simulation, when present.
    stribeck_exponent : float
        δ of the Stribeck curve.
    vs_bounds_m_per_s : (float, float)
        Search interval of the Stribeck velocity.
    substeps : int
        Sub-steps per sample of the Moreau integrator (Stribeck only).
    force_alignment : {"sample", "zoh"}
        ``"sample"`` (the benchmark's IDIM) regresses the force ``g_tau u_k``
        on the states at ``t_k``. ``"zoh"`` regresses it on the states at
        ``t_k + ts/2``, the middle of the interval on which the held force
        acts: :math:`\\hat{\\dot q}_{k+1/2} = (\\hat q_{k+1} - \\hat q_k)/t_s`
        (exactly the interval mean of :math:`\\dot q`) and
        :math:`\\hat{\\ddot q}_{k+1/2} = (\\hat{\\dot q}_{k+3/2} - \\hat{\\dot q}_{k-1/2})/(2 t_s)`.
        It removes the half-sample bias of ``"sample"``,
        :math:`\\Delta F_v \\approx -\\tfrac{M t_s}{2} \\sum \\ddot q^2 / \\sum \\dot q^2`
        (from the error :math:`\\tfrac{t_s}{2} M \\dddot q` and
        :math:`\\sum \\dddot q \\dot q = -\\sum \\ddot q^2`); see
        ``docs/identification.md``.
    """

    friction: Literal["symmetric", "asymmetric", "stribeck"] = "symmetric"
    cutoff_hz: float = 5.0 * EMPS_BANDWIDTH_HZ
    filter_order: int = 4
    decimation: int = 10
    border: int = 50
    include_partial: bool = False
    segments: Literal["auto", "trial"] = "auto"
    disturbance_channels: tuple[str, ...] = ("disturbance",)
    stribeck_exponent: float = 2.0
    vs_bounds_m_per_s: tuple[float, float] = (1e-4, 5e-2)
    substeps: int = 10
    force_alignment: Literal["sample", "zoh"] = "sample"

    def __post_init__(self) -> None:
        if self.force_alignment not in ("sample", "zoh"):
            raise ConfigError(f"force_alignment is {self.force_alignment!r}, expected 'sample' or 'zoh'")
        if self.friction not in ("symmetric", "asymmetric", "stribeck"):
            raise ConfigError(f"friction is {self.friction!r}, expected 'symmetric', 'asymmetric' or 'stribeck'")
        if self.segments not in ("auto", "trial"):
            raise ConfigError(f"segments is {self.segments!r}, expected 'auto' or 'trial'")
        for name in ("filter_order", "decimation", "substeps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name} is {v!r}, expected a positive integer")
        if isinstance(self.border, bool) or not isinstance(self.border, int) or self.border < 3:
            raise ConfigError(f"border is {self.border!r}, expected an integer >= 3")
        for name in ("cutoff_hz", "stribeck_exponent"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} is {v!r}, expected a positive number")
        lo, hi = self.vs_bounds_m_per_s
        if not (0 < lo < hi and math.isfinite(hi)):
            raise ConfigError(f"vs_bounds_m_per_s is {self.vs_bounds_m_per_s!r}, expected 0 < low < high")
        if not isinstance(self.include_partial, bool):
            raise ConfigError(f"include_partial is {self.include_partial!r}, expected True or False")
        object.__setattr__(self, "disturbance_channels", tuple(self.disturbance_channels))


@dataclass(frozen=True)
class IdentificationResult:
    """Identified rigid body + friction and its closed-loop fit.

    Attributes
    ----------
    M_kg, Fv_Ns_per_m, Fc_N, offset_N : float
        Mass, viscous and Coulomb friction, offset. For ``"asymmetric"``
        ``Fv`` and ``Fc`` are the means of the ± values and ``offset_N`` is 0
        (absorbed into ``Fc±``).
    friction : str
        Friction model used.
    Fv_pos_Ns_per_m, Fv_neg_Ns_per_m, Fc_pos_N, Fc_neg_N : float or None
        Asymmetric friction (``"asymmetric"`` only).
    Fs_N, vs_m_per_s : float or None
        Stribeck level and velocity (``"stribeck"`` only).
    parameter_std : mapping
        Standard deviation of each LS estimate, ``σ_v sqrt(diag((ΦᵀΦ)⁻¹))``.
    trials : int
        Number of complete trials used.
    trial_indices : tuple of int
        Indices of all trials used (partial ones included if asked).
    samples_used : int
        Rows of the (decimated) observation matrix.
    idim_rel_err : float
        ``||y - Φθ|| / ||y||`` of the IDIM (benchmark eq. (11), as a fraction).
    residual_std_N : float
        Standard deviation of the IDIM residual, N.
    condition_number : float
        Condition number of the observation matrix.
    position_fit_rel, error_trace_fit_rel, command_fit_rel : float
        Closed-loop simulation fits (fractions, not %).
    tracking_error_rms_mm, tracking_error_rms_mm_sim : float
        RMS of ``r - q`` measured and simulated, mm.
    tracking_error_spread_rms_mm : float or None
        RMS trial-to-trial spread of the measured error over complete trials
        sharing a reference (the rig's non-repeating floor); ``None`` with
        fewer than two such trials.
    controller : mapping
        ``kp``, ``kv``, ``gtau`` used for the simulation.
    command_limits : (float, float)
    ts : float
    options : IdentificationOptions
    validation : mapping or None
        Fits on the validation campaign, if one was given.
    known_inputs, disturbances : tuple of str
        Channels used as known inputs inside the command (replayed) and as
        known forces (added to the force), see :func:`identify`.
    warnings : tuple of str
        Extra channels of the campaign that identification did not use.
    """

    M_kg: float
    Fv_Ns_per_m: float
    Fc_N: float
    offset_N: float
    friction: str
    Fv_pos_Ns_per_m: float | None
    Fv_neg_Ns_per_m: float | None
    Fc_pos_N: float | None
    Fc_neg_N: float | None
    Fs_N: float | None
    vs_m_per_s: float | None
    parameter_std: Mapping[str, float]
    trials: int
    trial_indices: tuple[int, ...]
    samples_used: int
    idim_rel_err: float
    residual_std_N: float
    condition_number: float
    position_fit_rel: float
    error_trace_fit_rel: float
    command_fit_rel: float
    tracking_error_rms_mm: float
    tracking_error_rms_mm_sim: float
    tracking_error_spread_rms_mm: float | None
    controller: Mapping[str, float]
    command_limits: tuple[float, float]
    ts: float
    options: IdentificationOptions = field(default_factory=IdentificationOptions)
    validation: Mapping[str, Any] | None = None
    known_inputs: tuple[str, ...] = ()
    disturbances: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    def body(self) -> RigidBodyFriction:
        """The identified plant as a :class:`~nnilc_opt.sim.stickslip.RigidBodyFriction`."""
        if self.friction == "asymmetric":
            return RigidBodyFriction(
                M_kg=self.M_kg, Fv_pos=self.Fv_pos_Ns_per_m, Fv_neg=self.Fv_neg_Ns_per_m,
                Fc_pos=self.Fc_pos_N, Fc_neg=self.Fc_neg_N, offset_N=0.0,
            )
        return RigidBodyFriction(
            M_kg=self.M_kg, Fv_pos=self.Fv_Ns_per_m, Fv_neg=self.Fv_Ns_per_m, Fc_pos=self.Fc_N,
            Fc_neg=self.Fc_N, offset_N=self.offset_N, Fs_N=self.Fs_N, vs_m_per_s=self.vs_m_per_s,
            stribeck_exponent=self.options.stribeck_exponent,
        )

    def to_json_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict (keys as the attribute names)."""
        d: dict[str, Any] = {
            "M_kg": self.M_kg,
            "Fv_Ns_per_m": self.Fv_Ns_per_m,
            "Fc_N": self.Fc_N,
            "offset_N": self.offset_N,
            "friction": self.friction,
        }
        if self.friction == "asymmetric":
            d.update(Fv_pos_Ns_per_m=self.Fv_pos_Ns_per_m, Fv_neg_Ns_per_m=self.Fv_neg_Ns_per_m,
                     Fc_pos_N=self.Fc_pos_N, Fc_neg_N=self.Fc_neg_N)
        if self.friction == "stribeck":
            d.update(Fs_N=self.Fs_N, vs_m_per_s=self.vs_m_per_s, stribeck_exponent=self.options.stribeck_exponent)
        d.update(
            parameter_std=dict(self.parameter_std),
            trials=self.trials,
            trial_indices=list(self.trial_indices),
            samples_used=self.samples_used,
            idim_rel_err=self.idim_rel_err,
            residual_std_N=self.residual_std_N,
            condition_number=self.condition_number,
            position_fit_rel=self.position_fit_rel,
            error_trace_fit_rel=self.error_trace_fit_rel,
            command_fit_rel=self.command_fit_rel,
            tracking_error_rms_mm=self.tracking_error_rms_mm,
            tracking_error_rms_mm_sim=self.tracking_error_rms_mm_sim,
            tracking_error_spread_rms_mm=self.tracking_error_spread_rms_mm,
            controller=dict(self.controller),
            command_limits=list(self.command_limits),
            ts=self.ts,
            options={k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.options).items()},
        )
        d.update(known_inputs=list(self.known_inputs), disturbances=list(self.disturbances),
                 warnings=list(self.warnings))
        if self.validation is not None:
            d["validation"] = dict(self.validation)
        return d


# ---------------------------------------------------------------------------
# segments
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _Segment:
    trial_indices: tuple[int, ...]
    r_m: np.ndarray
    q_m: np.ndarray
    u_V: np.ndarray
    force_N: np.ndarray          # gtau*u + known disturbance
    disturbance_N: np.ndarray
    learned: np.ndarray          # learned signal in its own unit (V or position)
    known_V: np.ndarray          # known inputs already inside u (replayed, never added to the force)


def _segments(campaign: _lf.CampaignLog, options: IdentificationOptions, gtau: float) -> list[_Segment]:
    scale = unit_scale(campaign.position_unit, "m")
    assert scale is not None
    learned_scale = scale if campaign.architecture == "serial" else 1.0
    trials = [tr for tr in campaign.trials if tr.complete or options.include_partial]
    if not trials:
        raise SignalError(
            f"campaign {campaign.name!r} has no complete trial (trials {list(campaign.trial_indices)} are "
            "all partial); set IdentificationOptions(include_partial=True) to use them"
        )
    dist_names, known_names = _input_channels(campaign, options)
    groups: list[list[_lf.TrialLog]] = []
    join = options.segments == "auto" and campaign.attrs.get("continuous_record") is True
    for tr in trials:
        if join and groups:
            prev = groups[-1][-1]
            t_prev = prev.time_axis(campaign.ts)[-1]
            t_next = tr.time_axis(campaign.ts)[0]
            if tr.index == prev.index + 1 and abs(t_next - t_prev - campaign.ts) <= _lf.TIME_RTOL * campaign.ts:
                groups[-1].append(tr)
                continue
        groups.append([tr])
    out = []
    for g in groups:
        cat = {name: np.concatenate([tr.channels[name] for tr in g]) for name in campaign.channel_names}
        d = sum((cat[c] for c in dist_names), np.zeros_like(cat["reference"]))
        known = sum((cat[c] for c in known_names), np.zeros_like(cat["reference"]))
        out.append(_Segment(
            trial_indices=tuple(tr.index for tr in g),
            r_m=cat["reference"] * scale,
            q_m=cat["measured_output"] * scale,
            u_V=cat["command"],
            force_N=gtau * cat["command"] + d,
            disturbance_N=d,
            learned=cat["learned_signal"] * learned_scale,
            known_V=known,
        ))
    return out


def _input_channels(campaign: _lf.CampaignLog, options: IdentificationOptions) -> tuple[list[str], list[str]]:
    """Known disturbances (N, added to the force) and known inputs (V, already inside the command).

    Disturbances: the channels named in ``options.disturbance_channels`` that
    the campaign has, plus every channel with role ``"disturbance"``. Known
    inputs: every channel with role ``"known_input"``. A channel cannot be
    both (it would be counted twice).
    """
    roles = campaign.channel_roles
    known = list(campaign.channels_with_role("known_input"))
    both = [c for c in options.disturbance_channels if c in known]
    if both:
        raise SignalError(
            f"channel {both[0]!r} has role 'known_input' (already inside the command) but is also listed in "
            "IdentificationOptions.disturbance_channels (a force added to gtau*command): it would be counted "
            "twice; remove it from disturbance_channels"
        )
    dist = [c for c in campaign.channel_names
            if (c in options.disturbance_channels or roles.get(c) == "disturbance") and c not in known]
    for c in dist:
        if campaign.units[c] != "N":
            raise SignalError(f"disturbance channel {c!r} has unit {campaign.units[c]!r}, expected 'N'")
    for c in known:
        if campaign.units[c] != "V":
            raise SignalError(f"known-input channel {c!r} has unit {campaign.units[c]!r}, expected 'V'")
    return dist, known


def _ignored_channels(campaign: _lf.CampaignLog, options: IdentificationOptions) -> list[str]:
    """Extra channels identification does not use, as warnings."""
    dist, known = _input_channels(campaign, options)
    out = []
    for c in campaign.channel_names:
        if c in _lf.REQUIRED_CHANNELS or c in dist or c in known:
            continue
        out.append(f"channel {c!r} ({campaign.units[c]}) is not used by identification; if it is a known "
                   "input already inside the command give it role = 'known_input' (V) in the map, if it is "
                   "a known force not in the command role = 'disturbance' (N)")
    return out


def _lowpass(q: np.ndarray, ts: float, options: IdentificationOptions) -> np.ndarray:
    """Zero-phase Butterworth (``filtfilt``) of the measured position."""
    wn = options.cutoff_hz * 2.0 * ts
    if not 0 < wn < 1:
        raise ConfigError(
            f"cutoff_hz is {options.cutoff_hz!r}, expected below the Nyquist frequency {0.5 / ts!r} Hz"
        )
    b, a = scipy.signal.butter(options.filter_order, wn)
    return scipy.signal.filtfilt(b, a, q)


def _filtered_derivatives(q: np.ndarray, ts: float, options: IdentificationOptions) -> tuple[np.ndarray, np.ndarray]:
    """Zero-phase Butterworth + central differences: (q', q'') estimates at the samples."""
    qf = _lowpass(q, ts, options)
    dq = np.gradient(qf, ts)
    ddq = np.gradient(dq, ts)
    return dq, ddq


def _decimate(x: np.ndarray, nd: int) -> np.ndarray:
    if nd == 1:
        return x
    return scipy.signal.decimate(x, nd, ftype="iir", zero_phase=True, axis=0)


_MIN_SEGMENT = 300


def _idim_rows(seg: _Segment, ts: float, options: IdentificationOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undecimated (dq, ddq, y) with the borders removed."""
    b = options.border
    if seg.q_m.size - 2 * b < _MIN_SEGMENT:
        raise SignalError(
            f"segment of trials {list(seg.trial_indices)} has {seg.q_m.size} samples; need at least "
            f"{_MIN_SEGMENT + 2 * b} (border {b} at each end) for the IDIM filters"
        )
    if options.force_alignment == "sample":
        dq, ddq = _filtered_derivatives(seg.q_m, ts, options)
    else:
        qf = _lowpass(seg.q_m, ts, options)
        d1 = np.diff(qf) / ts                 # d1[k]: mean velocity on [t_k, t_k+1]
        dq = np.full_like(qf, np.nan)
        dq[:-1] = d1
        ddq = np.full_like(qf, np.nan)
        ddq[1:-2] = (d1[2:] - d1[:-2]) / (2.0 * ts)
    return dq[b:-b], ddq[b:-b], seg.force_N[b:-b]


def _columns(dq: np.ndarray, ddq: np.ndarray, friction: str, vs: float | None, delta: float) -> np.ndarray:
    s = np.sign(dq)
    one = np.ones_like(dq)
    if friction == "symmetric":
        return np.column_stack([ddq, dq, s, one])
    if friction == "asymmetric":
        pos = dq > 0
        neg = dq < 0
        return np.column_stack([ddq, np.where(pos, dq, 0.0), pos.astype(float),
                                np.where(neg, dq, 0.0), -neg.astype(float)])
    assert vs is not None
    g = np.exp(-((np.abs(dq) / vs) ** delta))
    return np.column_stack([ddq, dq, s, s * g, one])


_PARAM_NAMES = {
    "symmetric": ("M_kg", "Fv_Ns_per_m", "Fc_N", "offset_N"),
    "asymmetric": ("M_kg", "Fv_pos_Ns_per_m", "Fc_pos_N", "Fv_neg_Ns_per_m", "Fc_neg_N"),
    "stribeck": ("M_kg", "Fv_Ns_per_m", "Fc_N", "Fs_minus_Fc_N", "offset_N"),
}


def _ls(rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]], options: IdentificationOptions,
        vs: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    Xs, ys = [], []
    for dq, ddq, y in rows:
        X = _columns(dq, ddq, options.friction, vs, options.stribeck_exponent)
        Xs.append(_decimate(X, options.decimation))
        ys.append(_decimate(y, options.decimation))
    X = np.vstack(Xs)
    y = np.concatenate(ys)
    theta, *_ = np.linalg.lstsq(X, y, rcond=None)
    return theta, X, y


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def closed_loop_fits(r: np.ndarray, q_meas: np.ndarray, q_sim: np.ndarray) -> dict[str, float]:
    """``position_fit_rel`` and ``error_trace_fit_rel`` (see the module docstring)."""
    e_meas = r - q_meas
    e_sim = r - q_sim
    return {
        "position_fit_rel": float(np.linalg.norm(q_sim - q_meas) / np.linalg.norm(q_meas)),
        "error_trace_fit_rel": float(np.linalg.norm(e_sim - e_meas) / np.linalg.norm(e_meas)),
    }


def _simulate_segments(body: RigidBodyFriction, ctrl: CascadeController, segs: list[_Segment],
                       architecture: str, options: IdentificationOptions) -> list[Any]:
    sims = []
    for seg in segs:
        dq, _ = _filtered_derivatives(seg.q_m, ctrl.ts, options)
        ref = seg.r_m + seg.learned if architecture == "serial" else seg.r_m
        uff = seg.known_V + seg.learned if architecture == "parallel" else seg.known_V
        sims.append(simulate_loop(body, ctrl, ref, float(seg.q_m[0]), float(dq[0]), feedforward_V=uff,
                                  disturbance_N=seg.disturbance_N, substeps=options.substeps))
    return sims


def _fit_report(body: RigidBodyFriction, campaign: _lf.CampaignLog, options: IdentificationOptions) -> dict[str, Any]:
    ctrl = controller_from_log(campaign.controller, campaign.ts, campaign.command_limits)
    segs = _segments(campaign, options, ctrl.gtau)
    sims = _simulate_segments(body, ctrl, segs, campaign.architecture, options)
    r = np.concatenate([s.r_m for s in segs])
    q = np.concatenate([s.q_m for s in segs])
    u = np.concatenate([s.u_V for s in segs])
    qs = np.concatenate([s.q_m for s in sims])
    us = np.concatenate([s.command_V for s in sims])
    rep = closed_loop_fits(r, q, qs)
    rep["command_fit_rel"] = float(np.linalg.norm(us - u) / np.linalg.norm(u))
    rep["tracking_error_rms_mm"] = _rms(r - q) * 1e3
    rep["tracking_error_rms_mm_sim"] = _rms(r - qs) * 1e3
    rep["trial_indices"] = [j for s in segs for j in s.trial_indices]
    rep["trials"] = sum(1 for j in rep["trial_indices"] if campaign.trial(j).complete)
    return rep


def _error_spread_mm(campaign: _lf.CampaignLog) -> float | None:
    scale = unit_scale(campaign.position_unit, "mm")
    groups: dict[tuple[str, int], list[np.ndarray]] = {}
    for tr in campaign.complete_trials():
        e = (tr.channels["reference"] - tr.channels["measured_output"]) * scale
        groups.setdefault((tr.reference_id, tr.n_samples), []).append(e)
    dev = [np.asarray(es) - np.mean(es, axis=0) for es in groups.values() if len(es) >= 2]
    if not dev:
        return None
    allv = np.concatenate([d.ravel() for d in dev])
    return _rms(allv)


def identify(
    campaign: _lf.CampaignLog,
    options: IdentificationOptions | None = None,
    *,
    validate: _lf.CampaignLog | None = None,
) -> IdentificationResult:
    """Identify ``tau = M q'' + Fv q' + Fc sign(q') + offset`` (or a richer friction) by IDIM-LS.

    Parameters
    ----------
    campaign : CampaignLog
        Trials of the fixed-controller loop; the controller description
        must give ``kp``, ``kv``, ``gtau`` (see :func:`~nnilc_opt.rig.replay.controller_from_log`).
        Complete trials are used (``include_partial`` adds the others).
    options : IdentificationOptions, optional
    validate : CampaignLog, optional
        Cross-validation campaign: the identified body is simulated with
        *its* controller, reference, learned signal, known inputs and known
        disturbances, and the fits are returned in ``result.validation``.

    Returns
    -------
    IdentificationResult

    Notes
    -----
    Known signals. A channel with role ``"disturbance"`` (N; also any channel
    named in ``options.disturbance_channels``) is a force not in the command:
    :math:`\\tau_k = g_\\tau u_k + d_k`. A channel with role ``"known_input"``
    (V) is already inside the logged command :math:`u_k = u^{fb}_k + u^{ff}_k + w_k`
    (e.g. the EMPS pulses at the amplifier input), so the IDIM force stays
    :math:`g_\\tau u_k` (adding it again counts it twice) and the closed-loop
    replay adds :math:`w_k` to the simulated controller output before
    saturation, :math:`u^{sim}_k = \\mathrm{sat}(u^{fb}_k + u^{ff}_k + w_k)`.

    Least squares, benchmark eq. (10): :math:`\\hat\\theta = \\Phi^+ y`, with
    :math:`\\sigma_{\\hat\\theta_i} = \\sigma_v \\sqrt{[(\\Phi^\\top\\Phi)^{-1}]_{ii}}`.
    """
    if not isinstance(campaign, _lf.CampaignLog):
        raise ConfigError(f"campaign is {type(campaign).__name__}, expected a CampaignLog")
    if validate is not None and not isinstance(validate, _lf.CampaignLog):
        raise ConfigError(f"validate is {type(validate).__name__}, expected a CampaignLog or None")
    options = IdentificationOptions() if options is None else options
    if not isinstance(options, IdentificationOptions):
        raise ConfigError(f"options is {type(options).__name__}, expected IdentificationOptions")
    ctrl = controller_from_log(campaign.controller, campaign.ts, campaign.command_limits)
    segs = _segments(campaign, options, ctrl.gtau)
    rows = [_idim_rows(s, campaign.ts, options) for s in segs]
    dist_names, known_names = _input_channels(campaign, options)

    vs: float | None = None
    if options.friction == "stribeck":
        def cost(logv: float) -> float:
            th, X, y = _ls(rows, options, math.exp(logv))
            return float(np.sum((y - X @ th) ** 2))

        lo, hi = options.vs_bounds_m_per_s
        grid = np.linspace(math.log(lo), math.log(hi), 13)
        costs = [cost(g) for g in grid]
        i = int(np.argmin(costs))
        a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        res = scipy.optimize.minimize_scalar(cost, bounds=(a, b), method="bounded",
                                             options={"xatol": 1e-4})
        vs = math.exp(float(res.x))
    theta, X, y = _ls(rows, options, vs)
    resid = y - X @ theta
    sigma = float(np.std(resid))
    try:
        cov_diag = np.diag(np.linalg.inv(X.T @ X))
    except np.linalg.LinAlgError:
        raise SignalError("the observation matrix is rank deficient: the trials do not excite "
                          "the parameters (need acceleration and motion in both directions)") from None
    pstd = {n: float(sigma * math.sqrt(max(c, 0.0))) for n, c in zip(_PARAM_NAMES[options.friction], cov_diag)}
    th = [float(v) for v in theta]
    asym: dict[str, float | None] = dict(Fv_pos_Ns_per_m=None, Fv_neg_Ns_per_m=None, Fc_pos_N=None, Fc_neg_N=None)
    Fs = None
    if options.friction == "symmetric":
        M, Fv, Fc, off = th
    elif options.friction == "asymmetric":
        M, fvp, fcp, fvn, fcn = th
        asym = dict(Fv_pos_Ns_per_m=fvp, Fv_neg_Ns_per_m=fvn, Fc_pos_N=fcp, Fc_neg_N=fcn)
        Fv, Fc, off = 0.5 * (fvp + fvn), 0.5 * (fcp + fcn), 0.0
    else:
        M, Fv, Fc, dfs, off = th
        Fs = Fc + dfs
    if M <= 0:
        raise SignalError(f"identified mass is {M!r} kg (not positive): the data do not excite the inertia")
    for name, val in [("Fv", Fv), ("Fc", Fc), *[(k, v) for k, v in asym.items() if v is not None]]:
        if val < 0:
            raise SignalError(f"identified {name} is {val!r} (negative): friction not identifiable from these data")
    if Fs is not None and Fs < 0:
        raise SignalError(f"identified Stribeck level Fs is {Fs!r} N (negative)")

    draft = IdentificationResult(
        M_kg=M, Fv_Ns_per_m=Fv, Fc_N=Fc, offset_N=off, friction=options.friction, **asym,
        Fs_N=Fs, vs_m_per_s=vs, parameter_std=pstd, trials=0, trial_indices=(), samples_used=int(y.size),
        idim_rel_err=float(np.linalg.norm(resid) / np.linalg.norm(y)), residual_std_N=sigma,
        condition_number=float(np.linalg.cond(X)), position_fit_rel=math.nan, error_trace_fit_rel=math.nan,
        command_fit_rel=math.nan, tracking_error_rms_mm=math.nan, tracking_error_rms_mm_sim=math.nan,
        tracking_error_spread_rms_mm=_error_spread_mm(campaign),
        controller={"kp": ctrl.kp, "kv": ctrl.kv, "gtau": ctrl.gtau},
        command_limits=(ctrl.u_min, ctrl.u_max), ts=campaign.ts, options=options,
        known_inputs=tuple(known_names), disturbances=tuple(dist_names),
        warnings=tuple(_ignored_channels(campaign, options)),
    )
    body = draft.body()
    rep = _fit_report(body, campaign, options)
    validation = None
    if validate is not None:
        v = _fit_report(body, validate, options)
        validation = {k: v[k] for k in ("position_fit_rel", "error_trace_fit_rel", "command_fit_rel",
                                        "tracking_error_rms_mm", "tracking_error_rms_mm_sim",
                                        "trial_indices", "trials")}
        validation["campaign"] = validate.name
    fields = {k: rep[k] for k in ("position_fit_rel", "error_trace_fit_rel", "command_fit_rel",
                                  "tracking_error_rms_mm", "tracking_error_rms_mm_sim", "trials")}
    return dataclasses.replace(draft, trial_indices=tuple(rep["trial_indices"]), validation=validation, **fields)


def simulate_campaign(
    body: RigidBodyFriction, campaign: _lf.CampaignLog, options: IdentificationOptions | None = None
) -> _lf.CampaignLog:
    """Replay every trial of ``campaign`` on ``body`` with the logged controller.

    Returns a campaign of the same format (units, metadata, references,
    learned signals and extra channels kept) whose ``measured_output`` and
    ``command`` are simulated, ``source="simulator"``. Segments and initial
    states follow :func:`identify` (``options.segments``), all trials included.
    """
    options = IdentificationOptions() if options is None else options
    options = dataclasses.replace(options, include_partial=True)
    ctrl = controller_from_log(campaign.controller, campaign.ts, campaign.command_limits)
    segs = _segments(campaign, options, ctrl.gtau)
    sims = _simulate_segments(body, ctrl, segs, campaign.architecture, options)
    back = unit_scale("m", campaign.position_unit)
    trials = []
    for seg, sim in zip(segs, sims):
        start = 0
        for j in seg.trial_indices:
            tr = campaign.trial(j)
            n = tr.n_samples
            ch = dict(tr.channels)
            ch["measured_output"] = sim.q_m[start:start + n] * back
            ch["command"] = sim.command_V[start:start + n]
            trials.append(_lf.TrialLog(index=j, channels=ch, reference_id=tr.reference_id, complete=tr.complete,
                                       time=tr.time, t0=None if tr.time is not None else tr.t0,
                                       timestamp=tr.timestamp, attrs=tr.attrs))
            start += n
    attrs = dict(campaign.attrs)
    attrs["simulated_body"] = asdict(body)
    return _lf.CampaignLog(ts=campaign.ts, units=campaign.units, command_limits=campaign.command_limits,
                           controller=campaign.controller, architecture=campaign.architecture,
                           trials=tuple(trials), name=campaign.name, source="simulator", created="",
                           attrs=attrs)


def emps_rig_parameters(result: IdentificationResult) -> dict[str, Any]:
    """What a rig preset needs, in SI units (positions in m).

    Returns
    -------
    dict
        ``M_kg``, ``C_Ns_per_m`` (= Fv), ``Ks_N_per_m`` (= 0: no spring),
        ``gtau_N_per_V``, ``Fc_N``, ``offset_N``, ``kp_per_s``,
        ``kv_V_s_per_m``, ``u_min_V``, ``u_max_V``, ``ts_s``, the friction
        model, plus ``Fv_pos/neg``, ``Fc_pos/neg`` or ``Fs_N``, ``vs_m_per_s``
        when identified. For a model in mm multiply forces per mm by 1e-3
        (``C`` in N·s/mm = ``C_Ns_per_m * 1e-3``).
    """
    if not isinstance(result, IdentificationResult):
        raise ConfigError(f"result is {type(result).__name__}, expected IdentificationResult")
    out: dict[str, Any] = {
        "M_kg": result.M_kg,
        "C_Ns_per_m": result.Fv_Ns_per_m,
        "Ks_N_per_m": 0.0,
        "gtau_N_per_V": result.controller["gtau"],
        "Fc_N": result.Fc_N,
        "offset_N": result.offset_N,
        "kp_per_s": result.controller["kp"],
        "kv_V_s_per_m": result.controller["kv"],
        "u_min_V": result.command_limits[0],
        "u_max_V": result.command_limits[1],
        "ts_s": result.ts,
        "friction": result.friction,
        "position_unit": "m",
    }
    if result.friction == "asymmetric":
        out.update(Fv_pos_Ns_per_m=result.Fv_pos_Ns_per_m, Fv_neg_Ns_per_m=result.Fv_neg_Ns_per_m,
                   Fc_pos_N=result.Fc_pos_N, Fc_neg_N=result.Fc_neg_N)
    if result.friction == "stribeck":
        out.update(Fs_N=result.Fs_N, vs_m_per_s=result.vs_m_per_s,
                   stribeck_exponent=result.options.stribeck_exponent)
    return out


def load_log(path: str | Path, map_path: str | Path | None = None) -> _lf.CampaignLog:
    """Every trial of a log (partial ones included): :func:`nnilc_opt.io.load.load_log`."""
    from nnilc_opt.io.load import load_log as _load

    return _load(path, map_path, include_partial=True)


def identify_main(
    log_path: str | Path,
    map_path: str | Path | None,
    json_out: bool,
    validate_path: str | Path | None = None,
    validate_map: str | Path | None = None,
    options: IdentificationOptions | None = None,
) -> dict[str, Any]:
    """CLI body of ``nnilc-opt identify``: load, identify, print, return the JSON dict.

    ``.mat`` and foreign CSV logs go through :func:`~nnilc_opt.io.import_mat`
    / :func:`~nnilc_opt.io.import_csv` with the MAP file, so the
    same validation applies as for HDF5 logs. Prints JSON (``json_out``) or
    a short text summary to stdout.
    """
    campaign = load_log(log_path, map_path)
    validation = None
    if validate_path is not None:
        validation = load_log(validate_path, validate_map)
    result = identify(campaign, options, validate=validation)
    out = result.to_json_dict()
    out["log"] = str(log_path)
    out["import_warnings"] = list(campaign.import_warnings) + (
        list(validation.import_warnings) if validation is not None else [])
    out["trials_detected"] = {
        "complete": [tr.index for tr in campaign.trials if tr.complete],
        "partial": [{"index": tr.index, "samples": tr.n_samples} for tr in campaign.trials if not tr.complete],
        "split": campaign.attrs.get("split"),
    }
    if json_out:
        print(json.dumps(out, indent=2, sort_keys=False))
    else:
        print(_summary(out))
    return out


def _summary(d: Mapping[str, Any]) -> str:
    lines = [
        f"log: {d['log']}",
        f"trials used: {d['trial_indices']} ({d['trials']} complete); partial trials in the log: "
        f"{[p['index'] for p in d['trials_detected']['partial']]}",
        f"friction model: {d['friction']}",
        f"  M      = {d['M_kg']:.4f} kg",
        f"  Fv     = {d['Fv_Ns_per_m']:.4f} N s/m",
        f"  Fc     = {d['Fc_N']:.4f} N",
        f"  offset = {d['offset_N']:.4f} N",
    ]
    for k in ("Fv_pos_Ns_per_m", "Fv_neg_Ns_per_m", "Fc_pos_N", "Fc_neg_N", "Fs_N", "vs_m_per_s"):
        if k in d:
            lines.append(f"  {k} = {d[k]:.6g}")
    lines += [
        f"IDIM relative error: {100 * d['idim_rel_err']:.3f} %, residual std {d['residual_std_N']:.4f} N, "
        f"cond {d['condition_number']:.2f}",
        f"closed-loop simulation: position fit {100 * d['position_fit_rel']:.5f} %, "
        f"error-trace fit {100 * d['error_trace_fit_rel']:.3f} %",
        f"tracking error rms: measured {d['tracking_error_rms_mm']:.4f} mm, simulated "
        f"{d['tracking_error_rms_mm_sim']:.4f} mm",
    ]
    if d.get("tracking_error_spread_rms_mm") is not None:
        lines.append(f"trial-to-trial error spread rms: {d['tracking_error_spread_rms_mm']:.5f} mm")
    if d.get("known_inputs"):
        lines.append(f"known inputs inside the command (replayed, not added to the force): {d['known_inputs']}")
    if d.get("disturbances"):
        lines.append(f"known disturbances added to the force: {d['disturbances']}")
    if "validation" in d:
        v = d["validation"]
        lines.append(f"validation: position fit {100 * v['position_fit_rel']:.5f} %, error-trace fit "
                     f"{100 * v['error_trace_fit_rel']:.3f} % (trials {v['trial_indices']})")
    lines += [f"warning: {w}" for w in [*d.get("import_warnings", []), *d.get("warnings", [])]]
    return "\n".join(lines)
