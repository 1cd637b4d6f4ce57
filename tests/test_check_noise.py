"""Noise prediction of the stability check against simulated campaigns (Q sweep, with and without noise).

The check predicts, from the sensor noise model alone, the converged error floor and command spread of a
law (variance propagation through the trial map, ``nnilc_opt.stability.noise_analysis``). Here the
prediction is compared with campaigns on the linear plant (noise on the measurement only) and on the
nonlinear simulator without friction (noise and 16-bit quantization inside the feedback loop): plant
inversion without Q and with 30 / 70 / 150 Hz zero-phase Butterworth Q, beta = 0.8, N = 6000.
"""

import tracemalloc

import numpy as np
import pytest

from nnilc_opt.filters import QFilter
from nnilc_opt.laws import PlantInversionILC
from nnilc_opt.loop import LinearPlant, Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import Sensor, rig_preset
from nnilc_opt.session import SessionGuard
from nnilc_opt.signals import Reference
from nnilc_opt.stability import NoiseModel, check, law_update, noise_analysis

N = 6000
TRIALS, LAST = 25, 10  # ||T|| = 0.2: converged after ~10 trials; statistics over the last 10
STD = 0.01  # mm, the voice-coil sensor
REF = Reference(frequency_hz=0.5, amplitude_mm=20.0, duration_s=6.0)
CUTOFFS = [None, 30.0, 70.0, 150.0]


@pytest.fixture(scope="module")
def rig():
    return rig_preset("voice-coil", friction="none")


def _law(fc):
    return PlantInversionILC(beta=0.8, q=None if fc is None else QFilter.butterworth(4, fc, 1e-3, zero_phase=True))


def _stats(law, rig, plant, plant_clean):
    sched = Schedule.single(REF, TRIALS)
    guard = SessionGuard(on_divergence="continue")
    noisy = run_campaign(law, rig, plant, sched, guard=guard).records[-LAST:]
    clean = run_campaign(law, rig, plant_clean, sched, guard=guard).records[-LAST:]
    de = np.concatenate([a.trial.e_true - b.trial.e_true for a, b in zip(noisy, clean)])
    dv = np.concatenate([a.trial.v - b.trial.v for a, b in zip(noisy, clean)])
    return {"floor": float(np.mean(de ** 2)),
            "mse": float(np.mean([np.mean(a.trial.e_true ** 2) for a in noisy])),
            "mse_clean": float(np.mean([np.mean(b.trial.e_true ** 2) for b in clean])),
            "v_std": float(np.sqrt(np.mean(dv ** 2))),
            "v_p999": float(np.quantile(np.abs(np.concatenate([a.trial.v for a in noisy])), 0.999)),
            "saturated": float(np.mean(np.concatenate([a.trial.saturated for a in noisy])))}


def _rel(pred, sim):
    return abs(pred - sim) / abs(sim)


@pytest.mark.parametrize("fc", CUTOFFS)
def test_noise_prediction_matches_linear_plant(rig, fc):
    """Measurement noise only (LinearPlant): floor, total MSE, command spread and its 99.9th percentile within 20 %."""
    law = _law(fc)
    pred = noise_analysis(rig, law_update(law, law.prepare(rig, N)), N, NoiseModel(STD, 0.0, in_loop=False),
                          reference=REF.samples(rig.ts))
    sim = _stats(law, rig, LinearPlant(rig, N, noise_std_mm=STD), LinearPlant(rig, N))
    assert pred.stationary and pred.fixed_point_converged
    assert _rel(pred.error_floor_mse_mm2, sim["floor"]) < 0.2
    assert _rel(pred.mse_total_mm2, sim["mse"]) < 0.2
    # the noise-free fixed point is exact algebra (1e-24 mm² without Q: zero up to rounding)
    assert abs(pred.mse_converged_mm2 - sim["mse_clean"]) <= 1e-3 * sim["mse_clean"] + 1e-12
    assert _rel(pred.command_std_V, sim["v_std"]) < 0.2
    assert _rel(pred.command_p999_V, sim["v_p999"]) < 0.2
    # the go/no-go: without Q the requested command (4 V noise std) leaves the +-1.5 V limits
    assert (fc is None) == (not pred.ok)
    if fc is None:
        assert "command leaves the limits" in pred.verdict and pred.command_std_V > 1.5


@pytest.mark.parametrize("fc", CUTOFFS[1:])
def test_noise_prediction_matches_simulator_noise_in_the_loop(rig, fc):
    """Nonlinear simulator, no friction: noise and quantization enter the feedback loop; within 20 %."""
    law = _law(fc)
    quiet = rig.with_(sensor=Sensor(noise_std_mm=0.0, bits=0))
    pred = check(rig, law, N, reference=REF.samples(rig.ts)).noise  # noise="rig": the rig's own sensor
    assert pred is not None and pred.in_loop and pred.variance_mm2 == pytest.approx(STD ** 2 + (400 / 2 ** 16) ** 2 / 12)
    sim = _stats(law, rig, SimulatedPlant(rig), SimulatedPlant(quiet))
    assert sim["saturated"] == 0.0
    assert _rel(pred.error_floor_mse_mm2, sim["floor"]) < 0.2
    assert _rel(pred.mse_total_mm2, sim["mse"]) < 0.2
    assert _rel(pred.command_std_V, sim["v_std"]) < 0.2
    assert _rel(pred.command_p999_V, sim["v_p999"]) < 0.2
    assert pred.ok


def test_without_noise_the_prediction_is_the_noise_free_campaign(rig):
    law = _law(70.0)
    pred = noise_analysis(rig, law_update(law, law.prepare(rig, N)), N, NoiseModel(0.0, 0.0), reference=REF.samples(rig.ts))
    assert pred.error_floor_mse_mm2 == 0.0 and pred.command_std_V == 0.0
    sim = _stats(law, rig, LinearPlant(rig, N), LinearPlant(rig, N))
    assert abs(pred.mse_total_mm2 - sim["mse"]) <= 1e-3 * sim["mse"]
    assert _rel(pred.command_p999_V, sim["v_p999"]) < 0.02


def test_unfiltered_inverse_is_no_go_on_the_noisy_rig():
    """Plant inversion with q=None on the default rig: the check says no-go (noise), the simulator saturates."""
    rig = rig_preset("voice-coil")  # calibrated LuGre friction, 0.01 mm noise, 16-bit ADC
    rep = check(rig, PlantInversionILC(beta=0.8, q=None), N, reference=REF.samples(rig.ts))
    assert rep.nominal_verdict == "monotonic" and rep.lifted_norm == pytest.approx(0.2, rel=1e-6)
    assert not rep.go and not rep.noise.ok and "command leaves the limits" in rep.noise.verdict
    assert rep.noise.p_outside_limits > 0.5
    camp = run_campaign(PlantInversionILC(beta=0.8, q=None), rig, SimulatedPlant(rig), Schedule.single(REF, 8),
                        guard=SessionGuard(on_divergence="continue"))
    assert max(np.max(np.abs(r.trial.v)) for r in camp.records[1:]) > 1.5
    # the default law (70 Hz zero-phase Q) is a go on the same rig and task
    rep_d = check(rig, PlantInversionILC(), N, reference=REF.samples(rig.ts))
    assert rep_d.go and rep_d.noise.ok and rep_d.noise.command_std_V < 0.01


def test_noise_analysis_is_matrix_free_at_N6000(rig):
    law = _law(70.0)
    upd = law_update(law, law.prepare(rig, N))
    tracemalloc.start()
    noise_analysis(rig, upd, N, NoiseModel.from_sensor(rig.sensor), reference=REF.samples(rig.ts))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 40 * 2 ** 20  # a dense 6000 x 6000 covariance alone is 275 MiB


def test_bad_noise_inputs(rig):
    from nnilc_opt.errors import StabilityConfigError

    with pytest.raises(StabilityConfigError, match="noise.noise_std_mm"):
        NoiseModel(noise_std_mm=-1.0)
    with pytest.raises(StabilityConfigError, match="noise.in_loop"):
        NoiseModel(in_loop="yes")
    with pytest.raises(StabilityConfigError, match="noise: expected"):
        check(rig, _law(70.0), 200, noise="sensor")
    with pytest.raises(StabilityConfigError, match="reference: expected 200"):
        check(rig, _law(70.0), 200, reference=np.zeros(10))
