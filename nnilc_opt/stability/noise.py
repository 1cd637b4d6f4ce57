r"""Measurement noise: the converged error floor and command spread, by variance propagation over trials.

:class:`NoiseModel` (white sensor noise and quantization) and :func:`noise_analysis`, which
propagates it through the law's own trial map in the frequency domain (a discrete Lyapunov
recursion over trials, solved per DFT bin) and predicts whether the converged command stays
inside the limits; :class:`NoiseResult` holds the answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import StabilityConfigError
from ..laws.linear import LinearUpdate
from ..lifted import LiftedLoop
from ..plant import DiscreteSS, Rig, freqresp
from ._common import as_float, as_int, jsonify
from .frequency import first_max, frequency_parts

__all__ = ["NoiseModel", "NoiseResult", "noise_analysis"]


@dataclass(frozen=True)
class NoiseModel:
    r"""White measurement noise of the position sensor, for :func:`noise_analysis`.

    Parameters
    ----------
    noise_std_mm : float
        Standard deviation of the additive white noise, mm (>= 0).
    lsb_mm : float
        Quantization step, mm (>= 0); modelled as white noise of variance
        :math:`\Delta^2/12` (Widrow and Kollár, *Quantization Noise*, 2008, Ch. 4), valid
        when the noise spans several steps.
    in_loop : bool
        True when the feedback controller sees the noisy measurement (the rig and
        :class:`~nnilc_opt.loop.SimulatedPlant`); False when the noise is only added to
        the measurement the law sees (:class:`~nnilc_opt.loop.LinearPlant`).
    """

    noise_std_mm: float = 0.0
    lsb_mm: float = 0.0
    in_loop: bool = True

    def __post_init__(self):
        as_float("noise.noise_std_mm", self.noise_std_mm, lo=0.0)
        as_float("noise.lsb_mm", self.lsb_mm, lo=0.0)
        if not isinstance(self.in_loop, (bool, np.bool_)):
            raise StabilityConfigError(f"noise.in_loop: expected a bool, got {self.in_loop!r}")

    @classmethod
    def from_sensor(cls, sensor, in_loop: bool = True) -> "NoiseModel":
        """The noise of a :class:`~nnilc_opt.plant.Sensor` (its std and its ADC step)."""
        return cls(float(sensor.noise_std_mm), float(sensor.lsb_mm), bool(in_loop))

    @property
    def variance_mm2(self) -> float:
        """:math:`\\sigma^2 + \\Delta^2/12`, mm²."""
        return float(self.noise_std_mm) ** 2 + float(self.lsb_mm) ** 2 / 12.0


@dataclass(frozen=True, eq=False)
class NoiseResult:
    r"""Converged error floor and command spread caused by measurement noise (see :func:`noise_analysis`).

    Attributes
    ----------
    verdict : str
        ``"ok"``, ``"command leaves the limits"``, ``"noise floor exceeds the error removed"``,
        ``"not stationary"`` (:math:`|T(e^{j\omega})| \ge 1` somewhere: the learned signal's
        variance grows without bound), or several joined by ``"; "``.
    ok : bool
    variance_mm2 : float
        Noise variance :math:`\sigma^2 + \Delta^2/12`.
    in_loop : bool
    stationary : bool
    error_floor_mse_mm2 : float
        Per-sample variance of the converged *true* error :math:`r - y` due to noise
        (``inf`` when not stationary).
    feedback_floor_mse_mm2 : float
        The same for the feedback loop alone (no learning).
    measured_error_floor_mse_mm2 : float
        Per-sample variance of the measured error the law sees.
    u_std : float
        Standard deviation of the converged learned signal's fluctuation.
    command_std_V : float
        Standard deviation of the converged command's fluctuation.
    command_p999_V : float
        99.9th percentile of :math:`|v|` at convergence (deterministic command plus the
        Gaussian fluctuation, pooled over the samples); without a reference, of the
        fluctuation alone.
    p_outside_limits : float
        Predicted fraction of samples whose requested command is outside
        ``[v_min, v_max]``.
    v_limits : tuple
    reference_given : bool
    mse_e0_mm2, mse_converged_mm2, mse_total_mm2 : float or None
        With a reference: feedback-only error, converged noise-free error (linear fixed
        point of the law's own update), and converged total ``mse_converged + error_floor``.
    error_removed_mse_mm2 : float or None
        ``mse_e0 - mse_converged``.
    v_det_max_V : float or None
        Largest :math:`|v|` of the noise-free converged command.
    fixed_point_iterations : int
    fixed_point_converged : bool
    worst_frequency_hz : float
        Where the command's noise spectrum peaks.
    method : str
    notes : tuple
    """

    verdict: str
    ok: bool
    variance_mm2: float
    in_loop: bool
    stationary: bool
    error_floor_mse_mm2: float
    feedback_floor_mse_mm2: float
    measured_error_floor_mse_mm2: float
    u_std: float
    command_std_V: float
    command_p999_V: float
    p_outside_limits: float
    v_limits: tuple
    reference_given: bool
    mse_e0_mm2: float | None
    mse_converged_mm2: float | None
    mse_total_mm2: float | None
    error_removed_mse_mm2: float | None
    v_det_max_V: float | None
    fixed_point_iterations: int
    fixed_point_converged: bool
    worst_frequency_hz: float
    method: str
    freqs_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))
    command_psd: np.ndarray = field(default_factory=lambda: np.zeros(0))
    notes: tuple = ()

    def to_json_dict(self) -> dict:
        return jsonify({k: getattr(self, k) for k in (
            "verdict", "ok", "variance_mm2", "in_loop", "stationary", "error_floor_mse_mm2", "feedback_floor_mse_mm2",
            "measured_error_floor_mse_mm2", "u_std", "command_std_V", "command_p999_V", "p_outside_limits", "v_limits",
            "reference_given", "mse_e0_mm2", "mse_converged_mm2", "mse_total_mm2", "error_removed_mse_mm2",
            "v_det_max_V", "fixed_point_iterations", "fixed_point_converged", "worst_frequency_hz", "method", "notes")})


def _noise_system(rig: Rig) -> DiscreteSS:
    r"""The closed loop with the sensor noise as input: outputs ``[y, v]``, input ``n`` (``y_m = y + n``).

    Same state as :func:`nnilc_opt.plant.closed_loop`; the controller's ``y`` input becomes
    ``y + n``: :math:`B_n = [B_p D_y;\ B_y]`, :math:`D_n = [0;\ D_y]`.
    """
    cl = rig.closed_loop()
    p, c = rig.plant(), rig.controller.ss()
    By, Dy = c.B[:, [1]], float(c.D[0, 1])
    Bn = np.vstack([p.B * Dy, By])
    return DiscreteSS(cl.A, Bn, cl.C, np.array([[0.0], [Dy]]), cl.dt)


def _abs_quantile(v: np.ndarray, s: float, p: float) -> float:
    r"""``x`` with :math:`\frac1N\sum_k P(|v_k + s z| \le x) = p`, ``z`` standard normal (bisection)."""
    from scipy.special import ndtr

    v = np.abs(np.asarray(v, float))
    if s <= 0:
        return float(np.quantile(v, p))
    F = lambda x: float(np.mean(ndtr((x - v) / s) - ndtr((-x - v) / s)))
    lo, hi = 0.0, float(v.max()) + 10.0 * s
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if F(mid) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-9 * max(hi, 1e-300):
            break
    return 0.5 * (lo + hi)


def noise_analysis(true_rig: Rig, upd: LinearUpdate, N: int, noise: NoiseModel, *, reference: np.ndarray | None = None,
                   percentile: float = 99.9, max_fixed_point_iterations: int = 400) -> NoiseResult:
    r"""Converged error floor and command spread from sensor noise, by variance propagation over trials.

    With the measured output :math:`y^m_j = y_j + n_j` (:math:`n_j` white in time and
    independent between trials, variance :math:`\sigma^2 = \sigma_n^2 + \Delta^2/12`), the
    linear loop gives :math:`e^m_j = e_0 - G u_j - S_n n_j` with :math:`S_n = 1 + H_{yn}`
    (``H_yn`` the noise-to-output map of the feedback loop; 0 and :math:`S_n = 1` when the
    noise is not in the loop), and the law's update :math:`u_{j+1} = A u_j + B e_j`
    makes the fluctuation :math:`\tilde u_j = u_j - \mathrm E u_j` obey

    .. math::

        \tilde u_{j+1} = T\tilde u_j - B S_n n_j, \qquad
        P_{j+1} = T P_j T^{\mathsf T} + \sigma^2 (B S_n)(B S_n)^{\mathsf T},

    a discrete Lyapunov recursion over trials. On the Toeplitz (circulant) approximation
    of the operators each DFT frequency of the trial decouples, and the stationary
    solution is

    .. math::

        S_u(\omega) = \frac{\sigma^2 |B(\omega) S_n(\omega)|^2}{1 - |T(\omega)|^2},\quad
        S_e = |G|^2 S_u + \sigma^2 |H_{yn}|^2,\quad
        S_v = |T_{vu}|^2 S_u + \sigma^2 |H_{vn}|^2

    (true error :math:`r - y` and command ``v``; :math:`\tilde u_j` is independent of
    :math:`n_j`), finite iff :math:`|T(e^{j\omega})| < 1` at every frequency. The
    per-sample variances are the averages of the spectra over the ``N`` DFT bins.
    ``T``, ``B = A L`` are the law's own frequency responses (``upd.A_freq``,
    ``upd.L_freq``), ``G``, ``T_vu``, ``H_yn``, ``H_vn`` those of ``true_rig``'s linear loop:
    O(N) memory, no matrix. With a ``reference`` the deterministic converged state is the
    fixed point of the law's own update on the lifted loop (iterated, O(N log N) per
    iteration), and the command's 99.9th percentile pools it with the Gaussian
    fluctuation. This is the Toeplitz limit: trial-edge effects of zero-phase filters and
    of the inverse are neglected (checked against simulated campaigns in
    ``tests/test_check_noise.py``).
    """
    N = as_int("N", N, 2)
    as_float("percentile", percentile, lo=0.0, lo_open=True, hi=100.0, hi_open=True)
    ts = true_rig.ts
    var = noise.variance_mm2
    k = np.arange(N // 2 + 1)
    f = k / (N * ts)
    w = np.full(k.size, 2.0)
    w[0] = 1.0
    if N % 2 == 0:
        w[-1] = 1.0
    w /= N
    loop = LiftedLoop.from_rig(true_rig, N)
    Gsys = loop.siso("y", "u")
    g, lf, a, tf = frequency_parts(lambda ff: freqresp(Gsys, ff), upd, f, ts)
    tvu = freqresp(loop.siso("v", "u"), f)
    if noise.in_loop:
        ns = _noise_system(true_rig)
        hyn, hvn = freqresp(ns.siso(0, 0), f), freqresp(ns.siso(1, 0), f)
    else:
        hyn, hvn = np.zeros(f.size, complex), np.zeros(f.size, complex)
    Wn = a * lf * (1.0 + hyn)
    absT2 = np.abs(tf) ** 2
    stationary = bool(np.all(absT2 < 1.0))
    notes: list[str] = []
    with np.errstate(divide="ignore", invalid="ignore"):
        Su = np.where(absT2 < 1.0, var * np.abs(Wn) ** 2 / (1.0 - absT2), np.inf)
        Su = np.where(np.abs(Wn) == 0, 0.0, Su)
    Se = np.abs(g) ** 2 * Su + var * np.abs(hyn) ** 2
    Sem = np.abs(g) ** 2 * Su + var * np.abs(1.0 + hyn) ** 2
    Sv = np.abs(tvu) ** 2 * Su + var * np.abs(hvn) ** 2
    with np.errstate(invalid="ignore"):
        var_e, var_em, var_u, var_v = (float(np.sum(w * S)) for S in (Se, Sem, Su, Sv))
    fb_e = float(var * np.sum(w * np.abs(hyn) ** 2))
    if not stationary:
        i = first_max(absT2)
        notes.append(f"|T| = {math.sqrt(absT2[i]):.4g} >= 1 at {f[i]:.4g} Hz: the noise accumulates over trials without "
                     "bound (no converged spread)")
    s_v = math.sqrt(var_v) if math.isfinite(var_v) else math.inf
    iw = first_max(np.where(np.isfinite(Sv), Sv, np.inf))
    vmin, vmax = float(true_rig.v_min), float(true_rig.v_max)
    p = float(percentile) / 100.0
    # ---- deterministic converged state (fixed point of the law's own update on the lifted loop)
    mse0 = msec = removed = vdet_max = None
    iters, conv = 0, True
    vdet = np.zeros(N)
    if reference is not None:
        r = np.asarray(reference, float).reshape(-1)
        if r.size != N:
            raise StabilityConfigError(f"reference: expected {N} samples, got {r.size}")
        Gt = loop.G
        e0 = r - loop.T_yr.matvec(r)
        u = np.zeros(N)
        conv = False
        for iters in range(1, max_fixed_point_iterations + 1):
            un = np.asarray(upd.step(u, e0 - Gt.matvec(u)), float)
            if not np.all(np.isfinite(un)):
                break
            du = np.linalg.norm(un - u)
            u = un
            if du <= 1e-10 * max(np.linalg.norm(u), 1e-300):
                conv = True
                break
        e_inf = e0 - Gt.matvec(u)
        vdet = loop.T_vr.matvec(r) + loop.T_vu.matvec(u)
        mse0, msec = float(np.mean(e0 ** 2)), float(np.mean(e_inf ** 2))
        removed = mse0 - msec
        vdet_max = float(np.max(np.abs(vdet)))
        if not conv:
            notes.append(f"the noise-free fixed point did not converge in {iters} iterations: deterministic values are "
                         f"those after {iters} trials")
    if math.isfinite(s_v):
        from scipy.special import ndtr

        p999 = _abs_quantile(vdet, s_v, p)
        if s_v > 0:
            p_out = float(np.mean(1.0 - ndtr((vmax - vdet) / s_v) + ndtr((vmin - vdet) / s_v)))
        else:
            p_out = float(np.mean((vdet > vmax) | (vdet < vmin)))
    else:
        p999, p_out = math.inf, 1.0
    flags = []
    if not stationary:
        flags.append("not stationary")
    if p_out > 1.0 - p or (vdet_max is not None and vdet_max > max(abs(vmin), vmax)):
        flags.append("command leaves the limits")
        notes.append(f"predicted converged command: {percentile:g}th percentile of |v| = {p999:.4g} V, "
                     f"{100 * p_out:.3g} % of the samples outside [{vmin:g}, {vmax:g}] V (noise std of v: {s_v:.4g} V, "
                     f"peak of its spectrum at {f[iw]:.4g} Hz)")
    added = var_e - fb_e
    if removed is not None and added > removed:
        flags.append("noise floor exceeds the error removed")
        notes.append(f"learning adds {added:.4g} mm² of noise to the error (per-sample MSE) but removes only "
                     f"{removed:.4g} mm² of the feedback-only error")
    verdict = "; ".join(flags) if flags else "ok"
    return NoiseResult(verdict=verdict, ok=not flags, variance_mm2=var, in_loop=noise.in_loop, stationary=stationary,
                       error_floor_mse_mm2=var_e, feedback_floor_mse_mm2=fb_e, measured_error_floor_mse_mm2=var_em,
                       u_std=math.sqrt(var_u) if math.isfinite(var_u) else math.inf, command_std_V=s_v,
                       command_p999_V=float(p999), p_outside_limits=float(p_out), v_limits=(vmin, vmax),
                       reference_given=reference is not None, mse_e0_mm2=mse0, mse_converged_mm2=msec,
                       mse_total_mm2=None if msec is None else msec + var_e, error_removed_mse_mm2=removed,
                       v_det_max_V=vdet_max, fixed_point_iterations=int(iters), fixed_point_converged=bool(conv),
                       worst_frequency_hz=float(f[iw]), method="frequency-domain Lyapunov (DFT bins of the trial)",
                       freqs_hz=f, command_psd=Sv, notes=tuple(notes))
