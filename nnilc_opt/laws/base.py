"""What every ILC law shares: the model it may know, the update result, the protocol.

A law is a small frozen settings dataclass with two methods (the design of F. Bagge
Carlson's IterativeLearningControl2.jl: one small immutable type per law and one trial loop,
:mod:`nnilc_opt.loop`):

* ``prepare(model, N) -> Workspace`` does all expensive work once
  (lifted operators, factorizations, Riccati gains, QP set-up);
* ``update(ws, u, e, trial=None) -> Update`` returns the next learned signal
  from the current one and the (filtered) error of the trial just run;
* ``linear_form(ws) -> LinearUpdate`` (:mod:`nnilc_opt.laws.linear`) is what one update
  is on the linear loop: the homogeneous map, its adjoint and its frequency response.
  The convergence checker reads only this, so a law written in one file is checked
  with no edit to the checker. A law may also offer ``linear_workspace(model, N)``, the
  workspace its linear form needs (default: ``prepare``), when ``prepare`` does work the
  linear form does not need (the constrained law's QP set-up).

Optional hooks are explicit protocols (:class:`ReferenceChangeHook`, :class:`LinearWorkspaceHook`): a law
has a hook when it defines the method; :func:`reference_change_hook` and :func:`linear_workspace_hook`
return it or ``None``, and nothing else looks for hooks by name.

Each law's workspace is a named dataclass (:class:`Workspace` and one subclass per law) whose fields
say what ``prepare`` built and what the law carries from trial to trial.

The model handed to ``prepare`` is a :class:`~nnilc_opt.plant.Rig` or an
:class:`~nnilc_opt.systems.ILCProblem` (any linear loop, from python-control or scipy).

A law never simulates and never reaches into a solver's internals; the loop
never knows which law it runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from ..errors import ParameterError
from ..validation import real
from ..lifted import LiftedLoop
from ..plant import Rig

__all__ = ["Update", "Law", "Workspace", "ReferenceChangeHook", "LinearWorkspaceHook", "reference_change_hook",
           "linear_workspace_hook", "model_loop", "is_model", "check_weight"]


@dataclass(frozen=True, eq=False)
class Update:
    """The result of one law update.

    Attributes
    ----------
    u : ndarray
        Next learned signal.
    status : str
        ``"ok"``, or a law-specific status (``"optimal"``, ``"fallback-infeasible"``, ...).
    info : dict
        Diagnostics (solver iterations, predicted command, margin, ...).
    """

    u: np.ndarray
    status: str = "ok"
    info: dict = field(default_factory=dict)


@dataclass(eq=False)
class Workspace:
    """Per-campaign state of a law: what ``prepare`` built plus running history.

    The base holds what every law has: the law, the nominal model and its lifted loop. Each law
    subclasses it with named fields (e.g. :class:`~nnilc_opt.laws.plant_inversion.PlantInversionWorkspace`).
    A workspace is mutable on purpose (the running history); the session saves every field that is plain
    data after each trial and rebuilds the rest with ``prepare`` on restore.
    """

    law: Any
    model: Any
    loop: LiftedLoop

    @property
    def N(self) -> int:
        """Trial length, samples."""
        return self.loop.N


class Law(Protocol):
    """What the loop and the checker call: ``prepare``, ``update`` and ``linear_form``."""

    name: str

    def prepare(self, model: Rig, N: int) -> Workspace: ...

    def update(self, ws: Workspace, u: np.ndarray, e: np.ndarray, trial=None) -> Update: ...

    def linear_form(self, ws: Workspace): ...


@runtime_checkable
class ReferenceChangeHook(Protocol):
    """Optional: a law that chooses (or corrects) the start signal of a new reference itself.

    ``on_reference_change(ws, r_new, u_candidate) -> u_start`` is called by the session at every reference
    change, with the candidate start signal (the kept, zeroed or seeded one); the law returns the signal to
    apply (e.g. constrained NOILC projects it onto its limits with its own margin). Without the hook the
    session projects seeded start signals itself (:mod:`nnilc_opt.projection`).
    """

    def on_reference_change(self, ws: Workspace, r_new: np.ndarray, u_candidate: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class LinearWorkspaceHook(Protocol):
    """Optional: ``linear_workspace(model, N)``, the workspace ``linear_form`` needs when ``prepare`` does
    work the linear form does not need (the constrained law's QP set-up)."""

    def linear_workspace(self, model: Rig, N: int) -> Workspace: ...


def reference_change_hook(law) -> Callable | None:
    """The law's :class:`ReferenceChangeHook` method, or ``None`` if it has none."""
    return law.on_reference_change if isinstance(law, ReferenceChangeHook) else None


def linear_workspace_hook(law) -> Callable | None:
    """The law's :class:`LinearWorkspaceHook` method, or ``None`` if it has none."""
    return law.linear_workspace if isinstance(law, LinearWorkspaceHook) else None


def is_model(model) -> bool:
    """A nominal model: a :class:`Rig` or an :class:`~nnilc_opt.systems.ILCProblem`."""
    from ..systems import ILCProblem

    return isinstance(model, (Rig, ILCProblem))


def model_loop(model: Rig, N: int) -> LiftedLoop:
    """Validate the model handed to ``prepare`` and build its lifted loop."""
    if not is_model(model):
        raise ParameterError(f"model: expected a Rig or an ILCProblem (the nominal model), got {type(model).__name__}")
    if not isinstance(N, (int, np.integer)) or N < 2:
        raise ParameterError(f"N: expected an integer >= 2, got {N!r}")
    return LiftedLoop.from_rig(model, int(N))


def check_weight(owner: str, name: str, value, *, positive: bool = False) -> None:
    """A law's weight or gain ``owner.name``: a finite number > 0 (``positive``) or >= 0."""
    real(f"{owner}.{name}", value, lo=0.0, lo_open=positive)
