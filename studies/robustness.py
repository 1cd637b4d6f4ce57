"""Does plant-inversion ILC designed on the nominal model converge over the stability check's
uncertainty set, in simulation, as the check predicts?

Question: the stability check's Monte-Carlo uncertainty set (M, C, Ks, Kt*Ka each within ±30% of
nominal, seeded) gives, for each member, the frequency-domain contraction sup|Q(1 - LG)| of plant-inversion ILC (beta = 0.8,
70 Hz zero-phase Q) designed on the nominal model. Running the same law for 15 trials on each member
with the nonlinear simulator (default LuGre friction), does the MSE fall on every member, and do the
members the check calls monotonic (sup |Q(1 - LG)| < 1) behave monotonically?
Expected answer: yes on every member; the check's norms order the members' convergence.
"""

from pathlib import Path

import numpy as np

from nnilc_opt.filters import QFilter
from nnilc_opt.laws import PlantInversionILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.metrics import db_reduction
from nnilc_opt.plant import rig_preset
from nnilc_opt.plotting import plot_mse
from nnilc_opt.signals import Reference
from nnilc_opt.stability import UncertaintySet, check

CLAIM = "(toolkit claim) ILC on the nominal model converges over the stability check's uncertainty set, in simulation."
REL = 0.3


def main(out: Path, quick: bool = False, cache=None) -> dict:
    nominal = rig_preset(friction="default")
    n, trials, dur = (4, 6, 3.0) if quick else (16, 15, 6.0)
    law = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, nominal.ts))
    unc = UncertaintySet(M=REL, C=REL, Ks=REL, gain=REL, max_delay=0, method="montecarlo", n=n, seed=2024,
                         include_nominal=False)
    report = check(nominal, law, int(round(dur / nominal.ts)), uncertainty=unc)
    sched = Schedule.single(Reference(frequency_hz=0.5, duration_s=dur), trials)
    members, series = [], {}
    for i, (mem, pred) in enumerate(zip(unc.members(nominal), report.robust.members)):
        c = run_campaign(law, nominal, SimulatedPlant(mem.rig), sched)
        m = c.series("mse_mm2")
        members.append({"params": {k: pred[k] for k in ("dM", "dC", "dKs", "dgain")},
                        "predicted_frequency_sup": pred["frequency_sup"],
                        "predicted_lifted_norm": pred.get("lifted_norm"), "first_mse_mm2": m[0], "final_mse_mm2": m[-1],
                        "reduction_dB": db_reduction(m[0], m[-1]),
                        "monotonic": bool(all(b <= a * 1.05 for a, b in zip(m, m[1:])))})
        series[f"member {i} (sup|Q(1-LG)| {pred['frequency_sup']:.2f})"] = m
    fig = plot_mse(series, Path(out) / "robustness.png", title=f"Plant inversion on {n} perturbed rigs (±{100 * REL:.0f}%)")
    red = np.array([x["reduction_dB"] for x in members])
    # every member has the pointwise frequency condition; the lifted norm is evaluated on the worst ones
    norms = np.array([x["predicted_frequency_sup"] for x in members], dtype=float)
    pred_mono = norms < 1
    sim_mono = np.array([x["monotonic"] for x in members])
    agree = int(np.sum(~pred_mono | sim_mono))  # a member called monotonic must behave monotonically
    corr = float(np.corrcoef(norms, red)[0, 1]) if n > 2 else float("nan")
    ok = red.min() >= 10 and agree == n
    summary = (f"{n} members (M, C, Ks, Kt*Ka within ±{100 * REL:.0f}%, the check's seeded Monte-Carlo set): the check "
               f"gives sup|Q(1-LG)| from {norms.min():.3f} to {norms.max():.3f} (worst lifted norm "
               f"{report.robust.worst_lifted_norm:.3f}); in simulation the MSE falls by {red.min():.1f} to {red.max():.1f} dB "
               f"(median {np.median(red):.1f}) in {trials - 1} trials, monotonic (within 5%) on {int(sim_mono.sum())}/{n}; "
               f"every member the check calls monotonic is monotonic in simulation: {agree == n}; correlation of "
               f"sup|Q(1-LG)| with the dB reduction {corr:.2f}.")
    return {"name": "robustness", "claim": CLAIM, "reproduced": bool(ok), "summary": summary, "figures": [fig.name],
            "metrics": {"members": members, "relative_bound": REL, "check": report.to_json_dict()},
            "deviations": ["The simulator has no unmodelled delay; the check's delay robustness is in its own report "
                           "(docs/stability.md)."]}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
