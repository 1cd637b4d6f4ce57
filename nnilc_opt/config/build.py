"""Build the objects of a configuration from their tables: Q-filters, laws and rigs.

The keys, types and ranges come from the schema (:mod:`nnilc_opt.config.tables`); what is left here
is what a table cannot say: which keys apply to which Q-filter type, a constrained law's limits inside
the rig's, friction parameters that depend on the preset, and the closed-loop stability of a rig.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigError, NnilcError
from ..filters import QFilter
from ..friction import LuGreFriction, StaticFriction
from ..plant import Actuator, Rig, Sensor, rig_preset
from .tables import (ACTUATOR, HALF_SPAN, LAW_TYPES, LAWS, Q_KEYS, Q_TABLES, Q_TYPES, RIG, SENSOR, SERIES,
                     V_SPAN_MIN)
from .values import as_float, as_str, describe, rewrap, take

__all__ = ["build_q", "build_law", "build_rig"]


def build_q(spec: Any, ts: float, where: str = "law.q") -> QFilter | None:
    """A Q-filter from its table.

    ``{type = "butterworth", order = 1..12, cutoff_hz in (0, 1/(2 ts)), zero_phase = bool}``,
    ``{type = "paper-eq20", zero_phase}`` (paper Eq. 20), ``{type = "coefficients", b = [...], a = [...],
    zero_phase}`` (descending powers of z, ``len(b) <= len(a) <= 13``) or ``{type = "none"}``
    (tables :data:`~nnilc_opt.config.tables.Q_TABLES`).
    """
    if spec is None:
        return None
    spec = take(spec, where, Q_KEYS)
    kind = as_str(spec.get("type", "butterworth"), f"{where}.type", Q_TYPES)
    table = Q_TABLES[kind]
    allowed = table.allowed() | {"type"}
    extra = set(spec) - allowed
    if extra:
        raise ConfigError(f"{where}: key(s) {sorted(extra)} do not apply to type {kind!r}; expected some of {sorted(allowed)}")
    if kind == "none":
        return None
    zp = table.get(spec, "zero_phase", where)
    try:
        if kind == "paper-eq20":
            return QFilter.paper_eq20(ts=ts, zero_phase=zp)
        if kind == "butterworth":
            order = table.get(spec, "order", where)
            fc = table.get(spec, "cutoff_hz", where, hi=0.5 / ts)
            return QFilter.butterworth(order, fc, ts, zero_phase=zp)
        for k in ("b", "a"):
            if k not in spec:
                raise ConfigError(f"{where}.{k}: required for type 'coefficients'")
        a = table.parse("a", spec["a"], where)
        b = table.parse("b", spec["b"], where, max_len=len(a))
        return QFilter(b, a, ts, zero_phase=zp, name="custom")
    except NnilcError as exc:
        raise rewrap(exc, where) from None


def build_law(spec: Any, ts: float, where: str = "law", limits: tuple[float, float] | None = None):
    """An ILC law from its table (``type`` plus that law's settings, typed and range-checked first).

    The law's class and keys come from the registry :data:`~nnilc_opt.config.tables.LAWS`.
    ``limits``: the actuator limits ``(v_min, v_max)`` of the rig; a constrained law's own
    ``v_min``/``v_max`` must lie inside them (a plan beyond them would rely on the amplifier's saturation).
    """
    if not isinstance(spec, dict):
        raise ConfigError(f"{where}: expected a table with a 'type' key, got {describe(spec)}")
    if "type" not in spec:
        raise ConfigError(f"{where}.type: required, one of {list(LAW_TYPES)}")
    kind = spec["type"]
    if not isinstance(kind, str) or kind not in LAWS:
        raise ConfigError(f"{where}.type: expected one of {list(LAW_TYPES)}, got {describe(kind)}")
    entry = LAWS[kind]
    s = dict(take(spec, where, entry.table.allowed() | {"type"}))
    s.pop("type")
    kw: dict[str, Any] = {}
    for key in ("v_min", "v_max"):  # first: the margins are bounded by the law's own span
        if key in s:
            kw[key] = entry.table.parse(key, s[key], where)
    if limits is not None:
        lo, hi = limits
        if "v_min" in kw and kw["v_min"] < lo:
            raise ConfigError(f"{where}.v_min: expected a value >= the rig's v_min = {lo:g} V, got {kw['v_min']:g}")
        if "v_max" in kw and kw["v_max"] > hi:
            raise ConfigError(f"{where}.v_max: expected a value <= the rig's v_max = {hi:g} V, got {kw['v_max']:g}")
        lo, hi = kw.get("v_min", lo), kw.get("v_max", hi)
        if hi - lo < V_SPAN_MIN:
            raise ConfigError(f"{where}.v_max: expected v_max - v_min >= {V_SPAN_MIN:g} V (the planned command span), "
                              f"got [{lo:g}, {hi:g}] V")
        half = 0.5 * (hi - lo)
    else:
        half = None
    for key, value in s.items():
        if key in kw:
            continue
        k = entry.table[key]
        if k.kind == "custom":  # the Q-filter table
            kw[key] = build_q(value, ts, f"{where}.{key}")
        elif k.hi == HALF_SPAN:
            if half is not None and isinstance(value, (int, float)) and not isinstance(value, bool) \
                    and value >= half:
                raise ConfigError(f"{where}.{key}: expected a number in [0, {half:g}) V (below half the command "
                                  f"span [{lo:g}, {hi:g}] V), got {value!r}")
            kw[key] = entry.table.parse(key, value, where, hi=None)
        else:
            kw[key] = entry.table.parse(key, value, where)
    try:
        return entry.cls(**kw)
    except NnilcError as exc:
        raise rewrap(exc, where) from None


def _sub(table, spec: Any, where: str, table_order: bool = False) -> dict:
    """The keys given in a sub-table, typed (``where`` is its dotted name), checked in the order of the
    file or of the table."""
    spec = take(spec, where, table.allowed())
    order = [k.name for k in table.keys if k.name in spec] if table_order else list(spec)
    return {k: table.parse(k, spec[k], where) for k in order}


def build_rig(spec: Any, where: str = "rig") -> Rig:
    """A rig from ``{preset, friction, architecture, v_min, v_max, name, actuator = {...}, sensor = {...},
    friction_params = {...}, delay_samples, series = {num, den}}`` (table :data:`~nnilc_opt.config.tables.RIG`).

    Raises :class:`~nnilc_opt.errors.ConfigError` when the loop is unstable under feedback alone.
    """
    spec = take({} if spec is None else spec, where, RIG.allowed())
    preset = RIG.get(spec, "preset", where)
    friction = RIG.get(spec, "friction", where)
    arch = RIG.get(spec, "architecture", where)
    try:
        rig = rig_preset(preset, friction, arch)
        kw: dict[str, Any] = {}
        if "actuator" in spec:
            vals = _sub(ACTUATOR, spec["actuator"], f"{where}.actuator")
            kw["actuator"] = Actuator(**{**rig.actuator.__dict__, **vals})
        if "sensor" in spec:
            vals = _sub(SENSOR, spec["sensor"], f"{where}.sensor", table_order=True)
            kw["sensor"] = Sensor(**{**rig.sensor.__dict__, **vals})
        if "friction_params" in spec:
            base = rig.friction
            if not isinstance(base, (LuGreFriction, StaticFriction)):
                raise ConfigError(f"{where}.friction_params: the friction model {base.kind!r} has no parameters")
            d = {k: v for k, v in base.__dict__.items() if k != "kind"}
            fp = take(spec["friction_params"], f"{where}.friction_params", set(d))
            vals = {k: as_float(v, f"{where}.friction_params.{k}") for k, v in fp.items()}
            try:
                kw["friction"] = type(base)(**{**d, **vals})
            except NnilcError as exc:
                raise rewrap(exc, f"{where}.friction_params") from None
        for k in ("v_min", "v_max", "name", "delay_samples"):
            if k in spec:
                kw[k] = RIG.parse(k, spec[k], where)
        if "series" in spec:
            w = f"{where}.series"
            ser = take(spec["series"], w, SERIES.allowed())
            if "num" not in ser or "den" not in ser:
                raise ConfigError(f"{w}: expected {{num = [...], den = [...]}}, a transfer function in z")
            kw["series"] = (SERIES.parse("num", ser["num"], w), SERIES.parse("den", ser["den"], w))
        rig = rig.with_(**kw) if kw else rig
    except NnilcError as exc:
        raise rewrap(exc, where) from None
    if rig.v_max - rig.v_min < V_SPAN_MIN:
        raise ConfigError(f"{where}.v_max: expected v_max - v_min >= {V_SPAN_MIN:g} V (the command span), got "
                          f"[{rig.v_min:g}, {rig.v_max:g}] V")
    poles = rig.closed_loop().poles()
    bad = poles[np.abs(poles) >= 1.0]
    if bad.size:
        shown = ", ".join(f"{complex(p_).real:.6g}{complex(p_).imag:+.6g}j (|{abs(p_):.6g}|)" for p_ in bad[:6])
        raise ConfigError(f"{where}: the loop is unstable under feedback alone: closed-loop pole(s) {shown} "
                          "outside the unit circle; ILC needs a stable feedback loop")
    return rig
