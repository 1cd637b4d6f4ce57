"""Paper Fig. 9: does ILC converge across several reference frequencies (0.6, 0.7, 0.8, 0.9 Hz)?

Question: for each of four 20 mm sines, started from zero, how does the MSE evolve over the trials of
plant-inversion ILC on the default rig?
Expected answer: monotonic decrease by well over 20 dB for each reference; higher frequencies start
from a larger PI-only error.
"""

from pathlib import Path

from nnilc_opt.config import load_config
from nnilc_opt.loop import Schedule
from nnilc_opt.metrics import db_reduction
from nnilc_opt.plotting import plot_mse
from nnilc_opt.resources import example_path
from nnilc_opt.run import run_variant
from nnilc_opt.signals import Reference

CLAIM = "ILC performance across multiple reference commands (MSE evolution for 0.6, 0.7, 0.8, 0.9 Hz)."


def main(out: Path, quick: bool = False, cache=None) -> dict:
    base = load_config(example_path("paper_single_task.toml"))
    trials, dur = (6, 3.0) if quick else (20, 6.0)
    series, metrics = {}, {}
    for f in (0.6, 0.7, 0.8, 0.9):
        cfg = base.with_(schedule=Schedule.single(Reference(frequency_hz=f, duration_s=dur), trials))
        c = run_variant(cfg, cfg.variants[0])
        series[f"{f} Hz"] = c.series("mse_mm2")
        metrics[f"{f}Hz"] = {**c.metrics(), "reduction_dB": db_reduction(series[f"{f} Hz"][0], series[f"{f} Hz"][-1])}
    fig = plot_mse(series, Path(out) / "fig9_frequencies.png", title="Fig. 9: MSE per trial, plant-inversion ILC")
    red = {k: v["reduction_dB"] for k, v in metrics.items()}
    mono = all(all(b <= a * 1.05 for a, b in zip(m, m[1:])) for m in series.values())
    ok = all(x >= 20 for x in red.values()) and mono
    summary = ", ".join(f"{k}: {series[k][0]:.3g} -> {series[k][-1]:.3g} mm² ({red[k.replace(' ', '')]:.1f} dB)" for k in series)
    return {"name": "fig9", "claim": CLAIM, "reproduced": bool(ok),
            "summary": summary + f"; monotonic (within 5%): {mono}.", "figures": [fig.name], "metrics": metrics,
            "deviations": ["The paper does not state its figures' MSE values; we compare shapes (monotonic, > 20 dB)."]}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
