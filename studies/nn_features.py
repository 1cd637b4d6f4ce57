"""Which inputs and which third-layer activation should the effort network use?

Question: the paper feeds the network the reference's position and velocity and names ReLU for the
first two hidden layers only. On the Fig. 10 task (plant-inversion ILC, default rig), with the same
converged efforts of 30 training references (the Fig. 10 ``[nn]`` table: the default below *is* the
Fig. 10 network; the four train in lock-step), compare the first-trial MSE of NN-seeded trials on the
Fig. 10 references (0.6/0.7/0.8 Hz, 20 mm) and on unseen ones (0.65/0.75/0.85 Hz, 15 mm) for:
position + velocity (ReLU third layer, our default), the same with a linear third layer, and the
documented extra features (+ smoothed sign of velocity, + acceleration).
Expected answer (the paper's choice): position + velocity suffice; the extras change little.
"""

from pathlib import Path

import numpy as np

from nnilc_opt.config import build_law
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.nn import NNSeeder
from nnilc_opt.nn.workflow import parse_nn
from nnilc_opt.signals import Reference

from ._nn import FEATURE_VARIANTS, effort_group, fig10_config

CLAIM = "(design choice) the network's inputs (position, velocity) and the third hidden layer's activation."

DEFAULT = "pos+vel, ReLU (default)"


def main(out: Path, quick: bool = False, cache=None) -> dict:
    cfg = fig10_config(quick)  # the Fig. 10 [nn] table: its network is the default
    dur = 3.0 if quick else 6.0
    spec = parse_nn(cfg)
    # the Fig. 10 network and its variants, trained in lock-step on the same converged efforts
    models, _ = effort_group(cfg, spec, cache)
    rig, law = cfg.model, build_law(spec.train_law, cfg.model.ts, "nn.train_law")
    tests = {
        "fig10": Schedule(tuple((Reference(frequency_hz=f, duration_s=dur), 1) for f in (0.6, 0.7, 0.8))),
        "unseen": Schedule(tuple((Reference(frequency_hz=f, amplitude_mm=15.0, duration_s=dur), 1) for f in (0.65, 0.75, 0.85))),
    }
    table = {}
    for name, model in zip([DEFAULT, *FEATURE_VARIANTS], models):
        row = {"final_training_loss": getattr(model.training.runs[-1], "final_loss", None)}
        for tname, sched in tests.items():
            c = run_campaign(law, rig, SimulatedPlant(cfg.plant), sched, seeder=NNSeeder(rig, model, "linear+nn"))
            row[f"first_trial_mse_{tname}"] = [float(x) for x in c.series("mse_mm2")]
        table[name] = row
    lines = ["| network | first-trial MSE, Fig. 10 refs [mm²] | first-trial MSE, unseen refs [mm²] |", "|---|---|---|"]
    for k, r in table.items():
        f = ", ".join(f"{x:.3g}" for x in r["first_trial_mse_fig10"])
        u = ", ".join(f"{x:.3g}" for x in r["first_trial_mse_unseen"])
        lines.append(f"| {k} | {f} | {u} |")
    mean = {k: float(np.mean(r["first_trial_mse_fig10"] + r["first_trial_mse_unseen"])) for k, r in table.items()}
    best = min(mean, key=mean.get)
    summary = "\n\n" + "\n".join(lines) + f"\n\nLowest mean first-trial MSE: {best} ({mean[best]:.3g} mm²; default {mean[DEFAULT]:.3g} mm²)."
    return {"name": "nn_features", "claim": CLAIM, "reproduced": None, "summary": summary, "figures": [],
            "metrics": {"table": table, "mean_first_trial_mse_mm2": mean}, "deviations": []}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
