"""Session and journal files that can only be data.

A state file is a magic line, the SHA-256 of the payload and an ``npz`` payload (no pickle)
holding the arrays and one JSON document. The JSON document is plain data plus a few tagged
entries (``__float__``, ``__array__``, ``__tuple__``, ``__dict__``, ``__dataclass__``).

A ``__dataclass__`` entry names a type of :data:`STATE_TYPES`, an explicit allow-list of the
dataclasses a session or journal may hold, **by name**. It is rebuilt field by field from
that list: an unknown name, an unknown or missing field, or a field of the wrong type is
refused with one :class:`SessionFileError` naming the file and the entry. Nothing in the file
chooses a module to import or an attribute to follow, so a crafted file (whose SHA-256 line
anyone can recompute) can do no more than fail to load.
"""

from __future__ import annotations

import dataclasses
import importlib
import io
import json
from pathlib import Path
from typing import Callable

import numpy as np

from .atomic import atomic_write_bytes, sha256_bytes
from .errors import ConfigError

__all__ = ["SessionFileError", "StateContentError", "STATE_TYPES", "pack_state", "unpack_state", "write_state_file", "read_state_file",
           "state_type"]

SESSION_MAGIC = b"NNILC-STATE v1\n"


class SessionFileError(ConfigError):
    """A session or journal file is corrupt, truncated, crafted, or belongs to another configuration."""


class StateContentError(SessionFileError):
    """A state file whose checksum holds but whose content is refused (crafted, or of another version):
    never the result of an interrupted write."""


# --------------------------------------------------------------------------- field kinds
def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _arr(v) -> bool:
    return isinstance(v, np.ndarray) and v.dtype.kind in "biuf"


_KINDS: dict[str, Callable[[object], bool]] = {
    "array": _arr,
    "float": _num,
    "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "bool": lambda v: isinstance(v, bool),
    "str": lambda v: isinstance(v, str),
    "str?": lambda v: v is None or isinstance(v, str),
    "dict": lambda v: isinstance(v, dict),
    "floats": lambda v: isinstance(v, tuple) and all(_num(x) for x in v),
    "Trial": lambda v: type(v).__name__ == "Trial" and type(v).__module__ == "nnilc_opt.signals",
}

#: The dataclasses a session or journal may hold: name -> (module, qualified name, {field: kind}).
#: The module is this table's, never the file's.
STATE_TYPES: dict[str, tuple[str, str, dict[str, str]]] = {
    "Trial": ("nnilc_opt.signals", "Trial",
              {"r": "array", "y": "array", "y_true": "array", "u": "array", "v": "array", "v_applied": "array",
               "saturated": "array", "meta": "dict"}),
    "TrialRecord": ("nnilc_opt.signals", "TrialRecord",
                    {"j": "int", "trial": "Trial", "y_filtered": "array", "u_next": "array",
                     "reference_label": "str?", "status": "str", "update_time_s": "float", "seeded": "bool",
                     "info": "dict"}),
    "QPResult": ("nnilc_opt.qp.problem", "QPResult",
                 {"w": "array", "x": "array", "status": "str", "objective": "float", "max_violation": "float",
                  "iterations": "int", "solve_time_s": "float", "setup_time_s": "float", "backend": "str",
                  "multipliers": "array", "kkt_residual": "float", "message": "str"}),
    "QPStructure": ("nnilc_opt.qp.problem", "QPStructure",
                    {"A": "array", "B": "array", "Cz": "array", "Dz": "array", "Cc": "array", "Dc": "array",
                     "N": "int", "x0": "array"}),
    "StableInverse": ("nnilc_opt.laws.plant_inversion", "StableInverse",
                      {"d": "int", "gain": "float", "den": "array", "b_stable": "array", "b_unstable_rev": "array",
                       "unstable_gain": "float", "n_unstable": "int", "b_zpetc": "array", "edges": "str"}),
    "RiccatiGains": ("nnilc_opt.laws.norm_optimal", "RiccatiGains",
                     {"K": "array", "Hinv": "array", "A": "array", "B": "array", "C": "array", "D": "float",
                      "we": "float", "rho": "float"}),
    "QFilter": ("nnilc_opt.filters", "QFilter",
                {"b": "floats", "a": "floats", "ts": "float", "zero_phase": "bool", "name": "str"}),
    "BackwardForwardQFilter": ("nnilc_opt.laws.linear", "BackwardForwardQFilter",
                               {"b": "floats", "a": "floats", "ts": "float", "zero_phase": "bool", "name": "str"}),
}


def state_type(name: str) -> type:
    """The class registered as ``name`` in :data:`STATE_TYPES` (``KeyError`` for another name)."""
    mod, qual, _ = STATE_TYPES[name]
    return getattr(importlib.import_module(mod), qual)


def _registered_name(obj) -> str | None:
    cls = type(obj)
    for name, (mod, qual, _) in STATE_TYPES.items():
        if cls.__module__ == mod and cls.__qualname__ == qual:
            return name
    return None


# --------------------------------------------------------------------------- pack / unpack
class UnregisteredStateType(TypeError):
    """A dataclass of :mod:`nnilc_opt` that :data:`STATE_TYPES` does not list (a programming error)."""


def pack_state(obj, arrays: dict[str, np.ndarray], path: str = "s"):
    """``obj`` as JSON-able data; arrays go to ``arrays`` under unique keys.

    Supported: None, bool, int, float (inf/NaN too), str, numpy scalars and arrays, lists,
    tuples, dicts with string keys, and instances of the dataclasses of :data:`STATE_TYPES`.
    Raises ``TypeError`` for anything else (:class:`UnregisteredStateType` for a dataclass of
    the package that the allow-list misses).
    """
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return {"__float__": repr(float(obj))}
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"{path}: arrays of dtype {obj.dtype} are not state")
        key = f"a{len(arrays)}"
        arrays[key] = np.ascontiguousarray(obj)
        return {"__array__": key}
    if isinstance(obj, tuple):
        return {"__tuple__": [pack_state(x, arrays, f"{path}[{i}]") for i, x in enumerate(obj)]}
    if isinstance(obj, list):
        return [pack_state(x, arrays, f"{path}[{i}]") for i, x in enumerate(obj)]
    if isinstance(obj, dict):
        if not all(isinstance(k, str) for k in obj):
            raise TypeError(f"{path}: dict keys must be strings")
        return {"__dict__": {k: pack_state(v, arrays, f"{path}.{k}") for k, v in obj.items()}}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        name = _registered_name(obj)
        if name is None:
            if type(obj).__module__.startswith("nnilc_opt."):
                raise UnregisteredStateType(f"{path}: {type(obj).__qualname__} is not in statefile.STATE_TYPES")
            raise TypeError(f"{path}: {type(obj).__name__} is not serializable state")
        fields = {f.name: pack_state(getattr(obj, f.name), arrays, f"{path}.{f.name}")
                  for f in dataclasses.fields(obj) if f.init}
        return {"__dataclass__": name, "fields": fields}
    raise TypeError(f"{path}: {type(obj).__name__} is not serializable state")


def _bad(where: str, path: str, msg: str) -> SessionFileError:
    return StateContentError(f"{where}: entry {path}: {msg}")


_MAX_DEPTH = 64


def unpack_state(data, arrays: dict[str, np.ndarray], where: str = "state", path: str = "state", _depth: int = 0):
    """Inverse of :func:`pack_state`; every defect is a :class:`SessionFileError` naming ``where``
    (the file) and the entry."""
    if _depth > _MAX_DEPTH:
        raise _bad(where, path, f"nested deeper than {_MAX_DEPTH} levels")
    if data is None or isinstance(data, (bool, int, str)):
        return data
    if isinstance(data, float):  # pack_state writes floats tagged; a bare one is still plain data
        return data
    if isinstance(data, list):
        return [unpack_state(x, arrays, where, f"{path}[{i}]", _depth + 1) for i, x in enumerate(data)]
    if not isinstance(data, dict):
        raise _bad(where, path, f"unexpected {type(data).__name__}")
    if len(data) == 1 and "__float__" in data:
        s = data["__float__"]
        if not isinstance(s, str) or len(s) > 40:
            raise _bad(where, path, "__float__ is not a number's text")
        try:
            return float(s)
        except ValueError:
            raise _bad(where, path, f"__float__ {s!r} is not a number") from None
    if len(data) == 1 and "__array__" in data:
        key = data["__array__"]
        if not isinstance(key, str) or key not in arrays:
            raise _bad(where, path, f"__array__ names {key!r}, which the payload does not hold")
        a = arrays[key]
        if a.dtype.kind not in "biuf":
            raise _bad(where, path, f"array {key!r} has dtype {a.dtype}, expected a numeric one")
        return np.array(a)
    if len(data) == 1 and "__tuple__" in data:
        items = data["__tuple__"]
        if not isinstance(items, list):
            raise _bad(where, path, "__tuple__ is not a list")
        return tuple(unpack_state(x, arrays, where, f"{path}[{i}]", _depth + 1) for i, x in enumerate(items))
    if len(data) == 1 and "__dict__" in data:
        d = data["__dict__"]
        if not isinstance(d, dict):
            raise _bad(where, path, "__dict__ is not an object")
        return {k: unpack_state(v, arrays, where, f"{path}.{k}", _depth + 1) for k, v in d.items()}
    if "__dataclass__" in data:
        return _unpack_dataclass(data, arrays, where, path, _depth)
    raise _bad(where, path, f"unknown entry {sorted(data)[:4]}")


def _unpack_dataclass(data: dict, arrays, where: str, path: str, depth: int):
    name = data["__dataclass__"]
    if set(data) != {"__dataclass__", "fields"} or not isinstance(data["fields"], dict):
        raise _bad(where, path, "a __dataclass__ entry holds exactly '__dataclass__' and 'fields' (an object)")
    if isinstance(name, str) and ":" in name:  # files of earlier versions: "module:qualname" of a listed type
        mod, _, qual = name.partition(":")
        legacy = next((k for k, (m, q, _) in STATE_TYPES.items() if (m, q) == (mod, qual)), None)
        name = legacy if legacy is not None else name
    if not isinstance(name, str) or name not in STATE_TYPES:
        shown = repr(name)[:80]
        raise _bad(where, path, f"__dataclass__ {shown} is not a type a session or journal may hold "
                                f"(allowed: {', '.join(sorted(STATE_TYPES))})")
    kinds = STATE_TYPES[name][2]
    given = data["fields"]
    unknown = sorted(set(given) - set(kinds))
    if unknown:
        raise _bad(where, path, f"{name} has no field {unknown[0]!r}")
    cls = state_type(name)
    required = {f.name for f in dataclasses.fields(cls)
                if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    missing = sorted(required - set(given))
    if missing:
        raise _bad(where, path, f"{name} lacks its field {missing[0]!r}")
    kw = {}
    for k, v in given.items():
        val = unpack_state(v, arrays, where, f"{path}.{k}", depth + 1)
        if not _KINDS[kinds[k]](val):
            raise _bad(where, f"{path}.{k}", f"{name}.{k} is {type(val).__name__}, expected {kinds[k]}")
        kw[k] = val
    try:
        return cls(**kw)
    except (ValueError, TypeError, ConfigError) as exc:  # the type's own validation
        raise _bad(where, path, f"{name} refused its fields ({' '.join(str(exc).split())[:160]})") from None


# --------------------------------------------------------------------------- files
def write_state_file(path: str | Path, obj, kind: str, what: str = "session") -> Path:
    """Write ``obj`` (see :func:`pack_state`) to ``path``: magic line, SHA-256 line, npz payload; atomically."""
    arrays: dict[str, np.ndarray] = {}
    doc = {"kind": kind, "state": pack_state(obj, arrays)}
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(doc, allow_nan=False).encode("utf-8"), dtype=np.uint8), **arrays)
    payload = buf.getvalue()
    return atomic_write_bytes(path, SESSION_MAGIC + sha256_bytes(payload).encode() + b"\n" + payload, what=what)


def read_state_file(path: str | Path, kind: str, what: str = "session"):
    """Read a file written by :func:`write_state_file`; every defect raises :class:`SessionFileError`."""
    from .validation import read_bytes

    p = Path(path)
    raw = read_bytes(p, SessionFileError, f"{what}: ", f"{kind} file")
    if not raw.startswith(SESSION_MAGIC):
        raise SessionFileError(f"{what}: {p} is not a nnilc_opt {kind} file (bad header)")
    rest = raw[len(SESSION_MAGIC):]
    digest, _, payload = rest.partition(b"\n")
    if len(digest) != 64 or sha256_bytes(payload) != digest.decode("ascii", "replace"):
        raise SessionFileError(f"{what}: {p}: checksum mismatch (truncated or modified file)")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        doc = json.loads(arrays.pop("__meta__").tobytes().decode("utf-8"))
    except Exception as exc:  # noqa: BLE001 - any decoding failure of a checksummed file is a format error
        raise SessionFileError(f"{what}: {p}: unreadable payload ({' '.join(str(exc).split())[:160]})") from None
    if not isinstance(doc, dict) or set(doc) != {"kind", "state"}:
        raise StateContentError(f"{what}: {p}: the payload is not a {{kind, state}} document")
    if doc.get("kind") != kind:
        raise StateContentError(f"{what}: {p} holds a {doc.get('kind')!r} file, expected {kind!r}")
    return unpack_state(doc["state"], arrays, where=f"{what}: {p}")
