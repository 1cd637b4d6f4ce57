"""The closed-loop check of an identification: replay of the identified body against the measurement.

The identified body is *simulated in closed loop* with the logged
controller (:func:`nnilc_opt.rig.replay.simulate_loop`, the exact stick-slip simulator) under the measured reference, from
the measured initial position, and compared with the measurement:

.. math::

    \\text{position\\_fit\\_rel} = \\frac{\\|q^{sim} - q^m\\|}{\\|q^m\\|}, \\qquad
    \\text{error\\_trace\\_fit\\_rel} = \\frac{\\|(r - q^{sim}) - (r - q^m)\\|}{\\|r - q^m\\|}.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict
from typing import Any

import numpy as np

from nnilc_opt import io as _lf
from nnilc_opt.io.mapfile import unit_scale
from nnilc_opt.rig.replay import CascadeController, controller_from_log, simulate_loop
from nnilc_opt.sim.stickslip import RigidBodyFriction

from .options import IdentificationOptions
from .segments import Segment, filtered_derivatives, split_segments

__all__ = ["rms", "closed_loop_fits", "simulate_segments", "fit_report", "simulate_campaign"]


def rms(x: np.ndarray) -> float:
    """Root mean square of ``x``."""
    return float(np.sqrt(np.mean(np.square(x))))


def closed_loop_fits(r: np.ndarray, q_meas: np.ndarray, q_sim: np.ndarray) -> dict[str, float]:
    """``position_fit_rel`` and ``error_trace_fit_rel`` (see the module docstring)."""
    e_meas = r - q_meas
    e_sim = r - q_sim
    return {
        "position_fit_rel": float(np.linalg.norm(q_sim - q_meas) / np.linalg.norm(q_meas)),
        "error_trace_fit_rel": float(np.linalg.norm(e_sim - e_meas) / np.linalg.norm(e_meas)),
    }


def simulate_segments(body: RigidBodyFriction, ctrl: CascadeController, segs: list[Segment],
                       architecture: str, options: IdentificationOptions) -> list[Any]:
    """The closed loop of the identified body under the log's controller, one simulation per segment."""
    sims = []
    for seg in segs:
        dq, _ = filtered_derivatives(seg.q_m, ctrl.ts, options)
        ref = seg.r_m + seg.learned if architecture == "serial" else seg.r_m
        uff = seg.known_V + seg.learned if architecture == "parallel" else seg.known_V
        sims.append(simulate_loop(body, ctrl, ref, float(seg.q_m[0]), float(dq[0]), feedforward_V=uff,
                                  disturbance_N=seg.disturbance_N, substeps=options.substeps))
    return sims


def fit_report(body: RigidBodyFriction, campaign: _lf.CampaignLog, options: IdentificationOptions) -> dict[str, Any]:
    """How well the identified body reproduces the log in closed loop: position and error-trace fits per segment."""
    ctrl = controller_from_log(campaign.controller, campaign.ts, campaign.command_limits)
    segs = split_segments(campaign, options, ctrl.gtau)
    sims = simulate_segments(body, ctrl, segs, campaign.architecture, options)
    r = np.concatenate([s.r_m for s in segs])
    q = np.concatenate([s.q_m for s in segs])
    u = np.concatenate([s.u_V for s in segs])
    qs = np.concatenate([s.q_m for s in sims])
    us = np.concatenate([s.command_V for s in sims])
    rep = closed_loop_fits(r, q, qs)
    rep["command_fit_rel"] = float(np.linalg.norm(us - u) / np.linalg.norm(u))
    rep["tracking_error_rms_mm"] = rms(r - q) * 1e3
    rep["tracking_error_rms_mm_sim"] = rms(r - qs) * 1e3
    rep["trial_indices"] = [j for s in segs for j in s.trial_indices]
    rep["trials"] = sum(1 for j in rep["trial_indices"] if campaign.trial(j).complete)
    return rep


def simulate_campaign(
    body: RigidBodyFriction, campaign: _lf.CampaignLog, options: IdentificationOptions | None = None
) -> _lf.CampaignLog:
    """Replay every trial of ``campaign`` on ``body`` with the logged controller.

    Returns a campaign of the same format (units, metadata, references,
    learned signals and extra channels kept) whose ``measured_output`` and
    ``command`` are simulated, ``source="simulator"``. Segments and initial
    states follow :func:`identify` (``options.segments``), all trials included.
    """
    options = IdentificationOptions() if options is None else options
    options = dataclasses.replace(options, include_partial=True)
    ctrl = controller_from_log(campaign.controller, campaign.ts, campaign.command_limits)
    segs = split_segments(campaign, options, ctrl.gtau)
    sims = simulate_segments(body, ctrl, segs, campaign.architecture, options)
    back = unit_scale("m", campaign.position_unit)
    trials = []
    for seg, sim in zip(segs, sims):
        start = 0
        for j in seg.trial_indices:
            tr = campaign.trial(j)
            n = tr.n_samples
            ch = dict(tr.channels)
            ch["measured_output"] = sim.q_m[start:start + n] * back
            ch["command"] = sim.command_V[start:start + n]
            trials.append(_lf.TrialLog(index=j, channels=ch, reference_id=tr.reference_id, complete=tr.complete,
                                       time=tr.time, t0=None if tr.time is not None else tr.t0,
                                       timestamp=tr.timestamp, attrs=tr.attrs))
            start += n
    attrs = dict(campaign.attrs)
    attrs["simulated_body"] = asdict(body)
    return _lf.CampaignLog(ts=campaign.ts, units=campaign.units, command_limits=campaign.command_limits,
                           controller=campaign.controller, architecture=campaign.architecture,
                           trials=tuple(trials), name=campaign.name, source="simulator", created="",
                           attrs=attrs)
