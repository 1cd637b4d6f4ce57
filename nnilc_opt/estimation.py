r"""Linear Kalman filter and Rauch-Tung-Striebel smoother (n states), and the rig's estimator models.

The paper (Sec. II-C, Fig. 3) feeds the ILC update with a Kalman estimate of
the position instead of the raw potentiometer reading, so that a wider
Q-filter can be used without learning the measurement noise. Its design
values are those of Table 2 (two states). This module holds the general
filter and the models a controls engineer would try on a stage with
friction (``docs/kalman.md``).

Model (discrete LTI, ``n`` states, ``m`` inputs, scalar output, :math:`D = 0`):

.. math::

    x_{k+1} = F x_k + B u_k + w_k, \quad w_k \sim \mathcal N(0, Q_n), \qquad
    y_k = H x_k + v_k, \quad v_k \sim \mathcal N(0, R),

with a time-varying known input sequence :math:`u_k \in \mathbb R^m` (the
command in V and, for the trial-to-trial model, the previous trial's estimated
friction force in N) and :math:`y` in mm.

Models (:func:`actuator_two_state_model`, :func:`actuator_disturbance_model`):

* *actuator* (paper Table 2): :math:`x = (\text{position [mm]}, \text{velocity [mm/s]})`,
  driven by the applied command;
* *disturbance*: the actuator plus a force state :math:`d` [N] acting against
  the motion (random walk, or first-order Gauss-Markov with time constant
  :math:`\tau`): :math:`M \ddot x + C \dot x + K_s x = K_t K_a v - d`;
* *trial-to-trial*: the same, with the previous trial's smoothed force
  estimate :math:`\hat d^{\,j-1}_k` as a known input and the state the
  trial-to-trial change :math:`\delta_k = d^{\,j}_k - \hat d^{\,j-1}_k`.

Layout (filterpy style): a functional core, :func:`kf_predict`,
:func:`kf_update`, :func:`kalman_filter`, :func:`rts_smoother`,
:func:`steady_state_gain`, and a thin stateful :class:`KalmanFilter` on top
for use between samples on hardware.

Speed: the covariances and gains do not depend on the data. They are computed
once per (model, settings, N) (cached) and, with ``gain="time-varying"``,
followed sample by sample only until they reach the DARE solution to 1e-12
(relative); from there on the filter and the smoother are linear
time-invariant recursions run as first-order modal recursions
(:func:`scipy.signal.lfilter`), so a trial of N = 6000 costs about a
millisecond after the first. ``gain="steady-state"`` uses the DARE gain from
the first sample.

References
----------
.. [1] Paper, Sec. II-C and Table 2.
.. [2] R. E. Kalman, "A new approach to linear filtering and prediction
   problems", *J. Basic Engineering* 82(1), 35-45, 1960.
.. [3] H. E. Rauch, F. Tung, C. T. Striebel, "Maximum likelihood estimates of
   linear dynamic systems", *AIAA Journal* 3(8), 1445-1450, 1965.
.. [4] R. S. Bucy, P. D. Joseph, *Filtering for Stochastic Processes with
   Applications to Guidance*, 1968 (the Joseph-form covariance update).
.. [5] B. D. O. Anderson, J. B. Moore, *Optimal Filtering*, 1979, Sec. 4.2
   (steady-state filter) and Ch. 7 (smoothing).
.. [6] B. Friedland, "Treatment of bias in recursive filtering", *IEEE TAC*
   14(4), 359-367, 1969 (augmenting the state with a bias/disturbance).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal

import numpy as np
import scipy.linalg
import scipy.signal

from nnilc_opt.errors import ParameterError, SignalError

__all__ = [
    "actuator_two_state_model",
    "actuator_disturbance_model",
    "KalmanSettings",
    "KalmanResult",
    "SmootherResult",
    "kf_predict",
    "kf_update",
    "kalman_filter",
    "rts_smoother",
    "steady_state_gain",
    "KalmanFilter",
    "estimate_states",
    "filter_trial",
]

#: Metres to millimetres.
_MM_PER_M = 1000.0
#: Relative distance to the DARE solution below which the time-varying gains are taken as converged.
_CONVERGED_RTOL = 1e-12
#: Largest condition number of the eigenvector matrix for the modal (lfilter) recursion.
_MODAL_COND_MAX = 1e6

Gain = Literal["time-varying", "steady-state"]


# --------------------------------------------------------------------------- #
# validation helpers
# --------------------------------------------------------------------------- #
def _real(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    return v


def _matrix(
    value: object, shape: tuple[int, ...], name: str, exc: type[Exception] = ParameterError
) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise exc(f"{name} must be a real float array of shape {shape}: {e}") from None
    if arr.shape != shape:
        raise exc(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise exc(f"{name} must be finite")
    return arr


def _square(value: object, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ParameterError(f"{name} must be a real square float array (n, n): {e}") from None
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] < 1:
        raise ParameterError(f"{name} must be a square array of shape (n, n), got shape {arr.shape}")
    return _matrix(arr, arr.shape, name)


def _psd(value: object, name: str, n: int | None = None) -> np.ndarray:
    arr = _square(value, name) if n is None else _matrix(value, (n, n), name)
    scale = max(float(np.abs(arr).max()), 1e-300)
    if np.abs(arr - arr.T).max() > 1e-12 * scale:
        raise ParameterError(f"{name} must be symmetric, got {arr.tolist()}")
    arr = 0.5 * (arr + arr.T)
    lam_min = float(np.linalg.eigvalsh(arr).min())
    if lam_min < -1e-12 * scale:
        raise ParameterError(
            f"{name} must be positive semi-definite, got smallest eigenvalue {lam_min:.3g} for {arr.tolist()}"
        )
    return arr


def _model(F: object, B: object, H: object, n: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate (F, B, H); return F (n, n), B (n, m), H (n,). ``n`` defaults to F's size."""
    if n is None:
        F_ = _square(F, "F")
        n = F_.shape[0]
    else:
        F_ = _matrix(F, (n, n), "F")
    B_ = np.asarray(B, dtype=np.float64)
    if B_.shape == (n,):
        B_ = B_.reshape(n, 1)
    if B_.ndim != 2 or B_.shape[0] != n or B_.shape[1] < 1:
        raise ParameterError(f"B must have shape ({n}, m) or ({n},), got {B_.shape}")
    H_ = np.asarray(H, dtype=np.float64)
    if H_.shape not in ((n,), (1, n)):
        raise ParameterError(f"H must have shape (1, {n}) or ({n},) (one measured output), got {H_.shape}")
    H_ = H_.reshape(n)
    if not (np.all(np.isfinite(B_)) and np.all(np.isfinite(H_))):
        raise ParameterError("B and H must be finite")
    return F_, B_, H_


def _signal(value: object, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise SignalError(f"{name} must be a real 1-D float array of shape (N,): {e}") from None
    if arr.ndim != 1:
        raise SignalError(f"{name} must be 1-D of shape (N,), got shape {arr.shape}")
    if arr.size < 1:
        raise SignalError(f"{name} must have at least one sample")
    if not np.all(np.isfinite(arr)):
        n_bad = int(arr.size - np.count_nonzero(np.isfinite(arr)))
        raise SignalError(f"{name} must be finite, got {n_bad} NaN/inf value(s)")
    return arr


def _inputs(u: object, N: int, m: int) -> np.ndarray:
    """``u`` as (N, m): a 1-D (N,) signal when m = 1, else (N, m)."""
    try:
        arr = np.asarray(u, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise SignalError(f"u must be a real float array of shape (N,) or (N, {m}): {e}") from None
    if arr.ndim == 1 and m == 1:
        arr = arr.reshape(-1, 1)
    elif arr.ndim == 1 or arr.ndim > 2 or arr.shape[1] != m:
        want = "1-D of shape (N,) or (N, 1)" if m == 1 else f"of shape (N, {m}) (one column per input of B)"
        raise SignalError(f"u must be {want}, got shape {arr.shape}")
    if arr.shape[0] != N:
        raise SignalError(f"y and u must have the same length, got len(y) = {N}, len(u) = {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        n_bad = int(arr.size - np.count_nonzero(np.isfinite(arr)))
        raise SignalError(f"u must be finite, got {n_bad} NaN/inf value(s)")
    return arr


def _readonly(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


def _gain_mode(gain: object) -> str:
    if gain not in ("time-varying", "steady-state"):
        raise ParameterError(f"gain must be 'time-varying' or 'steady-state', got {gain!r}")
    return str(gain)


# --------------------------------------------------------------------------- #
# models
# --------------------------------------------------------------------------- #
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

    and the exact ZOH discretization is read off the matrix exponential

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
    M = _real(M, "M")
    C = _real(C, "C")
    Ks = _real(Ks, "Ks")
    gain = _real(gain, "gain")
    ts = _real(ts, "ts")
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
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0] = -Ks / M
    aug[1, 1] = -C / M
    aug[1, 2] = _MM_PER_M * gain / M
    E = scipy.linalg.expm(aug * ts)
    F = E[:2, :2].copy()
    B = E[:2, 2:3].copy()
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

    discretized exactly by the matrix exponential of the augmented system (as
    :func:`actuator_two_state_model`). The process noise of the discrete model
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
        tau = _real(tau_s, "tau_s")
        if tau <= 0.0:
            raise ParameterError(f"tau_s (disturbance correlation time, s) must be > 0 or None, got {tau_s!r}")
        a = -1.0 / tau
    M, C, Ks, gain, ts = (float(v) for v in (M, C, Ks, gain, ts))
    aug = np.zeros((5, 5))
    aug[0, 1] = 1.0
    aug[1, 0] = -Ks / M
    aug[1, 1] = -C / M
    aug[1, 2] = -_MM_PER_M / M
    aug[2, 2] = a
    aug[1, 3] = _MM_PER_M * gain / M
    aug[1, 4] = -_MM_PER_M / M
    E = scipy.linalg.expm(aug * ts)
    F = E[:3, :3].copy()
    B = E[:3, 3:5].copy()
    H = np.array([[1.0, 0.0, 0.0]])
    return F, B, H


# --------------------------------------------------------------------------- #
# settings and results
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class KalmanSettings:
    r"""Noise covariances and initial condition of the Kalman filter (defaults: paper Table 2).

    Parameters
    ----------
    Qn : nxn nested tuple (or array_like), default ``diag(1e-5, 1e4)``
        Process-noise covariance :math:`Q_n = \mathrm{E}[w_k w_k^{\mathsf T}]`
        per sample; symmetric positive semi-definite. Its size sets the number
        of states ``n``.
    R : float, default 1.0
        Measurement-noise variance :math:`R = \mathrm{E}[v_k^2] > 0` (mm²).
    x0 : n-tuple, default zeros
        Prior mean of the state at ``k = 0``.
    P0 : nxn nested tuple, default zeros
        Prior covariance at ``k = 0``; symmetric PSD (zero is allowed: the
        first update then has zero gain since :math:`R > 0`).

    Notes
    -----
    Table 2 lists :math:`Q = \mathrm{diag}(10^{-5}, 10^4)`, :math:`R = 1`,
    :math:`x_0 = 0`, :math:`P_0 = 0`, :math:`D = 0` *without units*. We read
    them in the units of this toolkit: :math:`Q_n` in mm² (position) and
    (mm/s)² (velocity) per sample, :math:`R` in mm². Only the ratio
    :math:`Q_n / R` sets the Kalman gain (scaling both by the same factor
    leaves the gain and the estimate unchanged, and scales the covariances),
    so a different unit reading that scales all entries alike gives the same
    filter; one that rescales position and velocity differently does not.
    With the Table-2 values the filter trusts the velocity model little
    (velocity random walk of 100 mm/s per sample) and leans on the data.

    The dataclass stores tuples so it is hashable; use the ``*_array``
    properties for numpy arrays.

    Examples
    --------
    >>> s = KalmanSettings.table2()
    >>> s.Qn_array.diagonal().tolist(), s.R, s.n
    ([1e-05, 10000.0], 1.0, 2)
    """

    Qn: tuple = ((1e-5, 0.0), (0.0, 1e4))
    R: float = 1.0
    x0: tuple | None = None
    P0: tuple | None = None

    def __post_init__(self) -> None:
        Qn = _psd(self.Qn, "Qn")
        n = Qn.shape[0]
        P0 = np.zeros((n, n)) if self.P0 is None else _psd(self.P0, "P0", n)
        x0 = np.zeros(n) if self.x0 is None else _matrix(self.x0, (n,), "x0")
        try:
            R_arr = None if isinstance(self.R, bool) else np.asarray(self.R, dtype=np.float64)
        except (TypeError, ValueError):
            R_arr = None
        if R_arr is None or R_arr.size != 1 or R_arr.ndim > 2:
            raise ParameterError(f"R must be a positive scalar variance, got {self.R!r}")
        R = float(R_arr.reshape(()))
        if not (math.isfinite(R) and R > 0.0):
            raise ParameterError(f"R must be a finite variance > 0, got {self.R!r}")
        object.__setattr__(self, "Qn", tuple(tuple(float(v) for v in row) for row in Qn))
        object.__setattr__(self, "P0", tuple(tuple(float(v) for v in row) for row in P0))
        object.__setattr__(self, "x0", tuple(float(v) for v in x0))
        object.__setattr__(self, "R", R)

    @classmethod
    def table2(cls) -> KalmanSettings:
        """The design values of paper Table 2 (the defaults)."""
        return cls()

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.Qn)

    @property
    def Qn_array(self) -> np.ndarray:
        """:math:`Q_n` as a new (n, n) float64 array."""
        return np.array(self.Qn, dtype=np.float64)

    @property
    def P0_array(self) -> np.ndarray:
        """:math:`P_0` as a new (n, n) float64 array."""
        return np.array(self.P0, dtype=np.float64)

    @property
    def x0_array(self) -> np.ndarray:
        """:math:`x_0` as a new (n,) float64 array."""
        return np.array(self.x0, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class KalmanResult:
    r"""Output of :func:`kalman_filter` over one trial (arrays are read-only).

    Attributes
    ----------
    x_filt : ndarray, shape (N, n)
        Posterior means :math:`\hat x_{k|k}`.
    P_filt : ndarray, shape (N, n, n)
        Posterior covariances :math:`P_{k|k}`.
    x_pred : ndarray, shape (N, n)
        Prior means :math:`\hat x_{k|k-1}` (:math:`x_0` at ``k = 0``).
    P_pred : ndarray, shape (N, n, n)
        Prior covariances :math:`P_{k|k-1}` (:math:`P_0` at ``k = 0``, or the
        DARE solution with ``gain="steady-state"``).
    gain : ndarray, shape (N, n)
        Kalman gains :math:`K_k` used at each update.
    converged_at : int
        First sample from which the gains equal the steady-state (DARE) gain
        (to 1e-12 relative): ``0`` with ``gain="steady-state"``, ``N`` if
        they never got there.
    """

    x_filt: np.ndarray
    P_filt: np.ndarray
    x_pred: np.ndarray
    P_pred: np.ndarray
    gain: np.ndarray = field(repr=False)
    converged_at: int = 0


@dataclass(frozen=True, eq=False)
class SmootherResult:
    r"""Output of :func:`rts_smoother` (arrays are read-only).

    Attributes
    ----------
    x_smooth : ndarray, shape (N, n)
        Smoothed means :math:`\hat x_{k|N-1}`.
    P_smooth : ndarray, shape (N, n, n)
        Smoothed covariances :math:`P_{k|N-1}`.
    """

    x_smooth: np.ndarray
    P_smooth: np.ndarray


# --------------------------------------------------------------------------- #
# functional core: one step
# --------------------------------------------------------------------------- #
def kf_predict(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, B: np.ndarray, u, Qn: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    r"""Kalman time update (prediction).

    .. math::

        \hat x^- = F \hat x + B u, \qquad P^- = F P F^{\mathsf T} + Q_n .

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    F : ndarray, shape (n, n)
    B : ndarray, shape (n, m) or (n,)
    u : float or ndarray, shape (m,)
        Input applied between the two samples (V; N for a known force).
    Qn : ndarray, shape (n, n)

    Returns
    -------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    """
    x = np.asarray(x, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64).reshape(x.size, -1)
    x = F @ x + B @ np.atleast_1d(np.asarray(u, dtype=np.float64))  # x = F x + B u
    P = F @ np.asarray(P, dtype=np.float64) @ F.T + np.asarray(Qn, dtype=np.float64)  # P = F P F' + Q
    return x, 0.5 * (P + P.T)


def kf_update(
    x: np.ndarray, P: np.ndarray, y: float, H: np.ndarray, R: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Kalman measurement update for a scalar measurement (Joseph form).

    .. math::

        S = H P^- H^{\mathsf T} + R, \quad K = P^- H^{\mathsf T} S^{-1}, \quad
        \hat x = \hat x^- + K (y - H \hat x^-), \quad
        P = (I - K H) P^- (I - K H)^{\mathsf T} + K R K^{\mathsf T}.

    The Joseph form keeps :math:`P` symmetric PSD; :math:`S \ge R > 0`, so a
    singular prior (e.g. :math:`P_0 = 0`, Table 2) is fine.

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    y : float
        Measurement (mm).
    H : ndarray, shape (n,) or (1, n)
    R : float
        Measurement-noise variance, ``> 0``.

    Returns
    -------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    K : ndarray, shape (n,)
        The Kalman gain.
    """
    x = np.asarray(x, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    H = np.asarray(H, dtype=np.float64).reshape(x.shape)
    PHt = P @ H
    S = float(H @ PHt) + float(R)  # S = H P H' + R
    K = PHt / S  # K = P H' S^-1
    x = x + K * (float(y) - float(H @ x))  # x = x + K (y - H x)
    I_KH = np.eye(x.size) - np.outer(K, H)
    P = I_KH @ P @ I_KH.T + float(R) * np.outer(K, K)  # P = (I-KH) P (I-KH)' + K R K'
    return x, 0.5 * (P + P.T), K


# --------------------------------------------------------------------------- #
# data-independent part: covariances, gains, smoother gains (cached)
# --------------------------------------------------------------------------- #
def _dare(F: np.ndarray, H: np.ndarray, Qn: np.ndarray, R: float) -> np.ndarray | None:
    """Stabilizing a-priori DARE solution, or None when there is none."""
    try:
        P = scipy.linalg.solve_discrete_are(F.T, H.reshape(-1, 1), Qn, np.array([[R]]))
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not np.all(np.isfinite(P)):
        return None
    return 0.5 * (P + P.T)


def _joseph(P: np.ndarray, H: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray]:
    """(gain, posterior covariance) of a prior covariance P (one scalar measurement)."""
    PH = P @ H
    K = PH / (float(H @ PH) + R)
    I_KH = np.eye(H.size) - np.outer(K, H)
    Pf = I_KH @ P @ I_KH.T + R * np.outer(K, K)
    return K, 0.5 * (Pf + Pf.T)


def _smoother_gains(Pf: np.ndarray, Pp_next: np.ndarray, F: np.ndarray) -> np.ndarray:
    """C = Pf F' Pp_next^-1 for a stack (pseudo-inverse where Pp_next is singular)."""
    FP = F @ Pf  # (K, n, n): F Pf, so C' = Pp^-1 F Pf
    cond = np.linalg.cond(Pp_next)
    regular = np.isfinite(cond) & (cond < 1e13)
    Ct = np.empty_like(FP)
    if np.any(regular):
        Ct[regular] = np.linalg.solve(Pp_next[regular], FP[regular])
    if not np.all(regular):
        Ct[~regular] = np.linalg.pinv(Pp_next[~regular], hermitian=True) @ FP[~regular]
    return np.swapaxes(Ct, -1, -2)


@dataclass(frozen=True, eq=False)
class _Schedule:
    Pp: np.ndarray  # (N, n, n)
    Pf: np.ndarray  # (N, n, n)
    K: np.ndarray  # (N, n)
    kc: int  # gains constant for k >= kc


_SCHEDULES: dict = {}
_SCHEDULES_MAX = 32


def _schedule(F: np.ndarray, H: np.ndarray, Qn: np.ndarray, R: float, P0: np.ndarray, N: int, gain: str) -> _Schedule:
    key = (F.tobytes(), F.shape, H.tobytes(), Qn.tobytes(), float(R), P0.tobytes(), int(N), gain)
    hit = _SCHEDULES.get(key)
    if hit is not None:
        return hit
    n = F.shape[0]
    P_ss = _dare(F, H, Qn, R)
    if gain == "steady-state" and P_ss is None:
        raise ParameterError("gain='steady-state': no stabilizing DARE solution for (F, H, Qn, R) "
                             "(the model is not detectable or the noise does not excite every unstable mode)")
    Pp = np.empty((N, n, n))
    Pf = np.empty((N, n, n))
    K = np.empty((N, n))
    if P_ss is not None:
        K_ss, Pf_ss = _joseph(P_ss, H, R)
        tol = _CONVERGED_RTOL * max(float(np.abs(P_ss).max()), 1e-300)
    kc = N
    P = P0
    for k in range(N):
        if gain == "steady-state":
            kc = 0
            break
        if k > 0:
            P = F @ Pf[k - 1] @ F.T + Qn  # P = F P F' + Q
            P = 0.5 * (P + P.T)
        if P_ss is not None and np.abs(P - P_ss).max() <= tol:
            kc = k
            break
        Pp[k] = P
        K[k], Pf[k] = _joseph(P, H, R)
    if kc < N:
        Pp[kc:], K[kc:], Pf[kc:] = P_ss, K_ss, Pf_ss
    out = _Schedule(Pp=Pp, Pf=Pf, K=K, kc=kc)
    for a in (Pp, Pf, K):
        a.setflags(write=False)
    if len(_SCHEDULES) >= _SCHEDULES_MAX:
        _SCHEDULES.pop(next(iter(_SCHEDULES)))
    _SCHEDULES[key] = out
    return out


_SMOOTHER_COV: dict = {}


def _smoother_covariances(F: np.ndarray, Qn: np.ndarray, Pf: np.ndarray, Pp: np.ndarray, kc: int):
    """Smoother gains C_k (N-1, n, n) and smoothed covariances (N, n, n); data-independent, cached
    per filter covariance array (the cache holds the array, so its id stays unique while cached)."""
    key = (id(Pf), id(Pp), F.tobytes(), Qn.tobytes(), int(kc))
    hit = _SMOOTHER_COV.get(key)
    if hit is not None and hit[0] is Pf and hit[1] is Pp:
        return hit[2], hit[3]
    N, n = Pf.shape[0], Pf.shape[1]
    C = np.empty((max(N - 1, 0), n, n))
    lo = min(kc, N - 1)
    if lo > 0:
        C[:lo] = _smoother_gains(Pf[:lo], Pp[1:lo + 1], F)
    if lo < N - 1:
        C[lo:] = _smoother_gains(Pf[lo:lo + 1], Pp[lo + 1:lo + 2], F)[0]
    # P_s,k = P_f,k + C_k (P_s,k+1 - P_p,k+1) C_k', backwards; in the constant part it converges to
    # the Stein-equation solution P = C P C' + (P_f - C P_p C'), after which it stays there down to kc
    Ps = np.empty((N, n, n))
    Ps[N - 1] = Pf[N - 1]
    Ps_ss = None
    if lo < N - 1:
        Cs = C[-1]
        try:
            Ps_ss = scipy.linalg.solve_discrete_lyapunov(Cs, Pf[-1] - Cs @ Pp[-1] @ Cs.T)
        except (ValueError, np.linalg.LinAlgError):
            Ps_ss = None
        if Ps_ss is not None and not np.all(np.isfinite(Ps_ss)):
            Ps_ss = None
    tol = None if Ps_ss is None else _CONVERGED_RTOL * max(float(np.abs(Ps_ss).max()), 1e-300)
    k = N - 2
    while k >= 0:
        S = Pf[k] + C[k] @ (Ps[k + 1] - Pp[k + 1]) @ C[k].T
        Ps[k] = 0.5 * (S + S.T)
        if tol is not None and k > lo and np.abs(Ps[k] - Ps_ss).max() <= tol:
            Ps[lo:k] = Ps_ss
            k = lo - 1
            continue
        k -= 1
    for a in (C, Ps):
        a.setflags(write=False)
    if len(_SMOOTHER_COV) >= _SCHEDULES_MAX:
        _SMOOTHER_COV.pop(next(iter(_SMOOTHER_COV)))
    _SMOOTHER_COV[key] = (Pf, Pp, C, Ps)
    return C, Ps



def _lti(A: np.ndarray, W: np.ndarray, s_prev: np.ndarray) -> np.ndarray:
    r"""The LTI recursion :math:`s_i = A s_{i-1} + W_i` (i = 0..L-1) from :math:`s_{-1}` = ``s_prev``.

    Run as n first-order modal recursions with :func:`scipy.signal.lfilter`
    when the eigenvector matrix of A is well conditioned, else sample by sample.
    """
    L, n = W.shape
    if L == 0:
        return np.empty((0, n))
    lam, V = np.linalg.eig(A)
    if np.isfinite(np.linalg.cond(V)) and np.linalg.cond(V) < _MODAL_COND_MAX:
        Vi = np.linalg.inv(V)
        G = W @ Vi.T
        z0 = Vi @ s_prev
        Z = np.empty((L, n), dtype=complex)
        for i in range(n):
            Z[:, i] = scipy.signal.lfilter([1.0], [1.0, -lam[i]], G[:, i], zi=[lam[i] * z0[i]])[0]
        return (Z @ V.T).real
    S = np.empty((L, n))
    s = s_prev
    for i in range(L):
        s = A @ s + W[i]
        S[i] = s
    return S


# --------------------------------------------------------------------------- #
# functional core: whole trial
# --------------------------------------------------------------------------- #
def kalman_filter(
    y: np.ndarray, u: np.ndarray, F: np.ndarray, B: np.ndarray, H: np.ndarray, settings: KalmanSettings,
    gain: Gain = "time-varying",
) -> KalmanResult:
    r"""Run the Kalman filter over one trial.

    Convention: at sample :math:`k` the prior is predicted from :math:`k-1`,
    then updated with :math:`y_k`:

    .. math::

        \hat x_{0|-1} = x_0,\ P_{0|-1} = P_0; \qquad
        \hat x_{k|k-1} = F \hat x_{k-1|k-1} + B u_{k-1},\
        P_{k|k-1} = F P_{k-1|k-1} F^{\mathsf T} + Q_n \ (k \ge 1);

    followed by the update of :func:`kf_update` with :math:`y_k`. The last
    input :math:`u_{N-1}` is therefore not used. Once the gain has converged
    (sample ``kc``) the posterior mean obeys the LTI recursion

    .. math::

        \hat x_{k|k} = (I - K H) F \hat x_{k-1|k-1} + (I - K H) B u_{k-1} + K y_k ,

    which is run by :func:`scipy.signal.lfilter` on the modes of
    :math:`(I - KH) F` (exact algebra; rounding differs from the
    sample-by-sample loop at the 1e-13 level).

    Parameters
    ----------
    y : ndarray, shape (N,)
        Measured position (mm).
    u : ndarray, shape (N,) or (N, m)
        Known inputs (V; N for a known force); ``u[k]`` acts between samples
        ``k`` and ``k + 1``.
    F, B, H : ndarray
        Model, shapes (n, n), (n, m) or (n,), (1, n) or (n,), e.g. from
        :func:`actuator_two_state_model` or :func:`actuator_disturbance_model`.
    settings : KalmanSettings
        With ``n`` states.
    gain : {"time-varying", "steady-state"}
        The optimal time-varying gains from :math:`P_0`, or the DARE gain
        (:func:`steady_state_gain`) from the first sample.

    Returns
    -------
    KalmanResult

    Raises
    ------
    SignalError
        ``y`` or ``u`` of the wrong shape, of different lengths, or non-finite.
    ParameterError
        Wrong model shapes, settings of another size, an unknown ``gain``, or
        ``gain="steady-state"`` without a stabilizing DARE solution.
    """
    y = _signal(y, "y")
    if not isinstance(settings, KalmanSettings):
        raise ParameterError(f"settings must be a KalmanSettings, got {type(settings).__name__}")
    gain = _gain_mode(gain)
    F, B, H = _model(F, B, H, n=settings.n)  # the settings' size: "F must have shape (n, n)"
    n = F.shape[0]
    U = _inputs(u, y.size, B.shape[1])
    N = y.size
    sch = _schedule(F, H, settings.Qn_array, settings.R, settings.P0_array, N, gain)
    kc = sch.kc
    Bu = U @ B.T  # Bu[k] = B u_k
    x0 = settings.x0_array
    xp = np.empty((N, n))
    xf = np.empty((N, n))
    x = x0
    for k in range(min(kc, N)):
        if k > 0:
            x = F @ x + Bu[k - 1]  # x = F x + B u
        xp[k] = x
        x = x + sch.K[k] * (y[k] - H @ x)  # x = x + K (y - H x)
        xf[k] = x
    if kc < N:
        Kss = sch.K[-1]
        I_KH = np.eye(n) - np.outer(Kss, H)
        if kc == 0:
            xp[0] = x0
            xf[0] = x0 + Kss * (y[0] - H @ x0)
            start = 1
        else:
            start = kc
        if start < N:
            W = Bu[start - 1:N - 1] @ I_KH.T + np.outer(y[start:], Kss)
            xf[start:] = _lti(I_KH @ F, W, xf[start - 1])
            xp[start:] = xf[start - 1:N - 1] @ F.T + Bu[start - 1:N - 1]
    _readonly(xf, xp)
    return KalmanResult(x_filt=xf, P_filt=sch.Pf, x_pred=xp, P_pred=sch.Pp, gain=sch.K, converged_at=int(kc))


def rts_smoother(
    result: KalmanResult, F: np.ndarray, B: np.ndarray, u: np.ndarray, Qn: np.ndarray
) -> SmootherResult:
    r"""Rauch-Tung-Striebel fixed-interval smoother over one trial.

    Backward pass, :math:`k = N-2, \dots, 0`, starting from the last filtered
    estimate :math:`\hat x_{N-1|N-1}, P_{N-1|N-1}`:

    .. math::

        C_k = P_{k|k} F^{\mathsf T} P_{k+1|k}^{-1}, \qquad
        \hat x_{k|N-1} = \hat x_{k|k} + C_k (\hat x_{k+1|N-1} - \hat x_{k+1|k}),

        P_{k|N-1} = P_{k|k} + C_k (P_{k+1|N-1} - P_{k+1|k}) C_k^{\mathsf T},

    with the one-step predictions :math:`\hat x_{k+1|k} = F \hat x_{k|k} + B u_k`,
    :math:`P_{k+1|k} = F P_{k|k} F^{\mathsf T} + Q_n`. Where the filter's gains
    are constant, :math:`C_k` is too and the mean recursion is run backwards by
    :func:`scipy.signal.lfilter` on the modes of :math:`C`.

    Parameters
    ----------
    result : KalmanResult
        Output of :func:`kalman_filter` run with the same ``F, B, u, Qn``.
    F : ndarray, shape (n, n)
    B : ndarray, shape (n, m) or (n,)
    u : ndarray, shape (N,) or (N, m)
        The input sequence given to :func:`kalman_filter`.
    Qn : ndarray, shape (n, n)
        The process-noise covariance used by the filter.

    Returns
    -------
    SmootherResult

    Raises
    ------
    SignalError
        ``u`` is not a finite array of length N.
    ParameterError
        The stored predictions of ``result`` are not
        :math:`F \hat x_{k|k} + B u_k` and :math:`F P_{k|k} F^{\mathsf T} + Q_n`,
        i.e. ``result`` was not produced with these ``F, B, u, Qn``.

    Notes
    -----
    If a prediction covariance :math:`P_{k+1|k}` is singular (possible only
    with a singular :math:`Q_n`), its Moore-Penrose pseudo-inverse is used.
    """
    if not isinstance(result, KalmanResult):
        raise ParameterError(f"result must be a KalmanResult, got {type(result).__name__}")
    xf, Pf, xp, Pp = result.x_filt, result.P_filt, result.x_pred, result.P_pred
    N, n = xf.shape
    F_ = _matrix(F, (n, n), "F")
    B_ = np.asarray(B, dtype=np.float64)
    if B_.shape == (n,):
        B_ = B_.reshape(n, 1)
    if B_.ndim != 2 or B_.shape[0] != n or not np.all(np.isfinite(B_)):
        raise ParameterError(f"B must be finite with shape ({n}, m) or ({n},), got shape {B_.shape}")
    Qn_ = _psd(Qn, "Qn", n)
    try:
        U = _inputs(u, N, B_.shape[1])
    except SignalError as exc:
        if "same length" in str(exc):
            raise SignalError(f"u must have the filter's length N = {N}, got {np.shape(u)[0]}") from None
        raise
    Bu = U @ B_.T

    # provenance check: the stored predictions must come from (F, B, u, Qn)
    if N > 1:
        xp_chk = xf[:-1] @ F_.T + Bu[:-1]
        x_scale = 1.0 + float(np.abs(xp[1:]).max())
        kc = result.converged_at
        sl = slice(0, min(max(kc, 1), N - 1))  # the time-varying part and one steady sample
        Pp_chk = np.einsum("ij,kjl,ml->kim", F_, Pf[sl], F_) + Qn_
        P_scale = 1.0 + float(np.abs(Pp[1:]).max())
        bad_x = np.abs(xp_chk - xp[1:]).max() > 1e-9 * x_scale
        bad_P = np.abs(Pp_chk - Pp[1:][sl]).max() > 1e-9 * P_scale
        if kc < N - 1:
            P_last = F_ @ Pf[-1] @ F_.T + Qn_
            bad_P = bad_P or np.abs(P_last - Pp[-1]).max() > 1e-9 * P_scale
        if bad_x or bad_P:
            raise ParameterError(
                "result was not produced by kalman_filter with these F, B, u and Qn "
                "(its predictions x_pred, P_pred do not match)"
            )

    kc = result.converged_at
    C, Ps = _smoother_covariances(F_, Qn_, Pf, Pp, kc)
    # means
    xs = np.empty((N, n))
    xs[N - 1] = xf[N - 1]
    lo = min(kc, N - 1)
    if lo < N - 1:
        Cs = C[-1]
        # x_s,k = C x_s,k+1 + (x_f,k - C x_p,k+1), k = N-2 .. lo, run backwards
        W = (xf[lo:N - 1] - xp[lo + 1:N] @ Cs.T)[::-1]
        xs[lo:N - 1] = _lti(Cs, W, xs[N - 1])[::-1]
    for k in range(lo - 1, -1, -1):
        xs[k] = xf[k] + C[k] @ (xs[k + 1] - xp[k + 1])
    _readonly(xs, Ps)
    return SmootherResult(x_smooth=xs, P_smooth=Ps)


def steady_state_gain(F: np.ndarray, H: np.ndarray, Qn: np.ndarray, R: float) -> np.ndarray:
    r"""Steady-state (filter-form) Kalman gain from the discrete algebraic Riccati equation.

    :math:`P` is the stabilizing solution of the *a-priori* (prediction) DARE

    .. math::

        P = F P F^{\mathsf T} - F P H^{\mathsf T} (H P H^{\mathsf T} + R)^{-1} H P F^{\mathsf T} + Q_n,

    solved with :func:`scipy.linalg.solve_discrete_are` on the dual system
    ``(a, b, q, r) = (F', H', Qn, R)``, and the gain is the one applied in the
    measurement update (filter form, not the predictor gain :math:`F K`):

    .. math::

        K = P H^{\mathsf T} (H P H^{\mathsf T} + R)^{-1}.

    The time-varying gains of :func:`kalman_filter` converge to it when
    :math:`(F, H)` is detectable and :math:`(F, Q_n^{1/2})` stabilizable
    (Anderson & Moore [5]_, Sec. 4.4).

    Parameters
    ----------
    F : ndarray, shape (n, n)
    H : ndarray, shape (1, n) or (n,)
    Qn : ndarray, shape (n, n), symmetric PSD
    R : float, ``> 0``

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    ParameterError
        Bad shapes or values, or no stabilizing DARE solution.
    """
    F_ = _square(F, "F")
    n = F_.shape[0]
    H_ = np.asarray(H, dtype=np.float64)
    if H_.shape not in ((n,), (1, n)) or not np.all(np.isfinite(H_)):
        raise ParameterError(f"H must be finite with shape (1, {n}) or ({n},), got shape {H_.shape}")
    H_ = H_.reshape(n)
    Qn_ = _psd(Qn, "Qn", n)
    R_ = _real(R, "R")
    if R_ <= 0.0:
        raise ParameterError(f"R must be > 0, got {R!r}")
    P = _dare(F_, H_, Qn_, R_)
    if P is None:
        raise ParameterError("no stabilizing DARE solution for (F, H, Qn, R)")
    return _joseph(P, H_, R_)[0]


# --------------------------------------------------------------------------- #
# thin stateful class
# --------------------------------------------------------------------------- #
class KalmanFilter:
    r"""Stateful Kalman filter for use sample by sample (e.g. on hardware).

    A thin wrapper over :func:`kf_predict` and :func:`kf_update`. Running
    ``step(None, y[0])`` then ``step(u[k-1], y[k])`` for ``k = 1..N-1``
    reproduces :func:`kalman_filter` with ``gain="time-varying"`` (to rounding).

    Parameters
    ----------
    F, B, H : ndarray
        Model (see :func:`actuator_two_state_model`, :func:`actuator_disturbance_model`).
    settings : KalmanSettings
        With the model's number of states.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Current estimate (prior after :meth:`predict`, posterior after
        :meth:`update`).
    P : ndarray, shape (n, n)
        Its covariance.
    K : ndarray, shape (n,)
        Gain of the last update (zeros before the first).
    """

    def __init__(self, F: np.ndarray, B: np.ndarray, H: np.ndarray, settings: KalmanSettings) -> None:
        if not isinstance(settings, KalmanSettings):
            raise ParameterError(f"settings must be a KalmanSettings, got {type(settings).__name__}")
        self.F, self.B, self.H = _model(F, B, H, n=settings.n)
        self.settings = settings
        self._Qn = settings.Qn_array
        self.reset()

    def reset(self) -> None:
        """Return to the prior :math:`x_0, P_0` of the settings."""
        self.x = self.settings.x0_array
        self.P = self.settings.P0_array
        self.K = np.zeros(self.F.shape[0])

    def predict(self, u) -> None:
        """Time update with the input ``u`` (a float, or one value per column of B) applied since the last sample."""
        m = self.B.shape[1]
        try:
            ua = np.asarray(u, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            ua = None
        if isinstance(u, bool) or ua is None or ua.size != m or not np.all(np.isfinite(ua)):
            raise SignalError(f"u must be a finite real command in V ({m} value(s)), got {u!r}")
        self.x, self.P = kf_predict(self.x, self.P, self.F, self.B, ua, self._Qn)

    def update(self, y: float) -> np.ndarray:
        """Measurement update with ``y`` (mm); returns the posterior mean (a copy)."""
        if isinstance(y, bool) or not isinstance(y, numbers.Real) or not math.isfinite(float(y)):
            raise SignalError(f"y must be a finite real measurement, got {y!r}")
        self.x, self.P, self.K = kf_update(self.x, self.P, float(y), self.H, self.settings.R)
        return self.x.copy()

    def step(self, u_prev, y: float) -> np.ndarray:
        """Predict with ``u_prev`` (skip if None, i.e. at ``k = 0``), then update with ``y``."""
        if u_prev is not None:
            self.predict(u_prev)
        return self.update(y)


# --------------------------------------------------------------------------- #
# convenience
# --------------------------------------------------------------------------- #
def estimate_states(
    y: np.ndarray,
    u: np.ndarray,
    F: np.ndarray,
    B: np.ndarray,
    H: np.ndarray,
    settings: KalmanSettings,
    mode: Literal["kalman", "rts"] = "kalman",
    gain: Gain = "time-varying",
) -> np.ndarray:
    r"""Estimated states over one trial, shape (N, n).

    ``mode="kalman"`` returns :math:`\hat x_{k|k}` (causal, what runs
    online); ``mode="rts"`` returns the smoothed :math:`\hat x_{k|N-1}`
    (non-causal, usable between ILC trials since the whole trial is known).

    Parameters
    ----------
    y : ndarray, shape (N,)
    u : ndarray, shape (N,) or (N, m)
    F, B, H : ndarray
    settings : KalmanSettings
    mode : {"kalman", "rts"}
    gain : {"time-varying", "steady-state"}

    Returns
    -------
    ndarray, shape (N, n)

    Raises
    ------
    ParameterError
        Unknown ``mode`` (and see :func:`kalman_filter`).
    """
    if mode not in ("kalman", "rts"):
        raise ParameterError(f"mode must be 'kalman' or 'rts', got {mode!r}")
    res = kalman_filter(y, u, F, B, H, settings, gain=gain)
    if mode == "kalman":
        return np.array(res.x_filt)
    return np.array(rts_smoother(res, F, B, u, settings.Qn_array).x_smooth)


def filter_trial(
    y: np.ndarray,
    u: np.ndarray,
    F: np.ndarray,
    B: np.ndarray,
    H: np.ndarray,
    settings: KalmanSettings,
    mode: Literal["kalman", "rts"] = "kalman",
    gain: Gain = "time-varying",
) -> np.ndarray:
    r"""Estimated position (mm) over one trial: the first state of :func:`estimate_states`.

    Parameters
    ----------
    y : ndarray, shape (N,)
    u : ndarray, shape (N,) or (N, m)
    F, B, H : ndarray
    settings : KalmanSettings
    mode : {"kalman", "rts"}
    gain : {"time-varying", "steady-state"}

    Returns
    -------
    ndarray, shape (N,)

    Raises
    ------
    ParameterError
        Unknown ``mode``.
    """
    if mode not in ("kalman", "rts"):
        raise ParameterError(f"mode must be 'kalman' or 'rts', got {mode!r}")
    return estimate_states(y, u, F, B, H, settings, mode=mode, gain=gain)[:, 0].copy()
