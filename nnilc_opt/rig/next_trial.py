"""Simulated campaigns in the rig-log format (:func:`campaign_to_log`).

The between-trial path on a real rig (``nnilc-opt session``, ``nnilc-opt replay``) is
:mod:`nnilc_opt.rig.session_io`.
"""

from __future__ import annotations

import datetime as _dt

from ..signals import Campaign
from ..io import CampaignLog, TrialLog

__all__ = ["campaign_to_log"]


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
