"""Checks of the *requested* actuator command (what a law asks for, before the amplifier's saturation).

The simulator clips the applied command to the rig's limits itself, so a test of the applied command
cannot fail; these checks look at the request (``Trial.v``), which is what a law is responsible for.
"""

from __future__ import annotations

import numpy as np


def requested_violations(campaign, v_min: float, v_max: float, tol_V: float = 0.0, first: int = 1) -> list[tuple]:
    """``(trial, max excess V)`` of every trial from index ``first`` on whose requested command leaves
    ``[v_min - tol_V, v_max + tol_V]``; empty when every request is within the limits."""
    out = []
    for rec in campaign.records[first:]:
        v = np.asarray(rec.trial.v, dtype=float)
        excess = float(np.max(np.maximum(v - v_max, v_min - v)))
        if not np.all(np.isfinite(v)) or excess > tol_V:
            out.append((rec.j, excess))
    return out
