"""Strict JSON for every file written and everything printed.

Python's :mod:`json` writes ``Infinity`` and ``NaN``, which strict parsers (a rig program's C
JSON library, ``jq``, ``JSON.parse``) refuse. Everything the toolkit writes or prints goes
through :func:`dumps`: a non-finite number becomes ``null`` and a status field beside it says
what it was, ``"KEY_status": "inf"`` (``"-inf"``, ``"nan"``; for a list holding some,
``"non-finite entries are null"``). numpy scalars and arrays become numbers and lists.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ["finite_json", "dumps"]


def _word(x: float) -> str:
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _conv(obj: Any, flag: list) -> Any:
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if math.isfinite(x):
            return x
        flag.append(_word(x))
        return None
    if isinstance(obj, np.ndarray):
        return _conv(obj.tolist(), flag)
    if isinstance(obj, dict):
        out: dict = {}
        for k, v in obj.items():
            sub: list = []
            out[str(k)] = _conv(v, sub)
            if sub:
                status = sub[0] if isinstance(v, (float, np.floating)) else "non-finite entries are null"
                out.setdefault(f"{k}_status", status)
                flag.append("nested")
        return out
    if isinstance(obj, (list, tuple)):
        return [_conv(x, flag) for x in obj]
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def finite_json(obj: Any) -> Any:
    """``obj`` as plain JSON data with every non-finite number ``null`` and a status field beside it."""
    return _conv(obj, [])


def dumps(obj: Any, **kw) -> str:
    """:func:`json.dumps` of :func:`finite_json` ``(obj)``, refusing ``NaN``/``Infinity`` (``allow_nan=False``)."""
    kw.pop("default", None)
    return json.dumps(finite_json(obj), allow_nan=False, **kw)
