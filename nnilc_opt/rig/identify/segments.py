"""The measured trials as segments for identification: input channels, drive force, zero-phase filtering.

Each complete trial (or the whole log, ``IdentificationOptions.segments``) is one segment; the
measured position is low-passed by a zero-phase Butterworth filter (``filtfilt``) and
differentiated by central differences (the benchmark's "bandpass filtering", section 3.1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from nnilc_opt.errors import ConfigError, SignalError
from nnilc_opt import io as _lf
from nnilc_opt.io.mapfile import unit_scale

from .options import IdentificationOptions

__all__ = ["Segment", "split_segments", "input_channels", "ignored_channels", "lowpass", "filtered_derivatives"]


@dataclass(frozen=True)
class Segment:
    trial_indices: tuple[int, ...]
    r_m: np.ndarray
    q_m: np.ndarray
    u_V: np.ndarray
    force_N: np.ndarray          # gtau*u + known disturbance
    disturbance_N: np.ndarray
    learned: np.ndarray          # learned signal in its own unit (V or position)
    known_V: np.ndarray          # known inputs already inside u (replayed, never added to the force)


def split_segments(campaign: _lf.CampaignLog, options: IdentificationOptions, gtau: float) -> list[Segment]:
    """The log cut into continuous segments (consecutive trials join), positions in m, learned signal scaled."""
    scale = unit_scale(campaign.position_unit, "m")
    assert scale is not None
    learned_scale = scale if campaign.architecture == "serial" else 1.0
    trials = [tr for tr in campaign.trials if tr.complete or options.include_partial]
    if not trials:
        raise SignalError(
            f"campaign {campaign.name!r} has no complete trial (trials {list(campaign.trial_indices)} are "
            "all partial); set IdentificationOptions(include_partial=True) to use them"
        )
    dist_names, known_names = input_channels(campaign, options)
    groups: list[list[_lf.TrialLog]] = []
    join = options.segments == "auto" and campaign.attrs.get("continuous_record") is True
    for tr in trials:
        if join and groups:
            prev = groups[-1][-1]
            t_prev = prev.time_axis(campaign.ts)[-1]
            t_next = tr.time_axis(campaign.ts)[0]
            if tr.index == prev.index + 1 and abs(t_next - t_prev - campaign.ts) <= _lf.TIME_RTOL * campaign.ts:
                groups[-1].append(tr)
                continue
        groups.append([tr])
    out = []
    for g in groups:
        cat = {name: np.concatenate([tr.channels[name] for tr in g]) for name in campaign.channel_names}
        d = sum((cat[c] for c in dist_names), np.zeros_like(cat["reference"]))
        known = sum((cat[c] for c in known_names), np.zeros_like(cat["reference"]))
        out.append(Segment(
            trial_indices=tuple(tr.index for tr in g),
            r_m=cat["reference"] * scale,
            q_m=cat["measured_output"] * scale,
            u_V=cat["command"],
            force_N=gtau * cat["command"] + d,
            disturbance_N=d,
            learned=cat["learned_signal"] * learned_scale,
            known_V=known,
        ))
    return out


def input_channels(campaign: _lf.CampaignLog, options: IdentificationOptions) -> tuple[list[str], list[str]]:
    """Known disturbances (N, added to the force) and known inputs (V, already inside the command).

    Disturbances: the channels named in ``options.disturbance_channels`` that
    the campaign has, plus every channel with role ``"disturbance"``. Known
    inputs: every channel with role ``"known_input"``. A channel cannot be
    both (it would be counted twice).
    """
    roles = campaign.channel_roles
    known = list(campaign.channels_with_role("known_input"))
    both = [c for c in options.disturbance_channels if c in known]
    if both:
        raise SignalError(
            f"channel {both[0]!r} has role 'known_input' (already inside the command) but is also listed in "
            "IdentificationOptions.disturbance_channels (a force added to gtau*command): it would be counted "
            "twice; remove it from disturbance_channels"
        )
    dist = [c for c in campaign.channel_names
            if (c in options.disturbance_channels or roles.get(c) == "disturbance") and c not in known]
    for c in dist:
        if campaign.units[c] != "N":
            raise SignalError(f"disturbance channel {c!r} has unit {campaign.units[c]!r}, expected 'N'")
    for c in known:
        if campaign.units[c] != "V":
            raise SignalError(f"known-input channel {c!r} has unit {campaign.units[c]!r}, expected 'V'")
    return dist, known


def ignored_channels(campaign: _lf.CampaignLog, options: IdentificationOptions) -> list[str]:
    """Extra channels identification does not use, as warnings."""
    dist, known = input_channels(campaign, options)
    out = []
    for c in campaign.channel_names:
        if c in _lf.REQUIRED_CHANNELS or c in dist or c in known:
            continue
        out.append(f"channel {c!r} ({campaign.units[c]}) is not used by identification; if it is a known "
                   "input already inside the command give it role = 'known_input' (V) in the map, if it is "
                   "a known force not in the command role = 'disturbance' (N)")
    return out


def lowpass(q: np.ndarray, ts: float, options: IdentificationOptions) -> np.ndarray:
    """Zero-phase Butterworth (``filtfilt``) of the measured position."""
    wn = options.cutoff_hz * 2.0 * ts
    if not 0 < wn < 1:
        raise ConfigError(
            f"cutoff_hz is {options.cutoff_hz!r}, expected below the Nyquist frequency {0.5 / ts!r} Hz"
        )
    b, a = scipy.signal.butter(options.filter_order, wn)
    return scipy.signal.filtfilt(b, a, q)


def filtered_derivatives(q: np.ndarray, ts: float, options: IdentificationOptions) -> tuple[np.ndarray, np.ndarray]:
    """Zero-phase Butterworth + central differences: (q', q'') estimates at the samples."""
    qf = lowpass(q, ts, options)
    dq = np.gradient(qf, ts)
    ddq = np.gradient(dq, ts)
    return dq, ddq
