"""The shipped example configurations meet the acceptance figures of the ILC-laws issue."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nnilc_opt.cli import main

EX = Path(__file__).resolve().parents[1] / "examples"


def _run(name, tmp_path):
    out = tmp_path / name
    assert main(["run", str(EX / f"{name}.toml"), "--out", str(out), "--quiet"]) == 0
    return json.loads((out / "metrics.json").read_text())


def test_paper_single_task_gains_20_dB(tmp_path):
    m = _run("paper_single_task", tmp_path)
    assert m["law"] == "plant-inversion" and m["trials"] == 20
    gain_db = 10 * math.log10(m["mse_mm2"][0] / m["mse_mm2"][-1])
    assert gain_db >= 20.0


def test_constrained_noilc_gains_20_dB_within_limits(tmp_path):
    m = _run("constrained_noilc", tmp_path)
    gain_db = 10 * math.log10(m["mse_mm2"][0] / m["mse_mm2"][-1])
    assert gain_db >= 20.0
    assert max(m["max_abs_command_V"]) <= 1.5  # the *requested* command, every trial
    assert max(m["saturated_fraction"]) == 0.0
    # no trial missed the limits, held or fell back (a prediction error above its margin is marked, not hidden)
    assert all(s in ("optimal", "prediction-unreliable") for s in m["status"])
    # the prediction error of the command and the margin derived from it are reported per trial
    assert m["prediction_error_V"][0] is None and all(x >= 0 for x in m["prediction_error_V"][1:])
    assert all(mg >= 0.01 for mg in m["margin_V"])


def test_reference_change_jumps_and_recovers(tmp_path):
    m = _run("reference_change", tmp_path)
    assert m["reference_changes_after_trial"] == [10]
    for name, v in m["variants"].items():
        mse = v["mse_mm2"]
        assert mse[10] > 10 * mse[9], name  # the stale effort no longer fits the new reference
        assert mse[19] < 0.01 * mse[10], name  # and ILC recovers within ten trials
