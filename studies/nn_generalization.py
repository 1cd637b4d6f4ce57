"""Does NN seeding generalize, and is the default seeding never worse than the linear part or no seed?

Question: the effort network is trained on converged plant-inversion efforts (default rig, β = 0.8,
70 Hz Q) and then seeds the first trial of references it never saw: amplitudes up to 1.5x the
training range (and below it), frequencies outside the training band, and shapes never trained on
(a multi-sine, point-to-point moves with dwells). For four training designs — the paper's (30 sines
0.5-0.9 Hz at 20 mm; position, velocity), the paper's references with the acceleration as an extra
input, and a wide design (sines 0.4-1.0 Hz x 8-24 mm plus rounded triangles) with (position,
velocity) and with (position, velocity, acceleration) — compare the first-trial MSE
of: no seed, the linear part Q u_l, the paper's seed Q u_l + NN (``domain_policy="ignore"``) and
the default seed (``"blend"``: the network only where the reference's inputs lie in its training
domain, and only if the lifted prediction rule accepts it). Is the default seed never worse than
the linear part and never worse than no seed, on every held-out reference, for every design?
Which design generalizes best?
Expected answer: the paper's seed fails far outside its domain (the issue: 125 mm² at 25 mm,
worse than no seed from 22 mm on); the default seed is never worse than the linear part; a design
that spans amplitudes generalizes better than the paper's (measured: the wide design with position
and velocity is the best, the acceleration adds nothing once amplitudes vary).
"""

from pathlib import Path

import numpy as np

from nnilc_opt.atomic import save_figure
from nnilc_opt import nn
from nnilc_opt.nn import NNSeeder, law_q
from nnilc_opt.filters import QFilter
from nnilc_opt.laws import PlantInversionILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.nn.workflow import wide_training_references
from nnilc_opt.plant import rig_preset
from nnilc_opt.signals import Reference

from ._nn import efforts, trained_many

CLAIM = ("(design choice, issue: amplitude extrapolation) the default NN seeding's first trial on held-out "
         "references is never worse than the linear-part seed or no seed; which training design generalizes.")

POS_VEL = ("position", "velocity")
POS_VEL_ACC = ("position", "velocity", "acceleration")


def training_sets(dur: float, quick: bool) -> dict:
    """The training references of each design (none of them is a held-out reference)."""
    n_paper = 6 if quick else 30
    paper = tuple(Reference(frequency_hz=float(round(f, 6)), amplitude_mm=20.0, duration_s=dur)
                  for f in np.linspace(0.5, 0.9, n_paper))
    if quick:
        wide = wide_training_references(dur, (0.4, 1.0), (8.0, 24.0), ((0.5, 12.0), (0.8, 20.0)))
    else:  # the default design of an [nn] table (nnilc_opt.nn.workflow.PRESETS["default"])
        wide = wide_training_references(dur)
    return {"paper": paper, "wide": tuple(wide)}


def held_out(dur: float, quick: bool) -> tuple:
    """Held-out references: amplitude (below and up to 1.5x the range), frequency, shape."""
    refs = [Reference(frequency_hz=0.7, amplitude_mm=36.0, duration_s=dur),
            Reference(kind="multisine", components=((0.35, 10.0), (0.8, 6.0)), duration_s=dur),
            Reference(kind="p2p", amplitude_mm=20.0, move_s=0.8, dwell_s=0.7, duration_s=dur)]
    if not quick:
        refs = [Reference(frequency_hz=0.7, amplitude_mm=a, duration_s=dur) for a in (5.0, 12.0, 30.0)] + refs + [
            Reference(frequency_hz=0.3, amplitude_mm=20.0, duration_s=dur),
            Reference(frequency_hz=1.2, amplitude_mm=20.0, duration_s=dur),
            Reference(kind="p2p", amplitude_mm=30.0, move_s=0.5, dwell_s=1.0, duration_s=dur)]
    return tuple(refs)


def _first_trial(law, rig, ref, seeder=None):
    c = run_campaign(law, rig, SimulatedPlant(rig), Schedule.single(ref, 1), seed=424242, seeder=seeder)
    return float(c.records[0].mse_mm2)


def main(out: Path, quick: bool = False, cache=None, nn_seed: int = 0, designs_only: tuple | None = None) -> dict:
    from matplotlib.figure import Figure

    from nnilc_opt.nn.workflow import plot_training_curve

    rig = rig_preset(friction="default")
    law = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, rig.ts))
    q = law_q(law, rig.ts)
    dur = 3.0 if quick else 4.0
    epochs = 10 if quick else 40
    trials = 6 if quick else 12
    sets = training_sets(dur, quick)
    designs = {"paper (pos, vel)": ("paper", POS_VEL), "paper refs, pos+vel+acc": ("paper", POS_VEL_ACC),
               "wide, pos+vel": ("wide", POS_VEL), "wide, pos+vel+acc": ("wide", POS_VEL_ACC)}
    if quick:
        designs = {k: designs[k] for k in ("paper (pos, vel)", "wide, pos+vel")}
    if designs_only:
        designs = {k: designs[k] for k in designs_only}
    eff = {name: efforts(cache, law, rig, rig, refs, trials=trials, seed=7919) for name, refs in sets.items()}
    tests = held_out(dur, quick)
    train_amp = {name: max(r.amplitude_mm for r in refs) for name, refs in sets.items()}
    base = {}
    for ref in tests:
        base[ref.label] = {"zero": _first_trial(law, rig, ref, NNSeeder(rig, None, "zero")),
                           "linear": _first_trial(law, rig, ref, NNSeeder(rig, None, "linear"))}
    table, models = {}, {}
    for tset in dict.fromkeys(t for t, _ in designs.values()):  # the designs of one training set train in lock-step
        names = [d for d, (t, _) in designs.items() if t == tset]
        R = [r.samples(rig.ts) for r in sets[tset]]
        group = trained_many(cache, rig, R, eff[tset], [nn.NNSettings(features=designs[d][1], epochs=epochs, seed=nn_seed)
                                                         for d in names], q=q, labels=[r.label for r in sets[tset]])
        models.update(zip(names, group))
    for dname, (tset, feats) in designs.items():
        R = sets[tset]
        m = models[dname]
        rows = {}
        for ref in tests:
            row = dict(base[ref.label])
            for pol in ("ignore", "blend"):
                s = NNSeeder(rig, m, "linear+nn", domain_policy=pol)
                row[f"nn_{pol}"] = _first_trial(law, rig, ref, s)
                if pol == "blend":
                    row["seeding"] = {k: v for k, v in s.last_info.items()}
            rows[ref.label] = row
        ratios_lin = [r["nn_blend"] / r["linear"] for r in rows.values()]
        # the lifted prediction rule against the simulator: predicted and simulated seed/linear ratios
        pred = [r["seeding"]["seed_predicted_mse_mm2"] / r["seeding"]["seed_predicted_linear_mse_mm2"]
                for r in rows.values() if not r["seeding"]["seed_source"].startswith("linear:")]
        sim = [r["nn_blend"] / r["linear"] for r in rows.values() if not r["seeding"]["seed_source"].startswith("linear:")]
        ratios_zero = [r["nn_blend"] / r["zero"] for r in rows.values()]
        table[dname] = {
            "training_set": tset, "features": list(feats), "n_references": len(R),
            "final_loss": m.training.final_loss, "loss_curve": list(m.training.loss_curve),
            "lifted_residual_ratio": m.domain.extra["lifted_residual_ratio"], "held_out": rows,
            "max_ratio_default_over_linear": max(ratios_lin), "max_ratio_default_over_zero": max(ratios_zero),
            "geomean_ratio_default_over_linear": float(np.exp(np.mean(np.log(ratios_lin)))),
            "geomean_ratio_paper_seed_over_linear": float(np.exp(np.mean(np.log(
                [r["nn_ignore"] / r["linear"] for r in rows.values()])))),
            "rule_predicted_ratio": pred, "rule_simulated_ratio": sim,
            "never_worse": bool(max(ratios_lin) <= 1.0 + 1e-9 and max(ratios_zero) <= 1.0 + 1e-9)}
    best = min(table, key=lambda k: table[k]["geomean_ratio_default_over_linear"])
    verdict = all(t["never_worse"] for t in table.values())

    # figures: first-trial MSE per held-out reference (log), and the best design's training curve
    fig = Figure(figsize=(10, 4.2))
    ax = fig.subplots()
    labels = [r.label for r in tests]
    x = np.arange(len(labels))
    series = [("no seed", [base[l]["zero"] for l in labels]), ("linear part Q u_l", [base[l]["linear"] for l in labels])]
    for d in (next(iter(table)), best):
        series.append((f"{d}: paper seed", [table[d]["held_out"][l]["nn_ignore"] for l in labels]))
        series.append((f"{d}: default seed", [table[d]["held_out"][l]["nn_blend"] for l in labels]))
    width = 0.8 / len(series)
    for i, (name, ys) in enumerate(series):
        ax.bar(x + (i - len(series) / 2 + 0.5) * width, ys, width, label=name)
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("first-trial MSE [mm²]")
    ax.set_title("NN seeding on held-out references (first trial after the change)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    f1 = Path(out) / "nn_generalization.png"
    save_figure(fig, f1, dpi=110)
    f2 = plot_training_curve(models[best], Path(out) / "nn_training_curve.png",
                             title=f"training curve: {best} ({epochs} epochs)")

    lines = ["| design | max default/linear | max default/no seed | geo-mean default/linear | geo-mean paper seed/linear | κ "
             "| seeded refs: predicted / simulated seed/linear (geo-mean) |",
             "|---|---|---|---|---|---|---|"]
    for d, t in table.items():
        gm = (lambda v: float(np.exp(np.mean(np.log(v)))) if v else float("nan"))
        lines.append(f"| {d} | {t['max_ratio_default_over_linear']:.3g} | {t['max_ratio_default_over_zero']:.3g} | "
                     f"{t['geomean_ratio_default_over_linear']:.3g} | {t['geomean_ratio_paper_seed_over_linear']:.3g} | "
                     f"{t['lifted_residual_ratio']:.3g} | {gm(t['rule_predicted_ratio']):.3g} / "
                     f"{gm(t['rule_simulated_ratio']):.3g} ({len(t['rule_simulated_ratio'])} refs) |")
    lines += ["", "| held-out reference | no seed | linear | " + " | ".join(f"{d}: paper / default" for d in table) + " |",
              "|---|---|---|" + "---|" * len(table)]
    for l in labels:
        cells = [f"{base[l]['zero']:.3g}", f"{base[l]['linear']:.3g}"]
        for d in table:
            h = table[d]["held_out"][l]
            cells.append(f"{h['nn_ignore']:.3g} / {h['nn_blend']:.3g} ({h['seeding']['seed_source']}, "
                         f"cov {h['seeding']['seed_coverage']:.2f})")
        lines.append(f"| {l} | " + " | ".join(cells) + " |")
    summary = ("\n\n" + "\n".join(lines) + f"\n\nFirst-trial MSE [mm²]; training amplitude ranges: paper 20 mm, wide "
               f"8-{train_amp['wide']:g} mm; {epochs} epochs, {trials} trials to convergence, {dur:g} s trials. "
               f"Default seed never worse than the linear part and than no seed on every held-out reference for "
               f"every design: {verdict}. Best design (geo-mean default/linear): {best}.")
    return {"name": "nn_generalization", "claim": CLAIM, "reproduced": bool(verdict), "summary": summary,
            "figures": [f1.name, f2.name],
            "metrics": {"designs": table, "best_design": best, "held_out_no_seed_linear": base,
                        "training_references": {k: [r.label for r in v] for k, v in sets.items()},
                        "held_out_references": labels, "epochs": epochs, "duration_s": dur},
            "deviations": [f"Networks trained for {epochs} epochs on {dur:g} s trials (the paper: 100 epochs, 6 s) "
                           "to keep the study under two minutes on two shared cores."]}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
