r"""The lifted operators the check is made of: the law's update, the trial map and its Krylov tools.

* :func:`as_qfilter`, :func:`law_q`, :func:`law_update`, :func:`linear_workspace`: the Q-filter
  and the :class:`~nnilc_opt.laws.linear.LinearUpdate` :math:`u_{j+1} = A u_j + B e_j` of a law
  (the law's own ``linear_form``: the checker has no per-law code);
* :func:`trial_map` :math:`T = A - BG` (:math:`= Q(I - LG)`) matrix-free with its adjoint, and
  :func:`head_operator`, its leading block (the samples the learned signal reaches, see the
  package docstring on the relative degree);
* :func:`lanczos_svd` (largest singular values), :func:`arnoldi_ritz` (Ritz values) and
  :func:`lt_inverse_column` (inverse of a lower-triangular Toeplitz matrix): O(N log N) products,
  never an N x N matrix.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from scipy.sparse.linalg import LinearOperator

from ..errors import ParameterError, StabilityConfigError
from ..filters import QFilter
from ..laws.linear import LinearUpdate
from ..lifted import ToeplitzOperator
from ._common import check_ts

__all__ = ["as_qfilter", "law_q", "law_update", "linear_workspace", "lanczos_svd", "arnoldi_ritz", "trial_map",
           "head_operator", "lt_inverse_column"]


def as_qfilter(q: Any, ts: float, where: str = "q") -> QFilter | None:
    """A :class:`QFilter` from ``None``, a ``QFilter``, ``(b, a)`` or ``(b, a, zero_phase)``.

    Raw coefficients are in descending powers of z (paper Eq. 20 convention) and are
    applied zero-phase unless the third element says otherwise.

    Raises
    ------
    StabilityConfigError
        A Q with a pole on or outside the unit circle, an improper Q, malformed coefficients.
    SamplingTimeError
        A ``QFilter`` whose ``ts`` differs from ``ts``.
    """
    if q is None:
        return None
    if isinstance(q, QFilter):
        check_ts(f"{where}.ts", q.ts, ts)
        return q
    if isinstance(q, (tuple, list)) and len(q) in (2, 3):
        zp = bool(q[2]) if len(q) == 3 else True
        try:
            return QFilter(tuple(np.atleast_1d(np.asarray(q[0], float))), tuple(np.atleast_1d(np.asarray(q[1], float))),
                           ts, zero_phase=zp, name="coefficients")
        except StabilityConfigError as exc:
            raise StabilityConfigError(f"{where}: unstable Q-filter: {exc}") from None
        except (ParameterError, ValueError, TypeError) as exc:
            raise StabilityConfigError(f"{where}: invalid Q-filter coefficients: {exc}") from None
    raise StabilityConfigError(f"{where}: expected None, a QFilter, (b, a) or (b, a, zero_phase), got {type(q).__name__}")


def law_q(law, ws=None, ts: float | None = None):
    """The Q-filter a law runs: the prepared workspace's ``q`` if it has one, else ``law.resolved_q(ts)`` / ``law.q``."""
    if ws is not None and "q" in getattr(ws, "__dict__", {}):
        return ws.q
    if hasattr(law, "resolved_q"):
        return law.resolved_q(ts if ts is not None else ws.loop.dt)
    return getattr(law, "q", None)


def law_update(law, ws) -> LinearUpdate:
    """The :class:`LinearUpdate` of a prepared law: ``law.linear_form(ws)`` (what ``law.update`` does, without
    its affine terms). Every law owns its linear form (:mod:`nnilc_opt.laws.linear`); the checker has no
    per-law code, so a law defined anywhere (a test file) is checked as it is.

    Raises
    ------
    StabilityConfigError
        The law has no ``linear_form``, or it returns something else than a :class:`LinearUpdate`.
    """
    lf = getattr(law, "linear_form", None)
    if not callable(lf):
        raise StabilityConfigError(
            f"law: {type(law).__name__} has no linear_form(ws) -> LinearUpdate; the checker needs the law's linear "
            "form (its lifted trial-to-trial map, adjoint and frequency response, see nnilc_opt.laws.linear)")
    q = law_q(law, ws)
    if q is not None:
        check_ts(f"{type(law).__name__}.q.ts", q.ts, ws.loop.dt)
    upd = lf(ws)
    if not isinstance(upd, LinearUpdate):
        raise StabilityConfigError(f"{type(law).__name__}.linear_form: expected a LinearUpdate, got {type(upd).__name__}")
    return upd


def linear_workspace(law, model, N: int):
    """The workspace the law's linear form needs: ``law.linear_workspace(model, N)`` if it has one, else ``prepare``."""
    lw = getattr(law, "linear_workspace", None)
    return lw(model, N) if callable(lw) else law.prepare(model, N)


def lanczos_svd(op: LinearOperator, k: int = 1, *, m_max: int = 160, tol: float = 1e-9, seed: int = 0,
                check_every: int = 8) -> tuple[np.ndarray, np.ndarray, int]:
    r"""Largest singular values of a matrix-free operator by Golub-Kahan-Lanczos bidiagonalization.

    .. math::

        A V_m = U_m B_m, \qquad A^{\mathsf T} U_m = V_m B_m^{\mathsf T} + \beta_m v_{m+1} e_m^{\mathsf T},

    with full re-orthogonalization; the Ritz values (singular values of the bidiagonal
    :math:`B_m`) are lower bounds of the true ones and the residual of the Ritz triplet
    ``i`` is :math:`\beta_m |p_{m,i}|` (Golub and Van Loan, *Matrix Computations*, 4th ed.,
    Sec. 10.4). Stops when the top-``k`` residuals fall below ``tol * sigma_1``, when the
    top-``k`` values stagnate (relative change < 1e-13 over ``check_every`` steps: a
    cluster, whose value has converged even if its vectors have not), or at ``m_max``.
    Memory is :math:`O(m N)`.

    Returns
    -------
    s : ndarray, shape (k,)
        Ritz singular values, descending.
    residual : ndarray, shape (k,)
        Their residual norms.
    steps : int
        Number of bidiagonalization steps (each one ``matvec`` and one ``rmatvec``).
    """
    n_out, n_in = op.shape
    m_max = int(max(1, min(m_max, n_in, n_out)))
    k = int(max(1, min(k, m_max)))
    rng = np.random.default_rng(seed)
    V = np.zeros((m_max + 1, n_in))
    U = np.zeros((m_max, n_out))
    alpha = np.zeros(m_max)
    beta = np.zeros(m_max)
    v = rng.standard_normal(n_in)
    V[0] = v / np.linalg.norm(v)
    prev = None
    s = np.zeros(k)
    res = np.full(k, np.inf)
    m = 0
    for j in range(m_max):
        u = np.asarray(op.matvec(V[j]), float).reshape(-1)
        if j > 0:
            u -= beta[j - 1] * U[j - 1]
        for _ in range(2):
            u -= U[:j].T @ (U[:j] @ u)
        alpha[j] = np.linalg.norm(u)
        if alpha[j] <= 1e-300:
            m = j
            break
        U[j] = u / alpha[j]
        v = np.asarray(op.rmatvec(U[j]), float).reshape(-1) - alpha[j] * V[j]
        for _ in range(2):
            v -= V[: j + 1].T @ (V[: j + 1] @ v)
        beta[j] = np.linalg.norm(v)
        m = j + 1
        exhausted = beta[j] <= 1e-14 * max(alpha[: j + 1].max(), 1e-300)
        if not exhausted:
            V[j + 1] = v / beta[j]
        if exhausted or m % check_every == 0 or m == m_max:
            B = np.diag(alpha[:m]) + np.diag(beta[: m - 1], 1)
            P, sv, _ = np.linalg.svd(B)
            kk = min(k, m)
            s = sv[:kk]
            res = (0.0 if exhausted else beta[j]) * np.abs(P[-1, :kk])
            if exhausted or np.all(res <= tol * sv[0]):
                break
            if prev is not None and prev.size == kk and np.all(np.abs(s - prev) <= 1e-13 * sv[0]):
                break
            prev = s.copy()
    if m == 0:
        return np.zeros(k), np.zeros(k), 0
    if s.size < k:
        s = np.r_[s, np.zeros(k - s.size)]
        res = np.r_[res, np.zeros(k - res.size)]
    return s, res, m


def arnoldi_ritz(matvec: Callable, n: int, m: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    r"""Ritz values of an ``m``-step Arnoldi process (full re-orthogonalization) and their residuals.

    :math:`A V_m = V_m H_m + h_{m+1,m} v_{m+1} e_m^{\mathsf T}`; residual of the Ritz pair
    ``(θ_i, V_m y_i)`` is :math:`h_{m+1,m} |e_m^{\mathsf T} y_i|` (Saad, *Numerical Methods
    for Large Eigenvalue Problems*, 2nd ed., Sec. 6.2).
    """
    m = int(max(1, min(m, n)))
    rng = np.random.default_rng(seed)
    V = np.zeros((m + 1, n))
    H = np.zeros((m + 1, m))
    v = rng.standard_normal(n)
    V[0] = v / np.linalg.norm(v)
    mm = m
    for j in range(m):
        w = np.asarray(matvec(V[j]), float).reshape(-1)
        for _ in range(2):
            h = V[: j + 1] @ w
            w = w - V[: j + 1].T @ h
            H[: j + 1, j] += h
        H[j + 1, j] = np.linalg.norm(w)
        if H[j + 1, j] <= 1e-14 * max(np.abs(H[: j + 2, : j + 1]).max(), 1e-300):
            mm = j + 1
            break
        V[j + 1] = w / H[j + 1, j]
    lam, Y = np.linalg.eig(H[:mm, :mm])
    res = np.abs(H[mm, mm - 1]) * np.abs(Y[-1, :]) if mm < m or H[mm, mm - 1] > 0 else np.zeros(mm)
    return lam, res


def trial_map(G: ToeplitzOperator, upd: LinearUpdate) -> LinearOperator:
    r"""The matrix-free trial map :math:`T = A - B G` (:math:`= Q(I - LG)`) and its adjoint.

    ``matvec``: :math:`x \mapsto` ``upd.step(x, -G x)``; ``rmatvec``:
    :math:`y \mapsto A^{\mathsf T} y - G^{\mathsf T} B^{\mathsf T} y`.
    """
    N = G.N

    def mv(x):
        x = np.asarray(x, float).reshape(-1)
        return np.asarray(upd.step(x, -G.matvec(x)), float)

    def rmv(y):
        y = np.asarray(y, float).reshape(-1)
        a, b = upd.step_adjoint(y)
        return np.asarray(a, float) - G.rmatvec(b)

    return LinearOperator((N, N), matvec=mv, rmatvec=rmv, dtype=np.float64)


def head_operator(T: LinearOperator, n: int) -> LinearOperator:
    """:math:`P T P^{\\mathsf T}`: the leading ``n x n`` block."""
    N = T.shape[0]

    def mv(x):
        xx = np.zeros(N)
        xx[:n] = np.ravel(x)
        return T.matvec(xx)[:n]

    def rmv(y):
        yy = np.zeros(N)
        yy[:n] = np.ravel(y)
        return T.rmatvec(yy)[:n]

    return LinearOperator((n, n), matvec=mv, rmatvec=rmv, dtype=np.float64)


def lt_inverse_column(h: np.ndarray) -> np.ndarray:
    r"""First column ``c`` of the inverse of the lower-triangular Toeplitz matrix of ``h`` (``h[0] != 0``).

    Newton iteration on power series, :math:`c \leftarrow c\,(2 - h c) \bmod z^{2m}`,
    with FFT products: :math:`O(N \log N)`. ``T(h)^{-1} = T(c)``.
    """
    from scipy.signal import fftconvolve  # lazy: scipy.signal costs ~0.5 s of import (docs/install.md)

    n = h.size
    c = np.array([1.0 / h[0]])
    m = 1
    with np.errstate(all="ignore"):
        while m < n:
            m2 = min(2 * m, n)
            hc = fftconvolve(h[:m2], c)[:m2]
            c = 2.0 * np.r_[c, np.zeros(m2 - m)] - fftconvolve(c, hc)[:m2]
            m = m2
            if not np.all(np.isfinite(c)):
                return c
    return c
