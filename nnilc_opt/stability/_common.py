"""Helpers shared by the modules of :mod:`nnilc_opt.stability`: JSON-safe values and argument checks.

``as_int`` and ``as_float`` are :mod:`nnilc_opt.validation`'s checks with the check's own error type;
``check_ts`` compares a sampling time with the model's.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from ..errors import SamplingTimeError, StabilityConfigError
from ..validation import integer, real


def as_int(name: str, v: Any, lo: int = 0) -> int:
    """An integer >= ``lo`` (:func:`nnilc_opt.validation.integer`), else :class:`StabilityConfigError`."""
    return integer(name, v, lo=lo, error=StabilityConfigError)


def as_float(name: str, v: Any, *, lo: float | None = None, lo_open: bool = False, hi: float | None = None,
             hi_open: bool = False) -> float:
    """A finite number in the range (:func:`nnilc_opt.validation.real`), else :class:`StabilityConfigError`."""
    return real(name, v, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, error=StabilityConfigError)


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
