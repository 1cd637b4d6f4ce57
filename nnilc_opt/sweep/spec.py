"""The ``[sweep]`` table of a run configuration: how many members, their seed, and what varies.

```toml
[sweep]
members = 1000            # integer in [1, 1000000]
seed = 7                  # integer in [0, 2**32)
batch_size = 8            # members per Dask task (default: about 4 tasks per worker, at most 64)
target_mse_mm2 = 0.01     # "trials to target": first trial whose MSE is at most this
monotonic_tol = 0.05      # simulated monotonic: every trial's MSE <= (1 + tol) x the previous one
check = true              # run the stability check on every member
lanczos_m = 160           # the check's Krylov subspace size (nnilc_opt.stability.check's lanczos_m)
simulator = "compiled"    # "compiled" (C kernel, one per plant structure) or "vm" (CasADi VM, no compiler)
variant = "NAME"          # which [variants.NAME] (default: the first)

[sweep.params]
"plant.M" = { dist = "uniform", rel = 0.3 }            # nominal x (1 + U(-0.3, 0.3))
"plant.C" = { dist = "normal", rel = 0.1 }             # nominal x (1 + 0.1 N(0, 1))
"plant.friction.Fc" = { dist = "uniform", low = 30.0, high = 50.0 }
"plant.noise_std_mm" = { dist = "loguniform", low = 1e-3, high = 0.05 }
"plant.delay_samples" = { choice = [0, 1, 2] }         # uniform choice
"law.beta" = { grid = [0.5, 0.8] }                     # cycled: member i takes grid cell i mod cells
"task.frequency_hz" = { dist = "uniform", low = 0.4, high = 0.9 }
```

Targets: ``plant.M``, ``plant.C``, ``plant.Ks``, ``plant.gain`` (actuator), ``plant.noise_std_mm``
(sensor), ``plant.delay_samples`` (an unmodelled command delay, integer), ``plant.friction.NAME``
(a field of the configuration's plant friction model), ``law.NAME`` and ``law.q.cutoff_hz`` (a number of
the law's table; the law is rebuilt, so its own range checks apply), ``task.frequency_hz``,
``task.amplitude_mm``, ``task.phase_deg`` (the single reference of ``[task]``). The law is always
designed on the nominal ``[rig]`` model: ``plant.*`` is the true plant the check analyses and the
trials run on (the configuration's ``[plant]``, or ``[rig]``, is the nominal value).

Draws: member ``i`` uses ``numpy.random.default_rng([seed, i])``, drawing the random parameters in
sorted key order, then its campaign noise seed; grid parameters take their values from the grid cell
``i mod cells`` (the Cartesian product in sorted key order, the last key fastest). So a member's
parameters depend only on the sweep seed and its index.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from ..config import SEED_MAX, RunConfig, as_bool, as_float, as_int, as_list, as_str, load_config, take
from ..errors import ConfigError, NnilcError

__all__ = ["ParamSpec", "SweepSpec", "parse_sweep", "load_sweep", "MEMBERS_MAX", "TARGETS"]

#: Most members of one sweep.
MEMBERS_MAX = 1_000_000
#: Most values of one grid or choice.
VALUES_MAX = 10_000
#: The fixed targets (plus ``plant.friction.NAME``, ``law.NAME`` and ``law.q.cutoff_hz``).
TARGETS = ("plant.M", "plant.C", "plant.Ks", "plant.gain", "plant.noise_std_mm", "plant.delay_samples",
           "task.frequency_hz", "task.amplitude_mm", "task.phase_deg")
_INT_TARGETS = ("plant.delay_samples",)
_KINDS = ("uniform", "normal", "loguniform", "integers", "choice", "grid")
_SWEEP_KEYS = {"members", "seed", "batch_size", "target_mse_mm2", "monotonic_tol", "check", "lanczos_m", "variant",
               "params", "simulator"}


@dataclass(frozen=True)
class ParamSpec:
    """One varied parameter: a distribution, a random choice or a grid.

    ``uniform``: ``U(low, high)``, or ``nominal (1 + U(-rel, rel))``; ``normal``: ``N(mean, std)`` (mean
    default nominal), or ``nominal (1 + rel N(0, 1))``; ``loguniform``: ``exp U(log low, log high)``;
    ``integers``: an integer uniform in ``[low, high]``; ``choice``: one of ``values``, uniformly;
    ``grid``: ``values`` assigned by grid cell (see the module docstring).
    """

    key: str
    kind: Literal["uniform", "normal", "loguniform", "integers", "choice", "grid"]
    low: float | None = None
    high: float | None = None
    rel: float | None = None
    mean: float | None = None
    std: float | None = None
    values: tuple = ()

    def __post_init__(self):
        w = f'sweep.params."{self.key}"'
        if self.kind not in _KINDS:
            raise ConfigError(f"{w}.dist: expected one of {list(_KINDS[:4])} (or a choice / grid table), got {self.kind!r}")
        if self.kind in ("choice", "grid"):
            if not 1 <= len(self.values) <= VALUES_MAX:
                raise ConfigError(f"{w}.{self.kind}: expected an array of 1 to {VALUES_MAX} numbers, got {len(self.values)}")
            return
        if self.rel is not None:
            if self.kind not in ("uniform", "normal") or self.low is not None or self.high is not None:
                raise ConfigError(f"{w}.rel: applies to dist = \"uniform\" or \"normal\" without low/high")
            if not (math.isfinite(self.rel) and 0.0 <= self.rel < 1.0):
                raise ConfigError(f"{w}.rel: expected a finite number in [0, 1), got {self.rel!r}")
            return
        if self.kind == "normal":
            if self.std is None or not (math.isfinite(self.std) and self.std >= 0):
                raise ConfigError(f"{w}.std: expected a finite number >= 0 (or give rel), got {self.std!r}")
            return
        if self.low is None or self.high is None:
            raise ConfigError(f"{w}: expected low and high (or rel) for dist = \"{self.kind}\"")
        if not self.low <= self.high:
            raise ConfigError(f"{w}.high: expected a value >= low = {self.low:g}, got {self.high:g}")
        if self.kind == "loguniform" and self.low <= 0:
            raise ConfigError(f"{w}.low: expected a value > 0 for dist = \"loguniform\", got {self.low:g}")
        if self.kind == "integers" and not (float(self.low).is_integer() and float(self.high).is_integer()):
            raise ConfigError(f"{w}: expected integer low and high for dist = \"integers\"")

    def draw(self, rng: np.random.Generator, nominal: float) -> float:
        """One value (``rng`` is consumed only by the random kinds)."""
        k = self.kind
        if k == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        if k == "uniform":
            if self.rel is not None:
                return float(nominal * (1.0 + rng.uniform(-self.rel, self.rel)))
            return float(rng.uniform(self.low, self.high))
        if k == "normal":
            if self.rel is not None:
                return float(nominal * (1.0 + self.rel * rng.standard_normal()))
            return float((nominal if self.mean is None else self.mean) + self.std * rng.standard_normal())
        if k == "loguniform":
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        if k == "integers":
            return int(rng.integers(int(self.low), int(self.high) + 1))
        raise ConfigError(f'sweep.params."{self.key}": a grid is not drawn')  # pragma: no cover - by construction

    def extremes(self, nominal: float) -> tuple:
        """The values validated when the configuration is loaded (ends of the range, every listed value)."""
        if self.kind in ("choice", "grid"):
            return self.values
        if self.rel is not None:
            return (nominal * (1 - self.rel), nominal * (1 + self.rel)) if self.kind == "uniform" else ()
        if self.kind == "normal":
            return ()
        return (self.low, self.high)


@dataclass(frozen=True)
class SweepSpec:
    """A validated ``[sweep]`` table (see the module docstring)."""

    members: int
    seed: int = 0
    batch_size: int | None = None
    target_mse_mm2: float = 0.01
    monotonic_tol: float = 0.05
    check: bool = True
    lanczos_m: int = 160
    variant: str | None = None
    params: tuple[ParamSpec, ...] = field(default_factory=tuple)
    simulator: Literal["compiled", "vm"] = "compiled"

    def __post_init__(self):
        for name, lo, hi in (("members", 1, MEMBERS_MAX), ("seed", 0, SEED_MAX - 1), ("lanczos_m", 8, 2000)):
            as_int(getattr(self, name), f"sweep.{name}", lo, hi)
        if self.batch_size is not None:
            as_int(self.batch_size, "sweep.batch_size", 1, 100_000)
        as_float(self.target_mse_mm2, "sweep.target_mse_mm2", 0.0, lo_open=True, unit="mm²")
        as_float(self.monotonic_tol, "sweep.monotonic_tol", 0.0, 1.0)
        as_bool(self.check, "sweep.check")
        as_str(self.simulator, "sweep.simulator", ("compiled", "vm"))
        keys = [p.key for p in self.params]
        if keys != sorted(set(keys)):
            raise ConfigError("sweep.params: expected each key once, sorted (built by parse_sweep)")

    @property
    def grid(self) -> tuple[ParamSpec, ...]:
        return tuple(p for p in self.params if p.kind == "grid")

    @property
    def cells(self) -> int:
        """Number of grid cells (1 without a grid)."""
        return int(np.prod([len(p.values) for p in self.grid])) if self.grid else 1

    def with_members(self, members: int) -> "SweepSpec":
        """The same sweep with another number of members (``--members``)."""
        return replace(self, members=members)

    def cell_values(self, index: int) -> dict:
        """The grid values of member ``index`` (cell ``index mod cells``, last key fastest)."""
        c = index % self.cells
        out = {}
        for p in reversed(self.grid):
            c, j = divmod(c, len(p.values))
            out[p.key] = p.values[j]
        return out

    def draw(self, index: int, nominal: dict) -> tuple[dict, int]:
        """``(parameters, campaign seed)`` of member ``index``; ``nominal`` maps keys to nominal values."""
        rng = np.random.default_rng([self.seed, index])
        vals = self.cell_values(index)
        for p in self.params:
            if p.kind != "grid":
                vals[p.key] = p.draw(rng, nominal[p.key])
        return dict(sorted(vals.items())), int(rng.integers(0, SEED_MAX))

    def digest(self) -> str:
        """SHA-256 of the spec (members excluded: a sweep may be extended)."""
        d = {k: v for k, v in self.__dict__.items() if k not in ("members", "params")}
        d["params"] = [p.__dict__ for p in self.params]
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()


def _param(key: Any, spec: Any, cfg: RunConfig) -> ParamSpec:
    w = f'sweep.params."{key}"'
    if not isinstance(spec, dict):
        raise ConfigError(f"{w}: expected a table such as {{dist = \"uniform\", rel = 0.3}} or {{grid = [...]}}, "
                          f"got {spec!r}")
    if "grid" in spec or "choice" in spec:
        kind = "grid" if "grid" in spec else "choice"
        take(spec, w, {kind})
        vals = as_list(spec[kind], f"{w}.{kind}", "numbers", 1, VALUES_MAX)
        if key in _INT_TARGETS:
            vals = tuple(as_int(v, f"{w}.{kind}[{i}]", 0, 1000) for i, v in enumerate(vals))
        else:
            vals = tuple(as_float(v, f"{w}.{kind}[{i}]") for i, v in enumerate(vals))
        return ParamSpec(key, kind, values=vals)
    take(spec, w, {"dist", "low", "high", "rel", "mean", "std"})
    if "dist" not in spec:
        raise ConfigError(f"{w}.dist: required, one of {list(_KINDS[:4])} (or give grid = [...] / choice = [...])")
    kind = as_str(spec["dist"], f"{w}.dist", _KINDS[:4])
    if key in _INT_TARGETS and kind != "integers":
        raise ConfigError(f"{w}.dist: {key} is an integer: expected \"integers\", a choice or a grid, got {kind!r}")
    num = {k: as_float(spec[k], f"{w}.{k}") for k in ("low", "high", "rel", "mean", "std") if k in spec}
    if kind == "integers":
        for k in ("low", "high"):
            if k in spec:
                as_int(spec[k], f"{w}.{k}", 0, 1000 if key in _INT_TARGETS else None)
    return ParamSpec(key, kind, **num)


def _check_target(key: str, cfg: RunConfig, law_raw: dict) -> None:
    w = f'sweep.params."{key}"'
    if key in TARGETS:
        if key.startswith("task."):
            if cfg.schedule is None or len(cfg.schedule.segments) != 1 \
                    or not hasattr(cfg.schedule.segments[0][0], key.split(".", 1)[1]):
                raise ConfigError(f"{w}: needs a [task] with one parametric reference (reference = \"sine:...\")")
        return
    if key.startswith("plant.friction."):
        name = key.rsplit(".", 1)[1]
        fr = cfg.plant.friction
        fields = sorted(k for k in getattr(fr, "__dict__", {}) if k != "kind")
        if name not in fields:
            raise ConfigError(f"{w}: the plant's friction model {getattr(fr, 'kind', '?')!r} has no parameter "
                              f"{name!r}; expected one of {fields}")
        return
    if key == "law.q.cutoff_hz":
        q = law_raw.get("q")
        if not isinstance(q, dict) or q.get("type", "butterworth") != "butterworth":
            raise ConfigError(f"{w}: needs a law with a Butterworth q table")
        return
    if key.startswith("law.") and key.count(".") == 1:
        return  # checked by rebuilding the law with the extreme values (parse_sweep)
    hint = ""
    if key.startswith("rig."):
        hint = (f" (the law is designed on the nominal [rig]; the true plant the trials run on is "
                f"plant.{key[4:]})")
    raise ConfigError(f"{w}: unknown target{hint}; expected one of {list(TARGETS)}, plant.friction.NAME, "
                      f"law.NAME or law.q.cutoff_hz")


def parse_sweep(raw: Any, cfg: RunConfig, where: str = "sweep") -> SweepSpec:
    """Validate a ``[sweep]`` table against its configuration ``cfg``; every extreme value is applied once.

    Raises
    ------
    ConfigError
        Naming the key (``sweep.params."plant.M".rel``) and the expected value.
    """
    from .member import apply_parameters, nominal_values

    raw = take(raw, where, _SWEEP_KEYS)
    if "members" not in raw:
        raise ConfigError(f"{where}.members: required, an integer in [1, {MEMBERS_MAX}]")
    kw: dict[str, Any] = {"members": as_int(raw["members"], f"{where}.members", 1, MEMBERS_MAX)}
    for k, lo, hi in (("seed", 0, SEED_MAX - 1), ("batch_size", 1, 100_000), ("lanczos_m", 8, 2000)):
        if k in raw:
            kw[k] = as_int(raw[k], f"{where}.{k}", lo, hi)
    if "target_mse_mm2" in raw:
        kw["target_mse_mm2"] = as_float(raw["target_mse_mm2"], f"{where}.target_mse_mm2", 0.0, lo_open=True, unit="mm²")
    if "monotonic_tol" in raw:
        kw["monotonic_tol"] = as_float(raw["monotonic_tol"], f"{where}.monotonic_tol", 0.0, 1.0)
    if "check" in raw:
        kw["check"] = as_bool(raw["check"], f"{where}.check")
    if "simulator" in raw:
        kw["simulator"] = as_str(raw["simulator"], f"{where}.simulator", ("compiled", "vm"))
    names = [v.name for v in cfg.variants]
    if "variant" in raw:
        kw["variant"] = as_str(raw["variant"], f"{where}.variant", tuple(names))
    variant = kw.get("variant") or names[0]
    if cfg.schedule is None:
        raise ConfigError(f"{where}: needs a [task] table (the campaign every member runs)")
    params = take(raw.get("params", {}), f"{where}.params", set(raw.get("params", {}) or {}))
    law_raw = (cfg.raw.get("law") if cfg.single else cfg.raw["variants"][variant]["law"]) or {}
    specs = []
    for key in sorted(params):
        _check_target(key, cfg, law_raw)
        specs.append(_param(key, params[key], cfg))
    spec = SweepSpec(**kw, params=tuple(specs))
    nominal = nominal_values(spec, cfg)
    for p in spec.params:  # every end of every range builds (ranges of rigs, laws, references)
        for x in p.extremes(nominal[p.key]):
            try:
                apply_parameters(cfg, spec, {p.key: x})
            except NnilcError as exc:
                raise ConfigError(f'{where}.params."{p.key}": the value {x!r} is refused: {exc}') from None
    return spec


def load_sweep(path) -> tuple[RunConfig, SweepSpec]:
    """Read a configuration with a ``[sweep]`` table: ``(config, spec)``."""
    cfg = load_config(path)
    if "sweep" not in cfg.raw:
        raise ConfigError(f"{path}: no [sweep] table (see docs/sweep.md)")
    return cfg, parse_sweep(cfg.raw["sweep"], cfg)
