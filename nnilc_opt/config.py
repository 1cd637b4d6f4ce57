"""TOML run configurations (schema in ``docs/config.md``).

A configuration describes a task (rig, reference schedule, filter) and one or
several *variants* (an ILC law with its settings, optionally NN seeding) run on
the same task. The same files feed ``nnilc-opt run`` and ``nnilc-opt check``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError, NnilcError
from .filters import QFilter
from .friction import LuGreFriction, StaticFriction, friction_preset
from .laws import ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PDTypeILC, PlantInversionILC
from .loop import FilterSettings, Schedule
from .plant import Actuator, Rig, Sensor, rig_preset
from .signals import Reference

__all__ = ["RunConfig", "Variant", "load_config", "parse_config", "build_law", "build_q"]

LAW_TYPES = ("plant-inversion", "noilc", "constrained-noilc", "pd-type", "gradient")


def _take(d: dict, where: str, allowed: set[str]) -> dict:
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table, got {type(d).__name__}")
    unknown = set(d) - allowed
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; expected some of {sorted(allowed)}")
    return d


def build_q(spec: Any, ts: float, where: str = "law.q") -> QFilter | None:
    """A Q-filter from its table: ``{type = "butterworth"|"paper-eq20"|"none", order, cutoff_hz, zero_phase}``."""
    if spec is None:
        return None
    spec = _take(spec, where, {"type", "order", "cutoff_hz", "zero_phase", "b", "a"})
    kind = spec.get("type", "butterworth")
    zp = bool(spec.get("zero_phase", True))
    try:
        if kind == "none":
            return None
        if kind == "paper-eq20":
            return QFilter.paper_eq20(ts=ts, zero_phase=zp)
        if kind == "butterworth":
            return QFilter.butterworth(int(spec.get("order", 4)), float(spec.get("cutoff_hz", 70.0)), ts, zero_phase=zp)
        if kind == "coefficients":
            return QFilter(tuple(spec["b"]), tuple(spec["a"]), ts, zero_phase=zp, name="custom")
    except KeyError as exc:
        raise ConfigError(f"{where}.{exc.args[0]}: required for type {kind!r}") from None
    except NnilcError as exc:
        raise type(exc)(f"{where}: {exc}") from None
    raise ConfigError(f"{where}.type: expected 'butterworth', 'paper-eq20', 'coefficients' or 'none', got {kind!r}")


_LAW_KEYS = {
    "plant-inversion": {"beta", "q", "inversion", "zpetc_radius"},
    "noilc": {"we", "wdu", "wu", "method"},
    "constrained-noilc": {"we", "wdu", "wu", "v_min", "v_max", "slew_V_per_sample", "u_min", "u_max", "margin_V",
                          "margin_factor", "margin_min_V", "margin_max_V", "backend", "verify_tol_V"},
    "pd-type": {"kp", "kd", "q"},
    "gradient": {"beta", "gamma"},
}


def build_law(spec: dict, ts: float, where: str = "law"):
    """An ILC law from its table (``type`` plus that law's settings)."""
    if not isinstance(spec, dict) or "type" not in spec:
        raise ConfigError(f"{where}.type: required, one of {list(LAW_TYPES)}")
    kind = spec["type"]
    if kind not in _LAW_KEYS:
        raise ConfigError(f"{where}.type: expected one of {list(LAW_TYPES)}, got {kind!r}")
    s = dict(_take(spec, where, _LAW_KEYS[kind] | {"type"}))
    s.pop("type")
    if "q" in s:
        s["q"] = build_q(s["q"], ts, f"{where}.q")
    cls = {"plant-inversion": PlantInversionILC, "noilc": NormOptimalILC, "constrained-noilc": ConstrainedNormOptimalILC,
           "pd-type": PDTypeILC, "gradient": GradientILC}[kind]
    try:
        return cls(**s)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def build_rig(spec: dict | None, where: str = "rig") -> Rig:
    """A rig from ``{preset, friction, architecture, v_min, v_max, actuator = {...}, sensor = {...}, friction_params = {...}}``."""
    spec = _take(spec or {}, where, {"preset", "friction", "architecture", "v_min", "v_max", "actuator", "sensor",
                                     "friction_params", "name"})
    rig = rig_preset(spec.get("preset", "voice-coil"), spec.get("friction"), spec.get("architecture", "serial"))
    kw: dict[str, Any] = {}
    if "actuator" in spec:
        a = _take(spec["actuator"], f"{where}.actuator", {"M", "C", "Ks", "gain"})
        kw["actuator"] = Actuator(**{**rig.actuator.__dict__, **a})
    if "sensor" in spec:
        s = _take(spec["sensor"], f"{where}.sensor", {"noise_std_mm", "bits", "stroke_mm"})
        kw["sensor"] = Sensor(**{**rig.sensor.__dict__, **s})
    if "friction_params" in spec:
        fp = spec["friction_params"]
        base = rig.friction
        if isinstance(base, (LuGreFriction, StaticFriction)):
            d = {k: v for k, v in base.__dict__.items() if k != "kind"}
            _take(fp, f"{where}.friction_params", set(d))
            kw["friction"] = type(base)(**{**d, **fp})
        else:
            raise ConfigError(f"{where}.friction_params: the friction model {base.kind!r} has no parameters")
    for k in ("v_min", "v_max", "name"):
        if k in spec:
            kw[k] = spec[k]
    return rig.with_(**kw) if kw else rig


@dataclass(frozen=True, eq=False)
class Variant:
    """One law (and its options) run on the config's task."""

    name: str
    law: Any
    filter: FilterSettings
    seeding: dict = field(default_factory=dict)
    on_reference_change: str = "keep"


@dataclass(frozen=True, eq=False)
class RunConfig:
    """A parsed configuration file."""

    path: str
    model: Rig
    plant: Rig
    schedule: Schedule | None
    variants: tuple[Variant, ...]
    seed: int
    single: bool
    raw: dict

    def with_(self, **kw) -> "RunConfig":
        """A copy with some fields replaced (e.g. a shorter ``schedule`` for a quick run)."""
        from dataclasses import replace

        return replace(self, **kw)

    @property
    def N(self) -> int:
        if self.schedule is None:
            raise ConfigError(f"{self.path}: missing [task] table (needed to know the trial length)")
        return int(round(self.schedule.segments[0][0].duration_s / self.model.ts))


def _schedule(task: dict, where="task") -> Schedule:
    task = _take(task, where, {"reference", "trials", "schedule", "duration_s"})
    dur = float(task.get("duration_s", 6.0))
    if "schedule" in task:
        segs = []
        for i, seg in enumerate(task["schedule"]):
            seg = _take(seg, f"{where}.schedule[{i}]", {"reference", "trials"})
            if "reference" not in seg or "trials" not in seg:
                raise ConfigError(f"{where}.schedule[{i}]: expected keys 'reference' and 'trials'")
            segs.append((Reference.parse(seg["reference"], dur), int(seg["trials"])))
        return Schedule(tuple(segs))
    if "reference" not in task:
        raise ConfigError(f"{where}.reference: required (e.g. 'sine:0.5:20'), or give {where}.schedule")
    return Schedule.single(Reference.parse(task["reference"], dur), int(task.get("trials", 20)))


def _filter(spec: dict | None, where: str) -> FilterSettings:
    if spec is None:
        return FilterSettings()
    spec = _take(spec, where, {"mode", "Qn", "R", "model"})
    kw = {"mode": spec.get("mode", "none"), "model": spec.get("model", "actuator")}
    if "Qn" in spec:
        kw["Qn"] = tuple(tuple(float(x) for x in row) for row in spec["Qn"])
    if "R" in spec:
        kw["R"] = float(spec["R"])
    return FilterSettings(**kw)


def parse_config(raw: dict, path: str = "<config>") -> RunConfig:
    """Validate a configuration table (see ``docs/config.md``)."""
    raw = _take(raw, path, {"rig", "plant", "task", "law", "filter", "variants", "seed", "seeding", "nn",
                            "on_reference_change", "name", "description", "stability"})
    model = build_rig(raw.get("rig"), "rig")
    plant = build_rig({**(raw.get("rig") or {}), **raw["plant"]}, "plant") if "plant" in raw else model
    schedule = _schedule(raw["task"]) if "task" in raw else None
    default_filter = _filter(raw.get("filter"), "filter")
    variants = []
    if "law" in raw and "variants" in raw:
        raise ConfigError(f"{path}: give either [law] or [variants.NAME], not both")
    single = "law" in raw
    if single:
        law = build_law(raw["law"], model.ts, "law")
        variants.append(Variant(law.name, law, default_filter, dict(raw.get("seeding", {})),
                                raw.get("on_reference_change", "keep")))
    elif "variants" in raw:
        for name, v in raw["variants"].items():
            v = _take(v, f"variants.{name}", {"law", "filter", "seeding", "on_reference_change"})
            if "law" not in v:
                raise ConfigError(f"variants.{name}.law: required")
            law = build_law(v["law"], model.ts, f"variants.{name}.law")
            filt = _filter(v["filter"], f"variants.{name}.filter") if "filter" in v else default_filter
            variants.append(Variant(name, law, filt, dict(v.get("seeding", {})),
                                    v.get("on_reference_change", raw.get("on_reference_change", "keep"))))
    else:
        raise ConfigError(f"{path}: missing [law] or [variants.NAME] table")
    for v in variants:
        if v.on_reference_change not in ("keep", "zero"):
            raise ConfigError(f"variants.{v.name}.on_reference_change: expected 'keep' or 'zero', got {v.on_reference_change!r}")
    seed = raw.get("seed", 0)
    if not isinstance(seed, int):
        raise ConfigError(f"seed: expected an integer, got {seed!r}")
    return RunConfig(path, model, plant, schedule, tuple(variants), seed, single, raw)


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a TOML configuration file."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such configuration file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    return parse_config(raw, str(p))
