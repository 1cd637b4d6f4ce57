"""Replay of a campaign log's loop: the EMPS cascade controller of the log on the stick-slip simulator.

A campaign log (SI: positions in m, the controller's gains as the lab gives them) describes its
controller as ``{"type": "emps_cascade_pd", "kp": ..., "kv": ..., "gtau": ...}``
(:func:`controller_from_log`): the cascaded P/PD controller of the EMPS benchmark, eq. (6),

.. math::

    u_k = \\operatorname{sat}_{[u_-, u_+]}\\big(k_p k_v (r_k - q_k) - k_v \\dot q_k + u^{ff}_k\\big),
    \\quad \\dot q_k = \\frac{q^f_k - q^f_{k-1}}{t_s}, \\quad q^f_k = \\tfrac12 (q_k + q_{k-1}),

with drive force :math:`g_\\tau u_k`. :class:`CascadeController` holds these numbers; the law
itself is :meth:`nnilc_opt.plant.Controller.emps` (one implementation, on mm), and
:func:`simulate_loop` runs it on :func:`nnilc_opt.sim.simulate_stickslip` with the log's units
(m, m/s) converted at the boundary.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from nnilc_opt.errors import ConfigError, ParameterError
from nnilc_opt.plant import Controller
from nnilc_opt.sim.stickslip import MM_PER_M, RigidBodyFriction, simulate_stickslip
from nnilc_opt.validation import real
from nnilc_opt.signals import as_signal

__all__ = [
    "CascadeController",
    "LoopSimulation",
    "simulate_loop",
    "controller_from_log",
]


@dataclass(frozen=True)
class CascadeController:
    """The gains, drive constant and limits of a log's EMPS cascade controller (SI, as logged).

    ``kp`` (1/s), ``kv`` (V/(m/s)), ``gtau`` (N/V), ``ts`` (s), limits ``[u_min, u_max]`` (V).
    The control law is :attr:`controller` (:meth:`nnilc_opt.plant.Controller.emps`).
    """

    kp: float
    kv: float
    gtau: float
    ts: float
    u_min: float = -10.0
    u_max: float = 10.0

    def __post_init__(self) -> None:
        for name in ("kp", "kv", "gtau", "ts"):
            object.__setattr__(self, name, real(name, getattr(self, name), lo=0.0, lo_open=True))
        lo = real("u_min", self.u_min)
        hi = real("u_max", self.u_max)
        if not lo < hi:
            raise ParameterError(f"u_min = {lo!r} and u_max = {hi!r}: expected u_min < u_max")
        object.__setattr__(self, "u_min", lo)
        object.__setattr__(self, "u_max", hi)

    @property
    def controller(self) -> Controller:
        """The law: :meth:`nnilc_opt.plant.Controller.emps` with these gains (acts on mm, output V)."""
        return Controller.emps(self.kp, self.kv, self.ts)

    def state_at(self, q0_m: float, v0_m_per_s: float) -> list:
        """The state of :attr:`controller` (readings at ``k-1`` and ``k-2``, mm) after a past at
        constant velocity: :math:`q_{-1} = q_0 - v_0 t_s`, :math:`q_{-2} = q_0 - 2 v_0 t_s`."""
        return [MM_PER_M * (q0_m - v0_m_per_s * self.ts), MM_PER_M * (q0_m - 2.0 * v0_m_per_s * self.ts)]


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
    """Replay one trial of a log's loop in the log's units: :func:`nnilc_opt.sim.simulate_stickslip`
    with :attr:`CascadeController.controller`, metres converted to mm and back.

    Parameters
    ----------
    body : RigidBodyFriction
    controller : CascadeController
    reference_m : 1-D array, length N
        Reference r (m); for a serial learned signal pass ``r + learned``.
    q0_m, v0_m_per_s : float
        Initial position and velocity. The controller's memory before the
        first sample assumes constant velocity (:meth:`CascadeController.state_at`).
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
    if not isinstance(controller, CascadeController):
        raise ParameterError(f"controller is {type(controller).__name__}, expected a CascadeController")
    r = as_signal(reference_m, "reference_m", None)
    q0 = real("q0_m", q0_m)
    v0 = real("v0_m_per_s", v0_m_per_s)
    uff = None if feedforward_V is None else as_signal(feedforward_V, "feedforward_V", r.size)
    dist = None if disturbance_N is None else as_signal(disturbance_N, "disturbance_N", r.size)
    s = simulate_stickslip(body, controller.controller, r * MM_PER_M, gain_N_per_V=controller.gtau,
                           v_min=controller.u_min, v_max=controller.u_max, x0_mm=q0 * MM_PER_M,
                           v0_mm_per_s=v0 * MM_PER_M, controller_state=controller.state_at(q0, v0), v_add=uff,
                           disturbance_N=dist, method=method, substeps=substeps)
    return LoopSimulation(q_m=s.y / MM_PER_M, v_m_per_s=s.velocity_mm_per_s / MM_PER_M, command_V=s.v_applied,
                          force_N=s.force_N)
