"""Norm-optimal ILC (unconstrained): lifted closed form and O(N) Riccati solution."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.linalg as sla

from ..errors import ParameterError
from ..plant import DiscreteSS, Rig
from .base import Update, Workspace, check_weight, model_loop
from .linear import LinearUpdate, freqresp, noilc_solver

__all__ = ["NormOptimalILC", "NormOptimalWorkspace", "RiccatiGains", "riccati_gains", "riccati_solve"]


@dataclass(eq=False)
class NormOptimalWorkspace(Workspace):
    """What :meth:`NormOptimalILC.prepare` builds: the time-varying Riccati gains (``method="riccati"``) or
    the Cholesky factor of :math:`w_e G^T G + \\rho I` and the dense G (``method="lifted"``)."""

    gains: Any = None
    chol: Any = None
    Gd: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class RiccatiGains:
    """Time-varying LQ gains of the NOILC problem (depend only on the model and weights)."""

    K: np.ndarray  # (N, n) feedback rows
    Hinv: np.ndarray  # (N,) inverse input Hessians
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    we: float
    rho: float


def riccati_gains(sys: DiscreteSS, N: int, we: float, rho: float) -> RiccatiGains:
    """Backward Riccati recursion of :math:`\\min \\sum_k w_e (e_k - C x_k - D w_k)^2 + \\rho w_k^2`.

    .. math::

        H_k = w_e D^2 + \\rho + B^T P_{k+1} B,\\quad
        K_k = H_k^{-1}(w_e D C + B^T P_{k+1} A),\\quad
        P_k = w_e C^T C + A^T P_{k+1} A - K_k^T H_k K_k,\\quad P_N = 0.
    """
    A, B, C = sys.A, sys.B[:, 0], sys.C[0]
    D = float(sys.D[0, 0])
    n = A.shape[0]
    P = np.zeros((n, n))
    K = np.empty((N, n))
    Hinv = np.empty(N)
    CtC = we * np.outer(C, C)
    for k in range(N - 1, -1, -1):
        PB = P @ B
        H = we * D * D + rho + B @ PB
        Kk = (we * D * C + PB @ A) / H
        P = CtC + A.T @ P @ A - H * np.outer(Kk, Kk)
        P = 0.5 * (P + P.T)
        K[k] = Kk
        Hinv[k] = 1.0 / H
    return RiccatiGains(K, Hinv, A, B, C, D, we, rho)


def riccati_solve(g: RiccatiGains, e: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Minimizer ``w`` of :math:`\\sum_k w_e (e_k - y_k(w))^2 + \\rho w_k^2 + 2\\mu_k w_k` in O(N).

    Backward pass for the affine term :math:`s_k = w_e C^T e_k + A^T s_{k+1} + K_k^T q_k`,
    :math:`q_k = \\mu_k - w_e D e_k - B^T s_{k+1}`; forward pass
    :math:`w_k = -K_k x_k - H_k^{-1} q_k`, :math:`x_{k+1} = A x_k + B w_k` (Amann, Owens,
    Rogers, IEE Proc. D 143(2), 1996, in its between-trials form).
    """
    A, B, C, D, we = g.A, g.B, g.C, g.D, g.we
    N = e.shape[0]
    n = A.shape[0]
    At = A.T
    s = np.zeros(n)
    qs = np.empty(N)
    for k in range(N - 1, -1, -1):
        q = mu[k] - we * D * e[k] - B @ s
        qs[k] = q
        s = we * e[k] * C + At @ s + g.K[k] * q
    x = np.zeros(n)
    w = np.empty(N)
    for k in range(N):
        wk = -(g.K[k] @ x) - g.Hinv[k] * qs[k]
        w[k] = wk
        x = A @ x + B * wk
    return w


@dataclass(frozen=True, eq=False)
class NormOptimalILC:
    """Norm-optimal ILC (Amann, Owens, Rogers 1996).

    .. math::

        u_{j+1} = \\arg\\min_u \\; \\|e_{j+1}\\|^2_{W_e} + \\|u - u_j\\|^2_{W_{\\Delta u}} + \\|u\\|^2_{W_u},
        \\qquad e_{j+1} = e_j - G (u - u_j),

    with scalar weights :math:`W_e = w_e I` etc. Closed form:
    :math:`(w_e G^T G + (w_{\\Delta u} + w_u) I)\\,\\Delta = w_e G^T e_j - w_u u_j`.

    Convergence: for ``wu = 0`` the error norm is monotonically non-increasing for
    any model-exact linear plant, with rate
    :math:`\\|e_{j+1}\\| \\le \\|(I + (w_e/w_{\\Delta u}) G G^T)^{-1}\\| \\|e_j\\|`.

    Parameters
    ----------
    we, wdu, wu : float
        Weights on the error (mm⁻²), the change of the learned signal and its size.
    method : {"riccati", "lifted"}
        O(N) Riccati recursion or the dense lifted closed form (small N only).
    """

    we: float = 1.0
    wdu: float = 1e-4
    wu: float = 0.0
    method: Literal["riccati", "lifted"] = "riccati"
    name: str = "noilc"

    def __post_init__(self):
        check_weight("NormOptimalILC", "we", self.we, positive=True)
        check_weight("NormOptimalILC", "wdu", self.wdu)
        check_weight("NormOptimalILC", "wu", self.wu)
        if self.wdu + self.wu <= 0:
            raise ParameterError("NormOptimalILC.wdu: expected wdu + wu > 0 (the problem is otherwise singular)")
        if self.method not in ("riccati", "lifted"):
            raise ParameterError(f"NormOptimalILC.method: expected 'riccati' or 'lifted', got {self.method!r}")

    def prepare(self, model: Rig, N: int) -> Workspace:
        loop = model_loop(model, N)
        sys = loop.siso("y", "u")
        rho = self.wdu + self.wu
        if self.method == "lifted":
            if N > 3000:
                raise ParameterError(f"NormOptimalILC.method: 'lifted' builds an N×N matrix; use 'riccati' for N = {N} > 3000")
            Gd = loop.G.dense()
            M = self.we * Gd.T @ Gd + rho * np.eye(N)
            return NormOptimalWorkspace(self, model, loop, chol=sla.cho_factor(M), Gd=Gd)
        return NormOptimalWorkspace(self, model, loop, gains=riccati_gains(sys, N, self.we, rho))

    def delta(self, ws: Workspace, u: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The optimal change :math:`\\Delta = u_{j+1} - u_j`."""
        if self.method == "lifted":
            return sla.cho_solve(ws.chol, self.we * ws.Gd.T @ e - self.wu * u)
        return riccati_solve(ws.gains, e, self.wu * u)

    def update(self, ws: Workspace, u: np.ndarray, e: np.ndarray, trial=None) -> Update:
        return Update(u + self.delta(ws, u, e))

    def linear_form(self, ws: Workspace) -> LinearUpdate:
        r"""The update :math:`u_{j+1} = u_j + (w_e G^T G + \rho I)^{-1}(w_e G^T e_j - w_u u_j)` through the
        banded direct solver :func:`~nnilc_opt.laws.linear.noilc_solver`, verified against the law's own
        :meth:`delta` on a seeded random pair (relative 1e-7); :math:`A(e^{j\omega}) = (w_e|G|^2 + w_{\Delta u})/
        (w_e|G|^2 + \rho)`, :math:`L = w_e \bar G/(w_e |G|^2 + w_{\Delta u})`."""
        from ..errors import SolverError

        we, wdu, wu = float(self.we), float(self.wdu), float(self.wu)
        rho = wdu + wu
        N = ws.N
        Gm = ws.loop.G
        sysm = ws.loop.siso("y", "u")
        fast = noilc_solver(sysm, N, we, rho)
        rng = np.random.default_rng(7)
        u0, e0 = rng.standard_normal(N), rng.standard_normal(N)
        ref = self.delta(ws, u0, e0)
        got = fast(we * Gm.rmatvec(e0) - wu * u0)
        err = np.linalg.norm(got - ref) / max(np.linalg.norm(ref), 1e-300)
        if err > 1e-7:
            raise SolverError(f"NormOptimalILC.delta: the law's update does not match (we G'G + rho I)^-1 (we G'e - wu u) "
                              f"(relative mismatch {err:.2e}); the law's implementation changed")

        def step(u, e):
            # u + delta(u, e) of the law, through the verified banded solver (the law's Riccati loop is O(N) in Python)
            return np.asarray(u, float) + fast(we * Gm.rmatvec(e) - wu * np.asarray(u, float))

        def step_adjoint(y):
            z = fast(y)
            return np.asarray(y, float) - wu * z, we * Gm.matvec(z)

        def A_freq(f):
            g2 = np.abs(freqresp(sysm, f)) ** 2
            return ((we * g2 + wdu) / (we * g2 + rho)).astype(complex)

        def L_freq(f):
            g = freqresp(sysm, f)
            if wdu > 0:
                return we * np.conj(g) / (we * np.abs(g) ** 2 + wdu)
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(g == 0, 0.0, 1.0 / g)

        return LinearUpdate(step, step_adjoint, A_freq, L_freq, 0, False, False, None, "", None, self.name,
                            noilc=(we, wdu, wu), notes=(f"norm-optimal update verified against the law's own delta "
                                                        f"(relative mismatch {err:.1e})",))
