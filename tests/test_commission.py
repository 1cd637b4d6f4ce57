"""Two rigs that are not the voice coil, from simulated logs to a GO configuration without Python code (issue 28).

A DC-motor position loop with a PID at 2 kHz and its electrical pole, and a two-mass resonant stage with a PI +
lead at 500 Hz, both with Coulomb friction and sensor noise: ``nnilc-opt simulate --config`` (the stand-in of
``examples/lab/``) logs fixed-controller trials, ``nnilc-opt commission`` identifies, checks and writes the GO
configuration and the first learned signal, and 20 trials of ``nnilc-opt run`` on the true plant converge.
"""

import json
import shutil
import tomllib
from pathlib import Path

import pytest

from nnilc_opt.cli import main
from nnilc_opt.cli.check import EXIT_GO, EXIT_NO_GO

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"

#: (base configuration, stand-in rig, logged references as (reference, duration_s))
RIGS = {
    "dc-motor": ("dc_motor_pid.toml", "lab/dc_motor_rig.toml",
                 [("multisine:0.5:8,1.5:4,3.5:2,7.5:1", 8.0), ("smooth-sine:1:20", 4.0), ("smooth-sine:2:5", 4.0)]),
    "two-mass": ("two_mass_pi_lead.toml", "lab/two_mass_rig.toml",
                 [("multisine:0.25:10,0.75:6,1.75:3,3.75:1", 16.0), ("smooth-sine:0.5:30", 6.0),
                  ("smooth-sine:1:8", 6.0)]),
}


def _toml_table(name: str, d: dict) -> list[str]:
    out = [f"[{name}]"]
    subs = []
    for k, v in d.items():
        if isinstance(v, dict):
            subs.append((f"{name}.{k}", v))
        else:
            out.append(f"{k} = {json.dumps(v)}")
    for n, v in subs:
        out += _toml_table(n, v)
    return out


@pytest.fixture(scope="module", params=sorted(RIGS))
def commissioned(request, tmp_path_factory):
    base, standin, refs = RIGS[request.param]
    tmp = tmp_path_factory.mktemp(request.param)
    logs = []
    for i, (ref, dur) in enumerate(refs):
        log = tmp / f"id{i}.h5"
        assert main(["simulate", "--config", str(EX / standin), "--reference", ref, "--duration", str(dur),
                     "--seed", str(i + 1), "--out", str(tmp / f"sim{i}"), "--log", str(log)]) == 0
        logs.append(str(log))
    rc = main(["commission", *logs, "--config", str(EX / base), "--out", str(tmp / "c")])
    return request.param, tmp, rc


def test_commission_is_go_and_writes_its_files(commissioned):
    _, tmp, rc = commissioned
    assert rc == EXIT_GO
    c = tmp / "c"
    for f in ("commissioned.toml", "identified.toml", "next.csv", "next.csv.json", "report.md", "commission.json",
              "first_signal.png", "identification.png"):
        assert (c / f).is_file(), f
    # the written configuration is GO in the check, by its exit status
    assert main(["check", str(c / "commissioned.toml")]) == EXIT_GO
    doc = json.loads((c / "commission.json").read_text())
    assert doc["go"] and doc["first_signal"]["status"] == "ok"
    assert doc["first_signal"]["predicted_violation_V"] == 0.0


def test_identified_parameters_within_5_percent(commissioned):
    name, tmp, _ = commissioned
    truth = tomllib.loads((EX / RIGS[name][1]).read_text())["rig"]
    got = json.loads((tmp / "c" / "commission.json").read_text())["identified"]
    for k in ("M", "C"):
        assert abs(got[k] / truth["plant"][k] - 1) < 0.05, (k, got[k], truth["plant"][k])
    assert abs(got["Fc"] / truth["friction_params"]["Fc"] - 1) < 0.05, got["Fc"]
    # Ks = 0 on both: the identified one is insignificant (its interval contains 0) and negligible
    ci = json.loads((tmp / "c" / "commission.json").read_text())["ci95"]["Ks"]
    assert ci[0] <= 0.0 <= ci[1]


def _with_true_plant(name: str, tmp: Path) -> Path:
    """The GO configuration with a ``[plant]`` table: the stand-in rig's true values."""
    truth = tomllib.loads((EX / RIGS[name][1]).read_text())["rig"]
    cfg = tmp / "true.toml"
    shutil.copyfile(tmp / "c" / "commissioned.toml", cfg)
    plant = {k: truth[k] for k in ("friction", "plant", "friction_params", "series")}
    with open(cfg, "a", encoding="utf-8") as fh:
        fh.write("\n" + "\n".join(_toml_table("plant", plant)) + "\n")
    return cfg


def test_twenty_trials_on_the_true_plant_converge_monotonically(commissioned):
    """The GO configuration runs on the true plant (its ``[plant]`` table: the stand-in's values): the MSE falls
    on every trial until it is within 3x the noise floor the check predicts for the measured error."""
    name, tmp, _ = commissioned
    cfg = _with_true_plant(name, tmp)
    out = tmp / "run"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 0
    mse = json.loads((out / "metrics.json").read_text())["mse_mm2"]
    assert len(mse) == 20
    rep = tmp / "check.json"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["check", str(cfg), "--json"]) == EXIT_GO
    floor = json.loads(buf.getvalue())["noise"]["measured_error_floor_mse_mm2"]
    rep.write_text(buf.getvalue())
    for j in range(19):
        if mse[j] > 3 * floor:
            assert mse[j + 1] < mse[j], (j, mse[j], mse[j + 1], floor)
    assert mse[-1] < 3 * floor and mse[-1] < 1e-3 * mse[0], (mse[-1], floor, mse[0])


def test_go_configuration_runs_through_rig_emulate_and_rig_run(commissioned):
    """``rig emulate`` plays the true rig (the stand-in's plant, reporting its own PID / PI + lead and ts in
    RIG_INFO); ``rig run`` on the commissioned configuration compares them with its [rig.controller] and runs."""
    import os
    import subprocess
    import sys

    name, tmp, _ = commissioned
    true_cfg = _with_true_plant(name, tmp)
    exe = Path(sys.executable).parent / "nnilc-opt"
    if not exe.exists():
        pytest.skip("the nnilc-opt entry point is not installed beside this interpreter")
    work = tmp / "serial"
    (work / "out").mkdir(parents=True)
    script = f"""set -e
nnilc-opt rig emulate --port-file out/rig.port --config {true_cfg} --speed 0 &
EMU=$!
trap 'kill $EMU 2>/dev/null || true' EXIT
nnilc-opt rig run {tmp / "c" / "commissioned.toml"} --port-file out/rig.port --trials 3 --out out/runs/lab --quiet
"""
    env = dict(os.environ, PATH=f"{exe.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    res = subprocess.run(["bash", "-c", script], cwd=work, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    run = json.loads((work / "out/runs/lab/run.json").read_text())
    assert run["complete"] is True
    m = json.loads((work / "out/runs/lab/metrics.json").read_text())
    assert m["mse_mm2"][-1] < m["mse_mm2"][0]


def test_commission_no_go_exits_3_and_says_why(tmp_path):
    """A base whose law family has no GO setting over the set (NOILC with wdu beyond the ladder's start and
    wu = 0, on an uncertainty set so wide that the delay members fail) exits 3 with the reasons."""
    base, standin, refs = RIGS["dc-motor"]
    logs = []
    for i, (ref, dur) in enumerate(refs[:2]):
        log = tmp_path / f"id{i}.h5"
        assert main(["simulate", "--config", str(EX / standin), "--reference", ref, "--duration", str(dur),
                     "--seed", str(i + 1), "--out", str(tmp_path / f"sim{i}"), "--log", str(log)]) == 0
        logs.append(str(log))
    text = (EX / base).read_text()
    text = text.replace('[law]\ntype = "plant-inversion"\nbeta = 0.8', '[law]\ntype = "pd-type"\nkp = 40.0\nkd = 0.0')
    text = text[:text.index("[law.q]")] + text[text.index("[stability.uncertainty]"):]
    cfg = tmp_path / "base.toml"
    cfg.write_text(text)
    rc = main(["commission", *logs, "--config", str(cfg), "--out", str(tmp_path / "c")])
    assert rc == EXIT_NO_GO
    rep = (tmp_path / "c" / "report.md").read_text()
    assert "No setting passes" in rep and "fails:" in rep
    assert not (tmp_path / "c" / "commissioned.toml").exists()


def test_commission_again_into_the_same_folder_needs_force(commissioned, capsys):
    """The session state in DIR/session is a state the workflow cannot recreate (trials may have run on it):
    a second commission into DIR refuses to replace it without --force, naming it, and writes nothing."""
    name, tmp, _ = commissioned
    base = RIGS[name][0]
    logs = sorted(str(p) for p in tmp.glob("id*.h5"))
    before = (tmp / "c" / "commissioned.toml").read_bytes()
    assert main(["commission", *logs, "--config", str(EX / base), "--out", str(tmp / "c")]) == 2
    assert "rig.state" in capsys.readouterr().err
    assert (tmp / "c" / "commissioned.toml").read_bytes() == before


def test_csv_references_are_rebased_to_the_output_folder(tmp_path):
    """The commissioned configuration is written into DIR: a ``csv:`` reference of the base (relative to the
    base's folder, with or without a column) still names the same file from there."""
    from nnilc_opt.commission import _rebase_references
    from nnilc_opt.signals import csv_reference_path

    base, out = tmp_path / "cfg", tmp_path / "a" / "b"
    raw = {"task": {"schedule": [{"reference": "csv:refs/r.csv:pos", "trials": 2},
                                 {"reference": "smooth-sine:1:5", "trials": 1}]}}
    got = _rebase_references(raw, base, out)["task"]["schedule"]
    p, col = csv_reference_path(got[0]["reference"], str(out))
    assert p.resolve() == (base / "refs" / "r.csv").resolve() and col == "pos"
    assert got[1]["reference"] == "smooth-sine:1:5"
