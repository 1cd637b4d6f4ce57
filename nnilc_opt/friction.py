"""Friction models: LuGre (paper Eq. 18-19) and static Coulomb + viscous + Stribeck.

Units are SI: force in N, velocity in m/s, bristle deflection in m.

The Stribeck curve used by both models is

.. math::

    g(v) = F_c + (F_s - F_c)\\, e^{-(v / v_s)^2},

and the LuGre model (Canudas de Wit et al., IEEE TAC 40(3), 1995; paper Eq. 18-19) is

.. math::

    \\dot z = v - \\frac{\\sigma_0 |v|}{g(v)} z, \\qquad
    F = \\sigma_0 z + \\sigma_1 \\dot z + \\sigma_2 v .

The paper prints Eq. 18 as :math:`\\dot z = v - |v| z / g(v)`; that is the same law
with :math:`g` expressed as a deflection (:math:`g(v)/\\sigma_0`). We keep
:math:`g` in newtons so that at constant velocity the force equals the Stribeck
curve :math:`F_{ss}(v) = g(v)\\,\\mathrm{sign}(v) + \\sigma_2 v`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Union

import numpy as np

from .errors import ParameterError
from .validation import real

__all__ = [
    "stribeck",
    "NoFriction",
    "LuGreFriction",
    "StaticFriction",
    "FrictionModel",
    "friction_preset",
    "FRICTION_PRESETS",
    "FrictionDiagnostic",
    "diagnose",
]


def _check_pos(obj, names, allow_zero=False):
    for n in names:
        real(f"{type(obj).__name__}.{n}", getattr(obj, n), lo=0.0, lo_open=not allow_zero)


def stribeck(v, Fc: float, Fs: float, vs: float, exponent: float = 2.0) -> np.ndarray:
    """The Stribeck curve :math:`g(v) = F_c + (F_s - F_c)\\, e^{-(|v| / v_s)^\\delta}`, N.

    The one implementation of the curve: the magnitude of :class:`LuGreFriction` and
    :class:`StaticFriction` (:math:`\\delta = 2`) and of each side of
    :class:`nnilc_opt.sim.stickslip.RigidBodyFriction` (Olsson et al., "Friction models and
    friction compensation", Eur. J. Control 4, 1998, eq. (4)). The integrators evaluate the
    same expression inline on floats or symbols (:mod:`nnilc_opt.sim`).

    Parameters
    ----------
    v : array_like
        Velocity, m/s.
    Fc, Fs : float
        Coulomb and static level, N.
    vs : float
        Stribeck velocity, m/s (> 0).
    exponent : float
        Shape exponent :math:`\\delta` (> 0), 2 for the Gaussian curve.
    """
    w = np.asarray(v, dtype=float) / vs
    shape = w ** 2 if exponent == 2.0 else np.abs(w) ** exponent
    return Fc + (Fs - Fc) * np.exp(-shape)


@dataclass(frozen=True)
class NoFriction:
    """No friction at all (the linear reference loop)."""

    kind: Literal["none"] = "none"

    def steady_state_force(self, v):
        return np.zeros_like(np.asarray(v, dtype=float))


@dataclass(frozen=True)
class LuGreFriction:
    """LuGre dynamic friction (paper Eq. 18-19, Table 1 symbols).

    Parameters
    ----------
    sigma0 : float
        Bristle stiffness :math:`\\sigma_0`, N/m.
    sigma1 : float
        Bristle damping :math:`\\sigma_1`, N·s/m.
    sigma2 : float
        Viscous coefficient :math:`\\sigma_2`, N·s/m.
    Fc, Fs : float
        Coulomb and static (breakaway) force, N; ``Fs >= Fc``.
    vs : float
        Stribeck velocity, m/s.
    """

    sigma0: float = 1e5
    sigma1: float = 632.0
    sigma2: float = 0.7
    Fc: float = 40.0
    Fs: float = 60.0
    vs: float = 1e-3
    kind: Literal["lugre"] = "lugre"

    def __post_init__(self):
        _check_pos(self, ("sigma0", "Fc", "Fs", "vs"))
        _check_pos(self, ("sigma1", "sigma2"), allow_zero=True)
        if self.Fs < self.Fc:
            raise ParameterError(f"LuGreFriction.Fs: expected Fs >= Fc = {self.Fc}, got {self.Fs}")

    def g(self, v):
        """Stribeck function :math:`g(v)` in N (:func:`stribeck`)."""
        return stribeck(v, self.Fc, self.Fs, self.vs)

    def steady_state_force(self, v):
        """Force at constant velocity: :math:`g(v)\\,\\mathrm{sign}(v) + \\sigma_2 v`."""
        v = np.asarray(v, dtype=float)
        return self.g(v) * np.sign(v) + self.sigma2 * v

    def zdot(self, v, z):
        """Bristle rate, paper Eq. 18."""
        return v - self.sigma0 * np.abs(v) / self.g(v) * z

    def force(self, v, z):
        """Friction force, paper Eq. 19."""
        return self.sigma0 * z + self.sigma1 * self.zdot(v, z) + self.sigma2 * v


@dataclass(frozen=True)
class StaticFriction:
    """Static Coulomb + viscous (+ Stribeck) friction.

    .. math::

        F(v) = g(v) \\tanh(v / v_\\epsilon) + F_v v + F_0,

    where :math:`\\tanh(v/v_\\epsilon)` is a smooth sign with velocity scale
    ``v_eps`` (a documented regularization). ``Fs = Fc`` removes the Stribeck
    hump. ``offset`` is a constant force (e.g. the EMPS offset).

    The simulator (:mod:`nnilc_opt.sim.static`) takes the smooth sign at the new
    velocity of each sub-step and the Stribeck magnitude at the old one, and
    solves the resulting monotone scalar equation to 1e-12, at any step size and
    ``v_eps`` (the solver's iteration count grows like
    ``log(ts Fs / (substeps M v_eps))``); the preset converges at the default
    sub-steps. A linearly implicit (Rosenbrock) step did not: it ran away (33.97 mm RMS error instead of 2.80 mm,
    ``docs/rig-model.md``, "Static friction: the implicit step").

    Parameters
    ----------
    Fc, Fs : float
        Coulomb and static (breakaway) force, N (>= 0, ``Fs >= Fc``).
    vs : float
        Stribeck velocity, m/s (> 0).
    Fv : float
        Viscous coefficient, N·s/m (>= 0), in addition to the actuator's ``C``.
    v_eps : float
        Velocity scale of the smooth sign, m/s (> 0).
    offset : float
        Constant force :math:`F_0`, N.
    """

    Fc: float = 40.0
    Fs: float = 60.0
    vs: float = 1e-3
    Fv: float = 0.7
    v_eps: float = 1e-4
    offset: float = 0.0
    kind: Literal["static"] = "static"

    def __post_init__(self):
        _check_pos(self, ("vs", "v_eps"))
        _check_pos(self, ("Fc", "Fs", "Fv"), allow_zero=True)
        if not math.isfinite(self.offset):
            raise ParameterError(f"StaticFriction.offset: expected a finite number, got {self.offset!r}")
        if self.Fs < self.Fc:
            raise ParameterError(f"StaticFriction.Fs: expected Fs >= Fc = {self.Fc}, got {self.Fs}")

    def g(self, v):
        """Stribeck function :math:`g(v)` in N (:func:`stribeck`)."""
        return stribeck(v, self.Fc, self.Fs, self.vs)

    def steady_state_force(self, v):
        v = np.asarray(v, dtype=float)
        return self.g(v) * np.tanh(v / self.v_eps) + self.Fv * v + self.offset


FrictionModel = Union[NoFriction, LuGreFriction, StaticFriction]

#: Paper Table 1 verbatim (units as SI, the only reading the table allows).
PAPER_TABLE1 = LuGreFriction(sigma0=1067.0, sigma1=1264911.0, sigma2=0.7, Fc=40.0, Fs=60.0, vs=0.001)
#: Calibrated default: Fc, Fs, sigma2, vs of Table 1; sigma0, sigma1 in the physical range,
#: sigma1 = 2 sqrt(sigma0 M) (critically damped bristle-mass mode for M = 1 kg).
DEFAULT_LUGRE = LuGreFriction(sigma0=1e5, sigma1=632.0, sigma2=0.7, Fc=40.0, Fs=60.0, vs=0.001)

FRICTION_PRESETS: dict[str, FrictionModel] = {
    "none": NoFriction(),
    "paper-table1": PAPER_TABLE1,
    "default": DEFAULT_LUGRE,
    "static": StaticFriction(Fc=40.0, Fs=60.0, vs=1e-3, Fv=0.7, v_eps=1e-4),
}


def friction_preset(name: str) -> FrictionModel:
    """Look up a friction preset by name (``none``, ``paper-table1``, ``default``, ``static``)."""
    try:
        return FRICTION_PRESETS[name]
    except KeyError:
        raise ParameterError(
            f"friction: expected one of {sorted(FRICTION_PRESETS)}, got {name!r}"
        ) from None


@dataclass(frozen=True)
class FrictionDiagnostic:
    """Consistency of a friction model with an actuator.

    Attributes
    ----------
    breakaway_force_N : float
        Largest friction the actuator must overcome to move (``Fs``).
    actuator_capacity_N : float
        ``gain * v_max``: the largest force the amplifier can produce.
    breakaway_ratio : float
        ``breakaway_force_N / actuator_capacity_N``; >= 1 means the stage can never break away.
    presliding_time_s : float
        Bristle relaxation time :math:`\\sigma_1/\\sigma_0` (LuGre).
    presliding_displacement_mm : float
        Elastic presliding range :math:`F_s/\\sigma_0` (LuGre).
    bristle_damping_ratio : float
        :math:`\\zeta = \\sigma_1 / (2\\sqrt{\\sigma_0 M})` of the bristle-mass mode.
    low_velocity_damping_Ns_per_m : float
        Total damping at small velocity, :math:`C + \\sigma_1 + \\sigma_2`.
    warnings : tuple of str
        Human-readable findings; empty when the model is consistent.
    """

    breakaway_force_N: float
    actuator_capacity_N: float
    breakaway_ratio: float
    presliding_time_s: float
    presliding_displacement_mm: float
    bristle_damping_ratio: float
    low_velocity_damping_Ns_per_m: float
    warnings: tuple[str, ...]

    @property
    def consistent(self) -> bool:
        return not self.warnings

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["warnings"] = list(self.warnings)
        d["consistent"] = self.consistent
        return d


def diagnose(friction: FrictionModel, M: float, C: float, gain: float, v_max: float,
             velocity_scale_m_s: float = 0.06, stroke_mm: float = 20.0) -> FrictionDiagnostic:
    """Report whether a friction model is physically consistent with an actuator.

    Parameters
    ----------
    friction : FrictionModel
    M, C, gain : float
        Actuator mass (kg), viscous damping (N·s/m) and force constant ``Kt*Ka`` (N/V).
    v_max : float
        Command limit, V.
    velocity_scale_m_s : float
        Typical velocity of the task (20 mm at 0.5 Hz peaks at about 0.063 m/s).
    stroke_mm : float
        Typical motion amplitude of the task, mm.
    """
    cap = gain * v_max
    warn = []
    if isinstance(friction, NoFriction):
        return FrictionDiagnostic(0.0, cap, 0.0, 0.0, 0.0, 0.0, C, ())
    fs = friction.Fs
    ratio = fs / cap
    if ratio >= 1.0:
        warn.append(f"breakaway force Fs = {fs:g} N >= actuator capacity {cap:g} N: the stage cannot break away")
    elif ratio > 0.8:
        warn.append(f"breakaway force Fs = {fs:g} N is {100 * ratio:.0f}% of the actuator capacity {cap:g} N")
    if isinstance(friction, LuGreFriction):
        tau = friction.sigma1 / friction.sigma0
        x_pre = 1e3 * fs / friction.sigma0
        zeta = friction.sigma1 / (2.0 * math.sqrt(friction.sigma0 * M))
        damp = C + friction.sigma1 + friction.sigma2
        # force the bristle damping would produce at the task velocity, if the bristle did not slip
        f_damp = friction.sigma1 * velocity_scale_m_s
        if zeta > 10:
            warn.append(
                f"bristle damping ratio sigma1/(2 sqrt(sigma0 M)) = {zeta:.3g} >> 1: the sigma1 term dominates"
            )
        if f_damp > cap:
            warn.append(
                f"sigma1 * v = {f_damp:.3g} N at the task velocity {velocity_scale_m_s:g} m/s exceeds the"
                f" actuator capacity {cap:g} N: presliding damping alone can stall the stage"
            )
        if tau > 0.1:
            warn.append(f"presliding time scale sigma1/sigma0 = {tau:.3g} s is longer than 0.1 s")
        if x_pre > 0.25 * stroke_mm:
            warn.append(
                f"presliding displacement Fs/sigma0 = {x_pre:.3g} mm is more than a quarter of the task stroke {stroke_mm:g} mm"
            )
        return FrictionDiagnostic(fs, cap, ratio, tau, x_pre, zeta, damp, tuple(warn))
    # static model
    return FrictionDiagnostic(fs, cap, ratio, 0.0, 0.0, 0.0, C + friction.Fv, tuple(warn))
