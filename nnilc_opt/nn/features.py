"""The network's inputs: per-sample features of a reference and their normalization.

:func:`reference_features` turns a reference position into the columns the network reads
(position, velocity, acceleration, smoothed sign of velocity); :class:`Normalizer` holds the
z-scores frozen with a model; :func:`training_rows` stacks references and targets into rows.
No torch here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, ParameterError, SignalError
from .settings import NNSettings, check_features, is_real

__all__ = ["MIN_SAMPLES", "reference_features", "Normalizer", "check_ts", "as_signal", "as_trials", "training_rows",
           "readonly"]

#: Fewest samples of a reference (the acceleration's edge formula needs four).
MIN_SAMPLES = 4


def check_ts(ts: object) -> float:
    """``ts`` as a float; ParameterError unless finite and > 0 (s)."""
    if not is_real(ts) or not math.isfinite(ts) or ts <= 0:
        raise ParameterError(f"ts must be a finite sampling time > 0 in s (e.g. 1e-3), got {ts!r}")
    return float(ts)


def as_signal(x: object, name: str) -> np.ndarray:
    """1-D finite float64 copy of ``x`` with at least ``MIN_SAMPLES`` samples (:func:`nnilc_opt.signals.as_signal`)."""
    from ..signals import as_signal as signal

    return np.array(signal(x, name, min_n=MIN_SAMPLES))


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
    feats = check_features(features)
    ts = check_ts(ts)
    if not is_real(v_smooth_mm_s) or not math.isfinite(v_smooth_mm_s) or v_smooth_mm_s <= 0:
        raise ConfigError(f"v_smooth_mm_s must be a finite float > 0 (mm/s), got {v_smooth_mm_s!r}")
    r = as_signal(r, "r")
    cols: dict[str, np.ndarray] = {"position": r}
    if "velocity" in feats or "sign_velocity" in feats:
        cols["velocity"] = _velocity(r, ts)
    if "sign_velocity" in feats:
        cols["sign_velocity"] = np.tanh(cols["velocity"] / float(v_smooth_mm_s))
    if "acceleration" in feats:
        cols["acceleration"] = _acceleration(r, ts)
    return np.stack([cols[f] for f in feats], axis=1)


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only float64 copy of ``a``."""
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
        fm, fs = readonly(self.feature_mean), readonly(self.feature_std)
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


def as_trials(x: object, name: str) -> list[np.ndarray]:
    """A list of 1-D signals (each checked by :func:`as_signal`) from a list or a 2-D array (B, N)."""
    if isinstance(x, np.ndarray) and x.ndim == 2:
        seq: Sequence[object] = list(x)
    elif isinstance(x, (list, tuple)):
        seq = x
    else:
        raise SignalError(f"{name} must be a list of 1-D arrays or a 2-D array (B, N), got {type(x).__name__}")
    return [as_signal(s, f"{name}[{j}]") for j, s in enumerate(seq)]


def training_rows(
    references: object, targets: object, ts: float, settings: NNSettings, allow_empty: bool
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Training rows ``(x (n, F), u (n,), segment lengths)`` of references and targets, raw units.

    Features are computed per reference (:func:`reference_features`), so no difference straddles
    two trials; ``allow_empty`` accepts zero references (a fine-tune on the stored data).
    """
    refs = as_trials(references, "references")
    tgts = as_trials(targets, "targets")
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

