"""What does paper Table 1 verbatim do on this actuator?

Question: with the LuGre parameters of Table 1 taken literally (sigma1 = 1,264,911 N s/m) and an
actuator that produces at most 120 N, can the stage follow a 20 mm 0.5 Hz sine under the PI loop, and
can ILC help?
Expected answer: no: the bristle-damping term dominates, the stage barely moves, the command saturates;
the diagnostic flags the preset as inconsistent.
"""

from pathlib import Path

from nnilc_opt.filters import QFilter
from nnilc_opt.laws import PlantInversionILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import rig_preset
from nnilc_opt.plotting import plot_outputs
from nnilc_opt.signals import Reference

CLAIM = "Table 1 LuGre parameters (sigma0 = 1067, sigma1 = 1264911, sigma2 = 0.7, Fc = 40, Fs = 60, vs = 0.001)."


def main(out: Path, quick: bool = False, cache=None) -> dict:
    rig = rig_preset(friction="paper-table1")
    dur = 3.0 if quick else 6.0
    ref = Reference(frequency_hz=0.5, amplitude_mm=20.0, duration_s=dur)
    c = run_campaign(PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, rig.ts)), rig, SimulatedPlant(rig),
                     Schedule.single(ref, 4 if quick else 10))
    pi, last = c.records[0].trial, c.records[-1].trial
    d = rig.diagnostic(velocity_scale_m_s=0.063, stroke_mm=20.0)
    fig = plot_outputs(pi.r, {"PI only": pi.y_true, f"ILC trial {c.trials}": last.y_true},
                       Path(out) / "table1_preset.png", title="paper-table1 friction: the stage barely moves")
    summary = (f"PI only: the stage moves {pi.y_true.max() - pi.y_true.min():.3f} mm peak to peak for a 40 mm peak-to-peak "
               f"reference, RMS error {pi.rmse_mm:.2f} mm, command saturated on {100 * pi.saturated_fraction:.0f}% of the "
               f"samples; after {c.trials - 1} ILC trials: {last.y_true.max() - last.y_true.min():.3f} mm, RMS {last.rmse_mm:.2f} mm. "
               f"Diagnostic: bristle damping ratio {d.bristle_damping_ratio:.3g}, sigma1*v = {1264911 * 0.063:.3g} N at 63 mm/s "
               f"against a capacity of {d.actuator_capacity_N:.0f} N, presliding time scale {d.presliding_time_s:.3g} s.")
    return {"name": "table1", "claim": CLAIM, "reproduced": False, "summary": summary, "figures": [fig.name],
            "metrics": {"diagnostic": d.to_dict(), "pi_rmse_mm": pi.rmse_mm, "ilc_rmse_mm": last.rmse_mm,
                        "pi_motion_mm": float(pi.y_true.max() - pi.y_true.min()),
                        "pi_saturated_fraction": pi.saturated_fraction},
            "deviations": ["Table 1 verbatim is physically inconsistent with an actuator of this size (the paper does not "
                           "publish M, Kt, Ka); all other studies use the calibrated 'default' preset (same Fc, Fs, "
                           "sigma2, vs; sigma0 = 1e5 N/m, sigma1 = 632 N s/m), see docs/rig-model.md."] + list(d.warnings)}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
