"""The model file: one uncompressed ``.npz`` with a JSON header, float64 arrays and a SHA-256 digest.

Nothing is pickled (``np.load(path, allow_pickle=False)`` reads it, without torch); see
``docs/nn.md`` (File format) for every member. :func:`save_model` / :func:`load_model` are the bodies
of :meth:`nnilc_opt.nn.TrainedEffortModel.save` and ``.load``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from typing import Any

import numpy as np

from .. import __version__ as _NNILC_VERSION
from ..errors import ConfigError, ModelFileError
from ..validation import read_bytes
from .domain import TrainingDomain
from .features import Normalizer, check_ts
from .records import TrainingRecord, utc_now
from .settings import ADAM_BETAS, ADAM_EPS, NNSettings, check_features, n_params

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "REQUIRED_META", "REQUIRED_ARRAYS", "digest", "write_container",
           "read_container", "save_model", "load_model"]

#: Identifier and version of the model file written by :meth:`TrainedEffortModel.save`.
FORMAT_NAME = "nnilc_opt.nn.EffortModel"
FORMAT_VERSION = 1

REQUIRED_META = ("format", "format_version", "settings", "features", "architecture", "ts", "adam", "training")
REQUIRED_ARRAYS = (
    "params", "adam_m", "adam_v", "generator_state", "norm_feature_mean", "norm_feature_std",
    "norm_target", "train_features", "train_targets", "train_segment_lengths",
)


def digest(meta_bytes: bytes, arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the JSON header bytes and every array (name, dtype, shape, bytes), in name order."""
    h = hashlib.sha256()
    h.update(meta_bytes)
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"\0{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_container(path: str | os.PathLike[str], meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Write ``meta`` (JSON) and ``arrays`` with their digest to ``path``, via a temporary file and a rename."""
    meta_bytes = json.dumps(meta, sort_keys=True, allow_nan=False).encode("utf-8")
    members = {name: np.ascontiguousarray(a) for name, a in arrays.items()}
    sha = digest(meta_bytes, members)
    members["meta"] = np.frombuffer(meta_bytes, dtype=np.uint8)
    members["sha256"] = np.frombuffer(sha.encode("ascii"), dtype=np.uint8)
    from ..atomic import atomic_write

    atomic_write(os.fspath(path), lambda f: np.savez(f, **members), what="model file")


def read_container(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read and check a container: ``(meta, arrays)``; :class:`ModelFileError` naming what is wrong."""
    where = os.fspath(path)
    if not os.path.isfile(where):
        raise ModelFileError(f"{where}: model file does not exist")
    try:
        raw = read_bytes(where, ModelFileError, "", "model file")
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            members = {name: z[name] for name in z.files}
    except ModelFileError:
        raise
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
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ModelFileError(f"{where}: missing header keys {missing}")
    missing = [k for k in (*REQUIRED_ARRAYS, "sha256") if k not in members]
    if missing:
        raise ModelFileError(f"{where}: missing array keys {missing}")
    stored = members.pop("sha256").tobytes().decode("ascii", errors="replace")
    if stored != digest(meta_bytes, members):
        raise ModelFileError(f"{where}: SHA-256 checksum mismatch (file corrupt or modified)")
    return meta, members


def save_model(model: Any, path: str | os.PathLike[str]) -> None:
    """Write a :class:`~nnilc_opt.nn.TrainedEffortModel` to ``path`` (see the module docstring)."""
    from .train import torch_version

    settings, state = model.settings, model.state
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "created_utc": utc_now(),
        "nnilc_opt_version": _NNILC_VERSION,
        "torch_version": torch_version(),
        "numpy_version": np.__version__,
        "settings": settings.to_dict(),
        "features": list(settings.features),
        "architecture": {
            "layer_sizes": list(settings.layer_sizes()),
            "activations": list(settings.activations),
            "dtype": "float64",
            "n_params": int(state.params.numel()),
        },
        "ts": model.ts,
        "adam": {"step": state.step, "betas": list(ADAM_BETAS), "eps": ADAM_EPS},
        "training": model.training.to_dict(),
        "domain": model.domain.to_dict(),
    }
    arrays = {
        **state.arrays(),
        "norm_feature_mean": model.normalizer.feature_mean,
        "norm_feature_std": model.normalizer.feature_std,
        "norm_target": np.array([model.normalizer.target_mean, model.normalizer.target_std]),
        "train_features": model.train_features,
        "train_targets": model.train_targets,
        "train_segment_lengths": np.array(model.segment_lengths, dtype=np.int64),
    }
    write_container(path, meta, arrays)


def load_model(cls: type, path: str | os.PathLike[str], expected_features: Any = None) -> Any:
    """Read a model file into ``cls`` (:class:`~nnilc_opt.nn.TrainedEffortModel`); see its ``load``."""
    expected = None if expected_features is None else check_features(expected_features, "expected_features")
    meta, arrays = read_container(path)
    where = os.fspath(path)
    try:
        return _from_contents(cls, where, meta, arrays, expected)
    except ModelFileError:
        raise
    except (KeyError, TypeError, AttributeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f"{where}: invalid model content ({type(exc).__name__}: {exc})") from None


def _from_contents(
    cls: type, where: str, meta: dict[str, Any], arrays: dict[str, np.ndarray], expected: tuple[str, ...] | None
) -> Any:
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
    n_par, n_feat = n_params(sizes), len(settings.features)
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
    from .train import state_from_arrays

    step = int(meta["adam"]["step"])
    ts = check_ts(meta["ts"])
    state = state_from_arrays(arrays["params"], arrays["adam_m"], arrays["adam_v"], step, arrays["generator_state"])
    domain = TrainingDomain.from_dict(meta["domain"]) if "domain" in meta else None
    return cls(settings, normalizer, ts, training, state, xf, yt, seg.tolist(), domain)
