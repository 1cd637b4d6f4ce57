"""Closed-loop replay: a rigid body with friction under the EMPS cascaded controller.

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
(the static level is :math:`F_c^\\pm` without Stribeck). The controller runs at
``ts`` (benchmark eq. (6) and section 2.2), with positions in m:

.. math::

    u_k = \\operatorname{sat}_{[u_-, u_+]}\\big(k_p k_v (r_k - q_k) - k_v \\dot q_k + u^{ff}_k\\big),
    \\quad \\dot q_k = \\frac{q^f_k - q^f_{k-1}}{t_s}, \\quad q^f_k = \\tfrac12 (q_k + q_{k-1}),

and the force :math:`F = g_\\tau u_k + d_k` is held constant (ZOH) on
:math:`[t_k, t_{k+1})`. ``u^{ff}`` is a parallel learned signal (V); a serial
learned signal is added to the reference instead.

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
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from nnilc_opt.errors import ConfigError, ParameterError, SignalError

__all__ = [
    "RigidBodyFriction",
    "CascadeController",
    "LoopSimulation",
    "simulate_loop",
    "controller_from_log",
]


def _finite(name: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(f"{name} is {value!r}, expected a real number")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name} is {v!r}, expected a finite number")
    if positive and not v > 0:
        raise ParameterError(f"{name} is {v!r}, expected > 0")
    if nonneg and v < 0:
        raise ParameterError(f"{name} is {v!r}, expected >= 0")
    return v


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
        object.__setattr__(self, "M_kg", _finite("M_kg", self.M_kg, positive=True))
        for name in ("Fv_pos", "Fv_neg", "Fc_pos", "Fc_neg"):
            object.__setattr__(self, name, _finite(name, getattr(self, name), nonneg=True))
        object.__setattr__(self, "offset_N", _finite("offset_N", self.offset_N))
        if (self.Fs_N is None) != (self.vs_m_per_s is None):
            raise ParameterError(
                f"Fs_N is {self.Fs_N!r} and vs_m_per_s is {self.vs_m_per_s!r}: give both (Stribeck) or neither"
            )
        if self.Fs_N is not None:
            object.__setattr__(self, "Fs_N", _finite("Fs_N", self.Fs_N, nonneg=True))
            object.__setattr__(self, "vs_m_per_s", _finite("vs_m_per_s", self.vs_m_per_s, positive=True))
        object.__setattr__(
            self, "stribeck_exponent", _finite("stribeck_exponent", self.stribeck_exponent, positive=True)
        )

    @classmethod
    def symmetric(cls, M_kg: float, Fv: float, Fc: float, offset_N: float = 0.0) -> RigidBodyFriction:
        """Symmetric friction, the benchmark's eq. (1): ``tau = M q'' + Fv q' + Fc sign(q') + offset``."""
        return cls(M_kg=M_kg, Fv_pos=Fv, Fv_neg=Fv, Fc_pos=Fc, Fc_neg=Fc, offset_N=offset_N)

    @property
    def has_stribeck(self) -> bool:
        return self.Fs_N is not None

    def friction_force(self, v: np.ndarray) -> np.ndarray:
        """Sliding friction ``f(v)`` (0 at v = 0), N, elementwise for v in m/s."""
        v = np.asarray(v, dtype=np.float64)
        pos = v > 0
        neg = v < 0
        fc_p = np.full_like(v, self.Fc_pos)
        fc_n = np.full_like(v, self.Fc_neg)
        if self.has_stribeck:
            g = np.exp(-((np.abs(v) / self.vs_m_per_s) ** self.stribeck_exponent))
            fc_p = fc_p + (self.Fs_N - self.Fc_pos) * g
            fc_n = fc_n + (self.Fs_N - self.Fc_neg) * g
        return np.where(pos, self.Fv_pos * v + fc_p, 0.0) + np.where(neg, self.Fv_neg * v - fc_n, 0.0)


@dataclass(frozen=True)
class CascadeController:
    """The EMPS cascaded P/PD controller, eq. (6) of the benchmark description.

    ``u_k = kp*kv*(r_k - q_k) - kv*(qf_k - qf_{k-1})/ts``, ``qf_k = (q_k + q_{k-1})/2``,
    saturated to ``[u_min, u_max]``; drive force ``gtau * u``. Positions in m.
    """

    kp: float
    kv: float
    gtau: float
    ts: float
    u_min: float = -10.0
    u_max: float = 10.0

    def __post_init__(self) -> None:
        for name in ("kp", "kv", "gtau", "ts"):
            object.__setattr__(self, name, _finite(name, getattr(self, name), positive=True))
        lo = _finite("u_min", self.u_min)
        hi = _finite("u_max", self.u_max)
        if not lo < hi:
            raise ParameterError(f"u_min = {lo!r} and u_max = {hi!r}: expected u_min < u_max")
        object.__setattr__(self, "u_min", lo)
        object.__setattr__(self, "u_max", hi)


_CONTROLLER_UNITS = {"kp": "1/s", "kv": "V/(m/s)", "gtau": "N/V"}


def controller_from_log(controller: Mapping[str, Any], ts: float, limits: tuple[float, float]) -> CascadeController:
    """Build a :class:`CascadeController` from a campaign's controller description.

    The description must hold numbers ``kp`` (1/s), ``kv`` (V/(m/s)) and
    ``gtau`` (N/V); if it has a ``units`` object, those units must match.

    Raises
    ------
    ConfigError
        Naming the missing or mismatched key.
    """
    for key, unit in _CONTROLLER_UNITS.items():
        val = controller.get(key)
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ConfigError(
                f"controller.{key} is {val!r}, expected a number ({unit}); the campaign's controller "
                "description must give kp, kv and gtau of the cascaded P/PD controller"
            )
    units = controller.get("units")
    if units is not None:
        if not isinstance(units, Mapping):
            raise ConfigError(f"controller.units is {units!r}, expected a mapping")
        for key, unit in _CONTROLLER_UNITS.items():
            if key in units and units[key] != unit:
                raise ConfigError(f"controller.units.{key} is {units[key]!r}, expected {unit!r}")
    ctype = controller.get("type", "emps_cascade_pd")
    if ctype != "emps_cascade_pd":
        raise ConfigError(f"controller.type is {ctype!r}, expected 'emps_cascade_pd' (the only replayable law)")
    try:
        return CascadeController(
            kp=controller["kp"], kv=controller["kv"], gtau=controller["gtau"], ts=ts,
            u_min=limits[0], u_max=limits[1],
        )
    except ParameterError as exc:
        raise ConfigError(f"controller: {exc}") from None


@dataclass(frozen=True)
class LoopSimulation:
    """Result of :func:`simulate_loop` (all arrays length N).

    Attributes
    ----------
    q_m : position at the sample instants, m (``q_m[0] = q0``).
    v_m_per_s : velocity at the sample instants, m/s.
    command_V : saturated controller output applied on ``[t_k, t_{k+1})``, V.
    force_N : total force applied on ``[t_k, t_{k+1})``, N.
    """

    q_m: np.ndarray
    v_m_per_s: np.ndarray
    command_V: np.ndarray
    force_N: np.ndarray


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


def simulate_loop(
    body: RigidBodyFriction,
    controller: CascadeController,
    reference_m: np.ndarray,
    q0_m: float,
    v0_m_per_s: float = 0.0,
    *,
    feedforward_V: np.ndarray | None = None,
    disturbance_N: np.ndarray | None = None,
    method: Literal["auto", "exact", "moreau"] = "auto",
    substeps: int = 10,
) -> LoopSimulation:
    """Simulate the closed loop of one trial (see the module docstring for the equations).

    Parameters
    ----------
    body : RigidBodyFriction
    controller : CascadeController
    reference_m : 1-D array, length N
        Reference r (m); for a serial learned signal pass ``r + learned``.
    q0_m, v0_m_per_s : float
        Initial position and velocity. The controller's memory before the
        first sample assumes constant velocity: ``q_{-1} = q0 - v0 ts``,
        ``q_{-2} = q0 - 2 v0 ts``.
    feedforward_V : 1-D array or None
        Parallel learned signal added to the controller output before saturation.
    disturbance_N : 1-D array or None
        Known force added to the drive force (ZOH).
    method : {"auto", "exact", "moreau"}
        ``"auto"`` is ``"exact"`` without Stribeck, ``"moreau"`` with it.
    substeps : int
        Sub-steps per sample for ``"moreau"``.

    Returns
    -------
    LoopSimulation
    """
    r = _signal("reference_m", reference_m, None)
    n = r.size
    uff = np.zeros(n) if feedforward_V is None else _signal("feedforward_V", feedforward_V, n)
    dist = np.zeros(n) if disturbance_N is None else _signal("disturbance_N", disturbance_N, n)
    q0 = _finite("q0_m", q0_m)
    v0 = _finite("v0_m_per_s", v0_m_per_s)
    if method not in ("auto", "exact", "moreau"):
        raise ParameterError(f"method is {method!r}, expected 'auto', 'exact' or 'moreau'")
    if method == "auto":
        method = "moreau" if body.has_stribeck else "exact"
    if method == "exact" and body.has_stribeck:
        raise ParameterError("method 'exact' cannot integrate the Stribeck term; use method='moreau'")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ParameterError(f"substeps is {substeps!r}, expected a positive integer")

    ts = controller.ts
    kpkv = controller.kp * controller.kv
    kv_ts = controller.kv / ts
    gtau = controller.gtau
    lo, hi = controller.u_min, controller.u_max
    M = body.M_kg
    fvp, fvn, fcp, fcn, off = body.Fv_pos, body.Fv_neg, body.Fc_pos, body.Fc_neg, body.offset_N

    qs = np.empty(n)
    vs = np.empty(n)
    us = np.empty(n)
    fs = np.empty(n)
    rl = r.tolist()
    ul = uff.tolist()
    dl = dist.tolist()
    q, v = q0, v0
    q1, q2 = q0 - v0 * ts, q0 - 2.0 * v0 * ts
    if method == "exact":
        for k in range(n):
            qs[k] = q
            vs[k] = v
            # dq = (qf_k - qf_{k-1})/ts = (q_k - q_{k-2}) / (2 ts)
            u = kpkv * (rl[k] - q) - kv_ts * 0.5 * (q - q2) + ul[k]
            u = hi if u > hi else (lo if u < lo else u)
            us[k] = u
            F = gtau * u + dl[k]
            fs[k] = F
            q2, q1 = q1, q
            q, v = _interval_exact(q, v, F - off, ts, M, fvp, fvn, fcp, fcn)
    else:
        h = ts / int(substeps)
        stribeck = body.has_stribeck
        Fs = body.Fs_N if stribeck else 0.0
        vsr = body.vs_m_per_s if stribeck else 1.0
        dexp = body.stribeck_exponent
        exp = math.exp
        for k in range(n):
            qs[k] = q
            vs[k] = v
            u = kpkv * (rl[k] - q) - kv_ts * 0.5 * (q - q2) + ul[k]
            u = hi if u > hi else (lo if u < lo else u)
            us[k] = u
            F = gtau * u + dl[k]
            fs[k] = F
            q2, q1 = q1, q
            G = F - off
            for _ in range(int(substeps)):
                if stribeck:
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
    return LoopSimulation(q_m=qs, v_m_per_s=vs, command_V=us, force_N=fs)


def _signal(name: str, x: Any, n: int | None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise SignalError(f"{name} has shape {a.shape}, expected a non-empty 1-D array")
    if n is not None and a.size != n:
        raise SignalError(f"{name} has {a.size} samples, expected {n} like reference_m")
    if not np.all(np.isfinite(a)):
        raise SignalError(f"{name} contains NaN or inf, expected finite values")
    return a
