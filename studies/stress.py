"""Does constrained NOILC keep the *requested* command within binding limits where plant inversion does not?

Question: on the voice-coil rig with LuGre friction, on tasks where the limits bind (85 mm at 1 Hz
with the rig's +-1.5 V, and 25 mm at 1 Hz with the amplifier limited to +-0.8 V), what
is the largest requested command per trial, the MSE and the status of each trial for plant inversion
and for constrained NOILC?
Then a reference change under the same binding limit (85 mm at 1 Hz, then 70 mm at 0.8 Hz), started
three ways: the kept learned signal (conventional), the linear part u_l, and u_l + NN (the Fig. 10
network, far outside its 20 mm training domain here, so its default blend policy leans on u_l): is every
seeded first trial within the limits and the stroke (the session projects seeds through the lifted model),
for both laws, and does constrained NOILC stay within the limits on every trial after the first?
Expected answer: plant inversion requests beyond the limit within its first updates (the amplifier
saturates); constrained NOILC keeps the requested command within the limits on every trial after the
first (feedback alone), lowers the MSE on every binding task, and every status says what happened; every
seeded trial is within the limits and the stroke for both laws.
"""

from pathlib import Path

from nnilc_opt.filters import QFilter
from nnilc_opt.laws import ConstrainedNormOptimalILC, PlantInversionILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import rig_preset
from nnilc_opt.plotting import plot_mse
from nnilc_opt.signals import Reference

CLAIM = "(toolkit check) constrained NOILC keeps the requested command within binding limits; plant inversion does not."
TOL_V = 0.02  # the constrained law's limit_tol_V


def main(out: Path, quick: bool = False, cache=None) -> dict:
    n, dur = (4, 1.0) if quick else (12, 1.5)
    base = rig_preset("voice-coil", friction="default")
    tasks = {
        "85mm-1Hz-1.5V": (base, Reference(frequency_hz=1.0, amplitude_mm=85.0, duration_s=dur)),
        "25mm-1Hz-0.8V": (base.with_(v_min=-0.8, v_max=0.8), Reference(frequency_hz=1.0, amplitude_mm=25.0, duration_s=dur)),
    }
    laws = {"plant-inversion": PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, base.ts)),
            "constrained-noilc": ConstrainedNormOptimalILC()}
    table, series, ok = {}, {}, True
    for tname, (rig, ref) in tasks.items():
        for lname, law in laws.items():
            c = run_campaign(law, rig, SimulatedPlant(rig), Schedule.single(ref, n))
            key = f"{lname} {tname}"
            vmax = [float(x) for x in c.series("max_abs_command_V")]
            mse = [float(x) for x in c.series("mse_mm2")]
            series[key] = mse
            within = all(v <= rig.v_max + TOL_V for v in vmax[1:])
            table[key] = {"max_requested_V": vmax, "mse_mm2": mse, "status": c.series("status"),
                          "limit_V": rig.v_max, "within_after_first": within,
                          "saturated_fraction_max": max(float(x) for x in c.series("saturated_fraction"))}
            if lname == "constrained-noilc":
                ok &= within and mse[-1] < mse[0]
            else:
                ok &= not within
    change, ok_change = _reference_change(base, laws, n, dur, quick, cache)
    ok &= ok_change
    fig = plot_mse(series, Path(out) / "stress.png", title="Binding limits: plant inversion vs constrained NOILC")
    lines = ["| law, task | limit [V] | max requested command per trial [V] | MSE first -> last [mm²] | statuses |",
             "|---|---|---|---|---|"]
    for k, r in table.items():
        st = sorted(set(r["status"]))
        lines.append(f"| {k} | {r['limit_V']:.1f} | {', '.join(f'{v:.2f}' for v in r['max_requested_V'])} | "
                     f"{r['mse_mm2'][0]:.3g} -> {r['mse_mm2'][-1]:.3g} | {', '.join(st)} |")
    lines += ["", "Reference change 85 mm 1 Hz -> 70 mm 0.8 Hz at ±1.5 V (trial after the change = the seeded one):", "",
              "| law, start of the new reference | max requested command, trial after the change [V] | largest "
              "request after the first trial [V] | max position, trial after the change [mm] | MSE there [mm²] |",
              "|---|---|---|---|---|"]
    for k, r in change.items():
        lines.append(f"| {k} | {r['first_after_change_V']:.2f} | {r['max_after_first_V']:.2f} | "
                     f"{r['first_after_change_max_mm']:.1f} | {r['first_after_change_mse_mm2']:.3g} |")
    summary = "\n\n" + "\n".join(lines) + (
        f"\n\nConstrained NOILC within the limits (+{TOL_V} V) after the first trial on every task and start, every "
        f"seeded trial of both laws within the limits and the stroke, plant inversion beyond the limits: {ok}.")
    return {"name": "stress", "claim": CLAIM, "reproduced": None, "summary": summary,
            "figures": [fig.name], "metrics": {"table": table, "reference_change": change},
            "deviations": [] if ok else ["the expected answer did not hold in this run (see the table)"]}


def _reference_change(rig, laws, n, dur, quick, cache):
    """Both laws through 85 mm 1 Hz -> 70 mm 0.8 Hz, the new reference started from the kept signal, u_l,
    or u_l + NN; per run the request and position of the trial after the change and the largest request
    after the first trial."""
    from nnilc_opt.config import load_config
    from nnilc_opt.nn import NNSeeder
    from nnilc_opt.nn.workflow import parse_nn
    from nnilc_opt.resources import example_path

    from ._nn import effort_model

    cfg = load_config(example_path("multi_task_nn.toml"))  # the Fig. 10 network (shared with fig10)
    if quick:
        cfg = cfg.with_(schedule=Schedule(tuple((Reference(frequency_hz=f, duration_s=3.0), 4) for f in (0.6, 0.7, 0.8))),
                        raw={**cfg.raw, "nn": {**cfg.raw["nn"], "train_frequencies_hz": {"start": 0.5, "stop": 0.9, "count": 6},
                                                "epochs": 20, "train_trials": 8}})
    model, _ = effort_model(cfg, parse_nn(cfg), cache)
    sched = Schedule(((Reference(frequency_hz=1.0, amplitude_mm=85.0, duration_s=dur), n),
                      (Reference(frequency_hz=0.8, amplitude_mm=70.0, duration_s=dur), n)))
    stroke = rig.sensor.stroke_mm / 2
    out, ok = {}, True
    for lname, law in laws.items():
        for start, seeder in (("kept", None), ("u_l", NNSeeder(rig, None, "linear")),
                              ("u_l + NN", NNSeeder(rig, model, "linear+nn"))):
            c = run_campaign(law, rig, SimulatedPlant(rig), sched, seeder=seeder)
            vmax = [float(x) for x in c.series("max_abs_command_V")]
            first = c.records[n].trial
            row = {"max_requested_V": vmax, "mse_mm2": [float(x) for x in c.series("mse_mm2")],
                   "status": c.series("status"), "first_after_change_V": vmax[n],
                   "max_after_first_V": max(vmax[1:]), "first_after_change_max_mm": float(abs(first.y_true).max()),
                   "first_after_change_mse_mm2": float(first.mse_mm2), "seeded": bool(c.records[n].seeded)}
            out[f"{lname}, {start}"] = row
            if seeder is not None:  # a seeded trial: within the limits and the stroke, whatever the law
                ok &= row["seeded"] and vmax[n] <= rig.v_max + TOL_V and row["first_after_change_max_mm"] <= stroke
            if lname == "constrained-noilc":
                ok &= row["max_after_first_V"] <= rig.v_max + TOL_V
    return out, ok


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
