"""The pure-Python per-step reference simulator: an oracle for the kernel and the bench baseline.

:func:`python_reference_trial` integrates the same model as the compiled kernel with the same
integrators (ROS2 for LuGre, the implicit step of :mod:`nnilc_opt.sim.static` for static
friction, the exact ZOH without friction), the controller stepped by
:meth:`nnilc_opt.plant.Controller.step`, in a plain Python loop over samples.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from ..friction import LuGreFriction
from ..plant import Rig
from ..signals import as_signal
from .static import static_solver_steps, static_substep
from .step import GAMMA
from .structure import DEFAULT_SUBSTEPS, check_bool, check_substeps, friction_kind, zoh_mechanics

__all__ = ["python_reference_trial"]


def python_reference_trial(rig: Rig, r, u=None, noise=None, substeps: int = DEFAULT_SUBSTEPS, *,
                           quantize: bool = True) -> np.ndarray:
    """The same model in a plain Python per-step loop (benchmark baseline and cross-check).

    Supports every friction kind of :data:`~nnilc_opt.sim.structure.SUPPORTED_FRICTION` and the options of
    :class:`SimOptions` that change the numbers (``substeps``, ``quantize``), with the
    same integrators as the kernel (ROS2 for LuGre, the implicit step for static friction,
    the exact ZOH without friction and for a tf/ss plant, ``rig.linear``).

    Parameters
    ----------
    rig : Rig
    r, u : array_like, shape (N,)
        Reference (mm) and learned signal; ``u`` zero when omitted.
    noise : array_like, shape (N,), optional
        Unit-variance sensor noise sequence (zero when omitted).
    substeps : int
        Sub-steps per sample, as :attr:`SimOptions.substeps`.
    quantize : bool
        As :attr:`SimOptions.quantize`.

    Returns
    -------
    numpy.ndarray, shape (N,)
        The true position in mm.
    """
    if not isinstance(rig, Rig):
        raise ParameterError(f"rig: expected a Rig, got {type(rig).__name__}")
    kind = friction_kind(rig)
    substeps = check_substeps(substeps)
    quantize = check_bool("quantize", quantize)
    r = as_signal(r, "r")
    N = r.shape[0]
    u = np.zeros(N) if u is None else as_signal(u, "u", N)
    noise = np.zeros(N) if noise is None else as_signal(noise, "noise", N)
    a, fr, ctrl, sen = rig.actuator, rig.friction, rig.controller, rig.sensor
    static = kind == "static"
    if static:
        steps = static_solver_steps(rig, substeps)
        sp = (a.M, a.C, a.Ks, fr.Fc, fr.Fs - fr.Fc, 1.0 / fr.vs, fr.Fv, fr.v_eps, fr.offset)
    zoh = zoh_mechanics(rig) if kind == "none" else None
    lug = isinstance(fr, LuGreFriction)
    lin = rig.linear.discrete(rig.ts) if rig.linear is not None else None  # a tf/ss plant: its exact ZOH
    xm = np.zeros(3 if lug else 2) if lin is None else np.zeros(lin.nx)
    xc = ctrl.initial_state()
    h = rig.ts / substeps
    out = np.empty(N)
    nd = int(rig.delay_samples)
    xd = np.zeros(nd)
    ser = rig.series_ss()
    xs_f = np.zeros(0 if ser is None else ser.nx)

    def f_and_J(s, Fa):
        x, v = s[0], s[1]
        if lug:
            z = s[2]
            ex = math.exp(-((v / fr.vs) ** 2))
            g = fr.Fc + (fr.Fs - fr.Fc) * ex
            dg = (fr.Fs - fr.Fc) * ex * (-2.0 * v / fr.vs ** 2)
            av = abs(v)
            sg = math.copysign(1.0, v) if v != 0 else 0.0
            alpha = fr.sigma0 * av / g
            dalpha = fr.sigma0 * (sg * g - av * dg) / g ** 2
            zd = v - alpha * z
            F = fr.sigma0 * z + fr.sigma1 * zd + fr.sigma2 * v
            dzd_dv = 1.0 - dalpha * z
            dzd_dz = -alpha
            dF_dv = fr.sigma1 * dzd_dv + fr.sigma2
            dF_dz = fr.sigma0 + fr.sigma1 * dzd_dz
            f = np.array([v, (Fa - a.Ks * x - a.C * v - F) / a.M, zd])
            J = np.array([[0.0, 1.0, 0.0],
                          [-a.Ks / a.M, (-a.C - dF_dv) / a.M, -dF_dz / a.M],
                          [0.0, dzd_dv, dzd_dz]])
            return f, J
        f = np.array([v, (Fa - a.Ks * x - a.C * v) / a.M])
        J = np.array([[0.0, 1.0], [-a.Ks / a.M, -a.C / a.M]])
        return f, J

    eye = np.eye(xm.shape[0])
    for k in range(N):
        x_mm = 1000.0 * xm[0] if lin is None else float(lin.C[0] @ xm)
        y = x_mm + sen.noise_std_mm * noise[k]
        if quantize and sen.bits:
            q = sen.lsb_mm
            y = min(max(q * math.floor(y / q + 0.5), -sen.stroke_mm / 2), sen.stroke_mm / 2 - q)
        out[k] = x_mm
        rc = r[k] + u[k] if rig.architecture == "serial" else r[k]
        v_req, xc = ctrl.step(xc, float(rc), float(y), rig.v_min, rig.v_max,
                              float(u[k]) if rig.architecture == "parallel" else 0.0)
        v_app = min(max(v_req, rig.v_min), rig.v_max)
        v_del = v_app
        if nd:
            v_del = xd[-1]
            xd = np.r_[v_app, xd[:-1]]
        v_eff = v_del
        if ser is not None:
            v_eff = float(ser.C[0] @ xs_f) + float(ser.D[0, 0]) * v_del
            xs_f = ser.A @ xs_f + ser.B[:, 0] * v_del
        Fa = a.gain * v_eff
        if lin is not None:
            xm = lin.A @ xm + lin.B[:, 0] * v_eff  # x+ = Ap x + Bp v_eff
            continue
        if kind == "none":
            E00, E01, E10, E11, G0, G1 = zoh
            xm = np.array([E00 * xm[0] + E01 * xm[1] + G0 * Fa, E10 * xm[0] + E11 * xm[1] + G1 * Fa])
            continue
        if static:
            xs, vs_ = xm[0], xm[1]
            for _ in range(substeps):
                xs, vs_ = static_substep(xs, vs_, Fa, *sp, h, steps)
            xm = np.array([xs, vs_])
            continue
        for _ in range(substeps):
            f0, J = f_and_J(xm, Fa)
            W = eye - GAMMA * h * J
            k1 = np.linalg.solve(W, f0)
            f1, _ = f_and_J(xm + h * k1, Fa)
            k2 = np.linalg.solve(W, f1 - 2 * k1)
            xm = xm + 1.5 * h * k1 + 0.5 * h * k2
    return out
