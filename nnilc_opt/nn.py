"""Neural network for the nonlinear part of the converged ILC effort.

A small multilayer perceptron maps the reference's position and velocity at
each sample ``k`` to the nonlinear component ``u_n[k]`` of the converged ILC
effort (paper, Sec. II-B, Eq. (9), and Sec. V):

.. math::

    u_\\infty = (\\hat G^{-1} - 1) y_d + d = u_l + u_n, \\qquad
    \\hat u_n[k] = f_\\theta\\big(r[k], \\dot r[k]\\big).

The network is the paper's: three hidden layers of 8, 16 and 8 neurons, ReLU
in the first two, a linear output, inputs (and here also the target)
normalized, Adam on the mean squared error, 100 epochs, batch size 128.

This module is the only one of :mod:`nnilc_opt` that imports torch.  The
public API is functional:

* :class:`NNSettings` -- architecture and training settings (frozen, validated);
* :func:`reference_features` -- the per-sample inputs computed from ``r``;
* :class:`Normalizer` -- per-feature and target mean/std, frozen with the model;
* :func:`fit` -- train from converged efforts, returns a :class:`TrainedEffortModel`;
* :class:`TrainedEffortModel` -- ``predict``, ``predict_batch``, ``assess``,
  ``fine_tune``, ``save`` and ``load``;
* :class:`TrainingDomain` -- where the network was trained (coverage, range distance);
* :func:`bench_cases` -- the speed measurements quoted in ``docs/nn.md``.

Training (default, ``NNSettings.trainer = "autograd"``) uses torch autograd and
``torch.optim.Adam`` (fused CPU kernel) on float64 leaf tensors, any hidden
activation of :data:`ACTIVATIONS`, any layer sizes.  A hand-written
forward/backward pass and Adam update on preallocated buffers
(``trainer="manual"``, ReLU/linear only) is kept because the single-thread
comparison in ``nnilc-opt bench`` measures it 2.8x faster; both give the same
training curve to rounding (tested).  The model records its
:class:`TrainingDomain` (input ranges, joint coverage, training references)
and its training curve (:attr:`TrainingRecord.loss_curve`).  Every call
that runs torch does so inside a context that fixes the intra-op thread count
to ``NNSettings.num_threads``, enables deterministic algorithms and disables
autograd (re-enabled only inside the autograd training loop), and restores the caller's global torch state on exit.  Torch's
global random number generator is never used: initialization and shuffling
draw from an explicit, seeded ``torch.Generator``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import hashlib
import io
import itertools
import json
import math
import os
import statistics
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from . import __version__ as _NNILC_VERSION
from .errors import ConfigError, MissingExtraError, ModelFileError, ParameterError, SignalError

try:
    import torch
except ImportError as _exc:  # torch is the optional extra ``nn``
    raise MissingExtraError("the effort network (nnilc_opt.nn) needs torch, which is not installed: "
                            "pip install nnilc_opt[nn]") from _exc

__all__ = [
    "FEATURES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "NNSettings",
    "Normalizer",
    "TrainingRun",
    "TrainingRecord",
    "TrainedEffortModel",
    "TrainingDomain",
    "ACTIVATIONS",
    "PAPER_SETTINGS",
    "reference_features",
    "fit",
    "bench_cases",
]

#: Feature names accepted in :attr:`NNSettings.features`, with their units.
FEATURES: dict[str, str] = {
    "position": "mm",
    "velocity": "mm/s",
    "acceleration": "mm/s^2",
    "sign_velocity": "1",
}

#: Hidden-layer activations accepted in :attr:`NNSettings.activation` (torch functions).
ACTIVATIONS: dict[str, Any] = {
    "relu": torch.relu,
    "tanh": torch.tanh,
    "sigmoid": torch.sigmoid,
    "gelu": torch.nn.functional.gelu,
    "silu": torch.nn.functional.silu,
    "elu": torch.nn.functional.elu,
    "softplus": torch.nn.functional.softplus,
}

#: Identifier and version of the model file written by :meth:`TrainedEffortModel.save`.
FORMAT_NAME = "nnilc_opt.nn.EffortModel"
FORMAT_VERSION = 1

#: Adam constants (torch.optim.Adam defaults).
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8

_DTYPE = torch.float64
_MIN_SAMPLES = 4


# ---------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------


def _is_int(x: object) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _is_real(x: object) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _check_features(features: object, name: str = "features") -> tuple[str, ...]:
    """Validate a feature-name sequence; return it as a tuple."""
    if isinstance(features, str) or not isinstance(features, (tuple, list)):
        raise ConfigError(f"{name} must be a tuple of feature names from {tuple(FEATURES)}, got {features!r}")
    feats = tuple(features)
    if not feats:
        raise ConfigError(f"{name} must name at least one feature from {tuple(FEATURES)}, got ()")
    for f in feats:
        if f not in FEATURES:
            raise ConfigError(f"{name} contains {f!r}; expected names from {tuple(FEATURES)}")
    if len(set(feats)) != len(feats):
        raise ConfigError(f"{name} must not repeat a feature, got {feats!r}")
    return feats


@dataclass(frozen=True)
class NNSettings:
    """Architecture and training settings of the effort network.

    Parameters
    ----------
    hidden : tuple of int, default (8, 16, 8)
        Neurons per hidden layer (paper, Sec. V: 8, 16, 8).
    third_activation : {"relu", "linear"}, default "relu"
        Activation of the third hidden layer.  The paper states ReLU for the
        first two hidden layers and a linear output and leaves the third
        hidden layer open.  A linear third layer followed by the linear output
        layer is one linear map of rank <= 8, so the third layer adds no
        nonlinearity; ``"relu"`` is the only reading in which it contributes
        (and it measured no worse, see ``docs/nn.md``).  ``"linear"`` needs at
        least three hidden layers.  All other hidden layers use ReLU.
    features : tuple of str, default ("position", "velocity")
        Inputs per sample, in column order: ``"position"`` r (mm),
        ``"velocity"`` dr/dt (mm/s), ``"acceleration"`` d2r/dt2 (mm/s^2),
        ``"sign_velocity"`` tanh(v / v_smooth_mm_s) (dimensionless).  The
        paper uses position and velocity.
    v_smooth_mm_s : float, default 1.0
        Velocity scale (mm/s) of the smoothed sign feature
        ``tanh(v / v_smooth_mm_s)``; only used when ``"sign_velocity"`` is a
        feature.  Choose it near the velocity over which friction reverses.
    epochs : int, default 100
        Passes over the training set in :func:`fit` (paper: 100).
    batch_size : int, default 128
        Mini-batch size (paper: 128).  The data are reshuffled every epoch and
        the last partial batch is kept.
    learning_rate : float, default 1e-3
        Adam step size (Keras and torch default; the paper does not state it).
    seed : int, default 0
        Seed of the ``torch.Generator`` used for weight initialization and
        shuffling.
    num_threads : int, default 1
        Torch intra-op threads while training and predicting.  The caller's
        thread count is restored afterwards.
    activation : str, default "relu"
        Activation of the hidden layers, one of :data:`ACTIVATIONS` (the
        paper: ReLU).  ``third_activation="linear"`` still makes the third
        hidden layer linear; ``"relu"`` there means "the same as the others".
    trainer : {"autograd", "manual"}, default "autograd"
        ``"autograd"``: torch autograd and ``torch.optim.Adam`` (any
        activation, any layer sizes).  ``"manual"``: the hand-written
        backward pass and Adam update on preallocated buffers (ReLU/linear
        only), kept for the speed comparison in ``nnilc-opt bench``; the two
        agree to rounding (tested), not bit for bit.

    Raises
    ------
    ConfigError
        If a field has the wrong type or is out of range; the message names
        the field and the expected values.
    """

    hidden: tuple[int, ...] = (8, 16, 8)
    third_activation: Literal["relu", "linear"] = "relu"
    features: tuple[str, ...] = ("position", "velocity")
    activation: str = "relu"
    trainer: Literal["autograd", "manual"] = "autograd"
    v_smooth_mm_s: float = 1.0
    epochs: int = 100
    batch_size: int = 128
    learning_rate: float = 1e-3
    seed: int = 0
    num_threads: int = 1

    def __post_init__(self) -> None:
        hidden = self.hidden
        if isinstance(hidden, (list, tuple)):
            hidden = tuple(hidden)
        if not isinstance(hidden, tuple) or not hidden or not all(_is_int(h) and h >= 1 for h in hidden):
            raise ConfigError(f"hidden must be a non-empty tuple of positive ints, e.g. (8, 16, 8), got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in hidden))
        if self.third_activation not in ("relu", "linear"):
            raise ConfigError(f"third_activation must be 'relu' or 'linear', got {self.third_activation!r}")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"activation must be one of {tuple(ACTIVATIONS)}, got {self.activation!r}")
        if self.trainer not in ("autograd", "manual"):
            raise ConfigError(f"trainer must be 'autograd' or 'manual', got {self.trainer!r}")
        if self.trainer == "manual" and self.activation != "relu":
            raise ConfigError(f"trainer='manual' (the hand-written backward pass) supports activation='relu' only, "
                              f"got activation={self.activation!r}; use trainer='autograd'")
        if self.third_activation == "linear" and len(self.hidden) < 3:
            raise ConfigError(
                f"third_activation='linear' needs at least 3 hidden layers, got hidden={self.hidden!r}"
            )
        object.__setattr__(self, "features", _check_features(self.features))
        if not _is_real(self.v_smooth_mm_s) or not math.isfinite(self.v_smooth_mm_s) or self.v_smooth_mm_s <= 0:
            raise ConfigError(f"v_smooth_mm_s must be a finite float > 0 (mm/s), got {self.v_smooth_mm_s!r}")
        object.__setattr__(self, "v_smooth_mm_s", float(self.v_smooth_mm_s))
        for name, low in (("epochs", 1), ("batch_size", 1), ("seed", 0), ("num_threads", 1)):
            value = getattr(self, name)
            if not _is_int(value) or value < low:
                raise ConfigError(f"{name} must be an int >= {low}, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.seed >= 2**63:
            raise ConfigError(f"seed must be an int in [0, 2**63), got {self.seed!r}")
        lr = self.learning_rate
        if not _is_real(lr) or not math.isfinite(lr) or lr <= 0:
            raise ConfigError(f"learning_rate must be a finite float > 0, got {lr!r}")
        object.__setattr__(self, "learning_rate", float(lr))

    @property
    def activations(self) -> tuple[str, ...]:
        """Activation of every layer, hidden layers first, output last ("linear")."""
        acts = [self.activation] * len(self.hidden)
        if len(acts) >= 3 and self.third_activation == "linear":
            acts[2] = "linear"
        return tuple(acts) + ("linear",)

    def layer_sizes(self) -> tuple[int, ...]:
        """Widths ``(F, *hidden, 1)`` from the input to the output."""
        return (len(self.features), *self.hidden, 1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary of the settings (tuples as lists)."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        d["features"] = list(self.features)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NNSettings:
        """Inverse of :meth:`to_dict`; unknown or missing keys raise ConfigError."""
        names = {f.name for f in dataclasses.fields(cls)}
        extra = sorted(set(d) - names)
        if extra:
            raise ConfigError(f"unknown NNSettings fields {extra}; expected a subset of {sorted(names)}")
        kw = dict(d)
        for key in ("hidden", "features"):
            if key in kw and isinstance(kw[key], list):
                kw[key] = tuple(kw[key])
        return cls(**kw)


#: The paper's network and training (Sec. V): 8-16-8 ReLU, inputs position and velocity,
#: Adam, MSE, 100 epochs, batch 128. ``NNSettings()`` equals it; kept under this name so that
#: ``reproduce`` and the ``[nn] preset = "paper"`` table run it whatever the defaults become.
PAPER_SETTINGS = NNSettings()


# ---------------------------------------------------------------------------
# Features and normalization
# ---------------------------------------------------------------------------


def _check_ts(ts: object) -> float:
    if not _is_real(ts) or not math.isfinite(ts) or ts <= 0:
        raise ParameterError(f"ts must be a finite sampling time > 0 in s (e.g. 1e-3), got {ts!r}")
    return float(ts)


def _as_signal(x: object, name: str) -> np.ndarray:
    """1-D finite float64 copy of ``x`` with at least ``_MIN_SAMPLES`` samples."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SignalError(f"{name} must be a 1-D array of floats, got {type(x).__name__} ({exc})") from None
    if a.ndim != 1:
        raise SignalError(f"{name} must be 1-D of shape (N,), got shape {a.shape}")
    if a.shape[0] < _MIN_SAMPLES:
        raise SignalError(f"{name} must have at least {_MIN_SAMPLES} samples, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a))[0])
        raise SignalError(f"{name} must be finite; sample {bad} is {float(a[bad])}")
    return a


def _velocity(r: np.ndarray, ts: float) -> np.ndarray:
    # v[k] = (r[k+1] - r[k-1]) / (2 ts); edges (-3 r0 + 4 r1 - r2) / (2 ts) and mirror
    return np.gradient(r, ts, edge_order=2)


def _acceleration(r: np.ndarray, ts: float) -> np.ndarray:
    # a[k] = (r[k+1] - 2 r[k] + r[k-1]) / ts^2; edges (2 r0 - 5 r1 + 4 r2 - r3) / ts^2 and mirror
    a = np.empty_like(r)
    a[1:-1] = (r[2:] - 2.0 * r[1:-1] + r[:-2]) / ts**2
    a[0] = (2.0 * r[0] - 5.0 * r[1] + 4.0 * r[2] - r[3]) / ts**2
    a[-1] = (2.0 * r[-1] - 5.0 * r[-2] + 4.0 * r[-3] - r[-4]) / ts**2
    return a


def reference_features(
    r: np.ndarray,
    ts: float,
    features: Sequence[str] = ("position", "velocity"),
    v_smooth_mm_s: float = 1.0,
) -> np.ndarray:
    """Per-sample network inputs computed from a reference position.

    Parameters
    ----------
    r : ndarray, shape (N,)
        Reference position in mm, finite, ``N >= 4``.
    ts : float
        Sampling time in s.
    features : sequence of str, default ("position", "velocity")
        Column order of the result; names from :data:`FEATURES`.
    v_smooth_mm_s : float, default 1.0
        Velocity scale of ``"sign_velocity"`` in mm/s.

    Returns
    -------
    ndarray, shape (N, F), float64
        One row per sample ``k``, one column per feature.

    Notes
    -----
    Same-length, second-order finite differences (``np.gradient(r, ts,
    edge_order=2)`` for the velocity):

    .. math::

        v[k] &= \\frac{r[k+1] - r[k-1]}{2 t_s}, \\quad
        v[0] = \\frac{-3 r[0] + 4 r[1] - r[2]}{2 t_s}, \\quad
        v[N-1] = \\frac{3 r[N-1] - 4 r[N-2] + r[N-3]}{2 t_s}, \\\\
        a[k] &= \\frac{r[k+1] - 2 r[k] + r[k-1]}{t_s^2}, \\quad
        a[0] = \\frac{2 r[0] - 5 r[1] + 4 r[2] - r[3]}{t_s^2}
        \\ (\\text{and mirrored at } N-1), \\\\
        s[k] &= \\tanh\\big(v[k] / v_\\mathrm{smooth}\\big).

    The interior formulas are exact for quadratics, the edge formulas for
    quadratics (v) and cubics (a).  On a sampled sine ``r = sin(w k ts)``
    they return exactly ``cos(w k ts) sin(w ts) / ts`` and
    ``-sin(w k ts) (2 sin(w ts / 2) / ts)^2`` in the interior.

    Raises
    ------
    SignalError
        If ``r`` is not 1-D, finite, with at least 4 samples.
    ParameterError
        If ``ts`` is not a finite positive float.
    ConfigError
        If a feature name is unknown or ``v_smooth_mm_s <= 0``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(5) * 1e-3
    >>> reference_features(2.0 + 30.0 * t, 1e-3)[:, 1]
    array([30., 30., 30., 30., 30.])
    """
    feats = _check_features(features)
    ts = _check_ts(ts)
    if not _is_real(v_smooth_mm_s) or not math.isfinite(v_smooth_mm_s) or v_smooth_mm_s <= 0:
        raise ConfigError(f"v_smooth_mm_s must be a finite float > 0 (mm/s), got {v_smooth_mm_s!r}")
    r = _as_signal(r, "r")
    cols: dict[str, np.ndarray] = {"position": r}
    if "velocity" in feats or "sign_velocity" in feats:
        cols["velocity"] = _velocity(r, ts)
    if "sign_velocity" in feats:
        cols["sign_velocity"] = np.tanh(cols["velocity"] / float(v_smooth_mm_s))
    if "acceleration" in feats:
        cols["acceleration"] = _acceleration(r, ts)
    return np.stack([cols[f] for f in feats], axis=1)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Normalizer:
    """Affine normalization of the features and the target (z-scores).

    .. math::

        \\tilde x_i = (x_i - \\mu_i) / \\sigma_i, \\qquad
        \\tilde u = (u - \\mu_u) / \\sigma_u, \\qquad
        u = \\mu_u + \\sigma_u \\tilde u,

    with means and population standard deviations (ddof = 0) over all
    training samples.  A zero standard deviation (constant column) is
    replaced by 1 so the column is only centred.  The normalizer is fixed at
    :func:`fit` and kept by :meth:`TrainedEffortModel.fine_tune`, because the
    weights are only meaningful in its coordinates.

    Parameters
    ----------
    feature_mean, feature_std : ndarray, shape (F,)
    target_mean, target_std : float
    """

    feature_mean: np.ndarray
    feature_std: np.ndarray
    target_mean: float
    target_std: float

    def __post_init__(self) -> None:
        fm, fs = _readonly(self.feature_mean), _readonly(self.feature_std)
        if fm.ndim != 1 or fm.shape != fs.shape or fm.size == 0:
            raise ConfigError(
                f"feature_mean and feature_std must be 1-D of equal length F >= 1, got {fm.shape} and {fs.shape}"
            )
        if not (np.all(np.isfinite(fm)) and np.all(np.isfinite(fs)) and np.all(fs > 0)):
            raise ConfigError("feature_mean must be finite and feature_std finite and > 0")
        tm, tsd = float(self.target_mean), float(self.target_std)
        if not (math.isfinite(tm) and math.isfinite(tsd) and tsd > 0):
            raise ConfigError(f"target_mean must be finite and target_std finite > 0, got {tm!r}, {tsd!r}")
        object.__setattr__(self, "feature_mean", fm)
        object.__setattr__(self, "feature_std", fs)
        object.__setattr__(self, "target_mean", tm)
        object.__setattr__(self, "target_std", tsd)

    @classmethod
    def from_data(cls, features: np.ndarray, targets: np.ndarray) -> Normalizer:
        """Means and standard deviations of ``features`` (n, F) and ``targets`` (n,)."""
        fs = features.std(axis=0)
        tsd = float(targets.std())
        return cls(
            feature_mean=features.mean(axis=0),
            feature_std=np.where(fs > 0, fs, 1.0),
            target_mean=float(targets.mean()),
            target_std=tsd if tsd > 0 else 1.0,
        )

    def normalize_features(self, x: np.ndarray) -> np.ndarray:
        """``(x - mean) / std`` column by column."""
        return (x - self.feature_mean) / self.feature_std

    def normalize_targets(self, u: np.ndarray) -> np.ndarray:
        """``(u - mu_u) / sigma_u``."""
        return (u - self.target_mean) / self.target_std

    def denormalize_targets(self, z: np.ndarray) -> np.ndarray:
        """``mu_u + sigma_u z``, back in the target's units."""
        return self.target_mean + self.target_std * z


# ---------------------------------------------------------------------------
# Torch state, parameters, forward/backward, Adam
# ---------------------------------------------------------------------------


@contextlib.contextmanager
def _torch_session(num_threads: int) -> Iterator[None]:
    """Fixed threads, deterministic algorithms, no autograd (the autograd trainer re-enables it
    locally); caller's state restored."""
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    prev_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    try:
        if prev_threads != num_threads:
            torch.set_num_threads(num_threads)
        torch.use_deterministic_algorithms(True)
        with torch.no_grad():
            yield
    finally:
        torch.use_deterministic_algorithms(prev_det, warn_only=prev_warn)
        if torch.get_num_threads() != prev_threads:
            torch.set_num_threads(prev_threads)


def _param_shapes(sizes: Sequence[int]) -> list[tuple[int, ...]]:
    shapes: list[tuple[int, ...]] = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:]):
        shapes += [(n_out, n_in), (n_out,)]
    return shapes


def _n_params(sizes: Sequence[int]) -> int:
    return sum(math.prod(s) for s in _param_shapes(sizes))


def _layer_views(flat: torch.Tensor, sizes: Sequence[int]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Weight (out, in) and bias (out,) views into one flat parameter vector."""
    views, off = [], 0
    for s in _param_shapes(sizes):
        k = math.prod(s)
        views.append(flat[off : off + k].view(s))
        off += k
    return views[0::2], views[1::2]


def _init_params(sizes: Sequence[int], gen: torch.Generator) -> torch.Tensor:
    """Glorot-uniform weights and zero biases (Keras Dense defaults), drawn from ``gen``."""
    flat = torch.zeros(_n_params(sizes), dtype=_DTYPE)
    weights, _ = _layer_views(flat, sizes)
    for w in weights:
        torch.nn.init.xavier_uniform_(w, generator=gen)
    return flat


_CHUNK = 8192  # rows per forward chunk: keeps activations in cache for long inputs


def _act_names(acts: Sequence[bool | str]) -> tuple[str, ...]:
    """Activation names from names or ReLU flags (True = "relu", False = "linear")."""
    return tuple(("relu" if a else "linear") if isinstance(a, (bool, np.bool_)) else str(a) for a in acts)


def _forward(flat: torch.Tensor, sizes: Sequence[int], acts: Sequence[bool | str], x: torch.Tensor) -> torch.Tensor:
    """Network output, shape (n, 1): ``h_l = act_l(h_{l-1} W_l^T + b_l)``, in row chunks.

    ``acts``: one activation name per layer (or ReLU flags); differentiable in ``flat``.
    """
    weights, biases = _layer_views(flat, sizes)
    names = _act_names(acts)
    if flat.requires_grad and torch.is_grad_enabled():
        h = x
        for w, b, a in zip(weights, biases, names):
            h = torch.addmm(b, h, w.t())
            if a != "linear":
                h = ACTIVATIONS[a](h)
        return h
    out = torch.empty(x.shape[0], 1, dtype=_DTYPE)
    for i in range(0, x.shape[0], _CHUNK):
        h = x[i : i + _CHUNK]
        for w, b, a in zip(weights, biases, names):
            h = torch.addmm(b, h, w.t())
            if a == "relu":
                h.clamp_min_(0.0)
            elif a != "linear":
                h = ACTIVATIONS[a](h)
        out[i : i + _CHUNK] = h
    return out


class _Buffers:
    """Preallocated activations H[l] and back-propagated errors D[l] for one batch size."""

    def __init__(self, batch: int, sizes: Sequence[int]) -> None:
        self.H = [torch.empty(batch, s, dtype=_DTYPE) for s in sizes[1:]]
        self.D = [torch.empty(batch, s, dtype=_DTYPE) for s in sizes[1:]]


def _loss_gradient(
    weights: list[torch.Tensor],
    biases: list[torch.Tensor],
    gweights: list[torch.Tensor],
    gbiases: list[torch.Tensor],
    relu: Sequence[bool],
    xb: torch.Tensor,
    yb: torch.Tensor,
    buf: _Buffers,
    sse: torch.Tensor,
) -> None:
    """Gradient of the batch MSE into ``gweights``/``gbiases``; adds the batch SSE to ``sse``.

    Loss ``J = (1/b) sum_k (yhat_k - y_k)^2``.  Back propagation:
    ``D_L = 2 (yhat - y) / b``, ``dJ/dW_l = D_l^T h_{l-1}``,
    ``dJ/db_l = sum_k D_l``, ``D_{l-1} = (D_l W_l) * 1[h_{l-1} > 0]`` for a
    ReLU layer (the ReLU derivative at 0 is taken as 0, as in torch).
    """
    n_layers = len(weights)
    H, D = buf.H, buf.D
    h = xb
    for l in range(n_layers):
        torch.addmm(biases[l], h, weights[l].t(), out=H[l])
        if relu[l]:
            H[l].clamp_min_(0.0)
        h = H[l]
    d = D[-1]
    torch.sub(h, yb, out=d)
    sse.add_(torch.dot(d.view(-1), d.view(-1)))
    d.mul_(2.0 / d.shape[0])
    for l in range(n_layers - 1, -1, -1):
        h_in = xb if l == 0 else H[l - 1]
        torch.mm(D[l].t(), h_in, out=gweights[l])
        torch.sum(D[l], 0, out=gbiases[l])
        if l > 0:
            torch.mm(D[l], weights[l], out=D[l - 1])
            if relu[l - 1]:
                D[l - 1].masked_fill_(H[l - 1] <= 0.0, 0.0)


def _adam_step(
    p: torch.Tensor, g: torch.Tensor, m: torch.Tensor, v: torch.Tensor, den: torch.Tensor, step: int, lr: float
) -> None:
    """One Adam update (Kingma & Ba 2015), operation for operation as torch.optim.Adam.

    ``m = b1 m + (1-b1) g``, ``v = b2 v + (1-b2) g^2``,
    ``p -= lr/(1-b1^t) * m / (sqrt(v)/sqrt(1-b2^t) + eps)``.
    """
    b1, b2 = ADAM_BETAS
    m.lerp_(g, 1 - b1)
    v.mul_(b2).addcmul_(g, g, value=1 - b2)
    bias_correction1 = 1 - b1 ** float(step)
    bias_correction2 = 1 - b2 ** float(step)
    torch.sqrt(v, out=den)
    den.div_(bias_correction2**0.5).add_(ADAM_EPS)
    p.addcdiv_(m, den, value=-(lr / bias_correction1))


@dataclass
class _Optimizer:
    """Mutable training state: parameters, Adam moments, step count, generator."""

    params: torch.Tensor
    m: torch.Tensor
    v: torch.Tensor
    step: int
    gen: torch.Generator

    def clone(self) -> _Optimizer:
        gen = torch.Generator()
        gen.set_state(self.gen.get_state())
        return _Optimizer(self.params.clone(), self.m.clone(), self.v.clone(), self.step, gen)


@dataclass
class _RunResult:
    epochs_completed: int
    batches: int
    stopped_by_budget: bool
    epoch_loss: float | None
    loss_curve: tuple = ()


def _train(
    opt: _Optimizer,
    x: torch.Tensor,
    y: torch.Tensor,
    sizes: Sequence[int],
    relu: Sequence[bool],
    batch_size: int,
    lr: float,
    epochs: int,
    deadline: float | None,
    progress: bool = False,
) -> _RunResult:
    """Mini-batch Adam for ``epochs`` epochs (shuffled each epoch, partial batch kept).

    Stops before the first mini-batch that starts at or after ``deadline``
    (a ``time.perf_counter`` value), if given.
    """
    n = x.shape[0]
    weights, biases = _layer_views(opt.params, sizes)
    grad = torch.zeros_like(opt.params)
    gweights, gbiases = _layer_views(grad, sizes)
    den = torch.empty_like(opt.params)
    xs, ys = torch.empty_like(x), torch.empty_like(y)
    sse = torch.zeros((), dtype=_DTYPE)
    bufs: dict[int, _Buffers] = {}
    for b in {min(batch_size, n), n % batch_size}:
        if b > 0:
            bufs[b] = _Buffers(b, sizes)
    starts = range(0, n, batch_size)
    epochs_done, batches, stopped, epoch_loss, curve = 0, 0, False, None, []
    bar = _progress_bar(epochs, "training (manual)", progress)
    for _ in range(epochs):
        perm = torch.randperm(n, generator=opt.gen)
        torch.index_select(x, 0, perm, out=xs)
        torch.index_select(y, 0, perm, out=ys)
        sse.zero_()
        rows = 0
        for i in starts:
            if deadline is not None and time.perf_counter() >= deadline:
                stopped = True
                break
            xb, yb = xs[i : i + batch_size], ys[i : i + batch_size]
            _loss_gradient(weights, biases, gweights, gbiases, relu, xb, yb, bufs[xb.shape[0]], sse)
            opt.step += 1
            _adam_step(opt.params, grad, opt.m, opt.v, den, opt.step, lr)
            batches += 1
            rows += xb.shape[0]
        if rows:
            epoch_loss = float(sse) / rows
        if stopped:
            break
        epochs_done += 1
        curve.append(epoch_loss)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return _RunResult(epochs_done, batches, stopped, epoch_loss, tuple(curve))


def _progress_bar(total: int, desc: str, enabled: bool) -> Any:
    """A tqdm bar over epochs (see :func:`nnilc_opt.nn_progress.progress_bar`)."""
    from .nn_progress import progress_bar

    return progress_bar(total, desc, enabled, unit="epoch")


def _make_adam(params: list[torch.Tensor], lr: float) -> torch.optim.Adam:
    """``torch.optim.Adam`` with the fused CPU kernel where this torch has it (one call per step)."""
    try:
        return torch.optim.Adam(params, lr=lr, betas=ADAM_BETAS, eps=ADAM_EPS, fused=True)
    except (RuntimeError, TypeError, ValueError):  # pragma: no cover - older torch without fused CPU Adam
        return torch.optim.Adam(params, lr=lr, betas=ADAM_BETAS, eps=ADAM_EPS, foreach=False)


def _train_autograd(
    opt: _Optimizer,
    x: torch.Tensor,
    y: torch.Tensor,
    sizes: Sequence[int],
    acts: Sequence[str],
    batch_size: int,
    lr: float,
    epochs: int,
    deadline: float | None,
    progress: bool = False,
) -> _RunResult:
    """Mini-batch training with torch autograd and ``torch.optim.Adam`` (the default path).

    Same data order as :func:`_train` (one ``torch.randperm`` per epoch from ``opt.gen``, partial
    last batch kept), same loss ``J = (1/b) sum_k (f(x_k) - y_k)^2``; the layers are leaf tensors
    copied from (and written back to) the flat parameter vector, and the Adam moments and step
    count are loaded into (and read back from) the optimizer's state, so a later
    :meth:`TrainedEffortModel.fine_tune` continues exactly where this run stopped.
    """
    n = x.shape[0]
    shapes = _param_shapes(sizes)
    offs = np.cumsum([0] + [math.prod(s) for s in shapes]).tolist()
    leaves = [opt.params[a:b].view(s).clone().requires_grad_(True) for a, b, s in zip(offs[:-1], offs[1:], shapes)]
    adam = _make_adam(leaves, lr)
    if opt.step > 0:
        for p, a, b, s in zip(leaves, offs[:-1], offs[1:], shapes):
            adam.state[p] = {"step": torch.tensor(float(opt.step), dtype=torch.float32),
                             "exp_avg": opt.m[a:b].view(s).clone(), "exp_avg_sq": opt.v[a:b].view(s).clone()}
    weights, biases = leaves[0::2], leaves[1::2]
    fns = [None if a == "linear" else ACTIVATIONS[a] for a in _act_names(acts)]
    mse = torch.nn.functional.mse_loss
    xs, ys = torch.empty_like(x), torch.empty_like(y)
    sse = torch.zeros((), dtype=_DTYPE)
    starts = range(0, n, batch_size)
    epochs_done, batches, stopped, epoch_loss, curve = 0, 0, False, None, []
    bar = _progress_bar(epochs, "training", progress)
    try:
        with torch.enable_grad():
            for _ in range(epochs):
                perm = torch.randperm(n, generator=opt.gen)
                torch.index_select(x, 0, perm, out=xs)
                torch.index_select(y, 0, perm, out=ys)
                sse.zero_()
                rows = 0
                for i in starts:
                    if deadline is not None and time.perf_counter() >= deadline:
                        stopped = True
                        break
                    xb, yb = xs[i : i + batch_size], ys[i : i + batch_size]
                    h = xb
                    for w, b, f in zip(weights, biases, fns):
                        h = torch.addmm(b, h, w.t())
                        if f is not None:
                            h = f(h)
                    loss = mse(h, yb)
                    adam.zero_grad(set_to_none=True)
                    loss.backward()
                    adam.step()
                    sse.add_(loss.detach(), alpha=xb.shape[0])
                    batches += 1
                    rows += xb.shape[0]
                if rows:
                    epoch_loss = float(sse) / rows
                if stopped:
                    break
                epochs_done += 1
                curve.append(epoch_loss)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{epoch_loss:.4g}")
    finally:
        if bar is not None:
            bar.close()
    with torch.no_grad():
        for p, a, b in zip(leaves, offs[:-1], offs[1:]):
            opt.params[a:b] = p.detach().reshape(-1)
            st = adam.state.get(p)
            if st:
                opt.m[a:b] = st["exp_avg"].reshape(-1)
                opt.v[a:b] = st["exp_avg_sq"].reshape(-1)
    opt.step += batches
    return _RunResult(epochs_done, batches, stopped, epoch_loss, tuple(curve))


# ---------------------------------------------------------------------------
# Training records and the trained model
# ---------------------------------------------------------------------------


def _utc_now() -> str:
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


def _as_trials(x: object, name: str) -> list[np.ndarray]:
    if isinstance(x, np.ndarray) and x.ndim == 2:
        seq: Sequence[object] = list(x)
    elif isinstance(x, (list, tuple)):
        seq = x
    else:
        raise SignalError(f"{name} must be a list of 1-D arrays or a 2-D array (B, N), got {type(x).__name__}")
    return [_as_signal(s, f"{name}[{j}]") for j, s in enumerate(seq)]


def _training_rows(
    references: object, targets: object, ts: float, settings: NNSettings, allow_empty: bool
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    refs = _as_trials(references, "references")
    tgts = _as_trials(targets, "targets")
    if len(refs) != len(tgts):
        raise SignalError(f"targets must have one entry per reference: got {len(tgts)} targets for {len(refs)} references")
    if not refs and not allow_empty:
        raise SignalError("references must hold at least one trial, got 0")
    for j, (r, u) in enumerate(zip(refs, tgts)):
        if r.shape != u.shape:
            raise SignalError(f"targets[{j}] has length {u.shape[0]}, expected {r.shape[0]} (len(references[{j}]))")
    n_feat = len(settings.features)
    if not refs:
        return np.empty((0, n_feat)), np.empty(0), []
    feats = [reference_features(r, ts, settings.features, settings.v_smooth_mm_s) for r in refs]
    return np.concatenate(feats, axis=0), np.concatenate(tgts), [r.shape[0] for r in refs]


#: Cells per feature of the coverage grid of :class:`TrainingDomain`.
DOMAIN_BINS = 20


@dataclass(frozen=True, eq=False)
class TrainingDomain:
    """Where the network was trained: input ranges, joint coverage, training references.

    The inputs ``x`` (raw feature units) are mapped to the unit box of the training ranges,
    :math:`z_i = (x_i - \\mathrm{lo}_i) / (\\mathrm{hi}_i - \\mathrm{lo}_i)`, and the box is cut
    into ``bins`` cells per feature. A cell is *occupied* when a training row falls in it. A
    sample is **covered** when it lies in the box and its cell or a neighbouring cell
    (Chebyshev distance <= 1, the occupied set dilated by one cell) is occupied: the network
    was fitted within about one cell width of it. Two figures per reference:

    * ``coverage``: the fraction of its samples that are covered (1 = in-domain);
    * ``range_distance``: :math:`\\max_{k,i} \\max(0, \\mathrm{lo}_i - x_{ki}, x_{ki} - \\mathrm{hi}_i)
      / (\\mathrm{hi}_i - \\mathrm{lo}_i)`, how far it leaves the box of training ranges, in units of
      the range (0 inside; 0.25 = a quarter of a range beyond it).

    Built by :func:`fit` from the training rows and saved with the model (header key
    ``domain``); ``extra`` holds figures computed by the caller (e.g. the network's residual
    ratio on the lifted model, :func:`nnilc_opt.augment.train_effort_model`).
    """

    features: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    bins: int
    occupied: np.ndarray
    references: tuple[str, ...] = ()
    n_rows: int = 0
    extra: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        lo, hi = _readonly(self.lo), _readonly(self.hi)
        if lo.shape != (len(self.features),) or hi.shape != lo.shape or not np.all(hi >= lo):
            raise ConfigError(f"TrainingDomain: lo and hi must have one entry per feature with hi >= lo, "
                              f"got {lo.shape}, {hi.shape}")
        if not _is_int(self.bins) or self.bins < 1:
            raise ConfigError(f"TrainingDomain.bins must be an int >= 1, got {self.bins!r}")
        occ = np.unique(np.asarray(self.occupied, dtype=np.int64))
        if occ.size and (occ[0] < 0 or occ[-1] >= self.bins ** len(self.features)):
            raise ConfigError("TrainingDomain.occupied: cell index outside the grid")
        occ.setflags(write=False)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "references", tuple(str(r) for r in self.references))
        object.__setattr__(self, "extra", dict(self.extra))
        object.__setattr__(self, "_grid", None)

    @property
    def width(self) -> np.ndarray:
        w = self.hi - self.lo
        return np.where(w > 0, w, 1.0)

    @classmethod
    def from_rows(cls, features: Sequence[str], x: np.ndarray, references: Sequence[str] = (),
                  bins: int = DOMAIN_BINS, extra: dict | None = None) -> TrainingDomain:
        """The domain of training rows ``x`` (n, F) in raw feature units."""
        x = np.asarray(x, float)
        lo, hi = x.min(axis=0), x.max(axis=0)
        d = cls(tuple(features), lo, hi, int(bins), np.empty(0, np.int64), tuple(references), int(x.shape[0]),
                extra or {})
        inside, idx = d._cells(x)
        return dataclasses.replace(d, occupied=np.unique(idx[inside]))

    def _cells(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = (np.asarray(x, float) - self.lo) / self.width
        inside = np.all((z >= -1e-12) & (z <= 1 + 1e-12), axis=1)
        c = np.clip(np.floor(z * self.bins).astype(np.int64), 0, self.bins - 1)
        idx = np.ravel_multi_index(tuple(c.T), (self.bins,) * len(self.features))
        return inside, idx

    def _dilated(self) -> np.ndarray:
        g = self._grid
        if g is None:
            F, B = len(self.features), self.bins
            occ = np.zeros(B**F, bool)
            occ[self.occupied] = True
            occ = np.pad(occ.reshape((B,) * F), 1)
            g = np.zeros((B,) * F, bool)
            for shift in itertools.product((0, 1, 2), repeat=F):
                g |= occ[tuple(slice(s, s + B) for s in shift)]
            g = g.reshape(-1)
            object.__setattr__(self, "_grid", g)
        return g

    def covered(self, x: np.ndarray) -> np.ndarray:
        """Per-sample coverage flags (bool, shape (n,)) of inputs ``x`` (n, F), raw units."""
        inside, idx = self._cells(x)
        return inside & self._dilated()[idx]

    def range_excess(self, x: np.ndarray) -> np.ndarray:
        """Per-sample distance outside the box of training ranges, in units of the range (n,)."""
        z = (np.asarray(x, float) - self.lo) / self.width
        return np.max(np.maximum(0.0, np.maximum(-z, z - 1.0)), axis=1)

    def assess(self, x: np.ndarray) -> dict[str, float]:
        """``{"coverage", "range_distance"}`` of one reference's inputs (see the class docstring)."""
        return {"coverage": float(np.mean(self.covered(x))), "range_distance": float(np.max(self.range_excess(x)))}

    def to_dict(self) -> dict[str, Any]:
        return {"features": list(self.features), "lo": self.lo.tolist(), "hi": self.hi.tolist(), "bins": self.bins,
                "occupied": self.occupied.tolist(), "references": list(self.references), "n_rows": self.n_rows,
                "extra": self.extra}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingDomain:
        return cls(tuple(d["features"]), np.asarray(d["lo"], float), np.asarray(d["hi"], float), int(d["bins"]),
                   np.asarray(d["occupied"], np.int64), tuple(d.get("references", ())), int(d.get("n_rows", 0)),
                   dict(d.get("extra", {})))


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
        opt: _Optimizer,
        train_features: np.ndarray,
        train_targets: np.ndarray,
        segment_lengths: Sequence[int],
        domain: TrainingDomain | None = None,
    ) -> None:
        self.settings = settings
        self.normalizer = normalizer
        self.ts = float(ts)
        self.training = training
        self._opt = opt
        self._train_features = _readonly(train_features)
        self._train_targets = _readonly(train_targets)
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
        return TrainedEffortModel(self.settings, self.normalizer, self.ts, self.training, self._opt,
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
        weights, biases = _layer_views(self._opt.params, self._sizes)
        out: dict[str, np.ndarray] = {}
        for l, (w, b) in enumerate(zip(weights, biases)):
            out[f"layers.{l}.weight"] = w.numpy().copy()
            out[f"layers.{l}.bias"] = b.numpy().copy()
        return out

    def to_module(self) -> torch.nn.Sequential:
        """An equivalent ``torch.nn.Sequential`` (float64) acting on normalized inputs."""
        layers: list[torch.nn.Module] = []
        weights, biases = _layer_views(self._opt.params, self._sizes)
        modules = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh, "sigmoid": torch.nn.Sigmoid, "gelu": torch.nn.GELU,
                   "silu": torch.nn.SiLU, "elu": torch.nn.ELU, "softplus": torch.nn.Softplus}
        for w, b, act in zip(weights, biases, self._acts):
            lin = torch.nn.Linear(w.shape[1], w.shape[0], dtype=_DTYPE)
            with torch.no_grad():
                lin.weight.copy_(w)
                lin.bias.copy_(b)
            layers.append(lin)
            if act != "linear":
                layers.append(modules[act]())
        return torch.nn.Sequential(*layers)

    # -- prediction ---------------------------------------------------------

    def _predict_rows(self, x: np.ndarray) -> np.ndarray:
        z = np.ascontiguousarray(self.normalizer.normalize_features(x))
        with _torch_session(self.settings.num_threads), torch.inference_mode():
            out = _forward(self._opt.params, self._sizes, self._acts, torch.from_numpy(z))
            zhat = out.numpy()[:, 0]
        return self.normalizer.denormalize_targets(zhat)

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
        if not _is_int(epochs) or epochs < 0:
            raise ConfigError(f"epochs must be an int >= 0, got {epochs!r}")
        if time_budget_s is not None and (
            not _is_real(time_budget_s) or not math.isfinite(time_budget_s) or time_budget_s <= 0
        ):
            raise ConfigError(f"time_budget_s must be None or a finite float > 0 (s), got {time_budget_s!r}")
        ts_new = self.ts if ts is None else _check_ts(ts)
        x_new, y_new, seg_new = _training_rows(references, targets, ts_new, self.settings, allow_empty=True)
        x_all = np.concatenate([self._train_features, x_new], axis=0)
        y_all = np.concatenate([self._train_targets, y_new])
        opt = self._opt.clone()
        deadline = None if time_budget_s is None else t0 + float(time_budget_s)
        new_labels = list(labels) if labels is not None else [f"fine-tune-{len(self._segments) + i}"
                                                              for i in range(len(seg_new))]
        domain = TrainingDomain.from_rows(self.settings.features, x_all, [*self.domain.references, *new_labels],
                                          self.domain.bins, self.domain.extra)
        return _run_and_record(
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
        meta = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "created_utc": _utc_now(),
            "nnilc_opt_version": _NNILC_VERSION,
            "torch_version": torch.__version__,
            "numpy_version": np.__version__,
            "settings": self.settings.to_dict(),
            "features": list(self.settings.features),
            "architecture": {
                "layer_sizes": list(self._sizes),
                "activations": list(self.settings.activations),
                "dtype": "float64",
                "n_params": int(self._opt.params.numel()),
            },
            "ts": self.ts,
            "adam": {"step": self._opt.step, "betas": list(ADAM_BETAS), "eps": ADAM_EPS},
            "training": self.training.to_dict(),
            "domain": self.domain.to_dict(),
        }
        arrays = {
            "params": self._opt.params.numpy(),
            "adam_m": self._opt.m.numpy(),
            "adam_v": self._opt.v.numpy(),
            "generator_state": self._opt.gen.get_state().numpy(),
            "norm_feature_mean": self.normalizer.feature_mean,
            "norm_feature_std": self.normalizer.feature_std,
            "norm_target": np.array([self.normalizer.target_mean, self.normalizer.target_std]),
            "train_features": self._train_features,
            "train_targets": self._train_targets,
            "train_segment_lengths": np.array(self._segments, dtype=np.int64),
        }
        _write_container(path, meta, arrays)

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
        expected = None if expected_features is None else _check_features(expected_features, "expected_features")
        meta, arrays = _read_container(path)
        where = os.fspath(path)
        try:
            return cls._from_contents(where, meta, arrays, expected)
        except ModelFileError:
            raise
        except (KeyError, TypeError, AttributeError, ValueError, RuntimeError) as exc:
            raise ModelFileError(f"{where}: invalid model content ({type(exc).__name__}: {exc})") from None

    @classmethod
    def _from_contents(
        cls, where: str, meta: dict[str, Any], arrays: dict[str, np.ndarray], expected: tuple[str, ...] | None
    ) -> TrainedEffortModel:
        try:
            settings = NNSettings.from_dict(meta["settings"])
        except (ConfigError, TypeError) as exc:
            raise ModelFileError(f"{where}: invalid settings in the model file ({exc})") from None
        if list(settings.features) != list(meta["features"]):
            raise ModelFileError(f"{where}: 'features' {meta['features']} disagrees with settings {list(settings.features)}")
        if expected is not None:
            if expected != settings.features:
                raise ModelFileError(
                    f"{where}: feature set {settings.features} does not match the expected {expected}"
                )
        sizes = settings.layer_sizes()
        arch = meta["architecture"]
        if list(arch.get("layer_sizes", [])) != list(sizes) or list(arch.get("activations", [])) != list(
            settings.activations
        ):
            raise ModelFileError(
                f"{where}: architecture {arch} disagrees with settings (layer_sizes {list(sizes)}, "
                f"activations {list(settings.activations)})"
            )
        n_par, n_feat = _n_params(sizes), len(settings.features)
        expect_shapes = {
            "params": (n_par,),
            "adam_m": (n_par,),
            "adam_v": (n_par,),
            "norm_feature_mean": (n_feat,),
            "norm_feature_std": (n_feat,),
            "norm_target": (2,),
        }
        for key, shape in expect_shapes.items():
            if arrays[key].shape != shape or arrays[key].dtype != np.float64:
                raise ModelFileError(
                    f"{where}: array '{key}' has shape {arrays[key].shape} dtype {arrays[key].dtype}, "
                    f"expected {shape} float64"
                )
        xf, yt, seg = arrays["train_features"], arrays["train_targets"], arrays["train_segment_lengths"]
        if xf.ndim != 2 or xf.shape[1] != n_feat or yt.shape != (xf.shape[0],) or int(seg.sum()) != xf.shape[0]:
            raise ModelFileError(
                f"{where}: training set shapes disagree: train_features {xf.shape}, train_targets {yt.shape}, "
                f"sum(train_segment_lengths) {int(seg.sum())} (expected (n, {n_feat}), (n,), n)"
            )
        # any other inconsistency (ConfigError, KeyError, ...) is wrapped by load()
        normalizer = Normalizer(arrays["norm_feature_mean"], arrays["norm_feature_std"], *arrays["norm_target"].tolist())
        training = TrainingRecord.from_dict(meta["training"])
        gen = torch.Generator()
        gen.set_state(torch.from_numpy(arrays["generator_state"].astype(np.uint8)))
        step = int(meta["adam"]["step"])
        ts = _check_ts(meta["ts"])
        opt = _Optimizer(
            torch.from_numpy(arrays["params"].copy()),
            torch.from_numpy(arrays["adam_m"].copy()),
            torch.from_numpy(arrays["adam_v"].copy()),
            step,
            gen,
        )
        domain = TrainingDomain.from_dict(meta["domain"]) if "domain" in meta else None
        return cls(settings, normalizer, ts, training, opt, xf, yt, seg.tolist(), domain)

    def __repr__(self) -> str:
        t = self.training
        return (
            f"TrainedEffortModel(features={self.features}, layers={self._sizes}, "
            f"activations={self.settings.activations}, n_samples={t.n_samples}, "
            f"epochs_run={t.epochs_run}, final_rmse={t.final_rmse:.4g})"
        )


def _run_and_record(
    kind: Literal["fit", "fine_tune"],
    settings: NNSettings,
    normalizer: Normalizer,
    ts: float,
    opt: _Optimizer,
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
    sizes = settings.layer_sizes()
    acts = settings.activations
    x = torch.from_numpy(np.ascontiguousarray(normalizer.normalize_features(x_raw)))
    y = torch.from_numpy(np.ascontiguousarray(normalizer.normalize_targets(y_raw)).reshape(-1, 1))
    with _torch_session(settings.num_threads):
        if settings.trainer == "manual":
            res = _train(opt, x, y, sizes, tuple(a == "relu" for a in acts), settings.batch_size,
                         settings.learning_rate, epochs, deadline, progress)
        else:
            res = _train_autograd(opt, x, y, sizes, acts, settings.batch_size, settings.learning_rate, epochs,
                                  deadline, progress)
        resid = _forward(opt.params, sizes, acts, x) - y
        final_loss = float(torch.dot(resid.view(-1), resid.view(-1))) / x.shape[0]
    run = TrainingRun(
        kind=kind,
        epochs_requested=epochs,
        epochs_completed=res.epochs_completed,
        batches=res.batches,
        stopped_by_budget=res.stopped_by_budget,
        time_budget_s=None if time_budget_s is None else float(time_budget_s),
        elapsed_s=time.perf_counter() - t0,
        n_samples=int(x.shape[0]),
        n_new_samples=int(n_new),
        epoch_loss=res.epoch_loss,
        finished_utc=_utc_now(),
        loss_curve=res.loss_curve,
    )
    record = TrainingRecord(
        n_references=len(segments),
        n_samples=int(x.shape[0]),
        epochs_run=previous_epochs + res.epochs_completed,
        steps=opt.step,
        final_loss=final_loss,
        final_rmse=math.sqrt(final_loss) * normalizer.target_std,
        runs=(*previous_runs, run),
    )
    return TrainedEffortModel(settings, normalizer, ts, record, opt, x_raw, y_raw, segments, domain)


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
    ts = _check_ts(ts)
    x_raw, y_raw, segments = _training_rows(references, targets, ts, settings, allow_empty=False)
    normalizer = Normalizer.from_data(x_raw, y_raw)
    gen = torch.Generator()
    gen.manual_seed(settings.seed)
    sizes = settings.layer_sizes()
    params = _init_params(sizes, gen)
    opt = _Optimizer(params, torch.zeros_like(params), torch.zeros_like(params), 0, gen)
    if labels is not None and len(labels) != len(segments):
        raise SignalError(f"labels must name every reference: got {len(labels)} labels for {len(segments)} references")
    domain = TrainingDomain.from_rows(settings.features, x_raw, labels if labels is not None else ())
    return _run_and_record(
        "fit", settings, normalizer, ts, opt, x_raw, y_raw, segments, settings.epochs,
        None, None, x_raw.shape[0], t0, (), 0, domain, progress,
    )


# ---------------------------------------------------------------------------
# File container (.npz + JSON header + SHA-256)
# ---------------------------------------------------------------------------

_REQUIRED_META = ("format", "format_version", "settings", "features", "architecture", "ts", "adam", "training")
_REQUIRED_ARRAYS = (
    "params", "adam_m", "adam_v", "generator_state", "norm_feature_mean", "norm_feature_std",
    "norm_target", "train_features", "train_targets", "train_segment_lengths",
)


def _digest(meta_bytes: bytes, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    h.update(meta_bytes)
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"\0{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _write_container(path: str | os.PathLike[str], meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    meta_bytes = json.dumps(meta, sort_keys=True, allow_nan=False).encode("utf-8")
    members = {name: np.ascontiguousarray(a) for name, a in arrays.items()}
    digest = _digest(meta_bytes, members)
    members["meta"] = np.frombuffer(meta_bytes, dtype=np.uint8)
    members["sha256"] = np.frombuffer(digest.encode("ascii"), dtype=np.uint8)
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".nnilc-model-", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **members)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _read_container(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    where = os.fspath(path)
    if not os.path.isfile(where):
        raise ModelFileError(f"{where}: model file does not exist")
    try:
        with open(where, "rb") as f:
            raw = f.read()
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            members = {name: z[name] for name in z.files}
    except Exception as exc:  # any failure to parse the archive is a bad file
        raise ModelFileError(
            f"{where}: not a readable model file (truncated or corrupt .npz archive: {type(exc).__name__}: {exc})"
        ) from None
    if "meta" not in members:
        raise ModelFileError(f"{where}: missing key 'meta' (not a {FORMAT_NAME} file)")
    try:
        meta_bytes = members.pop("meta").tobytes()
        meta = json.loads(meta_bytes.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ModelFileError(f"{where}: corrupt JSON header ({exc})") from None
    if not isinstance(meta, dict):
        raise ModelFileError(f"{where}: corrupt JSON header (not an object)")
    if meta.get("format") != FORMAT_NAME:
        raise ModelFileError(f"{where}: format {meta.get('format')!r} is not {FORMAT_NAME!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            f"{where}: format_version {meta.get('format_version')!r} is not supported (expected {FORMAT_VERSION})"
        )
    missing = [k for k in _REQUIRED_META if k not in meta]
    if missing:
        raise ModelFileError(f"{where}: missing header keys {missing}")
    missing = [k for k in (*_REQUIRED_ARRAYS, "sha256") if k not in members]
    if missing:
        raise ModelFileError(f"{where}: missing array keys {missing}")
    stored = members.pop("sha256").tobytes().decode("ascii", errors="replace")
    if stored != _digest(meta_bytes, members):
        raise ModelFileError(f"{where}: SHA-256 checksum mismatch (file corrupt or modified)")
    return meta, members


# ---------------------------------------------------------------------------
# Benchmarks
# ---------------------------------------------------------------------------


def _synthetic_campaign(n_refs: int, n_samples: int, ts: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Sines of several frequencies/amplitudes and a static friction map target (V)."""
    t = np.arange(n_samples) * ts
    refs, tgts = [], []
    for j in range(n_refs):
        f = 0.3 + 0.7 * (j % 10) / 9.0
        a = 10.0 + 10.0 * (j // 10)
        r = a * np.sin(2 * np.pi * f * t)
        v = 2 * np.pi * f * a * np.cos(2 * np.pi * f * t)
        refs.append(r)
        tgts.append(0.3 * np.tanh(v / 0.5) + 0.002 * v)
    return refs, tgts


def _baseline_epoch(
    x: torch.Tensor, y: torch.Tensor, settings: NNSettings, cap_s: float = 25.0
) -> tuple[float, int, int]:
    """One epoch of a plain eager loop: DataLoader, nn.Sequential, autograd, torch.optim.Adam.

    Returns ``(epoch_seconds, batches_run, batches_per_epoch)``.  If the epoch
    runs longer than ``cap_s`` (a heavily loaded machine), it stops and the
    epoch time is extrapolated from the batches run.
    """
    from torch.utils.data import DataLoader, TensorDataset

    gen = torch.Generator().manual_seed(settings.seed)
    layers: list[torch.nn.Module] = []
    sizes = settings.layer_sizes()
    for l, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(torch.nn.Linear(n_in, n_out, dtype=_DTYPE))
        if settings.activations[l] == "relu":
            layers.append(torch.nn.ReLU())
    net = torch.nn.Sequential(*layers)
    optim = torch.optim.Adam(net.parameters(), lr=settings.learning_rate)
    loader = DataLoader(TensorDataset(x, y), batch_size=settings.batch_size, shuffle=True, generator=gen)
    n_batches, done = len(loader), 0
    t0 = time.perf_counter()
    for xb, yb in loader:
        optim.zero_grad()
        loss = torch.nn.functional.mse_loss(net(xb), yb)
        loss.backward()
        optim.step()
        done += 1
        if time.perf_counter() - t0 > cap_s:
            break
    return (time.perf_counter() - t0) * n_batches / done, done, n_batches


def bench_cases(
    n_refs: int = 30, n_samples: int = 6000, epochs: int = 100, repeats: int = 3
) -> list[dict[str, Any]]:
    """Speed of training and prediction, every case on one thread against a baseline on one thread.

    Cases (paper settings, 30 references x 6000 samples = 180,000 rows, batch 128):

    1. ``train_epoch``: one epoch of :func:`fit` on the default path (autograd +
       ``torch.optim.Adam``; median of ``repeats``) against one epoch of a plain eager loop,
       ``DataLoader`` + ``nn.Sequential`` + autograd + ``torch.optim.Adam`` (float64), also on
       **one** thread (a fair comparison: the old baseline ran at torch's default thread count
       and lost most of its time to thread contention).
    2. ``train_epoch_manual``: one epoch of the hand-written path (``trainer="manual"``) against
       the default path's epoch (``ratio`` = how much faster the hand-written path is; it is kept
       only while this is >= 2).
    3. ``train_{epochs}_epochs``: the full default :func:`fit` (one run, measured) against
       ``epochs`` x the baseline epoch (extrapolated).
    4. ``predict_6000``: :meth:`TrainedEffortModel.predict` on a 6000-sample trial (median of
       200) against features + normalization + ``nn.Sequential`` forward with autograd enabled.

    Returns
    -------
    list of dict
        ``{"name", "n", "median_s", "baseline", "baseline_median_s", "ratio"}`` with
        ``ratio = baseline_median_s / median_s`` (speed-up).
    """
    ts = 1e-3
    refs, tgts = _synthetic_campaign(n_refs, n_samples, ts)
    paper = NNSettings(epochs=epochs, num_threads=1)
    one = dataclasses.replace(paper, epochs=1)
    manual = dataclasses.replace(one, trainer="manual")
    fit(refs[:1], tgts[:1], ts, one)  # warm-up: torch's first-call initialization
    fit(refs[:1], tgts[:1], ts, manual)

    def epoch_time(settings: NNSettings) -> float:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fit(refs, tgts, ts, settings)
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    ours_epoch = epoch_time(one)
    manual_epoch = epoch_time(manual)

    x_raw, y_raw, _ = _training_rows(refs, tgts, ts, paper, allow_empty=False)
    norm = Normalizer.from_data(x_raw, y_raw)
    x = torch.from_numpy(np.ascontiguousarray(norm.normalize_features(x_raw)))
    y = torch.from_numpy(np.ascontiguousarray(norm.normalize_targets(y_raw)).reshape(-1, 1))
    prev = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        base_epoch, base_done, base_total = _baseline_epoch(x, y, paper)
    finally:
        torch.set_num_threads(prev)
    base_note = "" if base_done == base_total else f", extrapolated from {base_done}/{base_total} batches"

    t0 = time.perf_counter()
    model = fit(refs, tgts, ts, paper)
    ours_full = time.perf_counter() - t0

    r = refs[min(7, n_refs - 1)]
    module = model.to_module()

    def baseline_predict() -> np.ndarray:
        xf = reference_features(r, ts, model.features, model.settings.v_smooth_mm_s)
        z = torch.from_numpy(np.ascontiguousarray(model.normalizer.normalize_features(xf)))
        out = module(z)
        return model.normalizer.denormalize_targets(out.detach().numpy()[:, 0])

    def median_time(fn: Any, n: int = 200) -> float:
        fn()
        ts_ = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            ts_.append(time.perf_counter() - t0)
        return statistics.median(ts_)

    ours_pred = median_time(lambda: model.predict(r, ts))
    prev = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        base_pred = median_time(baseline_predict)
    finally:
        torch.set_num_threads(prev)
    n_rows = x_raw.shape[0]
    return [
        {
            "name": "train_epoch", "n": n_rows, "median_s": ours_epoch,
            "baseline": f"DataLoader + nn.Sequential + autograd + torch.optim.Adam, 1 epoch, 1 thread{base_note}",
            "baseline_median_s": base_epoch, "ratio": base_epoch / ours_epoch,
            "path": "autograd + torch.optim.Adam (fused), 1 thread",
        },
        {
            "name": "train_epoch_manual", "n": n_rows, "median_s": manual_epoch,
            "baseline": "the default path's epoch (autograd + torch.optim.Adam, 1 thread)",
            "baseline_median_s": ours_epoch, "ratio": ours_epoch / manual_epoch,
            "path": "hand-written backward + Adam on preallocated buffers, 1 thread",
        },
        {
            "name": f"train_{epochs}_epochs", "n": n_rows, "median_s": ours_full,
            "baseline": f"{epochs} x the DataLoader baseline epoch (1 thread, extrapolated)",
            "baseline_median_s": epochs * base_epoch, "ratio": epochs * base_epoch / ours_full,
            "path": "autograd + torch.optim.Adam (fused), 1 thread", "target_s": 20.0,
            "final_loss": model.training.final_loss,
        },
        {
            "name": f"predict_{r.shape[0]}", "n": r.shape[0], "median_s": ours_pred,
            "baseline": "features + nn.Sequential forward with autograd, 1 thread",
            "baseline_median_s": base_pred, "ratio": base_pred / ours_pred,
        },
    ]
