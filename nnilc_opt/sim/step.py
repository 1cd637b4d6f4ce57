"""The symbolic closed-loop step: one sample of the rig as a CasADi function.

At sample ``k`` the sensor reads the position, the controller computes the requested
command ``v[k]`` from the (learned-signal-modified) reference and the reading, the
amplifier saturates it to ``[v_min, v_max]`` and holds it over ``[k ts, (k+1) ts)``
(zero-order hold) while the mechanics with friction are integrated with ``substeps``
sub-steps of length ``h = ts / substeps``.

**LuGre**: a linearly implicit, L-stable, second-order Rosenbrock method (ROS2,
Verwer et al., SIAM J. Sci. Comput. 20(4), 1999) using the exact Jacobian:

.. math::

    W = I - \\gamma h J,\\quad k_1 = W^{-1} f(s_n),\\quad
    k_2 = W^{-1}\\left(f(s_n + h k_1) - 2 k_1\\right),\\quad
    s_{n+1} = s_n + \\tfrac{3}{2} h k_1 + \\tfrac{1}{2} h k_2,\\quad
    \\gamma = 1 + 1/\\sqrt{2}.

L-stability matters: with paper Table 1 verbatim the bristle damping gives a
time constant of about 1 µs, a million times shorter than the sample time.

**Static friction**: the implicit step of :mod:`nnilc_opt.sim.static`. Without friction
the mechanics are linear and are advanced exactly (ZOH, :func:`nnilc_opt.sim.structure.zoh_mechanics`).

The anti-windup is conditional integration: on a sample where the request is
outside the limits, the integrator state of the controller is held if its update
would drive the request further out (as :meth:`nnilc_opt.plant.Controller.step`).
"""

from __future__ import annotations

import math
from functools import lru_cache

import casadi as ca

from ..errors import ParameterError
from .static import static_substep
from .structure import FRIC, PHYS, SUPPORTED_FRICTION, Structure

__all__ = ["GAMMA", "step_function"]

#: The ROS2 parameter :math:`\\gamma = 1 + 1/\\sqrt 2`.
GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


def _mech_rhs(P: dict, s, Fa):
    """Continuous LuGre dynamics f(s) of the mechanics for a constant actuator force Fa (SI)."""
    x, v, z = s[0], s[1], s[2]
    w = v * P["ivs"]
    g = P["Fc"] + P["dF"] * ca.exp(-w * w)
    zd = v - P["sigma0"] * ca.fabs(v) / g * z
    F = P["sigma0"] * z + P["sigma1"] * zd + P["sigma2"] * v
    return ca.vertcat(v, (Fa - P["Ks"] * x - P["C"] * v - F) * P["iM"], zd)


def _wsolve(W, b):
    """Solve the small system W d = b symbolically, using W's structure.

    W = I - gamma h J with J[0] = (0, 1, 0) and, for LuGre, J[2, 0] = 0; the
    pivots W[0,0] = 1 and W[2,2] = 1 + gamma h sigma0 |v| / g > 0 never vanish.
    """
    n = W.shape[0]
    if n == 2:
        det = W[0, 0] * W[1, 1] - W[0, 1] * W[1, 0]
        return ca.vertcat((W[1, 1] * b[0] - W[0, 1] * b[1]) / det, (W[0, 0] * b[1] - W[1, 0] * b[0]) / det)
    w00, w01, w10, w11, w12, w21, w22 = W[0, 0], W[0, 1], W[1, 0], W[1, 1], W[1, 2], W[2, 1], W[2, 2]
    d1 = (b[1] - w10 * b[0] / w00 - w12 * b[2] / w22) / (w11 - w10 * w01 / w00 - w12 * w21 / w22)
    d0 = (b[0] - w01 * d1) / w00
    d2 = (b[2] - w21 * d1) / w22
    return ca.vertcat(d0, d1, d2)


@lru_cache(maxsize=64)
def step_function(st: Structure) -> ca.Function:
    """CasADi function: one sample of the closed loop.

    Inputs: state s (mechanics then controller), w = [r, u, noise], parameters p.
    Outputs: next state, o = [y_meas, x_mm, v_req, v_applied, saturated].
    """
    npl = st.n_plant
    nm = npl if npl else 3 if st.friction == "lugre" else 2
    nc = st.nc
    if st.friction not in SUPPORTED_FRICTION:
        raise ParameterError(f"friction: expected one of {list(SUPPORTED_FRICTION)}, got {st.friction!r}")
    if npl and st.friction != "none":
        raise ParameterError(f"friction: a tf/ss plant takes no friction; expected 'none', got {st.friction!r}")
    names = list(PHYS) + list(FRIC[st.friction])
    nd, nsr = st.delay, st.n_series
    npar = len(names) + nc * nc + 3 * nc + 2 + (nsr * nsr + 2 * nsr + 1 if nsr else 0) + (npl * npl + 2 * npl)
    p = ca.SX.sym("p", npar)
    P = {n: p[i] for i, n in enumerate(names)}
    o = len(names)
    Ac = ca.reshape(p[o:o + nc * nc], nc, nc).T
    o += nc * nc
    Br, By, Cc = p[o:o + nc], p[o + nc:o + 2 * nc], p[o + 2 * nc:o + 3 * nc]
    o += 3 * nc
    Dr, Dy = p[o], p[o + 1]
    o += 2
    if nsr:
        As = ca.reshape(p[o:o + nsr * nsr], nsr, nsr).T
        o += nsr * nsr
        Bs, Cs, Ds = p[o:o + nsr], p[o + nsr:o + 2 * nsr], p[o + 2 * nsr]
        o += 2 * nsr + 1
    if npl:  # the tf/ss plant: x+ = Ap x + Bp v_eff, position Cp x (mm)
        Ap = ca.reshape(p[o:o + npl * npl], npl, npl).T
        o += npl * npl
        Bp, Cp = p[o:o + npl], p[o + npl:o + 2 * npl]
    s = ca.SX.sym("s", nm + nc + nd + nsr)
    w = ca.SX.sym("w", 3)
    r, u, noise = w[0], w[1], w[2]
    xm = s[:nm]
    xc = s[nm:nm + nc]
    xd = s[nm + nc:nm + nc + nd]
    xs = s[nm + nc + nd:]
    x_mm = ca.dot(Cp, xm) if npl else 1000.0 * xm[0]
    y = x_mm + P["noise"] * noise
    if st.quantize:
        q = P["lsb"]
        y = q * ca.floor(y * P["ilsb"] + 0.5)
        y = ca.fmin(ca.fmax(y, -P["stroke"] / 2), P["stroke"] / 2 - q)
    r_c = r + u if st.architecture == "serial" else r
    v_req = ca.dot(Cc, xc) + Dr * r_c + Dy * y
    if st.architecture == "parallel":
        v_req = v_req + u
    v_app = ca.fmin(ca.fmax(v_req, P["vmin"]), P["vmax"])
    sat = ca.if_else(ca.logic_or(v_req > P["vmax"], v_req < P["vmin"]), 1.0, 0.0)
    xc_next = ca.mtimes(Ac, xc) + Br * r_c + By * y
    if st.integrator is not None:
        i = st.integrator
        inc = xc_next[i] - xc[i]
        hold = ca.logic_or(ca.logic_and(v_req > P["vmax"], inc > 0), ca.logic_and(v_req < P["vmin"], inc < 0))
        xc_next[i] = ca.if_else(hold, xc[i], xc_next[i])
    # command path to the actuator: the unmodelled delay z^-d, then the series filter
    v_del = xd[nd - 1] if nd else v_app
    # (nd = 1: xd[:0] is 1-by-0 in CasADi, and vertcat would add a structural-zero row)
    xd_next = ca.vertcat(v_app, xd[:nd - 1]) if nd > 1 else v_app if nd == 1 else ca.SX(0, 1)
    if nsr:
        v_eff = ca.dot(Cs, xs) + Ds * v_del
        xs_next = ca.mtimes(As, xs) + Bs * v_del
    else:
        v_eff, xs_next = v_del, ca.SX(0, 1)
    Fa = P["gain"] * v_eff
    if npl:
        xm_next = ca.mtimes(Ap, xm) + Bp * v_eff  # exact ZOH of the tf/ss plant
    elif st.friction == "none":
        # exact ZOH of the linear mechanics (E, G precomputed from expm)
        xm_next = ca.vertcat(P["E00"] * xm[0] + P["E01"] * xm[1] + P["G0"] * Fa,
                             P["E10"] * xm[0] + P["E11"] * xm[1] + P["G1"] * Fa)
    elif st.friction == "static":
        xs, vs_ = xm[0], xm[1]
        for _ in range(st.substeps):
            xs, vs_ = static_substep(xs, vs_, Fa, 1.0 / P["iM"], P["C"], P["Ks"], P["Fc"], P["dF"], P["ivs"],
                                      P["Fv"], P["veps"], P["offset"], P["h"], st.solver_steps, ops=ca)
        xm_next = ca.vertcat(xs, vs_)
    else:
        h = P["h"]
        sm = ca.SX.sym("sm", nm)
        fa = ca.SX.sym("fa")
        f_sym = _mech_rhs(P, sm, fa)
        fJ = ca.Function("fJ", [sm, fa, p], [f_sym, ca.jacobian(f_sym, sm)])
        cur = xm
        for _ in range(st.substeps):
            f0, J = fJ(cur, Fa, p)
            W = ca.SX.eye(nm) - (GAMMA * h) * J
            k1 = _wsolve(W, f0)
            f1, _ = fJ(cur + h * k1, Fa, p)
            k2 = _wsolve(W, f1 - 2 * k1)
            cur = cur + 1.5 * h * k1 + 0.5 * h * k2
        xm_next = cur
    s_next = ca.vertcat(xm_next, xc_next, xd_next, xs_next)
    out = ca.vertcat(y, x_mm, v_req, v_app, sat)
    return ca.Function("step", [s, w, p], [s_next, out]).expand()
