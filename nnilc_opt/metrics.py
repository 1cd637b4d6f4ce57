"""Scalar figures of merit quoted by the studies and the report."""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["trials_to_threshold", "reversal_dwell_s", "db_reduction", "first_after_changes"]


def trials_to_threshold(mse: Sequence[float], threshold: float, start: int = 0) -> int | None:
    """Number of trials after ``start`` until the MSE first falls to ``threshold`` (0 = already there)."""
    for i, m in enumerate(mse[start:]):
        if m <= threshold:
            return i
    return None


def reversal_dwell_s(y: np.ndarray, r: np.ndarray, ts: float, v_stick_mm_s: float = 1.0) -> float:
    """Mean time per reference reversal during which the output is stuck (|ẏ| < v_stick).

    A flat spot at a velocity reversal (stiction, paper Fig. 7) shows as a long dwell;
    a frictionless loop passes through zero velocity in a few samples.
    """
    vy = np.gradient(y, ts)
    vr = np.gradient(r, ts)
    s = np.sign(vr)
    # carry the last nonzero sign over exact zeros (a sampled peak), so a reversal counts once
    for k in range(1, s.size):
        if s[k] == 0:
            s[k] = s[k - 1]
    reversals = np.flatnonzero(s[1:] * s[:-1] < 0)
    if reversals.size == 0:
        return 0.0
    stuck = np.abs(vy) < v_stick_mm_s
    # count stuck samples within a window of half the spacing of the reversals around each
    gaps = np.diff(reversals)
    half = int(np.median(gaps) // 2) if gaps.size else len(y) // 4
    tot = 0
    for k in reversals:
        a, b = max(0, k - half // 2), min(len(y), k + half)
        tot += int(np.sum(stuck[a:b]))
    return float(tot * ts / reversals.size)


def db_reduction(before: float, after: float) -> float:
    """10 log10(before / after)."""
    return float(10 * np.log10(before / after))


def first_after_changes(mse: Sequence[float], changes: Sequence[int]) -> list[float]:
    """MSE of the first trial after each reference change."""
    return [float(mse[c]) for c in changes]
