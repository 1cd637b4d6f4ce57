"""IDIM least squares: rigid-body and friction parameters from a campaign log.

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
"""

from __future__ import annotations

import math
import dataclasses

import numpy as np
import scipy.optimize
import scipy.signal

from nnilc_opt.errors import ConfigError, SignalError
from nnilc_opt import io as _lf
from nnilc_opt.io.mapfile import unit_scale
from nnilc_opt.rig.replay import controller_from_log

from .fit import fit_report, rms
from .options import IdentificationOptions, IdentificationResult
from .segments import Segment, filtered_derivatives, ignored_channels, input_channels, lowpass, split_segments

__all__ = ["identify"]


def _decimate(x: np.ndarray, nd: int) -> np.ndarray:
    if nd == 1:
        return x
    return scipy.signal.decimate(x, nd, ftype="iir", zero_phase=True, axis=0)


_MIN_SEGMENT = 300


def _idim_rows(seg: Segment, ts: float, options: IdentificationOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undecimated (dq, ddq, y) with the borders removed."""
    b = options.border
    if seg.q_m.size - 2 * b < _MIN_SEGMENT:
        raise SignalError(
            f"segment of trials {list(seg.trial_indices)} has {seg.q_m.size} samples; need at least "
            f"{_MIN_SEGMENT + 2 * b} (border {b} at each end) for the IDIM filters"
        )
    if options.force_alignment == "sample":
        dq, ddq = filtered_derivatives(seg.q_m, ts, options)
    else:
        qf = lowpass(seg.q_m, ts, options)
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
    return rms(allv)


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
    segs = split_segments(campaign, options, ctrl.gtau)
    rows = [_idim_rows(s, campaign.ts, options) for s in segs]
    dist_names, known_names = input_channels(campaign, options)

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
        warnings=tuple(ignored_channels(campaign, options)),
    )
    body = draft.body()
    rep = fit_report(body, campaign, options)
    validation = None
    if validate is not None:
        v = fit_report(body, validate, options)
        validation = {k: v[k] for k in ("position_fit_rel", "error_trace_fit_rel", "command_fit_rel",
                                        "tracking_error_rms_mm", "tracking_error_rms_mm_sim",
                                        "trial_indices", "trials")}
        validation["campaign"] = validate.name
    fields = {k: rep[k] for k in ("position_fit_rel", "error_trace_fit_rel", "command_fit_rel",
                                  "tracking_error_rms_mm", "tracking_error_rms_mm_sim", "trials")}
    return dataclasses.replace(draft, trial_indices=tuple(rep["trial_indices"]), validation=validation, **fields)
