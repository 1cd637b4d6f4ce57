"""TOML run configurations (schema in ``docs/config.md``).

A configuration describes a task (rig, reference schedule, filter) and one or
several *variants* (an ILC law with its settings, optionally NN seeding) run on
the same task. The same files feed ``nnilc-opt run`` and ``nnilc-opt check``.

Validation is strict and happens here, before anything is built or allocated:

* types: an integer key takes a TOML integer only (``trials = 20.0`` and
  ``trials = true`` are refused: TOML tells integers and floats apart, so an
  integral float is a typo, not a wish); a number key takes an integer or a
  finite float but never a boolean; a string key takes a string; a boolean key
  takes ``true``/``false`` only;
* ranges: every key's admissible range is named in the message, e.g.
  ``task.trials: expected an integer in [1, 10000], got 2.7 (a float)``;
* size: the trial length is bounded by :data:`N_MAX` samples (derived from
  :data:`MEMORY_BUDGET_BYTES`), the number of trials by :data:`TRIALS_MAX`, and the
  whole run by the memory estimate of :func:`memory_estimate`, checked against
  :data:`MEMORY_BUDGET_BYTES` before any array is allocated.

Every problem raises :class:`~nnilc_opt.errors.ConfigError` (or the settings
type's own :class:`~nnilc_opt.errors.NnilcError`) with the dotted key in the
message; a ``TypeError`` never escapes from the construction of a law.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from typing import Any

from .errors import ConfigError, NnilcError
from .filters import QFilter
from .friction import FRICTION_PRESETS, LuGreFriction, StaticFriction
from .laws import ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PDTypeILC, PlantInversionILC
from .loop import FilterSettings, Schedule
from .plant import RIG_PRESETS, Actuator, Rig, Sensor, rig_preset
from .signals import Reference, parse_reference

__all__ = ["RunConfig", "Variant", "load_config", "parse_config", "build_law", "build_q", "build_rig",
           "memory_estimate", "MemoryEstimate", "MEMORY_BUDGET_BYTES", "N_MAX", "TRIALS_MAX", "FILTER_ORDER_MAX",
           "SEED_MAX", "TRIAL_CHANNELS", "LAW_WORKSPACE_BYTES_PER_SAMPLE"]

LAW_TYPES = ("plant-inversion", "noilc", "constrained-noilc", "pd-type", "gradient")

#: Memory a configuration may plan to use (trial records + law workspace + NN training set), bytes.
MEMORY_BUDGET_BYTES = 2 * 2**30
#: float64 arrays of length N kept per trial: r, y, y_true, u, v, v_applied (the Trial), y_filtered,
#: u_next (the record). Measured with tracemalloc on ``run_config`` (N = 6000, 20 vs 40 trials):
#: 49.8 B per sample and trial, i.e. 6.2 arrays; 8 is the conservative count.
TRIAL_CHANNELS = 8
#: Peak workspace of each law per sample of the horizon, bytes (tracemalloc peak of ``prepare`` plus a
#: campaign at N = 6000, rounded up: plant-inversion 253, noilc 261, pd-type 253, gradient 395,
#: constrained-noilc 3270). ``noilc`` with ``method = "lifted"`` holds N×N matrices: 32 N bytes per
#: sample (measured 24 N at N = 2000).
LAW_WORKSPACE_BYTES_PER_SAMPLE = {"plant-inversion": 512, "noilc": 512, "pd-type": 512, "gradient": 1024,
                                  "constrained-noilc": 4096}
#: Longest trial, samples: one trial of the most demanding law within the memory budget,
#: ``MEMORY_BUDGET_BYTES // (8 * TRIAL_CHANNELS + 4096)`` = 516 222 (516 s at 1 kHz).
N_MAX = MEMORY_BUDGET_BYTES // (8 * TRIAL_CHANNELS + max(LAW_WORKSPACE_BYTES_PER_SAMPLE.values()))
#: Most trials in one campaign (all segments of a schedule together).
TRIALS_MAX = 10_000
#: Highest Butterworth order (and highest degree of a coefficient Q-filter).
FILTER_ORDER_MAX = 12
#: Seeds are integers in [0, SEED_MAX).
SEED_MAX = 2**32
#: Most variants in one configuration.
VARIANTS_MAX = 64

_GIB = 2**30
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")


# ----------------------------------------------------------------------------------------------
# typed getters: one message format, the dotted key, the expected type and range, the value got
# ----------------------------------------------------------------------------------------------
_MISSING = object()


def _describe(v: Any) -> str:
    """A TOML-flavoured description of a value for an error message."""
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


def _fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _range_text(lo, hi, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_fmt(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_fmt(hi)}"
    return ""


def _bad(where: str, expected: str, v: Any, why: str = "") -> ConfigError:
    return ConfigError(f"{where}: expected {expected}, got {_describe(v)}{why}")


def _as_int(v: Any, where: str, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (never a bool, never a float) in ``[lo, hi]``."""
    rng = _range_text(lo, hi, False, False)
    exp = f"an integer {rng}".strip()
    if isinstance(v, bool) or not isinstance(v, int):
        why = " (write it without a decimal point)" if isinstance(v, float) and v.is_integer() else ""
        raise _bad(where, exp, v, why)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise _bad(where, exp, v)
    return v


def _as_float(v: Any, where: str, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
              hi_open: bool = False, unit: str = "") -> float:
    """A finite number (integer or float, never a bool) in the given range; returned as float."""
    rng = _range_text(lo, hi, lo_open, hi_open)
    exp = f"a finite number {rng}{(' ' + unit) if unit and rng else ''}".strip()
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _bad(where, exp, v)
    x = float(v)
    if not math.isfinite(x):
        raise _bad(where, exp, v)
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise _bad(where, exp, v)
    if hi is not None and (x >= hi if hi_open else x > hi):
        raise _bad(where, exp, v)
    return x


def _as_str(v: Any, where: str, choices: tuple[str, ...] | None = None) -> str:
    exp = "a string" if choices is None else "one of " + ", ".join(f'"{c}"' for c in choices)
    if not isinstance(v, str) or (choices is not None and v not in choices):
        raise _bad(where, exp, v)
    return v


def _as_bool(v: Any, where: str) -> bool:
    if not isinstance(v, bool):
        raise _bad(where, "true or false", v)
    return v


def _as_list(v: Any, where: str, what: str, min_len: int = 0, max_len: int | None = None) -> list:
    n = f"{min_len} to {max_len}" if max_len is not None else f"at least {min_len}"
    exp = f"an array of {n} {what}"
    if not isinstance(v, list) or len(v) < min_len or (max_len is not None and len(v) > max_len):
        raise _bad(where, exp, v)
    return v


def _as_floats(v: Any, where: str, min_len: int = 1, max_len: int | None = None, **rng) -> tuple[float, ...]:
    seq = _as_list(v, where, "numbers", min_len, max_len)
    return tuple(_as_float(x, f"{where}[{i}]", **rng) for i, x in enumerate(seq))


def _take(d: Any, where: str, allowed: set[str]) -> dict:
    """``d`` as a table whose keys are all in ``allowed``."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table, got {_describe(d)}")
    unknown = set(d) - allowed
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; expected some of {sorted(allowed)}")
    return d


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _rewrap(exc: NnilcError, where: str) -> NnilcError:
    """The same error type with ``where`` in front of the message (one line)."""
    msg = str(exc)
    if msg.startswith(where):
        return type(exc)(msg)
    last = where.rsplit(".", 1)[-1].split("[", 1)[0]
    if msg.startswith(f"{last}: "):  # e.g. "reference: ..." raised for "task.reference"
        msg = msg[len(last) + 2:]
    return type(exc)(f"{where}: {msg}")


# ----------------------------------------------------------------------------------------------
# Q-filters and laws
# ----------------------------------------------------------------------------------------------
_Q_TYPES = ("butterworth", "paper-eq20", "coefficients", "none")


def build_q(spec: Any, ts: float, where: str = "law.q") -> QFilter | None:
    """A Q-filter from its table.

    ``{type = "butterworth", order = 1..12, cutoff_hz in (0, 1/(2 ts)), zero_phase = bool}``,
    ``{type = "paper-eq20", zero_phase}`` (paper Eq. 20), ``{type = "coefficients", b = [...], a = [...],
    zero_phase}`` (descending powers of z, ``len(b) <= len(a) <= 13``) or ``{type = "none"}``.
    """
    if spec is None:
        return None
    spec = _take(spec, where, {"type", "order", "cutoff_hz", "zero_phase", "b", "a"})
    kind = _as_str(spec.get("type", "butterworth"), f"{where}.type", _Q_TYPES)
    allowed = {"butterworth": {"type", "order", "cutoff_hz", "zero_phase"}, "paper-eq20": {"type", "zero_phase"},
               "coefficients": {"type", "b", "a", "zero_phase"}, "none": {"type"}}[kind]
    extra = set(spec) - allowed
    if extra:
        raise ConfigError(f"{where}: key(s) {sorted(extra)} do not apply to type {kind!r}; expected some of {sorted(allowed)}")
    if kind == "none":
        return None
    zp = _as_bool(spec.get("zero_phase", True), f"{where}.zero_phase")
    try:
        if kind == "paper-eq20":
            return QFilter.paper_eq20(ts=ts, zero_phase=zp)
        if kind == "butterworth":
            order = _as_int(spec.get("order", 4), f"{where}.order", 1, FILTER_ORDER_MAX)
            fc = _as_float(spec.get("cutoff_hz", 70.0), f"{where}.cutoff_hz", 0.0, 0.5 / ts, lo_open=True,
                           hi_open=True, unit="Hz (the Nyquist frequency is the upper limit)")
            return QFilter.butterworth(order, fc, ts, zero_phase=zp)
        for k in ("b", "a"):
            if k not in spec:
                raise ConfigError(f"{where}.{k}: required for type 'coefficients'")
        a = _as_floats(spec["a"], f"{where}.a", 1, FILTER_ORDER_MAX + 1)
        b = _as_floats(spec["b"], f"{where}.b", 1, len(a))
        return QFilter(b, a, ts, zero_phase=zp, name="custom")
    except NnilcError as exc:
        raise _rewrap(exc, where) from None


# Per law: key -> (kind, options). Kinds: "float" (finite number in a range), "str" (choices), "q" (a Q table).
_LAW_SCHEMA: dict[str, dict[str, tuple]] = {
    "plant-inversion": {"beta": ("float", dict(lo=0.0, hi=2.0, lo_open=True)), "q": ("q", {}),
                        "inversion": ("str", ("stable", "zpetc")),
                        "zpetc_radius": ("float", dict(lo=0.0, hi=1.0, lo_open=True))},
    "noilc": {"we": ("float", dict(lo=0.0, lo_open=True)), "wdu": ("float", dict(lo=0.0)),
              "wu": ("float", dict(lo=0.0)), "method": ("str", ("riccati", "lifted"))},
    "constrained-noilc": {"we": ("float", dict(lo=0.0, lo_open=True)), "wdu": ("float", dict(lo=0.0)),
                          "wu": ("float", dict(lo=0.0)), "v_min": ("float", {}), "v_max": ("float", {}),
                          "slew_V_per_sample": ("float", dict(lo=0.0, lo_open=True)),
                          "u_min": ("float", {}), "u_max": ("float", {}), "margin_V": ("float", dict(lo=0.0)),
                          "margin_factor": ("float", dict(lo=0.0, lo_open=True)),
                          "margin_min_V": ("float", dict(lo=0.0)), "margin_max_V": ("float", dict(lo=0.0)),
                          "backend": ("backend", {}), "verify_tol_V": ("float", dict(lo=0.0)),
                          "ratio_prior": ("float", dict(lo=0.0, lo_open=True)),
                          "margin_memory": ("int", dict(lo=1, hi=100)),
                          "limit_tol_V": ("float", dict(lo=0.0)),
                          "max_marked_trials": ("int", dict(lo=1, hi=1000))},
    "pd-type": {"kp": ("float", dict(lo=0.0)), "kd": ("float", dict(lo=0.0)), "q": ("q", {})},
    "gradient": {"beta": ("float", dict(lo=0.0, lo_open=True)),
                 "gamma": ("float", dict(lo=0.0, hi=2.0, lo_open=True, hi_open=True))},
}
_LAW_KEYS = {k: set(v) for k, v in _LAW_SCHEMA.items()}
_LAW_CLASSES = {"plant-inversion": PlantInversionILC, "noilc": NormOptimalILC,
                "constrained-noilc": ConstrainedNormOptimalILC, "pd-type": PDTypeILC, "gradient": GradientILC}


def _backends() -> tuple[str, ...]:
    from .qp import BACKENDS

    return ("default", *BACKENDS)


def build_law(spec: Any, ts: float, where: str = "law", limits: tuple[float, float] | None = None):
    """An ILC law from its table (``type`` plus that law's settings, typed and range-checked first).

    ``limits``: the actuator limits ``(v_min, v_max)`` of the rig; a constrained law's own
    ``v_min``/``v_max`` must lie inside them (a plan beyond them would rely on the amplifier's saturation).
    """
    if not isinstance(spec, dict):
        raise ConfigError(f"{where}: expected a table with a 'type' key, got {_describe(spec)}")
    if "type" not in spec:
        raise ConfigError(f"{where}.type: required, one of {list(LAW_TYPES)}")
    kind = spec["type"]
    if not isinstance(kind, str) or kind not in _LAW_SCHEMA:
        raise ConfigError(f"{where}.type: expected one of {list(LAW_TYPES)}, got {_describe(kind)}")
    s = dict(_take(spec, where, _LAW_KEYS[kind] | {"type"}))
    s.pop("type")
    kw: dict[str, Any] = {}
    for key, value in s.items():
        what, opt = _LAW_SCHEMA[kind][key]
        w = f"{where}.{key}"
        if what == "float":
            kw[key] = _as_float(value, w, **opt)
        elif what == "int":
            kw[key] = _as_int(value, w, **opt)
        elif what == "str":
            kw[key] = _as_str(value, w, opt)
        elif what == "backend":
            kw[key] = _as_str(value, w, _backends())
        else:
            kw[key] = build_q(value, ts, w)
    if limits is not None:
        lo, hi = limits
        if "v_min" in kw and kw["v_min"] < lo:
            raise ConfigError(f"{where}.v_min: expected a value >= the rig's v_min = {lo:g} V, got {kw['v_min']:g}")
        if "v_max" in kw and kw["v_max"] > hi:
            raise ConfigError(f"{where}.v_max: expected a value <= the rig's v_max = {hi:g} V, got {kw['v_max']:g}")
    try:
        return _LAW_CLASSES[kind](**kw)
    except NnilcError as exc:
        raise _rewrap(exc, where) from None


# ----------------------------------------------------------------------------------------------
# rig
# ----------------------------------------------------------------------------------------------
_ACTUATOR = {"M": dict(lo=0.0, lo_open=True), "C": dict(lo=0.0), "Ks": dict(lo=0.0), "gain": dict(lo=0.0, lo_open=True)}
_RIG_KEYS = {"preset", "friction", "architecture", "v_min", "v_max", "actuator", "sensor", "friction_params", "name",
             "delay_samples", "series"}


def build_rig(spec: Any, where: str = "rig") -> Rig:
    """A rig from ``{preset, friction, architecture, v_min, v_max, name, actuator = {...}, sensor = {...},
    friction_params = {...}}`` (see ``docs/config.md`` for types and ranges)."""
    spec = _take({} if spec is None else spec, where, _RIG_KEYS)
    preset = _as_str(spec.get("preset", "voice-coil"), f"{where}.preset", tuple(sorted(RIG_PRESETS)))
    friction = spec.get("friction")
    if friction is not None:
        friction = _as_str(friction, f"{where}.friction", tuple(sorted(FRICTION_PRESETS)))
    arch = _as_str(spec.get("architecture", "serial"), f"{where}.architecture", ("serial", "parallel"))
    try:
        rig = rig_preset(preset, friction, arch)
        kw: dict[str, Any] = {}
        if "actuator" in spec:
            a = _take(spec["actuator"], f"{where}.actuator", set(_ACTUATOR))
            vals = {k: _as_float(v, f"{where}.actuator.{k}", **_ACTUATOR[k]) for k, v in a.items()}
            kw["actuator"] = Actuator(**{**rig.actuator.__dict__, **vals})
        if "sensor" in spec:
            s = _take(spec["sensor"], f"{where}.sensor", {"noise_std_mm", "bits", "stroke_mm"})
            vals = {}
            if "noise_std_mm" in s:
                vals["noise_std_mm"] = _as_float(s["noise_std_mm"], f"{where}.sensor.noise_std_mm", lo=0.0)
            if "bits" in s:
                vals["bits"] = _as_int(s["bits"], f"{where}.sensor.bits", 0, 32)
            if "stroke_mm" in s:
                vals["stroke_mm"] = _as_float(s["stroke_mm"], f"{where}.sensor.stroke_mm", lo=0.0, lo_open=True)
            kw["sensor"] = Sensor(**{**rig.sensor.__dict__, **vals})
        if "friction_params" in spec:
            base = rig.friction
            if not isinstance(base, (LuGreFriction, StaticFriction)):
                raise ConfigError(f"{where}.friction_params: the friction model {base.kind!r} has no parameters")
            d = {k: v for k, v in base.__dict__.items() if k != "kind"}
            fp = _take(spec["friction_params"], f"{where}.friction_params", set(d))
            vals = {k: _as_float(v, f"{where}.friction_params.{k}") for k, v in fp.items()}
            try:
                kw["friction"] = type(base)(**{**d, **vals})
            except NnilcError as exc:
                raise _rewrap(exc, f"{where}.friction_params") from None
        for k in ("v_min", "v_max"):
            if k in spec:
                kw[k] = _as_float(spec[k], f"{where}.{k}", unit="V")
        if "name" in spec:
            kw["name"] = _as_str(spec["name"], f"{where}.name")
        if "delay_samples" in spec:
            kw["delay_samples"] = _as_int(spec["delay_samples"], f"{where}.delay_samples", 0, 1000)
        if "series" in spec:
            ser = _take(spec["series"], f"{where}.series", {"num", "den"})
            if "num" not in ser or "den" not in ser:
                raise ConfigError(f"{where}.series: expected {{num = [...], den = [...]}}, a transfer function in z")
            kw["series"] = (_as_floats(ser["num"], f"{where}.series.num", 1, 64),
                            _as_floats(ser["den"], f"{where}.series.den", 1, 64))
        rig = rig.with_(**kw) if kw else rig
    except NnilcError as exc:
        raise _rewrap(exc, where) from None
    poles = rig.closed_loop().poles()
    bad = poles[np.abs(poles) >= 1.0]
    if bad.size:
        shown = ", ".join(f"{complex(p_).real:.6g}{complex(p_).imag:+.6g}j (|{abs(p_):.6g}|)" for p_ in bad[:6])
        raise ConfigError(f"{where}: the loop is unstable under feedback alone: closed-loop pole(s) {shown} "
                          "outside the unit circle; ILC needs a stable feedback loop")
    return rig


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


@dataclass(frozen=True)
class MemoryEstimate:
    """What a configuration plans to hold in memory, bytes.

    .. math::

        B = J \\cdot N \\cdot n_{ch} \\cdot 8 \\cdot n_{var} + \\max_{\\text{variants}} w_{law} N
        + B_{nn},

    with ``J`` trials, ``N`` samples, ``n_ch`` = :data:`TRIAL_CHANNELS`, ``n_var`` variants (every
    campaign is kept until the end of the run), ``w_law`` from :data:`LAW_WORKSPACE_BYTES_PER_SAMPLE`
    (laws run one after another) and ``B_nn`` the training set of the ``[nn]`` table.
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


def _reference(text: Any, duration_s: float, ts: float, where: str, base_dir: str | None = None):
    text = _as_str(text, where)
    try:
        ref = parse_reference(text, duration_s, ts=ts, base_dir=base_dir)
    except NnilcError as exc:
        raise _rewrap(exc, where) from None
    if isinstance(ref, Reference) and ref.frequency_hz >= 0.5 / ts:
        raise ConfigError(f"{where}: expected a frequency below the Nyquist frequency {0.5 / ts:g} Hz, got {text!r}")
    return ref


def _schedule(task: Any, ts: float, where: str = "task", base_dir: str | None = None) -> Schedule:
    task = _take(task, where, {"reference", "trials", "schedule", "duration_s"})
    lo, hi = 2 * ts, N_MAX * ts
    dur = task.get("duration_s", 6.0)
    exp = (f"a finite number in [{lo:g}, {hi:g}] s (N = duration_s / ts in [2, {N_MAX}] samples: one trial within "
           f"the {MEMORY_BUDGET_BYTES / _GIB:g} GiB memory budget)")
    if isinstance(dur, bool) or not isinstance(dur, (int, float)) or not math.isfinite(dur) \
            or not 2 <= round(dur / ts) <= N_MAX:
        raise _bad(f"{where}.duration_s", exp, dur)
    dur = float(dur)
    if "schedule" in task:
        for k in ("reference", "trials"):
            if k in task:
                raise ConfigError(f"{where}.{k}: give either {where}.reference (+ {where}.trials) or "
                                  f"{where}.schedule, not both")
        sched = _as_list(task["schedule"], f"{where}.schedule", "tables [[task.schedule]]", 1, TRIALS_MAX)
        segs, total = [], 0
        for i, seg in enumerate(sched):
            w = f"{where}.schedule[{i}]"
            seg = _take(seg, w, {"reference", "trials"})
            if "reference" not in seg or "trials" not in seg:
                raise ConfigError(f"{w}: expected keys 'reference' and 'trials'")
            n = _as_int(seg["trials"], f"{w}.trials", 1, TRIALS_MAX)
            total += n
            if total > TRIALS_MAX:
                raise ConfigError(f"{where}.schedule: expected at most {TRIALS_MAX} trials in all, got {total} "
                                  f"by segment {i}")
            segs.append((_reference(seg["reference"], dur, ts, f"{w}.reference", base_dir), n))
        return Schedule(tuple(segs))
    trials = _as_int(task.get("trials", 20), f"{where}.trials", 1, TRIALS_MAX)
    if "reference" not in task:
        raise ConfigError(f"{where}.reference: required (e.g. 'sine:0.5:20'), or give {where}.schedule")
    return Schedule.single(_reference(task["reference"], dur, ts, f"{where}.reference", base_dir), trials)


#: Keys of a ``[filter]`` table (documented in ``docs/config.md``).
_FILTER_KEYS = {"mode", "Qn", "R", "model", "Qd", "disturbance", "tau_s", "gain"}


def _filter(spec: Any, where: str) -> FilterSettings:
    from .loop import FILTER_MODELS

    if spec is None:
        return FilterSettings()
    spec = _take(spec, where, _FILTER_KEYS)
    kw: dict[str, Any] = {"mode": _as_str(spec.get("mode", "none"), f"{where}.mode", ("none", "kalman", "rts")),
                          "model": _as_str(spec.get("model", "actuator"), f"{where}.model", FILTER_MODELS)}
    if "Qn" in spec:
        rows = _as_list(spec["Qn"], f"{where}.Qn", "rows (a 2×2 matrix)", 2, 2)
        kw["Qn"] = tuple(_as_floats(row, f"{where}.Qn[{i}]", 2, 2) for i, row in enumerate(rows))
    if "R" in spec:
        kw["R"] = _as_float(spec["R"], f"{where}.R", lo=0.0, lo_open=True, unit="mm²")
    if "Qd" in spec:
        kw["Qd"] = _as_float(spec["Qd"], f"{where}.Qd", lo=0.0, unit="N² per sample")
    if "disturbance" in spec:
        kw["disturbance"] = _as_str(spec["disturbance"], f"{where}.disturbance", ("random-walk", "gauss-markov"))
    if "tau_s" in spec:
        kw["tau_s"] = _as_float(spec["tau_s"], f"{where}.tau_s", lo=0.0, lo_open=True, unit="s")
    if "gain" in spec:
        kw["gain"] = _as_str(spec["gain"], f"{where}.gain", ("time-varying", "steady-state"))
    try:
        return FilterSettings(**kw)
    except NnilcError as exc:
        raise _rewrap(exc, where) from None


_SEEDING_MODES = ("linear+nn", "linear", "nn", "zero")


def _seeding(spec: Any, where: str) -> dict:
    """A ``seeding`` table, typed (see ``docs/config.md``)."""
    spec = _take(spec, where, {"mode", "online", "online_epochs", "online_time_budget_s", "domain_policy",
                               "min_coverage", "blend_window_s"})
    out = dict(spec)
    if "mode" in spec:
        _as_str(spec["mode"], f"{where}.mode", _SEEDING_MODES)
    if "online" in spec:
        _as_bool(spec["online"], f"{where}.online")
    if "online_epochs" in spec:
        _as_int(spec["online_epochs"], f"{where}.online_epochs", 0, 100_000)
    if "online_time_budget_s" in spec:
        out["online_time_budget_s"] = _as_float(spec["online_time_budget_s"], f"{where}.online_time_budget_s",
                                                0.0, 3600.0, lo_open=True, unit="s")
    if "domain_policy" in spec:  # see nnilc_opt.augment.NNSeeder
        _as_str(spec["domain_policy"], f"{where}.domain_policy", ("blend", "fallback", "ignore"))
    for k, hi in (("min_coverage", 1.0), ("blend_window_s", 10.0)):
        if k in spec:
            out[k] = _as_float(spec[k], f"{where}.{k}", 0.0, hi, unit="s" if k.endswith("_s") else "")
    return out


def _stability(spec: Any, where: str = "stability") -> None:
    """Types and ranges of the ``[stability]`` table (used by ``nnilc-opt check``)."""
    spec = _take(spec, where, {"uncertainty", "N"})
    if "N" in spec:
        _as_int(spec["N"], f"{where}.N", 2, N_MAX)
    if "uncertainty" not in spec:
        return
    w = f"{where}.uncertainty"
    u = _take(spec["uncertainty"], w, {"M", "C", "Ks", "gain", "max_delay", "delay_location", "method",
                                       "grid_points", "n", "seed", "include_nominal"})
    for k in ("M", "C", "Ks", "gain"):
        if k in u:
            _as_float(u[k], f"{w}.{k}", 0.0, 1.0, hi_open=True)
    max_delay = _as_int(u.get("max_delay", 0), f"{w}.max_delay", 0, 100)
    if "delay_location" in u:
        _as_str(u["delay_location"], f"{w}.delay_location", ("output", "input"))
    method = _as_str(u.get("method", "grid"), f"{w}.method", ("grid", "montecarlo"))
    gp = _as_int(u.get("grid_points", 3), f"{w}.grid_points", 2, 11)
    _as_int(u.get("n", 64), f"{w}.n", 1, 10_000)
    if "seed" in u:
        _as_int(u["seed"], f"{w}.seed", 0, SEED_MAX - 1)
    if "include_nominal" in u:
        _as_bool(u["include_nominal"], f"{w}.include_nominal")
    if method == "grid":
        axes = sum(1 for k in ("M", "C", "Ks", "gain") if float(u.get(k, 0.2)) > 0)
        members = gp ** axes * (max_delay + 1)
        if members > 10_000:
            raise ConfigError(f"{w}.grid_points: the grid has {gp}^{axes} × {max_delay + 1} delays = {members} "
                              f"members; expected at most 10000 (fewer grid_points, or method = \"montecarlo\")")


_TOP_KEYS = {"rig", "plant", "task", "law", "filter", "variants", "seed", "seeding", "nn", "on_reference_change",
             "name", "description", "stability", "sweep"}


def parse_config(raw: Any, path: str = "<config>") -> RunConfig:
    """Validate a configuration table (see ``docs/config.md``) and build its rigs, schedule and laws."""
    raw = _take(raw, path, _TOP_KEYS)
    if not raw:
        raise ConfigError(f"{path}: the configuration is empty; expected at least a [law] (or [variants.NAME]) "
                          f"table, and a [task] table to run it")
    for k in ("name", "description"):
        if k in raw:
            _as_str(raw[k], k)
    seed = _as_int(raw.get("seed", 0), "seed", 0, SEED_MAX - 1)
    orc_default = _as_str(raw.get("on_reference_change", "keep"), "on_reference_change", ("keep", "zero"))
    model = build_rig(raw.get("rig"), "rig")
    if "plant" in raw:
        _take(raw["plant"], "plant", _RIG_KEYS)
        plant = build_rig({**(raw.get("rig") or {}), **raw["plant"]}, "plant")
    else:
        plant = model
    limits = (max(model.v_min, plant.v_min), min(model.v_max, plant.v_max))
    base_dir = str(Path(path).parent) if path and not path.startswith("<") else None
    schedule = _schedule(raw["task"], model.ts, base_dir=base_dir) if "task" in raw else None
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
            raise ConfigError(f"variants: expected tables [variants.NAME], got {_describe(vt)}")
        if not vt:
            raise ConfigError("variants: expected at least one [variants.NAME] table")
        if len(vt) > VARIANTS_MAX:
            raise ConfigError(f"variants: expected at most {VARIANTS_MAX} variants, got {len(vt)}")
        for name, v in vt.items():
            if not _NAME_RE.match(name):
                raise ConfigError(f"variants.{name}: expected a name of 1-64 letters, digits, '_', '.', '+', '-' "
                                  f"starting with a letter or digit (it names the output files), got {name!r}")
            w = f"variants.{name}"
            v = _take(v, w, {"law", "filter", "seeding", "on_reference_change"})
            if "law" not in v:
                raise ConfigError(f"{w}.law: required")
            law = build_law(v["law"], model.ts, f"{w}.law", limits)
            filt = _filter(v["filter"], f"{w}.filter") if "filter" in v else default_filter
            seeding = _seeding(v["seeding"], f"{w}.seeding") if "seeding" in v else {}
            orc = _as_str(v["on_reference_change"], f"{w}.on_reference_change", ("keep", "zero")) \
                if "on_reference_change" in v else orc_default
            variants.append(Variant(name, law, filt, seeding, orc))
    else:
        raise ConfigError(f"{path}: missing [law] or [variants.NAME] table")
    if "stability" in raw:
        _stability(raw["stability"])
    cfg = RunConfig(path, model, plant, schedule, tuple(variants), seed, single, raw)
    nn_bytes = 0
    if "nn" in raw:
        from .nn_workflow import validate_nn

        nn_bytes = validate_nn(raw["nn"], cfg)
    _check_budget(cfg, memory_estimate(cfg, nn_bytes))
    if "sweep" in raw:  # nnilc-opt sweep (docs/sweep.md)
        from .sweep.spec import parse_sweep

        parse_sweep(raw["sweep"], cfg)
    return cfg


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a TOML configuration file.

    Raises
    ------
    ConfigError
        The file is missing, a directory, unreadable, not UTF-8 text, empty, not valid TOML, or its
        content is invalid; the message names the file and, for content, the key.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such configuration file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a TOML configuration file") from None
    except PermissionError:
        raise ConfigError(f"{p}: permission denied (cannot read the configuration file)") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the configuration file ({exc.strerror or exc})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a UTF-8 text file (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                          f"expected a TOML configuration") from None
    if not text.strip():
        raise ConfigError(f"{p}: the file is empty; expected at least a [law] (or [variants.NAME]) table, and a "
                          f"[task] table to run it")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    return parse_config(raw, str(p))
