"""The rig model: actuator, controller, sensor, limits and their linear closed loop.

The actuator is paper Eq. 15,

.. math::

    \\frac{X(s)}{V(s)} = \\frac{K_t K_a}{M s^2 + C s + K_s},

in SI units (``x`` in m, ``v`` in V), discretized by zero-order hold at
``ts = 1 ms``. Signals outside the physics are in mm (see :mod:`nnilc_opt.signals`),
so the discrete plant maps V to mm.

The controller is a two-degree-of-freedom discrete LTI system

.. math::

    x_c[k+1] = A_c x_c[k] + B_r r[k] + B_y y[k], \\qquad
    v[k] = C_c x_c[k] + D_r r[k] + D_y y[k],

which covers the paper's PI (Eq. 17, :math:`C(z) = 0.12 + 0.5\\cdot 10^{-3}/(z-1)`
on the position error in mm) and the EMPS cascade controller. The
learned signal enters either the reference (*serial*, paper Eq. 7-9) or the
command (*parallel*). The limit applies to the total command ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal

import numpy as np

from .errors import ParameterError, SamplingTimeError
from .friction import FrictionModel, LuGreFriction, NoFriction, StaticFriction, diagnose, friction_preset
from .validation import real

__all__ = [
    "Actuator",
    "LinearPlant",
    "Controller",
    "Sensor",
    "Rig",
    "DiscreteSS",
    "closed_loop",
    "preset_controller",
    "rig_preset",
    "RIG_PRESETS",
]

Architecture = Literal["serial", "parallel"]


def freqresp(sys, freqs_hz: np.ndarray) -> np.ndarray:
    r"""Frequency response :math:`C (zI - A)^{-1} B + D`, :math:`z = e^{j 2\pi f t_s}`, of a SISO discrete system.

    ``sys`` is anything with ``A, B, C, D, dt`` (a :class:`DiscreteSS`); first input and output;
    ``freqs_hz`` in Hz; one batched solve. The one frequency response of the package (the laws'
    ``L_freq``, :meth:`nnilc_opt.systems.ILCProblem.freqresp_hz`, the stability check).
    """
    f = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
    z = np.exp(2j * np.pi * f * sys.dt)
    n = sys.A.shape[0]
    if n == 0:
        return np.full(f.shape, complex(sys.D[0, 0]))
    M = z[:, None, None] * np.eye(n)[None] - sys.A[None].astype(complex)
    X = np.linalg.solve(M, np.broadcast_to(sys.B[:, :1].astype(complex), (f.size, n, 1)))
    return (sys.C[:1] @ X)[:, 0, 0] + sys.D[0, 0]


@dataclass(frozen=True)
class DiscreteSS:
    """A discrete-time LTI system ``x+ = A x + B u``, ``y = C x + D u`` (plain data)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    def __post_init__(self):
        for n in ("A", "B", "C", "D"):
            object.__setattr__(self, n, np.atleast_2d(np.asarray(getattr(self, n), dtype=float)))
        nx = self.A.shape[0]
        if self.A.shape != (nx, nx) or self.B.shape[0] != nx or self.C.shape[1] != nx:
            raise ParameterError(f"DiscreteSS: inconsistent shapes A{self.A.shape} B{self.B.shape} C{self.C.shape}")
        if self.D.shape != (self.C.shape[0], self.B.shape[1]):
            raise ParameterError(f"DiscreteSS.D: expected shape {(self.C.shape[0], self.B.shape[1])}, got {self.D.shape}")
        real("DiscreteSS.dt", self.dt, lo=0.0, lo_open=True)

    @property
    def nx(self) -> int:
        return self.A.shape[0]

    def siso(self, out: int, inp: int) -> "DiscreteSS":
        """The single-input single-output subsystem from input ``inp`` to output ``out``."""
        return DiscreteSS(self.A, self.B[:, [inp]], self.C[[out], :], self.D[[out]][:, [inp]], self.dt)

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def dc_gain(self) -> np.ndarray:
        return self.C @ np.linalg.solve(np.eye(self.nx) - self.A, self.B) + self.D

    def freqresp(self, freqs_hz) -> np.ndarray:
        """Frequency response of a SISO system at ``freqs_hz`` (complex array; :func:`freqresp`)."""
        return freqresp(self, freqs_hz)

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Time-domain simulation from rest; ``u`` is (N,) or (N, m); returns (N, p)."""
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            u = u[:, None]
        x = np.zeros(self.nx)
        y = np.empty((u.shape[0], self.C.shape[0]))
        A, B, C, D = self.A, self.B, self.C, self.D
        for k in range(u.shape[0]):
            y[k] = C @ x + D @ u[k]
            x = A @ x + B @ u[k]
        return y


def tf_to_ss(num, den, dt: float, where: str = "series") -> DiscreteSS:
    """A proper discrete transfer function in ``z`` (descending powers) as a :class:`DiscreteSS`
    (controllable canonical form)."""
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    if num.ndim != 1 or den.ndim != 1 or not den.size or not np.all(np.isfinite(num)) or not np.all(np.isfinite(den)):
        raise ParameterError(f"{where}: expected finite 1-D num and den coefficient lists")
    if den[0] == 0.0:
        raise ParameterError(f"{where}.den: the leading coefficient must be non-zero, got {den.tolist()}")
    if num.size > den.size:
        raise ParameterError(f"{where}: improper transfer function (num of degree {num.size - 1} > den of degree "
                             f"{den.size - 1}); a physical element is proper")
    num, den = num / den[0], den / den[0]
    n = den.size - 1
    num = np.r_[np.zeros(den.size - num.size), num]
    if n == 0:
        return DiscreteSS(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), [[num[0]]], dt)
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    d0 = num[0]
    C = (num[1:] - d0 * den[1:])[None, :]
    return DiscreteSS(A, B, C, [[d0]], dt)


def series_ss(first: DiscreteSS, second: DiscreteSS) -> DiscreteSS:
    """``second`` after ``first`` (SISO): ``y = second(first(u))``."""
    A1, B1, C1, D1 = first.A, first.B, first.C, first.D
    A2, B2, C2, D2 = second.A, second.B, second.C, second.D
    n1, n2 = A1.shape[0], A2.shape[0]
    A = np.block([[A1, np.zeros((n1, n2))], [B2 @ C1, A2]])
    B = np.vstack([B1, B2 @ D1])
    C = np.hstack([D2 @ C1, C2])
    return DiscreteSS(A, B, C, D2 @ D1, first.dt)


def delay_ss(d: int, dt: float) -> DiscreteSS:
    """``z^-d`` as a shift register (``d >= 1``)."""
    A = np.eye(d, k=-1)
    B = np.zeros((d, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, d))
    C[0, -1] = 1.0
    return DiscreteSS(A, B, C, [[0.0]], dt)


@dataclass(frozen=True)
class Actuator:
    """Paper Eq. 15: ``M x'' + C x' + Ks x = gain * v`` with ``gain = Kt*Ka``.

    Parameters
    ----------
    M : float
        Moving mass, kg (> 0).
    C : float
        Viscous damping, N·s/m (>= 0).
    Ks : float
        Spring stiffness, N/m (>= 0).
    gain : float
        Force constant times amplifier gain ``Kt*Ka``, N/V (> 0).

    Notes
    -----
    The paper publishes none of these. The default (1 kg, 60 N·s/m, 200 N/m,
    80 N/V) is justified in ``docs/rig-model.md``: with the paper's PI it gives
    a stable loop with about 29° phase margin and 14 Hz crossover.
    """

    M: float = 1.0
    C: float = 60.0
    Ks: float = 200.0
    gain: float = 80.0

    def __post_init__(self):
        real("actuator.M", self.M, lo=0.0, lo_open=True)
        real("actuator.C", self.C, lo=0.0)
        real("actuator.Ks", self.Ks, lo=0.0)
        real("actuator.gain", self.gain, lo=0.0, lo_open=True)

    def continuous_ss(self):
        """(A, B, C, D) with state (x [m], x' [m/s]), input V, output x in **mm**."""
        A = np.array([[0.0, 1.0], [-self.Ks / self.M, -self.C / self.M]])
        B = np.array([[0.0], [self.gain / self.M]])
        C = np.array([[1000.0, 0.0]])
        return A, B, C, np.zeros((1, 1))

    def discretize(self, ts: float) -> DiscreteSS:
        """Zero-order-hold discretization (exact), by :func:`nnilc_opt.systems.zoh`."""
        from .systems import zoh  # systems imports this module

        real("ts", ts, lo=0.0, lo_open=True)
        A, B, C, D = self.continuous_ss()
        Ad, Bd = zoh(A, B, ts)
        return DiscreteSS(Ad, Bd, C, D, ts)


def _poly(v, where: str, name: str) -> np.ndarray:
    """Finite 1-D polynomial coefficients (descending powers), leading zeros removed."""
    a = np.atleast_1d(np.asarray(v, dtype=float))
    if a.ndim != 1 or not a.size or not np.all(np.isfinite(a)):
        raise ParameterError(f"{where}.{name}: expected a finite 1-D list of coefficients, got {v!r}")
    nz = np.flatnonzero(a)
    if not nz.size:
        raise ParameterError(f"{where}.{name}: expected a non-zero polynomial, got {list(a)}")
    return a[nz[0]:]


def _canonical(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Controllable canonical form ``(A, B, C, D)`` of a proper ``num/den`` (any domain: the form is the same
    in ``s`` and ``z``); ``den`` has a non-zero leading coefficient."""
    ss = tf_to_ss(num, den, 1.0)
    return ss.A, ss.B, ss.C, float(ss.D[0, 0])


def _d2c(Ad: np.ndarray, Bd: np.ndarray, ts: float, where: str) -> tuple[np.ndarray, np.ndarray]:
    r"""The continuous ``(A, B)`` whose ZOH at ``ts`` is ``(Ad, Bd)``: the real matrix logarithm
    :math:`\log \begin{bmatrix} A_d & B_d \\ 0 & I \end{bmatrix} / t_s = \begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix}`
    (exists when no pole lies on the negative real axis or at 0)."""
    from scipy.linalg import expm, logm

    n, m = Bd.shape
    M = np.block([[Ad, Bd], [np.zeros((m, n)), np.eye(m)]])
    with np.errstate(all="ignore"):
        L = logm(M)
    L = np.asarray(L)
    ok = np.all(np.isfinite(L)) and np.max(np.abs(L.imag)) <= 1e-9 * max(1.0, np.max(np.abs(L)))
    L = L.real / ts
    if ok:
        ok = np.allclose(expm(L * ts), M, rtol=1e-8, atol=1e-10)
    if not ok:
        raise ParameterError(f"{where}: the discrete plant has no continuous equivalent (a pole at z = 0 or on the "
                             "negative real axis); its pole and zero frequencies cannot be scaled: give it in "
                             "domain \"s\", or set the uncertainty's poles = 0")
    return L[:n, :n], L[:n, n:]


@dataclass(frozen=True)
class LinearPlant:
    r"""A linear plant from the command (V) to the position (mm), of any order: a tf/ss ``[rig.plant]``.

    .. math::

        \dot x = A x + B v,\quad y_{mm} = C x \qquad (\text{domain } s), \qquad
        x_{k+1} = A x_k + B v_k,\quad y_{mm,k} = C x_k \qquad (\text{domain } z, \text{ at } t_s),

    strictly proper (``D = 0``: a position cannot follow a command instantly). A continuous plant is
    discretized by zero-order hold (:func:`nnilc_opt.systems.zoh`) at the rig's sampling time; a
    discrete one is defined at ``ts`` only. It takes no friction: a rig with friction is a rigid body
    (:class:`Actuator`) with its extra dynamics in the rig's ``series`` filter.

    Parameters
    ----------
    A : (n, n) array_like
    B, C : (n,) array_like
        Input column and output row (``y`` in mm, ``v`` in V).
    domain : {"s", "z"}
    ts : float or None
        Sampling time of a ``"z"`` plant, s (``None`` for ``"s"``).
    description : str
        How it was given (e.g. the transfer function), for reports.
    """

    A: tuple
    B: tuple
    C: tuple
    domain: Literal["s", "z"] = "s"
    ts: float | None = None
    description: str = ""

    def __post_init__(self):
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        n = A.shape[0]
        if A.shape != (n, n) or not 1 <= n <= 64 or not np.all(np.isfinite(A)):
            raise ParameterError(f"plant.A: expected a finite square matrix of order 1 to 64, got shape {A.shape}")
        vec = {}
        for nm in ("B", "C"):
            a = np.asarray(getattr(self, nm), dtype=float).reshape(-1)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise ParameterError(f"plant.{nm}: expected {n} finite values, got {getattr(self, nm)!r}")
            vec[nm] = a
        if not np.any(vec["C"]) or not np.any(vec["B"]):
            raise ParameterError("plant.B/C: expected a non-zero input column and output row (the command must "
                                 "reach the position)")
        if self.domain not in ("s", "z"):
            raise ParameterError(f"plant.domain: expected 's' or 'z', got {self.domain!r}")
        if self.domain == "z":
            real("plant.ts", self.ts, lo=0.0, lo_open=True)
            object.__setattr__(self, "ts", float(self.ts))
        elif self.ts is not None:
            raise ParameterError(f"plant.ts: a continuous (domain 's') plant has no sampling time, got {self.ts!r}")
        object.__setattr__(self, "A", tuple(tuple(float(x) for x in row) for row in A))
        object.__setattr__(self, "B", tuple(float(x) for x in vec["B"]))
        object.__setattr__(self, "C", tuple(float(x) for x in vec["C"]))

    @classmethod
    def from_tf(cls, num, den, domain: Literal["s", "z"] = "s", ts: float | None = None,
                where: str = "plant") -> "LinearPlant":
        r""":math:`G(\cdot) = \mathrm{num}/\mathrm{den}` (descending powers of ``s`` or ``z``), V -> mm;
        strictly proper (degree of num < degree of den), realized in controllable canonical form."""
        num, den = _poly(num, where, "num"), _poly(den, where, "den")
        if num.size > den.size:
            raise ParameterError(f"{where}: improper transfer function (num of degree {num.size - 1} > den of degree "
                                 f"{den.size - 1}: a pole at infinity); expected degree of num < degree of den")
        if num.size == den.size:
            raise ParameterError(f"{where}: the transfer function is biproper (num and den of degree {den.size - 1}, "
                                 "D != 0: the position would follow the command instantly); expected degree of num < "
                                 "degree of den")
        A, B, C, _ = _canonical(num, den)
        var = domain if domain in ("s", "z") else "s"
        desc = f"({' '.join(f'{c:+g}' for c in num)}) / ({' '.join(f'{c:+g}' for c in den)}) in {var}"
        return cls(A, B[:, 0], C[0], domain, ts, desc)

    @classmethod
    def from_ss(cls, A, B, C, D=0.0, domain: Literal["s", "z"] = "s", ts: float | None = None,
                where: str = "plant") -> "LinearPlant":
        """State space ``(A, B, C, D)``, input V, output mm; ``D`` must be 0."""
        d = np.asarray(D, dtype=float).reshape(-1)
        if d.size != 1 or not np.isfinite(d[0]) or d[0] != 0.0:
            raise ParameterError(f"{where}.D: expected 0 (a strictly proper plant: the position cannot follow the "
                                 f"command instantly), got {D!r}")
        return cls(A, B, C, domain, ts, f"state space of order {np.atleast_2d(np.asarray(A)).shape[0]} in {domain}")

    @property
    def nx(self) -> int:
        return len(self.B)

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C)`` as arrays (``B`` a column, ``C`` a row)."""
        return np.array(self.A), np.array(self.B)[:, None], np.array(self.C)[None, :]

    def continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The continuous ``(A, B, C)`` (a ``"z"`` plant through :func:`_d2c`, the inverse of the ZOH)."""
        A, B, C = self.matrices()
        if self.domain == "s":
            return A, B, C
        Ac, Bc = _d2c(A, B, self.ts, "plant")
        return Ac, Bc, C

    def discrete(self, ts: float) -> DiscreteSS:
        """The plant at ``ts``: the ZOH of a continuous plant, a discrete plant as it is (same ``ts`` only)."""
        real("ts", ts, lo=0.0, lo_open=True)
        A, B, C = self.matrices()
        if self.domain == "z":
            if abs(ts - self.ts) > 1e-12 * ts:
                raise SamplingTimeError(f"plant.ts: a discrete (domain 'z') plant is defined at ts = {self.ts:g} s; "
                                        f"expected the rig's ts, got {ts:g} s")
            return DiscreteSS(A, B, C, np.zeros((1, 1)), ts)
        from .systems import zoh  # systems imports this module

        Ad, Bd = zoh(A, B, ts)
        return DiscreteSS(Ad, Bd, C, np.zeros((1, 1)), ts)

    def scaled(self, gain: float = 1.0, freq: float = 1.0) -> "LinearPlant":
        r"""The plant with its gain times ``gain`` and every pole and zero frequency times ``freq``.

        .. math::

            A' = f A,\quad B' = f B,\quad C' = g C \quad\Rightarrow\quad G'(s) = g\, G(s / f)

        (same DC gain times ``g``); a ``"z"`` plant through its continuous equivalent, re-discretized at its ``ts``.
        """
        real("gain", gain, lo=0.0, lo_open=True)
        real("freq", freq, lo=0.0, lo_open=True)
        if freq == 1.0:
            A, B, C = self.matrices()
            return LinearPlant(A, B[:, 0], gain * C[0], self.domain, self.ts, self.description)
        A, B, C = self.continuous()
        A, B, C = freq * A, freq * B, gain * C  # G'(s) = g G(s/f)
        if self.domain == "s":
            return LinearPlant(A, B[:, 0], C[0], "s", None, self.description)
        from .systems import zoh

        Ad, Bd = zoh(A, B, self.ts)
        return LinearPlant(Ad, Bd[:, 0], C[0], "z", self.ts, self.description)


def continuous_tf_to_z(num, den, ts: float, where: str = "rig.series") -> tuple[tuple, tuple]:
    r"""A proper continuous transfer function ``num/den`` in ``s`` discretized by zero-order hold at ``ts``,
    as ``(num_z, den_z)`` in descending powers of ``z`` (``den_z[0] = 1``).

    .. math::

        H(z) = C (zI - A_d)^{-1} B_d + D,\qquad A_d = e^{A t_s},\ B_d = \int_0^{t_s} e^{A\tau} d\tau\, B

    with ``(A, B, C, D)`` the controllable canonical form of ``num/den`` (the same as
    ``scipy.signal.cont2discrete(..., method="zoh")``).
    """
    from scipy.signal import ss2tf

    from .systems import zoh

    real("ts", ts, lo=0.0, lo_open=True)
    num, den = _poly(num, where, "num"), _poly(den, where, "den")
    if num.size > den.size:
        raise ParameterError(f"{where}: improper transfer function (num of degree {num.size - 1} > den of degree "
                             f"{den.size - 1}: a pole at infinity); a physical element is proper")
    A, B, C, D = _canonical(num, den)
    if den.size == 1:
        return (float(num[0] / den[0]),), (1.0,)
    Ad, Bd = zoh(A, B, ts)
    nz, dz = ss2tf(Ad, Bd, C, np.array([[D]]))
    nz = np.atleast_1d(np.asarray(nz, float).reshape(-1))
    return tuple(float(x) for x in nz), tuple(float(x) for x in np.asarray(dz, float).reshape(-1))


@dataclass(frozen=True)
class Controller:
    """A two-degree-of-freedom discrete controller acting on positions in mm.

    ``v[k] = Cc xc[k] + Dr r[k] + Dy y[k]``, ``xc[k+1] = Ac xc[k] + Br r[k] + By y[k]``.

    ``integrator`` is the index of an integrator state that the anti-windup
    holds (conditional integration: the state is frozen on a sample where the
    request exceeds a limit and the update would drive it further out), or
    ``None`` when the controller has no integrator.
    """

    Ac: tuple
    Br: tuple
    By: tuple
    Cc: tuple
    Dr: float
    Dy: float
    ts: float
    integrator: int | None = None
    name: str = "controller"
    description: str = ""

    def __post_init__(self):
        Ac = np.atleast_2d(np.asarray(self.Ac, dtype=float))
        n = Ac.shape[0]
        for nm, shape in (("Br", (n,)), ("By", (n,)), ("Cc", (n,))):
            a = np.asarray(getattr(self, nm), dtype=float).reshape(-1)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ParameterError(f"controller.{nm}: expected {n} finite values, got {getattr(self, nm)!r}")
        if Ac.shape != (n, n) or not np.all(np.isfinite(Ac)):
            raise ParameterError(f"controller.Ac: expected a finite square matrix, got shape {Ac.shape}")
        real("controller.Dr", self.Dr)
        real("controller.Dy", self.Dy)
        real("controller.ts", self.ts, lo=0.0, lo_open=True)
        if self.integrator is not None and not (0 <= self.integrator < n):
            raise ParameterError(f"controller.integrator: expected an index in [0, {n}), got {self.integrator}")

    @classmethod
    def pi(cls, kp: float = 0.12, ki: float = 0.5e-3, ts: float = 1e-3) -> "Controller":
        """Paper Eq. 17: :math:`C(z) = K_p + K_i/(z-1)` on the error in mm, output V.

        :math:`x_c[k+1] = x_c[k] + K_i e[k]`, :math:`v[k] = x_c[k] + K_p e[k]`.
        """
        real("controller.kp", kp, lo=0.0)
        real("controller.ki", ki, lo=0.0)
        return cls(((1.0,),), (ki,), (-ki,), (1.0,), kp, -kp, ts, integrator=0, name="pi",
                   description=f"C(z) = {kp:g} + {ki:g}/(z-1) on the error in mm (paper Eq. 17)")

    @classmethod
    def pid(cls, kp: float, ki: float = 0.0, kd: float = 0.0, tf: float = 0.0, ts: float = 1e-3,
            anti_windup: bool = True, error_scale: float = 1.0) -> "Controller":
        r"""A 1-DOF PID on the error :math:`e = r - y` (mm), gains per error unit, output V.

        .. math::

            v[k] = K_p \epsilon[k] + I[k] + D[k],\qquad I[k+1] = I[k] + k_i t_s \epsilon[k],\qquad
            D(z) = k_d \frac{z - 1}{(t_f + t_s) z - t_f},

        with :math:`\epsilon = s\,e` the error in the gains' unit (``error_scale`` :math:`s`: 1 for mm,
        1e-3 for m, 1e3 for µm): the integrator by forward Euler (paper Eq. 17 with
        :math:`K_i = k_i t_s`), the filtered derivative by backward Euler. States: the integrator
        :math:`I` (index 0, held by the conditional anti-windup) when ``ki > 0``, then
        :math:`q[k] = D[k] - b\,\epsilon[k]` with :math:`a = t_f/(t_f + t_s)`, :math:`b = k_d/(t_f + t_s)`,
        :math:`q[k+1] = a q[k] + b (a - 1) \epsilon[k]` when ``kd > 0``; ``Dr = -Dy = (kp + b) s``.

        Parameters
        ----------
        kp : float
            Proportional gain, V per error unit (>= 0).
        ki : float
            Integral gain, V per (error unit · s) (>= 0; continuous-time, ``ki * ts`` per sample).
        kd : float
            Derivative gain, V·s per error unit (>= 0).
        tf : float
            Derivative filter time constant, s (>= 0; 0: unfiltered backward difference).
        ts : float
            Sampling time, s (> 0).
        anti_windup : bool
            Conditional integration of the integrator state.
        error_scale : float
            Error units per mm (> 0).
        """
        real("controller.kp", kp, lo=0.0)
        real("controller.ki", ki, lo=0.0)
        real("controller.kd", kd, lo=0.0)
        real("controller.tf", tf, lo=0.0)
        real("controller.ts", ts, lo=0.0, lo_open=True)
        real("controller.error_scale", error_scale, lo=0.0, lo_open=True)
        if not isinstance(anti_windup, (bool, np.bool_)):
            raise ParameterError(f"controller.anti_windup: expected True or False, got {anti_windup!r}")
        if kp + ki + kd <= 0:
            raise ParameterError("controller.kp/ki/kd: expected at least one gain > 0, got kp = ki = kd = 0")
        s = float(error_scale)
        diag, bcol, cc = [], [], []
        if ki > 0:
            diag.append(1.0)
            bcol.append(ki * ts * s)  # I[k+1] = I[k] + ki ts eps[k]
            cc.append(1.0)
        b = 0.0
        if kd > 0:
            a, b = tf / (tf + ts), kd / (tf + ts)
            diag.append(a)
            bcol.append(b * (a - 1.0) * s)  # q[k+1] = a q[k] + b (a - 1) eps[k]
            cc.append(1.0)
        if not diag:  # a pure P controller: one inert state (pole at 0)
            diag, bcol, cc = [0.0], [0.0], [0.0]
        n = len(diag)
        Ac = tuple(tuple(diag[i] if i == j else 0.0 for j in range(n)) for i in range(n))
        d = (kp + b) * s
        integ = 0 if (ki > 0 and anti_windup) else None
        name = "pi" if kd == 0 else "pid"
        return cls(Ac, tuple(bcol), tuple(-x for x in bcol), tuple(cc), d, -d, ts, integrator=integ, name=name,
                   description=f"PID kp={kp:g}, ki={ki:g}/s, kd={kd:g} s, tf={tf:g} s per error unit "
                               f"({s:g} per mm), ts={ts:g} s")

    @classmethod
    def from_tf(cls, num, den, ts: float, anti_windup: bool = True, error_scale: float = 1.0) -> "Controller":
        r"""A 1-DOF controller :math:`C(z) = \mathrm{num}/\mathrm{den}` (descending powers of ``z``, at ``ts``)
        on the error :math:`\epsilon = s (r - y)`, output V; proper.

        With a pole at :math:`z = 1` the integrator is its own state (index 0, held by the conditional
        anti-windup when ``anti_windup``):

        .. math::

            C(z) = \frac{c}{z - 1} + \frac{q(z)}{d(z)},\qquad \mathrm{den} = (z - 1)\, d(z),\quad
            c = \mathrm{num}(1)/d(1),\quad q = (\mathrm{num} - c\, d)/(z - 1),

        the rest :math:`q/d` in controllable canonical form (:func:`tf_to_ss`).
        """
        real("controller.ts", ts, lo=0.0, lo_open=True)
        real("controller.error_scale", error_scale, lo=0.0, lo_open=True)
        num, den = _poly(num, "controller", "num"), _poly(den, "controller", "den")
        if num.size > den.size:
            raise ParameterError(f"controller: improper transfer function (num of degree {num.size - 1} > den of "
                                 f"degree {den.size - 1}): a controller must be proper (causal)")
        s = float(error_scale)
        num, den = num / den[0], den / den[0]
        blocks = []  # (A, B, C, D) in series-parallel: v = sum of the blocks' outputs
        integ = None
        if den.size > 1 and abs(np.polyval(den, 1.0)) <= 1e-12 * np.sum(np.abs(den)):
            rest, _ = np.polydiv(den, [1.0, -1.0])
            if abs(np.polyval(rest, 1.0)) > 1e-12 * np.sum(np.abs(rest)):
                c = float(np.polyval(num, 1.0) / np.polyval(rest, 1.0))
                numr = np.r_[np.zeros(den.size - num.size), num] - c * np.r_[0.0, rest]  # degree <= deg den
                q, _ = np.polydiv(numr, [1.0, -1.0])  # exact up to rounding: numr(1) = 0
                blocks.append((np.ones((1, 1)), np.array([[c]]), np.ones((1, 1)), 0.0))
                integ = 0 if anti_windup else None
                if rest.size == 1:  # C(z) = c/(z - 1) + q0: the rest is a gain
                    blocks.append((np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), float(q[-1] / rest[0])))
                else:
                    ss = tf_to_ss(q, rest, ts, "controller")
                    blocks.append((ss.A, ss.B, ss.C, float(ss.D[0, 0])))
        if not blocks:
            ss = tf_to_ss(num, den, ts, "controller")
            if ss.nx == 0 or den.size == 1:
                blocks.append((np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), float(ss.D[0, 0])))
            else:
                blocks.append((ss.A, ss.B, ss.C, float(ss.D[0, 0])))
        n = sum(b[0].shape[0] for b in blocks)
        A = np.zeros((n, n))
        B = np.zeros(n)
        C = np.zeros(n)
        D = 0.0
        i = 0
        for Ab, Bb, Cb, Db in blocks:
            m = Ab.shape[0]
            A[i:i + m, i:i + m] = Ab
            B[i:i + m] = Bb[:, 0]
            C[i:i + m] = Cb[0]
            D += Db
            i += m
        return cls.from_ss(A, B, C, D, ts, integ, error_scale=s, name="tf",
                           description=f"C(z) = ({' '.join(f'{x:+g}' for x in num)}) / "
                                       f"({' '.join(f'{x:+g}' for x in den)}) on the error ({s:g} per mm)")

    @classmethod
    def from_ss(cls, A, B, C, D, ts: float, integrator: int | None = None, error_scale: float = 1.0,
                name: str = "ss", description: str = "") -> "Controller":
        r"""A 1-DOF discrete controller in state space on the error :math:`\epsilon = s (r - y)`:

        .. math::

            x_c[k+1] = A x_c[k] + B \epsilon[k],\qquad v[k] = C x_c[k] + D \epsilon[k],

        i.e. ``Br = s B``, ``By = -s B``, ``Dr = s D``, ``Dy = -s D`` (``Dr = -Dy``). ``integrator``: the index of
        the state the conditional anti-windup holds (``None``: no anti-windup).
        """
        real("controller.error_scale", error_scale, lo=0.0, lo_open=True)
        A = np.atleast_2d(np.asarray(A, dtype=float))
        n = A.shape[0]
        B = np.asarray(B, dtype=float).reshape(-1)
        C = np.asarray(C, dtype=float).reshape(-1)
        d = np.asarray(D, dtype=float).reshape(-1)
        if d.size != 1:
            raise ParameterError(f"controller.D: expected one number, got {D!r}")
        if B.shape != (n,):
            raise ParameterError(f"controller.B: expected {n} values (the order of A), got {B.size}")
        if C.shape != (n,):
            raise ParameterError(f"controller.C: expected {n} values (the order of A), got {C.size}")
        if integrator is not None and (isinstance(integrator, bool) or not isinstance(integrator, (int, np.integer))):
            raise ParameterError(f"controller.integrator: expected an integer state index or None, got {integrator!r}")
        s = float(error_scale)
        Ac = tuple(tuple(float(x) for x in row) for row in A)
        return cls(Ac, tuple(float(x) for x in s * B), tuple(float(x) for x in -s * B), tuple(float(x) for x in C),
                   float(s * d[0]), float(-s * d[0]), ts, integrator=None if integrator is None else int(integrator),
                   name=name, description=description or f"state space of order {n} on the error ({s:g} per mm)")

    @classmethod
    def emps(cls, kp: float = 160.18, kv: float = 243.45, ts: float = 1e-3) -> "Controller":
        """EMPS cascade: ``v = kp*kv*(qg - qm) - kv*dq`` with the filtered derivative of the benchmark.

        ``dq[k] = (qf[k] - qf[k-1])/ts``, ``qf[k] = (qm[k] + qm[k-1])/2``, so
        ``dq[k] = (qm[k] - qm[k-2]) / (2 ts)``. Gains are in SI (1/s, V/(m/s)); the
        controller here acts on mm, hence the factor 1e-3.
        """
        real("controller.kp", kp, lo=0.0, lo_open=True)
        real("controller.kv", kv, lo=0.0, lo_open=True)
        kpv = kp * kv * 1e-3  # V/mm
        kd = kv * 1e-3 / (2 * ts)  # V/mm on (qm[k] - qm[k-2])
        # states: s1 = qm[k-1], s2 = qm[k-2]
        Ac = ((0.0, 0.0), (1.0, 0.0))
        Br = (0.0, 0.0)
        By = (1.0, 0.0)
        Cc = (0.0, kd)
        return cls(Ac, Br, By, Cc, kpv, -kpv - kd, ts, integrator=None, name="emps",
                   description=f"v = kp*kv*(qg-qm) - kv*dq, kp={kp:g} 1/s, kv={kv:g} V/(m/s) (EMPS benchmark)")

    @cached_property
    def _coefficients(self) -> tuple:
        """``(Ac, Br, By, Cc)`` as tuples of Python floats (the per-sample step runs on floats)."""
        Ac = np.atleast_2d(np.asarray(self.Ac, float))
        return (tuple(tuple(float(a) for a in row) for row in Ac),
                tuple(float(b) for b in np.asarray(self.Br, float).reshape(-1)),
                tuple(float(b) for b in np.asarray(self.By, float).reshape(-1)),
                tuple(float(c) for c in np.asarray(self.Cc, float).reshape(-1)))

    def initial_state(self) -> list:
        """The controller state at rest (zeros), as :meth:`step` takes it."""
        return [0.0] * len(self._coefficients[3])

    def step(self, x, r_c: float, y: float, v_min: float, v_max: float, v_add: float = 0.0) -> tuple:
        r"""One sample of the controller: the requested command and the next state.

        .. math::

            v_k = C_c x_k + D_r r_{c,k} + D_y y_k + v_{add,k},\qquad
            x_{k+1} = A_c x_k + B_r r_{c,k} + B_y y_k,

        with conditional-integration anti-windup: the integrator state (``integrator``) is
        held on a sample whose request exceeds ``[v_min, v_max]`` when its update would drive
        the request further out. The one implementation of the controller in Python: the
        reference simulator (:func:`nnilc_opt.sim.python_reference_trial`), the stick-slip
        simulator (:func:`nnilc_opt.sim.simulate_stickslip`) and :meth:`requested_command`
        step it; the compiled kernel (:mod:`nnilc_opt.sim.step`) has the same equations in
        CasADi symbols.

        Parameters
        ----------
        x : sequence of float, length ``nc``
            Controller state :math:`x_k` (from :meth:`initial_state` or the previous step).
        r_c : float
            The controller's reference, mm (``r + u`` in the serial architecture).
        y : float
            The position reading, mm.
        v_min, v_max : float
            Command limits, V (used by the anti-windup only: the request is not clipped).
        v_add : float
            Added to the command, V (the parallel learned signal).

        Returns
        -------
        (float, list of float)
            The requested command :math:`v_k` in V and the state :math:`x_{k+1}`.
        """
        Ac, Br, By, Cc = self._coefficients
        n = len(Cc)
        v = 0.0
        for i in range(n):
            v += Cc[i] * x[i]
        v = v + self.Dr * r_c + self.Dy * y + v_add
        xn = [0.0] * n
        for i in range(n):
            row, acc = Ac[i], 0.0
            for j in range(n):
                acc += row[j] * x[j]
            xn[i] = acc + Br[i] * r_c + By[i] * y
        i = self.integrator
        if i is not None:
            inc = xn[i] - x[i]
            if (v > v_max and inc > 0) or (v < v_min and inc < 0):
                xn[i] = x[i]
        return v, xn

    def requested_command(self, r_c: np.ndarray, y: np.ndarray, v_min: float, v_max: float,
                          v_add: np.ndarray | None = None) -> np.ndarray:
        r"""The command this controller requests for a logged trial (zero initial state).

        :meth:`step` over the samples of ``r_c`` and ``y``: ``r_c`` is the controller's
        reference (``r + u`` in the serial architecture), ``v_add`` the learned signal added
        to the command in the parallel one. Used to check that a rig log is consistent with
        the configured controller, independently of the plant and its friction.
        """
        r_c, y = np.asarray(r_c, float), np.asarray(y, float)
        add = np.zeros_like(r_c) if v_add is None else np.asarray(v_add, float)
        rl, yl, al = r_c.tolist(), y.tolist(), add.tolist()
        x = self.initial_state()
        v = np.empty_like(r_c)
        for k in range(r_c.size):
            v[k], x = self.step(x, rl[k], yl[k], v_min, v_max, al[k])
        return v

    def ss(self) -> DiscreteSS:
        """Controller as a two-input (r, y) one-output DiscreteSS."""
        Ac = np.atleast_2d(np.asarray(self.Ac, dtype=float))
        B = np.column_stack([np.asarray(self.Br, float).reshape(-1), np.asarray(self.By, float).reshape(-1)])
        return DiscreteSS(Ac, B, np.asarray(self.Cc, float).reshape(1, -1), np.array([[self.Dr, self.Dy]]), self.ts)


@dataclass(frozen=True)
class Sensor:
    """Position sensor: white noise plus quantization.

    Parameters
    ----------
    noise_std_mm : float
        Standard deviation of the additive white noise, mm (>= 0).
    bits : int
        ADC resolution (paper Sec. V: 16 bit); 0 disables quantization.
    stroke_mm : float
        Measurement range (paper Sec. V: 400 mm); the ADC is centred at x = 0.
    """

    noise_std_mm: float = 0.01
    bits: int = 16
    stroke_mm: float = 400.0

    def __post_init__(self):
        real("sensor.noise_std_mm", self.noise_std_mm, lo=0.0)
        if not isinstance(self.bits, (int, np.integer)) or not 0 <= self.bits <= 32:
            raise ParameterError(f"sensor.bits: expected an integer in [0, 32], got {self.bits!r}")
        real("sensor.stroke_mm", self.stroke_mm, lo=0.0, lo_open=True)

    @property
    def lsb_mm(self) -> float:
        """Quantization step, mm (0 when quantization is off)."""
        return self.stroke_mm / 2 ** self.bits if self.bits else 0.0

    def measure(self, x_mm: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """Noisy, quantized and range-clipped reading of ``x_mm``; ``noise`` is unit-variance."""
        y = x_mm + self.noise_std_mm * noise
        if self.bits:
            q = self.lsb_mm
            y = q * np.floor(y / q + 0.5)
            y = np.clip(y, -self.stroke_mm / 2, self.stroke_mm / 2 - q)
        return y


@dataclass(frozen=True)
class Rig:
    """A complete rig: actuator, friction, controller, sensor, limits, architecture.

    Parameters
    ----------
    actuator : Actuator
    friction : FrictionModel
    controller : Controller
    sensor : Sensor
    v_min, v_max : float
        Limits of the **total** actuator command, V (paper Sec. IV: ±1.5 V).
    ts : float
        Sampling time, s (paper Sec. IV: 1 ms).
    architecture : {"serial", "parallel"}
        Where the learned signal enters: the reference (serial) or the command (parallel).
    name : str
    delay_samples : int
        An unmodelled delay of the command (samples): the actuator receives the applied
        command of ``delay_samples`` samples before.
    series : (num, den) or None
        A discrete transfer function in ``z`` (descending powers, at ``ts``) in series between
        the amplifier and the actuator (a resonance, an all-pass); stable, proper.
    linear : LinearPlant or None
        A tf/ss plant from command (V) to position (mm) in place of the rigid-body ``actuator``
        (``None``: the actuator); it takes no friction (``friction`` must be :class:`NoFriction`).
    series_continuous : (num, den) or None
        A continuous ``series`` filter in ``s`` (e.g. ``1/(tau s + 1)``, ``wr²/(s² + 2ζ wr s + wr²)``):
        ``series`` is then its ZOH at ``ts`` (:func:`continuous_tf_to_z`), recomputed when ``ts`` changes.
    """

    actuator: Actuator = field(default_factory=Actuator)
    friction: FrictionModel = field(default_factory=LuGreFriction)
    controller: Controller = field(default_factory=Controller.pi)
    sensor: Sensor = field(default_factory=Sensor)
    v_min: float = -1.5
    v_max: float = 1.5
    ts: float = 1e-3
    architecture: Architecture = "serial"
    name: str = "voice-coil"
    delay_samples: int = 0
    series: tuple | None = None
    linear: LinearPlant | None = None
    series_continuous: tuple | None = None

    def __post_init__(self):
        if self.series_continuous is not None:
            if not (isinstance(self.series_continuous, tuple) and len(self.series_continuous) == 2):
                raise ParameterError(f"rig.series: expected (num, den) in s, got {self.series_continuous!r}")
            real("rig.ts", self.ts, lo=0.0, lo_open=True)
            num = tuple(float(x) for x in np.atleast_1d(self.series_continuous[0]))
            den = tuple(float(x) for x in np.atleast_1d(self.series_continuous[1]))
            object.__setattr__(self, "series_continuous", (num, den))
            roots = np.roots(_poly(den, "rig.series", "den"))
            if roots.size and np.max(roots.real) >= 0.0:
                raise ParameterError(f"rig.series: expected a stable continuous filter (poles in the left half plane), "
                                     f"largest real part {np.max(roots.real):.6g}")
            # the discrete series filter is always the ZOH of the continuous one at this ts
            object.__setattr__(self, "series", continuous_tf_to_z(num, den, self.ts, "rig.series"))
        if isinstance(self.delay_samples, bool) or not isinstance(self.delay_samples, (int, np.integer)) \
                or not 0 <= self.delay_samples <= 1000:
            raise ParameterError(f"rig.delay_samples: expected an integer in [0, 1000], got {self.delay_samples!r}")
        if self.series is not None:
            if not (isinstance(self.series, tuple) and len(self.series) == 2):
                raise ParameterError(f"rig.series: expected (num, den) in z, got {self.series!r}")
            num = tuple(float(x) for x in np.atleast_1d(self.series[0]))
            den = tuple(float(x) for x in np.atleast_1d(self.series[1]))
            object.__setattr__(self, "series", (num, den))
            ss = tf_to_ss(num, den, self.ts, "rig.series")
            pm = float(np.max(np.abs(ss.poles()))) if ss.nx else 0.0
            if pm >= 1.0:
                raise ParameterError(f"rig.series: expected a stable filter (poles inside the unit circle), largest pole "
                                     f"modulus {pm:.6g}")
        real("rig.v_min", self.v_min)
        real("rig.v_max", self.v_max)
        if not self.v_min < self.v_max:
            raise ParameterError(f"rig.v_max: expected v_max > v_min = {self.v_min}, got {self.v_max}")
        if self.v_min > 0 or self.v_max < 0:
            raise ParameterError(f"rig.v_min/v_max: expected the limits to include 0 V, got [{self.v_min}, {self.v_max}]")
        real("rig.ts", self.ts, lo=0.0, lo_open=True)
        if abs(self.controller.ts - self.ts) > 1e-12 * self.ts:
            raise SamplingTimeError(f"controller.ts: expected the rig's ts = {self.ts}, got {self.controller.ts}")
        if self.architecture not in ("serial", "parallel"):
            raise ParameterError(f"rig.architecture: expected 'serial' or 'parallel', got {self.architecture!r}")
        if not isinstance(self.friction, (NoFriction, LuGreFriction, StaticFriction)):
            raise ParameterError(f"rig.friction: expected a friction model, got {type(self.friction).__name__}")
        if self.linear is not None:
            if not isinstance(self.linear, LinearPlant):
                raise ParameterError(f"rig.linear: expected a LinearPlant or None, got {type(self.linear).__name__}")
            if not isinstance(self.friction, NoFriction):
                raise ParameterError(f"rig.friction: a tf/ss plant takes no friction; expected friction 'none', got "
                                     f"{self.friction.kind!r} (for friction use [rig.plant] type = \"rigid-body\" with "
                                     "the extra dynamics in [rig.series])")
            if self.linear.domain == "z" and abs(self.linear.ts - self.ts) > 1e-12 * self.ts:
                raise SamplingTimeError(f"plant.ts: the discrete (domain 'z') plant is defined at ts = "
                                        f"{self.linear.ts:g} s; expected the rig's ts = {self.ts:g} s")

    @property
    def is_rigid_body(self) -> bool:
        """True for the rigid-body actuator (:class:`Actuator`), False for a tf/ss plant (``linear``)."""
        return self.linear is None

    def require_rigid_body(self, what: str) -> None:
        """Raise :class:`~nnilc_opt.errors.ParameterError` naming ``what`` when the rig's plant is tf/ss."""
        if self.linear is not None:
            raise ParameterError(f"{what} needs a rigid-body plant (M, C, Ks, gain); this rig's plant is a tf/ss "
                                 f"[rig.plant] ({self.linear.description or 'linear'}): use type = \"rigid-body\" "
                                 "with [rig.series] for the extra dynamics")

    def with_(self, **kw) -> "Rig":
        """A copy with some fields replaced (validated again)."""
        return replace(self, **kw)

    @property
    def u_unit(self) -> str:
        return "mm" if self.architecture == "serial" else "V"

    def plant(self) -> DiscreteSS:
        """The plant from command to position, V -> mm: the unmodelled delay ``z^-d`` of the
        command, then the ``series`` filter, then the ZOH-discretized actuator (or the tf/ss plant
        ``linear`` when set)."""
        p = self.linear.discrete(self.ts) if self.linear is not None else self.actuator.discretize(self.ts)
        if self.series is not None:
            p = series_ss(tf_to_ss(*self.series, self.ts, "rig.series"), p)
        if self.delay_samples:
            p = series_ss(delay_ss(int(self.delay_samples), self.ts), p)
        return p

    def series_ss(self) -> DiscreteSS | None:
        """The ``series`` filter as a state-space system (None without one)."""
        return None if self.series is None else tf_to_ss(*self.series, self.ts, "rig.series")

    def diagnostic(self, velocity_scale_m_s: float = 0.063, stroke_mm: float = 20.0):
        """Friction-actuator consistency report (see :func:`nnilc_opt.friction.diagnose`)."""
        self.require_rigid_body("the friction diagnostic")
        a = self.actuator
        return diagnose(self.friction, a.M, a.C, a.gain, max(abs(self.v_min), abs(self.v_max)),
                        velocity_scale_m_s, stroke_mm)

    def closed_loop(self, architecture: Architecture | None = None) -> DiscreteSS:
        """The linear closed loop (no friction, no saturation, no noise); see :func:`closed_loop`."""
        return closed_loop(self.plant(), self.controller, architecture or self.architecture)


def closed_loop(plant: DiscreteSS, controller: Controller, architecture: Architecture) -> DiscreteSS:
    """Closed loop of plant and controller with inputs ``(r, u)`` and outputs ``(y, v)``.

    Serial: the controller sees ``r + u``; parallel: ``u`` is added to its output.

    .. math::

        v = C_c x_c + D_r (r + u_s) + D_y y + u_p,\\quad y = C_p x_p,\\quad
        x_p^+ = A_p x_p + B_p v,\\quad x_c^+ = A_c x_c + B_r (r + u_s) + B_y y.

    Returns
    -------
    DiscreteSS
        State ``(x_p, x_c)``, inputs ``[r, u]``, outputs ``[y, v]``.
    """
    if abs(plant.dt - controller.ts) > 1e-12 * plant.dt:
        raise SamplingTimeError(f"controller.ts: expected the plant's dt = {plant.dt}, got {controller.ts}")
    if architecture not in ("serial", "parallel"):
        raise ParameterError(f"architecture: expected 'serial' or 'parallel', got {architecture!r}")
    if np.any(np.abs(plant.D) > 0):
        raise ParameterError("plant.D: expected a strictly proper plant (ZOH discretization has D = 0)")
    c = controller.ss()
    Ap, Bp, Cp = plant.A, plant.B, plant.C
    Ac, Br, By = c.A, c.B[:, [0]], c.B[:, [1]]
    Cc, Dr, Dy = c.C, c.D[0, 0], c.D[0, 1]
    npx, ncx = Ap.shape[0], Ac.shape[0]
    A = np.block([[Ap + Bp @ (Dy * Cp), Bp @ Cc], [By @ Cp, Ac]])
    Bu_ser = np.vstack([Bp * Dr, Br])
    Bu_par = np.vstack([Bp, np.zeros((ncx, 1))])
    Br_ = np.vstack([Bp * Dr, Br])
    Bu = Bu_ser if architecture == "serial" else Bu_par
    B = np.hstack([Br_, Bu])
    Cy = np.hstack([Cp, np.zeros((1, ncx))])
    Cv = np.hstack([Dy * Cp, Cc])
    C = np.vstack([Cy, Cv])
    D = np.array([[0.0, 0.0], [Dr, Dr if architecture == "serial" else 1.0]])
    return DiscreteSS(A, B, C, D, plant.dt)


#: EMPS rigid-body model identified by ``nnilc-opt identify DATA_EMPS.mat --map examples/emps_map.toml``
#: (IDIM-LS on the three complete trials; published: 95.1089 kg, 203.5034 N s/m, 20.3935 N, -3.1648 N).
EMPS_IDENTIFIED = {"M_kg": 95.0626, "Fv_Ns_per_m": 203.3150, "Fc_N": 20.4027, "offset_N": -3.1242, "gtau_N_per_V": 35.15065}


def _emps_rig(architecture: Architecture = "serial") -> Rig:
    # Janot, Gautier, Brunot (2019) EMPS benchmark: ball-screw stage, Ks = 0, +-10 V drive,
    # cascade controller vir = kp*kv*(qg - qm) - kv*dq. Viscous friction enters as the actuator's C.
    p = EMPS_IDENTIFIED
    return Rig(
        actuator=Actuator(M=p["M_kg"], C=p["Fv_Ns_per_m"], Ks=0.0, gain=p["gtau_N_per_V"]),
        friction=StaticFriction(Fc=p["Fc_N"], Fs=p["Fc_N"], vs=1e-3, Fv=0.0, v_eps=1e-4, offset=p["offset_N"]),
        controller=Controller.emps(),
        sensor=Sensor(noise_std_mm=0.0, bits=0),
        v_min=-10.0, v_max=10.0, ts=1e-3, architecture=architecture, name="emps",
    )


def preset_controller(name: str, ts: float) -> Controller:
    r"""The preset's feedback controller at the sampling time ``ts``.

    ``voice-coil``: the PI of paper Eq. 17 with its continuous gains kept, :math:`K_p = 0.12` V/mm and
    :math:`k_i = 0.5` V/(mm s), i.e. :math:`K_i = k_i t_s` per sample (``0.5e-3`` at 1 ms);
    ``emps``: the cascade controller rebuilt at ``ts`` (:meth:`Controller.emps`).
    """
    real("ts", ts, lo=0.0, lo_open=True)
    if name == "voice-coil":
        return Controller.pi(0.12, 0.5 * ts, ts)
    if name == "emps":
        return Controller.emps(ts=ts)
    raise ParameterError(f"preset: expected one of {sorted(RIG_PRESETS)}, got {name!r}")


RIG_PRESETS = {
    "voice-coil": lambda friction="default", architecture="serial": Rig(
        friction=friction_preset(friction), architecture=architecture, name="voice-coil"),
    "emps": lambda friction=None, architecture="serial": (
        _emps_rig(architecture) if friction in (None, "default")
        else _emps_rig(architecture).with_(friction=friction_preset(friction))),
}


def rig_preset(name: str = "voice-coil", friction: str | None = None, architecture: Architecture = "serial") -> Rig:
    """A named rig.

    ``voice-coil``: the paper's actuator (default parameters of :class:`Actuator`),
    PI of Eq. 17, ±1.5 V, 16-bit sensor over 400 mm; ``friction`` one of
    ``none``, ``paper-table1``, ``default`` (calibrated LuGre), ``static``.
    ``emps``: the EMPS ball-screw benchmark rig (published rigid-body model and controller).
    """
    if name not in RIG_PRESETS:
        raise ParameterError(f"preset: expected one of {sorted(RIG_PRESETS)}, got {name!r}")
    if name == "voice-coil":
        return RIG_PRESETS[name](friction or "default", architecture)
    return RIG_PRESETS[name](friction, architecture)
