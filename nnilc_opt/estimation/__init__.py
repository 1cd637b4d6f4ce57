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

Layout (filterpy style): :mod:`~nnilc_opt.estimation.models` (the rig's models),
:mod:`~nnilc_opt.estimation.settings` (noise covariances, prior, results), a functional core in
:mod:`~nnilc_opt.estimation.kalman` (:func:`kf_predict`, :func:`kf_update`,
:func:`kalman_filter`, :func:`rts_smoother`) over the data-independent gain schedules of
:mod:`~nnilc_opt.estimation.gains` (:func:`steady_state_gain`), and a thin stateful
:class:`KalmanFilter` on top for use between samples on hardware
(:mod:`~nnilc_opt.estimation.online`); input checks in :mod:`~nnilc_opt.estimation.checks`.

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

from .gains import steady_state_gain
from .kalman import kalman_filter, kf_predict, kf_update, rts_smoother
from .models import actuator_disturbance_model, actuator_two_state_model
from .online import KalmanFilter, estimate_states, filter_trial
from .settings import KalmanResult, KalmanSettings, SmootherResult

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
