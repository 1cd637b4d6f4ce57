"""The functional core: :func:`kf_predict`, :func:`kf_update`, :func:`kalman_filter`, :func:`rts_smoother`.

Kalman (1960) with the Joseph-form covariance update (Bucy and Joseph, 1968), Rauch-Tung-Striebel
smoothing (1965); the references are listed in :mod:`nnilc_opt.estimation`.
"""

from __future__ import annotations


import numpy as np

from ..errors import ParameterError, SignalError
from .checks import Gain, check_gain_mode, check_inputs, check_matrix, check_model, check_psd, check_signal, make_readonly
from .gains import gain_schedule, modal_recursion, smoother_covariances
from .settings import KalmanResult, KalmanSettings, SmootherResult

__all__ = ["kf_predict", "kf_update", "kalman_filter", "rts_smoother"]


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
    y = check_signal(y, "y")
    if not isinstance(settings, KalmanSettings):
        raise ParameterError(f"settings must be a KalmanSettings, got {type(settings).__name__}")
    gain = check_gain_mode(gain)
    F, B, H = check_model(F, B, H, n=settings.n)  # the settings' size: "F must have shape (n, n)"
    n = F.shape[0]
    U = check_inputs(u, y.size, B.shape[1])
    N = y.size
    sch = gain_schedule(F, H, settings.Qn_array, settings.R, settings.P0_array, N, gain)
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
            xf[start:] = modal_recursion(I_KH @ F, W, xf[start - 1])
            xp[start:] = xf[start - 1:N - 1] @ F.T + Bu[start - 1:N - 1]
    make_readonly(xf, xp)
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
    F_ = check_matrix(F, (n, n), "F")
    B_ = np.asarray(B, dtype=np.float64)
    if B_.shape == (n,):
        B_ = B_.reshape(n, 1)
    if B_.ndim != 2 or B_.shape[0] != n or not np.all(np.isfinite(B_)):
        raise ParameterError(f"B must be finite with shape ({n}, m) or ({n},), got shape {B_.shape}")
    Qn_ = check_psd(Qn, "Qn", n)
    try:
        U = check_inputs(u, N, B_.shape[1])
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
    C, Ps = smoother_covariances(F_, Qn_, Pf, Pp, kc)
    # means
    xs = np.empty((N, n))
    xs[N - 1] = xf[N - 1]
    lo = min(kc, N - 1)
    if lo < N - 1:
        Cs = C[-1]
        # x_s,k = C x_s,k+1 + (x_f,k - C x_p,k+1), k = N-2 .. lo, run backwards
        W = (xf[lo:N - 1] - xp[lo + 1:N] @ Cs.T)[::-1]
        xs[lo:N - 1] = modal_recursion(Cs, W, xs[N - 1])[::-1]
    for k in range(lo - 1, -1, -1):
        xs[k] = xf[k] + C[k] @ (xs[k + 1] - xp[k + 1])
    make_readonly(xs, Ps)
    return SmootherResult(x_smooth=xs, P_smooth=Ps)
