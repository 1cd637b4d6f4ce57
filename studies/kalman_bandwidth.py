"""Paper Sec. IV-V: does Kalman filtering (or RTS smoothing) let the Q bandwidth rise to 70 Hz with a
better steady-state MSE than without filtering at the same bandwidth?

Question: plant-inversion ILC (beta = 0.8) on the default rig with a noisier sensor (0.05 mm), Q a
4th-order zero-phase Butterworth at 20, 40 and 70 Hz; the update uses the raw measurement, the causal
Kalman filter of paper Table 2, or the RTS smoother, each on two two-state models (the nominal actuator
driven by the command, and a constant-velocity kinematic model). Which gives the lowest steady-state
MSE (mean of the last 5 of 20 trials)?
Expected answer (paper): with the Kalman filter, 70 Hz is usable and better than without filtering.
"""

from pathlib import Path

import numpy as np

from nnilc_opt.filters import QFilter
from nnilc_opt.laws import PlantInversionILC
from nnilc_opt.loop import FilterSettings, Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import Sensor, rig_preset
from nnilc_opt.plotting import plot_mse
from nnilc_opt.signals import Reference

CLAIM = "With the Kalman filter the Q-filter bandwidth can rise to 70 Hz with better steady-state performance."


def main(out: Path, quick: bool = False) -> dict:
    rig = rig_preset(friction="default").with_(sensor=Sensor(noise_std_mm=0.05))
    trials, dur = (8, 3.0) if quick else (20, 6.0)
    sched = Schedule.single(Reference(frequency_hz=0.5, duration_s=dur), trials)
    bws = (20.0, 70.0) if quick else (20.0, 40.0, 70.0)
    table, series = {}, {}
    for bw in bws:
        law = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, bw, rig.ts))
        for mode, model in (("none", "actuator"), ("kalman", "actuator"), ("rts", "actuator"),
                            ("kalman", "kinematic"), ("rts", "kinematic")):
            c = run_campaign(law, rig, SimulatedPlant(rig), sched, filter=FilterSettings(mode=mode, model=model))
            m = c.series("mse_mm2")
            tag = mode if model == "actuator" or mode == "none" else f"{mode}-kinematic"
            table[f"{tag}@{bw:g}Hz"] = float(np.mean(m[-5:]))
            if bw == 70.0:
                series[f"{tag}, Q 70 Hz"] = m
    fig = plot_mse(series, Path(out) / "kalman_bandwidth.png", title="Q at 70 Hz: raw vs Kalman vs RTS (sensor 0.05 mm)")
    none70, kf70, rts70 = table["none@70Hz"], table["kalman@70Hz"], table["rts@70Hz"]
    kk70, rk70 = table["kalman-kinematic@70Hz"], table["rts-kinematic@70Hz"]
    kalman_ok = min(kf70, kk70) < none70
    rts_ok = min(rts70, rk70) < none70
    summary = (f"steady-state MSE (mean of last 5 trials) at Q = 70 Hz: raw {none70:.4g}, Kalman (Table 2) {kf70:.4g}, "
               f"RTS {rts70:.4g} mm²; at 20 Hz: raw {table['none@20Hz']:.4g}, Kalman {table['kalman@20Hz']:.4g}, "
               f"RTS {table['rts@20Hz']:.4g} mm². The RTS smoother improves on raw data by {100 * (1 - rts70 / none70):.0f}% "
               f"at 70 Hz; the causal Table-2 Kalman filter is {'better' if kf70 < none70 else 'worse'} "
               f"({kf70 / none70:.1f}x raw) on the actuator model and {kk70 / none70:.2f}x raw on the kinematic "
               f"model (RTS on the kinematic model: {rk70 / none70:.2f}x raw).")
    dev = []
    if not kalman_ok:
        dev.append("The causal Kalman filter with paper Table 2 settings raises the steady-state MSE: its model (the "
                   "linear actuator driven by the command) does not know the friction force, so its estimate is "
                   "biased and lags where friction acts, and ILC learns that bias. With the same Table 2 "
                   "covariances on a kinematic (constant-velocity) model the bias is gone, but the causal filter "
                   "still lags and does not beat raw measurements; the zero-lag RTS smoother improves on them "
                   "with either model. Table 2 gives no units; we read R in mm².")
    return {"name": "kalman", "claim": CLAIM, "reproduced": bool(rts_ok) if kalman_ok else False,
            "summary": summary, "figures": [fig.name], "metrics": {"steady_state_mse_mm2": table, "mse_70Hz": series},
            "deviations": dev}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
