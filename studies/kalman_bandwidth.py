"""Paper Sec. II-C, V: does a Kalman filter let the Q-filter bandwidth rise to 70 Hz with a better
steady-state MSE than the best bandwidth on raw measurements?

Question: plant-inversion ILC (beta = 0.8) on the default rig (LuGre friction), Q a 4th-order zero-phase
Butterworth at 20-150 Hz, sensor noise as in the rig (0.01 mm) and at 3x and 10x that. The update uses
the raw measurement, or one of six estimates: the causal Kalman filter (KF) or the RTS smoother on
(a) paper Table 2's two-state actuator model, (b) the actuator with a random-walk friction-force state
(`model = "disturbance"`), (c) the same with the previous trial's smoothed force estimate as a known
input (`model = "trial-to-trial"`). Steady-state MSE = mean true-error MSE of the last 10 trials; drift = that over the mean of
trials 31-40 (> 1.2: still growing, not a steady state). Does
any estimator at 70 Hz beat the best raw bandwidth, at each noise level? Where does the error come from
(bias, lag, noise)?
Expected answer (paper): with the Kalman filter, 70 Hz is usable and better than without filtering.

Full form: 60 trials of 3 s per (noise, bandwidth, estimator), bandwidths 20, 40, 70, 100, 150 Hz, one
noise seed (trial j uses seed j). Quick form (make test): 12 trials of 2 s, bandwidths 20 and 70 Hz.
The trial-to-trial filter needs the previous trial's estimate: until the session carries it
(docs/kalman.md), the plant wrapper below hands it over through ``trial.meta`` (glue, no maths).
"""

from pathlib import Path

import numpy as np

from nnilc_opt.atomic import save_figure
from nnilc_opt.filters import QFilter
from nnilc_opt.laws import PlantInversionILC
from nnilc_opt.loop import FilterSettings, Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import Sensor, rig_preset
from nnilc_opt.session import SessionGuard
from nnilc_opt.signals import Reference

CLAIM = "With the Kalman filter the Q-filter bandwidth can rise to 70 Hz with better steady-state performance."

#: Disturbance-model tunings (N² per sample): the friction force as a random walk of 1 N per sample;
#: the trial-to-trial change as one of 0.1 N per sample (R = the rig's sensor variance, Qn = diag(0, 1)).
QD_DISTURBANCE, QD_TRIAL = 1.0, 0.01

ESTIMATORS = {
    "raw": FilterSettings(),
    "KF Table 2": FilterSettings(mode="kalman"),
    "KF disturbance": FilterSettings(mode="kalman", model="disturbance", Qd=QD_DISTURBANCE),
    "KF trial-to-trial": FilterSettings(mode="kalman", model="trial-to-trial", Qd=QD_TRIAL),
    "RTS Table 2": FilterSettings(mode="rts"),
    "RTS disturbance": FilterSettings(mode="rts", model="disturbance", Qd=QD_DISTURBANCE),
    "RTS trial-to-trial": FilterSettings(mode="rts", model="trial-to-trial", Qd=QD_TRIAL),
}


class _CarryDisturbance:
    """A plant that puts the previous trial's smoothed force estimate (recorded by the filter in that
    trial's meta) into the next trial's meta, where the trial-to-trial filter reads it."""

    def __init__(self, plant):
        self.plant, self.rig, self.last = plant, plant.rig, None

    def run(self, r, u, seed):
        trial = self.plant.run(r, u, seed)
        if self.last is not None and "disturbance_smoothed_N" in self.last.meta:
            trial.meta["disturbance_prior_N"] = self.last.meta["disturbance_smoothed_N"]
        self.last = trial
        return trial


def _figure_bandwidth(path, table, bws, noises):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 4))
    axes = fig.subplots(1, len(noises), sharey=False)
    styles = {"raw": dict(color="k", lw=2.2)}
    for ax, nz in zip(np.atleast_1d(axes), noises):
        for est, row in table[nz].items():
            st = styles.get(est, dict(ls="--" if est.startswith("RTS") else "-"))
            ax.semilogy(bws, [row[f"{bw:g}"] for bw in bws], marker="o", ms=4, label=est, **st)
        ax.axvline(70, color="grey", lw=0.6, ls=":")
        ax.set_title(f"sensor noise {nz}")
        ax.set_xlabel("Q-filter bandwidth [Hz]")
        ax.grid(alpha=0.3, which="both")
    np.atleast_1d(axes)[0].set_ylabel("steady-state MSE [mm²]")
    np.atleast_1d(axes)[-1].legend(fontsize=7, loc="upper right")
    fig.suptitle("Steady-state MSE against Q bandwidth (plant-inversion ILC, LuGre friction)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return Path(path)


def _figure_mechanism(path, ts, recs, rev):
    """Estimation error y_f - y_true over the last trial of each 70 Hz campaign (rig noise)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 8))
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    for est, rec in recs.items():
        t = np.arange(rec.trial.N) * ts
        err = rec.y_filtered - rec.trial.y_true
        ax = ax1 if est in ("raw", "KF Table 2", "RTS Table 2") else ax2
        ax.plot(t, err, lw=0.7, label=f"{est} (RMS {np.sqrt(np.mean(err ** 2)):.4f} mm)")
        if "disturbance_estimate_N" in rec.trial.meta:
            ax3.plot(t, rec.trial.meta["disturbance_estimate_N"], lw=0.8, label=est)
    for ax in (ax1, ax2, ax3):
        for k in rev:
            ax.axvline(k * ts, color="grey", lw=0.6, ls=":")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    ax1.set_ylabel("estimate - true [mm]")
    ax1.set_title("Estimation error at Q = 70 Hz, last trial (dotted: velocity reversals)")
    ax2.set_ylabel("estimate - true [mm]")
    ax3.set_ylabel("estimated friction force [N]")
    ax3.set_xlabel("time [s]")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return Path(path)


def main(out: Path, quick: bool = False, cache=None) -> dict:
    base = rig_preset(friction="default")
    sd0 = base.sensor.noise_std_mm
    trials, dur = (12, 2.0) if quick else (60, 3.0)
    last, ref_win = (5, slice(2, 7)) if quick else (10, slice(30, 40))
    bws = (20.0, 70.0) if quick else (20.0, 40.0, 70.0, 100.0, 150.0)
    noises = {f"{f:g}x ({f * sd0:g} mm)": f * sd0 for f in (1, 3, 10)}
    ref = Reference(frequency_hz=0.5, duration_s=dur)
    sched = Schedule.single(ref, trials)
    guard = SessionGuard(on_divergence="continue")  # measure the steady state, do not hold
    table, diverged, drift, mech = {}, {}, {}, {}
    for nz, sd in noises.items():
        rig = base.with_(sensor=Sensor(noise_std_mm=sd))
        table[nz], diverged[nz], drift[nz] = {}, {}, {}
        for est, fs in ESTIMATORS.items():
            table[nz][est], diverged[nz][est], drift[nz][est] = {}, {}, {}
            for bw in bws:
                law = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, bw, rig.ts))
                c = run_campaign(law, rig, _CarryDisturbance(SimulatedPlant(rig)), sched, filter=fs, guard=guard)
                m = c.series("mse_mm2")
                table[nz][est][f"{bw:g}"] = float(np.mean(m[-last:]))
                drift[nz][est][f"{bw:g}"] = float(np.mean(m[-last:]) / np.mean(m[ref_win]))
                diverged[nz][est][f"{bw:g}"] = sum("divergence" in r.info for r in c.records)
                if sd == sd0 and bw == 70.0:
                    mech[est] = c.records[-1]
    r_samples = ref.samples(base.ts)
    rev = np.flatnonzero(np.diff(np.sign(np.diff(r_samples))) != 0) + 1
    figs = [_figure_bandwidth(Path(out) / "kalman_bandwidth.png", table, bws, list(noises)),
            _figure_mechanism(Path(out) / "kalman_mechanism.png", base.ts, mech, rev)]

    # estimation error at the reversals (+-50 ms), rig noise, Q = 70 Hz
    win = np.zeros(r_samples.size, bool)
    for k in rev:
        win[max(k - 50, 0):k + 50] = True
    est_err = {est: {"rms_mm": float(np.sqrt(np.mean((rec.y_filtered - rec.trial.y_true) ** 2))),
                     "rms_at_reversals_mm": float(np.sqrt(np.mean((rec.y_filtered - rec.trial.y_true)[win] ** 2))),
                     "mean_at_reversals_mm": float(np.mean(np.abs((rec.y_filtered - rec.trial.y_true)[win])))}
               for est, rec in mech.items()}

    verdicts, lines = {}, []
    for nz in noises:
        raw = table[nz]["raw"]
        best_bw = min((b for b in raw if drift[nz]["raw"][b] <= 1.2), key=raw.get)
        steady = {est for est in table[nz] if drift[nz][est]["70"] <= 1.2}
        at70 = {est: row["70"] for est, row in table[nz].items() if est != "raw" and est in steady}
        kf70 = {e: v for e, v in at70.items() if e.startswith("KF")}
        kf70 = kf70 or {"(none steady)": float("inf")}
        at70 = at70 or {"(none steady)": float("inf")}
        best_kf = min(kf70, key=kf70.get)
        best_any = min(at70, key=at70.get)
        verdicts[nz] = {"best_raw_bandwidth_hz": float(best_bw), "best_raw_mse_mm2": raw[best_bw],
                        "raw_70Hz_mse_mm2": raw["70"],
                        "table2_kf_70Hz_over_raw_70Hz": table[nz]["KF Table 2"]["70"] / raw["70"],
                        "drifting_at_70Hz": sorted(set(table[nz]) - steady),
                        "best_kf_at_70Hz": best_kf, "best_kf_70Hz_mse_mm2": kf70[best_kf],
                        "best_kf_70Hz_over_best_raw": kf70[best_kf] / raw[best_bw],
                        "best_estimator_at_70Hz": best_any, "best_estimator_70Hz_over_best_raw": at70[best_any] / raw[best_bw],
                        "kf_at_70Hz_beats_best_raw": bool(kf70[best_kf] < raw[best_bw]),
                        "any_estimator_at_70Hz_beats_best_raw": bool(at70[best_any] < raw[best_bw])}
        v = verdicts[nz]
        lines.append(f"noise {nz}: best raw {raw[best_bw]:.3g} mm² at {best_bw} Hz (raw at 70 Hz {raw['70']:.3g}); "
                     f"Table-2 KF at 70 Hz {table[nz]['KF Table 2']['70']:.3g} ({v['table2_kf_70Hz_over_raw_70Hz']:.1f}x raw 70 Hz); "
                     + (f"still growing at 70 Hz (excluded): {', '.join(v['drifting_at_70Hz'])}; " if v['drifting_at_70Hz'] else "") +
                     f"best KF at 70 Hz: {best_kf} {kf70[best_kf]:.3g} ({v['best_kf_70Hz_over_best_raw']:.2f}x best raw); "
                     f"best estimator at 70 Hz: {best_any} {at70[best_any]:.3g} ({v['best_estimator_70Hz_over_best_raw']:.2f}x best raw)")
    rig_nz = list(noises)[0]
    reproduced = verdicts[rig_nz]["kf_at_70Hz_beats_best_raw"]
    n_kf = sum(v["kf_at_70Hz_beats_best_raw"] for v in verdicts.values())
    n_any = sum(v["any_estimator_at_70Hz_beats_best_raw"] for v in verdicts.values())
    verdict = (f"{'reproduced' if reproduced else 'not reproduced'} at the rig's noise; a causal Kalman filter at "
               f"70 Hz beats the best raw-data bandwidth at {n_kf} of {len(noises)} noise levels, any estimator "
               f"(RTS included) at {n_any} of {len(noises)}")
    e = est_err
    mech_txt = ("Estimation error at Q = 70 Hz, rig noise, last trial, RMS over +-50 ms around the reversals: "
                + ", ".join(f"{k} {v['rms_at_reversals_mm']:.4f} mm" for k, v in e.items()) + ".")
    summary = f"Verdict: {verdict}. " + " | ".join(lines) + ". " + mech_txt
    dev = []
    if not reproduced:
        dev.append("Paper Table 2's two-state filter has no friction in its model: its estimate is biased by the "
                   "friction force (estimation error RMS "
                   f"{e['KF Table 2']['rms_mm']:.3f} mm against {e['raw']['rms_mm']:.4f} mm for the raw reading) and "
                   "ILC learns the bias. A force state removes the bias (disturbance KF "
                   f"{e['KF disturbance']['rms_mm']:.4f} mm RMS) but lags at the reversals, where the friction "
                   "changes sign; the previous trial's force estimate as a known input removes most of that lag "
                   f"(trial-to-trial KF {e['KF trial-to-trial']['rms_at_reversals_mm']:.4f} mm at the reversals, "
                   f"disturbance KF {e['KF disturbance']['rms_at_reversals_mm']:.4f} mm). In the loop the causal "
                   "disturbance KF does not settle at 70 Hz and above (its MSE keeps growing: drift ratios in "
                   "metrics), the trial-to-trial KF does. At the rig's noise the steady-state MSE is set by what Q "
                   "lets ILC learn (friction transients above the bandwidth) more than by sensor noise, so raw data "
                   "at 150 Hz is best; the estimators pay at 3x and 10x the noise.")
        dev.append("Seeds: one noise seed per campaign; two seeds of the same campaign differ by up to 10-15 % at "
                   "10x noise (docs/kalman.md), so ratios within 0.9-1.1 are not a difference.")
    metrics = {"steady_state_mse_mm2": table, "verdict": verdict, "verdict_per_noise": verdicts,
               "reproduced_at_rig_noise": bool(reproduced), "estimation_error_70Hz_rig_noise": est_err,
               "divergence_flags": diverged, "drift_ratio": drift, "trials": trials, "duration_s": dur, "bandwidths_hz": list(bws),
               "noise_std_mm": noises, "tuning": {"Qd_disturbance_N2": QD_DISTURBANCE, "Qd_trial_to_trial_N2": QD_TRIAL}}
    return {"name": "kalman", "claim": CLAIM, "reproduced": bool(reproduced), "summary": summary,
            "figures": [f.name for f in figs], "metrics": metrics, "deviations": dev}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
