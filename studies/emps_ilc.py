"""ILC on a rig the toolkit was not designed around: the EMPS ball screw (measured data).

Question: on the EMPS preset (model identified from DATA_EMPS.mat, the benchmark's cascade controller,
+-10 V), driven by the measured reference, do plant inversion and constrained NOILC cut the fixed
controller's tracking error (0.577 mm rms measured) by at least 10x within 10 simulated trials, within
+-10 V?
Expected answer: yes.
"""

from pathlib import Path

import numpy as np
import scipy.io as sio

from nnilc_opt.config import load_config
from nnilc_opt.loop import Schedule
from nnilc_opt.plotting import plot_mse
from nnilc_opt.resources import data_file, example_path
from nnilc_opt.run import run_variant
from nnilc_opt.signals import SampledReference

CLAIM = "(toolkit claim, not the paper's) ILC cuts the EMPS fixed-controller tracking error >= 10x in 10 trials within +-10 V."


def main(out: Path, quick: bool = False, cache=None) -> dict:
    data, reason = data_file("emps", "DATA_EMPS.mat")
    if data is None:
        return {"name": "emps", "claim": CLAIM, "reproduced": None, "skipped": reason, "summary": f"skipped: {reason}",
                "figures": [], "metrics": {}, "deviations": []}
    d = sio.loadmat(data)
    qg, qm = d["qg"].ravel() * 1e3, d["qm"].ravel() * 1e3
    measured = float(np.sqrt(np.mean((qg[:6240] - qm[:6240]) ** 2)))
    r = qg[:6240] - qg[0]
    cfg = load_config(example_path("emps_ilc.toml"))
    cfg = cfg.with_(schedule=Schedule.single(SampledReference(r, cfg.model.ts, "emps-qg"), 11))
    res = {v.name: run_variant(cfg, v) for v in cfg.variants}
    rms = {k: [float(np.sqrt(x)) for x in c.series("mse_mm2")] for k, c in res.items()}
    fig = plot_mse({k: c.series("mse_mm2") for k, c in res.items()}, Path(out) / "emps_ilc.png",
                   title="EMPS preset, measured reference: MSE per trial")
    ok = all(v[10] <= measured / 10 for v in rms.values()) and \
        max(max(c.series("max_abs_command_V")) for k, c in res.items() if k.startswith("constrained")) <= 10.0
    summary = "; ".join(f"{k}: rms {v[0]:.3f} -> {v[10]:.4f} mm in 10 trials ({v[0] / v[10]:.0f}x), max requested "
                        f"command {max(res[k].series('max_abs_command_V')):.2f} V" for k, v in rms.items())
    return {"name": "emps", "claim": CLAIM, "reproduced": bool(ok),
            "summary": f"measured fixed-controller rms {measured:.4f} mm; " + summary + ".",
            "figures": [fig.name], "metrics": {"measured_rms_mm": measured, "rms_mm": rms}, "deviations": []}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
