"""Figures. They read results; they compute nothing new.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot), so plotting never
changes matplotlib's global state or backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

__all__ = ["plot_trial", "plot_mse", "plot_outputs"]


def _figure(**kw):
    from matplotlib.figure import Figure

    return Figure(**kw)


def _save(fig, ax, path, title: str) -> Path:
    if title:
        ax.set_title(title)
    fig.tight_layout()
    from .atomic import save_figure

    return save_figure(fig, path, dpi=110)


def plot_trial(trial, path: str | Path, title: str = "", ts: float = 1e-3,
               limits: tuple[float, float] = (-1.5, 1.5)) -> Path:
    """Reference, measured output, error and command of one trial."""
    t = np.arange(trial.N) * ts
    fig = _figure(figsize=(8, 7))
    ax = fig.subplots(3, 1, sharex=True)
    ax[0].plot(t, trial.r, "k--", lw=1.2, label="reference r")
    ax[0].plot(t, trial.y_true, "C0", lw=1.0, label="position y")
    ax[0].set_ylabel("position [mm]")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, trial.e_true, "C3", lw=0.8)
    ax[1].set_ylabel("error r - y [mm]")
    ax[2].plot(t, trial.v, "C2", lw=0.8, label="requested command")
    ax[2].axhline(limits[1], color="k", lw=0.6, ls=":")
    ax[2].axhline(limits[0], color="k", lw=0.6, ls=":", label=f"limits [{limits[0]:g}, {limits[1]:g}] V")
    ax[2].set_ylabel("command [V]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(loc="upper right")
    return _save(fig, ax[0], path, title)


def plot_outputs(r, outputs: Mapping[str, np.ndarray], path: str | Path, title: str = "", ts: float = 1e-3,
                 window: tuple[float, float] | None = None) -> Path:
    """Reference (dashed black) and several outputs on one axis (paper Figs. 5 and 7)."""
    t = np.arange(len(r)) * ts
    m = slice(None) if window is None else (t >= window[0]) & (t <= window[1])
    fig = _figure(figsize=(8, 4))
    ax = fig.subplots()
    ax.plot(t[m], np.asarray(r)[m], "k--", lw=1.4, label="reference")
    for i, (name, y) in enumerate(outputs.items()):
        ax.plot(t[m], np.asarray(y)[m], color=["C0", "C3", "C2", "C1"][i % 4], lw=1.0, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position [mm]")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, ax, path, title)


def plot_mse(series: Mapping[str, Sequence[float]], path: str | Path, title: str = "",
             changes: Sequence[int] = ()) -> Path:
    """MSE against trial (log scale), one line per variant; vertical lines at reference changes."""
    fig = _figure(figsize=(8, 4))
    ax = fig.subplots()
    for name, m in series.items():
        ax.semilogy(np.arange(1, len(m) + 1), m, marker="o", ms=3, label=name)
    for c in changes:
        ax.axvline(c + 0.5, color="k", lw=0.6, ls=":")
    ax.set_xlabel("trial")
    ax.set_ylabel("MSE [mm²]")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    return _save(fig, ax, path, title)
