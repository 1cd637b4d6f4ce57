"""A configuration written back as TOML: :func:`dumps_toml`, the inverse of ``tomllib.loads`` for the values a
configuration holds.

The standard library reads TOML but does not write it; a configuration ``commission`` derives (or any
mapping of the same kinds) is written by this module: strings, booleans, integers, finite floats, arrays
of those (nested: matrices), tables and arrays of tables (``[[task.schedule]]``). ``tomllib.loads`` of the
text gives the mapping back exactly (floats by ``repr``, which round-trips every double).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from ..errors import ConfigError

__all__ = ["dumps_toml"]

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    if not isinstance(k, str) or not k:
        raise ConfigError(f"TOML key: expected a non-empty string, got {k!r}")
    return k if _BARE.match(k) else _string(k)


def _string(s: str) -> str:
    out = s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t").replace("\r", "\\r")
    out = "".join(c if ord(c) >= 0x20 or c in "\\" else f"\\u{ord(c):04x}" for c in out)
    return f'"{out}"'


def _value(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigError(f"{where}: expected a finite number, got {v!r}")
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if hasattr(v, "item") and getattr(v, "ndim", None) == 0:  # a numpy scalar
        return _value(v.item(), where)
    if isinstance(v, Sequence) or hasattr(v, "tolist"):
        seq = v.tolist() if hasattr(v, "tolist") else list(v)
        return "[" + ", ".join(_value(x, f"{where}[{i}]") for i, x in enumerate(seq)) + "]"
    raise ConfigError(f"{where}: a {type(v).__name__} has no TOML form")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _emit(d: Mapping, path: list[str], lines: list[str]) -> None:
    scalars = [(k, v) for k, v in d.items() if not isinstance(v, Mapping) and not _is_table_array(v)]
    tables = [(k, v) for k, v in d.items() if isinstance(v, Mapping)]
    arrays = [(k, v) for k, v in d.items() if _is_table_array(v)]
    where = ".".join(path) or "config"
    for k, v in scalars:
        if v is None:
            continue  # TOML has no null: an absent key is the default
        lines.append(f"{_key(k)} = {_value(v, f'{where}.{k}')}")
    for k, v in tables:
        sub = path + [k]
        lines.append("")
        lines.append("[" + ".".join(_key(x) for x in sub) + "]")
        _emit(v, sub, lines)
    for k, v in arrays:
        sub = path + [k]
        for item in v:
            lines.append("")
            lines.append("[[" + ".".join(_key(x) for x in sub) + "]]")
            _emit(item, sub, lines)


def dumps_toml(d: Mapping, header: str = "") -> str:
    """``d`` as TOML text; ``header`` (lines without ``#``) becomes a comment at the top.

    ``None`` values are left out (TOML has no null). Raises :class:`~nnilc_opt.errors.ConfigError` for a
    value TOML cannot hold (a non-finite float, an object), naming its dotted key.

    Examples
    --------
    >>> import tomllib
    >>> text = dumps_toml({"name": "x", "rig": {"ts": 5e-4, "plant": {"M": 1.0}}, "task": {"schedule": [
    ...     {"reference": "smooth-sine:1:5", "trials": 3}]}})
    >>> tomllib.loads(text)["rig"]["plant"]["M"], tomllib.loads(text)["task"]["schedule"][0]["trials"]
    (1.0, 3)
    """
    if not isinstance(d, Mapping):
        raise ConfigError(f"config: expected a mapping, got {type(d).__name__}")
    lines: list[str] = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    _emit(d, [], lines)
    return "\n".join(lines).lstrip("\n") + "\n"
