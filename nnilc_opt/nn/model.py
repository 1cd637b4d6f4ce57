"""The trained effort network: :func:`fit` and :class:`TrainedEffortModel` (predict, assess, fine-tune, save, load).

The network is the paper's MLP (Sec. V): hidden layers of 8, 16 and 8 neurons, ReLU, a linear output,
normalized inputs and target, Adam on the mean squared error, 100 epochs, batch size 128. It predicts
the nonlinear part ``u_n`` of the converged ILC effort from the reference (paper, Eq. 9). Importing
this module does not import torch; training, predicting and loading do (:mod:`nnilc_opt.nn.train`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..errors import ConfigError, SignalError
from .domain import TrainingDomain
from .features import Normalizer, check_ts, readonly, reference_features, training_rows
from .io import load_model, save_model
from .records import TrainingRecord, TrainingRun, utc_now
from .settings import NNSettings, is_int, is_real

if TYPE_CHECKING:  # pragma: no cover
    from .train import TrainState

__all__ = ["TrainedEffortModel", "fit", "fit_many", "require_torch"]


def require_torch() -> None:
    """Raise :class:`~nnilc_opt.errors.MissingExtraError` (one line naming the extra ``nn``) unless torch is
    installed. Imports torch (through :mod:`nnilc_opt.nn.train`): call it where a network is about to be
    trained or evaluated, before expensive work that would be lost without it."""
    from . import train  # noqa: F401


class TrainedEffortModel:
    """A trained effort network with its normalization, settings and training data.

    Built by :func:`fit` or :meth:`load`; never mutated -- :meth:`fine_tune`
    returns a new model.  The object keeps the training set (features and
    targets), the Adam moments and the shuffling generator's state, so
    fine-tuning continues exactly where training stopped:
    ``fit(epochs=a)`` followed by ``fine_tune([], [], epochs=b)`` gives the
    same weights, bit for bit, as ``fit(epochs=a + b)``, saved and reloaded
    or not.

    Attributes
    ----------
    settings : NNSettings
    normalizer : Normalizer
    ts : float
        Sampling time (s) of the training references; used by
        :meth:`fine_tune` for new references.
    training : TrainingRecord
    """

    def __init__(
        self,
        settings: NNSettings,
        normalizer: Normalizer,
        ts: float,
        training: TrainingRecord,
        state: TrainState,
        train_features: np.ndarray,
        train_targets: np.ndarray,
        segment_lengths: Sequence[int],
        domain: TrainingDomain | None = None,
    ) -> None:
        self.settings = settings
        self.normalizer = normalizer
        self.ts = float(ts)
        self.training = training
        self._state = state
        self._train_features = readonly(train_features)
        self._train_targets = readonly(train_targets)
        self._segments = tuple(int(s) for s in segment_lengths)
        self._sizes = settings.layer_sizes()
        self._acts = settings.activations
        if domain is None:
            domain = TrainingDomain.from_rows(settings.features, self._train_features)
        self.domain = domain

    # -- inspection ---------------------------------------------------------

    @property
    def features(self) -> tuple[str, ...]:
        """Feature names in input-column order."""
        return self.settings.features

    def with_domain(self, **extra: Any) -> TrainedEffortModel:
        """The same network with ``extra`` figures added to its :attr:`domain` (``domain.extra``)."""
        dom = dataclasses.replace(self.domain, extra={**self.domain.extra, **extra})
        return TrainedEffortModel(self.settings, self.normalizer, self.ts, self.training, self._state,
                                  self._train_features, self._train_targets, self._segments, dom)

    def assess(self, r: np.ndarray, ts: float) -> dict[str, Any]:
        """Where reference ``r`` lies relative to the training domain.

        Returns ``{"coverage", "range_distance", "covered"}``: the fraction of covered samples,
        the distance outside the training ranges (see :class:`TrainingDomain`) and the
        per-sample flags (bool array, shape (N,)).
        """
        x = reference_features(r, ts, self.settings.features, self.settings.v_smooth_mm_s)
        cov = self.domain.covered(x)
        return {"coverage": float(np.mean(cov)), "range_distance": float(np.max(self.domain.range_excess(x))),
                "covered": cov}

    def state_dict(self) -> dict[str, np.ndarray]:
        """Copies of the weights and biases, ``layers.{l}.weight`` (out, in) and ``layers.{l}.bias``."""
        flat, out, off = self._state.params.numpy(), {}, 0
        for l, (n_in, n_out) in enumerate(zip(self._sizes[:-1], self._sizes[1:])):
            out[f"layers.{l}.weight"] = flat[off : off + n_out * n_in].reshape(n_out, n_in).copy()
            off += n_out * n_in
            out[f"layers.{l}.bias"] = flat[off : off + n_out].copy()
            off += n_out
        return out

    # -- the stored state (read by nnilc_opt.nn.io) ------------------------------

    @property
    def state(self) -> TrainState:
        """Parameters, Adam moments and step, shuffling generator (:class:`nnilc_opt.nn.train.TrainState`)."""
        return self._state

    @property
    def train_features(self) -> np.ndarray:
        """The stored training inputs (n, F), raw units, read-only."""
        return self._train_features

    @property
    def train_targets(self) -> np.ndarray:
        """The stored training targets (n,), read-only."""
        return self._train_targets

    @property
    def segment_lengths(self) -> tuple[int, ...]:
        """Samples per stored training reference."""
        return self._segments

    def to_module(self) -> Any:
        """An equivalent ``torch.nn.Sequential`` (float64) acting on normalized inputs."""
        from .train import to_module

        return to_module(self._state, self.settings)

    # -- prediction ---------------------------------------------------------

    def _predict_rows(self, x: np.ndarray) -> np.ndarray:
        from .train import predict_rows

        return self.normalizer.denormalize_targets(predict_rows(self._state, self.settings,
                                                                self.normalizer.normalize_features(x)))

    def predict(self, r: np.ndarray, ts: float) -> np.ndarray:
        """Predicted nonlinear effort ``u_n`` for one reference.

        Parameters
        ----------
        r : ndarray, shape (N,)
            Reference position (mm), finite, ``N >= 4``.
        ts : float
            Sampling time (s).  Features are physical (mm/s, ...), so ``ts``
            may differ from the training sampling time.

        Returns
        -------
        ndarray, shape (N,)
            ``u_n[k] = mu_u + sigma_u f_theta((x[k] - mu) / sigma)`` in the
            target's units (V for ILC efforts).
        """
        x = reference_features(r, ts, self.settings.features, self.settings.v_smooth_mm_s)
        return self._predict_rows(x)

    def predict_batch(self, references: np.ndarray, ts: float) -> np.ndarray:
        """:meth:`predict` for a batch ``(B, N)`` of references; returns ``(B, N)``.

        Runs one forward pass over all ``B N`` rows; rows agree with
        :meth:`predict` to rounding (different matrix shapes may round
        differently).
        """
        try:
            rb = np.asarray(references, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise SignalError(f"references must be a 2-D float array (B, N): {exc}") from None
        if rb.ndim != 2 or rb.shape[0] == 0:
            raise SignalError(f"references must be 2-D of shape (B, N) with B >= 1, got shape {rb.shape}")
        feats = self.settings.features
        x = np.concatenate(
            [reference_features(r, ts, feats, self.settings.v_smooth_mm_s) for r in rb], axis=0
        )
        return self._predict_rows(x).reshape(rb.shape)

    # -- online update ------------------------------------------------------

    def fine_tune(
        self,
        references: Sequence[np.ndarray] | np.ndarray,
        targets: Sequence[np.ndarray] | np.ndarray,
        epochs: int,
        time_budget_s: float | None = None,
        ts: float | None = None,
        labels: Sequence[str] | None = None,
        progress: bool = False,
    ) -> TrainedEffortModel:
        """Continue training on the union of the stored and the new data.

        Starts from the current weights, Adam moments and generator state,
        appends the new trials to the stored training set, and runs up to
        ``epochs`` epochs over all of it with the same batch size and
        learning rate.  The normalizer is kept.  This model is unchanged.

        Parameters
        ----------
        references, targets : list of 1-D arrays or 2-D arrays (B, N)
            New trials; may be empty (``[]``) to continue on the stored data.
        epochs : int
            Epochs to run, ``>= 0`` (0 only stores the new data).
        time_budget_s : float or None
            Wall-time budget (s) measured from the call.  Training stops
            before the first mini-batch that would start after it; the
            overrun is one mini-batch (~0.1 ms) plus the final pass over
            all rows that computes ``final_loss`` (~7 ms for 180,000
            rows).  The returned
            model's ``training.runs[-1]`` reports epochs completed, batches
            and whether the budget stopped it.
        ts : float or None
            Sampling time of the new references; default the model's ``ts``.
        labels : sequence of str, optional
            Names of the new references, appended to ``domain.references``.
        progress : bool
            Show a progress bar (tqdm, on a terminal only).

        Returns
        -------
        TrainedEffortModel
        """
        t0 = time.perf_counter()
        if not is_int(epochs) or epochs < 0:
            raise ConfigError(f"epochs must be an int >= 0, got {epochs!r}")
        if time_budget_s is not None and (
            not is_real(time_budget_s) or not math.isfinite(time_budget_s) or time_budget_s <= 0
        ):
            raise ConfigError(f"time_budget_s must be None or a finite float > 0 (s), got {time_budget_s!r}")
        ts_new = self.ts if ts is None else check_ts(ts)
        x_new, y_new, seg_new = training_rows(references, targets, ts_new, self.settings, allow_empty=True)
        x_all = np.concatenate([self._train_features, x_new], axis=0)
        y_all = np.concatenate([self._train_targets, y_new])
        opt = self._state.clone()
        deadline = None if time_budget_s is None else t0 + float(time_budget_s)
        new_labels = list(labels) if labels is not None else [f"fine-tune-{len(self._segments) + i}"
                                                              for i in range(len(seg_new))]
        domain = TrainingDomain.from_rows(self.settings.features, x_all, [*self.domain.references, *new_labels],
                                          self.domain.bins, self.domain.extra)
        return _record_run(
            "fine_tune", self.settings, self.normalizer, self.ts, opt, x_all, y_all,
            list(self._segments) + seg_new, int(epochs), deadline, time_budget_s, x_new.shape[0],
            t0, self.training.runs, self.training.epochs_run, domain, progress,
        )

    # -- persistence --------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model to one ``.npz`` file (atomically, via a temporary file).

        The archive holds a JSON header (format name and version, settings,
        feature set, architecture, sampling time, training record, torch and
        numpy versions, creation date, Adam step) and float64 arrays
        (parameters, Adam moments, normalizer, training set, generator state),
        plus a SHA-256 digest of all of it.  Nothing is pickled; see
        ``docs/nn.md``.
        """
        save_model(self, path)

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], expected_features: Sequence[str] | None = None
    ) -> TrainedEffortModel:
        """Read a model written by :meth:`save`.

        Parameters
        ----------
        path : path-like
        expected_features : sequence of str, optional
            If given, the file's feature set must equal it (same names, same
            order).

        Raises
        ------
        ModelFileError
            If the file is missing, truncated or corrupt (unreadable archive,
            CRC or SHA-256 mismatch), of another format or version, lacks a
            key, has inconsistent shapes, or its feature set differs from
            ``expected_features``; the message names what is wrong.
        """
        return load_model(cls, path, expected_features)

    def __repr__(self) -> str:
        t = self.training
        return (
            f"TrainedEffortModel(features={self.features}, layers={self._sizes}, "
            f"activations={self.settings.activations}, n_samples={t.n_samples}, "
            f"epochs_run={t.epochs_run}, final_rmse={t.final_rmse:.4g})"
        )



def _record_run(
    kind: Literal["fit", "fine_tune"],
    settings: NNSettings,
    normalizer: Normalizer,
    ts: float,
    state: TrainState,
    x_raw: np.ndarray,
    y_raw: np.ndarray,
    segments: list[int],
    epochs: int,
    deadline: float | None,
    time_budget_s: float | None,
    n_new: int,
    t0: float,
    previous_runs: tuple[TrainingRun, ...],
    previous_epochs: int,
    domain: TrainingDomain,
    progress: bool = False,
) -> TrainedEffortModel:
    """Train ``state`` on the rows, then a model holding the run's :class:`TrainingRecord`."""
    from .train import run

    res, final_loss = run(state, normalizer.normalize_features(x_raw), normalizer.normalize_targets(y_raw), settings,
                          epochs, deadline, progress)
    return _model_from_run(kind, settings, normalizer, ts, state, x_raw, y_raw, segments, epochs, time_budget_s, n_new,
                           t0, previous_runs, previous_epochs, domain, res, final_loss)


def _model_from_run(kind, settings, normalizer, ts, state, x_raw, y_raw, segments, epochs, time_budget_s, n_new, t0,
                    previous_runs, previous_epochs, domain, res, final_loss) -> TrainedEffortModel:
    """The model holding a finished run's :class:`TrainingRecord` (see :func:`_record_run`)."""
    n = int(x_raw.shape[0])
    record = TrainingRecord(
        n_references=len(segments),
        n_samples=n,
        epochs_run=previous_epochs + res.epochs_completed,
        steps=state.step,
        final_loss=final_loss,
        final_rmse=math.sqrt(final_loss) * normalizer.target_std,
        runs=(*previous_runs, TrainingRun(
            kind=kind,
            epochs_requested=epochs,
            epochs_completed=res.epochs_completed,
            batches=res.batches,
            stopped_by_budget=res.stopped_by_budget,
            time_budget_s=None if time_budget_s is None else float(time_budget_s),
            elapsed_s=time.perf_counter() - t0,
            n_samples=n,
            n_new_samples=int(n_new),
            epoch_loss=res.epoch_loss,
            finished_utc=utc_now(),
            loss_curve=res.loss_curve,
        )),
    )
    return TrainedEffortModel(settings, normalizer, ts, record, state, x_raw, y_raw, segments, domain)


def fit(
    references: Sequence[np.ndarray] | np.ndarray,
    targets: Sequence[np.ndarray] | np.ndarray,
    ts: float,
    settings: NNSettings | None = None,
    labels: Sequence[str] | None = None,
    progress: bool = False,
) -> TrainedEffortModel:
    """Train the effort network on converged ILC efforts.

    Parameters
    ----------
    references : list of 1-D arrays, or 2-D array (B, N)
        Reference positions (mm), one per trial; lengths may differ.
    targets : list of 1-D arrays, or 2-D array (B, N)
        The nonlinear effort ``u_n`` (V) for each reference, same lengths.
    ts : float
        Sampling time (s).
    settings : NNSettings, optional
        Defaults to ``NNSettings()`` (the paper's network and training).
    labels : sequence of str, optional
        Names of the references (e.g. ``Reference.label``), recorded in the model's
        :class:`TrainingDomain`.
    progress : bool
        Show a tqdm progress bar over the epochs (only when stderr is a terminal).

    Returns
    -------
    TrainedEffortModel

    Notes
    -----
    Minimizes the mean squared error of the normalized target with Adam,

    .. math::

        J(\\theta) = \\frac{1}{b} \\sum_{k \\in \\mathcal B}
        \\big(f_\\theta(\\tilde x_k) - \\tilde u_{n,k}\\big)^2,

    over mini-batches ``B`` of ``batch_size`` rows of a fresh random
    permutation each epoch (paper, Sec. V).  Rows are the samples of all
    references; features are computed per reference by
    :func:`reference_features`.  Weights start Glorot-uniform and biases at
    zero, drawn from ``torch.Generator().manual_seed(settings.seed)``, which
    then also draws the permutations: the same data and settings give
    bit-identical weights on one machine.

    Raises
    ------
    SignalError
        If a reference or target is not 1-D and finite with ``N >= 4``, or
        their counts or lengths differ.
    ParameterError
        If ``ts`` is not a finite positive float.
    ConfigError
        If ``settings`` is not an :class:`NNSettings`.
    """
    t0 = time.perf_counter()
    settings = NNSettings() if settings is None else settings
    if not isinstance(settings, NNSettings):
        raise ConfigError(f"settings must be an NNSettings, got {type(settings).__name__}")
    ts = check_ts(ts)
    x_raw, y_raw, segments, normalizer, domain = _training_set(references, targets, ts, settings, labels)
    from .train import new_state

    return _record_run(
        "fit", settings, normalizer, ts, new_state(settings.layer_sizes(), settings.seed), x_raw, y_raw, segments, settings.epochs,
        None, None, x_raw.shape[0], t0, (), 0, domain, progress,
    )


def _training_set(references, targets, ts: float, settings: NNSettings, labels):
    """The rows of one network's training set: ``(x_raw, y_raw, segments, normalizer, domain)``."""
    x_raw, y_raw, segments = training_rows(references, targets, ts, settings, allow_empty=False)
    normalizer = Normalizer.from_data(x_raw, y_raw)
    if labels is not None and len(labels) != len(segments):
        raise SignalError(f"labels must name every reference: got {len(labels)} labels for {len(segments)} references")
    domain = TrainingDomain.from_rows(settings.features, x_raw, labels if labels is not None else ())
    return x_raw, y_raw, segments, normalizer, domain


def fit_many(
    references: Sequence[np.ndarray] | np.ndarray,
    targets: Sequence[np.ndarray] | np.ndarray,
    ts: float,
    settings: Sequence[NNSettings],
    labels: Sequence[str] | None = None,
    progress: bool = False,
) -> list[TrainedEffortModel]:
    """Train one network per ``settings`` on the same data, in lock-step (one thread, about the cost
    of one :func:`fit`); see :mod:`nnilc_opt.nn.lockstep`.

    Each network follows :func:`fit`'s algorithm (its own initialization and permutations from its
    own ``seed``, its own batch-mean loss, Adam); the arithmetic is batched, so the weights equal
    ``fit``'s to rounding, not bit for bit. The settings may differ in ``features``, ``seed`` and
    the hidden layers' activation (``relu``/``linear``, e.g. ``third_activation``); they must share
    the hidden sizes, epochs, batch size, learning rate and threads.

    Raises
    ------
    ParameterError
        If the settings cannot train in lock-step (the message names the field), or their
        features give different numbers of training rows.
    SignalError, ConfigError
        As :func:`fit`.
    """
    from .lockstep import check_group, train_lockstep
    from .train import new_state

    t0 = time.perf_counter()
    settings = list(settings)
    check_group(settings)
    ts = check_ts(ts)
    prepared = []
    for s in settings:
        prepared.append((s, *_training_set(references, targets, ts, s, labels), new_state(s.layer_sizes(), s.seed)))
    runs = train_lockstep([p[6] for p in prepared], [p[4].normalize_features(p[1]) for p in prepared],
                          [p[4].normalize_targets(p[2]) for p in prepared], settings, progress)
    return [_model_from_run("fit", s, normalizer, ts, state, x_raw, y_raw, segments, s.epochs, None, x_raw.shape[0], t0,
                            (), 0, domain, res, final_loss)
            for (s, x_raw, y_raw, segments, normalizer, domain, state), (res, final_loss) in zip(prepared, runs)]
