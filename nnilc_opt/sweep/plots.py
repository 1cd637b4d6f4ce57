"""Plots of a sweep: the check's figure against the simulated outcome, and the worst members' MSE curves.

matplotlib's object API only (``Figure``, no pyplot): plotting changes no global state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_check_vs_simulation", "plot_worst_members"]


def _ok(table) -> list[dict]:
    return [r for r in table.to_pylist() if r["status"] == "ok"]


def plot_check_vs_simulation(table, path) -> Path | None:
    """Scatter of the check's :math:`\\|T\\|` (certified lifted norm; 1 is the monotonic-convergence
    boundary) against the simulated MSE reduction (dB), simulated-monotonic members in blue, the others in red.
    None without checked members."""
    from matplotlib.figure import Figure

    rows = [r for r in _ok(table) if r.get("check_lifted_norm") is not None]
    if not rows:
        return None
    x = np.array([r["check_lifted_norm"] for r in rows])
    y = np.array([r["sim_reduction_dB"] for r in rows])
    mono = np.array([bool(r["sim_monotonic"]) for r in rows])
    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()
    ax.scatter(x[mono], y[mono], s=9, c="tab:blue", label=f"simulated monotonic ({mono.sum()})")
    ax.scatter(x[~mono], y[~mono], s=14, c="tab:red", marker="x", label=f"not monotonic ({(~mono).sum()})")
    ax.axvline(1.0, color="k", lw=1, ls="--")
    ax.set_xlabel("check: ||Q(I - LG)|| on the member's plant (lifted norm)")
    ax.set_ylabel("simulated MSE reduction, dB")
    ax.set_title(f"{len(rows)} members: stability check vs simulated campaign")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    from ..atomic import save_figure

    return save_figure(fig, path, dpi=110)


def plot_worst_members(table, path, k: int = 8) -> Path | None:
    """MSE per trial of the ``k`` members with the smallest simulated dB reduction (log scale)."""
    from matplotlib.figure import Figure

    rows = sorted(_ok(table), key=lambda r: r["sim_reduction_dB"])[:k]
    if not rows:
        return None
    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()
    for r in rows:
        params = ", ".join(f"{c[6:]}={v:.3g}" for c, v in r.items() if c.startswith("param."))
        lab = f"#{r['member']}: {r['sim_reduction_dB']:.1f} dB" + (f" ({params})" if len(params) < 70 else "")
        ax.semilogy(np.arange(1, len(r["sim_mse_mm2"]) + 1), r["sim_mse_mm2"], marker=".", lw=1, label=lab)
    ax.set_xlabel("trial")
    ax.set_ylabel("MSE, mm²")
    ax.set_title(f"the {len(rows)} worst members (smallest MSE reduction)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6, loc="best")
    fig.tight_layout()
    from ..atomic import save_figure

    return save_figure(fig, path, dpi=110)
