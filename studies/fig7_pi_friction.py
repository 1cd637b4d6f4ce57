"""Paper Fig. 7: does PI-only tracking of a low-frequency sine show friction effects?

Question: under the PI controller alone (paper Eq. 17), does the default rig (calibrated LuGre
friction) stick at the velocity reversals of a slow sine, unlike the same loop without friction?
Expected answer: yes: flat spots (the output dwells at zero velocity) at every reversal and a
much larger tracking error than without friction.
"""

from pathlib import Path

from nnilc_opt.metrics import reversal_dwell_s
from nnilc_opt.plant import rig_preset
from nnilc_opt.plotting import plot_outputs
from nnilc_opt.signals import Reference
from nnilc_opt.sim import simulate_trial

CLAIM = "PI-only tracking of a low-frequency sine shows friction effects (flat spots at the reversals)."


def main(out: Path, quick: bool = False, cache=None) -> dict:
    ref = Reference(frequency_hz=0.25, amplitude_mm=20.0, duration_s=4.0 if quick else 6.0)
    fr = simulate_trial(rig_preset(friction="default"), ref.samples(1e-3), seed=0)
    nf = simulate_trial(rig_preset(friction="none"), ref.samples(1e-3), seed=0)
    d_fr = reversal_dwell_s(fr.y_true, fr.r, 1e-3)
    d_nf = reversal_dwell_s(nf.y_true, nf.r, 1e-3)
    fig = plot_outputs(fr.r, {"PI, default LuGre friction": fr.y_true, "PI, no friction": nf.y_true},
                       Path(out) / "fig7_pi_friction.png", title="Fig. 7: PI-only tracking, 0.25 Hz, 20 mm")
    ok = d_fr > 5 * max(d_nf, 1e-3) and fr.rmse_mm > 5 * nf.rmse_mm
    m = {"rmse_mm_friction": fr.rmse_mm, "rmse_mm_no_friction": nf.rmse_mm, "dwell_s_per_reversal_friction": d_fr,
         "dwell_s_per_reversal_no_friction": d_nf, "max_abs_command_V": fr.max_abs_command_V,
         "reference": ref.label}
    summary = (f"RMS error {fr.rmse_mm:.3f} mm with friction vs {nf.rmse_mm:.3f} mm without "
               f"({fr.rmse_mm / nf.rmse_mm:.1f}x); the stage dwells {1e3 * d_fr:.0f} ms per reversal at |dy/dt| < 1 mm/s "
               f"(without friction {1e3 * d_nf:.0f} ms); max command {fr.max_abs_command_V:.2f} V.")
    return {"name": "fig7", "claim": CLAIM, "reproduced": bool(ok), "summary": summary, "figures": [fig.name],
            "metrics": m, "deviations": ["The rig parameters and friction are our calibrated model (docs/rig-model.md), not the paper's hardware."]}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
