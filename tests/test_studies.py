"""Smoke tests of the study scripts (quick forms) and of `nnilc-opt reproduce --quick`."""

import importlib
import json

import pytest

import studies
from nnilc_opt.cli import main


@pytest.mark.parametrize("name", [n for n in studies.STUDIES if n not in ("fig10_nn_augmented", "laws_compared", "nn_features", "emps_nn")])
def test_study_quick(name, tmp_path):
    mod = importlib.import_module(f"studies.{name}")
    assert mod.__doc__ and "Question" in mod.__doc__ and "Expected answer" in mod.__doc__
    res = mod.main(tmp_path, quick=True)
    for k in ("name", "claim", "reproduced", "summary", "figures", "metrics", "deviations"):
        assert k in res
    for f in res["figures"]:
        assert (tmp_path / f).stat().st_size > 5000
    json.dumps(res["metrics"], default=float)


def test_reproduce_quick_writes_report_figures_and_metrics(tmp_path):
    assert main(["reproduce", "--out", str(tmp_path), "--quick"]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    for k in ("fig5", "fig6", "fig7", "fig9", "fig10", "kalman", "laws"):
        assert k in m, k
    assert m["fig5"]["mse_mm2"] and m["fig10"]["per_law"]["pi"]["first_trial_mse_nn"]
    rep = (tmp_path / "REPORT.md").read_text()
    assert "## fig10" in rep and "Verdict" in rep
    assert len(list(tmp_path.glob("*.png"))) >= 10
