"""Does constrained NOILC keep the *requested* command within binding limits where plant inversion does not?

Question: on the voice-coil rig with LuGre friction, on tasks where the limits bind (85 mm at 1 Hz
with the rig's +-1.5 V, and 25 mm at 1 Hz with the amplifier limited to +-0.8 V), what
is the largest requested command per trial, the MSE and the status of each trial for plant inversion
and for constrained NOILC?
Expected answer: plant inversion requests beyond the limit within its first updates (the amplifier
saturates); constrained NOILC keeps the requested command within the limits on every trial after the
first (feedback alone), lowers the MSE on every binding task, and every status says what happened.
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


def main(out: Path, quick: bool = False) -> dict:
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
    fig = plot_mse(series, Path(out) / "stress.png", title="Binding limits: plant inversion vs constrained NOILC")
    lines = ["| law, task | limit [V] | max requested command per trial [V] | MSE first -> last [mm²] | statuses |",
             "|---|---|---|---|---|"]
    for k, r in table.items():
        st = sorted(set(r["status"]))
        lines.append(f"| {k} | {r['limit_V']:.1f} | {', '.join(f'{v:.2f}' for v in r['max_requested_V'])} | "
                     f"{r['mse_mm2'][0]:.3g} -> {r['mse_mm2'][-1]:.3g} | {', '.join(st)} |")
    summary = "\n\n" + "\n".join(lines) + (
        f"\n\nConstrained NOILC within the limits (+{TOL_V} V) after the first trial on every task, plant inversion "
        f"beyond them: {ok}.")
    return {"name": "stress", "claim": CLAIM, "reproduced": None, "summary": summary,
            "figures": [fig.name], "metrics": {"table": table},
            "deviations": [] if ok else ["the expected answer did not hold in this run (see the table)"]}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
