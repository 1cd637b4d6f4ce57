"""Between-trial replay on logged data: the next learned signal from the last logged trial.

``nnilc-opt replay LOG --config CONFIG --out FILE`` reads a campaign log, rebuilds the
configured law on the configured nominal model, feeds it the last logged trial
(reference, measured output, command, learned signal), checks the result against the
command limits with the model's lifted map, and writes a file a rig controller can load.
Simulated campaigns are converted to the same log format by :func:`campaign_to_log`.
"""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

import numpy as np

from ..errors import LogFormatError, SafetyError
from ..signals import Campaign, Trial
from .logformat import CampaignLog, TrialLog, read_campaign

__all__ = ["campaign_to_log", "next_learned_signal", "replay_main"]


def campaign_to_log(campaign: Campaign, rig, name: str = "") -> CampaignLog:
    """A simulated :class:`~nnilc_opt.signals.Campaign` in the rig-log format (positions in mm).

    ``command`` is the applied (saturated) command; the requested one is the extra
    channel ``requested_command``.
    """
    trials = []
    for rec in campaign.records:
        tr = rec.trial
        trials.append(TrialLog(index=rec.j, reference_id=rec.reference_label,
                               channels={"reference": tr.r, "measured_output": tr.y, "command": tr.v_applied,
                                         "learned_signal": tr.u, "requested_command": tr.v,
                                         "true_position": tr.y_true},
                               t0=rec.j * tr.N * rig.ts))
    c = rig.controller
    return CampaignLog(
        ts=rig.ts,
        units={"time": "s", "reference": "mm", "measured_output": "mm", "command": "V",
               "learned_signal": rig.u_unit, "requested_command": "V", "true_position": "mm"},
        command_limits=(float(rig.v_min), float(rig.v_max)),
        controller={"type": c.name, "description": c.description, "Dr": c.Dr, "Dy": c.Dy},
        architecture=rig.architecture, trials=tuple(trials), name=name or campaign.law, source="simulator",
        created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        attrs={"law": campaign.law, "rig": rig.name})


def _to_mm(log: CampaignLog, ch: str, x: np.ndarray) -> np.ndarray:
    unit = log.units.get(ch)
    scale = {"mm": 1.0, "m": 1e3, "um": 1e-3}.get(unit)
    if scale is None:
        raise LogFormatError(f"{ch}: unit {unit!r} is not a position unit this replay understands (mm, m, um)")
    return x * scale


def next_learned_signal(log: CampaignLog, cfg, variant: str | None = None) -> dict:
    """Run one update of the configured law on the last logged trial.

    Returns a dict with ``u_next`` (array), ``predicted_command`` (array), ``status`` and
    ``info``. Raises :class:`SafetyError` when the predicted command leaves the limits.
    """
    v = cfg.variants[0] if variant is None else next((x for x in cfg.variants if x.name == variant), None)
    if v is None:
        raise LogFormatError(f"variant: {variant!r} is not in the configuration ({[x.name for x in cfg.variants]})")
    model = cfg.model
    if abs(log.ts - model.ts) > 1e-12 * model.ts:
        raise LogFormatError(f"ts: the log's sample time {log.ts} s does not match the model's {model.ts} s")
    if log.architecture != model.architecture:
        raise LogFormatError(f"architecture: the log is {log.architecture!r}, the configuration {model.architecture!r}")
    last = log.trials[-1]
    if not last.complete:
        raise LogFormatError(f"trial {last.index}: the last trial is partial; a replay needs a complete trial")
    ch = last.channels
    r = _to_mm(log, "reference", np.asarray(ch["reference"], float))
    y = _to_mm(log, "measured_output", np.asarray(ch["measured_output"], float))
    u = np.asarray(ch["learned_signal"], float)
    if model.architecture == "serial":
        u = _to_mm(log, "learned_signal", u)
    vreq = np.asarray(ch.get("requested_command", ch["command"]), float)
    N = r.size
    trial = Trial(r=r, y=y, y_true=y, u=u, v=vreq, v_applied=np.asarray(ch["command"], float),
                  saturated=(vreq > model.v_max) | (vreq < model.v_min), meta={"source": log.source})
    ws = v.law.prepare(model, N)
    upd = v.law.update(ws, u, r - y, trial)
    u_next = np.asarray(upd.u, float)
    if not np.all(np.isfinite(u_next)):
        raise SafetyError(f"learned_signal: the law {v.name!r} produced non-finite values; nothing written")
    v_pred = vreq + ws.loop.T_vu @ (u_next - u)
    lo, hi = model.v_min, model.v_max
    viol = float(max(np.max(v_pred - hi), np.max(lo - v_pred), 0.0))
    return {"u_next": u_next, "predicted_command": v_pred, "status": upd.status, "info": upd.info,
            "predicted_violation_V": viol, "law": v.name, "trial": last.index}


def replay_main(log_path, config_path, out_path, variant=None, allow_violation: bool = False) -> dict:
    """CLI body of ``nnilc-opt replay``; writes ``out_path`` (CSV) and ``out_path.json`` (metadata)."""
    from ..config import load_config

    cfg = load_config(config_path)
    log = read_campaign(log_path)
    res = next_learned_signal(log, cfg, variant)
    if res["predicted_violation_V"] > 1e-6 and not allow_violation:
        raise SafetyError(
            f"command: the predicted command of the next trial leaves [{cfg.model.v_min}, {cfg.model.v_max}] V by "
            f"{res['predicted_violation_V']:.4g} V (law {res['law']!r}); nothing written. Use a constrained law "
            "or --allow-violation to write it anyway (the amplifier will saturate).")
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    k = np.arange(res["u_next"].size)
    unit = cfg.model.u_unit
    header = (f"nnilc_opt next learned signal; law={res['law']}; from trial {res['trial']} of {log_path}; "
              f"architecture={cfg.model.architecture}; ts={cfg.model.ts}\nk,t_s,learned_signal_{unit},predicted_command_V")
    np.savetxt(out, np.column_stack([k, k * cfg.model.ts, res["u_next"], res["predicted_command"]]),
               delimiter=",", header=header, fmt=["%d", "%.6f", "%.17g", "%.17g"])
    meta = {k2: v2 for k2, v2 in res.items() if k2 not in ("u_next", "predicted_command")}
    meta["max_abs_predicted_command_V"] = float(np.max(np.abs(res["predicted_command"])))
    meta["limits_V"] = [cfg.model.v_min, cfg.model.v_max]
    meta["file"] = str(out)
    Path(str(out) + ".json").write_text(json.dumps(meta, indent=2, default=float))
    return meta
