"""One sweep member: its parameters, its plant, law and schedule, the check, the simulated campaign, its row.

The law is designed on the nominal model (the configuration's ``[rig]``) and runs against the member's
true plant. The check is :func:`nnilc_opt.stability.check` of that law with ``plant=`` the member's plant
(the nominal verdict of this one plant, as ``nnilc-opt check`` computes it without an uncertainty set);
the campaign is :func:`nnilc_opt.loop.run_campaign` on :class:`~nnilc_opt.loop.SimulatedPlant` of the
member's plant, with the member's noise seed. A member that raises is a row with ``status = "error"``
and the message; it never stops the sweep.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field, replace

from ..config import RunConfig, build_law, parse_config
from ..errors import ConfigError
from .spec import SweepSpec

__all__ = ["SweepContext", "nominal_values", "apply_parameters", "run_member", "run_batch", "simulated_monotonic"]

_ACT = ("M", "C", "Ks", "gain")


@dataclass(frozen=True, eq=False)
class SweepContext:
    """What a worker needs to run members: the configuration table, its path (for relative file names), the spec.

    Sent to the workers once; the configuration is parsed once per worker process (:meth:`config`).
    """

    raw: dict
    path: str
    spec: SweepSpec
    digest: str = field(default="", init=False)

    def __post_init__(self):
        text = json.dumps(self.raw, sort_keys=True, default=repr) + self.path + self.spec.digest()
        object.__setattr__(self, "digest", hashlib.sha256(text.encode()).hexdigest())

    def config(self) -> RunConfig:
        """The parsed configuration (parsed once per process and context digest)."""
        key = self.digest
        cfg = _PARSED.get(key)
        if cfg is None:
            _PARSED.clear()
            cfg = _PARSED[key] = parse_config(self.raw, self.path)
        return cfg


#: Configurations parsed in this process (one per context; a worker runs one sweep at a time).
_PARSED: dict = {}


def _variant(cfg: RunConfig, spec: SweepSpec):
    if spec.variant is None:
        return cfg.variants[0]
    return next(v for v in cfg.variants if v.name == spec.variant)


def _law_table(cfg: RunConfig, spec: SweepSpec) -> dict:
    v = _variant(cfg, spec)
    return dict(cfg.raw["law"] if cfg.single else cfg.raw["variants"][v.name]["law"])


def nominal_values(spec: SweepSpec, cfg: RunConfig) -> dict:
    """The nominal value of every varied key (the configuration's plant, law and reference)."""
    plant, law = cfg.plant, _variant(cfg, spec).law
    ref = cfg.schedule.segments[0][0] if cfg.schedule is not None else None
    law_raw = _law_table(cfg, spec)
    out = {}
    for p in spec.params:
        head, _, name = p.key.partition(".")
        if p.key == "plant.noise_std_mm":
            out[p.key] = float(plant.sensor.noise_std_mm)
        elif p.key == "plant.delay_samples":
            out[p.key] = int(plant.delay_samples)
        elif head == "plant" and name in _ACT:
            plant.require_rigid_body(f'sweep.params."{p.key}"')
            out[p.key] = float(getattr(plant.actuator, name))
        elif p.key.startswith("plant.friction."):
            out[p.key] = float(getattr(plant.friction, p.key.rsplit(".", 1)[1]))
        elif p.key == "law.q.cutoff_hz":
            out[p.key] = float(law_raw["q"].get("cutoff_hz", 70.0))
        elif head == "law":
            val = law_raw.get(name, getattr(law, name, None))
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise ConfigError(f'sweep.params."{p.key}": the law {law_raw.get("type")!r} has no number {name!r}')
            out[p.key] = float(val)
        else:
            out[p.key] = float(getattr(ref, name))
    return out


def apply_parameters(cfg: RunConfig, spec: SweepSpec, params: dict):
    """``(plant, law, schedule)`` of a member with parameters ``params`` (key -> value).

    Raises
    ------
    NnilcError
        A value the rig, the law or the reference refuses (e.g. a negative mass).
    """
    from ..loop import Schedule

    plant = cfg.plant
    act, sen, fric = {}, {}, {}
    law_raw = _law_table(cfg, spec)
    law_changed = False
    ref = cfg.schedule.segments[0][0]
    ref_kw = {}
    rig_kw = {}
    for key, x in params.items():
        head, _, name = key.partition(".")
        if key == "plant.noise_std_mm":
            sen["noise_std_mm"] = float(x)
        elif key == "plant.delay_samples":
            rig_kw["delay_samples"] = int(x)
        elif head == "plant" and name in _ACT:
            act[name] = float(x)
        elif key.startswith("plant.friction."):
            fric[key.rsplit(".", 1)[1]] = float(x)
        elif key == "law.q.cutoff_hz":
            law_raw["q"] = {**law_raw["q"], "cutoff_hz": float(x)}
            law_changed = True
        elif head == "law":
            law_raw[name] = float(x)
            law_changed = True
        else:
            ref_kw[name] = float(x)
    if act:
        plant.require_rigid_body(f"sweep target(s) {sorted('plant.' + k for k in act)}")
        rig_kw["actuator"] = type(plant.actuator)(**{**plant.actuator.__dict__, **act})
    if sen:
        rig_kw["sensor"] = type(plant.sensor)(**{**plant.sensor.__dict__, **sen})
    if fric:
        base = {k: v for k, v in plant.friction.__dict__.items() if k != "kind"}
        rig_kw["friction"] = type(plant.friction)(**{**base, **fric})
    if rig_kw:
        plant = plant.with_(**rig_kw)
    limits = (max(cfg.model.v_min, plant.v_min), min(cfg.model.v_max, plant.v_max))
    law = build_law(law_raw, cfg.model.ts, "law", limits) if law_changed else _variant(cfg, spec).law
    sched = cfg.schedule
    if ref_kw:
        sched = Schedule.single(replace(ref, **ref_kw), cfg.schedule.trials)
    return plant, law, sched


def simulated_monotonic(mse, tol: float) -> bool:
    """Every trial's MSE at most ``(1 + tol)`` times the previous one (``studies/robustness.py``: tol 0.05)."""
    return bool(all(b <= a * (1.0 + tol) for a, b in zip(mse, mse[1:])))


def _check_row(cfg, spec, plant, law, sched) -> dict:
    from ..stability import check

    ref = sched.segments[0][0]
    r = ref.samples(cfg.model.ts)
    N = r.size
    rep = check(cfg.model, law, N, plant=plant, reference_hz=float(getattr(ref, "frequency_hz", 0.5)), reference=r,
                lanczos_m=spec.lanczos_m)
    return {"check_verdict": rep.verdict, "check_go": bool(rep.go), "check_go_reasons": "; ".join(rep.go_reasons),
            "check_monotonic": rep.verdict == "monotonic", "check_asymptotic": bool(rep.asymptotic),
            "check_frequency_condition": bool(rep.frequency_condition),
            "check_frequency_sup": float(rep.frequency_sup), "check_worst_frequency_hz": float(rep.worst_frequency_hz),
            "check_lifted_norm": float(rep.lifted_norm),
            "check_lifted_norm_residual": float(rep.lifted.lifted_norm_residual),
            "check_spectral_radius": float(rep.spectral_radius),
            "check_noise_verdict": None if rep.noise is None else rep.noise.verdict}


def _campaign_row(cfg, spec, plant, law, sched, seed: int) -> dict:
    from ..loop import SimulatedPlant, run_campaign
    from ..metrics import db_reduction, trials_to_threshold
    from ..sim import SimOptions

    v = _variant(cfg, spec)
    sim = SimulatedPlant(plant, SimOptions(compiled=spec.simulator == "compiled"))
    c = run_campaign(law, cfg.model, sim, sched, seed=seed, filter=v.filter,
                     on_reference_change=v.on_reference_change)
    mse = [float(x) for x in c.series("mse_mm2")]
    return {"sim_first_mse_mm2": mse[0], "sim_final_mse_mm2": mse[-1],
            "sim_reduction_dB": db_reduction(mse[0], mse[-1]) if mse[-1] > 0 else float("inf"),
            "sim_monotonic": simulated_monotonic(mse, spec.monotonic_tol),
            "sim_trials_to_target": trials_to_threshold(mse, spec.target_mse_mm2),
            "sim_max_requested_command_V": float(max(c.series("max_abs_command_V"))),
            "sim_saturated_fraction": float(max(c.series("saturated_fraction"))),
            "sim_statuses": ",".join(sorted(set(c.series("status")))),
            "sim_mse_mm2": mse}


def run_member(ctx: SweepContext, index: int) -> dict:
    """The row of member ``index`` (see :data:`nnilc_opt.sweep.table.COLUMNS`); never raises for a member's failure."""
    cfg, spec = ctx.config(), ctx.spec
    params, seed = spec.draw(index, nominal_values(spec, cfg))
    row: dict = {"member": int(index), "cell": int(index % spec.cells), "campaign_seed": seed,
                 **{f"param.{k}": float(v) for k, v in params.items()}, "status": "ok", "error": None}
    stage = "build"
    try:
        plant, law, sched = apply_parameters(cfg, spec, params)
        if spec.check:
            stage = "check"
            row.update(_check_row(cfg, spec, plant, law, sched))
        stage = "campaign"
        row.update(_campaign_row(cfg, spec, plant, law, sched, seed))
    except Exception as exc:  # noqa: BLE001 - a failing member is a row, not the end of the sweep
        row["status"] = "error"
        row["error"] = f"{stage}: {type(exc).__name__}: {' '.join(str(exc).split())}"[:2000]
    if row.get("check_monotonic") is not None and row.get("sim_monotonic") is not None:
        row["agree"] = (not row["check_monotonic"]) or row["sim_monotonic"]
    return row


def run_batch(ctx: SweepContext, start: int, stop: int) -> tuple[list[dict], dict]:
    """Rows of members ``start .. stop-1`` and the batch's timing ``{"start", "stop", "wall_s", "cpu_s", "pid"}``."""
    import os

    t0, c0 = time.perf_counter(), time.process_time()
    rows = [run_member(ctx, i) for i in range(start, stop)]
    return rows, {"start": start, "stop": stop, "wall_s": time.perf_counter() - t0,
                  "cpu_s": time.process_time() - c0, "pid": os.getpid()}
