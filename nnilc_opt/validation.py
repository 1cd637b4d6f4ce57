"""Validation of settings values: one message format for every frozen settings dataclass of the library.

Every check names the field and the expected value and raises the caller's error type (default
:class:`~nnilc_opt.errors.ParameterError`), e.g. ``Actuator.M: expected a finite number > 0, got -1.0``.
The configuration file's typed getters (:mod:`nnilc_opt.config.values`) are stricter about TOML types
(an integral float is not an integer there) and describe the value got in TOML terms; this module is for
values handed over in Python, where numpy scalars are numbers too.

>>> real("Actuator.M", 2)
2.0
>>> real("Actuator.M", -1.0, lo=0.0, lo_open=True)
Traceback (most recent call last):
...
nnilc_opt.errors.ParameterError: Actuator.M: expected a finite number > 0, got -1.0
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from .errors import ParameterError

__all__ = ["real", "integer", "sampling_time", "range_text"]


def _number(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def range_text(lo=None, hi=None, lo_open: bool = False, hi_open: bool = False, *, number=_number, ge: str = ">=",
               le: str = "<=") -> str:
    """``"in [lo, hi)"``, ``"> lo"``, ``"<= hi"`` or ``""``: the admissible range in words (``number`` formats
    the bounds; ``ge``/``le`` are the non-strict signs, e.g. ``"≥"`` in the docs)."""
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{number(lo)}, {number(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else ge} {number(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else le} {number(hi)}"
    return ""


def real(name: str, value: Any, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
         hi_open: bool = False, unit: str = "", error: type[Exception] = ParameterError) -> float:
    """``value`` as a finite float within the range (a bool is not a number); else ``error`` naming ``name``."""
    rng = range_text(lo, hi, lo_open, hi_open)
    exp = f"a finite number {rng}".rstrip() + (f" {unit}" if unit else "")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f"{name}: expected {exp}, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) \
            or (hi is not None and (v >= hi if hi_open else v > hi)):
        raise error(f"{name}: expected {exp}, got {value!r}")
    return v


def integer(name: str, value: Any, *, lo: int | None = None, hi: int | None = None,
            error: type[Exception] = ParameterError) -> int:
    """``value`` as an int within ``[lo, hi]`` (numpy integers accepted, bools and floats not)."""
    exp = f"an integer {range_text(lo, hi)}".rstrip()
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise error(f"{name}: expected {exp}, got {value!r}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise error(f"{name}: expected {exp}, got {value!r}")
    return v


def sampling_time(value: Any, name: str = "ts", error: type[Exception] = ParameterError) -> float:
    """A sampling time: a finite number > 0, seconds."""
    return real(name, value, lo=0.0, lo_open=True, unit="s", error=error)


def read_bytes(path: Any, error: type[Exception], prefix: str, kind: str) -> bytes:
    """The bytes of the file ``path``; a missing file, a directory, no permission or another OS error
    raises ``error`` whose message starts with ``prefix`` (e.g. ``"session: "``), names the path and
    says what was expected (``kind``, e.g. ``"TOML configuration file"``), never an ``OSError``."""
    from pathlib import Path

    p = Path(path)
    try:
        return p.read_bytes()
    except FileNotFoundError:
        raise error(f"{prefix}{p}: no such {kind}") from None
    except IsADirectoryError:
        raise error(f"{prefix}{p}: is a directory, expected a {kind}") from None
    except PermissionError:
        raise error(f"{prefix}{p}: permission denied (cannot read the {kind})") from None
    except OSError as exc:
        raise error(f"{prefix}{p}: cannot read the {kind} ({exc.strerror or exc})") from None
