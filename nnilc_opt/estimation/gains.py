"""The data-independent part of the filter: covariance and gain schedules, the DARE gain, the modal recursion.

The covariances and gains do not depend on the data. They are computed once per (model,
settings, N) (cached) and, with ``gain="time-varying"``, followed sample by sample only until
they reach the DARE solution to :data:`CONVERGED_RTOL` (relative); from there on the filter and
the smoother are linear time-invariant recursions run as first-order modal recursions
(:func:`modal_recursion`, :func:`scipy.signal.lfilter`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

from ..errors import ParameterError
from .checks import check_psd, check_real, check_square

__all__ = ["CONVERGED_RTOL", "MODAL_COND_MAX", "dare", "joseph", "smoother_gains", "GainSchedule", "gain_schedule", "smoother_covariances", "modal_recursion", "steady_state_gain"]


#: Relative distance to the DARE solution below which the time-varying gains are taken as converged.
CONVERGED_RTOL = 1e-12


#: Largest condition number of the eigenvector matrix for the modal (lfilter) recursion.
MODAL_COND_MAX = 1e6


def dare(F: np.ndarray, H: np.ndarray, Qn: np.ndarray, R: float) -> np.ndarray | None:
    """Stabilizing a-priori DARE solution, or None when there is none."""
    try:
        P = scipy.linalg.solve_discrete_are(F.T, H.reshape(-1, 1), Qn, np.array([[R]]))
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not np.all(np.isfinite(P)):
        return None
    return 0.5 * (P + P.T)


def joseph(P: np.ndarray, H: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray]:
    """(gain, posterior covariance) of a prior covariance P (one scalar measurement)."""
    PH = P @ H
    K = PH / (float(H @ PH) + R)
    I_KH = np.eye(H.size) - np.outer(K, H)
    Pf = I_KH @ P @ I_KH.T + R * np.outer(K, K)
    return K, 0.5 * (Pf + Pf.T)


def smoother_gains(Pf: np.ndarray, Pp_next: np.ndarray, F: np.ndarray) -> np.ndarray:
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
class GainSchedule:
    Pp: np.ndarray  # (N, n, n)
    Pf: np.ndarray  # (N, n, n)
    K: np.ndarray  # (N, n)
    kc: int  # gains constant for k >= kc


_SCHEDULES: dict = {}


_SCHEDULES_MAX = 32


def gain_schedule(F: np.ndarray, H: np.ndarray, Qn: np.ndarray, R: float, P0: np.ndarray, N: int, gain: str) -> GainSchedule:
    """The Kalman gain and covariance sequence of (F, H, Qn, R, P0) over N samples (cached by value)."""
    key = (F.tobytes(), F.shape, H.tobytes(), Qn.tobytes(), float(R), P0.tobytes(), int(N), gain)
    hit = _SCHEDULES.get(key)
    if hit is not None:
        return hit
    n = F.shape[0]
    P_ss = dare(F, H, Qn, R)
    if gain == "steady-state" and P_ss is None:
        raise ParameterError("gain='steady-state': no stabilizing DARE solution for (F, H, Qn, R) "
                             "(the model is not detectable or the noise does not excite every unstable mode)")
    Pp = np.empty((N, n, n))
    Pf = np.empty((N, n, n))
    K = np.empty((N, n))
    if P_ss is not None:
        K_ss, Pf_ss = joseph(P_ss, H, R)
        tol = CONVERGED_RTOL * max(float(np.abs(P_ss).max()), 1e-300)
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
        K[k], Pf[k] = joseph(P, H, R)
    if kc < N:
        Pp[kc:], K[kc:], Pf[kc:] = P_ss, K_ss, Pf_ss
    out = GainSchedule(Pp=Pp, Pf=Pf, K=K, kc=kc)
    for a in (Pp, Pf, K):
        a.setflags(write=False)
    if len(_SCHEDULES) >= _SCHEDULES_MAX:
        _SCHEDULES.pop(next(iter(_SCHEDULES)))
    _SCHEDULES[key] = out
    return out


_SMOOTHER_COV: dict = {}


def smoother_covariances(F: np.ndarray, Qn: np.ndarray, Pf: np.ndarray, Pp: np.ndarray, kc: int):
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
        C[:lo] = smoother_gains(Pf[:lo], Pp[1:lo + 1], F)
    if lo < N - 1:
        C[lo:] = smoother_gains(Pf[lo:lo + 1], Pp[lo + 1:lo + 2], F)[0]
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
    tol = None if Ps_ss is None else CONVERGED_RTOL * max(float(np.abs(Ps_ss).max()), 1e-300)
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


def modal_recursion(A: np.ndarray, W: np.ndarray, s_prev: np.ndarray) -> np.ndarray:
    r"""The LTI recursion :math:`s_i = A s_{i-1} + W_i` (i = 0..L-1) from :math:`s_{-1}` = ``s_prev``.

    Run as n first-order modal recursions with :func:`scipy.signal.lfilter`
    when the eigenvector matrix of A is well conditioned, else sample by sample.
    """
    L, n = W.shape
    if L == 0:
        return np.empty((0, n))
    lam, V = np.linalg.eig(A)
    if np.isfinite(np.linalg.cond(V)) and np.linalg.cond(V) < MODAL_COND_MAX:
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
    F_ = check_square(F, "F")
    n = F_.shape[0]
    H_ = np.asarray(H, dtype=np.float64)
    if H_.shape not in ((n,), (1, n)) or not np.all(np.isfinite(H_)):
        raise ParameterError(f"H must be finite with shape (1, {n}) or ({n},), got shape {H_.shape}")
    H_ = H_.reshape(n)
    Qn_ = check_psd(Qn, "Qn", n)
    R_ = check_real(R, "R")
    if R_ <= 0.0:
        raise ParameterError(f"R must be > 0, got {R!r}")
    P = dare(F_, H_, Qn_, R_)
    if P is None:
        raise ParameterError("no stabilizing DARE solution for (F, H, Qn, R)")
    return joseph(P, H_, R_)[0]
