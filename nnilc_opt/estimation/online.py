"""The stateful :class:`KalmanFilter` (sample by sample, e.g. on hardware) and the one-trial conveniences
:func:`estimate_states` and :func:`filter_trial`."""

from __future__ import annotations

import math
import numbers
from typing import Literal

import numpy as np

from ..errors import ParameterError, SignalError
from .checks import Gain, check_model
from .kalman import kalman_filter, kf_predict, kf_update, rts_smoother
from .settings import KalmanSettings

__all__ = ["KalmanFilter", "estimate_states", "filter_trial"]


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
        self.F, self.B, self.H = check_model(F, B, H, n=settings.n)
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
