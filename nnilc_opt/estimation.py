r"""Kalman filter and Rauch-Tung-Striebel smoother for the two-state actuator.

The paper (Sec. II-C, Fig. 3) feeds the ILC update with a Kalman estimate of
the position instead of the raw potentiometer reading, so that a wider
Q-filter can be used without learning the measurement noise. The design
values are those of Table 2.

Model (discrete LTI, two states, scalar input and output, :math:`D = 0`):

.. math::

    x_{k+1} = F x_k + B u_k + w_k, \quad w_k \sim \mathcal N(0, Q_n), \qquad
    y_k = H x_k + v_k, \quad v_k \sim \mathcal N(0, R),

with :math:`x = (\text{position [mm]}, \text{velocity [mm/s]})`, :math:`u` in V
and :math:`y` in mm.

Layout (filterpy style): a functional core, :func:`kf_predict`,
:func:`kf_update`, :func:`kalman_filter`, :func:`rts_smoother`,
:func:`steady_state_gain`, and a thin stateful :class:`KalmanFilter` on top
for use between samples on hardware. The whole-trial loops write the 2x2
algebra out in scalars (no per-step ``np.linalg.inv`` or small-matrix
numpy calls).

References
----------
.. [1] Paper, Sec. II-C and Table 2.
.. [2] R. E. Kalman, "A new approach to linear filtering and prediction
   problems", *J. Basic Engineering* 82(1), 35-45, 1960.
.. [3] H. E. Rauch, F. Tung, C. T. Striebel, "Maximum likelihood estimates of
   linear dynamic systems", *AIAA Journal* 3(8), 1445-1450, 1965.
.. [4] R. S. Bucy, P. D. Joseph, *Filtering for Stochastic Processes with
   Applications to Guidance*, 1968 (the Joseph-form covariance update).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.linalg

from nnilc_opt.errors import ParameterError, SignalError

__all__ = [
    "actuator_two_state_model",
    "KalmanSettings",
    "KalmanResult",
    "SmootherResult",
    "kf_predict",
    "kf_update",
    "kalman_filter",
    "rts_smoother",
    "steady_state_gain",
    "KalmanFilter",
    "filter_trial",
]

#: Metres to millimetres.
_MM_PER_M = 1000.0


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


def _psd(value: object, name: str) -> np.ndarray:
    arr = _matrix(value, (2, 2), name)
    scale = max(float(np.abs(arr).max()), 1e-300)
    if abs(arr[0, 1] - arr[1, 0]) > 1e-12 * scale:
        raise ParameterError(f"{name} must be symmetric, got {arr.tolist()}")
    arr = 0.5 * (arr + arr.T)
    lam_min = float(np.linalg.eigvalsh(arr).min())
    if lam_min < -1e-12 * scale:
        raise ParameterError(
            f"{name} must be positive semi-definite, got smallest eigenvalue {lam_min:.3g} for {arr.tolist()}"
        )
    return arr


def _model(F: object, B: object, H: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate (F, B, H); return F (2, 2), B (2,), H (2,)."""
    F_ = _matrix(F, (2, 2), "F")
    B_ = np.asarray(B, dtype=np.float64)
    if B_.shape not in ((2,), (2, 1)):
        raise ParameterError(f"B must have shape (2, 1) or (2,), got {B_.shape}")
    H_ = np.asarray(H, dtype=np.float64)
    if H_.shape not in ((2,), (1, 2)):
        raise ParameterError(f"H must have shape (1, 2) or (2,), got {H_.shape}")
    B_, H_ = B_.reshape(2), H_.reshape(2)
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


def _signals(y: object, u: object) -> tuple[np.ndarray, np.ndarray]:
    y_ = _signal(y, "y")
    u_ = _signal(u, "u")
    if y_.shape != u_.shape:
        raise SignalError(f"y and u must have the same length, got len(y) = {y_.size}, len(u) = {u_.size}")
    return y_, u_


def _readonly(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


# --------------------------------------------------------------------------- #
# model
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


# --------------------------------------------------------------------------- #
# settings and results
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class KalmanSettings:
    r"""Noise covariances and initial condition of the Kalman filter (paper Table 2).

    Parameters
    ----------
    Qn : 2x2 nested tuple (or array_like), default ``diag(1e-5, 1e4)``
        Process-noise covariance :math:`Q_n = \mathrm{E}[w_k w_k^{\mathsf T}]`
        per sample; symmetric positive semi-definite.
    R : float, default 1.0
        Measurement-noise variance :math:`R = \mathrm{E}[v_k^2] > 0`.
    x0 : 2-tuple, default ``(0, 0)``
        Prior mean of the state at ``k = 0``.
    P0 : 2x2 nested tuple, default zeros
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
    >>> s.Qn_array.diagonal().tolist(), s.R
    ([1e-05, 10000.0], 1.0)
    """

    Qn: tuple[tuple[float, float], tuple[float, float]] = ((1e-5, 0.0), (0.0, 1e4))
    R: float = 1.0
    x0: tuple[float, float] = (0.0, 0.0)
    P0: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))

    def __post_init__(self) -> None:
        Qn = _psd(self.Qn, "Qn")
        P0 = _psd(self.P0, "P0")
        x0 = _matrix(self.x0, (2,), "x0")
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
    def Qn_array(self) -> np.ndarray:
        """:math:`Q_n` as a new (2, 2) float64 array."""
        return np.array(self.Qn, dtype=np.float64)

    @property
    def P0_array(self) -> np.ndarray:
        """:math:`P_0` as a new (2, 2) float64 array."""
        return np.array(self.P0, dtype=np.float64)

    @property
    def x0_array(self) -> np.ndarray:
        """:math:`x_0` as a new (2,) float64 array."""
        return np.array(self.x0, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class KalmanResult:
    r"""Output of :func:`kalman_filter` over one trial (arrays are read-only).

    Attributes
    ----------
    x_filt : ndarray, shape (N, 2)
        Posterior means :math:`\hat x_{k|k}`.
    P_filt : ndarray, shape (N, 2, 2)
        Posterior covariances :math:`P_{k|k}`.
    x_pred : ndarray, shape (N, 2)
        Prior means :math:`\hat x_{k|k-1}` (:math:`x_0` at ``k = 0``).
    P_pred : ndarray, shape (N, 2, 2)
        Prior covariances :math:`P_{k|k-1}` (:math:`P_0` at ``k = 0``).
    gain : ndarray, shape (N, 2)
        Kalman gains :math:`K_k` used at each update.
    """

    x_filt: np.ndarray
    P_filt: np.ndarray
    x_pred: np.ndarray
    P_pred: np.ndarray
    gain: np.ndarray = field(repr=False)


@dataclass(frozen=True, eq=False)
class SmootherResult:
    r"""Output of :func:`rts_smoother` (arrays are read-only).

    Attributes
    ----------
    x_smooth : ndarray, shape (N, 2)
        Smoothed means :math:`\hat x_{k|N-1}`.
    P_smooth : ndarray, shape (N, 2, 2)
        Smoothed covariances :math:`P_{k|N-1}`.
    """

    x_smooth: np.ndarray
    P_smooth: np.ndarray


# --------------------------------------------------------------------------- #
# functional core: one step
# --------------------------------------------------------------------------- #
def kf_predict(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, B: np.ndarray, u: float, Qn: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    r"""Kalman time update (prediction).

    .. math::

        \hat x^- = F \hat x + B u, \qquad P^- = F P F^{\mathsf T} + Q_n .

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    F : ndarray, shape (n, n)
    B : ndarray, shape (n,) or (n, 1)
    u : float
        Input applied between the two samples (V).
    Qn : ndarray, shape (n, n)

    Returns
    -------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    """
    x = np.asarray(x, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64).reshape(x.shape)
    x = F @ x + B * float(u)  # x = F x + B u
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
# functional core: whole trial
# --------------------------------------------------------------------------- #
def kalman_filter(
    y: np.ndarray, u: np.ndarray, F: np.ndarray, B: np.ndarray, H: np.ndarray, settings: KalmanSettings
) -> KalmanResult:
    r"""Run the Kalman filter over one trial.

    Convention: at sample :math:`k` the prior is predicted from :math:`k-1`,
    then updated with :math:`y_k`:

    .. math::

        \hat x_{0|-1} = x_0,\ P_{0|-1} = P_0; \qquad
        \hat x_{k|k-1} = F \hat x_{k-1|k-1} + B u_{k-1},\
        P_{k|k-1} = F P_{k-1|k-1} F^{\mathsf T} + Q_n \ (k \ge 1);

    followed by the update of :func:`kf_update` with :math:`y_k`. The last
    input :math:`u_{N-1}` is therefore not used.

    Parameters
    ----------
    y : ndarray, shape (N,)
        Measured position (mm).
    u : ndarray, shape (N,)
        Command (V); ``u[k]`` acts between samples ``k`` and ``k + 1``.
    F, B, H : ndarray
        Model, shapes (2, 2), (2, 1) or (2,), (1, 2) or (2,), e.g. from
        :func:`actuator_two_state_model`.
    settings : KalmanSettings

    Returns
    -------
    KalmanResult

    Raises
    ------
    SignalError
        ``y`` or ``u`` not 1-D, of different lengths, or non-finite.
    ParameterError
        Wrong model shapes.

    Notes
    -----
    The 2x2 algebra is written out in scalars (Joseph-form update):
    about 16 ms for N = 6000 on one core (the smoother: about 13 ms).
    """
    y, u = _signals(y, u)
    F, B, H = _model(F, B, H)
    if not isinstance(settings, KalmanSettings):
        raise ParameterError(f"settings must be a KalmanSettings, got {type(settings).__name__}")
    N = y.size
    f11, f12, f21, f22 = (float(v) for v in F.ravel())
    b1, b2 = float(B[0]), float(B[1])
    h1, h2 = float(H[0]), float(H[1])
    (q11, q12), (_, q22) = settings.Qn
    R = settings.R
    x1, x2 = settings.x0
    (p11, p12), (_, p22) = settings.P0
    yl = y.tolist()
    ul = u.tolist()

    xf = [None] * N
    xp = [None] * N
    Pf = [None] * N
    Pp = [None] * N
    Kl = [None] * N
    for k in range(N):
        if k > 0:
            uk = ul[k - 1]
            # x = F x + B u
            x1, x2 = f11 * x1 + f12 * x2 + b1 * uk, f21 * x1 + f22 * x2 + b2 * uk
            # P = F P F' + Q   (FP = F P, then FP F')
            a11 = f11 * p11 + f12 * p12
            a12 = f11 * p12 + f12 * p22
            a21 = f21 * p11 + f22 * p12
            a22 = f21 * p12 + f22 * p22
            p11 = a11 * f11 + a12 * f12 + q11
            p12 = a11 * f21 + a12 * f22 + q12
            p22 = a21 * f21 + a22 * f22 + q22
        xp[k] = (x1, x2)
        Pp[k] = ((p11, p12), (p12, p22))
        # S = H P H' + R ; K = P H' / S
        ph1 = p11 * h1 + p12 * h2
        ph2 = p12 * h1 + p22 * h2
        S = h1 * ph1 + h2 * ph2 + R
        k1 = ph1 / S
        k2 = ph2 / S
        # x = x + K (y - H x)
        innov = yl[k] - (h1 * x1 + h2 * x2)
        x1 = x1 + k1 * innov
        x2 = x2 + k2 * innov
        # P = (I - K H) P (I - K H)' + K R K'
        m11 = 1.0 - k1 * h1
        m12 = -k1 * h2
        m21 = -k2 * h1
        m22 = 1.0 - k2 * h2
        a11 = m11 * p11 + m12 * p12
        a12 = m11 * p12 + m12 * p22
        a21 = m21 * p11 + m22 * p12
        a22 = m21 * p12 + m22 * p22
        p11 = a11 * m11 + a12 * m12 + R * k1 * k1
        p12 = a11 * m21 + a12 * m22 + R * k1 * k2
        p22 = a21 * m21 + a22 * m22 + R * k2 * k2
        xf[k] = (x1, x2)
        Pf[k] = ((p11, p12), (p12, p22))
        Kl[k] = (k1, k2)

    arrays = (np.array(xf), np.array(Pf), np.array(xp), np.array(Pp), np.array(Kl))
    _readonly(*arrays)
    return KalmanResult(x_filt=arrays[0], P_filt=arrays[1], x_pred=arrays[2], P_pred=arrays[3], gain=arrays[4])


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
    :math:`P_{k+1|k} = F P_{k|k} F^{\mathsf T} + Q_n`.

    Parameters
    ----------
    result : KalmanResult
        Output of :func:`kalman_filter` run with the same ``F, B, u, Qn``.
    F : ndarray, shape (2, 2)
    B : ndarray, shape (2, 1) or (2,)
    u : ndarray, shape (N,)
        The input sequence given to :func:`kalman_filter`.
    Qn : ndarray, shape (2, 2)
        The process-noise covariance used by the filter.

    Returns
    -------
    SmootherResult

    Raises
    ------
    SignalError
        ``u`` is not a finite 1-D array of length N.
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
    F_ = _matrix(F, (2, 2), "F")
    B_ = np.asarray(B, dtype=np.float64)
    if B_.shape not in ((2,), (2, 1)) or not np.all(np.isfinite(B_)):
        raise ParameterError(f"B must be finite with shape (2, 1) or (2,), got shape {B_.shape}")
    B_ = B_.reshape(2)
    Qn_ = _psd(Qn, "Qn")
    u_ = _signal(u, "u")
    xf, Pf, xp, Pp = result.x_filt, result.P_filt, result.x_pred, result.P_pred
    N = xf.shape[0]
    if u_.size != N:
        raise SignalError(f"u must have the filter's length N = {N}, got {u_.size}")

    # provenance check: the stored predictions must come from (F, B, u, Qn)
    if N > 1:
        xp_chk = xf[:-1] @ F_.T + np.outer(u_[:-1], B_)
        Pp_chk = np.einsum("ij,kjl,ml->kim", F_, Pf[:-1], F_) + Qn_
        x_scale = 1.0 + float(np.abs(xp[1:]).max())
        P_scale = 1.0 + float(np.abs(Pp[1:]).max())
        if np.abs(xp_chk - xp[1:]).max() > 1e-9 * x_scale or np.abs(Pp_chk - Pp[1:]).max() > 1e-9 * P_scale:
            raise ParameterError(
                "result was not produced by kalman_filter with these F, B, u and Qn "
                "(its predictions x_pred, P_pred do not match)"
            )

    # smoother gains C_k = P_{k|k} F' P_{k+1|k}^-1 do not depend on the backward
    # pass: compute them for all k at once (explicit 2x2 inverse, pinv if singular)
    G = Pf[:-1] @ F_.T  # P F'
    c11, c12, c22 = Pp[1:, 0, 0], Pp[1:, 0, 1], Pp[1:, 1, 1]
    det = c11 * c22 - c12 * c12
    Pinv = np.empty_like(Pp[1:])
    regular = np.abs(det) > 1e-14 * np.maximum(np.abs(c11 * c22), 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        Pinv[:, 0, 0] = c22 / det
        Pinv[:, 0, 1] = Pinv[:, 1, 0] = -c12 / det
        Pinv[:, 1, 1] = c11 / det
    if not np.all(regular):
        Pinv[~regular] = np.linalg.pinv(Pp[1:][~regular], hermitian=True)
    Cg = G @ Pinv  # C = P F' Pp^-1

    C11, C12, C21, C22 = (Cg[:, i, j].tolist() for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    xf1, xf2 = xf[:, 0].tolist(), xf[:, 1].tolist()
    xp1, xp2 = xp[:, 0].tolist(), xp[:, 1].tolist()
    pf11, pf12, pf22 = Pf[:, 0, 0].tolist(), Pf[:, 0, 1].tolist(), Pf[:, 1, 1].tolist()
    pp11, pp12, pp22 = Pp[:, 0, 0].tolist(), Pp[:, 0, 1].tolist(), Pp[:, 1, 1].tolist()
    xs = [None] * N
    Ps = [None] * N
    s1, s2 = xf1[N - 1], xf2[N - 1]
    s11, s12, s22 = pf11[N - 1], pf12[N - 1], pf22[N - 1]
    xs[N - 1] = (s1, s2)
    Ps[N - 1] = ((s11, s12), (s12, s22))
    for k in range(N - 2, -1, -1):
        g11, g12, g21, g22 = C11[k], C12[k], C21[k], C22[k]
        # x_s = x_f + C (x_s' - x_p')
        d1 = s1 - xp1[k + 1]
        d2 = s2 - xp2[k + 1]
        s1 = xf1[k] + g11 * d1 + g12 * d2
        s2 = xf2[k] + g21 * d1 + g22 * d2
        # P_s = P_f + C (P_s' - P_p') C'
        e11 = s11 - pp11[k + 1]
        e12 = s12 - pp12[k + 1]
        e22 = s22 - pp22[k + 1]
        t11 = g11 * e11 + g12 * e12
        t12 = g11 * e12 + g12 * e22
        t21 = g21 * e11 + g22 * e12
        t22 = g21 * e12 + g22 * e22
        s11 = pf11[k] + t11 * g11 + t12 * g12
        s12 = pf12[k] + t11 * g21 + t12 * g22
        s22 = pf22[k] + t21 * g21 + t22 * g22
        xs[k] = (s1, s2)
        Ps[k] = ((s11, s12), (s12, s22))
    x_s, P_s = np.array(xs), np.array(Ps)
    _readonly(x_s, P_s)
    return SmootherResult(x_smooth=x_s, P_smooth=P_s)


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
    :math:`(F, H)` is detectable and :math:`(F, Q_n^{1/2})` stabilizable.

    Parameters
    ----------
    F : ndarray, shape (2, 2)
    H : ndarray, shape (1, 2) or (2,)
    Qn : ndarray, shape (2, 2), symmetric PSD
    R : float, ``> 0``

    Returns
    -------
    ndarray, shape (2,)

    Raises
    ------
    ParameterError
        Bad shapes or values, or no stabilizing DARE solution.
    """
    F_ = _matrix(F, (2, 2), "F")
    H_ = np.asarray(H, dtype=np.float64)
    if H_.shape not in ((2,), (1, 2)) or not np.all(np.isfinite(H_)):
        raise ParameterError(f"H must be finite with shape (1, 2) or (2,), got shape {H_.shape}")
    H_ = H_.reshape(1, 2)
    Qn_ = _psd(Qn, "Qn")
    R_ = _real(R, "R")
    if R_ <= 0.0:
        raise ParameterError(f"R must be > 0, got {R!r}")
    try:
        P = scipy.linalg.solve_discrete_are(F_.T, H_.T, Qn_, np.array([[R_]]))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ParameterError(f"no stabilizing DARE solution for (F, H, Qn, R): {exc}") from None
    PHt = P @ H_.T
    return (PHt / (float((H_ @ PHt)[0, 0]) + R_)).ravel()


# --------------------------------------------------------------------------- #
# thin stateful class
# --------------------------------------------------------------------------- #
class KalmanFilter:
    r"""Stateful Kalman filter for use sample by sample (e.g. on hardware).

    A thin wrapper over :func:`kf_predict` and :func:`kf_update`. Running
    ``step(None, y[0])`` then ``step(u[k-1], y[k])`` for ``k = 1..N-1``
    reproduces :func:`kalman_filter` (to rounding).

    Parameters
    ----------
    F, B, H : ndarray
        Model (see :func:`actuator_two_state_model`).
    settings : KalmanSettings

    Attributes
    ----------
    x : ndarray, shape (2,)
        Current estimate (prior after :meth:`predict`, posterior after
        :meth:`update`).
    P : ndarray, shape (2, 2)
        Its covariance.
    K : ndarray, shape (2,)
        Gain of the last update (zeros before the first).
    """

    def __init__(self, F: np.ndarray, B: np.ndarray, H: np.ndarray, settings: KalmanSettings) -> None:
        if not isinstance(settings, KalmanSettings):
            raise ParameterError(f"settings must be a KalmanSettings, got {type(settings).__name__}")
        self.F, self.B, self.H = _model(F, B, H)
        self.settings = settings
        self._Qn = settings.Qn_array
        self.reset()

    def reset(self) -> None:
        """Return to the prior :math:`x_0, P_0` of the settings."""
        self.x = self.settings.x0_array
        self.P = self.settings.P0_array
        self.K = np.zeros(2)

    def predict(self, u: float) -> None:
        """Time update with the input ``u`` (V) applied since the last sample."""
        if isinstance(u, bool) or not isinstance(u, numbers.Real) or not math.isfinite(float(u)):
            raise SignalError(f"u must be a finite real command in V, got {u!r}")
        self.x, self.P = kf_predict(self.x, self.P, self.F, self.B, u, self._Qn)

    def update(self, y: float) -> np.ndarray:
        """Measurement update with ``y`` (mm); returns the posterior mean (a copy)."""
        if isinstance(y, bool) or not isinstance(y, numbers.Real) or not math.isfinite(float(y)):
            raise SignalError(f"y must be a finite real measurement, got {y!r}")
        self.x, self.P, self.K = kf_update(self.x, self.P, float(y), self.H, self.settings.R)
        return self.x.copy()

    def step(self, u_prev: float | None, y: float) -> np.ndarray:
        """Predict with ``u_prev`` (skip if None, i.e. at ``k = 0``), then update with ``y``."""
        if u_prev is not None:
            self.predict(u_prev)
        return self.update(y)


# --------------------------------------------------------------------------- #
# convenience
# --------------------------------------------------------------------------- #
def filter_trial(
    y: np.ndarray,
    u: np.ndarray,
    F: np.ndarray,
    B: np.ndarray,
    H: np.ndarray,
    settings: KalmanSettings,
    mode: Literal["kalman", "rts"] = "kalman",
) -> np.ndarray:
    r"""Estimated position (mm) over one trial: the first state component.

    ``mode="kalman"`` returns :math:`\hat x_{k|k}[0]` (causal, what runs
    online); ``mode="rts"`` returns the smoothed :math:`\hat x_{k|N-1}[0]`
    (non-causal, usable between ILC trials since the whole trial is known).

    Parameters
    ----------
    y, u : ndarray, shape (N,)
    F, B, H : ndarray
    settings : KalmanSettings
    mode : {"kalman", "rts"}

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
    res = kalman_filter(y, u, F, B, H, settings)
    if mode == "kalman":
        return np.array(res.x_filt[:, 0])
    sm = rts_smoother(res, F, B, u, settings.Qn_array)
    return np.array(sm.x_smooth[:, 0])
