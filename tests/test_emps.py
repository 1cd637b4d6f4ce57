"""The EMPS rig as a preset: identified model, ILC on the measured reference, replay of its log."""

from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from nnilc_opt.config import load_config
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import EMPS_IDENTIFIED, rig_preset
from nnilc_opt.signals import SampledReference
from nnilc_opt.sim import simulate_trial

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "emps" / "DATA_EMPS.mat"
pytestmark = pytest.mark.skipif(not DATA.exists(), reason=f"EMPS data not found at {DATA}")


@pytest.fixture(scope="module")
def emps_reference():
    d = sio.loadmat(DATA)
    qg, qm = d["qg"].ravel() * 1e3, d["qm"].ravel() * 1e3
    r = qg[:6240]
    return r - r[0], float(np.sqrt(np.mean((qg[:6240] - qm[:6240]) ** 2)))


def test_preset_matches_identification_of_the_data():
    from nnilc_opt.rig.identify import identify
    from nnilc_opt.io import import_mat
    from nnilc_opt.io.mapfile import load_map

    res = identify(import_mat(DATA, load_map(ROOT / "examples" / "emps_map.toml")))
    assert res.M_kg == pytest.approx(EMPS_IDENTIFIED["M_kg"], rel=1e-4)
    assert res.Fv_Ns_per_m == pytest.approx(EMPS_IDENTIFIED["Fv_Ns_per_m"], rel=1e-4)
    assert res.Fc_N == pytest.approx(EMPS_IDENTIFIED["Fc_N"], rel=1e-4)


def test_preset_reproduces_measured_tracking_error(emps_reference):
    r, measured_rms = emps_reference
    tr = simulate_trial(rig_preset("emps"), r, seed=0)
    assert measured_rms == pytest.approx(0.577, abs=1e-3)
    assert tr.rmse_mm == pytest.approx(measured_rms, rel=0.01)


@pytest.mark.parametrize("variant", ["plant-inversion", "constrained-noilc"])
def test_ilc_cuts_emps_tracking_error_10x_within_10_trials(emps_reference, variant):
    r, measured_rms = emps_reference
    cfg = load_config(ROOT / "examples" / "emps_ilc.toml")
    law = next(v.law for v in cfg.variants if v.name == variant)
    rig = cfg.model
    c = run_campaign(law, rig, SimulatedPlant(rig), Schedule.single(SampledReference(r, rig.ts, "emps-qg"), 11))
    rms = np.sqrt(c.series("mse_mm2"))
    assert rms[10] <= measured_rms / 10
    for rec in c.records:
        assert np.all(np.abs(rec.trial.v_applied) <= 10.0)
    if variant == "constrained-noilc":
        assert max(c.series("max_abs_command_V")) <= 10.0  # the requested command, every trial


def test_replay_of_the_emps_log_gives_a_safe_next_trial(tmp_path):
    from nnilc_opt.cli import main
    from nnilc_opt.io import import_mat, write_campaign
    from nnilc_opt.io.mapfile import load_map

    camp = import_mat(DATA, load_map(ROOT / "examples" / "emps_map.toml"))
    full = camp.select([t.index for t in camp.trials if t.complete])
    log = tmp_path / "emps.h5"
    write_campaign(log, full)
    cfg_path = tmp_path / "emps.toml"
    cfg_path.write_text((ROOT / "examples" / "emps_ilc.toml").read_text())
    out = tmp_path / "next.csv"
    assert main(["replay", str(log), "--config", str(cfg_path), "--out", str(out), "--variant", "constrained-noilc"]) == 0
    data = np.loadtxt(out, delimiter=",")
    assert data.shape == (6240, 4)
    assert np.max(np.abs(data[:, 3])) <= 10.0


def test_replay_reads_the_mat_log_directly_with_its_map(tmp_path, capsys):
    """The lab's own .mat file, no conversion: the controller replay explains the real command to
    well within the default tolerance, and the next table is safe."""
    import json

    from nnilc_opt.cli import main

    out = tmp_path / "next.csv"
    argv = ["replay", str(DATA), "--map", str(ROOT / "examples" / "emps_map.toml"), "--config",
            str(ROOT / "examples" / "emps_ilc.toml"), "--variant", "constrained-noilc", "--out", str(out),
            "--trials", "0-2"]
    assert main(argv) == 0, capsys.readouterr().err
    doc = json.loads(capsys.readouterr().out)
    assert doc["from_trial"] == 2 and doc["max_abs_predicted_command_V"] <= 10.0
    # without the map the same file is refused with the flag named
    assert main([a for a in argv if a not in ("--map", str(ROOT / "examples" / "emps_map.toml"))]) == 2
    assert "--map" in capsys.readouterr().err
