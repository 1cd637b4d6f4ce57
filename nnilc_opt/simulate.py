"""Nonlinear closed-loop trial simulator (compiled CasADi kernel).

One trial of the rig of :class:`nnilc_opt.plant.Rig`: at sample ``k`` the
sensor reads the position, the controller computes the requested command
``v[k]`` from the (learned-signal-modified) reference and the reading, the
amplifier saturates it to ``[v_min, v_max]`` and holds it over
``[k ts, (k+1) ts)`` (zero-order hold) while the mechanics with friction are
integrated with ``substeps`` sub-steps of length ``h = ts / substeps``.

**LuGre**: a linearly implicit, L-stable, second-order Rosenbrock method (ROS2,
Verwer et al., SIAM J. Sci. Comput. 20(4), 1999) using the exact Jacobian:

.. math::

    W = I - \\gamma h J,\\quad k_1 = W^{-1} f(s_n),\\quad
    k_2 = W^{-1}\\left(f(s_n + h k_1) - 2 k_1\\right),\\quad
    s_{n+1} = s_n + \\tfrac{3}{2} h k_1 + \\tfrac{1}{2} h k_2,\\quad
    \\gamma = 1 + 1/\\sqrt{2}.

L-stability matters: with paper Table 1 verbatim the bristle damping gives a
time constant of about 1 µs, a million times shorter than the sample time.

**Static friction** :math:`F(v) = g(v)\\tanh(v/v_\\epsilon) + F_v v + F_0`: an implicit
(Moreau-type) step. The smooth sign is taken at the *new* velocity, the Stribeck
magnitude :math:`g` at the old one, the spring by the trapezoid rule:

.. math::

    a\\, v_{n+1} + h\\, g(v_n) \\tanh(v_{n+1}/v_\\epsilon) = b,\\quad
    a = M + h (C + F_v) + \\tfrac{1}{2} h^2 K_s,\\quad
    b = M v_n + h\\left(F_a - F_0 - K_s x_n - \\tfrac{1}{2} h K_s v_n\\right),\\quad
    x_{n+1} = x_n + \\tfrac{1}{2} h (v_n + v_{n+1}).

The left side is strictly increasing in :math:`v_{n+1}`, so the root is unique for
every step size; it is found by a fixed number of safeguarded Halley steps inside a
bracket of the root (see :func:`_static_velocity`; the count is measured per rig). As
:math:`v_\\epsilon \\to 0` this is the stick/slip projection ("stick if
:math:`|b| \\le h g`, else slide with the sign of :math:`b`"). A linearly implicit
(Rosenbrock) step does not work here: its Jacobian is taken where the smooth sign is
either flat (sliding) or steep (sticking), and the step chatters across
:math:`v = 0` with an amplitude of :math:`h F_s / M \\gg v_\\epsilon` (measured:
33.97 mm RMS error at 8 substeps instead of 2.79 mm, docs/rig-model.md).
The scheme is first order; at the default 8 substeps the RMS tracking error of the
default sine is within 5e-4 (relative) of a 512-substep solution.

Without friction the mechanics are linear and are advanced exactly (ZOH).

The per-sample step function is built symbolically in CasADi with the rig's
numbers substituted, generated as C, and run by a small C driver (a loop over the
samples, an OpenMP loop over the trials of a batch) compiled once per rig and
cached (directory ``$NNILC_OPT_CACHE_DIR``, default ``~/.cache/nnilc_opt/kernels``;
the library's SHA-256 is recorded in a sidecar at build time and checked on the
exact bytes that are loaded; see :func:`_compile_kernel`); without a C compiler the
same function runs as a CasADi ``mapaccum`` in its virtual machine (see
``docs/rig-model.md`` for the choice and the measured times).
The anti-windup is conditional integration: on a sample where the request is
outside the limits, the integrator state of the controller is held if its update
would drive the request further out.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from contextlib import contextmanager
from pathlib import Path
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from .errors import ParameterError, SignalError, SolverError
from .friction import LuGreFriction, NoFriction, StaticFriction
from .plant import Rig
from .signals import Trial, as_signal

__all__ = ["simulate_trial", "simulate_batch", "SimOptions", "python_reference_trial", "DEFAULT_SUBSTEPS",
           "KernelCacheWarning", "kernel_cache_dir"]

#: Sub-steps per 1 ms sample that meet the accuracy criterion of docs/rig-model.md.
DEFAULT_SUBSTEPS = 8
_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
#: C compiler flags of the kernel (no fast-math: floor, comparisons and NaN must keep IEEE semantics).
_CFLAGS = ("-O2", "-shared", "-fPIC", "-fopenmp")


class KernelCacheWarning(RuntimeWarning):
    """A cached simulator kernel failed its SHA-256 check (corrupt or foreign file) and was rebuilt."""


def _check_substeps(substeps) -> int:
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or not 1 <= substeps <= 1000:
        raise ParameterError(f"substeps: expected an integer in [1, 1000], got {substeps!r}")
    return int(substeps)


def _check_bool(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name}: expected True or False, got {value!r}")
    return bool(value)


@dataclass(frozen=True)
class SimOptions:
    """Integration options (every option is honoured by the compiled kernel, CasADi's virtual
    machine and :func:`python_reference_trial` alike).

    Parameters
    ----------
    substeps : int
        Integration sub-steps per sample interval, in [1, 1000] (ROS2 steps for LuGre,
        implicit Moreau-type steps for static friction; unused without friction, which is exact).
    quantize : bool
        Apply the sensor's quantization (the noise level is set by ``seed``/``noise``).
    compiled : bool
        Use the C-compiled kernel (cached in :func:`kernel_cache_dir`); ``False``
        evaluates the same function in CasADi's virtual machine.
    """

    substeps: int = DEFAULT_SUBSTEPS
    quantize: bool = True
    compiled: bool = True

    def __post_init__(self):
        _check_substeps(self.substeps)
        _check_bool("quantize", self.quantize)
        _check_bool("compiled", self.compiled)


@dataclass(frozen=True)
class _Structure:
    """What the compiled kernel's code depends on (numbers are runtime parameters)."""

    friction: str
    nc: int
    integrator: int | None
    architecture: str
    quantize: bool
    substeps: int
    solver_steps: int = 0
    delay: int = 0
    n_series: int = 0


#: Friction kinds the simulator integrates (every route: compiled, CasADi VM, Python reference).
SUPPORTED_FRICTION = ("lugre", "none", "static")


def _friction_kind(rig: Rig) -> str:
    kind = getattr(rig.friction, "kind", None)
    if kind not in SUPPORTED_FRICTION:
        raise ParameterError(f"rig.friction: expected a friction model of kind {list(SUPPORTED_FRICTION)}, "
                             f"got {type(rig.friction).__name__} (kind {kind!r})")
    return kind


#: Relative accuracy of the implicit static-friction velocity (far below the step's truncation error).
_SOLVER_RTOL = 1e-12


def _static_solver_steps(rig: Rig, substeps: int) -> int:
    """Iterations of :func:`_static_velocity` that solve the implicit static-friction equation
    to :data:`_SOLVER_RTOL` for this rig and sub-step count.

    The equation :math:`s + \\kappa \\tanh s = \\beta` has the stiffness
    :math:`\\kappa = h g / (a v_\\epsilon)`, with :math:`g` between ``Fc`` and ``Fs``; the
    iteration needs more steps as :math:`\\kappa` grows (measured: 4 at 75, the preset at 8
    substeps; 6 at 1e4; 10 at 1e8). The count is measured for the rig's range of
    :math:`\\kappa` (see :func:`_solver_steps_for`).
    """
    a, fr = rig.actuator, rig.friction
    h = rig.ts / substeps
    am = a.M + h * (a.C + fr.Fv) + 0.5 * h * h * a.Ks
    return _solver_steps_for(h * fr.Fc / (am * fr.v_eps), h * max(fr.Fs, fr.Fc) / (am * fr.v_eps))


def _solver_tolerance(s, kappa: float):
    """Attainable accuracy of the scaled velocity ``s``: :data:`_SOLVER_RTOL` relative, but no
    finer than the rounding of :math:`\\kappa \\tanh s` (16 ulp of :math:`1 + \\kappa`)."""
    return _SOLVER_RTOL * np.abs(s) + 16.0 * np.finfo(float).eps * (1.0 + kappa)


@lru_cache(maxsize=256)
def _solver_steps_for(kappa_min: float, kappa_max: float) -> int:
    """Smallest fixed iteration count of :func:`_static_velocity` that reaches
    :func:`_solver_tolerance` on five values of :math:`\\kappa` in ``[kappa_min, kappa_max]``
    and, for each, 8000 right-hand sides :math:`\\beta` (log-spaced over 1e-8..1e12, relative
    to :math:`\\kappa` over 1e-3..1e3, and dense around the knee :math:`\\beta \\approx \\kappa`
    where convergence is slowest), plus one step of margin. The reference is 64 plain
    Newton steps from the lower bound (monotone, hence convergent).
    """
    kappas = np.unique(np.geomspace(max(kappa_min, 1e-12), max(kappa_max, 1e-12), 5))
    need = 0
    for k in kappas:
        beta = np.concatenate([np.geomspace(1e-8, 1e12, 3000), k * np.geomspace(1e-3, 1e3, 2000),
                               k + np.linspace(-30.0, 30.0, 3000)])
        beta = beta[beta >= 0.0]
        ref = np.maximum(beta / (1.0 + k), beta - k)
        for _ in range(64):
            t = np.tanh(ref)
            ref = ref - (ref + k * t - beta) / (1.0 + k * (1.0 - t * t))
        trace: list = []
        _static_velocity(beta, float(k), 40, ops=np, trace=trace)
        tol = _solver_tolerance(ref, k)
        ok = [bool(np.all(np.abs(x - ref) <= tol)) for x in trace]
        if not ok[-1]:
            raise SolverError(f"static friction: the implicit velocity iteration did not converge for kappa = {k:g}")
        n = len(ok) - 1  # trace[i] is the iterate after i steps
        while n > 0 and ok[n - 1]:
            n -= 1
        need = max(need, n)
    return need + 1


def _structure(rig: Rig, options: SimOptions) -> _Structure:
    kind = _friction_kind(rig)
    nc = np.atleast_2d(np.asarray(rig.controller.Ac)).shape[0]
    steps = _static_solver_steps(rig, int(options.substeps)) if kind == "static" else 0
    ser = rig.series_ss()
    return _Structure(kind, nc, rig.controller.integrator, rig.architecture,
                      bool(options.quantize and rig.sensor.bits), int(options.substeps), steps,
                      int(rig.delay_samples), 0 if ser is None else int(ser.nx))


_PHYS = ("iM", "C", "Ks", "gain", "vmin", "vmax", "noise", "lsb", "ilsb", "stroke", "h")
_FRIC = {"lugre": ("sigma0", "sigma1", "sigma2", "Fc", "dF", "ivs"),
         "static": ("Fc", "dF", "ivs", "Fv", "veps", "offset"),
         "none": ("E00", "E01", "E10", "E11", "G0", "G1")}


def _params(rig: Rig, substeps: int) -> np.ndarray:
    """Runtime parameter vector of the kernel for ``rig`` (layout: _PHYS, friction, controller)."""
    a, fr, sen, ctrl = rig.actuator, rig.friction, rig.sensor, rig.controller
    lsb = sen.lsb_mm
    p = [1.0 / a.M, a.C, a.Ks, a.gain, rig.v_min, rig.v_max, sen.noise_std_mm, lsb,
         1.0 / lsb if lsb > 0 else 0.0, sen.stroke_mm, rig.ts / substeps]
    if isinstance(fr, LuGreFriction):
        p += [fr.sigma0, fr.sigma1, fr.sigma2, fr.Fc, fr.Fs - fr.Fc, 1.0 / fr.vs]
    elif isinstance(fr, StaticFriction):
        p += [fr.Fc, fr.Fs - fr.Fc, 1.0 / fr.vs, fr.Fv, fr.v_eps, fr.offset]
    else:
        p += list(_zoh_mechanics(rig))
    p += list(np.atleast_2d(np.asarray(ctrl.Ac, float)).reshape(-1))
    p += list(np.asarray(ctrl.Br, float).reshape(-1)) + list(np.asarray(ctrl.By, float).reshape(-1))
    p += list(np.asarray(ctrl.Cc, float).reshape(-1)) + [ctrl.Dr, ctrl.Dy]
    ser = rig.series_ss()
    if ser is not None:  # the series filter between amplifier and actuator: As (row-major), Bs, Cs, Ds
        p += list(ser.A.reshape(-1)) + list(ser.B.reshape(-1)) + list(ser.C.reshape(-1)) + [float(ser.D[0, 0])]
    return np.asarray(p, dtype=float)


def _zoh_mechanics(rig: Rig) -> tuple:
    """``(E00, E01, E10, E11, G0, G1)``: exact ZOH of the frictionless mechanics over ``ts``,
    :math:`[x, v]^+ = E [x, v] + G F_a` (matrix exponential of the augmented system)."""
    import scipy.linalg as sla

    a = rig.actuator
    Maug = np.zeros((3, 3))
    Maug[:2, :2] = [[0.0, 1.0], [-a.Ks / a.M, -a.C / a.M]]
    Maug[:2, 2] = [0.0, 1.0 / a.M]
    E = sla.expm(Maug * rig.ts)
    return (E[0, 0], E[0, 1], E[1, 0], E[1, 1], E[0, 2], E[1, 2])


def _mech_rhs(P: dict, s, Fa):
    """Continuous LuGre dynamics f(s) of the mechanics for a constant actuator force Fa (SI)."""
    x, v, z = s[0], s[1], s[2]
    w = v * P["ivs"]
    g = P["Fc"] + P["dF"] * ca.exp(-w * w)
    zd = v - P["sigma0"] * ca.fabs(v) / g * z
    F = P["sigma0"] * z + P["sigma1"] * zd + P["sigma2"] * v
    return ca.vertcat(v, (Fa - P["Ks"] * x - P["C"] * v - F) * P["iM"], zd)


def _static_velocity(beta, kappa, steps: int, ops=math, trace: list | None = None):
    """Root :math:`s` of :math:`s + \\kappa \\tanh s = \\beta` (:math:`\\kappa \\ge 0`), the scaled
    new velocity :math:`v_{n+1}/v_\\epsilon` of the implicit static-friction step.

    The left side :math:`\\phi(s)` is odd and strictly increasing, so the root is unique and
    has the sign of :math:`\\beta`; for :math:`|\\beta|` it lies in the bracket
    :math:`[s_-, |\\beta|]` with :math:`s_- = \\max(|\\beta| / (1 + \\kappa),\\ |\\beta| - \\kappa)`
    (from :math:`0 \\le \\tanh s \\le \\min(s, 1)`); :math:`s_-` is already the answer in the
    linear part of the sticking cone and in deep sliding. From :math:`s_-`, ``steps`` Halley
    steps (cubic convergence)

    .. math::

        s \\leftarrow s - \\frac{2 \\phi \\phi'}{2 \\phi'^2 - \\phi \\phi''},

    each replaced by a Newton step :math:`s - \\phi/\\phi'` when its denominator falls below
    :math:`\\phi'^2`, and clipped to the bracket (E. Halley, Phil. Trans. 18, 1694; T. R. Scavo
    and J. B. Thoo, Amer. Math. Monthly 102(5), 1995). They need about half the steps of Newton's
    method (4 instead of 7 for the preset's :math:`\\kappa = 75`); the count is measured per
    rig (:func:`_solver_steps_for`), the result tested against ``brentq``. ``ops``: ``math``
    for floats, :mod:`numpy` for arrays, :mod:`casadi` for symbols (a fixed number of
    steps, no data-dependent branch). ``trace`` (a list) collects the iterates.
    """
    if ops is math:
        sg = math.copysign(1.0, beta) if beta != 0.0 else 0.0
        ab, fmax, fmin = abs(beta), max, min
        where = lambda c, x, y: x if c else y  # noqa: E731
    elif ops is np:
        sg, ab, fmax, fmin, where = np.sign(beta), np.abs(beta), np.maximum, np.minimum, np.where
    else:
        sg, ab, fmax, fmin, where = ca.sign(beta), ca.fabs(beta), ca.fmax, ca.fmin, ca.if_else
    lo = fmax(ab / (1.0 + kappa), ab - kappa)
    s = lo
    if trace is not None:
        trace.append(s)
    for _ in range(steps):
        t = ops.tanh(s)
        f = s + kappa * t - ab
        d1 = 1.0 + kappa * (1.0 - t * t)
        d2 = -2.0 * kappa * t * (1.0 - t * t)
        den = 2.0 * d1 * d1 - f * d2
        halley = den > d1 * d1
        s = fmin(fmax(s - f * where(halley, 2.0 * d1, 1.0) / where(halley, den, d1), lo), ab)
        if trace is not None:
            trace.append(s)
    return sg * s


def _static_substep(x, v, Fa, M, C, Ks, Fc, dF, ivs, Fv, veps, offset, h, steps, ops=math):
    """One implicit static-friction sub-step (module docstring): returns ``(x_{n+1}, v_{n+1})``."""
    w = v * ivs
    g = Fc + dF * ops.exp(-w * w)
    a = M + h * (C + Fv) + 0.5 * h * h * Ks
    b = M * v + h * (Fa - offset - Ks * x - 0.5 * h * Ks * v)
    vn = veps * _static_velocity(b / (a * veps), h * g / (a * veps), steps, ops)
    return x + 0.5 * h * (v + vn), vn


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


def _nstates_mech(rig: Rig) -> int:
    return 3 if isinstance(rig.friction, LuGreFriction) else 2


@lru_cache(maxsize=64)
def _step_function(st: _Structure) -> ca.Function:
    """CasADi function: one sample of the closed loop.

    Inputs: state s (mechanics then controller), w = [r, u, noise], parameters p.
    Outputs: next state, o = [y_meas, x_mm, v_req, v_applied, saturated].
    """
    nm = 3 if st.friction == "lugre" else 2
    nc = st.nc
    if st.friction not in SUPPORTED_FRICTION:
        raise ParameterError(f"friction: expected one of {list(SUPPORTED_FRICTION)}, got {st.friction!r}")
    names = list(_PHYS) + list(_FRIC[st.friction])
    nd, nsr = st.delay, st.n_series
    npar = len(names) + nc * nc + 3 * nc + 2 + (nsr * nsr + 2 * nsr + 1 if nsr else 0)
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
    s = ca.SX.sym("s", nm + nc + nd + nsr)
    w = ca.SX.sym("w", 3)
    r, u, noise = w[0], w[1], w[2]
    xm = s[:nm]
    xc = s[nm:nm + nc]
    xd = s[nm + nc:nm + nc + nd]
    xs = s[nm + nc + nd:]
    x_mm = 1000.0 * xm[0]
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
    xd_next = ca.vertcat(v_app, xd[:nd - 1]) if nd else ca.SX(0, 1)
    if nsr:
        v_eff = ca.dot(Cs, xs) + Ds * v_del
        xs_next = ca.mtimes(As, xs) + Bs * v_del
    else:
        v_eff, xs_next = v_del, ca.SX(0, 1)
    Fa = P["gain"] * v_eff
    if st.friction == "none":
        # exact ZOH of the linear mechanics (E, G precomputed from expm)
        xm_next = ca.vertcat(P["E00"] * xm[0] + P["E01"] * xm[1] + P["G0"] * Fa,
                             P["E10"] * xm[0] + P["E11"] * xm[1] + P["G1"] * Fa)
    elif st.friction == "static":
        xs, vs_ = xm[0], xm[1]
        for _ in range(st.substeps):
            xs, vs_ = _static_substep(xs, vs_, Fa, 1.0 / P["iM"], P["C"], P["Ks"], P["Fc"], P["dF"], P["ivs"],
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
            W = ca.SX.eye(nm) - (_GAMMA * h) * J
            k1 = _wsolve(W, f0)
            f1, _ = fJ(cur + h * k1, Fa, p)
            k2 = _wsolve(W, f1 - 2 * k1)
            cur = cur + 1.5 * h * k1 + 0.5 * h * k2
        xm_next = cur
    s_next = ca.vertcat(xm_next, xc_next, xd_next, xs_next)
    out = ca.vertcat(y, x_mm, v_req, v_app, sat)
    return ca.Function("step", [s, w, p], [s_next, out]).expand()


def kernel_cache_dir() -> Path:
    """Directory of the compiled simulator kernels.

    ``$NNILC_OPT_CACHE_DIR`` when set (and not empty), else ``~/.cache/nnilc_opt/kernels``.
    Read on every kernel build, so it can be changed at run time (tests use a temporary one).
    """
    d = os.environ.get("NNILC_OPT_CACHE_DIR")
    return Path(d).expanduser() if d else Path.home() / ".cache" / "nnilc_opt" / "kernels"


_DRIVER = r"""
#include <string.h>
/* Trial driver: runs the CasADi-generated step function over N samples for B trials.
   W is (B, N, 3) row-major [r, u, noise]; O is (B, N, 5); S0 is (B, NS). */
int nnilc_run(int N, int B, const double* S0, const double* W, double* O) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  stepb_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  int fail = 0;
  #pragma omp parallel for if(B > 1) reduction(|:fail) schedule(static)
  for (int b = 0; b < B; ++b) {
    double s[NS], sn[NS];
    const casadi_real* arg[sz_arg > 2 ? sz_arg : 2];
    casadi_real* res[sz_res > 2 ? sz_res : 2];
    casadi_int iw[sz_iw + 1];
    casadi_real w[sz_w + 1];
    memcpy(s, S0 + (long)b * NS, sizeof(double) * NS);
    for (int k = 0; k < N; ++k) {
      long idx = (long)b * N + k;
      arg[0] = s; arg[1] = W + 3 * idx;
      res[0] = sn; res[1] = O + 5 * idx;
      if (stepb(arg, res, iw, w, 0)) { fail = 1; break; }
      memcpy(s, sn, sizeof(double) * NS);
    }
  }
  return fail;
}
"""


class _CompiledKernel:
    """The CasADi-generated C step function with a C loop over samples and an OpenMP loop over trials.

    Justification (docs/rig-model.md): CasADi's ``mapaccum`` evaluates a whole trial, but its nested
    map structure and the DM conversion of its inputs and outputs cost more than the integration
    itself; a 30-line driver around the generated step function removes both.
    """

    def __init__(self, lib, ns: int):
        import ctypes

        self._fn = lib.nnilc_run
        self._fn.restype = ctypes.c_int
        P = ctypes.POINTER(ctypes.c_double)
        self._fn.argtypes = [ctypes.c_int, ctypes.c_int, P, P, P]
        self._ptr = lambda a: a.ctypes.data_as(P)
        self.ns = ns
        self._lib = lib

    def run(self, S0: np.ndarray, W: np.ndarray) -> np.ndarray:
        """``S0`` (B, ns), ``W`` (B, N, 3) -> outputs (B, N, 5)."""
        S0 = np.ascontiguousarray(S0, dtype=np.float64)
        W = np.ascontiguousarray(W, dtype=np.float64)
        B, N, _ = W.shape
        O = np.empty((B, N, 5))
        if self._fn(int(N), int(B), self._ptr(S0), self._ptr(W), self._ptr(O)) != 0:
            raise SolverError("simulator kernel: the generated step function reported an evaluation error")
        return O


_SIDECAR = ".sha256"
#: Cache files already reported as corrupt or foreign in this process (each is reported once).
_WARNED: set[str] = set()


def _sidecar(so: Path) -> Path:
    return so.with_name(so.name + _SIDECAR)


def _verified_bytes(so: Path) -> bytes | None:
    """The bytes of ``so`` if their SHA-256 equals the one recorded in its sidecar, else ``None``."""
    try:
        data = so.read_bytes()
        recorded = _sidecar(so).read_text().split()[0]
    except (OSError, IndexError, UnicodeDecodeError):
        return None
    return data if hashlib.sha256(data).hexdigest() == recorded else None


@contextmanager
def _build_lock(path: Path):
    """Exclusive advisory lock (``flock``) held while one process builds a kernel; a no-op where
    ``fcntl`` does not exist (the atomic publication below still keeps readers safe)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(path, "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file in ``path``'s directory, then ``os.replace`` it onto ``path``."""
    fd, part = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), 0o644)  # mkstemp's 0600 would hide a shared cache from other users
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(part, path)
    except BaseException:
        try:
            os.unlink(part)
        except OSError:
            pass
        raise


def _load_private_copy(data: bytes, where: Path):
    """``dlopen`` a process-private copy of verified bytes (unlinked once loaded).

    Loading the cache file itself would leave a gap between the check and the load, and a
    later truncation or overwrite of the shared file would change the mapped code under the
    running process; the private copy is exactly the bytes whose hash was checked.
    """
    import ctypes

    last = None
    for d in (where, Path(tempfile.gettempdir())):
        try:
            fd, path = tempfile.mkstemp(dir=d, prefix=".nnilc_load_", suffix=".so")
        except OSError as exc:
            last = exc
            continue
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            return ctypes.CDLL(path)
        except OSError as exc:
            last = exc
        finally:
            try:
                os.unlink(path)
            except OSError:
                pass
    raise last if last is not None else OSError("no directory to load the kernel from")


def _compile_kernel(step: ca.Function, ns: int) -> _CompiledKernel | None:
    """Generate C for ``step`` plus the driver, compile once (cached by source hash), load it.

    Cache protocol (directory :func:`kernel_cache_dir`): the library
    ``nnilc_kernel_<source hash>.so`` has a sidecar ``<name>.so.sha256`` (``sha256sum``
    format) holding the SHA-256 of the library, written at build time. Before loading, the
    library's bytes are hashed and compared with the sidecar; a missing sidecar, a truncated,
    overwritten or foreign library fails the check, is reported once per process
    (:class:`KernelCacheWarning`) and rebuilt. Builds run under an exclusive lock file
    (``.<name>.lock``), re-check the cache after taking it (another process may have just
    built the kernel), compile in a private temporary directory and publish the library and
    then the sidecar each by ``os.replace`` of a temporary file in the cache directory, so a
    concurrent reader sees either the old or the new file, never a partial one.

    Returns ``None`` when no C compiler is available (or ``NNILC_OPT_NO_COMPILE`` is set), or
    the cache directory cannot be used; callers then use CasADi's virtual machine (same numbers,
    slower).
    """
    if os.environ.get("NNILC_OPT_NO_COMPILE"):
        return None
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("stepb.c", {"with_header": False})
        cg.add(step)
        cg.generate(tmp + os.sep)
        src = Path(tmp, "stepb.c").read_bytes() + f"\n#define NS {ns}\n".encode() + _DRIVER.encode()
        digest = hashlib.sha256(src + ca.__version__.encode() + " ".join(_CFLAGS).encode()).hexdigest()[:20]
        d = kernel_cache_dir()
        so = d / f"nnilc_kernel_{digest}.so"
        data = _verified_bytes(so)
        if data is None:
            try:
                d.mkdir(parents=True, exist_ok=True)
                with _build_lock(d / f".{so.name}.lock"):
                    data = _verified_bytes(so)
                    if data is None:
                        if (so.exists() or _sidecar(so).exists()) and str(so) not in _WARNED:
                            _WARNED.add(str(so))
                            why = ("does not match the SHA-256 recorded in" if _sidecar(so).exists()
                                   else "has no SHA-256 sidecar") + f" {_sidecar(so).name}"
                            warnings.warn(f"simulator kernel cache: {so} {why} (corrupt or foreign file); "
                                          f"rebuilding it", KernelCacheWarning, stacklevel=2)
                        Path(tmp, "kernel.c").write_bytes(src)
                        # relative names and cwd=tmp: the library does not embed the random temp path
                        subprocess.run([cc, *_CFLAGS, "kernel.c", "-o", "kernel.so"], check=True,
                                       capture_output=True, timeout=120, cwd=tmp)
                        data = Path(tmp, "kernel.so").read_bytes()
                        _atomic_write(so, data)
                        _atomic_write(_sidecar(so), f"{hashlib.sha256(data).hexdigest()}  {so.name}\n".encode())
            except (OSError, subprocess.SubprocessError):
                return None
    try:
        return _CompiledKernel(_load_private_copy(data, d), ns)
    except OSError:
        return None


@lru_cache(maxsize=128)
def _baked_step(st: _Structure, pvals: tuple) -> ca.Function:
    """The step function with the rig's numbers substituted (constant-folded by the C compiler)."""
    F = _step_function(st)
    s = ca.SX.sym("s", F.size1_in(0))
    w = ca.SX.sym("w", 3)
    out = F(s, w, ca.DM(list(pvals)))
    return ca.Function("stepb", [s, w], list(out[:2]))


@lru_cache(maxsize=128)
def _kernel(st: _Structure, pvals: tuple) -> _CompiledKernel | None:
    step = _baked_step(st, pvals)
    return _compile_kernel(step, step.size1_in(0))


@lru_cache(maxsize=64)
def _vm_trial_function(st: _Structure, pvals: tuple, N: int) -> ca.Function:
    """Whole-trial function (s0, W) -> (S, O) in CasADi's virtual machine (no compiler needed)."""
    return _baked_step(st, pvals).mapaccum("trial", N)


def _run(rig: Rig, options: SimOptions, S0: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Outputs (B, N, 5) for initial states S0 (B, ns) and inputs W (B, N, 3)."""
    st, pv = _structure(rig, options), tuple(_params(rig, options.substeps))
    k = _kernel(st, pv) if options.compiled else None
    if k is not None:
        return k.run(S0, W)
    B, N, _ = W.shape
    F = _vm_trial_function(st, pv, N)
    out = np.empty((B, N, 5))
    for b in range(B):
        _, O = F(S0[b], W[b].T)
        out[b] = np.asarray(O).T
    return out


def _initial_state(rig: Rig) -> np.ndarray:
    nm = _nstates_mech(rig)
    nc = np.atleast_2d(np.asarray(rig.controller.Ac)).shape[0]
    ser = rig.series_ss()
    return np.zeros(nm + nc + int(rig.delay_samples) + (0 if ser is None else ser.nx))


def _noise(rig: Rig, N: int, seed, noise):
    if noise is not None:
        return as_signal(noise, "noise", N)
    if rig.sensor.noise_std_mm == 0.0:
        return np.zeros(N)
    if seed is None:
        raise SignalError("seed: expected an integer seed for the sensor noise (every random draw takes an explicit seed)")
    return np.random.default_rng(seed).standard_normal(N)


def simulate_trial(rig: Rig, r, u=None, seed: int | None = 0, *, options: SimOptions = SimOptions(),
                   noise=None) -> Trial:
    """Run one nonlinear closed-loop trial.

    Parameters
    ----------
    rig : Rig
    r : array_like, shape (N,)
        Reference, mm.
    u : array_like, shape (N,), optional
        Learned signal (mm serial, V parallel); zero when omitted.
    seed : int or None
        Seed of the sensor noise (unit-variance white noise scaled by
        ``rig.sensor.noise_std_mm``). Required when the sensor is noisy.
    options : SimOptions
    noise : array_like, optional
        Explicit unit-variance noise sequence (overrides ``seed``).

    Returns
    -------
    Trial
    """
    if not isinstance(rig, Rig):
        raise ParameterError(f"rig: expected a Rig, got {type(rig).__name__}")
    r = as_signal(r, "r")
    N = r.shape[0]
    u = np.zeros(N) if u is None else as_signal(u, "u", N)
    nz = _noise(rig, N, seed, noise)
    t0 = time.perf_counter()
    W = np.empty((1, N, 3))
    W[0, :, 0], W[0, :, 1], W[0, :, 2] = r, u, nz
    O = _run(rig, options, _initial_state(rig)[None, :], W)[0].T
    dt = time.perf_counter() - t0
    return Trial(r=r, y=O[0].copy(), y_true=O[1].copy(), u=u, v=O[2].copy(), v_applied=O[3].copy(),
                 saturated=O[4] > 0.5,
                 meta={"rig": rig.name, "architecture": rig.architecture, "seed": seed,
                       "substeps": options.substeps, "sim_time_s": dt})


def simulate_batch(rig: Rig, R, U=None, seeds=None, *, options: SimOptions = SimOptions()) -> list[Trial]:
    """Run ``B`` independent trials at once (references as rows of ``R``)."""
    R = as_signal(R, "R", allow_batch=True)
    if R.ndim == 1:
        R = R[None]
    B, N = R.shape
    U = np.zeros_like(R) if U is None else as_signal(U, "U", N, allow_batch=True).reshape(B, N)
    if seeds is None:
        seeds = list(range(B))
    if len(seeds) != B:
        raise SignalError(f"seeds: expected {B} seeds, got {len(seeds)}")
    NZ = np.vstack([_noise(rig, N, s, None) for s in seeds])
    W = np.stack([R, U, NZ], axis=-1)
    S0 = np.tile(_initial_state(rig)[None, :], (B, 1))
    O = np.moveaxis(_run(rig, options, S0, W), -1, 0)
    return [Trial(r=R[b], y=O[0, b].copy(), y_true=O[1, b].copy(), u=U[b], v=O[2, b].copy(),
                  v_applied=O[3, b].copy(), saturated=O[4, b] > 0.5,
                  meta={"rig": rig.name, "architecture": rig.architecture, "seed": seeds[b],
                        "substeps": options.substeps}) for b in range(B)]


def python_reference_trial(rig: Rig, r, u=None, noise=None, substeps: int = DEFAULT_SUBSTEPS, *,
                           quantize: bool = True) -> np.ndarray:
    """The same model in a plain Python per-step loop (benchmark baseline and cross-check).

    Supports every friction kind of :data:`SUPPORTED_FRICTION` and the options of
    :class:`SimOptions` that change the numbers (``substeps``, ``quantize``), with the
    same integrators as the kernel (ROS2 for LuGre, the implicit step for static friction,
    the exact ZOH without friction).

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
    kind = _friction_kind(rig)
    substeps = _check_substeps(substeps)
    quantize = _check_bool("quantize", quantize)
    r = as_signal(r, "r")
    N = r.shape[0]
    u = np.zeros(N) if u is None else as_signal(u, "u", N)
    noise = np.zeros(N) if noise is None else as_signal(noise, "noise", N)
    a, fr, ctrl, sen = rig.actuator, rig.friction, rig.controller, rig.sensor
    static = kind == "static"
    if static:
        steps = _static_solver_steps(rig, substeps)
        sp = (a.M, a.C, a.Ks, fr.Fc, fr.Fs - fr.Fc, 1.0 / fr.vs, fr.Fv, fr.v_eps, fr.offset)
    zoh = _zoh_mechanics(rig) if kind == "none" else None
    Ac = np.atleast_2d(np.asarray(ctrl.Ac, float))
    Br = np.asarray(ctrl.Br, float).reshape(-1)
    By = np.asarray(ctrl.By, float).reshape(-1)
    Cc = np.asarray(ctrl.Cc, float).reshape(-1)
    lug = isinstance(fr, LuGreFriction)
    xm = np.zeros(3 if lug else 2)
    xc = np.zeros(Ac.shape[0])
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
        x_mm = 1000.0 * xm[0]
        y = x_mm + sen.noise_std_mm * noise[k]
        if quantize and sen.bits:
            q = sen.lsb_mm
            y = min(max(q * math.floor(y / q + 0.5), -sen.stroke_mm / 2), sen.stroke_mm / 2 - q)
        out[k] = x_mm
        rc = r[k] + u[k] if rig.architecture == "serial" else r[k]
        v_req = Cc @ xc + ctrl.Dr * rc + ctrl.Dy * y + (u[k] if rig.architecture == "parallel" else 0.0)
        v_app = min(max(v_req, rig.v_min), rig.v_max)
        xcn = Ac @ xc + Br * rc + By * y
        if ctrl.integrator is not None:
            i = ctrl.integrator
            inc = xcn[i] - xc[i]
            if (v_req > rig.v_max and inc > 0) or (v_req < rig.v_min and inc < 0):
                xcn[i] = xc[i]
        xc = xcn
        v_del = v_app
        if nd:
            v_del = xd[-1]
            xd = np.r_[v_app, xd[:-1]]
        v_eff = v_del
        if ser is not None:
            v_eff = float(ser.C[0] @ xs_f) + float(ser.D[0, 0]) * v_del
            xs_f = ser.A @ xs_f + ser.B[:, 0] * v_del
        Fa = a.gain * v_eff
        if kind == "none":
            E00, E01, E10, E11, G0, G1 = zoh
            xm = np.array([E00 * xm[0] + E01 * xm[1] + G0 * Fa, E10 * xm[0] + E11 * xm[1] + G1 * Fa])
            continue
        if static:
            xs, vs_ = xm[0], xm[1]
            for _ in range(substeps):
                xs, vs_ = _static_substep(xs, vs_, Fa, *sp, h, steps)
            xm = np.array([xs, vs_])
            continue
        for _ in range(substeps):
            f0, J = f_and_J(xm, Fa)
            W = eye - _GAMMA * h * J
            k1 = np.linalg.solve(W, f0)
            f1, _ = f_and_J(xm + h * k1, Fa)
            k2 = np.linalg.solve(W, f1 - 2 * k1)
            xm = xm + 1.5 * h * k1 + 0.5 * h * k2
    return out
