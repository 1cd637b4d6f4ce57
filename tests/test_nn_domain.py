"""The effort network's training domain, the seeding policy and rule, the Q-filtered linear part,
and training with autograd + torch.optim.Adam."""

import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from nnilc_opt import nn  # noqa: E402
from nnilc_opt.nn import LinearPart, NNSeeder, law_q, train_effort_model  # noqa: E402
from nnilc_opt.errors import ConfigError  # noqa: E402
from nnilc_opt.filters import QFilter  # noqa: E402
from nnilc_opt.laws import NormOptimalILC, PlantInversionILC  # noqa: E402
from nnilc_opt.plant import rig_preset  # noqa: E402
from nnilc_opt.signals import Reference  # noqa: E402

TS = 1e-3
DUR = 2.0


def friction_map(r):
    v = np.gradient(r, TS, edge_order=2)
    return 0.3 * np.tanh(v / 0.5) + 0.002 * v


@pytest.fixture(scope="module")
def small():
    """A network trained on a synthetic friction map (no ILC runs): sines 0.5-0.9 Hz at 20 mm."""
    rig = rig_preset(friction="default")
    refs = [Reference(frequency_hz=f, amplitude_mm=20.0, duration_s=DUR) for f in (0.5, 0.6, 0.7, 0.8, 0.9)]
    R = [r.samples(TS) for r in refs]
    efforts = [friction_map(r) for r in R]  # u_inf = u_n here: the linear part is subtracted below
    q = QFilter.butterworth(4, 70.0, TS)
    lp = LinearPart(rig, R[0].size, q=q)
    eff = [u + lp(r) for u, r in zip(efforts, R)]
    m = train_effort_model(rig, R, eff, nn.NNSettings(epochs=15, seed=0), q=q, labels=[r.label for r in refs])
    return rig, q, refs, R, m


# --------------------------------------------------------------------------- the linear part and its Q


def test_linear_part_applies_q():
    rig = rig_preset()
    r = Reference(frequency_hz=0.7, duration_s=DUR).samples(TS)
    q = QFilter.butterworth(4, 70.0, TS)
    raw = LinearPart(rig, r.size)(r)
    np.testing.assert_allclose(LinearPart(rig, r.size, q=q)(r), q.apply(raw), rtol=0, atol=1e-12)
    assert not np.allclose(raw, q.apply(raw), atol=1e-6)


def test_unfiltered_linear_part_rings_on_emps_and_q_removes_it():
    """EMPS sampling zero at -0.99929: the unfiltered causal inverse rings at Nyquist."""
    rig = rig_preset("emps")
    r = Reference(kind="smooth-sine", frequency_hz=0.5, amplitude_mm=50.0, duration_s=4.0).samples(rig.ts) + 100.0
    q = QFilter.butterworth(4, 70.0, rig.ts)
    raw = LinearPart(rig, r.size)(r)
    filt = LinearPart(rig, r.size, q=q)(r)
    nyq = np.abs(np.fft.rfft(raw))[-50:].sum() / np.abs(np.fft.rfft(raw)).sum()
    assert nyq > 10 * np.abs(np.fft.rfft(filt))[-50:].sum() / np.abs(np.fft.rfft(filt)).sum()
    assert np.sqrt(np.mean(raw**2)) > 3 * np.sqrt(np.mean(filt**2))


def test_seeder_uses_the_laws_q():
    rig = rig_preset()
    r = Reference(frequency_hz=0.7, duration_s=DUR).samples(TS)
    pi = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 50.0, TS))
    got = NNSeeder(rig, None, "linear")(r, TS, {"law": pi, "j": 3})
    np.testing.assert_allclose(got, LinearPart(rig, r.size, q=pi.resolved_q(TS))(r), rtol=0, atol=1e-12)
    assert law_q(pi, TS) is pi.q
    assert law_q(PlantInversionILC(q="default"), TS) is not None  # resolved_q of the default
    assert law_q(NormOptimalILC(), TS) is None  # a law without Q
    got0 = NNSeeder(rig, None, "linear")(r, TS, {"law": NormOptimalILC()})
    np.testing.assert_allclose(got0, LinearPart(rig, r.size)(r), rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- the training domain


def test_domain_recorded_and_assessed(small, tmp_path):
    rig, q, refs, R, m = small
    d = m.domain
    assert d.references == tuple(r.label for r in refs)
    assert d.features == ("position", "velocity") and d.n_rows == sum(r.size for r in R)
    np.testing.assert_allclose(d.lo[0], -20.0, atol=1e-3)
    np.testing.assert_allclose(d.hi[0], 20.0, atol=1e-3)
    a = m.assess(R[2], TS)
    assert a["coverage"] == 1.0 and a["range_distance"] == 0.0
    far = Reference(frequency_hz=0.7, amplitude_mm=40.0, duration_s=DUR).samples(TS)
    b = m.assess(far, TS)
    assert b["coverage"] < 0.5 and b["range_distance"] > 0.4
    small_amp = Reference(frequency_hz=0.7, amplitude_mm=5.0, duration_s=DUR).samples(TS)
    c = m.assess(small_amp, TS)  # inside the box of ranges, but where no training row was
    assert c["range_distance"] == 0.0 and c["coverage"] < 0.2
    p = tmp_path / "m.nnilc"
    m.save(p)
    m2 = nn.TrainedEffortModel.load(p)
    assert m2.domain.to_dict() == json.loads(json.dumps(d.to_dict()))
    assert m2.domain.extra["lifted_residual_ratio"] == d.extra["lifted_residual_ratio"]
    assert m2.assess(far, TS)["coverage"] == b["coverage"]


def test_domain_grid_hand_computed():
    x = np.array([[0.0, 0.0], [1.0, 1.0]])
    d = nn.TrainingDomain.from_rows(("position", "velocity"), x, bins=4)
    assert d.occupied.tolist() == [0, 15]  # cells (0, 0) and (3, 3)
    probe = np.array([[0.3, 0.3], [0.55, 0.55], [0.9, 0.6], [1.2, 0.5]])
    # (1,1) neighbours (0,0); (2,2) neighbours (3,3); (3,2) neighbours (3,3); outside the box
    assert d.covered(probe).tolist() == [True, True, True, False]
    probe2 = np.array([[0.0, 0.9]])  # cell (0, 3): two cells from both occupied ones
    assert d.covered(probe2).tolist() == [False]
    np.testing.assert_allclose(d.range_excess(probe), [0, 0, 0, 0.2])


def test_fine_tune_extends_the_domain(small):
    rig, q, refs, R, m = small
    big = Reference(frequency_hz=0.7, amplitude_mm=35.0, duration_s=DUR).samples(TS)
    m2 = m.fine_tune([big], [friction_map(big)], epochs=1, labels=["sine:0.7:35"])
    assert m2.domain.references[-1] == "sine:0.7:35" and m2.domain.hi[0] > 34.9
    assert m2.assess(big, TS)["coverage"] == 1.0 and m.assess(big, TS)["coverage"] < 0.5


# --------------------------------------------------------------------------- the policy and the rule


def test_blend_falls_back_to_the_linear_part_outside_the_domain(small):
    rig, q, refs, R, m = small
    pi = PlantInversionILC(beta=0.8, q=q)
    far = Reference(frequency_hz=1.5, amplitude_mm=60.0, duration_s=DUR).samples(TS)  # nothing covered
    s = NNSeeder(rig, m, "linear+nn")
    u = s(far, TS, {"law": pi, "j": 0})
    assert s.last_info["seed_source"].startswith("linear:fallback")
    assert s.last_info["seed_coverage"] == 0.0 and s.last_info["seed_range_distance"] > 1.0
    np.testing.assert_array_equal(u, LinearPart(rig, far.size, q=q)(far))
    ign = NNSeeder(rig, m, "linear+nn", domain_policy="ignore")(far, TS, {"law": pi})
    assert np.max(np.abs(ign - u)) > 0.05  # the paper's seed adds the extrapolated network
    assert "coverage 0.00" in s.summary()


def test_in_domain_seed_is_the_full_network(small):
    rig, q, refs, R, m = small
    pi = PlantInversionILC(beta=0.8, q=q)
    s = NNSeeder(rig, m, "linear+nn")
    u = s(R[1], TS, {"law": pi})
    assert s.last_info["seed_source"] == "linear+nn" and s.last_info["seed_nn_weight"] == 1.0
    expect = LinearPart(rig, R[1].size, q=q)(R[1]) + q.apply(m.predict(R[1], TS))
    np.testing.assert_allclose(u, expect, rtol=0, atol=1e-12)
    assert s.last_info["seed_predicted_mse_mm2"] < s.last_info["seed_predicted_linear_mse_mm2"]


def test_partial_coverage_blends_and_weight_is_smooth(small):
    rig, q, refs, R, m = small
    mixed = Reference(kind="multisine", components=((0.5, 12.0), (0.9, 8.0)), duration_s=DUR).samples(TS)
    s = NNSeeder(rig, m, "linear+nn")
    a = m.assess(mixed, TS)
    assert 0.0 < a["coverage"] < 1.0
    w = s._weight(a["covered"], TS)
    assert np.all((w >= 0) & (w <= 1)) and np.all(w <= a["covered"] + 1e-12)  # never trusts an uncovered sample
    assert np.max(np.abs(np.diff(w))) < 0.2  # no jump in the seed from the weight


def test_prediction_rule_rejects_a_network_its_residuals_do_not_support(small):
    """kappa >= 1: the network left more friction error than it removed on its own training set."""
    rig, q, refs, R, m = small
    pi = PlantInversionILC(beta=0.8, q=q)
    bad = m.with_domain(lifted_residual_ratio=5.0)
    s = NNSeeder(rig, bad, "linear+nn")
    u = s(R[1], TS, {"law": pi})
    assert s.last_info["seed_source"] == "linear:fallback-prediction"
    np.testing.assert_array_equal(u, LinearPart(rig, R[1].size, q=q)(R[1]))
    assert m.domain.extra["lifted_residual_ratio"] < 0.5  # the honest one is accepted (test above)


def test_fallback_policy_threshold(small):
    rig, q, refs, R, m = small
    mixed = Reference(kind="multisine", components=((0.5, 12.0), (0.9, 8.0)), duration_s=DUR).samples(TS)
    cov = m.assess(mixed, TS)["coverage"]
    lo = NNSeeder(rig, m, "linear+nn", domain_policy="fallback", min_coverage=max(0.0, cov - 0.01))
    hi = NNSeeder(rig, m, "linear+nn", domain_policy="fallback", min_coverage=min(1.0, cov + 0.01))
    lo(mixed, TS, {"law": None})
    hi(mixed, TS, {"law": None})
    assert lo.last_info["seed_nn_weight"] == 1.0 and hi.last_info["seed_source"] == "linear:fallback-coverage"


@pytest.mark.parametrize("kw, match", [
    ({"domain_policy": "trust"}, "seeding.domain_policy"),
    ({"min_coverage": 1.5}, "seeding.min_coverage"),
    ({"blend_window_s": -1.0}, "seeding.blend_window_s"),
])
def test_seeder_settings_validated(small, kw, match):
    rig, q, refs, R, m = small
    with pytest.raises(ConfigError, match=match):
        NNSeeder(rig, m, "linear+nn", **kw)


# --------------------------------------------------------------------------- training with torch's tools


def test_model_file_of_the_retired_trainer_setting_still_loads(tmp_path):
    """Files written while NNSettings had ``trainer`` (autograd or the removed hand-written path, which
    trained the same network) load; the setting itself is gone from NNSettings and the [nn] table."""
    import json as _json
    import zipfile as _zip

    refs = [15.0 * np.sin(2 * np.pi * f * np.arange(600) * TS) for f in (0.7, 1.3)]
    m = nn.fit(refs, [friction_map(r) for r in refs], TS, nn.NNSettings(epochs=2, batch_size=64))
    d = m.settings.to_dict()
    assert "trainer" not in d
    assert nn.NNSettings.from_dict({**d, "trainer": "manual"}) == m.settings
    with pytest.raises(TypeError):
        nn.NNSettings(trainer="autograd")
    with pytest.raises(ConfigError, match="unknown NNSettings fields"):
        nn.NNSettings.from_dict({**d, "trainr": "autograd"})
    from nnilc_opt.nn.table import NN

    assert "trainer" not in NN.allowed()


def test_other_activation_trains_and_module_agrees():
    refs = [15.0 * np.sin(2 * np.pi * f * np.arange(600) * TS) for f in (0.7, 1.3)]
    tgts = [friction_map(r) for r in refs]
    m = nn.fit(refs, tgts, TS, nn.NNSettings(epochs=20, activation="tanh", hidden=(12, 12), seed=0))
    assert m.settings.activations == ("tanh", "tanh", "linear")
    curve = m.training.loss_curve
    assert len(curve) == 20 and curve[-1] < 0.5 * curve[0]
    x = nn.reference_features(refs[0], TS, m.features)
    z = torch.from_numpy(m.normalizer.normalize_features(x))
    with torch.no_grad():
        out = m.normalizer.denormalize_targets(m.to_module()(z).numpy()[:, 0])
    np.testing.assert_allclose(out, m.predict(refs[0], TS), rtol=1e-10, atol=1e-12)
    with pytest.raises(ConfigError, match="activation must be one of"):
        nn.NNSettings(activation="swish2")


def test_training_curve_and_final_loss_recorded(tmp_path):
    from nnilc_opt.nn.workflow import plot_training_curve

    refs = [15.0 * np.sin(2 * np.pi * 0.9 * np.arange(500) * TS)]
    m = nn.fit(refs, [friction_map(refs[0])], TS, nn.NNSettings(epochs=4, seed=0))
    assert len(m.training.runs[-1].loss_curve) == 4 and m.training.final_loss > 0
    m2 = m.fine_tune([], [], epochs=2)
    assert m2.training.loss_curve[:4] == m.training.loss_curve and len(m2.training.loss_curve) == 6
    p = plot_training_curve(m2, tmp_path / "curve.png")
    assert p.stat().st_size > 5000
    m2.save(tmp_path / "m.nnilc")
    assert nn.TrainedEffortModel.load(tmp_path / "m.nnilc").training.loss_curve == m2.training.loss_curve


def test_paper_preset_is_the_papers_network():
    p = nn.PAPER_SETTINGS
    assert (p.hidden, p.features, p.epochs, p.batch_size, p.activation) == ((8, 16, 8), ("position", "velocity"),
                                                                            100, 128, "relu")


# --------------------------------------------------------------------------- the [nn] table: presets and seeding keys


def _cfg(nn_table, seeding=None):
    from nnilc_opt.config import parse_config

    base = {"task": {"reference": "sine:0.5:20", "duration_s": 2.0},
            "variants": {"a": {"law": {"type": "plant-inversion"}, "seeding": seeding or {"mode": "linear+nn"}}}}
    if nn_table is not None:
        base["nn"] = nn_table
    return parse_config(base)


def test_presets_choose_the_training_design():
    from nnilc_opt.nn.workflow import WIDE_AMPLITUDES_MM, parse_nn

    law = {"type": "plant-inversion"}
    wide = parse_nn(_cfg({"train_law": law}))
    paper = parse_nn(_cfg({"train_law": law, "preset": "paper"}))
    assert len(wide.references) == 26 and {r.kind for r in wide.references} == {"sine", "triangle"}
    assert {r.amplitude_mm for r in wide.references if r.kind == "sine"} == set(WIDE_AMPLITUDES_MM)
    assert len(paper.references) == 30 and {r.amplitude_mm for r in paper.references} == {20.0}
    assert min(r.frequency_hz for r in paper.references) == 0.5 and max(r.frequency_hz for r in paper.references) == 0.9
    assert wide.settings == paper.settings == {}  # both: the paper's network and inputs
    explicit = parse_nn(_cfg({"train_law": law, "train_frequencies_hz": {"start": 0.5, "stop": 0.9, "count": 3}}))
    assert [r.frequency_hz for r in explicit.references] == [0.5, 0.7, 0.9]  # given keys override the preset
    with pytest.raises(ConfigError, match="nn.preset"):
        parse_nn(_cfg({"train_law": law, "preset": "wide"}))
    with pytest.raises(ConfigError, match="nn.preset"):
        parse_nn(_cfg({"model": "m.nnilc", "preset": "paper"}))


def test_seeding_keys_reach_the_seeder(small):
    from nnilc_opt.nn.workflow import build_seeders

    rig, q, refs, R, m = small
    s = build_seeders(_cfg(None, {"mode": "linear+nn", "domain_policy": "fallback", "min_coverage": 0.5}), m)["a"]
    assert (s.domain_policy, s.min_coverage, s.announce) == ("fallback", 0.5, None)
    with pytest.raises(ConfigError, match="seeding.domain_policy"):
        build_seeders(_cfg(None, {"mode": "linear+nn", "domain_policy": "always"}), m)
    loud = build_seeders(_cfg(None, {"mode": "linear+nn"}), m, announce=True)["a"]
    assert loud.announce == "[a]"


def test_run_reports_each_seeding_decision(tmp_path, capsys, small):
    """``nnilc-opt run``: one stderr line per seed (coverage, distance, predicted MSEs) and ``seeding`` in metrics."""
    from nnilc_opt.cli import main

    rig, q, refs, R, m = small
    m.save(tmp_path / "m.nnilc")
    (tmp_path / "c.toml").write_text(
        '[rig]\npreset = "voice-coil"\nfriction = "default"\n[task]\nduration_s = 2.0\n'
        '[[task.schedule]]\nreference = "sine:0.6:20"\ntrials = 1\n[[task.schedule]]\nreference = "sine:1.5:60"\ntrials = 1\n'
        '[variants.pi.law]\ntype = "plant-inversion"\n[variants.pi.seeding]\nmode = "linear+nn"\n'
        f'[nn]\nmodel = "{tmp_path / "m.nnilc"}"\n')
    assert main(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "seed at trial" in ln]
    assert len(lines) == 2 and "coverage 1.00" in lines[0] and "linear:fallback" in lines[1], lines
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    src = [d["seed_source"] for d in doc["seeding"]["pi"]]
    assert src[0] == "linear+nn" and src[1].startswith("linear:fallback")
    assert doc["seeding"]["pi"][1]["seed_range_distance"] > 1.0
    assert main(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out2"), "--quiet"]) == 0
    assert "seed at trial" not in capsys.readouterr().err


def test_train_nn_records_final_loss_curve_and_domain(tmp_path):
    from nnilc_opt.nn.workflow import train_main

    (tmp_path / "t.toml").write_text(
        '[rig]\npreset = "voice-coil"\nfriction = "default"\n[task]\nreference = "sine:0.5:20"\nduration_s = 1.0\n'
        '[law]\ntype = "plant-inversion"\n[nn]\ntrain_law = { type = "plant-inversion", beta = 0.8, q = { type = "butterworth", order = 4, cutoff_hz = 70.0 } }\n'
        'train_references = ["sine:0.6:15", "triangle:0.8:10"]\ntrain_trials = 3\nepochs = 3\n')
    doc = train_main(tmp_path / "t.toml", tmp_path / "out", quiet=True)
    saved = json.loads((tmp_path / "out" / "training.json").read_text())
    assert saved["final_loss"] is not None and saved["final_loss"] > 0 and len(saved["loss_curve"]) == 3
    assert (tmp_path / "out" / "training_curve.png").stat().st_size > 5000
    assert saved["domain"]["extra"]["lifted_residual_ratio"] > 0
    m = nn.TrainedEffortModel.load(tmp_path / "out" / "effort_model.nnilc")
    assert m.domain.references == ("sine:0.6:15", "triangle:0.8:10") and doc["final_loss"] == m.training.final_loss
