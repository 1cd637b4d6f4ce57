"""The rig's estimator models: the actuator (paper Table 2) and the actuator with a force-disturbance state.

Both are exact zero-order-hold discretizations by :func:`nnilc_opt.systems.zoh`, the one ZOH of
the package, of the continuous models in their docstrings.
"""

from __future__ import annotations


import numpy as np

from ..errors import ParameterError
from ..systems import zoh
from .checks import MM_PER_M, check_real

__all__ = ["actuator_two_state_model", "actuator_disturbance_model"]


def actuator_two_state_model(
    M: float, C: float, Ks: float, gain: float, ts: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Zero-order-hold discretization of the actuator, state in (mm, mm/s).

    Continuous model (paper Eq. 15 with :math:`K_t K_a` = ``gain``), SI units:

    .. math::

        M \ddot x + C \dot x + K_s x = \text{gain}\; u .

    With :math:`\xi = 1000\,(x, \dot x)` in (mm, mm/s),

    .. math::

        \dot \xi = A \xi + B_c u, \quad
        A = \begin{pmatrix} 0 & 1 \\ -K_s/M & -C/M \end{pmatrix}, \quad
        B_c = \begin{pmatrix} 0 \\ 1000\,\text{gain}/M \end{pmatrix}, \quad
        y = (1\ \ 0)\, \xi ,

    and the exact ZOH discretization (:func:`nnilc_opt.systems.zoh`) is read off the matrix exponential

    .. math::

        \exp\!\left(\begin{pmatrix} A & B_c \\ 0 & 0 \end{pmatrix} t_s\right)
        = \begin{pmatrix} F & B \\ 0 & 1 \end{pmatrix}.

    Parameters
    ----------
    M : float
        Moving mass in kg, ``> 0``.
    C : float
        Viscous damping in N s/m, ``>= 0``.
    Ks : float
        Spring stiffness in N/m, ``>= 0``.
    gain : float
        Force per command voltage :math:`K_t K_a` in N/V, ``> 0``.
    ts : float
        Sampling time in s, ``> 0``.

    Returns
    -------
    F : ndarray, shape (2, 2)
    B : ndarray, shape (2, 1)
        Input matrix, mm per V (position row) and mm/s per V (velocity row).
    H : ndarray, shape (1, 2)
        ``[[1, 0]]``: the measured output is the position in mm.

    Raises
    ------
    ParameterError
        If a parameter is out of range; the message names it.
    """
    M = check_real(M, "M")
    C = check_real(C, "C")
    Ks = check_real(Ks, "Ks")
    gain = check_real(gain, "gain")
    ts = check_real(ts, "ts")
    if M <= 0.0:
        raise ParameterError(f"M (mass, kg) must be > 0, got {M!r}")
    if C < 0.0:
        raise ParameterError(f"C (damping, N s/m) must be >= 0, got {C!r}")
    if Ks < 0.0:
        raise ParameterError(f"Ks (stiffness, N/m) must be >= 0, got {Ks!r}")
    if gain <= 0.0:
        raise ParameterError(f"gain (force per volt, N/V) must be > 0, got {gain!r}")
    if ts <= 0.0:
        raise ParameterError(f"ts (sampling time, s) must be > 0, got {ts!r}")
    A = np.array([[0.0, 1.0], [-Ks / M, -C / M]])
    Bc = np.array([[0.0], [MM_PER_M * gain / M]])
    F, B = zoh(A, Bc, ts)
    F, B = F.copy(), B.copy()
    H = np.array([[1.0, 0.0]])
    return F, B, H


def actuator_disturbance_model(
    M: float, C: float, Ks: float, gain: float, ts: float, tau_s: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Zero-order-hold discretization of the actuator with a force disturbance state.

    Continuous model, SI units, :math:`d` the force (N) that opposes the
    motion (friction: the simulator's :math:`F` in
    :math:`M\ddot x = K_t K_a v - C\dot x - K_s x - F`) and :math:`f` a known
    force of the same sign convention:

    .. math::

        M \ddot x + C \dot x + K_s x = \text{gain}\; v - d - f, \qquad
        \dot d = -d/\tau \ \ (\text{Gauss-Markov}) \quad\text{or}\quad \dot d = 0
        \ \ (\text{random walk, } \tau = \infty).

    With :math:`\xi = (1000 x, 1000 \dot x, d)` in (mm, mm/s, N) and the input
    :math:`(v, f)` in (V, N),

    .. math::

        \dot \xi = \begin{pmatrix} 0 & 1 & 0 \\ -K_s/M & -C/M & -1000/M \\ 0 & 0 & -1/\tau \end{pmatrix} \xi
        + \begin{pmatrix} 0 & 0 \\ 1000\,\text{gain}/M & -1000/M \\ 0 & 0 \end{pmatrix}
        \begin{pmatrix} v \\ f \end{pmatrix},

    discretized exactly by :func:`nnilc_opt.systems.zoh` (the matrix exponential of the augmented
    system, as :func:`actuator_two_state_model`). The process noise of the discrete model
    (the random-walk increment, or the Gauss-Markov driving noise) is set per
    sample in :class:`KalmanSettings`; the Gauss-Markov state with stationary
    standard deviation :math:`\sigma_d` has per-sample variance
    :math:`\sigma_d^2 (1 - e^{-2 t_s/\tau})`.

    Parameters
    ----------
    M, C, Ks, gain, ts : float
        As in :func:`actuator_two_state_model` (kg, N s/m, N/m, N/V, s).
    tau_s : float or None
        Correlation time of the Gauss-Markov disturbance in s (``> 0``);
        None for a random walk.

    Returns
    -------
    F : ndarray, shape (3, 3)
    B : ndarray, shape (3, 2)
        Columns: the command (V) and the known force (N).
    H : ndarray, shape (1, 3)
        ``[[1, 0, 0]]``.

    Raises
    ------
    ParameterError
        If a parameter is out of range; the message names it.

    References
    ----------
    Friedland (1969) [6]_ for the augmented bias/disturbance state.
    """
    F2, _, _ = actuator_two_state_model(M, C, Ks, gain, ts)  # validates M, C, Ks, gain, ts
    a = -0.0
    if tau_s is not None:
        tau = check_real(tau_s, "tau_s")
        if tau <= 0.0:
            raise ParameterError(f"tau_s (disturbance correlation time, s) must be > 0 or None, got {tau_s!r}")
        a = -1.0 / tau
    M, C, Ks, gain, ts = (float(v) for v in (M, C, Ks, gain, ts))
    A = np.array([[0.0, 1.0, 0.0], [-Ks / M, -C / M, -MM_PER_M / M], [0.0, 0.0, a]])
    Bc = np.array([[0.0, 0.0], [MM_PER_M * gain / M, -MM_PER_M / M], [0.0, 0.0]])
    F, B = zoh(A, Bc, ts)
    F, B = F.copy(), B.copy()
    H = np.array([[1.0, 0.0, 0.0]])
    return F, B, H
