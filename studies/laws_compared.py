"""Which ILC law does best on the multi-task scenario, with and without NN seeding?

Question: on the default rig with the paper's Fig. 10 schedule (0.6 -> 0.7 -> 0.8 Hz, 10 trials each),
compare plant inversion, NOILC (Riccati), constrained NOILC, P-type and gradient ILC, each conventional
(keep the last learned signal) and NN-seeded (u_l + NN at each change): final MSE, mean first-trial MSE
after the changes, trials to reach 0.05 mm² after each change, max |requested command|, saturated
fraction, and compute time per update.
Expected answer: the model-based laws (plant inversion, NOILC, constrained NOILC) converge fastest;
constrained NOILC is the only one that keeps the requested command within +-1.5 V; NN seeding helps
every law at the changes.
"""

from pathlib import Path

import numpy as np

from nnilc_opt.nn import NNSeeder
from nnilc_opt.filters import QFilter
from nnilc_opt.laws import ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PDTypeILC, PlantInversionILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.metrics import trials_to_threshold
from nnilc_opt.nn.workflow import parse_nn
from nnilc_opt.plotting import plot_mse
from nnilc_opt.signals import Reference

from ._nn import effort_model as shared_effort_model
from ._nn import fig10_config

CLAIM = "(toolkit comparison) plant inversion vs NOILC vs constrained NOILC vs P-type vs gradient ILC, with and without NN seeding."
THRESHOLD = 0.05


def main(out: Path, quick: bool = False, cache=None) -> dict:
    n, dur = (4, 3.0) if quick else (10, 6.0)
    cfg = fig10_config(quick, Schedule(tuple((Reference(frequency_hz=f, duration_s=dur), n) for f in (0.6, 0.7, 0.8))))
    effort_model, _ = shared_effort_model(cfg, parse_nn(cfg), cache)
    rig = cfg.model
    q70 = QFilter.butterworth(4, 70.0, rig.ts)
    laws = {
        "plant-inversion": PlantInversionILC(beta=0.8, q=q70),
        "noilc": NormOptimalILC(we=1.0, wdu=1e-4),
        "constrained-noilc": ConstrainedNormOptimalILC(we=1.0, wdu=1e-4),
        "p-type": PDTypeILC(kp=0.5, q=QFilter.butterworth(2, 5.0, rig.ts)),
        "gradient": GradientILC(gamma=1.0),
    }
    changes = [n, 2 * n]
    table, series = {}, {}
    for name, law in laws.items():
        for seeded in (False, True):
            seeder = NNSeeder(rig, effort_model, "linear+nn") if seeded else None
            c = run_campaign(law, rig, SimulatedPlant(cfg.plant), cfg.schedule, seeder=seeder)
            m = c.series("mse_mm2")
            key = f"{name}{' +NN' if seeded else ''}"
            series[key] = m
            upd = [t for t in c.series("update_time_s")]
            table[key] = {
                "final_mse_mm2": m[-1],
                "first_after_change_mse_mm2": float(np.mean([m[k] for k in changes])),
                "trials_to_threshold": [trials_to_threshold(m[k:k + n], THRESHOLD) for k in [0] + changes],
                "max_abs_command_V": max(c.series("max_abs_command_V")),
                "saturated_fraction": max(c.series("saturated_fraction")),
                "update_time_ms": 1e3 * float(np.median(upd)),
                "prepare_time_s": c.meta["prepare_time_s"],
            }
    fig = plot_mse({k: v for k, v in series.items() if not k.endswith("+NN")}, Path(out) / "laws_conventional.png",
                   changes=changes, title="Laws compared, conventional (0.6 -> 0.7 -> 0.8 Hz)")
    fig2 = plot_mse({k: v for k, v in series.items() if k.endswith("+NN")}, Path(out) / "laws_nn.png",
                    changes=changes, title="Laws compared, NN-seeded")
    lines = ["| law | final MSE [mm²] | first trial after a change [mm²] | trials to 0.05 mm² (per segment) | max abs v [V] | saturated fraction | update [ms] |",
             "|---|---|---|---|---|---|---|"]
    for k, r in table.items():
        lines.append(f"| {k} | {r['final_mse_mm2']:.3g} | {r['first_after_change_mse_mm2']:.3g} | {r['trials_to_threshold']} | "
                     f"{r['max_abs_command_V']:.2f} | {r['saturated_fraction']:.4f} | {r['update_time_ms']:.1f} |")
    within = [k for k, r in table.items() if r["max_abs_command_V"] <= 1.5]
    nn_helps = all(table[f"{k} +NN"]["first_after_change_mse_mm2"] < table[k]["first_after_change_mse_mm2"] for k in laws)
    summary = ("\n\n" + "\n".join(lines) + f"\n\nRequested command within ±1.5 V on every trial: {', '.join(within) or 'none'}. "
               f"NN seeding lowers the first-trial MSE after the changes for every law: {nn_helps}.")
    return {"name": "laws", "claim": CLAIM, "reproduced": None, "summary": summary, "figures": [fig.name, fig2.name],
            "metrics": {"table": table, "mse_mm2": series}, "deviations": []}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
