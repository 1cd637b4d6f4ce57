"""Input checks of the estimation package (each bad input raises its own error, naming the argument)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from ..errors import ParameterError, SignalError
from ..validation import real

__all__ = ["MM_PER_M", "check_real", "check_matrix", "check_square", "check_psd", "check_model", "check_signal", "check_inputs", "make_readonly", "check_gain_mode"]


#: Metres to millimetres.
MM_PER_M = 1000.0


Gain = Literal["time-varying", "steady-state"]


def check_real(value: object, name: str) -> float:
    """``value`` as a finite float (:func:`nnilc_opt.validation.real`)."""
    return real(name, value)


def check_matrix(
    value: object, shape: tuple[int, ...], name: str, exc: type[Exception] = ParameterError
) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape``; else ``exc`` naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise exc(f"{name} must be a real float array of shape {shape}: {e}") from None
    if arr.shape != shape:
        raise exc(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise exc(f"{name} must be finite")
    return arr


def check_square(value: object, name: str) -> np.ndarray:
    """A finite square float64 matrix; else ParameterError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ParameterError(f"{name} must be a real square float array (n, n): {e}") from None
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] < 1:
        raise ParameterError(f"{name} must be a square array of shape (n, n), got shape {arr.shape}")
    return check_matrix(arr, arr.shape, name)


def check_psd(value: object, name: str, n: int | None = None) -> np.ndarray:
    """A symmetric positive semi-definite matrix (n x n when ``n`` is given), within round-off of the largest entry."""
    arr = check_square(value, name) if n is None else check_matrix(value, (n, n), name)
    scale = max(float(np.abs(arr).max()), 1e-300)
    if np.abs(arr - arr.T).max() > 1e-12 * scale:
        raise ParameterError(f"{name} must be symmetric, got {arr.tolist()}")
    arr = 0.5 * (arr + arr.T)
    lam_min = float(np.linalg.eigvalsh(arr).min())
    if lam_min < -1e-12 * scale:
        raise ParameterError(
            f"{name} must be positive semi-definite, got smallest eigenvalue {lam_min:.3g} for {arr.tolist()}"
        )
    return arr


def check_model(F: object, B: object, H: object, n: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate (F, B, H); return F (n, n), B (n, m), H (n,). ``n`` defaults to F's size."""
    if n is None:
        F_ = check_square(F, "F")
        n = F_.shape[0]
    else:
        F_ = check_matrix(F, (n, n), "F")
    B_ = np.asarray(B, dtype=np.float64)
    if B_.shape == (n,):
        B_ = B_.reshape(n, 1)
    if B_.ndim != 2 or B_.shape[0] != n or B_.shape[1] < 1:
        raise ParameterError(f"B must have shape ({n}, m) or ({n},), got {B_.shape}")
    H_ = np.asarray(H, dtype=np.float64)
    if H_.shape not in ((n,), (1, n)):
        raise ParameterError(f"H must have shape (1, {n}) or ({n},) (one measured output), got {H_.shape}")
    H_ = H_.reshape(n)
    if not (np.all(np.isfinite(B_)) and np.all(np.isfinite(H_))):
        raise ParameterError("B and H must be finite")
    return F_, B_, H_


def check_signal(value: object, name: str) -> np.ndarray:
    """A finite 1-D float64 signal; else SignalError naming ``name`` (:func:`nnilc_opt.signals.as_signal`)."""
    from ..signals import as_signal

    return as_signal(value, name)


def check_inputs(u: object, N: int, m: int) -> np.ndarray:
    """``u`` as (N, m): a 1-D (N,) signal when m = 1, else (N, m)."""
    try:
        arr = np.asarray(u, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise SignalError(f"u must be a real float array of shape (N,) or (N, {m}): {e}") from None
    if arr.ndim == 1 and m == 1:
        arr = arr.reshape(-1, 1)
    elif arr.ndim == 1 or arr.ndim > 2 or arr.shape[1] != m:
        want = "1-D of shape (N,) or (N, 1)" if m == 1 else f"of shape (N, {m}) (one column per input of B)"
        raise SignalError(f"u must be {want}, got shape {arr.shape}")
    if arr.shape[0] != N:
        raise SignalError(f"y and u must have the same length, got len(y) = {N}, len(u) = {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        n_bad = int(arr.size - np.count_nonzero(np.isfinite(arr)))
        raise SignalError(f"u must be finite, got {n_bad} NaN/inf value(s)")
    return arr


def make_readonly(*arrays: np.ndarray) -> None:
    """Mark arrays read-only (the results of the filters are shared, never edited in place)."""
    for a in arrays:
        a.setflags(write=False)


def check_gain_mode(gain: object) -> str:
    """The gain mode: "time-varying" (optimal gains from P0) or "steady-state" (the DARE gain); else ParameterError."""
    if gain not in ("time-varying", "steady-state"):
        raise ParameterError(f"gain must be 'time-varying' or 'steady-state', got {gain!r}")
    return str(gain)
