"""Settings of the effort network: architecture, inputs and training (:class:`NNSettings`).

No torch here: the settings, and everything that only reads them, import without it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..errors import ConfigError

__all__ = ["FEATURES", "ACTIVATIONS", "ADAM_BETAS", "ADAM_EPS", "NNSettings", "PAPER_SETTINGS", "check_features",
           "is_int", "is_real", "n_params"]

#: Feature names accepted in :attr:`NNSettings.features`, with their units.
FEATURES: dict[str, str] = {
    "position": "mm",
    "velocity": "mm/s",
    "acceleration": "mm/s^2",
    "sign_velocity": "1",
}

#: Hidden-layer activations accepted in :attr:`NNSettings.activation` (the torch functions of the
#: same names, :func:`nnilc_opt.nn.train.activation_function`).
ACTIVATIONS: tuple[str, ...] = ("relu", "tanh", "sigmoid", "gelu", "silu", "elu", "softplus")

#: Adam constants (torch.optim.Adam defaults).
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8


def is_int(x: object) -> bool:
    """True for Python/numpy integers, not bools."""
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def is_real(x: object) -> bool:
    """True for Python/numpy integers and floats, not bools."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def n_params(sizes: tuple[int, ...] | list[int]) -> int:
    """Length of the flat parameter vector of layer widths ``sizes``: every ``W_l`` (out x in) and ``b_l``."""
    return sum(n_out * n_in + n_out for n_in, n_out in zip(sizes[:-1], sizes[1:]))


def check_features(features: object, name: str = "features") -> tuple[str, ...]:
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


#: Fields of model files written by earlier versions that no longer exist: ``trainer`` chose between
#: autograd and a hand-written backward pass, removed when the bench measured it below 2x faster
#: (both trained the same network); such files still load.
RETIRED_FIELDS = frozenset({"trainer"})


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
        if not isinstance(hidden, tuple) or not hidden or not all(is_int(h) and h >= 1 for h in hidden):
            raise ConfigError(f"hidden must be a non-empty tuple of positive ints, e.g. (8, 16, 8), got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in hidden))
        if self.third_activation not in ("relu", "linear"):
            raise ConfigError(f"third_activation must be 'relu' or 'linear', got {self.third_activation!r}")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"activation must be one of {tuple(ACTIVATIONS)}, got {self.activation!r}")
        if self.third_activation == "linear" and len(self.hidden) < 3:
            raise ConfigError(
                f"third_activation='linear' needs at least 3 hidden layers, got hidden={self.hidden!r}"
            )
        object.__setattr__(self, "features", check_features(self.features))
        if not is_real(self.v_smooth_mm_s) or not math.isfinite(self.v_smooth_mm_s) or self.v_smooth_mm_s <= 0:
            raise ConfigError(f"v_smooth_mm_s must be a finite float > 0 (mm/s), got {self.v_smooth_mm_s!r}")
        object.__setattr__(self, "v_smooth_mm_s", float(self.v_smooth_mm_s))
        for name, low in (("epochs", 1), ("batch_size", 1), ("seed", 0), ("num_threads", 1)):
            value = getattr(self, name)
            if not is_int(value) or value < low:
                raise ConfigError(f"{name} must be an int >= {low}, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.seed >= 2**63:
            raise ConfigError(f"seed must be an int in [0, 2**63), got {self.seed!r}")
        lr = self.learning_rate
        if not is_real(lr) or not math.isfinite(lr) or lr <= 0:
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
        d = {k: v for k, v in d.items() if k not in RETIRED_FIELDS}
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

