"""The EMPS NN-seeding study (studies/emps_nn.py): its pieces, and its quick form as a smoke test.

Needs the measured EMPS logs (NNILC_OPT_DATA_DIR or the checkout's ../shared/data) for the data tests and
torch for the smoke test; each is skipped with its reason otherwise.
"""

import json

import numpy as np
import pytest

from nnilc_opt.nn import LinearPart
from nnilc_opt.config import load_config
from nnilc_opt.loop import LinearPlant
from nnilc_opt.plant import rig_preset
from nnilc_opt.resources import data_file, example_path
from nnilc_opt.rig.identify import identify
from nnilc_opt.io.load import load_log
from nnilc_opt.rig.replay import controller_from_log, simulate_loop
from studies import emps_nn

PLAIN, _why = data_file("emps", "DATA_EMPS.mat")
PULSES, _why_p = data_file("emps", "DATA_EMPS_PULSES.mat")
needs_data = pytest.mark.skipif(PLAIN is None, reason=_why or "EMPS data present")
needs_pulses = pytest.mark.skipif(PULSES is None, reason=_why_p or "EMPS pulses data present")
TS = 1e-3


@pytest.fixture(scope="module")
def emps():
    camp = load_log(PLAIN, example_path("emps_map.toml"), include_partial=True)
    body = identify(camp).body()
    ctrl = controller_from_log(camp.controller, camp.ts, camp.command_limits)
    tr = camp.trials[0]
    return camp, body, ctrl, tr.channels["reference"], tr.channels["measured_output"]


# --- references -------------------------------------------------------------------------------------------

def test_moves_reach_each_waypoint_at_the_commanded_speed_and_acceleration():
    r = emps_nn._moves([0.0, 100.0], 80.0, 600.0, 0.2, 6000, TS)
    v = np.diff(r) / TS
    a = np.diff(v) / TS
    assert r[0] == 0.0 and r.max() == pytest.approx(100.0, abs=1e-9) and r.min() == pytest.approx(0.0, abs=1e-9)
    assert np.max(np.abs(v)) == pytest.approx(80.0, rel=1e-3)
    assert np.percentile(np.abs(a), 99.5) == pytest.approx(600.0, rel=0.02)
    # dwell: 200 samples at 100 mm
    assert np.sum(np.abs(r - 100.0) < 1e-12) >= 200


def test_moves_short_stroke_is_triangular():
    r = emps_nn._moves([0.0, 2.0], 150.0, 500.0, 0.0, 400, TS)
    vpeak = np.max(np.abs(np.diff(r) / TS))
    assert vpeak == pytest.approx(np.sqrt(2.0 * 500.0), rel=0.02) and vpeak < 150.0  # sqrt(D a): never cruises


def test_training_family_excludes_the_measured_reference_and_stays_in_the_axis_range():
    refs, params = emps_nn.training_family(16, 4000, TS, seed=0)
    assert len(refs) == 16 and {p["shape"] for p in params} == {"dwell", "reversal", "triangle", "cosine"}
    for r, p in zip(refs, params):
        v = np.gradient(r, TS)
        assert r[0] == 0.0 and abs(v[0]) < 1.0          # starts at rest at 0 mm, like the replay plant
        assert -1e-9 <= r.min() and r.max() <= 250.0 + 1e-9
        assert np.max(np.abs(v)) <= 150.0 + 1e-6
        if p["shape"] != "cosine":
            assert abs(p["acc_mm_s2"] - emps_nn.MEASURED_ACC_MM_S2) > 0.1 * emps_nn.MEASURED_ACC_MM_S2
            assert all(abs(p["v_max_mm_s"] - s) > 0.05 * s for s in emps_nn.MEASURED_SPEEDS_MM_S)


def test_training_family_is_determined_by_its_seed():
    a, _ = emps_nn.training_family(4, 1000, TS, seed=3)
    b, _ = emps_nn.training_family(4, 1000, TS, seed=3)
    c, _ = emps_nn.training_family(4, 1000, TS, seed=4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_regions_partition_the_trial():
    r = emps_nn._moves([0.0, 50.0, 120.0, 50.0], 100.0, 800.0, 0.0, 3000, TS)
    m = emps_nn.regions(r, TS)
    counts = sum(x.astype(int) for x in m.values())
    assert np.all(counts == 1)
    assert m["reversal"].any() and m["stop"].any() and m["start"][:emps_nn.REGION_HALF_WIDTH].all()


# --- the two first-trial predictions agree where they must ---------------------------------------------------

def test_lifted_and_replay_anchored_predictions_coincide_on_a_linear_plant():
    rig = rig_preset("emps")
    N = 1500
    r = emps_nn._moves([0.0, 40.0], 60.0, 700.0, 0.1, N, TS)
    plant = LinearPlant(rig, N)
    rng = np.random.default_rng(0)
    e_meas = plant.run(r, np.zeros(N), 0).e + 0.01 * rng.standard_normal(N)  # a "real" trial with extra error
    u = 0.05 * np.sin(np.arange(N) * 2 * np.pi * 2 * TS)
    res = emps_nn._first_trial(e_meas, plant.loop.G, plant, r, {"u": u, "zero": np.zeros(N)})
    assert res["u"]["lifted_mm"] == pytest.approx(res["u"]["replay_anchored_mm"], rel=1e-9)
    assert res["zero"]["lifted_mm"] == pytest.approx(float(np.sqrt(np.mean(e_meas ** 2))), rel=1e-12)
    assert res["u"]["lifted_mm"] != pytest.approx(res["zero"]["lifted_mm"], rel=1e-3)


# --- on the measured data ------------------------------------------------------------------------------------

@needs_data
def test_replay_plant_is_the_exact_replay_with_the_learned_signal_added_to_the_reference(emps):
    camp, body, ctrl, r, y = emps
    plant = emps_nn.ReplayPlant(rig_preset("emps"), body, ctrl, q0_m=y[0] * 1e-3, v0_m_per_s=0.01)
    u = 0.02 * np.cos(np.arange(r.size) * 2 * np.pi * TS)
    tr = plant.run(r, u, 0)
    s = simulate_loop(body, ctrl, (r + u) * 1e-3, y[0] * 1e-3, 0.01)
    np.testing.assert_array_equal(tr.y, s.q_m * 1e3)
    np.testing.assert_array_equal(tr.v_applied, s.command_V)
    assert np.max(np.abs(tr.v_applied)) <= ctrl.u_max


@needs_data
def test_replay_plant_reproduces_the_measured_trial(emps):
    camp, body, ctrl, r, y = emps
    plant = emps_nn.ReplayPlant(rig_preset("emps"), body, ctrl, q0_m=y[0] * 1e-3, v0_m_per_s=(y[1] - y[0]) * 1e-3 / TS)
    e = plant.run(r, np.zeros(r.size), 0).e
    fit = np.linalg.norm(e - (r - y)) / np.linalg.norm(r - y)
    assert fit < 0.005  # measured 0.0027 (docs/identification.md: 0.28 % over trials 0-2)


@needs_data
def test_unfiltered_linear_part_rings_on_emps_and_the_q_filtered_one_does_not(emps):
    """Why the study Q-filters every seed: the EMPS loop's sampling zero at -0.9993 (see docs/nn.md)."""
    camp, body, ctrl, r, y = emps
    rig = rig_preset("emps")
    plant = emps_nn.ReplayPlant(rig, body, ctrl, q0_m=y[0] * 1e-3, v0_m_per_s=(y[1] - y[0]) * 1e-3 / TS)
    ul = LinearPart(rig, r.size)(r)
    q = load_config(example_path("emps_ilc.toml")).variants[0].law.resolved_q(TS)
    e_raw = plant.run(r, ul, 0).e
    e_q = plant.run(r, q.apply(ul), 0).e
    rms = lambda x: float(np.sqrt(np.mean(x ** 2)))
    assert rms(e_raw) > 1.0 > 0.05 > rms(e_q)  # measured 7.54 and 0.016 mm
    assert rms(e_q) < rms(r - y) / 10


@needs_pulses
def test_pulse_train_is_the_logged_pulses_channel():
    pl = load_log(PULSES, example_path("emps_pulses_map.toml"), include_partial=True)
    N = pl.trials[0].n_samples
    for j, tr in enumerate(pl.trials):
        np.testing.assert_allclose(emps_nn.pulse_train(j, tr.n_samples, N), tr.channels["pulses"], rtol=0, atol=1e-9)
    assert not np.array_equal(emps_nn.pulse_train(0, N, N), emps_nn.pulse_train(1, N, N))  # not trial-synchronous


# --- the study's quick form ---------------------------------------------------------------------------------

@needs_data
def test_emps_nn_quick(tmp_path):
    pytest.importorskip("torch")
    assert emps_nn.__doc__ and "Question" in emps_nn.__doc__ and "Expected answer" in emps_nn.__doc__
    res = emps_nn.main(tmp_path, quick=True)
    for k in ("name", "claim", "reproduced", "summary", "figures", "metrics", "deviations"):
        assert k in res
    assert res["name"] == "emps_nn" and len(res["figures"]) >= 2
    for f in res["figures"]:
        assert (tmp_path / f).stat().st_size > 5000
    m = res["metrics"]
    json.dumps(m, default=float)
    ft = m["first_trial"]
    # what the real log implies, through the lifted model: the implied effort removes the error it was computed from
    assert ft["implied Q G^-1 e (oracle)"]["lifted_mm"] < ft["no seed"]["lifted_mm"] / 50
    assert ft["linear part Q u_l"]["lifted_mm"] < ft["no seed"]["lifted_mm"] / 10
    assert len(m["nn_first_trial"]["lifted_mm"]["values"]) == 2


def test_emps_nn_is_registered():
    from nnilc_opt.reproduce import STUDIES

    assert "emps_nn" in STUDIES


@needs_data
@pytest.mark.slow
def test_emps_nn_full_claim(tmp_path):
    """The full study (~25 s CPU): the NN seed beats the linear part on every one of 5 training seeds."""
    pytest.importorskip("torch")
    res = emps_nn.main(tmp_path, quick=False)
    nf, lin = res["metrics"]["nn_first_trial"], res["metrics"]["first_trial"]["linear part Q u_l"]
    assert len(nf["lifted_mm"]["values"]) == 5
    assert nf["lifted_mm"]["max"] < lin["lifted_mm"] and nf["replay_anchored_mm"]["max"] < lin["replay_anchored_mm"]
    assert res["reproduced"] is True
