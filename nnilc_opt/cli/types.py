"""Argument types of ``nnilc-opt``: each checks its value before any work is done and says what it expected."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

__all__ = ["output_dir", "seed", "duration_s", "horizon", "jobs", "positive_int"]


def output_dir(text: str) -> str:
    """Argument type of an output directory: it exists as a directory or can be created, and is writable.

    Checked before any work is done, without creating anything: the path must not be an existing
    file, no component of it may be a file, and the nearest existing ancestor must be a writable
    directory.
    """
    if not text:
        raise argparse.ArgumentTypeError("expected a directory path, got ''")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} exists and is not a directory")
    anc = p
    while not anc.exists():
        if anc.parent == anc:
            break
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: the path component {str(anc)!r} is a file, not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        what = "is not writable" if anc == p else f"cannot be created: {str(anc)!r} is not writable"
        raise argparse.ArgumentTypeError(f"{text!r} {what}")
    return text


def seed(text: str) -> int:
    """Argument type of a seed: an integer in [0, 2**32)."""
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 4294967295], got {text!r}") from None
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 4294967295], got {text!r}")
    return v


def duration_s(text: str) -> float:
    """Argument type of a trial duration in s: finite, > 0, at most the configuration's limit."""
    from ..config import N_MAX

    hi = N_MAX * 1e-3
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and 0 < v <= hi):
        raise argparse.ArgumentTypeError(f"expected a number of seconds in (0, {hi:g}] (at most {N_MAX} samples at "
                                         f"1 kHz), got {text!r}")
    return v


def horizon(text: str) -> int:
    """Argument type of ``check --N``: an integer in [2, N_MAX]."""
    from ..config import N_MAX

    try:
        v = int(text, 10)
    except ValueError:
        v = 0
    if not 2 <= v <= N_MAX:
        raise argparse.ArgumentTypeError(f"expected an integer number of samples in [2, {N_MAX}], got {text!r}")
    return v


def jobs(text: str) -> int:
    """Argument type of ``--jobs``: an integer in [1, 64]."""
    try:
        v = int(text, 10)
    except ValueError:
        v = 0
    if not 1 <= v <= 64:
        raise argparse.ArgumentTypeError(f"expected an integer in [1, 64], got {text!r}")
    return v


def positive_int(text: str) -> int:
    """Argument type of a count: an integer >= 1."""
    try:
        v = int(text, 10)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v
