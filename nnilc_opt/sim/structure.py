"""The rig as the kernel sees it: its structure (what the generated code depends on) and its numbers.

A :class:`~nnilc_opt.plant.Rig` is split into a hashable :class:`Structure` (friction kind,
controller order, architecture, quantization, sub-steps, solver steps, delay, series-filter
order), which selects and caches the generated step function, and a flat runtime parameter
vector (:func:`params`, layout :data:`PHYS`, :data:`FRIC`, then the controller and the series
filter), whose values are substituted into it. The frictionless mechanics are advanced by the
exact zero-order hold of :func:`nnilc_opt.systems.zoh` (:func:`zoh_mechanics`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..friction import LuGreFriction, StaticFriction
from ..plant import Rig
from ..systems import zoh
from .static import static_solver_steps

__all__ = ["DEFAULT_SUBSTEPS", "SUPPORTED_FRICTION", "Structure", "PHYS", "FRIC", "check_substeps", "check_bool",
           "friction_kind", "structure", "params", "zoh_mechanics", "nstates_mech", "initial_state"]

#: Sub-steps per 1 ms sample that meet the accuracy criterion of docs/rig-model.md.
DEFAULT_SUBSTEPS = 8

#: Friction kinds the simulator integrates (every route: compiled, CasADi VM, Python reference).
SUPPORTED_FRICTION = ("lugre", "none", "static")


def check_substeps(substeps) -> int:
    """``substeps`` as an int in [1, 1000], else :class:`~nnilc_opt.errors.ParameterError`."""
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or not 1 <= substeps <= 1000:
        raise ParameterError(f"substeps: expected an integer in [1, 1000], got {substeps!r}")
    return int(substeps)


def check_bool(name: str, value) -> bool:
    """``value`` as a bool (``True``/``False`` only), else :class:`~nnilc_opt.errors.ParameterError`."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name}: expected True or False, got {value!r}")
    return bool(value)


@dataclass(frozen=True)
class Structure:
    """What the compiled kernel's code depends on (numbers are runtime parameters).

    ``n_plant``: the order of a tf/ss plant (:attr:`nnilc_opt.plant.Rig.linear`, friction ``"none"``),
    advanced exactly by its ZOH :math:`x^+ = A_p x + B_p v_{eff}`, position :math:`C_p x` in mm;
    0 for the rigid-body mechanics.
    """

    friction: str
    nc: int
    integrator: int | None
    architecture: str
    quantize: bool
    substeps: int
    solver_steps: int = 0
    delay: int = 0
    n_series: int = 0
    n_plant: int = 0


def friction_kind(rig: Rig) -> str:
    """The rig's friction kind, one of :data:`SUPPORTED_FRICTION`."""
    kind = getattr(rig.friction, "kind", None)
    if kind not in SUPPORTED_FRICTION:
        raise ParameterError(f"rig.friction: expected a friction model of kind {list(SUPPORTED_FRICTION)}, "
                             f"got {type(rig.friction).__name__} (kind {kind!r})")
    return kind


def structure(rig: Rig, substeps: int, quantize: bool) -> Structure:
    """The :class:`Structure` of ``rig`` integrated with ``substeps`` sub-steps (quantizing if asked
    and the sensor has bits)."""
    kind = friction_kind(rig)
    nc = np.atleast_2d(np.asarray(rig.controller.Ac)).shape[0]
    steps = static_solver_steps(rig, int(substeps)) if kind == "static" else 0
    ser = rig.series_ss()
    return Structure(kind, nc, rig.controller.integrator, rig.architecture,
                     bool(quantize and rig.sensor.bits), int(substeps), steps,
                     int(rig.delay_samples), 0 if ser is None else int(ser.nx),
                     0 if rig.linear is None else int(rig.linear.nx))


#: Physical parameters of the kernel, in the order of :func:`params`.
PHYS = ("iM", "C", "Ks", "gain", "vmin", "vmax", "noise", "lsb", "ilsb", "stroke", "h")
#: Friction parameters of each kind (for ``none``: the exact ZOH of the mechanics).
FRIC = {"lugre": ("sigma0", "sigma1", "sigma2", "Fc", "dF", "ivs"),
        "static": ("Fc", "dF", "ivs", "Fv", "veps", "offset"),
        "none": ("E00", "E01", "E10", "E11", "G0", "G1")}


def params(rig: Rig, substeps: int) -> np.ndarray:
    """Runtime parameter vector of the kernel for ``rig`` (layout: PHYS, friction, controller, series, then
    a tf/ss plant's ``Ap`` (row-major), ``Bp``, ``Cp``; the mechanics' entries of PHYS and FRIC are unused then)."""
    a, fr, sen, ctrl = rig.actuator, rig.friction, rig.sensor, rig.controller
    lsb = sen.lsb_mm
    p = [1.0 / a.M, a.C, a.Ks, a.gain, rig.v_min, rig.v_max, sen.noise_std_mm, lsb,
         1.0 / lsb if lsb > 0 else 0.0, sen.stroke_mm, rig.ts / substeps]
    if isinstance(fr, LuGreFriction):
        p += [fr.sigma0, fr.sigma1, fr.sigma2, fr.Fc, fr.Fs - fr.Fc, 1.0 / fr.vs]
    elif isinstance(fr, StaticFriction):
        p += [fr.Fc, fr.Fs - fr.Fc, 1.0 / fr.vs, fr.Fv, fr.v_eps, fr.offset]
    elif rig.linear is not None:
        p += [0.0] * len(FRIC["none"])
    else:
        p += list(zoh_mechanics(rig))
    p += list(np.atleast_2d(np.asarray(ctrl.Ac, float)).reshape(-1))
    p += list(np.asarray(ctrl.Br, float).reshape(-1)) + list(np.asarray(ctrl.By, float).reshape(-1))
    p += list(np.asarray(ctrl.Cc, float).reshape(-1)) + [ctrl.Dr, ctrl.Dy]
    ser = rig.series_ss()
    if ser is not None:  # the series filter between amplifier and actuator: As (row-major), Bs, Cs, Ds
        p += list(ser.A.reshape(-1)) + list(ser.B.reshape(-1)) + list(ser.C.reshape(-1)) + [float(ser.D[0, 0])]
    if rig.linear is not None:  # the tf/ss plant's exact ZOH at ts: Ap (row-major), Bp, Cp
        lp = rig.linear.discrete(rig.ts)
        p += list(lp.A.reshape(-1)) + list(lp.B.reshape(-1)) + list(lp.C.reshape(-1))
    return np.asarray(p, dtype=float)


def zoh_mechanics(rig: Rig) -> tuple:
    """``(E00, E01, E10, E11, G0, G1)``: exact ZOH of the frictionless mechanics over ``ts``,
    :math:`[x, v]^+ = E [x, v] + G F_a`, with
    :math:`A = \\begin{bmatrix} 0 & 1 \\\\ -K_s/M & -C/M \\end{bmatrix}`,
    :math:`B = [0, 1/M]^T` (SI, force input), by :func:`nnilc_opt.systems.zoh`."""
    a = rig.actuator
    E, G = zoh([[0.0, 1.0], [-a.Ks / a.M, -a.C / a.M]], [[0.0], [1.0 / a.M]], rig.ts)
    return (E[0, 0], E[0, 1], E[1, 0], E[1, 1], G[0, 0], G[1, 0])


def nstates_mech(rig: Rig) -> int:
    """States of the mechanics: (x, v, z) with LuGre, (x, v) otherwise, the order of a tf/ss plant."""
    if rig.linear is not None:
        return int(rig.linear.nx)
    return 3 if isinstance(rig.friction, LuGreFriction) else 2


def initial_state(rig: Rig) -> np.ndarray:
    """The kernel's state at rest: mechanics, controller, delay line, series filter."""
    nm = nstates_mech(rig)
    nc = np.atleast_2d(np.asarray(rig.controller.Ac)).shape[0]
    ser = rig.series_ss()
    return np.zeros(nm + nc + int(rig.delay_samples) + (0 if ser is None else ser.nx))
