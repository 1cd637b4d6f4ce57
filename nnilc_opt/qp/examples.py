r"""Named test problems of the QP, for the tests and the benchmarks (a library of examples, no solver).

Three families:

- :func:`realistic_structure` / :func:`realistic_data`: the voice-coil loop of
  :func:`nnilc_opt.plant.rig_preset` (``"voice-coil"``: actuator ``80 / (s^2 + 60 s + 200)``
  V -> m, output in mm, discretized at ``ts = 1 ms`` by :meth:`nnilc_opt.plant.Rig.plant`, i.e. the
  package's one ZOH :func:`nnilc_opt.systems.zoh`; PI of paper Eq. 17;
  serial architecture, the learned signal ``w`` added to the reference).  Cost output ``y``
  (mm), constraint row the actuator command ``v`` (V) with ``|v_base + v| <= v_max`` around a
  base command ``v_base = 1.3 sin(2 pi t / T)``.
- :func:`random_structure` / :func:`random_data`: seeded random stable systems.
- :func:`slew_limited_problems`: slew-limited constrained-NOILC QPs on the trials of a
  campaign on the nonlinear simulator.

Every matrix comes from the rig model (:meth:`nnilc_opt.plant.Rig.closed_loop`), so no number
of the rig is typed twice; every random draw takes an explicit seed.
"""

from __future__ import annotations

import numpy as np

from ..plant import Rig
from .problem import QPData, QPStructure

__all__ = [
    "V_BASE_AMPLITUDE",
    "loop_maps",
    "realistic_structure",
    "realistic_data",
    "random_structure",
    "random_data",
    "slew_limited_structure",
    "slew_limited_data",
    "slew_limited_problems",
]

#: Amplitude of the base command ``v_base`` of the realistic problem (V): it leaves
#: ``v_max - 1.3 = 0.2`` V of head-room at its peaks on the ±1.5 V rig.
V_BASE_AMPLITUDE = 1.3


def _voice_coil() -> Rig:
    from ..plant import rig_preset

    return rig_preset("voice-coil")


def loop_maps(rig: Rig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    r"""``(A, B_u, C_y, C_v, D_y, D_v)`` of the rig's linear closed loop from the learned signal.

    .. math::

        x_{k+1} = A x_k + B_u u_k,\quad y_k = C_y x_k + D_y u_k,\quad v_k = C_v x_k + D_v u_k,

    the ``u`` column of :meth:`nnilc_opt.plant.Rig.closed_loop` (inputs ``[r, u]``, outputs
    ``[y, v]``; the reference's contribution is a per-trial offset that lives in the QP data).
    """
    ss = rig.closed_loop()
    return ss.A, ss.B[:, 1], ss.C[0], ss.C[1], float(ss.D[0, 1]), float(ss.D[1, 1])


def realistic_structure(N: int) -> QPStructure:
    r"""Closed loop ``w -> (y, v)`` of the voice-coil rig, ``n = 3``, ``p = 1``, ``c = 1``.

    State ``x = (x_p, x_c)``: position (m) and velocity (m/s) of the actuator and the PI's
    integrator state (V); ``x_0 = 0``.  Built from ``rig_preset("voice-coil").closed_loop()``.

    >>> st = realistic_structure(100)
    >>> (st.n, st.p, st.c, st.N)
    (3, 1, 1, 100)
    """
    A, B, Cy, Cv, Dy, Dv = loop_maps(_voice_coil())
    return QPStructure(A, B, Cy[None, :], np.array([Dy]), Cv[None, :], np.array([Dv]), N)


def realistic_data(N: int, *, Ww: float = 1e-6, amplitude: float = 17.0, period_s: float = 1.0,
                   perturb: float = 0.0, seed: int = 0) -> QPData:
    """Data of the realistic problem: a reference demanding more than the actuator allows.

    ``zref`` (mm) is a multi-sine (3, 7 and 13 periods per ``period_s``) of amplitude
    ``amplitude`` whose tracking needs more command than the ``v_max - |v_base|`` head-room:
    with the defaults 32-38 % of the samples are active at the optimum
    (36 % at N = 1000 and 6000, Ww = 1e-6; 35 % at Ww = 1e-3).
    ``Ww`` is the (constant) input weight of :class:`QPData`, ``Wz = 1``, ``cw = 0``.
    ``perturb`` scales ``zref`` by ``1 + perturb * xi`` with a seeded smooth random
    ``xi`` in ``[-1, 1]``, to imitate the next trial.
    """
    rig = _voice_coil()
    t = np.arange(N) * rig.ts
    f = 1.0 / period_s
    zref = amplitude * (np.sin(2 * np.pi * 3 * f * t) + 0.6 * np.sin(2 * np.pi * 7 * f * t + 0.4)
                        + 0.3 * np.sin(2 * np.pi * 13 * f * t + 1.1))
    if perturb:
        rng = np.random.default_rng(seed)
        phases = rng.uniform(0, 2 * np.pi, 3)
        xi = np.mean([np.sin(2 * np.pi * (j + 1) * f * t + ph) for j, ph in enumerate(phases)], axis=0)
        zref = zref * (1.0 + perturb * xi)
    v_base = V_BASE_AMPLITUDE * np.sin(2 * np.pi * f * t)
    lo = (rig.v_min - v_base)[:, None]
    hi = (rig.v_max - v_base)[:, None]
    return QPData(zref=zref[:, None], Wz=np.ones((N, 1)), Ww=np.full(N, Ww), cw=np.zeros(N), lo=lo, hi=hi)


def random_structure(seed: int, N: int, n: int = 4, p: int = 1, c: int = 2, *, rho: float = 0.95) -> QPStructure:
    """A seeded random stable system: ``A`` with spectral radius ``rho``."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= rho / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal(n)
    Cz = rng.standard_normal((p, n))
    Dz = 0.1 * rng.standard_normal(p)
    Cc = rng.standard_normal((c, n))
    Dc = rng.standard_normal(c)
    x0 = 0.1 * rng.standard_normal(n)
    return QPStructure(A, B, Cz, Dz, Cc, Dc, N, x0)


def random_data(structure: QPStructure, seed: int, *, Ww: float = 1e-2, bound: float = 0.5) -> QPData:
    """Seeded random data whose unconstrained optimum violates the bounds ``|g| <= bound`` in places.

    The input weights are ``Ww`` times a seeded factor in ``[0.5, 2]`` per sample.
    """
    rng = np.random.default_rng(seed)
    N, p, c = structure.N, structure.p, structure.c
    t = np.linspace(0, 1, N)
    zref = np.stack([np.sin(2 * np.pi * rng.uniform(1, 4) * t + rng.uniform(0, 6)) for _ in range(p)], axis=1)
    Wz = rng.uniform(0.5, 1.5, (N, p))
    Wws = Ww * rng.uniform(0.5, 2.0, N)
    cw = 0.01 * rng.standard_normal(N)
    lo = -bound * rng.uniform(0.8, 1.2, (N, c))
    hi = bound * rng.uniform(0.8, 1.2, (N, c))
    return QPData(zref=zref, Wz=Wz, Ww=Wws, cw=cw, lo=lo, hi=hi)


def slew_limited_structure(rig: Rig, N: int) -> QPStructure:
    r"""A slew-limited constrained-NOILC QP structure: the rig's closed loop ``w -> (y, v)`` with the
    state augmented by :math:`s_k = \Delta v_{k-1}`, rows ``[v_k, v_k - s_k]`` (command change and its
    slew), anchored at :math:`\hat v_{-1} = 0` (``x_0 = 0``).

    These are the command and slew rows that ``ConstrainedNormOptimalILC.prepare`` builds when
    ``slew_V_per_sample`` is set; the law adds a trust-region row on ``G w`` (and rows on the learned
    signal when ``u_min``/``u_max`` are set), which this fixed test problem leaves out."""
    A, Bu, Cy, Cv, Dy, Dv = loop_maps(rig)
    n = A.shape[0]
    A = np.block([[A, np.zeros((n, 1))], [Cv[None, :], np.zeros((1, 1))]])
    Bu, Cy, Cv = np.r_[Bu, Dv], np.r_[Cy, 0.0], np.r_[Cv, 0.0]
    Cc = np.vstack([Cv, Cv - np.r_[np.zeros(n), 1.0]])
    return QPStructure(A=A, B=Bu, Cz=Cy[None, :], Dz=np.array([Dy]), Cc=Cc, Dc=np.array([Dv, Dv]), N=N)


def slew_limited_data(e: np.ndarray, v: np.ndarray, *, v_limit: float, slew_V_per_sample: float = 0.01,
                      margin_V: float = 0.05, we: float = 1.0, wdu: float = 1e-4) -> QPData:
    r"""Data of the slew-limited constrained-NOILC QP on a measured trial ``(e, v)``:
    :math:`\min \|e - G w\|^2_{w_e} + \|w\|^2_{w_{\Delta u}}` s.t.
    :math:`|v + T_{vu} w| \le v_{lim} - m` and :math:`|\Delta(v + T_{vu} w)_k| \le s` (with
    :math:`v_{-1} = 0`): the command limits tightened by a fixed margin ``margin_V`` and the slew
    limit, around the measured command (the law adapts its margins from trial to trial; this
    test problem keeps them fixed)."""
    v = np.asarray(v, dtype=float)
    N = v.size
    dv = np.diff(v, prepend=0.0)
    lo = np.column_stack([np.full(N, -v_limit + margin_V) - v, -slew_V_per_sample - dv])
    hi = np.column_stack([np.full(N, v_limit - margin_V) - v, slew_V_per_sample - dv])
    return QPData(zref=np.asarray(e, float), Wz=2.0 * we, Ww=2.0 * wdu, cw=0.0, lo=lo, hi=hi)


def slew_limited_problems(N: int, v_limit: float, trials: int = 3, *, seed: int = 0,
                          amplitude_mm: float = 20.0, frequency_hz: float = 0.5) -> tuple[QPStructure, list[QPData]]:
    """Slew-limited QPs (``0.01 V/sample``) on the trials of a campaign on the nonlinear simulator.

    The trials come from unconstrained Riccati NOILC (``we = 1``, ``wdu = 1e-4``) on
    ``rig_preset("voice-coil", friction="default")`` with ``SimulatedPlant`` (LuGre friction,
    sensor noise; ``seed`` seeds the campaign), a ``amplitude_mm`` sine reference; each
    measured trial ``(e, v)`` gives one QP (:func:`slew_limited_data`).  About 70-80 % of the
    slew rows are active at the optimum (N = 1000, ±1.5 V).
    """
    from ..laws import NormOptimalILC
    from ..loop import Schedule, SimulatedPlant, run_campaign
    from ..plant import rig_preset
    from ..signals import Reference

    rig = rig_preset("voice-coil", friction="default")
    ref = Reference(frequency_hz=frequency_hz, amplitude_mm=amplitude_mm, duration_s=N * rig.ts)
    c = run_campaign(NormOptimalILC(we=1.0, wdu=1e-4), rig, SimulatedPlant(rig), Schedule.single(ref, trials), seed=seed)
    st = slew_limited_structure(rig, N)
    return st, [slew_limited_data(r.trial.e, r.trial.v, v_limit=v_limit) for r in c.records]
