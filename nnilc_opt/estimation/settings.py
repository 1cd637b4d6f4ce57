"""Settings and results of the Kalman filter and the RTS smoother (frozen, validated, read-only arrays)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError
from .checks import check_matrix, check_psd

__all__ = ["KalmanSettings", "KalmanResult", "SmootherResult"]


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
        Qn = check_psd(self.Qn, "Qn")
        n = Qn.shape[0]
        P0 = np.zeros((n, n)) if self.P0 is None else check_psd(self.P0, "P0", n)
        x0 = np.zeros(n) if self.x0 is None else check_matrix(self.x0, (n,), "x0")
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
