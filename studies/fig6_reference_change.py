"""Paper Fig. 6: what happens to the MSE when the reference changes (0.5 -> 0.6 Hz after 10 trials)?

Question: does the converged effort of 0.5 Hz become suboptimal for 0.6 Hz, so that the MSE jumps at
the change and ILC needs more trials to recover?
Expected answer: yes, for plant inversion and constrained NOILC alike.
"""

from pathlib import Path

from nnilc_opt.config import load_config
from nnilc_opt.loop import Schedule
from nnilc_opt.plotting import plot_mse
from nnilc_opt.resources import example_path
from nnilc_opt.run import run_variant
from nnilc_opt.signals import Reference

CLAIM = "Changing the reference 0.5 -> 0.6 Hz after 10 iterations raises the MSE; more iterations are needed to adapt."


def main(out: Path, quick: bool = False, cache=None) -> dict:
    cfg = load_config(example_path("reference_change.toml"))
    n = 10
    if quick:
        n = 4
        cfg = cfg.with_(schedule=Schedule(((Reference(frequency_hz=0.5, duration_s=3.0), n),
                                          (Reference(frequency_hz=0.6, duration_s=3.0), n))))
    res = {v.name: run_variant(cfg, v) for v in cfg.variants}
    series = {k: c.series("mse_mm2") for k, c in res.items()}
    fig = plot_mse(series, Path(out) / "fig6_reference_change.png", changes=[n],
                   title="Fig. 6: MSE when the reference changes 0.5 -> 0.6 Hz")
    rows, ok = [], True
    for k, m in series.items():
        jump = m[n] / m[n - 1]
        rec = m[-1] / m[n]
        ok &= jump > 10 and rec < 0.1
        rows.append(f"{k}: MSE {m[n - 1]:.3g} -> {m[n]:.3g} mm² at the change ({jump:.0f}x), {m[-1]:.3g} mm² {n - 1} trials later")
    return {"name": "fig6", "claim": CLAIM, "reproduced": bool(ok), "summary": "; ".join(rows) + ".",
            "figures": [fig.name], "metrics": {k: c.metrics() for k, c in res.items()}, "deviations": []}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
