"""Typed getters of configuration values: one message format for every key of every table.

Every getter takes the value read from the TOML table and ``where``, the dotted key it came from,
and returns the value typed (``int``, ``float``, ``str``, ``bool``, a list or a tuple of floats) or
raises :class:`~nnilc_opt.errors.ConfigError` with the message

``WHERE: expected EXPECTED, got DESCRIPTION[WHY]``

e.g. ``task.trials: expected an integer in [1, 10000], got 2.7 (a float)``. TOML tells integers and
floats apart, so an integer key refuses ``20.0`` (with the hint to write it without a decimal
point) and every number key refuses booleans. The admissible ranges live in the schema
(:mod:`nnilc_opt.config.schema`), which calls these getters; code outside the configuration
package (``[nn]``, ``[sweep]``) uses them directly for its own tables.
"""

from __future__ import annotations

import math
from typing import Any

from ..errors import ConfigError, NnilcError
from ..validation import range_text

__all__ = ["MISSING", "describe", "fmt", "range_text", "bad", "as_int", "as_float", "as_str", "as_bool",
           "as_list", "as_floats", "take", "join", "rewrap"]

#: Marker of an absent value (``None`` is a value a caller may mean).
MISSING: Any = object()


def describe(v: Any) -> str:
    """A TOML-flavoured description of a value for an error message (``2.7 (a float)``, ``a table``)."""
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean)"
    if isinstance(v, int):
        return f"{v} (an integer)"
    if isinstance(v, float):
        return f"{v!r} (a float)"
    if isinstance(v, str):
        s = v if len(v) <= 40 else v[:37] + "..."
        return f'"{s}" (a string)'
    if isinstance(v, list):
        return f"an array of {len(v)}"
    if isinstance(v, dict):
        return "a table"
    return f"{v} (a {type(v).__name__})"


def fmt(x: float) -> str:
    """A bound as the messages print it: ``%g`` for floats, ``str`` for integers."""
    return f"{x:g}" if isinstance(x, float) else str(x)


def bad(where: str, expected: str, v: Any, why: str = "") -> ConfigError:
    """The error of a value ``v`` at ``where`` that is not ``expected`` (returned, for ``raise``)."""
    return ConfigError(f"{where}: expected {expected}, got {describe(v)}{why}")


def as_int(v: Any, where: str, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (never a bool, never a float) in ``[lo, hi]``."""
    rng = range_text(lo, hi, False, False)
    exp = f"an integer {rng}".strip()
    if isinstance(v, bool) or not isinstance(v, int):
        why = " (write it without a decimal point)" if isinstance(v, float) and v.is_integer() else ""
        raise bad(where, exp, v, why)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise bad(where, exp, v)
    return v


def as_float(v: Any, where: str, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
             hi_open: bool = False, unit: str = "") -> float:
    """A finite number (integer or float, never a bool) in the given range; returned as float.

    ``unit`` is named after the range in the message (not without a range).
    """
    rng = range_text(lo, hi, lo_open, hi_open)
    exp = f"a finite number {rng}{(' ' + unit) if unit and rng else ''}".strip()
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise bad(where, exp, v)
    x = float(v)
    if not math.isfinite(x):
        raise bad(where, exp, v)
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise bad(where, exp, v)
    if hi is not None and (x >= hi if hi_open else x > hi):
        raise bad(where, exp, v)
    return x


def as_str(v: Any, where: str, choices: tuple[str, ...] | None = None) -> str:
    """A string, one of ``choices`` when they are given."""
    exp = "a string" if choices is None else "one of " + ", ".join(f'"{c}"' for c in choices)
    if not isinstance(v, str) or (choices is not None and v not in choices):
        raise bad(where, exp, v)
    return v


def as_bool(v: Any, where: str) -> bool:
    """``true`` or ``false`` (never an integer)."""
    if not isinstance(v, bool):
        raise bad(where, "true or false", v)
    return v


def as_list(v: Any, where: str, what: str, min_len: int = 0, max_len: int | None = None) -> list:
    """An array of ``min_len`` to ``max_len`` elements (``what`` names them in the message)."""
    n = f"{min_len} to {max_len}" if max_len is not None else f"at least {min_len}"
    exp = f"an array of {n} {what}"
    if not isinstance(v, list) or len(v) < min_len or (max_len is not None and len(v) > max_len):
        raise bad(where, exp, v)
    return v


def as_floats(v: Any, where: str, min_len: int = 1, max_len: int | None = None, **rng) -> tuple[float, ...]:
    """An array of numbers, each checked by :func:`as_float` with ``rng`` (``where[i]`` in messages)."""
    seq = as_list(v, where, "numbers", min_len, max_len)
    return tuple(as_float(x, f"{where}[{i}]", **rng) for i, x in enumerate(seq))


def take(d: Any, where: str, allowed) -> dict:
    """``d`` as a table whose keys are all in ``allowed``."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table, got {describe(d)}")
    unknown = set(d) - set(allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; expected some of {sorted(allowed)}")
    return d


def join(where: str, key: str) -> str:
    """The dotted key ``where.key`` (``key`` alone at the top level)."""
    return f"{where}.{key}" if where else key


def rewrap(exc: NnilcError, where: str) -> NnilcError:
    """The same error type with ``where`` in front of the message (one line)."""
    msg = str(exc)
    if msg.startswith(where):
        return type(exc)(msg)
    last = where.rsplit(".", 1)[-1].split("[", 1)[0]
    if msg.startswith(f"{last}: "):  # e.g. "reference: ..." raised for "task.reference"
        msg = msg[len(last) + 2:]
    return type(exc)(f"{where}: {msg}")
