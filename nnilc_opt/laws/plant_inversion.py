"""Plant-inversion ILC with a Q-filter (paper Eq. 5)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..errors import ParameterError
from ..filters import QFilter
from ..plant import DiscreteSS, Rig
from .base import Update, Workspace, check_weight, model_loop
from .linear import LinearUpdate, filter_update, pick_adjoint

__all__ = ["PlantInversionILC", "PlantInversionWorkspace", "StableInverse", "stable_inverse", "DEFAULT_Q_ORDER", "DEFAULT_Q_CUTOFF_HZ",
           "default_q"]

#: Order of the default Q-filter of :class:`PlantInversionILC` (zero-phase Butterworth).
DEFAULT_Q_ORDER = 4
#: Cut-off of the default Q-filter of :class:`PlantInversionILC`, Hz (the paper's 70 Hz design).
DEFAULT_Q_CUTOFF_HZ = 70.0


def default_q(ts: float) -> QFilter:
    """The default Q of :class:`PlantInversionILC`: 4th-order 70 Hz zero-phase Butterworth at ``ts``."""
    return QFilter.butterworth(DEFAULT_Q_ORDER, DEFAULT_Q_CUTOFF_HZ, ts, zero_phase=True)


@dataclass(eq=False)
class PlantInversionWorkspace(Workspace):
    """What :meth:`PlantInversionILC.prepare` builds: the stable inverse of the nominal G and the Q-filter
    that runs at the model's sampling time (``None``: no filter). The law keeps no trial-to-trial state."""

    inverse: Any = None
    q: QFilter | None = None


@dataclass(frozen=True, eq=False)
class StableInverse:
    """A stable, O(N) inverse of a SISO discrete system over a finite horizon.

    The system is factored as

    .. math::

        \\hat G(z) = K z^{-d} \\frac{B_s(z^{-1}) B_u(z^{-1}) B_c(z^{-1})}{A(z^{-1})},

    with ``d`` the relative degree, :math:`B_s` the zeros inside the unit circle
    (inverted causally), :math:`B_u` the zeros outside (inverted anticausally,
    i.e. by filtering the time-reversed signal, the stable inversion of
    Devasia, Chen and Paden, IEEE TAC 41(7), 1996), and, with ``method="zpetc"``,
    :math:`B_c` the zeros of modulus above ``zpetc_radius`` on the negative real
    side that are replaced by Tomizuka's zero-phase-error approximation
    :math:`B_c(z)/B_c(1)^2` (ASME JDSMC 109, 1987). The relative degree is
    removed by a ``d``-sample advance of the error (the last ``d`` samples of the
    advanced signal, which act only beyond the horizon, hold the edge value).

    For a minimum-phase model with ``method="stable"`` the result is the exact
    inverse of the shifted lifted matrix: ``G u = e`` holds on samples ``d..N-1``.
    The ZOH sampling zero of the voice-coil model sits at -0.980 (inside), so the
    exact causal inverse is stable but rings at the Nyquist frequency with decay
    0.98^k; the Q-filter removes that band.
    """

    d: int
    gain: float
    den: np.ndarray  # A(z^-1), monic
    b_stable: np.ndarray  # monic polynomial in z^-1 with roots inside
    b_unstable_rev: np.ndarray  # prod (1 - z^-1 / c_i) for the outside zeros c_i
    unstable_gain: float  # prod(-1 / c_i)
    n_unstable: int
    b_zpetc: np.ndarray  # monic polynomial of the zpetc zeros (in z^-1)
    edges: Literal["hold", "peer"] = "hold"

    def apply(self, e: np.ndarray) -> np.ndarray:
        """``u = Ĝ^{-1} e`` in O(N).

        ``edges="hold"``: the error is advanced by ``d`` first, its last ``d`` samples held at
        the edge value. ``edges="peer"`` (IterativeLearningControl2.jl's ``lsim_noncausal``):
        the filter runs on the unshifted error, its output is shifted left by ``d`` and its
        last ``d`` samples are left as they are.
        """
        import scipy.signal as sig  # lazy: scipy.signal costs ~0.5 s of import (docs/install.md)

        e = np.asarray(e, dtype=float)
        N = e.shape[-1]
        if self.edges == "peer":
            es = e
        else:
            es = np.empty_like(e)
            es[..., : N - self.d] = e[..., self.d:]
            # the last d samples act only beyond the horizon: hold the edge value (no artificial step)
            es[..., N - self.d:] = e[..., -1:]
        x = sig.lfilter(self.den, [1.0], es, axis=-1)
        x = sig.lfilter([1.0], self.b_stable, x, axis=-1)
        if self.n_unstable:
            m = self.n_unstable
            xr = sig.lfilter([1.0], self.b_unstable_rev, x[..., ::-1], axis=-1)[..., ::-1]
            # z^m advance
            y = np.zeros_like(xr)
            y[..., : N - m] = xr[..., m:]
            x = self.unstable_gain * y
        if self.b_zpetc.size > 1:
            # B_c(z) / B_c(1)^2: anticausal FIR (time-reversed causal filtering)
            bc = self.b_zpetc
            x = sig.lfilter(bc, [1.0], x[..., ::-1], axis=-1)[..., ::-1] / np.sum(bc) ** 2
        if self.edges == "peer" and self.d:
            x = x.copy()
            x[..., : N - self.d] = x[..., self.d:].copy()
        return x / self.gain

    def rapply(self, z: np.ndarray) -> np.ndarray:
        """The adjoint of :meth:`apply` (1-D signals), the chain in reverse with every filter transposed."""
        from .linear import advance_adjoint, anticausal_filter, causal_filter, delay

        x = np.asarray(z, float) / self.gain
        N = x.shape[-1]
        if self.edges == "peer" and self.d:
            # adjoint of "out[:N-d] = x[d:], out[N-d:] = x[N-d:]"
            xr = delay(x, self.d)
            xr[N - self.d:] += x[N - self.d:]
            x = xr
        if self.b_zpetc.size > 1:
            x = causal_filter(self.b_zpetc, [1.0], x) / np.sum(self.b_zpetc) ** 2
        if self.n_unstable:
            x = self.unstable_gain * delay(x, self.n_unstable)
            x = causal_filter([1.0], self.b_unstable_rev, x)
        x = anticausal_filter([1.0], self.b_stable, x)
        x = anticausal_filter(self.den, [1.0], x)
        return x if self.edges == "peer" else advance_adjoint(x, self.d, "hold")

    def frequency_response(self, freqs_hz, dt: float) -> np.ndarray:
        """Frequency response of the (noncausal) inverse at ``freqs_hz``."""
        w = 2 * np.pi * np.asarray(freqs_hz, float) * dt
        zi = np.exp(-1j * w)  # z^-1
        pv = lambda p: np.polyval(p[::-1], zi)  # polynomial in z^-1
        val = pv(self.den) / pv(self.b_stable) / self.gain * np.exp(1j * w * self.d)
        if self.n_unstable:
            z = np.exp(1j * w)
            val = val * self.unstable_gain * z ** self.n_unstable / np.polyval(self.b_unstable_rev[::-1], z)
        if self.b_zpetc.size > 1:
            z = np.exp(1j * w)
            val = val * np.polyval(self.b_zpetc[::-1], z) / np.sum(self.b_zpetc) ** 2
        return val


def stable_inverse(sys: DiscreteSS, method: Literal["stable", "zpetc"] = "stable", zpetc_radius: float = 0.9,
                   tol: float = 1e-9, edges: Literal["hold", "peer"] = "hold") -> StableInverse:
    """Factor ``sys`` and build its :class:`StableInverse` (see there for the method)."""
    import scipy.signal as sig  # lazy: scipy.signal costs ~0.5 s of import (docs/install.md)

    num, den = sig.ss2tf(sys.A, sys.B, sys.C, sys.D)
    num = np.atleast_2d(num)[0]
    # descending powers of z, equal length: num/den in z^-1 after dividing by z^n
    scale = np.max(np.abs(num))
    nz = np.flatnonzero(np.abs(num) > tol * scale)
    if nz.size == 0:
        raise ParameterError("model: the learned-signal-to-output map is zero; it cannot be inverted")
    d = int(nz[0])
    b = num[d:]
    K = b[0]
    b = b / K
    zeros = np.roots(b) if b.size > 1 else np.array([])
    den = den / den[0]
    zp = np.array([z for z in zeros if method == "zpetc" and abs(z) >= zpetc_radius and z.real < 0 and abs(z) < 1 + 1e-12])
    rest = [z for z in zeros if not any(np.isclose(z, zp))] if zp.size else list(zeros)
    # zeros on the unit circle (e.g. z = 1 from the PI integrator in the parallel loop P/(1+PC))
    # are inverted causally: over a finite horizon the resulting accumulator is exact and bounded.
    on_circle = lambda z: abs(abs(z) - 1.0) < 1e-6
    inside = np.array([z / abs(z) if on_circle(z) else z for z in rest if abs(z) < 1.0 or on_circle(z)])
    outside = np.array([z for z in rest if abs(z) >= 1.0 and not on_circle(z)])
    b_s = np.real(np.poly(inside)) if inside.size else np.array([1.0])
    b_c = np.real(np.poly(zp)) if zp.size else np.array([1.0])
    if outside.size:
        b_u_rev = np.real(np.poly(1.0 / outside))
        ug = float(np.real(np.prod(-1.0 / outside)))
        # K * prod(1 - c z^-1) = K * prod(-c) z^-m prod(1 - z / c): fold prod(-c) into the gain
    else:
        b_u_rev, ug = np.array([1.0]), 1.0
    if inside.size and np.iscomplexobj(b_s):
        b_s = np.real(b_s)
    return StableInverse(d=d, gain=float(K), den=np.asarray(den, float), b_stable=b_s, b_unstable_rev=b_u_rev,
                         unstable_gain=ug, n_unstable=int(outside.size), b_zpetc=b_c, edges=edges)


@dataclass(frozen=True, eq=False)
class PlantInversionILC:
    """Plant-inversion ILC with a Q-filter.

    .. math::

        u_{j+1} = Q\\left(u_j + \\beta\\, \\hat G^{-1} e_j\\right)

    (paper Eq. 5; Harte, Hätönen, Owens, IJC 78(8), 2005). :math:`\\hat G^{-1}` is
    the :class:`StableInverse` of the nominal lifted closed-loop map from learned
    signal to output (serial: :math:`T = PC/(1+PC)`; parallel: :math:`P/(1+PC)`).

    Convergence: with :math:`Q = 1`, monotonic in the 2-norm iff
    :math:`\\sup_\\omega |1/\\beta - \\hat G^{-1}G(e^{j\\omega})| < 1/\\beta` (paper Eq. 6);
    with :math:`Q`, :math:`\\sup_\\omega |Q(1 - \\beta \\hat G^{-1} G)| < 1`
    (frequency-domain sufficient condition, Bristow et al. 2006).

    Parameters
    ----------
    beta : float
        Learning gain, 0 < beta <= 2.
    q : QFilter, None or "default"
        Robustness filter (applied zero-phase if it says so); ``None`` means Q = 1
        (explicitly unfiltered). ``"default"`` (the default) is :func:`default_q` at the
        model's sampling time, a 4th-order 70 Hz zero-phase Butterworth: without a Q the
        inverse passes the sensor noise to the command through :math:`1/P`, and on the
        voice-coil rig (0.01 mm noise, 16-bit ADC) the converged command's noise alone has
        a standard deviation of 4.1 V against the ±1.5 V limits (``nnilc-opt check``'s
        noise analysis; simulated on the nonlinear rig the trial MSE grows from 7.4 to
        29.6 mm² in 25 trials, ``docs/stability.md``). With the 70 Hz Q it is 3.5 mV.
    inversion : {"stable", "zpetc"}
    zpetc_radius : float
    edges : {"hold", "peer"}
        How the relative degree ``d`` is removed at the ends of the horizon (see
        :meth:`StableInverse.apply`): ``"hold"`` (default) advances the error and holds its
        edge value; ``"peer"`` is IterativeLearningControl2.jl's convention (filter, then
        shift the output left by ``d``, last ``d`` samples as they are).
    """

    beta: float = 0.8
    q: QFilter | None | Literal["default"] = "default"
    inversion: Literal["stable", "zpetc"] = "stable"
    zpetc_radius: float = 0.9
    name: str = "plant-inversion"
    edges: Literal["hold", "peer"] = "hold"

    def __post_init__(self):
        check_weight("PlantInversionILC", "beta", self.beta, positive=True)
        if self.beta > 2:
            raise ParameterError(f"PlantInversionILC.beta: expected 0 < beta <= 2, got {self.beta}")
        if self.inversion not in ("stable", "zpetc"):
            raise ParameterError(f"PlantInversionILC.inversion: expected 'stable' or 'zpetc', got {self.inversion!r}")
        if not (self.q is None or isinstance(self.q, QFilter) or (isinstance(self.q, str) and self.q == "default")):
            raise ParameterError(f"PlantInversionILC.q: expected a QFilter, None or 'default', got {self.q!r}")
        if self.edges not in ("hold", "peer"):
            raise ParameterError(f"PlantInversionILC.edges: expected 'hold' or 'peer', got {self.edges!r}")

    def resolved_q(self, ts: float) -> QFilter | None:
        """The Q that runs at sampling time ``ts`` (:func:`default_q` for ``q="default"``)."""
        return default_q(ts) if isinstance(self.q, str) else self.q

    def prepare(self, model: Rig, N: int) -> Workspace:
        loop = model_loop(model, N)
        q = self.resolved_q(model.ts)
        if q is not None and abs(q.ts - model.ts) > 1e-12:
            from ..errors import SamplingTimeError

            raise SamplingTimeError(f"PlantInversionILC.q.ts: expected the model's ts = {model.ts}, got {q.ts}")
        inv = stable_inverse(loop.siso("y", "u"), self.inversion, self.zpetc_radius, edges=self.edges)
        return PlantInversionWorkspace(self, model, loop, inverse=inv, q=q)

    def learning_operator(self, ws: Workspace, e: np.ndarray) -> np.ndarray:
        """:math:`L e = \\beta \\hat G^{-1} e`."""
        return self.beta * ws.inverse.apply(e)

    def update(self, ws: Workspace, u: np.ndarray, e: np.ndarray, trial=None) -> Update:
        x = u + self.learning_operator(ws, e)
        return Update(ws.q.apply(x) if ws.q is not None else x)

    def linear_form(self, ws: Workspace) -> LinearUpdate:
        """:math:`u_{j+1} = Q(u_j + \\beta \\hat G^{-1} e_j)`: the law's own operators, the inverse's adjoint
        (verified by a dot-product test) and :math:`L(e^{j\\omega}) = \\beta \\hat G^{-1}(e^{j\\omega})`."""
        inv, dt, beta = ws.inverse, ws.loop.dt, float(self.beta)

        def apply(e):
            return self.learning_operator(ws, e)

        def rapply(z):
            return beta * inv.rapply(z)

        rapply = pick_adjoint(apply, {"own": rapply}, ws.N, "PlantInversionILC.learning_operator")

        def L_freq(f):
            return beta * inv.frequency_response(f, dt)

        causal = inv.n_unstable == 0 and inv.b_zpetc.size <= 1
        return filter_update(apply, ws.q, rapply=rapply, L_freq=L_freq, lead=inv.d, causal_L=causal, gain=beta,
                             gain_name="beta", name=self.name, inverse_based=True)
