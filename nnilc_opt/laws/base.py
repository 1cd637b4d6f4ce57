"""What every ILC law shares: the model it may know, the update result, the protocol.

A law is a small frozen settings dataclass with two methods (the
IterativeLearningControl2.jl design, see ``../shared/STYLE.md``):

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

The model handed to ``prepare`` is a :class:`~nnilc_opt.plant.Rig` or an
:class:`~nnilc_opt.systems.ILCProblem` (any linear loop, from python-control or scipy).

A law never simulates and never reaches into a solver's internals; the loop
never knows which law it runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..errors import ParameterError
from ..lifted import LiftedLoop
from ..plant import Rig

__all__ = ["Update", "Law", "Workspace", "model_loop", "is_model", "check_weight"]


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


class Workspace:
    """Mutable per-campaign state of a law (what ``prepare`` built plus running history)."""

    def __init__(self, law: Any, model: Rig, loop: LiftedLoop, **items):
        self.law = law
        self.model = model
        self.loop = loop
        self.N = loop.N
        self.__dict__.update(items)


class Law(Protocol):
    name: str

    def prepare(self, model: Rig, N: int) -> Workspace: ...

    def update(self, ws: Workspace, u: np.ndarray, e: np.ndarray, trial=None) -> Update: ...

    def linear_form(self, ws: Workspace): ...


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
    ok = isinstance(value, (int, float)) and np.isfinite(value) and (value > 0 if positive else value >= 0)
    if not ok:
        raise ParameterError(f"{owner}.{name}: expected a finite number {'> 0' if positive else '>= 0'}, got {value!r}")
