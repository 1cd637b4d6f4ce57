"""MAP files: which variables of a foreign ``.mat``/CSV file are which log channels.

A MAP file is a small TOML document (read with :mod:`tomllib`) that tells
:func:`nnilc_opt.rig.logformat.import_mat` and
:func:`nnilc_opt.rig.logformat.import_csv` how to turn the variables of a file
written by someone else into a :class:`~nnilc_opt.rig.logformat.CampaignLog`:
the channel expressions and their units, the sampling time, the command
limits, the controller description and how to split one long record into
trials. The schema is documented in ``docs/log-format.md``; the EMPS benchmark
map is ``examples/emps_map.toml``.

This module is the pure part: parsing the map into a frozen :class:`MapSpec`,
the safe product-expression language, and the repetition-period detector. It
knows nothing about HDF5 or about the log types.

Expressions
-----------
A channel (or controller parameter) is given by a *product expression*:
factors separated by ``*``, each factor a number literal (``1000``,
``-1.5e-3``) or a name (``qm``, ``gtau``). Names resolve to a variable of the
source file or to an entry of the map's ``[constants]`` table. Nothing else is
accepted (no ``+``, no calls, no attribute access) and nothing is ever passed
to :func:`eval`: the expression is tokenised with one regular expression per
factor.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from nnilc_opt.errors import LogFormatError

__all__ = [
    "MAP_VERSION",
    "ChannelSpec",
    "MapSpec",
    "ProductExpression",
    "parse_expression",
    "load_map",
    "parse_map",
    "unit_scale",
    "detect_period",
    "PERIOD_RTOL",
    "CHANNEL_ROLES",
]

MAP_VERSION = "1.0"

#: Relative tolerance of "the reference repeats exactly": two samples are equal
#: when they differ by at most ``PERIOD_RTOL * max|r|``. A reference generated
#: by a program repeats to rounding (EMPS: 5e-16 m on 0.25 m, i.e. 2e-15
#: relative); 1e-9 is far above rounding and far below any real difference.
PERIOD_RTOL = 1e-9

#: Roles an extra channel may declare (``role = "..."`` in ``[channels.<name>]``),
#: each with the unit it must have:
#:
#: ``"known_input"`` (V)
#:     A known, non-learned signal that is *already inside* the logged
#:     ``command`` (e.g. test pulses added at the amplifier input). Identification
#:     does not add it to the force again (the force is ``gtau * command``) and
#:     replay adds it to the simulated controller output before saturation.
#: ``"disturbance"`` (N)
#:     A known force acting on the body that is *not* in the command.
#:     Identification adds it to ``gtau * command`` and replay to the drive force.
CHANNEL_ROLES: Mapping[str, str] = MappingProxyType({"known_input": "V", "disturbance": "N"})

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")

#: Unit conversion factors ``value_in_to = factor * value_in_from``.
_UNIT_FACTORS: dict[tuple[str, str], float] = {
    ("m", "mm"): 1000.0,
    ("mm", "m"): 1e-3,
    ("um", "mm"): 1e-3,
    ("mm", "um"): 1000.0,
    ("um", "m"): 1e-6,
    ("m", "um"): 1e6,
    ("mV", "V"): 1e-3,
    ("V", "mV"): 1000.0,
    ("ms", "s"): 1e-3,
    ("s", "ms"): 1000.0,
}


def unit_scale(from_unit: str, to_unit: str) -> float | None:
    """Factor converting a value in ``from_unit`` to ``to_unit``.

    Returns 1.0 for equal units, the known factor for the pairs of
    ``_UNIT_FACTORS`` (m/mm/um, V/mV, s/ms), and ``None`` when the two units
    are not convertible by this table.
    """
    if from_unit == to_unit:
        return 1.0
    return _UNIT_FACTORS.get((from_unit, to_unit))


@dataclass(frozen=True)
class ProductExpression:
    """A product of number literals and names, ``c * x1 * x2 * ...``.

    Attributes
    ----------
    text : str
        The expression as written in the map.
    coefficient : float
        Product of all number literals (1.0 when there are none).
    names : tuple of str
        The named factors, in order of appearance.
    """

    text: str
    coefficient: float
    names: tuple[str, ...]

    def evaluate(self, lookup: Mapping[str, Any], *, where: str) -> np.ndarray | float:
        """Evaluate with names taken from ``lookup``.

        Each name must map to a real number or a real 1-D/column array;
        arrays of different lengths are refused. Returns a float when every
        factor is a scalar, else a float64 array.
        """
        value: np.ndarray | float = float(self.coefficient)
        length: int | None = None
        for name in self.names:
            if name not in lookup:
                raise LogFormatError(
                    f"{where}: expression {self.text!r} names {name!r}, which is neither a "
                    f"variable of the source nor a map constant (available: {sorted(lookup)})"
                )
            arr = _as_real_array(lookup[name], where=f"{where}: variable {name!r}")
            if arr.size == 1:
                value = value * float(arr.reshape(-1)[0])
                continue
            if length is not None and arr.size != length:
                raise LogFormatError(
                    f"{where}: expression {self.text!r}: variable {name!r} has {arr.size} samples, "
                    f"expected {length} like the other factors"
                )
            length = arr.size
            value = value * arr
        if isinstance(value, np.ndarray):
            return np.asarray(value, dtype=np.float64)
        return float(value)


def _as_real_array(obj: Any, *, where: str) -> np.ndarray:
    arr = np.asarray(obj)
    if arr.dtype.kind not in "fiub":
        raise LogFormatError(f"{where}: has dtype {arr.dtype}, expected real numbers")
    arr = arr.astype(np.float64)
    if arr.ndim > 2 or (arr.ndim == 2 and min(arr.shape) > 1):
        raise LogFormatError(
            f"{where}: has shape {arr.shape}, expected a scalar, a vector or a column"
        )
    if arr.size == 0:
        raise LogFormatError(f"{where}: is empty, expected at least one sample")
    return arr.reshape(-1)


def parse_expression(text: Any, *, where: str) -> ProductExpression:
    """Parse a product expression safely (no :func:`eval`).

    Parameters
    ----------
    text : str, int or float
        ``"gtau*vir"``, ``"1000*qm"``, ``"qm"``, ``"0"``, or a bare number.
    where : str
        Location used in error messages (map file and key).

    Raises
    ------
    LogFormatError
        For anything but factors joined by ``*``.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise LogFormatError(f"{where}: expected an expression string or a number, got {text!r}")
    if isinstance(text, (int, float)):
        if not math.isfinite(float(text)):
            raise LogFormatError(f"{where}: number {text!r} is not finite")
        return ProductExpression(text=repr(text), coefficient=float(text), names=())
    factors = [f.strip() for f in text.split("*")]
    if not text.strip() or any(not f for f in factors):
        raise LogFormatError(
            f"{where}: expression {text!r} is not a product of names and numbers "
            "(expected e.g. 'gtau*vir' or '1000*qm')"
        )
    coefficient = 1.0
    names: list[str] = []
    for factor in factors:
        if _NUMBER.match(factor):
            value = float(factor)
            if not math.isfinite(value):
                raise LogFormatError(f"{where}: number {factor!r} is not finite")
            coefficient *= value
        elif _NAME.match(factor):
            names.append(factor)
        else:
            raise LogFormatError(
                f"{where}: factor {factor!r} of expression {text!r} is neither a number nor a "
                "name; only products like 'gtau*vir' are allowed"
            )
    return ProductExpression(text=text, coefficient=coefficient, names=tuple(names))


@dataclass(frozen=True)
class ChannelSpec:
    """How one log channel is computed from the source variables.

    ``value = scale * expr`` where ``scale`` converts ``from_unit`` to ``unit``.
    ``role`` is ``None`` for a plain channel or one of :data:`CHANNEL_ROLES`.
    """

    name: str
    expr: ProductExpression
    unit: str
    from_unit: str
    scale: float
    role: str | None = None


@dataclass(frozen=True)
class MapSpec:
    """A parsed MAP file. Build it with :func:`load_map` or :func:`parse_map`.

    Attributes
    ----------
    path : str
        File the map came from (``"<string>"`` when parsed from text).
    fmt : {"mat", "csv"}
        Source format the map is written for.
    time : ChannelSpec or None
        Time variable (unit s after scaling); ``None`` means ``t0 + k*ts``.
    ts : float
        Sample time, s.
    channels : mapping of str to ChannelSpec
        Every log channel, the four required ones included.
    command_limits : (float, float)
        Actuator limits in the command unit.
    controller : mapping
        Literal controller description (type, units, free text).
    controller_parameters : mapping of str to ProductExpression
        Numeric controller parameters (``[controller.parameters]``), each a
        product expression evaluated to a scalar at import (``kp = "kp"``
        takes the file's scalar ``kp``).
    architecture : {"serial", "parallel"}
    trial_split : "auto", "none" or int
        ``"auto"`` detects the reference period (:func:`detect_period`),
        an int is a fixed trial length, ``"none"`` keeps one trial.
    reference_id : str
        Base identifier of the reference (trial reference ids derive from it).
    constants : mapping of str to float
        Named numbers usable in expressions.
    name, source : str
        Campaign name and provenance.
    attrs : mapping
        Free-form JSON attributes copied into the campaign.
    csv_delimiter : str
        Column delimiter for CSV sources.
    """

    path: str
    fmt: Literal["mat", "csv"]
    time: ChannelSpec | None
    ts: float
    channels: Mapping[str, ChannelSpec]
    command_limits: tuple[float, float]
    controller: Mapping[str, Any]
    architecture: Literal["serial", "parallel"]
    trial_split: str | int
    reference_id: str
    controller_parameters: Mapping[str, ProductExpression] = field(default_factory=dict)
    constants: Mapping[str, float] = field(default_factory=dict)
    name: str = ""
    source: str = ""
    attrs: Mapping[str, Any] = field(default_factory=dict)
    csv_delimiter: str = ","

    def names_used(self) -> frozenset[str]:
        """Every name an expression of the map refers to (channels, time, controller parameters)."""
        exprs = [cs.expr for cs in self.channels.values()] + list(self.controller_parameters.values())
        if self.time is not None:
            exprs.append(self.time.expr)
        return frozenset(n for e in exprs for n in e.names)

    @property
    def channel_roles(self) -> dict[str, str]:
        """``{channel: role}`` of the channels that declare a role."""
        return {k: cs.role for k, cs in self.channels.items() if cs.role is not None}


_REQUIRED = ("reference", "measured_output", "command", "learned_signal")

_TOP_KEYS = {
    "map_version", "format", "name", "source", "architecture", "reference_id",
    "sampling", "channels", "limits", "controller", "trials", "constants", "attrs", "csv",
}


def load_map(path: str | Path) -> MapSpec:
    """Read and check a MAP file (TOML).

    Raises
    ------
    LogFormatError
        If the file is missing, is not TOML, or breaks the schema of
        ``docs/log-format.md``; the message names the map file and the key.
    """
    from ..validation import MAP_MAX_BYTES, read_text

    p = Path(path)
    text = read_text(p, LogFormatError, "map file ", "MAP file (TOML)", max_bytes=MAP_MAX_BYTES)
    return parse_map(text, path=str(p))


def parse_map(text: str, *, path: str = "<string>") -> MapSpec:
    """Parse MAP-file text; see :func:`load_map`."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LogFormatError(f"map file {path!r}: not valid TOML ({exc})") from None
    w = f"map file {path!r}"
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise LogFormatError(f"{w}: unknown keys {sorted(unknown)} (allowed: {sorted(_TOP_KEYS)})")
    version = doc.get("map_version")
    if version != MAP_VERSION:
        raise LogFormatError(f"{w}, key 'map_version': is {version!r}, expected {MAP_VERSION!r}")
    fmt = doc.get("format")
    if fmt not in ("mat", "csv"):
        raise LogFormatError(f"{w}, key 'format': is {fmt!r}, expected 'mat' or 'csv'")
    architecture = doc.get("architecture")
    if architecture not in ("serial", "parallel"):
        raise LogFormatError(
            f"{w}, key 'architecture': is {architecture!r}, expected 'serial' or 'parallel'"
        )

    sampling = _table(doc, "sampling", w)
    ts = sampling.get("ts")
    if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not (math.isfinite(ts) and ts > 0):
        raise LogFormatError(f"{w}, key 'sampling.ts': is {ts!r}, expected a positive number of seconds")
    time_spec: ChannelSpec | None = None
    if "time" in sampling:
        time_spec = _channel_spec("time", sampling["time"], w + ", key 'sampling.time'", default_unit="s")
        if time_spec.unit != "s":
            raise LogFormatError(f"{w}, key 'sampling.time': unit is {time_spec.unit!r}, expected 's'")
    extra_sampling = set(sampling) - {"ts", "time"}
    if extra_sampling:
        raise LogFormatError(f"{w}, table 'sampling': unknown keys {sorted(extra_sampling)}")

    chans_doc = _table(doc, "channels", w)
    channels: dict[str, ChannelSpec] = {}
    for cname, cdoc in chans_doc.items():
        if not _NAME.match(cname) or cname == "time":
            raise LogFormatError(f"{w}, table 'channels': {cname!r} is not a valid channel name")
        channels[cname] = _channel_spec(cname, cdoc, f"{w}, key 'channels.{cname}'", default_unit=None)
        role = channels[cname].role
        if role is not None and cname in _REQUIRED:
            raise LogFormatError(
                f"{w}, key 'channels.{cname}.role': is {role!r}, but {cname!r} is a required channel; "
                "a role is for extra channels only"
            )

    limits = _table(doc, "limits", w)
    cmd = limits.get("command")
    if (
        not isinstance(cmd, list)
        or len(cmd) != 2
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in cmd)
        or not all(math.isfinite(v) for v in cmd)
        or not cmd[0] < cmd[1]
    ):
        raise LogFormatError(f"{w}, key 'limits.command': is {cmd!r}, expected [low, high] with low < high")

    controller = dict(doc.get("controller", {})) if isinstance(doc.get("controller", {}), dict) else None
    if controller is None:
        raise LogFormatError(f"{w}, key 'controller': expected a table")
    params_doc = controller.pop("parameters", {})
    if not isinstance(params_doc, dict):
        raise LogFormatError(f"{w}, key 'controller.parameters': expected a table of expressions")
    controller_parameters: dict[str, ProductExpression] = {}
    for k, v in params_doc.items():
        if k in controller:
            raise LogFormatError(
                f"{w}, key 'controller.parameters.{k}': also given as a literal 'controller.{k}'"
            )
        controller_parameters[k] = parse_expression(v, where=f"{w}, key 'controller.parameters.{k}'")

    trials = doc.get("trials", {"split": "none"})
    if not isinstance(trials, dict):
        raise LogFormatError(f"{w}, key 'trials': expected a table")
    split: str | int
    if "trial_length" in trials and "split" in trials:
        raise LogFormatError(f"{w}, table 'trials': give either 'split' or 'trial_length', not both")
    if "trial_length" in trials:
        split = trials["trial_length"]
        if isinstance(split, bool) or not isinstance(split, int) or split < 1:
            raise LogFormatError(
                f"{w}, key 'trials.trial_length': is {split!r}, expected a positive integer"
            )
    else:
        split = trials.get("split", "none")
        if split not in ("auto", "none"):
            raise LogFormatError(
                f"{w}, key 'trials.split': is {split!r}, expected 'auto' or 'none' "
                "(or give 'trial_length')"
            )
    extra_trials = set(trials) - {"split", "trial_length"}
    if extra_trials:
        raise LogFormatError(f"{w}, table 'trials': unknown keys {sorted(extra_trials)}")

    constants_doc = doc.get("constants", {})
    if not isinstance(constants_doc, dict):
        raise LogFormatError(f"{w}, key 'constants': expected a table")
    constants: dict[str, float] = {}
    for k, v in constants_doc.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise LogFormatError(f"{w}, key 'constants.{k}': is {v!r}, expected a finite number")
        constants[k] = float(v)

    attrs = doc.get("attrs", {})
    if not isinstance(attrs, dict):
        raise LogFormatError(f"{w}, key 'attrs': expected a table")
    csv_doc = doc.get("csv", {})
    if not isinstance(csv_doc, dict) or set(csv_doc) - {"delimiter"}:
        raise LogFormatError(f"{w}, key 'csv': expected a table with only 'delimiter'")
    delimiter = csv_doc.get("delimiter", ",")
    if not isinstance(delimiter, str) or len(delimiter) != 1:
        raise LogFormatError(f"{w}, key 'csv.delimiter': is {delimiter!r}, expected one character")

    for key in ("name", "source", "reference_id"):
        if key in doc and not isinstance(doc[key], str):
            raise LogFormatError(f"{w}, key {key!r}: expected a string")
    ref_default = channels["reference"].expr.text if "reference" in channels else "reference"

    return MapSpec(
        path=path,
        fmt=fmt,
        time=time_spec,
        ts=float(ts),
        channels=MappingProxyType(channels),
        command_limits=(float(cmd[0]), float(cmd[1])),
        controller=MappingProxyType(controller),
        controller_parameters=MappingProxyType(controller_parameters),
        architecture=architecture,
        trial_split=split,
        reference_id=doc.get("reference_id", ref_default),
        constants=MappingProxyType(constants),
        name=doc.get("name", ""),
        source=doc.get("source", ""),
        attrs=MappingProxyType(dict(attrs)),
        csv_delimiter=delimiter,
    )


def _table(doc: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = doc.get(key)
    if not isinstance(value, dict):
        raise LogFormatError(f"{where}, key {key!r}: missing or not a table")
    return value


def _channel_spec(name: str, cdoc: Any, where: str, *, default_unit: str | None) -> ChannelSpec:
    if isinstance(cdoc, (str, int, float)) and not isinstance(cdoc, bool):
        cdoc = {"expr": cdoc}
    if not isinstance(cdoc, dict):
        raise LogFormatError(f"{where}: expected a table with 'expr' and 'unit' or an expression string")
    allowed = {"expr", "unit", "from_unit", "scale"} | ({"role"} if name != "time" else set())
    unknown = set(cdoc) - allowed
    if unknown:
        raise LogFormatError(f"{where}: unknown keys {sorted(unknown)} (allowed: {', '.join(sorted(allowed))})")
    if "expr" not in cdoc:
        raise LogFormatError(f"{where}: missing 'expr'")
    expr = parse_expression(cdoc["expr"], where=where + ".expr")
    unit = cdoc.get("unit", default_unit)
    if not isinstance(unit, str) or not unit:
        raise LogFormatError(f"{where}.unit: is {unit!r}, expected a unit string such as 'mm', 'V', 's'")
    from_unit = cdoc.get("from_unit", unit)
    if not isinstance(from_unit, str) or not from_unit:
        raise LogFormatError(f"{where}.from_unit: is {from_unit!r}, expected a unit string")
    scale = cdoc.get("scale")
    if scale is not None and (
        isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale == 0
    ):
        raise LogFormatError(f"{where}.scale: is {scale!r}, expected a finite non-zero number")
    if "from_unit" in cdoc:
        # A unit claim: the scale must be the conversion factor from_unit -> unit.
        implied = unit_scale(from_unit, unit)
        if implied is None:
            raise LogFormatError(
                f"{where}: unit mismatch: no known conversion from {from_unit!r} to {unit!r} "
                "(known: m/mm/um, V/mV, s/ms); drop 'from_unit' and give a plain 'scale'"
            )
        if scale is not None and not math.isclose(float(scale), implied, rel_tol=1e-12):
            raise LogFormatError(
                f"{where}: unit mismatch: scale {scale!r} does not convert {from_unit!r} to "
                f"{unit!r} (expected scale {implied!r})"
            )
        scale = implied
    elif scale is None:
        scale = 1.0
    role = cdoc.get("role")
    if role is not None:
        if role not in CHANNEL_ROLES:
            raise LogFormatError(
                f"{where}.role: is {role!r}, expected one of {sorted(CHANNEL_ROLES)} "
                "('known_input': a known signal already inside the logged command, V; "
                "'disturbance': a known force not in the command, N)"
            )
        if unit != CHANNEL_ROLES[role]:
            raise LogFormatError(
                f"{where}.unit: unit mismatch: is {unit!r}, a {role!r} channel must be in "
                f"{CHANNEL_ROLES[role]!r}"
            )
    return ChannelSpec(name=name, expr=expr, unit=unit, from_unit=from_unit, scale=float(scale), role=role)


def detect_period(reference: np.ndarray, *, rtol: float = PERIOD_RTOL) -> int | None:
    """Smallest period ``P`` with ``r[k + P] == r[k]`` for every ``k`` (to ``rtol``).

    .. math::  P = \\min\\{p \\ge 2 : \\max_k |r_{k+p} - r_k| \\le \\text{rtol}\\,\\max_k |r_k|\\},
               \\quad 2 \\le p \\le N/2

    The whole overlap is compared, so a partial final period must also match
    the start of the reference. Periods longer than ``N/2`` (fewer than two
    repetitions) are not searched: such a record has no detectable period.

    Parameters
    ----------
    reference : 1-D float array
        The reference of the whole record.
    rtol : float
        Relative tolerance (see :data:`PERIOD_RTOL`).

    Returns
    -------
    int or None
        The period in samples, or ``None`` if the reference does not repeat
        (a constant reference returns ``None``: its period is not defined).
    """
    r = np.asarray(reference, dtype=np.float64).reshape(-1)
    n = r.size
    if n < 4:
        return None
    tol = rtol * float(np.max(np.abs(r)))
    if float(np.ptp(r)) <= tol:
        return None
    # Candidates: lags where the first sample repeats; each is then checked on
    # the whole overlap, cheapest test first.
    lags = np.arange(2, n // 2 + 1)
    cand = lags[np.abs(r[lags] - r[0]) <= tol]
    probe = min(64, n)
    for p in cand:
        p = int(p)
        m = min(probe, n - p)
        if np.max(np.abs(r[p : p + m] - r[:m])) > tol:
            continue
        if np.max(np.abs(r[p:] - r[: n - p])) <= tol:
            return p
    return None
