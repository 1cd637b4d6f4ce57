"""Training metadata kept with a model: one :class:`TrainingRun` per call, the :class:`TrainingRecord`.

No torch here.
"""

from __future__ import annotations

import dataclasses
import datetime
from dataclasses import dataclass
from typing import Any, Literal

__all__ = ["TrainingRun", "TrainingRecord", "utc_now"]


def utc_now() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


@dataclass(frozen=True)
class TrainingRun:
    """One call of :func:`fit` or :meth:`TrainedEffortModel.fine_tune`.

    Attributes
    ----------
    kind : {"fit", "fine_tune"}
    epochs_requested, epochs_completed : int
        Full epochs asked for and finished (fewer if the time budget ran out).
    batches : int
        Adam steps taken in this run (including those of an unfinished epoch).
    stopped_by_budget : bool
        True if the run stopped because ``time_budget_s`` elapsed.
    time_budget_s : float or None
    elapsed_s : float
        Wall time of the run including feature computation.
    n_samples, n_new_samples : int
        Rows trained on, and rows added by this run.
    epoch_loss : float or None
        Mean normalized squared error over the last (possibly partial) epoch,
        accumulated before each step as Keras reports it; None if no batch ran.
    finished_utc : str
        ISO-8601 UTC time the run finished.
    loss_curve : tuple of float
        ``epoch_loss`` of every completed epoch, in order (the training curve;
        empty in files written before it was recorded).
    """

    kind: Literal["fit", "fine_tune"]
    epochs_requested: int
    epochs_completed: int
    batches: int
    stopped_by_budget: bool
    time_budget_s: float | None
    elapsed_s: float
    n_samples: int
    n_new_samples: int
    epoch_loss: float | None
    finished_utc: str
    loss_curve: tuple = ()


@dataclass(frozen=True)
class TrainingRecord:
    """Training metadata kept with, and saved with, a model.

    Attributes
    ----------
    n_references, n_samples : int
        Trials and rows in the stored training set.
    epochs_run : int
        Full epochs completed over all runs.
    steps : int
        Adam steps over all runs.
    final_loss : float
        Mean normalized squared error over the whole stored training set
        after the last run.
    final_rmse : float
        The same as an RMS error in the target's units
        (``sqrt(final_loss) * target_std``).
    runs : tuple of TrainingRun
        Every run in order; ``runs[-1]`` reports the last one.
    """

    n_references: int
    n_samples: int
    epochs_run: int
    steps: int
    final_loss: float
    final_rmse: float
    runs: tuple[TrainingRun, ...]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["runs"] = [dataclasses.asdict(r) for r in self.runs]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingRecord:
        kw = dict(d)
        kw["runs"] = tuple(TrainingRun(**{**r, "loss_curve": tuple(r.get("loss_curve", ()))}) for r in d["runs"])
        return cls(**kw)

    @property
    def loss_curve(self) -> tuple[float, ...]:
        """The training curve over all runs: ``epoch_loss`` per completed epoch (normalized MSE)."""
        return tuple(x for r in self.runs for x in r.loss_curve)
