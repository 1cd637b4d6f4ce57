"""Helpers shared by the modules of :mod:`nnilc_opt.stability`: JSON-safe values and argument checks.

The three argument checks (``as_int``, ``as_float``, ``check_ts``) are the ones the check always
had; they move into the package-wide validation module when that exists (issue 14).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from ..errors import SamplingTimeError, StabilityConfigError


def as_int(name: str, v: Any, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or int(v) < lo:
        raise StabilityConfigError(f"{name}: expected an integer >= {lo}, got {v!r}")
    return int(v)


def as_float(name: str, v: Any, *, lo: float | None = None, lo_open: bool = False, hi: float | None = None,
              hi_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)):
        raise StabilityConfigError(f"{name}: expected a finite number, got {v!r}")
    v = float(v)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise StabilityConfigError(f"{name}: expected a value {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise StabilityConfigError(f"{name}: expected a value {'<' if hi_open else '<='} {hi:g}, got {v!r}")
    return v


def check_ts(name: str, ts: float, expected: float) -> None:
    if abs(float(ts) - float(expected)) > 1e-12 * float(expected):
        raise SamplingTimeError(f"{name}: expected the model's ts = {expected:g} s, got {ts:g} s")


def finite_or_str(v):
    """JSON-safe float: non-finite values become the strings ``"inf"``, ``"-inf"``, ``"nan"``."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (numbers.Integral,)):
        return int(v)
    v = float(v)
    if math.isfinite(v):
        return v
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def jsonify(obj):
    if isinstance(obj, dict):
        return {str(k): jsonify(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonify(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [jsonify(v) for v in obj.tolist()]
    if isinstance(obj, (str,)) or obj is None:
        return obj
    if isinstance(obj, (numbers.Number, np.bool_)):
        return finite_or_str(obj)
    return str(obj)
