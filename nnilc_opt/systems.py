r"""Any linear plant in: the ILC problem object and the one zero-order-hold discretization.

An ILC law learns from the closed loop's operators (IterativeLearningControl2.jl's
``ILCProblem(r, Gr, Gu)``): from the reference ``r`` and from the learned signal ``u`` to the
output ``y`` and to the command ``v``,

.. math::

    y = G_r\, r + G_u\, u, \qquad v = G_{vr}\, r + G_{vu}\, u,

with a sampling time. The learned signal enters either with the reference (*serial*, the
peer's ``:ref``: :math:`G_u = G_r = PC/(1+PC)`) or at the plant input (*parallel*, the peer's
``:input``: :math:`G_u = P/(1+PC)`). :class:`ILCProblem` holds these four maps as one discrete
state-space system with inputs ``[r, u]`` and outputs ``[y, v]`` (the form of
:func:`nnilc_opt.plant.closed_loop`), and is built

* from a :class:`~nnilc_opt.plant.Rig` (:meth:`ILCProblem.from_rig`),
* from a plant and a one-degree-of-freedom controller, python-control ``StateSpace`` /
  ``TransferFunction`` or ``scipy.signal`` systems, continuous or discrete
  (:meth:`ILCProblem.from_plant_controller`),
* from the closed loops directly, the peer's form (:meth:`ILCProblem.from_closed_loops`).

Every law's ``prepare``, :func:`nnilc_opt.stability.check` and
:func:`nnilc_opt.loop.run_campaign` (with :class:`nnilc_opt.loop.LinearPlant` built from a
problem) accept it. Names follow python-control: ``dt`` is the sampling time and
:meth:`ILCProblem.frequency_response` takes ``omega`` in rad/s and returns python-control's
``FrequencyResponseData``; :meth:`ILCProblem.to_control` gives the loop back as a
python-control system. Continuous systems are discretized by :func:`zoh`, the one ZOH of the
package. See ``docs/problem.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import ParameterError, SamplingTimeError
from .plant import Controller, DiscreteSS, Rig, Sensor, closed_loop

__all__ = ["zoh", "as_lti", "ILCProblem"]

Architecture = Literal["serial", "parallel"]


def zoh(A, B, dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Zero-order-hold discretization of :math:`\dot x = A x + B u` over ``dt``.

    .. math::

        \exp\!\left(\begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix} t_s\right)
        = \begin{bmatrix} A_d & B_d \\ 0 & I \end{bmatrix},

    exact for inputs held constant over each sample (Franklin, Powell, Workman, *Digital
    Control of Dynamic Systems*, 3rd ed., Sec. 4.3.3). ``C`` and ``D`` are unchanged.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    dt : float
        Sampling time, s (> 0).

    Returns
    -------
    Ad, Bd : ndarray
    """
    import scipy.linalg as sla

    if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(float(dt)) and dt > 0):
        raise SamplingTimeError(f"dt: expected a finite sampling time > 0 s, got {dt!r}")
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    n, m = A.shape[0], B.shape[1]
    if A.shape != (n, n) or not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ParameterError(f"A, B: expected a finite square A and B with as many rows, got {A.shape} and {B.shape}")
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = sla.expm(M * float(dt))
    return E[:n, :n], E[:n, n:]


def as_lti(sys, where: str = "sys") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float | None]:
    """``(A, B, C, D, dt)`` of a python-control, scipy.signal or :class:`DiscreteSS` system; ``dt`` is None when continuous.

    python-control: ``dt = 0`` or ``None`` is continuous, ``dt = True`` (unspecified sampling
    time) is refused. scipy: ``lti`` is continuous, ``dlti`` discrete (its ``dt``).
    """
    if isinstance(sys, DiscreteSS):
        return sys.A, sys.B, sys.C, sys.D, float(sys.dt)
    try:
        import control as ct
    except ImportError:  # pragma: no cover - control is a dependency
        ct = None
    if ct is not None and isinstance(sys, (ct.StateSpace, ct.TransferFunction)):
        if sys.dt is True:
            raise SamplingTimeError(f"{where}.dt: expected a numeric sampling time (python-control dt=True is unspecified)")
        s = ct.ss(sys)
        dt = None if (s.dt is None or s.dt == 0) else float(s.dt)
        return (np.atleast_2d(np.asarray(s.A, float)).reshape(s.nstates, s.nstates), np.asarray(s.B, float).reshape(s.nstates, -1),
                np.asarray(s.C, float).reshape(-1, s.nstates), np.atleast_2d(np.asarray(s.D, float)), dt)
    import scipy.signal as sig

    if isinstance(sys, (sig.lti, sig.dlti)):
        s = sys.to_ss()
        dt = None if isinstance(sys, sig.lti) else float(s.dt)
        n = np.atleast_2d(s.A).shape[0] if np.size(s.A) else 0
        return (np.asarray(s.A, float).reshape(n, n), np.asarray(s.B, float).reshape(n, -1),
                np.asarray(s.C, float).reshape(-1, n), np.atleast_2d(np.asarray(s.D, float)), dt)
    raise ParameterError(f"{where}: expected a python-control StateSpace/TransferFunction, a scipy.signal lti/dlti "
                         f"or a DiscreteSS, got {type(sys).__name__}")


def _siso(sys, where: str):
    A, B, C, D, dt = as_lti(sys, where)
    if B.shape[1] != 1 or C.shape[0] != 1:
        raise ParameterError(f"{where}: expected a SISO system, got {C.shape[0]} outputs and {B.shape[1]} inputs")
    return A, B, C, D.reshape(1, 1), dt


def _discrete(sys, dt: float | None, where: str) -> DiscreteSS:
    """A SISO system as a :class:`DiscreteSS` at ``dt`` (continuous ones ZOH-discretized)."""
    A, B, C, D, sdt = _siso(sys, where)
    if sdt is None:
        if dt is None:
            raise SamplingTimeError(f"dt: expected a sampling time to discretize the continuous {where}")
        Ad, Bd = zoh(A, B, dt)
        return DiscreteSS(Ad, Bd, C, D, float(dt))
    if dt is not None and abs(sdt - dt) > 1e-12 * dt:
        raise SamplingTimeError(f"{where}.dt: expected {dt} s, got {sdt} s")
    return DiscreteSS(A, B, C, D, sdt)


def _one_dof(A, B, C, D, dt: float) -> Controller:
    """A controller ``v = K(s or z) (r_c - y)`` as the package's two-degree-of-freedom :class:`Controller`."""
    n = A.shape[0]
    if n == 0:
        A, B, C = np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1))  # a static gain: one inert state
        n = 1
    b = B[:, 0]
    return Controller(tuple(map(tuple, A)), tuple(b), tuple(-b), tuple(C[0]), float(D[0, 0]), -float(D[0, 0]),
                      float(dt), integrator=None, name="controller", description="one-degree-of-freedom controller")


def _block_loop(yr: DiscreteSS, yu: DiscreteSS | None, vr: DiscreteSS | None, vu: DiscreteSS | None,
                dt: float) -> DiscreteSS:
    """Inputs ``[r, u]``, outputs ``[y, v]`` from SISO channels (block-diagonal; ``yu=None``: u shares ``yr``'s
    states, the serial architecture; missing command channels give zero command rows)."""
    blocks = []  # (system, input column(s), output row)
    blocks.append((yr, (0,) if yu is not None else (0, 1), 0))
    if yu is not None:
        blocks.append((yu, (1,), 0))
    if vr is not None:
        blocks.append((vr, (0,) if vu is not None else (0, 1), 1))
    if vu is not None:
        blocks.append((vu, (1,), 1))
    n = sum(s.nx for s, _, _ in blocks)
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    C = np.zeros((2, n))
    D = np.zeros((2, 2))
    i = 0
    for s, cols, row in blocks:
        k = s.nx
        A[i:i + k, i:i + k] = s.A
        for c in cols:
            B[i:i + k, c] = s.B[:, 0]
            D[row, c] += s.D[0, 0]
        C[row, i:i + k] = s.C[0]
        i += k
    return DiscreteSS(A, B, C, D, dt)


@dataclass(frozen=True, eq=False)
class ILCProblem:
    r"""The nominal model an ILC law learns from: the closed loop's maps from ``[r, u]`` to ``[y, v]``.

    .. math::

        \begin{bmatrix} y \\ v \end{bmatrix} =
        \begin{bmatrix} G_r & G_u \\ G_{vr} & G_{vu} \end{bmatrix}
        \begin{bmatrix} r \\ u \end{bmatrix}

    (IterativeLearningControl2.jl's ``ILCProblem(r, Gr, Gu)`` plus the command maps the
    constrained law needs; the reference is not part of the problem here, it comes with
    each trial). Build it with :meth:`from_rig`, :meth:`from_plant_controller` or
    :meth:`from_closed_loops` rather than by hand.

    Parameters
    ----------
    loop : DiscreteSS
        Inputs ``[r, u]``, outputs ``[y, v]``, sampling time ``loop.dt`` (s).
    architecture : {"serial", "parallel"}
        Where ``u`` enters: with the reference (serial) or at the plant input (parallel).
    v_min, v_max : float
        Limits of the command ``v`` (default unbounded).
    name : str
    y_unit, v_unit : str
        Units of the output and of the command (the learned signal has ``y_unit`` in the
        serial architecture, ``v_unit`` in the parallel one).
    has_command : bool
        False when the command maps are unknown (their rows of ``loop`` are zero); the
        constrained law refuses such a problem.
    sensor : Sensor or None
        Stroke and noise of the position sensor, if known (the session bounds ``r + u`` by
        the stroke; ``None`` is "no position bound").
    other : DiscreteSS or None
        The loop of the other architecture, when the source defines it.
    rig : Rig or None
        The rig the problem was built from (:meth:`from_rig`): its friction and actuator
        give the constrained law's friction prior.
    """

    loop: DiscreteSS
    architecture: Architecture = "serial"
    v_min: float = -math.inf
    v_max: float = math.inf
    name: str = "problem"
    y_unit: str = "mm"
    v_unit: str = "V"
    has_command: bool = True
    sensor: Sensor | None = None
    other: DiscreteSS | None = None
    rig: Rig | None = None

    def __post_init__(self):
        if not isinstance(self.loop, DiscreteSS):
            raise ParameterError(f"problem.loop: expected a DiscreteSS with inputs [r, u] and outputs [y, v], "
                                 f"got {type(self.loop).__name__}")
        if self.loop.B.shape[1] != 2 or self.loop.C.shape[0] != 2:
            raise ParameterError(f"problem.loop: expected 2 inputs [r, u] and 2 outputs [y, v], got "
                                 f"{self.loop.B.shape[1]} inputs and {self.loop.C.shape[0]} outputs")
        if self.architecture not in ("serial", "parallel"):
            raise ParameterError(f"problem.architecture: expected 'serial' or 'parallel', got {self.architecture!r}")
        for f in ("v_min", "v_max"):
            v = getattr(self, f)
            if not isinstance(v, (int, float, np.floating)) or math.isnan(float(v)):
                raise ParameterError(f"problem.{f}: expected a number (±inf allowed), got {v!r}")
        if not self.v_min < self.v_max or self.v_min > 0 or self.v_max < 0:
            raise ParameterError(f"problem.v_max: expected v_min < v_max with 0 in [v_min, v_max], got "
                                 f"[{self.v_min}, {self.v_max}]")
        if self.sensor is not None and not isinstance(self.sensor, Sensor):
            raise ParameterError(f"problem.sensor: expected a Sensor or None, got {type(self.sensor).__name__}")
        if self.other is not None and (not isinstance(self.other, DiscreteSS)
                                       or abs(self.other.dt - self.loop.dt) > 1e-12 * self.loop.dt):
            raise ParameterError("problem.other: expected a DiscreteSS with the loop's dt")
        if self.rig is not None and not isinstance(self.rig, Rig):
            raise ParameterError(f"problem.rig: expected a Rig or None, got {type(self.rig).__name__}")
        if not isinstance(self.has_command, (bool, np.bool_)):
            raise ParameterError(f"problem.has_command: expected a bool, got {self.has_command!r}")

    # ------------------------------------------------------------------ what the code reads
    @property
    def dt(self) -> float:
        """Sampling time, s (python-control's name)."""
        return float(self.loop.dt)

    @property
    def ts(self) -> float:
        """Sampling time, s (the name the rest of the package uses)."""
        return float(self.loop.dt)

    @property
    def u_unit(self) -> str:
        return self.y_unit if self.architecture == "serial" else self.v_unit

    @property
    def friction(self):
        """The source rig's friction model (``None`` without a rig)."""
        return None if self.rig is None else self.rig.friction

    @property
    def actuator(self):
        """The source rig's actuator (``None`` without a rig)."""
        return None if self.rig is None else self.rig.actuator

    def closed_loop(self, architecture: Architecture | None = None) -> DiscreteSS:
        """The loop with inputs ``[r, u]`` and outputs ``[y, v]`` for ``architecture`` (default the problem's)."""
        arch = architecture or self.architecture
        if arch == self.architecture:
            return self.loop
        if arch not in ("serial", "parallel"):
            raise ParameterError(f"architecture: expected 'serial' or 'parallel', got {arch!r}")
        if self.other is None:
            raise ParameterError(f"architecture: this problem defines only the {self.architecture!r} loop, got {arch!r}")
        return self.other

    def with_architecture(self, architecture: Architecture) -> "ILCProblem":
        """The same problem with the learned signal entering at the other point (when the source defines it)."""
        from dataclasses import replace

        if architecture == self.architecture:
            return self
        return replace(self, loop=self.closed_loop(architecture), other=self.loop, architecture=architecture)

    def channel(self, out: str = "y", inp: str = "u") -> DiscreteSS:
        """One SISO channel, ``out`` in {"y", "v"}, ``inp`` in {"r", "u"} (structurally minimal, see ``LiftedLoop.siso``)."""
        from .lifted import structural_siso

        if out not in ("y", "v") or inp not in ("r", "u"):
            raise ParameterError(f"out/inp: expected 'y'|'v' and 'r'|'u', got {out!r}, {inp!r}")
        return structural_siso(self.loop, {"y": 0, "v": 1}[out], {"r": 0, "u": 1}[inp])

    def to_control(self):
        """The loop as a python-control ``StateSpace`` (inputs ``r, u``; outputs ``y, v``; ``dt``)."""
        import control as ct

        s = self.loop
        return ct.ss(s.A, s.B, s.C, s.D, s.dt, inputs=["r", "u"], outputs=["y", "v"], name=self.name)

    def frequency_response(self, omega=None, *, out: str = "y", inp: str = "u"):
        """python-control's ``frequency_response`` of one channel (``omega`` in rad/s; ``FrequencyResponseData``)."""
        import control as ct

        s = self.channel(out, inp)
        sys = ct.ss(s.A, s.B, s.C, s.D, s.dt)
        return sys.frequency_response(omega) if omega is not None else sys.frequency_response()

    def freqresp_hz(self, freqs_hz, *, out: str = "y", inp: str = "u") -> np.ndarray:
        """Complex response of one channel at ``freqs_hz`` (Hz), as the checker evaluates it."""
        from .plant import freqresp

        return freqresp(self.channel(out, inp), freqs_hz)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_rig(cls, rig: Rig, architecture: Architecture | None = None) -> "ILCProblem":
        """The linear closed loop of a rig (no friction, no saturation), its limits, sensor and name."""
        if not isinstance(rig, Rig):
            raise ParameterError(f"rig: expected a Rig, got {type(rig).__name__}")
        arch = architecture or rig.architecture
        oth = "parallel" if arch == "serial" else "serial"
        return cls(loop=rig.closed_loop(arch), architecture=arch, v_min=float(rig.v_min), v_max=float(rig.v_max),
                   name=rig.name, y_unit="mm", v_unit="V", has_command=True, sensor=rig.sensor,
                   other=rig.closed_loop(oth), rig=rig.with_(architecture=arch))

    @classmethod
    def from_plant_controller(cls, plant, controller, dt: float | None = None, architecture: Architecture = "serial",
                              v_min: float = -math.inf, v_max: float = math.inf, *,
                              discretization: Literal["separate", "closed-loop"] = "separate",
                              name: str = "problem", y_unit: str = "mm", v_unit: str = "V",
                              sensor: Sensor | None = None) -> "ILCProblem":
        r"""The loop of a plant ``P`` and a one-degree-of-freedom controller ``K`` acting on ``e = r_c - y``.

        .. math::

            v = K\,(r + u_s - y) + u_p, \qquad y = P\,v,

        (``u_s`` in the serial, ``u_p`` in the parallel architecture), so that
        :math:`G_r = PK/(1+PK)` and :math:`G_u = G_r` (serial) or :math:`P/(1+PK)` (parallel).

        Parameters
        ----------
        plant, controller : python-control, scipy.signal or DiscreteSS system
            SISO; continuous or discrete (a discrete one must have ``dt``). ``controller`` may
            also be the package's two-degree-of-freedom :class:`~nnilc_opt.plant.Controller`.
        dt : float, optional
            Sampling time, s; required when a system is continuous.
        architecture : {"serial", "parallel"}
        v_min, v_max : float
            Command limits (default unbounded).
        discretization : {"separate", "closed-loop"}
            For continuous systems: ``"separate"`` (default) ZOH-discretizes the plant and the
            controller each, then closes the loop in discrete time (the loop that runs on a
            digital controller); ``"closed-loop"`` closes the loop in continuous time and
            ZOH-discretizes the closed loops (IterativeLearningControl2.jl's
            ``c2d(feedback(P*C), Ts)``). The plant must be strictly proper.
        """
        if discretization not in ("separate", "closed-loop"):
            raise ParameterError(f"discretization: expected 'separate' or 'closed-loop', got {discretization!r}")
        if architecture not in ("serial", "parallel"):
            raise ParameterError(f"architecture: expected 'serial' or 'parallel', got {architecture!r}")
        Ap, Bp, Cp, Dp, pdt = _siso(plant, "plant")
        if np.any(np.abs(Dp) > 0):
            raise ParameterError("plant.D: expected a strictly proper plant (D = 0)")
        if isinstance(controller, Controller):
            cdt, kctrl = float(controller.ts), controller
        else:
            Ak, Bk, Ck, Dk, cdt = _siso(controller, "controller")
            kctrl = None
        if pdt is not None:
            dt = pdt if dt is None else dt
        if cdt is not None:
            dt = cdt if dt is None else dt
        if dt is None:
            raise SamplingTimeError("dt: expected a sampling time for continuous plant and controller")
        for nm, sdt in (("plant", pdt), ("controller", cdt)):
            if sdt is not None and abs(sdt - dt) > 1e-12 * dt:
                raise SamplingTimeError(f"{nm}.dt: expected {dt} s, got {sdt} s")
        loops = {}
        if discretization == "closed-loop":
            if pdt is not None or cdt is not None:
                raise ParameterError("discretization: 'closed-loop' needs a continuous plant and controller")
            # closed_loop's algebra is the same in continuous time (x' for x+); then one ZOH
            pc = DiscreteSS(Ap, Bp, Cp, Dp, dt)
            kc = _one_dof(Ak, Bk, Ck, Dk, dt)
            for arch in ("serial", "parallel"):
                c = closed_loop(pc, kc, arch)
                Ad, Bd = zoh(c.A, c.B, dt)
                loops[arch] = DiscreteSS(Ad, Bd, c.C, c.D, dt)
        else:
            if pdt is None:
                Ad, Bd = zoh(Ap, Bp, dt)
                pd = DiscreteSS(Ad, Bd, Cp, Dp, dt)
            else:
                pd = DiscreteSS(Ap, Bp, Cp, Dp, dt)
            if kctrl is None:
                if cdt is None:
                    Akd, Bkd = zoh(Ak, Bk, dt) if Ak.shape[0] else (Ak, Bk)
                    kctrl = _one_dof(Akd, Bkd, Ck, Dk, dt)
                else:
                    kctrl = _one_dof(Ak, Bk, Ck, Dk, dt)
            for arch in ("serial", "parallel"):
                loops[arch] = closed_loop(pd, kctrl, arch)
        oth = "parallel" if architecture == "serial" else "serial"
        return cls(loop=loops[architecture], architecture=architecture, v_min=float(v_min), v_max=float(v_max),
                   name=name, y_unit=y_unit, v_unit=v_unit, has_command=True, sensor=sensor, other=loops[oth])

    @classmethod
    def from_closed_loops(cls, Gr, Gu=None, dt: float | None = None, Gvr=None, Gvu=None,
                          architecture: Architecture = "parallel", v_min: float = -math.inf, v_max: float = math.inf,
                          *, name: str = "problem", y_unit: str = "mm", v_unit: str = "V",
                          sensor: Sensor | None = None) -> "ILCProblem":
        r"""The peer's form: the closed loops from the reference (``Gr``) and from the plant input (``Gu``).

        ``Gr`` maps ``r`` to ``y`` (:math:`PC/(1+PC)`), ``Gu`` the plant-input injection to ``y``
        (:math:`P/(1+PC)`); ``Gvr``, ``Gvu`` the same to the command. Continuous systems are
        ZOH-discretized at ``dt``. The serial loop (learned signal with the reference) uses
        ``Gr`` (and ``Gvr``) for ``u`` as well; the parallel one needs ``Gu`` (and ``Gvu``).
        Without command maps the command rows are zero, ``has_command`` is False and the
        constrained law refuses the problem.
        """
        if architecture not in ("serial", "parallel"):
            raise ParameterError(f"architecture: expected 'serial' or 'parallel', got {architecture!r}")
        yr = _discrete(Gr, dt, "Gr")
        dt = yr.dt
        yu = None if Gu is None else _discrete(Gu, dt, "Gu")
        vr = None if Gvr is None else _discrete(Gvr, dt, "Gvr")
        vu = None if Gvu is None else _discrete(Gvu, dt, "Gvu")
        if architecture == "parallel" and yu is None:
            raise ParameterError("Gu: expected the plant-input-to-output closed loop for the parallel architecture")
        if vu is not None and vr is None:
            raise ParameterError("Gvr: expected the reference-to-command map together with Gvu")
        cmd_serial = vr is not None
        cmd_parallel = vr is not None and vu is not None
        serial = _block_loop(yr, None, vr, None, dt)
        parallel = None if yu is None else _block_loop(yr, yu, vr if cmd_parallel else None,
                                                         vu if cmd_parallel else None, dt)
        loop, other = (serial, parallel) if architecture == "serial" else (parallel, serial)
        has_cmd = cmd_serial if architecture == "serial" else cmd_parallel
        return cls(loop=loop, architecture=architecture, v_min=float(v_min), v_max=float(v_max), name=name,
                   y_unit=y_unit, v_unit=v_unit, has_command=bool(has_cmd), sensor=sensor, other=other)
