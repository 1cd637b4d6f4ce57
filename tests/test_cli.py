"""The nnilc-opt command: simulate, run, errors."""

import json

import pytest

from nnilc_opt.cli import main


def test_simulate_writes_metrics_and_plot(tmp_path, capsys):
    assert main(["simulate", "--preset", "voice-coil", "--friction", "default", "--reference", "sine:0.5:20",
                 "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    for k in ("rmse_mm", "max_abs_command_V", "saturated_fraction"):
        assert k in m
    assert (tmp_path / "trial.png").stat().st_size > 10_000
    assert m["max_abs_command_V"] <= 1.5


def test_simulate_paper_table1_reports_inconsistency(tmp_path, capsys):
    assert main(["simulate", "--friction", "paper-table1", "--reference", "sine:0.5:20", "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["friction_diagnostic"]["consistent"] is False
    assert m["position_range_mm"] < 4.0
    assert "sigma1" in capsys.readouterr().err


def test_bad_reference_and_config_give_specific_errors(tmp_path, capsys):
    assert main(["simulate", "--reference", "square:1:2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "reference: expected one of 'sine:FREQ_HZ:AMP_MM" in err and "p2p:STROKE_MM:MOVE_S:DWELL_S" in err
    bad = tmp_path / "bad.toml"
    bad.write_text('[task]\nreference = "sine:0.5:20"\n[law]\ntype = "magic"\n')
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "law.type: expected one of" in capsys.readouterr().err
    bad.write_text('[task]\nreference = "sine:0.5:20"\n[law]\ntype = "plant-inversion"\nbeta = -1\n')
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "beta" in capsys.readouterr().err
    bad.write_text('[task]\nreference = "sine:0.5:20"\nfoo = 1\n[law]\ntype = "noilc"\n')
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "unknown key(s) ['foo']" in capsys.readouterr().err


def test_check_json_keys_and_plots(tmp_path, capsys):
    from pathlib import Path

    cfg = Path(__file__).resolve().parents[1] / "examples" / "plant_inversion.toml"
    assert main(["check", str(cfg), "--json", "--plot", str(tmp_path), "--N", "2000"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for k in ("asymptotic", "spectral_radius", "monotonic", "lifted_norm", "frequency_condition", "frequency_sup",
              "worst_frequency_hz", "q_dc_gain", "beta_range", "robust"):
        assert k in doc, k
    assert doc["monotonic"] is True and doc["lifted_norm"] < 1
    assert {"worst_lifted_norm", "worst_parameters"} <= set(doc["robust"])
    assert len(doc["plots"]) == 4 and all(Path(p).stat().st_size > 10_000 for p in doc["plots"])


def test_check_bad_stability_table(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[law]\ntype = "plant-inversion"\n[stability.uncertainty]\nM = 0.1\nmass = 2\n')
    assert main(["check", str(bad), "--json"]) == 2
    assert "unknown key(s) ['mass']" in capsys.readouterr().err
