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
from ..friction import NoFriction
from ..plant import Actuator, Controller, LinearPlant, Rig, Sensor, preset_controller, rig_preset
from .tables import (ACTUATOR, CONTROLLER, CONTROLLER_KEYS, ERROR_UNITS, HALF_SPAN, LAW_TYPES, LAWS, ORDER_MAX,
                     PLANT_KEYS, PLANT_TABLE, Q_KEYS, Q_TABLES, Q_TYPES, RIG, SENSOR, SERIES, V_SPAN_MIN)
from .values import as_float, as_floats, as_list, as_str, bad, describe, rewrap, take

__all__ = ["build_q", "build_law", "build_rig", "build_controller", "build_plant"]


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


def _matrix(v: Any, where: str, n_max: int = ORDER_MAX) -> tuple:
    """A square matrix of finite numbers (an array of rows), order 1 to ``n_max``."""
    rows = as_list(v, where, "rows (a square matrix)", 1, n_max)
    n = len(rows)
    return tuple(as_floats(row, f"{where}[{i}]", n, n) for i, row in enumerate(rows))


def _typed(table, kinds: dict, spec: Any, where: str, default: str) -> tuple[str, dict]:
    """``(type, the other keys typed)`` of a table whose keys depend on its ``type`` (``kinds``: type -> keys)."""
    spec = take(spec, where, table.allowed())
    kind = table.get(spec, "type", where) if "type" in spec else default
    allowed = set(kinds[kind]) | {"type"}
    extra = sorted(set(spec) - allowed)
    if extra:
        raise ConfigError(f"{where}: key(s) {extra} do not apply to type {kind!r}; expected some of {sorted(allowed)}")
    return kind, {k: v for k, v in spec.items() if k != "type"}


def _need(vals: dict, keys, where: str, kind: str) -> None:
    for k in keys:
        if k not in vals:
            raise ConfigError(f"{where}.{k}: required for type {kind!r}")


def build_controller(spec: Any, preset: str, ts: float, where: str = "rig.controller") -> Controller:
    """The feedback controller of ``[rig.controller]`` at ``ts`` (table :data:`~nnilc_opt.config.tables.CONTROLLER`).

    ``type = "preset"``: :func:`~nnilc_opt.plant.preset_controller`; ``"pi"``/``"pid"``:
    :meth:`~nnilc_opt.plant.Controller.pid`; ``"tf"``: :meth:`~nnilc_opt.plant.Controller.from_tf`;
    ``"ss"``: :meth:`~nnilc_opt.plant.Controller.from_ss` -- all 1-DOF on the error ``e = r - y`` in
    ``error_unit`` (mm by default).
    """
    kind, raw = _typed(CONTROLLER, CONTROLLER_KEYS, spec, where, "preset")
    vals = {}
    for k, v in raw.items():
        vals[k] = _matrix(v, f"{where}.{k}") if k == "A" else CONTROLLER.parse(k, v, where)
    scale = ERROR_UNITS[vals.get("error_unit", "mm")]
    aw = vals.get("anti_windup", "conditional") == "conditional"
    try:
        if kind == "preset":
            return preset_controller(preset, ts)
        if kind in ("pi", "pid"):
            _need(vals, ("kp",), where, kind)
            return Controller.pid(vals["kp"], vals.get("ki", 0.0), vals.get("kd", 0.0), vals.get("tf", 0.0), ts,
                                  anti_windup=aw, error_scale=scale)
        if kind == "tf":
            _need(vals, ("num", "den"), where, kind)
            if len(vals["num"]) > len(vals["den"]):
                raise ConfigError(f"{where}.num: improper transfer function (len(num) = {len(vals['num'])} > len(den) "
                                  f"= {len(vals['den'])}); expected len(num) <= len(den): a controller must be proper")
            return Controller.from_tf(vals["num"], vals["den"], ts, anti_windup=aw, error_scale=scale)
        _need(vals, ("A", "B", "C"), where, kind)
        n = len(vals["A"])
        for k in ("B", "C"):
            if len(vals[k]) != n:
                raise ConfigError(f"{where}.{k}: expected {n} numbers (the order of A), got {len(vals[k])}")
        integ = vals.get("integrator")
        if integ is not None and integ >= n:
            raise ConfigError(f"{where}.integrator: expected a state index in [0, {n - 1}], got {integ}")
        return Controller.from_ss(vals["A"], vals["B"], vals["C"], vals.get("D", 0.0), ts, integ, error_scale=scale)
    except NnilcError as exc:
        raise ConfigError(str(rewrap(exc, where))) from None


def build_plant(spec: Any, where: str = "rig.plant", ts: float = 1e-3) -> tuple[str, dict | LinearPlant]:
    """``[rig.plant]``: ``("rigid-body", {M, C, Ks, gain given})`` or ``("tf" | "ss", LinearPlant)``
    (table :data:`~nnilc_opt.config.tables.PLANT_TABLE`; a continuous plant is discretized by ZOH at the rig's ts)."""
    kind, raw = _typed(PLANT_TABLE, PLANT_KEYS, spec, where, "rigid-body")
    if kind == "rigid-body":
        return kind, {k: as_float(v, f"{where}.C", lo=0.0, unit="N s/m") if k == "C"
                      else PLANT_TABLE.parse(k, v, where) for k, v in raw.items()}
    vals = {}
    for k, v in raw.items():
        if k == "A":
            vals[k] = _matrix(v, f"{where}.A")
        elif k == "C":
            vals[k] = as_floats(v, f"{where}.C", 1, ORDER_MAX)
        else:
            vals[k] = PLANT_TABLE.parse(k, v, where)
    domain = vals.get("domain", "s")
    try:
        if kind == "tf":
            _need(vals, ("num", "den"), where, kind)
            if len(vals["num"]) >= len(vals["den"]):
                what = "improper (a pole at infinity)" if len(vals["num"]) > len(vals["den"]) else \
                    "biproper (D != 0: the position would follow the command instantly)"
                raise ConfigError(f"{where}.num: the transfer function is {what}: len(num) = {len(vals['num'])}, "
                                  f"len(den) = {len(vals['den'])}; expected len(num) < len(den) (strictly proper)")
            return kind, LinearPlant.from_tf(vals["num"], vals["den"], domain, ts if domain == "z" else None, where)
        _need(vals, ("A", "B", "C"), where, kind)
        n = len(vals["A"])
        for k in ("B", "C"):
            if len(vals[k]) != n:
                raise ConfigError(f"{where}.{k}: expected {n} numbers (the order of A), got {len(vals[k])}")
        return kind, LinearPlant.from_ss(vals["A"], vals["B"], vals["C"], vals.get("D", 0.0), domain,
                                         ts if domain == "z" else None, where)
    except NnilcError as exc:
        raise ConfigError(str(rewrap(exc, where))) from None


def build_rig(spec: Any, where: str = "rig") -> Rig:
    """A rig from ``{preset, ts, controller = {...}, plant = {...}, friction, architecture, v_min, v_max, name,
    actuator = {...}, sensor = {...}, friction_params = {...}, delay_samples, series = {num, den, domain}}``
    (table :data:`~nnilc_opt.config.tables.RIG`).

    ``ts`` without ``[rig.controller]`` rebuilds the preset's controller at ``ts``
    (:func:`~nnilc_opt.plant.preset_controller`). A tf/ss ``[rig.plant]`` takes friction ``"none"``
    (the default then). Raises :class:`~nnilc_opt.errors.ConfigError` when the loop is unstable under
    feedback alone (naming ``[rig.controller]`` and the closed-loop poles).
    """
    spec = take({} if spec is None else spec, where, RIG.allowed())
    preset = RIG.get(spec, "preset", where)
    arch = RIG.get(spec, "architecture", where)
    try:
        ts = RIG.parse("ts", spec["ts"], where) if "ts" in spec else rig_preset(preset, None, arch).ts
    except NnilcError as exc:
        raise rewrap(exc, where) from None
    pkind, pvals = build_plant(spec["plant"], f"{where}.plant", ts) if "plant" in spec else ("rigid-body", {})
    if "plant" in spec and "actuator" in spec:
        raise ConfigError(f"{where}.actuator: [{where}.actuator] is an alias of the rigid-body keys of "
                          f"[{where}.plant]; give one of the two, not both")
    linear = pkind != "rigid-body"
    friction = RIG.get(spec, "friction", where)
    if linear:
        if friction not in (None, "none"):
            raise ConfigError(f"{where}.friction: a {pkind} [{where}.plant] takes no friction; expected \"none\", got "
                              f"{friction!r} (for friction use [{where}.plant] type = \"rigid-body\" with the extra "
                              f"dynamics in [{where}.series])")
        if "friction_params" in spec:
            raise ConfigError(f"{where}.friction_params: a {pkind} [{where}.plant] takes no friction (use type = "
                              f"\"rigid-body\" with [{where}.series] for friction)")
        friction = "none"
    try:
        rig = rig_preset(preset, friction, arch)
        kw: dict[str, Any] = {}
        if "ts" in spec:
            kw["ts"] = ts
        if "controller" in spec:
            kw["controller"] = build_controller(spec["controller"], preset, ts, f"{where}.controller")
        elif ts != rig.ts:
            kw["controller"] = preset_controller(preset, ts)
        if linear:
            kw["linear"] = pvals
            kw["friction"] = NoFriction()
        elif pvals:
            kw["actuator"] = Actuator(**{**rig.actuator.__dict__, **pvals})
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
                raise ConfigError(f"{w}: expected {{num = [...], den = [...]}}, a transfer function in z (or in s with "
                                  f"domain = \"s\")")
            num, den = SERIES.parse("num", ser["num"], w), SERIES.parse("den", ser["den"], w)
            if len(num) > len(den):
                raise ConfigError(f"{w}.num: improper transfer function (len(num) = {len(num)} > len(den) = "
                                  f"{len(den)}: a pole at infinity); expected len(num) <= len(den)")
            if SERIES.get(ser, "domain", w) == "s":
                if not any(den):
                    raise ConfigError(f"{w}.den: expected a non-zero polynomial, got {list(den)}")
                roots = np.roots(den)
                if roots.size and np.max(roots.real) >= 0.0:
                    raise ConfigError(f"{w}: expected a stable continuous filter (poles in the left half plane), "
                                      f"largest real part {np.max(roots.real):.6g} (poles {np.round(roots, 6).tolist()})")
                kw["series_continuous"], kw["series"] = (num, den), None
            else:
                kw["series"] = (num, den)
        rig = rig.with_(**kw) if kw else rig
    except NnilcError as exc:
        raise rewrap(exc, where) from None
    if rig.v_max - rig.v_min < V_SPAN_MIN:
        raise ConfigError(f"{where}.v_max: expected v_max - v_min >= {V_SPAN_MIN:g} V (the command span), got "
                          f"[{rig.v_min:g}, {rig.v_max:g}] V")
    poles = rig.closed_loop().poles()
    bad_ = poles[np.abs(poles) >= 1.0]
    if bad_.size:
        shown = ", ".join(f"{complex(p_).real:.6g}{complex(p_).imag:+.6g}j (|{abs(p_):.6g}|)" for p_ in bad_[:6])
        raise ConfigError(f"{where}: the loop is unstable under feedback alone: closed-loop pole(s) {shown} "
                          f"outside the unit circle; ILC needs a stable feedback loop: the controller "
                          f"([{where}.controller], {rig.controller.name}) does not stabilize the plant")
    return rig
