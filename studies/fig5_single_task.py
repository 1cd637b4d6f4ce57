"""Paper Fig. 5: does plant-inversion ILC compensate friction on a single task?

Question: with plant-inversion ILC (paper Eq. 5, beta = 0.8, 70 Hz zero-phase Butterworth Q) on the
default rig, 20 mm 0.5 Hz sine, how much does the MSE fall in 20 trials, and does the output follow
the reference where PI alone shows friction effects?
Expected answer: yes; at least 20 dB below the PI-only MSE after 20 trials.
"""

from pathlib import Path

from nnilc_opt.config import load_config
from nnilc_opt.loop import Schedule
from nnilc_opt.metrics import db_reduction
from nnilc_opt.plotting import plot_mse, plot_outputs
from nnilc_opt.resources import example_path
from nnilc_opt.run import run_variant
from nnilc_opt.signals import Reference

CLAIM = "ILC effectively compensates for friction effects in a single task (0.5 Hz, 20 trials)."


def main(out: Path, quick: bool = False, cache=None) -> dict:
    cfg = load_config(example_path("paper_single_task.toml"))
    if quick:
        cfg = cfg.with_(schedule=Schedule.single(Reference(frequency_hz=0.5, duration_s=3.0), 8))
    camp = run_variant(cfg, cfg.variants[0])
    mse = camp.series("mse_mm2")
    first, last = camp.records[0].trial, camp.records[-1].trial
    f1 = plot_outputs(first.r, {f"with ILC (trial {camp.trials})": last.y_true, "without ILC (PI only)": first.y_true},
                      Path(out) / "fig5_single_task.png", title="Fig. 5: single task, 0.5 Hz, plant-inversion ILC")
    f2 = plot_mse({"plant inversion": mse}, Path(out) / "fig5_mse.png", title="Fig. 5: MSE per trial")
    gain = db_reduction(mse[0], mse[-1])
    ok = gain >= 20.0
    return {"name": "fig5", "claim": CLAIM, "reproduced": bool(ok),
            "summary": f"MSE {mse[0]:.3g} mm² (PI only) -> {mse[-1]:.3g} mm² after {camp.trials - 1} ILC updates: "
                       f"{gain:.1f} dB; max requested command {max(camp.series('max_abs_command_V')):.2f} V, "
                       f"saturated fraction {max(camp.series('saturated_fraction')):.3f}.",
            "figures": [f1.name, f2.name], "metrics": {**camp.metrics(), "reduction_dB": gain},
            "deviations": []}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
