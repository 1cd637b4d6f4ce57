"""Does constrained NOILC keep the *requested* command within binding limits where plant inversion does not?

Question: on the voice-coil rig with LuGre friction, on tasks where the limits bind (85 mm at 1 Hz
with the rig's +-1.5 V, and 25 mm at 1 Hz with the amplifier limited to +-0.8 V), what
is the largest requested command per trial, the MSE and the status of each trial for plant inversion
and for constrained NOILC?
Then reference changes under binding limits (85 mm at 1 Hz, then 70 mm at 0.8 Hz at +-1.5 V; 25 mm 1 Hz
-> 20 mm 1.2 Hz and 30 mm 0.8 Hz -> 40 mm 0.6 Hz at +-0.8 V), the new reference started from the kept
learned signal (conventional), the zero signal (feedback alone), the linear part u_l, or u_l + NN (the
Fig. 10 network; outside its 20 mm training domain its default blend policy leans on u_l): is every
seeded first trial within the limits and the stroke (the seeds are projected through the lifted model),
for both laws, how does it compare with the zero start, and does constrained NOILC stay within the
limits on every trial after the first?
Expected answer: plant inversion requests beyond the limit within its first updates (the amplifier
saturates); constrained NOILC keeps the requested command within the limits on every trial after the
first (feedback alone), lowers the MSE on every binding task, and every status says what happened; every
seeded trial is within the limits and the stroke for both laws; where the tightened limits leave too
little room for a seed, the projection falls back to the zero start rather than distort it.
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
    lines += _change_lines(change)
    seeded = [r["first_vs_zero"] for k, r in change.items() if r["seeded"]]
    summary = "\n\n" + "\n".join(lines) + (
        f"\n\nSeeded first trials after a change against the zero start: {min(seeded):.2f}x to {max(seeded):.2f}x "
        f"its MSE. Constrained NOILC within the limits (+{TOL_V} V) after the first trial on every task and start, "
        f"every seeded trial of both laws within the limits and the stroke, plant inversion beyond the limits: {ok}.")
    return {"name": "stress", "claim": CLAIM, "reproduced": None, "summary": summary,
            "figures": [fig.name], "metrics": {"table": table, "reference_change": change},
            "deviations": [] if ok else ["the expected answer did not hold in this run (see the table)"]}


#: Reference changes under binding limits: (label, command limit V, (f Hz, A mm) before, after, starts).
CHANGES = (
    ("85mm-1Hz->70mm-0.8Hz", 1.5, (1.0, 85.0), (0.8, 70.0), ("kept", "zero", "u_l", "u_l + NN")),
    ("25mm-1Hz->20mm-1.2Hz", 0.8, (1.0, 25.0), (1.2, 20.0), ("zero", "u_l", "u_l + NN")),
    ("30mm-0.8Hz->40mm-0.6Hz", 0.8, (0.8, 30.0), (0.6, 40.0), ("zero", "u_l", "u_l + NN")),
)


def _reference_change(rig, laws, n, dur, quick, cache):
    """Both laws through the reference changes of :data:`CHANGES`, the new reference started from the kept
    signal, the zero signal (feedback alone), u_l or u_l + NN; per run the request and position of the
    trial after the change, the largest request after the first trial, and the seeded first trial's MSE
    against the zero start's."""
    from nnilc_opt.nn import NNSeeder
    from nnilc_opt.nn.workflow import parse_nn

    from ._nn import effort_model, fig10_config

    # the Fig. 10 network (shared with fig10; its quick form with fig10's quick schedule)
    cfg = fig10_config(quick, Schedule(tuple((Reference(frequency_hz=f, duration_s=3.0), 4) for f in (0.6, 0.7, 0.8)))
                       if quick else None)
    model, _ = effort_model(cfg, parse_nn(cfg), cache)
    out, ok = {}, True
    for cname, limit, (f0, a0), (f1, a1), starts in CHANGES:
        crig = rig.with_(v_min=-limit, v_max=limit)
        sched = Schedule(((Reference(frequency_hz=f0, amplitude_mm=a0, duration_s=dur), n),
                          (Reference(frequency_hz=f1, amplitude_mm=a1, duration_s=dur), n)))
        stroke = crig.sensor.stroke_mm / 2
        seeders = {"kept": (None, "keep"), "zero": (None, "zero"), "u_l": (NNSeeder(crig, None, "linear"), "keep"),
                   "u_l + NN": (NNSeeder(crig, model, "linear+nn"), "keep")}
        for lname, law in laws.items():
            rows = {}
            for start in starts:
                seeder, mode = seeders[start]
                c = run_campaign(law, crig, SimulatedPlant(crig), sched, seeder=seeder, on_reference_change=mode)
                vmax = [float(x) for x in c.series("max_abs_command_V")]
                rec = c.records[n]
                first = rec.trial
                info = rec.info if isinstance(rec.info, dict) else {}
                row = {"limit_V": limit, "max_requested_V": vmax, "mse_mm2": [float(x) for x in c.series("mse_mm2")],
                       "status": c.series("status"), "first_after_change_V": vmax[n],
                       "max_after_first_V": max(vmax[1:]), "first_after_change_max_mm": float(abs(first.y_true).max()),
                       "first_after_change_mse_mm2": float(first.mse_mm2), "seeded": bool(rec.seeded),
                       "start_status": str(info.get("seed_status", info.get("seed_projection", ""))),
                       "seed_source": str(info.get("seed_source", ""))}
                rows[start] = row
                if seeder is not None:  # a seeded trial: within the limits and the stroke, whatever the law
                    ok &= row["seeded"] and vmax[n] <= limit + TOL_V and row["first_after_change_max_mm"] <= stroke
                if lname == "constrained-noilc":
                    ok &= row["max_after_first_V"] <= limit + TOL_V
            zero = rows["zero"]["first_after_change_mse_mm2"]
            for start, row in rows.items():
                row["first_vs_zero"] = row["first_after_change_mse_mm2"] / zero
                out[f"{lname}, {cname}, {start}"] = row
    return out, ok


def _change_lines(change: dict) -> list[str]:
    """The reference-change table of the report."""
    lines = ["", "Reference changes under binding limits (the trial after the change is the first on the new reference; "
             "its MSE is also given relative to the zero start's, feedback alone):", "",
             "| law, change, start | limit [V] | max request, trial after the change [V] | largest request after the "
             "first trial [V] | max position there [mm] | MSE there [mm²] | vs zero start | how it started | "
             "MSE, last trial [mm²] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for k, r in change.items():
        how = r["start_status"] or "-"
        lines.append(f"| {k} | {r['limit_V']:.1f} | {r['first_after_change_V']:.2f} | {r['max_after_first_V']:.2f} | "
                     f"{r['first_after_change_max_mm']:.1f} | {r['first_after_change_mse_mm2']:.3g} | "
                     f"{r['first_vs_zero']:.2f}x | {how} | {r['mse_mm2'][-1]:.3g} |")
    return lines


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
