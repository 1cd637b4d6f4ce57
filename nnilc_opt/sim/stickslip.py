"""The exact stick-slip simulator: a rigid body with set-valued Coulomb friction under a rig controller.

The plant is the direct dynamic model of Janot, Gautier & Brunot (2019),
"Data Set and Reference Models of EMPS", eq. (3), with the asymmetric friction
of their eq. (12) and an optional Stribeck term:

.. math::

    M \\ddot q = F - f(\\dot q) - \\text{offset}, \\qquad
    f(v) = \\begin{cases}
        F_v^+ v + F_c^+ + (F_s - F_c^+) e^{-(|v|/v_s)^\\delta} & v > 0 \\\\
        F_v^- v - F_c^- - (F_s - F_c^-) e^{-(|v|/v_s)^\\delta} & v < 0
    \\end{cases}

with stiction at :math:`v = 0` while :math:`-F_s^- \\le F - \\text{offset} \\le F_s^+`
(the static level is :math:`F_c^\\pm` without Stribeck). At each sample ``k`` the
controller (a :class:`~nnilc_opt.plant.Controller`, stepped by
:meth:`~nnilc_opt.plant.Controller.step`; for EMPS :meth:`~nnilc_opt.plant.Controller.emps`,
the benchmark's eq. (6)) reads the position :math:`y_k = 1000\\, q_k` in mm and requests

.. math::

    v_k = C_c x_k + D_r r_k + D_y y_k + v^{add}_k, \\qquad
    \\bar v_k = \\operatorname{sat}_{[v_-, v_+]}(v_k),

and the force :math:`F = g_\\tau \\bar v_k + d_k` is held constant (ZOH) on
:math:`[t_k, t_{k+1})`. ``v_add`` is a parallel learned signal (V); a serial learned
signal is added to the reference instead. Positions are in mm and commands in V at the
interface; the mechanics are integrated in SI (m, m/s, N).

Integration
-----------
``"exact"`` (default without Stribeck): between velocity reversals the
dynamics are linear, :math:`v(t) = v_\\infty + (v_0 - v_\\infty) e^{-t F_v/M}`,
so each sample interval is integrated in closed form, with the time of a
zero crossing solved exactly; at :math:`v = 0` the body sticks for the rest of
the interval unless the net force exceeds the static friction (Karnopp-type
stick-slip, no smoothing of ``sign``). At most two events per interval occur.

``"moreau"`` (required with Stribeck): ``substeps`` sub-steps of an
implicit (Moreau) time-stepping, the set-valued ``sign`` solved exactly at
the new velocity and the Stribeck magnitude taken at the old velocity:
:math:`p = M v + h (F - \\text{offset})`; :math:`v^+ = 0` if
:math:`-h F_s^-(v) \\le p \\le h F_s^+(v)`, else
:math:`v^+ = (p \\mp h F^\\pm(v)) / (M + h F_v^\\pm)`; position by the trapezoid
rule. It converges to ``"exact"`` as ``substeps`` grows (tested).

The smooth-sign counterpart on a :class:`~nnilc_opt.plant.Rig` is the compiled kernel
(:func:`nnilc_opt.sim.simulate_trial` with :class:`~nnilc_opt.friction.StaticFriction`);
:meth:`RigidBodyFriction.from_rig` gives this simulator the same rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import ParameterError
from ..friction import StaticFriction, stribeck
from ..plant import Controller, Rig
from ..validation import real
from ..signals import as_signal

__all__ = ["RigidBodyFriction", "StickSlipTrial", "simulate_stickslip"]

#: Millimetres per metre (the interface is in mm, the mechanics in m).
MM_PER_M = 1000.0


@dataclass(frozen=True)
class RigidBodyFriction:
    """Rigid body with (a)symmetric viscous + Coulomb friction, offset, optional Stribeck.

    Attributes
    ----------
    M_kg : float
        Mass, kg (> 0).
    Fv_pos, Fv_neg : float
        Viscous coefficients for v > 0 and v < 0, N·s/m (>= 0).
    Fc_pos, Fc_neg : float
        Coulomb levels for v > 0 and v < 0, N (>= 0, magnitudes).
    offset_N : float
        Constant force offset of the IDIM, N (enters as ``- offset``).
    Fs_N : float or None
        Stribeck static level, N (>= 0); ``None`` disables the Stribeck term.
    vs_m_per_s : float or None
        Stribeck velocity, m/s (> 0); required with ``Fs_N``.
    stribeck_exponent : float
        Shape exponent δ (> 0), 2 for the Gaussian Stribeck curve.
    """

    M_kg: float
    Fv_pos: float
    Fv_neg: float
    Fc_pos: float
    Fc_neg: float
    offset_N: float = 0.0
    Fs_N: float | None = None
    vs_m_per_s: float | None = None
    stribeck_exponent: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "M_kg", real("M_kg", self.M_kg, lo=0.0, lo_open=True))
        for name in ("Fv_pos", "Fv_neg", "Fc_pos", "Fc_neg"):
            object.__setattr__(self, name, real(name, getattr(self, name), lo=0.0))
        object.__setattr__(self, "offset_N", real("offset_N", self.offset_N))
        if (self.Fs_N is None) != (self.vs_m_per_s is None):
            raise ParameterError(
                f"Fs_N is {self.Fs_N!r} and vs_m_per_s is {self.vs_m_per_s!r}: give both (Stribeck) or neither"
            )
        if self.Fs_N is not None:
            object.__setattr__(self, "Fs_N", real("Fs_N", self.Fs_N, lo=0.0))
            object.__setattr__(self, "vs_m_per_s", real("vs_m_per_s", self.vs_m_per_s, lo=0.0, lo_open=True))
        object.__setattr__(
            self, "stribeck_exponent", real("stribeck_exponent", self.stribeck_exponent, lo=0.0, lo_open=True)
        )

    @classmethod
    def symmetric(cls, M_kg: float, Fv: float, Fc: float, offset_N: float = 0.0) -> RigidBodyFriction:
        """Symmetric friction, the benchmark's eq. (1): ``tau = M q'' + Fv q' + Fc sign(q') + offset``."""
        return cls(M_kg=M_kg, Fv_pos=Fv, Fv_neg=Fv, Fc_pos=Fc, Fc_neg=Fc, offset_N=offset_N)

    @property
    def has_stribeck(self) -> bool:
        return self.Fs_N is not None

    def friction_force(self, v: np.ndarray) -> np.ndarray:
        """Sliding friction ``f(v)`` (0 at v = 0), N, elementwise for v in m/s (Stribeck curve of
        :func:`nnilc_opt.friction.stribeck` on each side)."""
        v = np.asarray(v, dtype=np.float64)
        pos = v > 0
        neg = v < 0
        fc_p = np.full_like(v, self.Fc_pos)
        fc_n = np.full_like(v, self.Fc_neg)
        if self.has_stribeck:
            fc_p = stribeck(v, self.Fc_pos, self.Fs_N, self.vs_m_per_s, self.stribeck_exponent)
            fc_n = stribeck(v, self.Fc_neg, self.Fs_N, self.vs_m_per_s, self.stribeck_exponent)
        return np.where(pos, self.Fv_pos * v + fc_p, 0.0) + np.where(neg, self.Fv_neg * v - fc_n, 0.0)

    @classmethod
    def from_rig(cls, rig: Rig) -> RigidBodyFriction:
        """The rigid body of a :class:`~nnilc_opt.plant.Rig` with static friction (``Ks = 0``): mass
        ``M``, viscous ``C + Fv``, Coulomb ``Fc`` (set-valued here, the limit
        :math:`v_\\epsilon \\to 0` of the rig's smooth sign), ``offset``, and the Stribeck term when
        ``Fs > Fc``."""
        rig.require_rigid_body("the stick-slip simulator (RigidBodyFriction.from_rig)")
        a, fr = rig.actuator, rig.friction
        if not isinstance(fr, StaticFriction) or a.Ks != 0.0:
            raise ParameterError(f"rig: expected static friction and actuator.Ks = 0 for a rigid body, got "
                                 f"{type(fr).__name__} and Ks = {a.Ks!r}")
        fv = a.C + fr.Fv
        strib = fr.Fs > fr.Fc
        return cls(M_kg=a.M, Fv_pos=fv, Fv_neg=fv, Fc_pos=fr.Fc, Fc_neg=fr.Fc, offset_N=fr.offset,
                   Fs_N=fr.Fs if strib else None, vs_m_per_s=fr.vs if strib else None)


@dataclass(frozen=True)
class StickSlipTrial:
    """Result of :func:`simulate_stickslip` (all arrays length N, at the sample instants).

    Attributes
    ----------
    y : position, mm (``y[0] = x0_mm``); the controller's reading (ideal sensor).
    velocity_mm_per_s : velocity, mm/s.
    v : requested command (before saturation), V.
    v_applied : saturated command applied on ``[t_k, t_{k+1})``, V.
    force_N : total drive force applied on ``[t_k, t_{k+1})``, N (``gain * v_applied + disturbance``).
    saturated : whether the request was outside the limits.
    """

    y: np.ndarray
    velocity_mm_per_s: np.ndarray
    v: np.ndarray
    v_applied: np.ndarray
    force_N: np.ndarray
    saturated: np.ndarray


def _interval_exact(q: float, v: float, G: float, h: float, M: float,
                    fvp: float, fvn: float, fcp: float, fcn: float) -> tuple[float, float]:
    """Exact integration of ``M v' = G - f(v)`` over ``h`` (piecewise linear f, stick at 0)."""
    exp = math.exp
    rem = h
    for _ in range(3):
        if v > 0.0:
            s = 1.0
        elif v < 0.0:
            s = -1.0
        elif G > fcp:
            s = 1.0
        elif G < -fcn:
            s = -1.0
        else:
            return q, 0.0  # stiction for the rest of the interval
        fv = fvp if s > 0 else fvn
        a = G - s * (fcp if s > 0 else fcn)  # net constant force while sliding in direction s
        if fv > 0.0:
            tau = M / fv
            vinf = a / fv
            if v == 0.0 or s * vinf >= 0.0:
                tz = math.inf
            else:
                tz = tau * math.log((v - vinf) / (-vinf))
            dt = rem if tz >= rem else tz
            e = exp(-dt / tau)
            q = q + vinf * dt + (v - vinf) * tau * (1.0 - e)
            v = vinf + (v - vinf) * e
        else:  # no viscous friction: constant deceleration
            acc = a / M
            tz = math.inf if (v == 0.0 or s * acc >= 0.0) else -v / acc
            dt = rem if tz >= rem else tz
            q = q + v * dt + 0.5 * acc * dt * dt
            v = v + acc * dt
        if dt == rem:
            return q, v
        v = 0.0
        rem -= dt
    return q, v


def simulate_stickslip(
    body: RigidBodyFriction,
    controller: Controller,
    r_mm,
    *,
    gain_N_per_V: float,
    v_min: float,
    v_max: float,
    x0_mm: float = 0.0,
    v0_mm_per_s: float = 0.0,
    controller_state=None,
    v_add=None,
    disturbance_N=None,
    method: Literal["auto", "exact", "moreau"] = "auto",
    substeps: int = 10,
) -> StickSlipTrial:
    """Simulate one closed-loop trial of a rigid body with stick-slip friction (module docstring).

    Parameters
    ----------
    body : RigidBodyFriction
    controller : nnilc_opt.plant.Controller
        The rig's controller (on mm, output V); its ``ts`` is the sample time.
    r_mm : 1-D array, length N
        The controller's reference, mm; for a serial learned signal pass ``r + u``.
    gain_N_per_V : float
        Drive force per volt :math:`g_\\tau` (> 0).
    v_min, v_max : float
        Command limits, V (``v_min < v_max``).
    x0_mm, v0_mm_per_s : float
        Initial position (mm) and velocity (mm/s).
    controller_state : sequence of float or None
        Controller state at the first sample (default: at rest, zeros).
    v_add : 1-D array or None
        Parallel learned signal added to the requested command before saturation, V.
    disturbance_N : 1-D array or None
        Known force added to the drive force (ZOH), N.
    method : {"auto", "exact", "moreau"}
        ``"auto"`` is ``"exact"`` without Stribeck, ``"moreau"`` with it.
    substeps : int
        Sub-steps per sample for ``"moreau"``.

    Returns
    -------
    StickSlipTrial

    Raises
    ------
    ParameterError
        A bad parameter (named in the message). SignalError: a bad signal.
    """
    if not isinstance(body, RigidBodyFriction):
        raise ParameterError(f"body is {type(body).__name__}, expected a RigidBodyFriction")
    if not isinstance(controller, Controller):
        raise ParameterError(f"controller is {type(controller).__name__}, expected a nnilc_opt.plant.Controller")
    r = as_signal(r_mm, "r_mm", None)
    n = r.size
    uff = np.zeros(n) if v_add is None else as_signal(v_add, "v_add", n)
    dist = np.zeros(n) if disturbance_N is None else as_signal(disturbance_N, "disturbance_N", n)
    gtau = real("gain_N_per_V", gain_N_per_V, lo=0.0, lo_open=True)
    lo, hi = real("v_min", v_min), real("v_max", v_max)
    if not lo < hi:
        raise ParameterError(f"v_min = {lo!r} and v_max = {hi!r}: expected v_min < v_max")
    q0 = real("x0_mm", x0_mm) / MM_PER_M
    v0 = real("v0_mm_per_s", v0_mm_per_s) / MM_PER_M
    xc = controller.initial_state()
    if controller_state is not None:
        st = [real(f"controller_state[{i}]", c) for i, c in enumerate(np.asarray(controller_state, float).tolist())] \
            if np.ndim(controller_state) == 1 else None
        if st is None or len(st) != len(xc):
            raise ParameterError(f"controller_state: expected {len(xc)} numbers, got {controller_state!r}")
        xc = st
    if method not in ("auto", "exact", "moreau"):
        raise ParameterError(f"method is {method!r}, expected 'auto', 'exact' or 'moreau'")
    if method == "auto":
        method = "moreau" if body.has_stribeck else "exact"
    if method == "exact" and body.has_stribeck:
        raise ParameterError("method 'exact' cannot integrate the Stribeck term; use method='moreau'")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ParameterError(f"substeps is {substeps!r}, expected a positive integer")

    ts = float(controller.ts)
    step = controller.step
    M = body.M_kg
    fvp, fvn, fcp, fcn, off = body.Fv_pos, body.Fv_neg, body.Fc_pos, body.Fc_neg, body.offset_N
    qs = np.empty(n)
    vs = np.empty(n)
    vr = np.empty(n)
    us = np.empty(n)
    fs = np.empty(n)
    rl, ul, dl = r.tolist(), uff.tolist(), dist.tolist()
    q, v = q0, v0
    exact = method == "exact"
    nsub = int(substeps)
    h = ts / nsub
    stribeck_on = body.has_stribeck
    Fs = body.Fs_N if stribeck_on else 0.0
    vsr = body.vs_m_per_s if stribeck_on else 1.0
    dexp = body.stribeck_exponent
    exp = math.exp
    for k in range(n):
        y = MM_PER_M * q
        qs[k] = y
        vs[k] = MM_PER_M * v
        u, xc = step(xc, rl[k], y, lo, hi, ul[k])
        vr[k] = u
        u = hi if u > hi else (lo if u < lo else u)
        us[k] = u
        F = gtau * u + dl[k]
        fs[k] = F
        if exact:
            q, v = _interval_exact(q, v, F - off, ts, M, fvp, fvn, fcp, fcn)
            continue
        G = F - off
        for _ in range(nsub):
            if stribeck_on:  # the Stribeck curve of friction.stribeck, inlined on floats (hot loop)
                g = exp(-((abs(v) / vsr) ** dexp))
                cp = fcp + (Fs - fcp) * g
                cn = fcn + (Fs - fcn) * g
            else:
                cp, cn = fcp, fcn
            p = M * v + h * G
            if p > h * cp:
                vn = (p - h * cp) / (M + h * fvp)
            elif p < -h * cn:
                vn = (p + h * cn) / (M + h * fvn)
            else:
                vn = 0.0
            q = q + 0.5 * h * (v + vn)
            v = vn
    return StickSlipTrial(y=qs, velocity_mm_per_s=vs, v=vr, v_applied=us, force_N=fs, saturated=(vr > hi) | (vr < lo))
