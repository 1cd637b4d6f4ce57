"""The trial API: :func:`simulate_trial`, :func:`simulate_batch`, :class:`SimOptions`, the sensor noise.

One call runs one (or ``B``) nonlinear closed-loop trials of a :class:`~nnilc_opt.plant.Rig`
through the compiled kernel of :mod:`nnilc_opt.sim.kernel` (or CasADi's virtual machine)
and returns :class:`~nnilc_opt.signals.Trial` records: the reading ``y`` and true position
``y_true`` (mm), the requested command ``v`` and the applied (saturated) command
``v_applied`` (V), and the saturation flags.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError, SignalError
from ..plant import Rig
from ..signals import Trial, as_signal
from .kernel import run
from .structure import DEFAULT_SUBSTEPS, check_bool, check_substeps, initial_state

__all__ = ["SimOptions", "simulate_trial", "simulate_batch", "sensor_noise"]


@dataclass(frozen=True)
class SimOptions:
    """Integration options (every option is honoured by the compiled kernel, CasADi's virtual
    machine and :func:`~nnilc_opt.sim.reference.python_reference_trial` alike).

    Parameters
    ----------
    substeps : int
        Integration sub-steps per sample interval, in [1, 1000] (ROS2 steps for LuGre,
        implicit Moreau-type steps for static friction; unused without friction, which is exact).
    quantize : bool
        Apply the sensor's quantization (the noise level is set by ``seed``/``noise``).
    compiled : bool
        Use the C-compiled kernel (cached in :func:`~nnilc_opt.sim.kernel.kernel_cache_dir`); ``False``
        evaluates the same function in CasADi's virtual machine.
    """

    substeps: int = DEFAULT_SUBSTEPS
    quantize: bool = True
    compiled: bool = True

    def __post_init__(self):
        check_substeps(self.substeps)
        check_bool("quantize", self.quantize)
        check_bool("compiled", self.compiled)

def sensor_noise(rig: Rig, N: int, seed, noise) -> np.ndarray:
    """Unit-variance sensor noise of a trial of ``N`` samples: ``noise`` when given, zeros for a
    noiseless sensor, else ``numpy.random.default_rng(seed).standard_normal(N)`` (an explicit seed
    is required)."""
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
    nz = sensor_noise(rig, N, seed, noise)
    t0 = time.perf_counter()
    W = np.empty((1, N, 3))
    W[0, :, 0], W[0, :, 1], W[0, :, 2] = r, u, nz
    O = run(rig, options, initial_state(rig)[None, :], W)[0].T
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
    NZ = np.vstack([sensor_noise(rig, N, s, None) for s in seeds])
    W = np.stack([R, U, NZ], axis=-1)
    S0 = np.tile(initial_state(rig)[None, :], (B, 1))
    O = np.moveaxis(run(rig, options, S0, W), -1, 0)
    return [Trial(r=R[b], y=O[0, b].copy(), y_true=O[1, b].copy(), u=U[b], v=O[2, b].copy(),
                  v_applied=O[3, b].copy(), saturated=O[4, b] > 0.5,
                  meta={"rig": rig.name, "architecture": rig.architecture, "seed": seeds[b],
                        "substeps": options.substeps}) for b in range(B)]
