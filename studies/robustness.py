"""Does plant-inversion ILC designed on the nominal model still converge on perturbed rigs?

Question: draw rigs from the uncertainty set M, C, Ks, Kt*Ka each within ±30% of nominal (seeded Monte
Carlo) with the default friction; run plant-inversion ILC (beta = 0.8, 70 Hz zero-phase Q) designed on the
nominal model for 15 trials on each. Does the MSE fall on every member, and how far?
Expected answer: convergence on every member (the stability check's robust condition holds for this
set), with a spread of final MSE.
"""

from pathlib import Path

import numpy as np

from nnilc_opt.filters import QFilter
from nnilc_opt.laws import PlantInversionILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.metrics import db_reduction
from nnilc_opt.plant import Actuator, rig_preset
from nnilc_opt.plotting import plot_mse
from nnilc_opt.signals import Reference

CLAIM = "(toolkit claim) ILC on the nominal model converges over the uncertainty set of the stability check, in simulation."
REL = 0.3


def main(out: Path, quick: bool = False) -> dict:
    nominal = rig_preset(friction="default")
    n, trials, dur = (4, 6, 3.0) if quick else (16, 15, 6.0)
    rng = np.random.default_rng(2024)
    law = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, nominal.ts))
    sched = Schedule.single(Reference(frequency_hz=0.5, duration_s=dur), trials)
    a0 = nominal.actuator
    members, series = [], {}
    for i in range(n):
        f = 1.0 + REL * rng.uniform(-1, 1, size=4)
        act = Actuator(M=a0.M * f[0], C=a0.C * f[1], Ks=a0.Ks * f[2], gain=a0.gain * f[3])
        c = run_campaign(law, nominal, SimulatedPlant(nominal.with_(actuator=act)), sched)
        m = c.series("mse_mm2")
        members.append({"factors": {"M": f[0], "C": f[1], "Ks": f[2], "gain": f[3]}, "first_mse_mm2": m[0],
                        "final_mse_mm2": m[-1], "reduction_dB": db_reduction(m[0], m[-1]),
                        "monotonic": bool(all(b <= a * 1.05 for a, b in zip(m, m[1:])))})
        series[f"member {i}"] = m
    fig = plot_mse(series, Path(out) / "robustness.png", title=f"Plant inversion on {n} perturbed rigs (±{100 * REL:.0f}%)")
    red = [x["reduction_dB"] for x in members]
    worst = members[int(np.argmin(red))]
    ok = min(red) >= 10
    summary = (f"{n} rigs with M, C, Ks, Kt*Ka within ±{100 * REL:.0f}%: MSE reduction after {trials - 1} trials "
               f"min {min(red):.1f} dB, median {np.median(red):.1f} dB, max {max(red):.1f} dB; monotonic on "
               f"{sum(x['monotonic'] for x in members)}/{n}; worst member factors "
               + ", ".join(f"{k} {v:.2f}" for k, v in worst["factors"].items()) + ".")
    return {"name": "robustness", "claim": CLAIM, "reproduced": bool(ok), "summary": summary, "figures": [fig.name],
            "metrics": {"members": members, "relative_bound": REL}, "deviations": []}


if __name__ == "__main__":
    from studies._cli import run_module

    run_module(main)
