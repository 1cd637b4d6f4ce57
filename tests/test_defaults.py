"""Safe defaults: every law's default configuration, on the shipped rigs, in the nonlinear simulator.

Each default law runs 20 trials on each shipped rig (voice coil with its calibrated LuGre
friction and noisy sensor; EMPS with its identified friction), serial and parallel; it must
not diverge (no divergence flagged by the session guard, final MSE below the feedback-only
MSE and within 2x of the best trial), or be refused at ``prepare`` with the reason.
"""

import numpy as np
import pytest

from nnilc_opt.errors import ParameterError
from nnilc_opt.laws import ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PDTypeILC, PlantInversionILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import rig_preset
from nnilc_opt.signals import Reference

LAWS = (PlantInversionILC, NormOptimalILC, ConstrainedNormOptimalILC, PDTypeILC, GradientILC)
REFS = {"voice-coil": Reference(kind="smooth-sine", frequency_hz=1.0, amplitude_mm=20, duration_s=2.0),
        "emps": Reference(kind="smooth-sine", frequency_hz=0.5, amplitude_mm=20, duration_s=2.0)}  # within its ±10 V


@pytest.mark.parametrize("arch", ["serial", "parallel"])
@pytest.mark.parametrize("rig_name", ["voice-coil", "emps"])
@pytest.mark.parametrize("law_cls", LAWS, ids=lambda c: c.__name__)
def test_default_law_does_not_diverge_in_simulation(rig_name, arch, law_cls):
    rig = rig_preset(rig_name, architecture=arch)
    law = law_cls()
    try:
        law.prepare(rig, 100)
    except ParameterError as exc:
        assert "no default" in str(exc) or "set it" in str(exc), exc  # refused with the reason
        return
    c = run_campaign(law, rig, SimulatedPlant(rig), Schedule.single(REFS[rig_name], 20), seed=1)
    mse = np.array(c.series("mse_mm2"))
    assert not any("divergence" in r.info for r in c.records), [r.info.get("divergence") for r in c.records]
    # a law may hold back (constrained NOILC on EMPS holds once converged, its predictions near the limit
    # being unreliable): that is an honest status, not a divergence; the session's own guard never fires
    assert "holding-diverged" not in c.series("status")
    assert mse[-1] < mse[0], mse
    assert mse[-1] <= 2.0 * mse.min() + 1e-9, mse
