"""Simulators of the rig: the compiled closed-loop kernel and the exact stick-slip simulator.

* :mod:`~nnilc_opt.sim.trial` — the trial API (:func:`simulate_trial`, :func:`simulate_batch`,
  :class:`SimOptions`): one nonlinear closed-loop trial of a :class:`~nnilc_opt.plant.Rig`
  (LuGre, static or no friction; saturation, anti-windup, sensor noise and quantization,
  delay, series filter), run by
* :mod:`~nnilc_opt.sim.kernel` — the CasADi step function generated as C with the rig's numbers as
  runtime parameters, compiled once per plant structure (not per plant) and kept in a verified disk cache (SHA-256 sidecar, build lock); CasADi's virtual machine
  without a compiler;
* :mod:`~nnilc_opt.sim.step` — the symbolic step (ROS2 for LuGre), :mod:`~nnilc_opt.sim.static` —
  the implicit static-friction step, :mod:`~nnilc_opt.sim.structure` — the rig as structure and
  numbers;
* :mod:`~nnilc_opt.sim.reference` — the same model in a per-step Python loop (oracle, bench
  baseline);
* :mod:`~nnilc_opt.sim.stickslip` — the exact (event-resolving) stick-slip simulator of a rigid
  body with set-valued Coulomb friction under a rig controller (the EMPS replay model).

Every simulator reads positions in mm and commands in V at its interface (SI inside the
mechanics) and steps the controller of :class:`nnilc_opt.plant.Controller`.
"""

from .kernel import KernelCacheWarning, kernel_cache_dir
from .reference import python_reference_trial
from .stickslip import RigidBodyFriction, StickSlipTrial, simulate_stickslip
from .structure import DEFAULT_SUBSTEPS, SUPPORTED_FRICTION
from .trial import SimOptions, simulate_batch, simulate_trial

__all__ = ["simulate_trial", "simulate_batch", "SimOptions", "python_reference_trial", "DEFAULT_SUBSTEPS",
           "SUPPORTED_FRICTION", "KernelCacheWarning", "kernel_cache_dir", "RigidBodyFriction", "StickSlipTrial",
           "simulate_stickslip"]
