"""Settings and result of an identification (frozen, validated; the result as JSON)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from nnilc_opt.errors import ConfigError
from nnilc_opt.sim.stickslip import RigidBodyFriction

__all__ = ["EMPS_BANDWIDTH_HZ", "IdentificationOptions", "IdentificationResult"]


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
