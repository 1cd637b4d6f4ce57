"""Identification (IDIM-LS) and closed-loop replay: EMPS acceptance figures and synthetic truth.

The EMPS tests read the measured benchmark record from the repository's sibling
folder ``../shared/data/emps`` and are skipped when it is absent.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nnilc_opt.errors import ConfigError, ParameterError
from nnilc_opt.rig.identify import (
    IdentificationOptions,
    closed_loop_fits,
    emps_rig_parameters,
    identify,
    identify_main,
    simulate_campaign,
)
from nnilc_opt.io import CampaignLog, TrialLog, import_mat, read_campaign, write_campaign
from nnilc_opt.rig.replay import CascadeController, simulate_loop
from nnilc_opt.sim import RigidBodyFriction

EMPS_DIR = Path(__file__).parents[2] / "shared" / "data" / "emps"
EMPS_MAT = EMPS_DIR / "DATA_EMPS.mat"
EMPS_MAP = Path(__file__).parents[1] / "examples" / "emps_map.toml"
# Published IDIM-LS values (Janot, Gautier & Brunot 2019, section 3.4 and 4.2).
PUBLISHED = {"M_kg": 95.1089, "Fv_Ns_per_m": 203.5034, "Fc_N": 20.3935, "offset_N": -3.1648}
PUBLISHED_ASYM = {"Fv_pos_Ns_per_m": 166.7061, "Fc_pos_N": 20.1440, "Fv_neg_Ns_per_m": 240.4236,
                  "Fc_neg_N": 20.6277}

needs_emps = pytest.mark.skipif(not EMPS_MAT.is_file(),
                                reason=f"EMPS benchmark data not found at {EMPS_MAT} (sibling folder ../shared)")


@pytest.fixture(scope="module")
def emps() -> CampaignLog:
    if not EMPS_MAT.is_file():
        pytest.skip(f"EMPS benchmark data not found at {EMPS_MAT} (sibling folder ../shared)")
    return import_mat(EMPS_MAT, map=EMPS_MAP)


@pytest.fixture(scope="module")
def emps_result(emps: CampaignLog):
    return identify(emps)


# --------------------------------------------------------------------- EMPS

@needs_emps
def test_emps_trials_detected(emps: CampaignLog) -> None:
    assert [tr.n_samples for tr in emps.trials] == [6240, 6240, 6240, 6121]
    assert [tr.complete for tr in emps.trials] == [True, True, True, False]
    assert emps.attrs["split"]["trial_length"] == 6240
    assert emps.attrs["split"]["partial_samples"] == 6121
    assert sum(tr.n_samples for tr in emps.trials) == 24841  # nothing dropped
    assert emps.position_unit == "mm"


@needs_emps
def test_emps_acceptance(emps_result) -> None:
    r = emps_result
    for key, ref in PUBLISHED.items():
        if key != "offset_N":
            assert getattr(r, key) == pytest.approx(ref, rel=0.02), key
    assert r.offset_N == pytest.approx(PUBLISHED["offset_N"], rel=0.05)
    assert r.trials == 3 and r.trial_indices == (0, 1, 2)
    assert r.position_fit_rel <= 1e-3
    assert r.error_trace_fit_rel <= 0.02
    assert r.tracking_error_rms_mm == pytest.approx(0.577, abs=0.005)
    assert r.tracking_error_rms_mm_sim == pytest.approx(r.tracking_error_rms_mm, rel=0.01)
    assert r.condition_number == pytest.approx(26.0, abs=1.0)   # benchmark: 25.99
    assert r.idim_rel_err == pytest.approx(0.0408, abs=0.003)   # benchmark: 4.08 %
    d = r.to_json_dict()
    for key in ("M_kg", "Fv_Ns_per_m", "Fc_N", "offset_N", "trials", "position_fit_rel", "error_trace_fit_rel"):
        assert key in d
    assert json.loads(json.dumps(d)) == d


@needs_emps
def test_emps_asymmetric_friction(emps: CampaignLog) -> None:
    r = identify(emps, IdentificationOptions(friction="asymmetric"))
    for key, ref in PUBLISHED_ASYM.items():
        assert getattr(r, key) == pytest.approx(ref, rel=0.02), key
    assert r.M_kg == pytest.approx(95.1540, rel=0.02)
    assert r.idim_rel_err < identify(emps).idim_rel_err        # the asymmetric model fits better
    assert r.position_fit_rel <= 1e-3 and r.error_trace_fit_rel <= 0.02


@needs_emps
def test_emps_cross_validation(emps: CampaignLog) -> None:
    r = identify(emps.select([0, 1]), validate=emps.select([2]))
    assert r.trials == 2
    for key in ("M_kg", "Fv_Ns_per_m", "Fc_N"):
        assert getattr(r, key) == pytest.approx(PUBLISHED[key], rel=0.02), key
    v = r.validation
    assert v is not None and v["trial_indices"] == [2]
    assert v["position_fit_rel"] <= 1e-3
    assert v["error_trace_fit_rel"] <= 0.02
    assert "validation" in r.to_json_dict()


@needs_emps
def test_emps_identify_main_json(capsys: pytest.CaptureFixture[str], tmp_path: Path, emps: CampaignLog) -> None:
    out = identify_main(EMPS_MAT, EMPS_MAP, json_out=True)
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(json.dumps(out))
    assert out["trials"] == 3
    assert out["trials_detected"]["partial"] == [{"index": 3, "samples": 6121}]
    # Same answer from the HDF5 log, with cross-validation on a second file.
    h5 = write_campaign(tmp_path / "emps.h5", emps)
    val = write_campaign(tmp_path / "emps_trial2.h5", emps.select([2]))
    out2 = identify_main(h5, None, json_out=False, validate_path=val)
    assert "M      =" in capsys.readouterr().out
    assert out2["M_kg"] == out["M_kg"]
    assert out2["validation"]["trial_indices"] == [2]


@needs_emps
def test_emps_rig_parameters(emps_result) -> None:
    p = emps_rig_parameters(emps_result)
    assert p["M_kg"] == emps_result.M_kg and p["C_Ns_per_m"] == emps_result.Fv_Ns_per_m
    assert p["Ks_N_per_m"] == 0.0
    assert p["gtau_N_per_V"] == pytest.approx(35.15, rel=1e-3)
    assert (p["kp_per_s"], p["kv_V_s_per_m"]) == (160.18, 243.45)
    assert (p["u_min_V"], p["u_max_V"]) == (-10.0, 10.0)
    assert p["Fc_N"] == emps_result.Fc_N and p["offset_N"] == emps_result.offset_N


@needs_emps
def test_emps_simulated_campaign_matches_reported_fit(emps: CampaignLog, emps_result, tmp_path: Path) -> None:
    sim = simulate_campaign(emps_result.body(), emps.select([0, 1, 2]))
    assert sim.source == "simulator"
    back = read_campaign(write_campaign(tmp_path / "sim.h5", sim))   # simulator logs share the format
    assert back == sim
    r = np.concatenate([tr.channels["reference"] for tr in emps.trials[:3]])
    y = np.concatenate([tr.channels["measured_output"] for tr in emps.trials[:3]])
    ys = np.concatenate([tr.channels["measured_output"] for tr in sim.trials])
    fits = closed_loop_fits(r, y, ys)
    assert fits["position_fit_rel"] == pytest.approx(emps_result.position_fit_rel, rel=1e-9)
    assert fits["error_trace_fit_rel"] == pytest.approx(emps_result.error_trace_fit_rel, rel=1e-9)


@needs_emps
def test_emps_stribeck_option_runs(emps: CampaignLog) -> None:
    r = identify(emps, IdentificationOptions(friction="stribeck"))
    assert r.Fs_N is not None and r.vs_m_per_s is not None
    assert r.M_kg == pytest.approx(PUBLISHED["M_kg"], rel=0.02)
    assert r.position_fit_rel <= 1e-3 and r.error_trace_fit_rel <= 0.02


# --------------------------------------------------------------------- synthetic truth

TS = 1e-3
CTRL = CascadeController(kp=160.18, kv=243.45, gtau=35.15, ts=TS)
CTRL_DESC = {"type": "emps_cascade_pd", "kp": 160.18, "kv": 243.45, "gtau": 35.15,
             "units": {"kp": "1/s", "kv": "V/(m/s)", "gtau": "N/V"}}


def bang_bang(speeds, accel: float, cruise_s: float) -> np.ndarray:
    """Reference (m) of back-and-forth moves with bang-bang acceleration and varied cruise speeds."""
    a = []
    for i, v in enumerate(speeds):
        s = 1.0 if i % 2 == 0 else -1.0
        na = int(round(v / accel / TS))
        a += [s * accel] * na + [0.0] * int(round(cruise_s / TS)) + [-s * accel] * na
    vel = np.cumsum(a) * TS
    return np.cumsum(vel) * TS


def synthetic_campaign(body: RigidBodyFriction, ref_m: np.ndarray, n_trials: int = 3, **sim_kw) -> CampaignLog:
    sim = simulate_loop(body, CTRL, ref_m, 0.0, 0.0, **sim_kw)
    n = ref_m.size
    trials = tuple(
        TrialLog(index=j, channels={"reference": ref_m * 1e3, "measured_output": sim.q_m * 1e3,
                                    "command": sim.command_V, "learned_signal": np.zeros(n)},
                 reference_id="bb", t0=j * n * TS)
        for j in range(n_trials))
    units = {"time": "s", "reference": "mm", "measured_output": "mm", "command": "V", "learned_signal": "V"}
    return CampaignLog(ts=TS, units=units, command_limits=(-10.0, 10.0), controller=CTRL_DESC,
                       architecture="parallel", trials=trials, source="simulator")


SPEEDS = (0.05, 0.2, 0.1, 0.15, 0.2, 0.05)


def _rel(result, truth: dict[str, float]) -> dict[str, float]:
    return {k: abs(getattr(result, k) / v - 1.0) for k, v in truth.items()}


def test_synthetic_recovery_benchmark_idim() -> None:
    truth = {"M_kg": 80.0, "Fv_Ns_per_m": 150.0, "Fc_N": 15.0, "offset_N": 2.0}
    body = RigidBodyFriction.symmetric(80.0, 150.0, 15.0, 2.0)
    c = synthetic_campaign(body, bang_bang(SPEEDS, accel=1.0, cruise_s=0.8))
    r = identify(c)
    assert max(_rel(r, truth).values()) < 0.01, _rel(r, truth)
    assert r.position_fit_rel < 1e-4


def test_synthetic_recovery_zoh_alignment() -> None:
    # Aggressive moves: the benchmark's same-sample IDIM is biased here (Fv by ~1.5 %,
    # the half-sample ZOH effect), the ZOH-aligned IDIM is not.
    truth = {"M_kg": 80.0, "Fv_Ns_per_m": 150.0, "Fc_N": 15.0, "offset_N": 2.0}
    body = RigidBodyFriction.symmetric(80.0, 150.0, 15.0, 2.0)
    c = synthetic_campaign(body, bang_bang(SPEEDS, accel=2.0, cruise_s=0.4))
    r = identify(c, IdentificationOptions(force_alignment="zoh"))
    assert max(_rel(r, truth).values()) < 0.002, _rel(r, truth)
    biased = identify(c)
    assert 0.005 < abs(biased.Fv_Ns_per_m / 150.0 - 1.0) < 0.03


def test_synthetic_recovery_asymmetric() -> None:
    truth = {"M_kg": 80.0, "Fv_pos_Ns_per_m": 120.0, "Fv_neg_Ns_per_m": 180.0, "Fc_pos_N": 14.0, "Fc_neg_N": 17.0}
    body = RigidBodyFriction(M_kg=80.0, Fv_pos=120.0, Fv_neg=180.0, Fc_pos=14.0, Fc_neg=17.0)
    c = synthetic_campaign(body, bang_bang(SPEEDS + (0.02, 0.01), accel=2.0, cruise_s=0.4))
    r = identify(c, IdentificationOptions(friction="asymmetric", force_alignment="zoh"))
    assert max(_rel(r, truth).values()) < 0.01, _rel(r, truth)


def test_synthetic_recovery_stribeck() -> None:
    body = RigidBodyFriction(M_kg=80.0, Fv_pos=150.0, Fv_neg=150.0, Fc_pos=15.0, Fc_neg=15.0, offset_N=2.0,
                             Fs_N=25.0, vs_m_per_s=0.01)
    c = synthetic_campaign(body, bang_bang(SPEEDS + (0.02, 0.01), accel=2.0, cruise_s=0.4), substeps=20)
    r = identify(c, IdentificationOptions(friction="stribeck", force_alignment="zoh"))
    rel = _rel(r, {"M_kg": 80.0, "Fv_Ns_per_m": 150.0, "Fc_N": 15.0, "offset_N": 2.0})
    assert max(rel.values()) < 0.01, rel
    # The Stribeck shape is seen only on the few low-speed passages: looser.
    assert r.Fs_N == pytest.approx(25.0, rel=0.03)
    assert r.vs_m_per_s == pytest.approx(0.01, rel=0.03)


def test_synthetic_cross_validation_on_other_reference() -> None:
    body = RigidBodyFriction.symmetric(80.0, 150.0, 15.0, 2.0)
    train = synthetic_campaign(body, bang_bang(SPEEDS, accel=1.0, cruise_s=0.8))
    test = synthetic_campaign(body, bang_bang((0.12, 0.07, 0.18), accel=1.5, cruise_s=0.5), n_trials=1)
    r = identify(train, validate=test)
    assert r.validation["position_fit_rel"] < 1e-4
    assert r.validation["error_trace_fit_rel"] < 0.01


# --------------------------------------------------------------------- simulator identities

def test_moreau_converges_to_exact() -> None:
    body = RigidBodyFriction(M_kg=80.0, Fv_pos=120.0, Fv_neg=180.0, Fc_pos=14.0, Fc_neg=17.0, offset_N=1.0)
    ref = bang_bang((0.1, 0.05), accel=2.0, cruise_s=0.2)
    exact = simulate_loop(body, CTRL, ref, 0.0, 0.0, method="exact")
    errs = []
    for substeps in (20, 200):
        m = simulate_loop(body, CTRL, ref, 0.0, 0.0, method="moreau", substeps=substeps)
        errs.append(np.max(np.abs(m.q_m - exact.q_m)) / np.max(np.abs(exact.q_m)))
    assert errs[1] < 1e-6
    assert errs[1] < 0.2 * errs[0]  # first-order convergence (stick-slip events)


def test_stiction_holds_exactly() -> None:
    # Net force below the Coulomb level: the body must not creep at all.
    body = RigidBodyFriction.symmetric(80.0, 150.0, 15.0, 0.0)
    q0 = 0.01
    ref = np.full(500, q0 + 1e-6)       # 1 um error -> kp*kv*1e-6*gtau = 1.4 N < 15 N
    for method in ("exact", "moreau"):
        sim = simulate_loop(body, CTRL, ref, q0, 0.0, method=method)
        assert np.all(sim.q_m == q0) and np.all(sim.v_m_per_s == 0.0)


def test_exact_matches_linear_solution_without_friction() -> None:
    # Open-loop check of the interval formula through a saturated loop: with u pinned at
    # +10 V and Fc = 0, v(t) = vinf (1 - exp(-t Fv/M)).
    body = RigidBodyFriction.symmetric(50.0, 100.0, 0.0, 0.0)
    sim = simulate_loop(body, CTRL, np.full(300, 10.0), 0.0, 0.0)
    assert np.all(sim.command_V == 10.0)
    t = np.arange(300) * TS
    vinf = 10.0 * 35.15 / 100.0
    assert np.allclose(sim.v_m_per_s, vinf * (1 - np.exp(-t * 100.0 / 50.0)), rtol=0, atol=1e-12)


def test_serial_learned_signal_shifts_reference() -> None:
    body = RigidBodyFriction.symmetric(80.0, 150.0, 15.0, 2.0)
    ref = bang_bang((0.1,), accel=2.0, cruise_s=0.2)
    learned = 1e-4 * np.sin(np.arange(ref.size) * 0.01)
    base = synthetic_campaign(body, ref, n_trials=1)
    tr = base.trials[0]
    ch = dict(tr.channels)
    ch["learned_signal"] = learned * 1e3
    units = dict(base.units)
    units["learned_signal"] = "mm"
    serial = CampaignLog(ts=TS, units=units, command_limits=(-10, 10), controller=CTRL_DESC, architecture="serial",
                         trials=(TrialLog(index=0, channels=ch, reference_id="bb"),))
    sim = simulate_campaign(body, serial, IdentificationOptions(segments="trial"))
    q0 = float(tr.channels["measured_output"][0]) * 1e-3
    shifted = simulate_loop(body, CTRL, ref + learned, q0, 0.0).q_m * 1e3
    unshifted = simulate_loop(body, CTRL, ref, q0, 0.0).q_m * 1e3
    y = sim.trials[0].channels["measured_output"]
    # Equal up to the initial-velocity estimate from the filtered measurement (a few um/s here);
    # the learned signal itself moves the trajectory by ~0.1 mm.
    assert np.max(np.abs(y - shifted)) < 1e-4
    assert np.max(np.abs(y - unshifted)) > 5e-2


# --------------------------------------------------------------------- errors

def test_bad_options_and_controller() -> None:
    with pytest.raises(ConfigError, match="friction"):
        IdentificationOptions(friction="lugre")
    with pytest.raises(ConfigError, match="border"):
        IdentificationOptions(border=0)
    body = RigidBodyFriction.symmetric(80.0, 150.0, 15.0, 2.0)
    c = synthetic_campaign(body, bang_bang((0.1, 0.1), accel=2.0, cruise_s=0.2), n_trials=1)
    bad = CampaignLog(ts=TS, units=c.units, command_limits=(-10, 10), controller={"kp": 1.0},
                      architecture="parallel", trials=c.trials)
    with pytest.raises(ConfigError, match=r"controller\.kv"):
        identify(bad)
    with pytest.raises(ParameterError, match="M_kg"):
        RigidBodyFriction.symmetric(-1.0, 1.0, 1.0)
    with pytest.raises(ParameterError, match="Stribeck|Fs_N"):
        RigidBodyFriction(M_kg=1.0, Fv_pos=0, Fv_neg=0, Fc_pos=0, Fc_neg=0, Fs_N=1.0)
    assert math.isfinite(identify(c).M_kg)
