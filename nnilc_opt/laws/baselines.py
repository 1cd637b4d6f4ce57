"""Baseline ILC laws for comparison: P-/PD-type (Arimoto) and gradient ILC."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..filters import QFilter
from ..plant import Rig
from .base import Update, Workspace, check_weight, model_loop
from .linear import LinearUpdate, advance_adjoint, filter_update, freqresp, pick_adjoint

__all__ = ["PDTypeILC", "GradientILC", "PDTypeWorkspace", "GradientWorkspace"]


@dataclass(eq=False)
class PDTypeWorkspace(Workspace):
    """What :meth:`PDTypeILC.prepare` builds: the relative degree ``d`` (samples), the Q-filter at the model's
    sampling time and the resolved proportional gain ``kp``."""

    d: int = 1
    q: Any = None
    kp: float = 0.0


@dataclass(eq=False)
class GradientWorkspace(Workspace):
    """What :meth:`GradientILC.prepare` builds: the step ``beta`` and :math:`\\|G\\|_2` (``g_norm``)."""

    beta: float = 0.0
    g_norm: float = 0.0


@dataclass(frozen=True, eq=False)
class PDTypeILC:
    """P-/PD-type ILC (Arimoto, Kawamura, Miyazaki, J. Robotic Systems 1(2), 1984).

    .. math::

        u_{j+1}(k) = Q\\big(u_j(k) + k_p\\, e_j(k+d) + k_d\\,(e_j(k+d) - e_j(k+d-1))\\big),

    with ``d`` the relative degree of the nominal model (the time shift of the
    causal learning operator). ``kd = 0`` is P-type. Asymptotic convergence iff
    :math:`|1 - (k_p + k_d) h_d| < 1` (first nonzero Markov parameter :math:`h_d`);
    monotonic convergence needs the frequency condition of the stability check.

    Defaults. Without a Q-filter the P-type law diverges slowly on the shipped rigs
    (measured, 30 trials of the 20 mm 0.5 Hz sine: voice coil MSE 0.125 -> 0.232 mm²
    after trial 9; EMPS 1.8e-4 -> 0.057 mm² with the requested command reaching 325 V),
    so ``q="default"`` is a 4th-order 10 Hz zero-phase Butterworth (voice coil
    7.4 -> 0.027 mm² in 40 trials, EMPS converged at 5.1e-4 mm²); ``q=None`` is
    explicitly unfiltered. ``kp=None`` is 0.5 (mm/mm) in the serial architecture; in
    the parallel one ``kp`` is in V/mm and has no rig-independent default, so it must
    be given.
    """

    kp: float | None = None
    kd: float = 0.0
    q: QFilter | None | str = "default"
    name: str = "pd-type"

    def __post_init__(self):
        if self.kp is not None:
            check_weight("PDTypeILC", "kp", self.kp)
        check_weight("PDTypeILC", "kd", self.kd)
        if (0.5 if self.kp is None else self.kp) + self.kd <= 0:
            raise ParameterError("PDTypeILC.kp: expected kp + kd > 0")
        if not (self.q is None or isinstance(self.q, QFilter) or self.q == "default"):
            raise ParameterError(f"PDTypeILC.q: expected a QFilter, None or 'default', got {self.q!r}")

    def resolved_q(self, ts: float) -> QFilter | None:
        """The Q that runs at sampling time ``ts`` (4th-order 10 Hz zero-phase Butterworth for ``"default"``)."""
        return QFilter.butterworth(4, 10.0, ts, zero_phase=True) if isinstance(self.q, str) else self.q

    def resolved_kp(self, model: Rig) -> float:
        if self.kp is not None:
            return float(self.kp)
        if model.architecture != "serial":
            raise ParameterError("PDTypeILC.kp: no default in the parallel architecture (kp is in V/mm there); "
                                 "set it, e.g. 0.5 x the controller's proportional gain (0.06 V/mm on the voice coil)")
        return 0.5

    def prepare(self, model: Rig, N: int) -> Workspace:
        loop = model_loop(model, N)
        q = self.resolved_q(model.ts)
        if q is not None and abs(q.ts - model.ts) > 1e-12:
            from ..errors import SamplingTimeError

            raise SamplingTimeError(f"PDTypeILC.q.ts: expected the model's ts = {model.ts}, got {q.ts}")
        return PDTypeWorkspace(self, model, loop, d=loop.relative_degree(1e-12), q=q, kp=self.resolved_kp(model))

    def learning_operator(self, ws: Workspace, e: np.ndarray) -> np.ndarray:
        d = ws.d
        es = np.zeros_like(e)
        es[: e.size - d] = e[d:]
        de = np.diff(es, prepend=0.0)
        return ws.kp * es + self.kd * de

    def update(self, ws: Workspace, u: np.ndarray, e: np.ndarray, trial=None) -> Update:
        x = u + self.learning_operator(ws, e)
        return Update(ws.q.apply(x) if ws.q is not None else x)

    def linear_form(self, ws: Workspace) -> LinearUpdate:
        """:math:`u_{j+1} = Q(u_j + L e_j)` with :math:`L = (k_p + k_d(1 - z^{-1})) z^{d}`; the adjoint
        :math:`L^T = A_d^T((k_p + k_d) - k_d S^T)` is verified by a dot-product test."""
        kp, kd, d, dt = float(ws.kp), float(self.kd), int(ws.d), ws.loop.dt

        def apply(e):
            return self.learning_operator(ws, e)

        def rapply(z):
            z = np.asarray(z, float)
            st = np.zeros_like(z)
            st[:-1] = z[1:]
            return advance_adjoint((kp + kd) * z - kd * st, d, "zero")

        rapply = pick_adjoint(apply, {"own": rapply}, ws.N, "PDTypeILC.learning_operator")

        def L_freq(f):
            w = 2 * np.pi * np.asarray(f, float) * dt
            return (kp + kd * (1 - np.exp(-1j * w))) * np.exp(1j * w * d)

        return filter_update(apply, ws.q, rapply=rapply, L_freq=L_freq, lead=d, causal_L=True, gain=1.0,
                             gain_name="pd-gain-scale", name=self.name)


@dataclass(frozen=True, eq=False)
class GradientILC:
    """Steepest-descent (gradient) ILC (Owens, Hätönen, Daley, IJRNC 19, 2009).

    .. math::

        u_{j+1} = u_j + \\beta\\, G^T e_j ,

    monotonic on the nominal plant for :math:`0 < \\beta < 2/\\|G\\|^2`. With
    ``beta=None`` the step is :math:`\\beta = \\gamma / \\|G\\|_2^2` with
    ``gamma`` in (0, 2), :math:`\\|G\\|_2` computed once by ``svds`` on the
    FFT operator.
    """

    beta: float | None = None
    gamma: float = 1.0
    name: str = "gradient"

    def __post_init__(self):
        if self.beta is not None:
            check_weight("GradientILC", "beta", self.beta, positive=True)
        if not (0 < self.gamma < 2):
            raise ParameterError(f"GradientILC.gamma: expected 0 < gamma < 2, got {self.gamma}")

    def prepare(self, model: Rig, N: int) -> Workspace:
        from scipy.sparse.linalg import svds

        loop = model_loop(model, N)
        s = svds(loop.G, k=1, return_singular_vectors=False, random_state=0)[0]
        beta = self.beta if self.beta is not None else self.gamma / s ** 2
        return GradientWorkspace(self, model, loop, beta=beta, g_norm=float(s))

    def update(self, ws: Workspace, u: np.ndarray, e: np.ndarray, trial=None) -> Update:
        return Update(u + ws.beta * (ws.loop.G.T @ e))

    def linear_form(self, ws: Workspace) -> LinearUpdate:
        """:math:`u_{j+1} = u_j + \\beta G^T e_j`: :math:`L = \\beta G^T`, adjoint :math:`\\beta G`,
        :math:`L(e^{j\\omega}) = \\beta \\overline{G(e^{j\\omega})}`."""
        beta, Gm, sysm = float(ws.beta), ws.loop.G, ws.loop.siso("y", "u")

        def apply(e):
            return beta * Gm.rmatvec(e)

        def rapply(z):
            return beta * Gm.matvec(z)

        def L_freq(f):
            return beta * np.conj(freqresp(sysm, f))

        return filter_update(apply, None, rapply=rapply, L_freq=L_freq, lead=0, causal_L=False, gain=beta,
                             gain_name="beta", name=self.name)
