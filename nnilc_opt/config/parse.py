"""Parse a whole configuration: the task, filters, seeding, variants and ``[stability]``; the memory estimate.

:func:`parse_config` checks the top-level keys against :data:`~nnilc_opt.config.tables.TOP`, builds
the nominal rig and the true plant, the reference schedule and every variant's law, then hands the
tables other packages own to them (``[nn]`` to :mod:`nnilc_opt.nn.workflow`, ``[sweep]`` to
:mod:`nnilc_opt.sweep.spec`) and checks the memory estimate before anything is allocated.
"""

from __future__ import annotations

import math
import re
import tomllib

import numpy as np
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import ConfigError, NnilcError
from ..loop import FilterSettings, Schedule
from ..plant import Rig
from ..signals import Reference, parse_reference
from .build import build_law, build_rig
from .tables import (FILTER, GRID_MEMBERS_MAX, LAW_WORKSPACE_BYTES_PER_SAMPLE, MEMORY_BUDGET_BYTES, N_MAX, RIG,
                     SEEDING, SEGMENT, STABILITY, TASK, TOP, TRIAL_CHANNELS, TRIALS_MAX, UNCERTAINTY, VARIANT,
                     VARIANTS_MAX)
from .values import as_floats, as_list, as_str, bad, describe, rewrap, take

__all__ = ["Variant", "RunConfig", "StabilitySettings", "MemoryEstimate", "memory_estimate", "parse_config",
           "load_config"]

_GIB = 2**30
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")


# ----------------------------------------------------------------------------------------------
# the parsed configuration
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Variant:
    """One law (and its options) run on the config's task."""

    name: str
    law: Any
    filter: FilterSettings
    seeding: dict = field(default_factory=dict)
    on_reference_change: str = "keep"


def _uncertainty(u: Any, w: str) -> dict:
    """The ``[stability.uncertainty]`` keys given, typed; the grid's size checked."""
    u = take(u, w, UNCERTAINTY.allowed())
    out = {k.name: UNCERTAINTY.parse(k.name, u[k.name], w) for k in UNCERTAINTY.keys if k.name in u}
    method = UNCERTAINTY.get(u, "method", w)
    if method == "grid":
        gp, max_delay = UNCERTAINTY.get(u, "grid_points", w), UNCERTAINTY.get(u, "max_delay", w)
        axes = sum(1 for k in ("M", "C", "Ks", "gain", "poles") if UNCERTAINTY.get(u, k, w) > 0)
        members = gp ** axes * (max_delay + 1)
        if members > GRID_MEMBERS_MAX:
            raise ConfigError(f"{w}.grid_points: the grid has {gp}^{axes} × {max_delay + 1} delays = {members} "
                              f"members; expected at most {GRID_MEMBERS_MAX} (fewer grid_points, or method = "
                              f"\"montecarlo\")")
    return {k: out[k] for k in u}  # the file's order


@dataclass(frozen=True)
class StabilitySettings:
    """The ``[stability]`` table read by ``nnilc-opt check`` (table :data:`~nnilc_opt.config.tables.STABILITY`).

    Parameters
    ----------
    N : int, optional
        Horizon of the lifted check, in [2, :data:`~nnilc_opt.config.tables.N_MAX`]; ``None``: the task's
        trial length, else 6000.
    uncertainty : dict, optional
        The ``[stability.uncertainty]`` keys given, typed (the fields of
        :class:`nnilc_opt.stability.UncertaintySet`; absent keys take its defaults); ``None``: no table.
    """

    N: int | None = None
    uncertainty: dict | None = None

    def __post_init__(self):
        if self.N is not None:
            STABILITY.parse("N", self.N, "stability")
        if self.uncertainty is not None:
            object.__setattr__(self, "uncertainty", _uncertainty(self.uncertainty, "stability.uncertainty"))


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
    stability: StabilitySettings = field(default_factory=StabilitySettings)

    def with_(self, **kw) -> "RunConfig":
        """A copy with some fields replaced (e.g. a shorter ``schedule`` for a quick run)."""
        return replace(self, **kw)

    @property
    def N(self) -> int:
        if self.schedule is None:
            raise ConfigError(f"{self.path}: missing [task] table (needed to know the trial length)")
        return int(round(self.schedule.segments[0][0].duration_s / self.model.ts))


# ----------------------------------------------------------------------------------------------
# memory
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MemoryEstimate:
    """What a configuration plans to hold in memory, bytes.

    .. math::

        B = J \\cdot N \\cdot n_{ch} \\cdot 8 \\cdot n_{var} + \\max_{\\text{variants}} w_{law} N
        + B_{nn},

    with ``J`` trials, ``N`` samples, ``n_ch`` = :data:`~nnilc_opt.config.TRIAL_CHANNELS`, ``n_var``
    variants (every campaign is kept until the end of the run), ``w_law`` from
    :data:`~nnilc_opt.config.LAW_WORKSPACE_BYTES_PER_SAMPLE` (laws run one after another) and ``B_nn``
    the training set of the ``[nn]`` table.
    """

    trials_bytes: int
    workspace_bytes: int
    nn_bytes: int

    @property
    def total_bytes(self) -> int:
        return self.trials_bytes + self.workspace_bytes + self.nn_bytes


def _law_workspace(law, N: int) -> int:
    per = LAW_WORKSPACE_BYTES_PER_SAMPLE.get(getattr(law, "name", ""), max(LAW_WORKSPACE_BYTES_PER_SAMPLE.values()))
    if getattr(law, "method", None) == "lifted":
        per += 32 * N
    return per * N


def memory_estimate(cfg: RunConfig, nn_bytes: int = 0) -> MemoryEstimate:
    """The memory estimate of ``cfg`` (see :class:`MemoryEstimate`); zero without a ``[task]``."""
    if cfg.schedule is None:
        return MemoryEstimate(0, 0, nn_bytes)
    N, J = cfg.N, cfg.schedule.trials
    trials = J * N * TRIAL_CHANNELS * 8 * len(cfg.variants)
    ws = max(_law_workspace(v.law, N) for v in cfg.variants)
    return MemoryEstimate(trials, ws, nn_bytes)


def _check_budget(cfg: RunConfig, est: MemoryEstimate) -> None:
    if est.total_bytes <= MEMORY_BUDGET_BYTES:
        return
    J = cfg.schedule.trials if cfg.schedule is not None else 0
    N = cfg.N if cfg.schedule is not None else 0
    parts = [f"{J} trials × {N} samples × {TRIAL_CHANNELS} channels × 8 B × {len(cfg.variants)} variant(s) = "
             f"{est.trials_bytes / _GIB:.2f} GiB", f"law workspace {est.workspace_bytes / _GIB:.2f} GiB"]
    if est.nn_bytes:
        parts.append(f"NN training set {est.nn_bytes / _GIB:.2f} GiB")
    raise ConfigError(f"task: estimated memory {est.total_bytes / _GIB:.2f} GiB ({' + '.join(parts)}) exceeds the "
                      f"budget of {MEMORY_BUDGET_BYTES / _GIB:g} GiB; reduce task.trials, task.duration_s or the "
                      f"number of variants")


# ----------------------------------------------------------------------------------------------
# task, filter, seeding
# ----------------------------------------------------------------------------------------------
def _reference(text: Any, duration_s: float, ts: float, where: str, base_dir: str | None = None):
    text = as_str(text, where)
    try:
        ref = parse_reference(text, duration_s, ts=ts, base_dir=base_dir)
    except NnilcError as exc:
        raise rewrap(exc, where) from None
    if isinstance(ref, Reference) and ref.frequency_hz >= 0.5 / ts:
        raise ConfigError(f"{where}: expected a frequency below the Nyquist frequency {0.5 / ts:g} Hz, got {text!r}")
    return ref


def _schedule(task: Any, ts: float, where: str = "task", base_dir: str | None = None) -> Schedule:
    task = take(task, where, TASK.allowed())
    lo, hi = 2 * ts, N_MAX * ts
    dur = task.get("duration_s", TASK["duration_s"].value)
    exp = (f"a finite number in [{lo:g}, {hi:g}] s (N = duration_s / ts in [2, {N_MAX}] samples: one trial within "
           f"the {MEMORY_BUDGET_BYTES / _GIB:g} GiB memory budget)")
    if isinstance(dur, bool) or not isinstance(dur, (int, float)) or not math.isfinite(dur) \
            or not 2 <= round(dur / ts) <= N_MAX:
        raise bad(f"{where}.duration_s", exp, dur)
    dur = float(dur)
    if "schedule" in task:
        for k in ("reference", "trials"):
            if k in task:
                raise ConfigError(f"{where}.{k}: give either {where}.reference (+ {where}.trials) or "
                                  f"{where}.schedule, not both")
        sched = as_list(task["schedule"], f"{where}.schedule", "tables [[task.schedule]]", 1, TRIALS_MAX)
        segs, total = [], 0
        for i, seg in enumerate(sched):
            w = f"{where}.schedule[{i}]"
            seg = take(seg, w, SEGMENT.allowed())
            if "reference" not in seg or "trials" not in seg:
                raise ConfigError(f"{w}: expected keys 'reference' and 'trials'")
            n = SEGMENT.parse("trials", seg["trials"], w)
            total += n
            if total > TRIALS_MAX:
                raise ConfigError(f"{where}.schedule: expected at most {TRIALS_MAX} trials in all, got {total} "
                                  f"by segment {i}")
            segs.append((_reference(seg["reference"], dur, ts, f"{w}.reference", base_dir), n))
        return Schedule(tuple(segs))
    trials = TASK.get(task, "trials", where)
    if "reference" not in task:
        raise ConfigError(f"{where}.reference: required (e.g. 'sine:0.5:20'), or give {where}.schedule")
    return Schedule.single(_reference(task["reference"], dur, ts, f"{where}.reference", base_dir), trials)


def _check_stroke(schedule: Schedule, task: dict, model: Rig, plant: Rig) -> None:
    """Refuse a reference that leaves the sensor's stroke (``|r| <= stroke_mm / 2``, of the rig and of the
    plant): the firmware refuses to arm it, and every learned signal would be cut at the bound."""
    table, stroke = ("plant", plant.sensor.stroke_mm) if plant.sensor.stroke_mm < model.sensor.stroke_mm else \
        ("rig", model.sensor.stroke_mm)
    for i, (ref, _) in enumerate(schedule.segments):
        r = ref.samples(model.ts)
        k = int(np.argmax(np.abs(r)))
        if abs(r[k]) > stroke / 2:
            where = "task.reference" if "schedule" not in task else f"task.schedule[{i}].reference"
            raise ConfigError(f"{where}: {ref.label!r} reaches {r[k]:.6g} mm at sample {k}; expected within the "
                              f"sensor stroke ±{stroke / 2:g} mm ({table}.sensor.stroke_mm = {stroke:g} mm)")


def _filter(spec: Any, where: str) -> FilterSettings:
    if spec is None:
        return FilterSettings()
    spec = take(spec, where, FILTER.allowed())
    kw: dict[str, Any] = {"mode": FILTER.get(spec, "mode", where), "model": FILTER.get(spec, "model", where)}
    if "Qn" in spec:
        rows = as_list(spec["Qn"], f"{where}.Qn", "rows (a 2×2 matrix)", 2, 2)
        kw["Qn"] = tuple(as_floats(row, f"{where}.Qn[{i}]", 2, 2) for i, row in enumerate(rows))
    for k in ("R", "Qd", "disturbance", "tau_s", "gain"):
        if k in spec:
            kw[k] = FILTER.parse(k, spec[k], where)
    try:
        return FilterSettings(**kw)
    except NnilcError as exc:
        raise rewrap(exc, where) from None


def _seeding(spec: Any, where: str) -> dict:
    """A ``seeding`` table, typed (table :data:`~nnilc_opt.config.tables.SEEDING`)."""
    spec = take(spec, where, SEEDING.allowed())
    out = dict(spec)
    for k in SEEDING.keys:
        if k.name in spec:
            out[k.name] = SEEDING.parse(k.name, spec[k.name], where)
    return out


def _stability(spec: Any) -> StabilitySettings:
    """The ``[stability]`` table (used by ``nnilc-opt check``), typed."""
    spec = take(spec, "stability", STABILITY.allowed())
    return StabilitySettings(spec.get("N"), spec.get("uncertainty"))


# ----------------------------------------------------------------------------------------------
# the whole file
# ----------------------------------------------------------------------------------------------
def parse_config(raw: Any, path: str = "<config>") -> RunConfig:
    """Validate a configuration table (see ``docs/config.md``) and build its rigs, schedule and laws."""
    raw = take(raw, path, TOP.allowed())
    if not raw:
        raise ConfigError(f"{path}: the configuration is empty; expected at least a [law] (or [variants.NAME]) "
                          f"table, and a [task] table to run it")
    for k in ("name", "description"):
        if k in raw:
            TOP.parse(k, raw[k], "")
    seed = TOP.get(raw, "seed", "")
    orc_default = TOP.get(raw, "on_reference_change", "")
    model = build_rig(raw.get("rig"), "rig")
    if "plant" in raw:
        take(raw["plant"], "plant", RIG.allowed())
        plant = build_rig({**(raw.get("rig") or {}), **raw["plant"]}, "plant")
    else:
        plant = model
    if abs(plant.ts - model.ts) > 1e-12 * model.ts:
        raise ConfigError(f"plant.ts: expected the rig's ts = {model.ts:g} s (the true plant runs the same loop), got "
                          f"{plant.ts:g} s")
    limits = (max(model.v_min, plant.v_min), min(model.v_max, plant.v_max))
    base_dir = str(Path(path).parent) if path and not path.startswith("<") else None
    schedule = _schedule(raw["task"], model.ts, base_dir=base_dir) if "task" in raw else None
    if schedule is not None:
        _check_stroke(schedule, raw["task"], model, plant)
    default_filter = _filter(raw.get("filter"), "filter")
    variants = []
    if "law" in raw and "variants" in raw:
        raise ConfigError(f"{path}: give either [law] or [variants.NAME], not both")
    single = "law" in raw
    if single:
        law = build_law(raw["law"], model.ts, "law", limits)
        seeding = _seeding(raw["seeding"], "seeding") if "seeding" in raw else {}
        variants.append(Variant(law.name, law, default_filter, seeding, orc_default))
    elif "variants" in raw:
        if "seeding" in raw:
            raise ConfigError("seeding: the top-level [seeding] table applies to a single [law]; with [variants.NAME] "
                              "give [variants.NAME.seeding]")
        vt = raw["variants"]
        if not isinstance(vt, dict):
            raise ConfigError(f"variants: expected tables [variants.NAME], got {describe(vt)}")
        if not vt:
            raise ConfigError("variants: expected at least one [variants.NAME] table")
        if len(vt) > VARIANTS_MAX:
            raise ConfigError(f"variants: expected at most {VARIANTS_MAX} variants, got {len(vt)}")
        for name, v in vt.items():
            if not _NAME_RE.match(name):
                raise ConfigError(f"variants.{name}: expected a name of 1-64 letters, digits, '_', '.', '+', '-' "
                                  f"starting with a letter or digit (it names the output files), got {name!r}")
            w = f"variants.{name}"
            v = take(v, w, VARIANT.allowed())
            if "law" not in v:
                raise ConfigError(f"{w}.law: required")
            law = build_law(v["law"], model.ts, f"{w}.law", limits)
            filt = _filter(v["filter"], f"{w}.filter") if "filter" in v else default_filter
            seeding = _seeding(v["seeding"], f"{w}.seeding") if "seeding" in v else {}
            orc = VARIANT.parse("on_reference_change", v["on_reference_change"], w) \
                if "on_reference_change" in v else orc_default
            variants.append(Variant(name, law, filt, seeding, orc))
    else:
        raise ConfigError(f"{path}: missing [law] or [variants.NAME] table")
    if model.linear is not None:  # the Kalman models built on the rigid body (paper Table 2) need one
        for v in variants:
            f = v.filter
            if f.mode != "none" and f.model != "kinematic":
                w = "filter" if v.filter is default_filter else f"variants.{v.name}.filter"
                raise ConfigError(f"{w}.model: the Kalman model {f.model!r} is built on a rigid-body plant (M, C, Ks, "
                                  f"gain); [rig.plant] is {model.linear.description or 'a tf/ss plant'}: expected model "
                                  f"= \"kinematic\", or a rigid-body [rig.plant] with [rig.series]")
    stability = _stability(raw["stability"]) if "stability" in raw else StabilitySettings()
    cfg = RunConfig(path, model, plant, schedule, tuple(variants), seed, single, raw, stability)
    nn_bytes = 0
    if "nn" in raw:
        from ..nn.workflow import validate_nn

        nn_bytes = validate_nn(raw["nn"], cfg)
    _check_budget(cfg, memory_estimate(cfg, nn_bytes))
    if "sweep" in raw:  # nnilc-opt sweep (docs/sweep.md)
        from ..sweep.spec import parse_sweep

        parse_sweep(raw["sweep"], cfg)
    return cfg


def load_rig(path: str | Path, table: str = "rig") -> Rig:
    """The rig of a configuration file without its ``[law]`` or ``[task]``: ``table = "rig"`` (the model the
    laws know) or ``"plant"`` (the true plant: ``[plant]`` over ``[rig]``, or ``[rig]`` without one).

    Used by ``nnilc-opt identify --config`` and ``nnilc-opt simulate --config`` (a rig description alone,
    e.g. ``examples/lab/dc_motor_rig.toml``); the same validation as :func:`load_config`.
    """
    from ..validation import CONFIG_MAX_BYTES, read_text

    if table not in ("rig", "plant"):
        raise ConfigError(f"table: expected 'rig' or 'plant', got {table!r}")
    p = Path(path)
    text = read_text(p, ConfigError, "", "configuration file", max_bytes=CONFIG_MAX_BYTES)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    raw = take(raw, str(p), TOP.allowed())
    model = build_rig(raw.get("rig"), "rig")
    if table == "rig" or "plant" not in raw:
        return model
    take(raw["plant"], "plant", RIG.allowed())
    return build_rig({**(raw.get("rig") or {}), **raw["plant"]}, "plant")


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a TOML configuration file.

    Raises
    ------
    ConfigError
        The file is missing, a directory, unreadable, not UTF-8 text, empty, not valid TOML, or its
        content is invalid; the message names the file and, for content, the key.
    """
    from ..validation import CONFIG_MAX_BYTES, read_text

    p = Path(path)
    text = read_text(p, ConfigError, "", "configuration file", max_bytes=CONFIG_MAX_BYTES)
    if not text.strip():
        raise ConfigError(f"{p}: the file is empty; expected at least a [law] (or [variants.NAME]) table, and a "
                          f"[task] table to run it")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    return parse_config(raw, str(p))
