"""NN seeding in the trial loop: both laws, the ablation, the constrained law's limits, config wiring."""

import numpy as np
import pytest

from nnilc_opt import nn
from nnilc_opt.nn import LinearPart, NNSeeder, OnlineNNSeeder, converged_efforts, train_effort_model
from nnilc_opt.config import parse_config
from nnilc_opt.filters import QFilter
from nnilc_opt.laws import ConstrainedNormOptimalILC, PlantInversionILC
from nnilc_opt.lifted import LiftedLoop
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import rig_preset
from nnilc_opt.signals import Reference

TS = 1e-3
DUR = 3.0


@pytest.fixture(scope="module")
def trained():
    rig = rig_preset()
    pi = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, TS))
    refs = [Reference(frequency_hz=f, duration_s=DUR) for f in (0.5, 0.65, 0.8, 0.95)]
    eff = converged_efforts(pi, rig, SimulatedPlant(rig), refs, trials=12)
    R = [r.samples(TS) for r in refs]
    return rig, pi, train_effort_model(rig, R, eff, nn.NNSettings(epochs=30, seed=0))


def test_linear_part_makes_the_nominal_linear_loop_track():
    rig = rig_preset(friction="none")
    r = Reference(frequency_hz=0.7, duration_s=DUR).samples(TS)
    L = LiftedLoop.from_rig(rig, r.size)
    ul = LinearPart(rig, r.size)(r)
    y = L.T_yr @ r + L.G @ ul
    assert np.max(np.abs(y - r)[1:]) < 1e-8 * np.max(np.abs(r))


def _first_trial_mse(c, j):
    return c.records[j].mse_mm2


@pytest.mark.parametrize("law_name", ["plant-inversion", "constrained-noilc"])
def test_nn_seeding_beats_conventional_and_linear_seed_on_unseen_references(trained, law_name):
    rig, pi, em = trained
    law = pi if law_name == "plant-inversion" else ConstrainedNormOptimalILC()
    # 0.58 and 0.72 Hz are not training frequencies
    sched = Schedule(((Reference(frequency_hz=0.58, duration_s=DUR), 6), (Reference(frequency_hz=0.72, duration_s=DUR), 6)))
    plant = SimulatedPlant(rig)
    conv = run_campaign(law, rig, plant, sched)
    lin = run_campaign(law, rig, plant, sched, seeder=NNSeeder(rig, em, "linear"))
    nns = run_campaign(law, rig, plant, sched, seeder=NNSeeder(rig, em, "linear+nn"))
    j = 6  # first trial after the change
    assert _first_trial_mse(nns, j) * 5 <= _first_trial_mse(conv, j)
    assert _first_trial_mse(nns, j) * 5 <= _first_trial_mse(lin, j)
    for c in (conv, lin, nns):
        assert all(np.max(np.abs(r.trial.v_applied)) <= 1.5 for r in c.records)
    if law_name == "constrained-noilc":
        for c in (conv, lin, nns):
            assert max(c.series("max_abs_command_V")) <= 1.5  # requested command, every trial


def test_seeding_never_makes_the_constrained_law_exceed_its_limits(trained):
    """Tight limits and a deliberately bad (scaled-up) network seed: the projection keeps the limits."""
    rig, _, em = trained

    class Wild:
        def predict(self, r, ts):
            return 3.0 * em.predict(r, ts)

    law = ConstrainedNormOptimalILC(v_min=-1.2, v_max=1.2)
    sched = Schedule(tuple((Reference(frequency_hz=f, duration_s=DUR), 3) for f in (0.55, 0.75, 0.6)))
    for seeder in (NNSeeder(rig, em, "linear+nn"), NNSeeder(rig, Wild(), "linear+nn"), NNSeeder(rig, em, "linear")):
        c = run_campaign(law, rig, SimulatedPlant(rig), sched, seeder=seeder)
        assert max(c.series("max_abs_command_V")) <= 1.2


def test_online_seeder_fine_tunes_within_budget(trained):
    rig, pi, em = trained
    seeder = OnlineNNSeeder(rig, em, "linear+nn", epochs=3, time_budget_s=2.0)
    sched = Schedule(((Reference(frequency_hz=0.6, duration_s=DUR), 4), (Reference(frequency_hz=0.7, duration_s=DUR), 2)))
    run_campaign(pi, rig, SimulatedPlant(rig), sched, seeder=seeder)
    assert len(seeder.log) == 1
    run = seeder.effort_model.training.runs[-1]
    assert run.kind == "fine_tune" and run.epochs_completed <= 3 and run.time_budget_s == 2.0
    assert seeder.effort_model is not em
    assert not np.array_equal(seeder.effort_model.predict(np.sin(np.arange(100) * 0.01), TS),
                              em.predict(np.sin(np.arange(100) * 0.01), TS))


def test_seeding_config_errors():
    base = {"task": {"reference": "sine:0.5:20"}, "variants": {"a": {"law": {"type": "plant-inversion"},
                                                                      "seeding": {"mode": "linear+nn"}}}}
    cfg = parse_config(base)
    from nnilc_opt.errors import ConfigError
    from nnilc_opt.nn.workflow import build_seeders, parse_nn

    assert parse_nn(cfg) is None
    with pytest.raises(ConfigError, match="needs a trained effort model"):
        build_seeders(cfg, None)
    bad = dict(base, nn={"epochz": 3, "train_law": {"type": "plant-inversion"}})
    with pytest.raises(ConfigError, match="unknown key"):
        parse_nn(parse_config(bad))


def test_converged_effort_of_one_reference_is_that_reference_of_the_list():
    """A sweep computes reference i alone (``converged_effort(..., index=i)``): the same signal, bit for
    bit, as entry i of ``converged_efforts`` (the noise seed follows the index), and another index differs."""
    from nnilc_opt.nn import converged_effort

    rig = rig_preset()
    pi = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, TS))
    refs = [Reference(frequency_hz=f, duration_s=0.5) for f in (0.6, 0.9)]
    all_ = converged_efforts(pi, rig, SimulatedPlant(rig), refs, trials=3, seed=5)
    one = converged_effort(pi, rig, SimulatedPlant(rig), refs[1], trials=3, seed=5, index=1)
    np.testing.assert_array_equal(one, all_[1])
    other = converged_effort(pi, rig, SimulatedPlant(rig), refs[1], trials=3, seed=5, index=0)
    assert not np.array_equal(other, all_[1])
