"""Configuration validation through the real CLI: every bad input is one line, exit status 2, no traceback.

Each case writes a configuration (or a bad file), runs ``nnilc-opt run FILE --out DIR`` (or another
sub-command) and checks: exit status 2, exactly one line on stderr of the form
``nnilc-opt CMD: error: ...``, the offending key named, and no ``Traceback``. The first group runs
through a real subprocess (``python -m nnilc_opt.cli``); the rest call :func:`nnilc_opt.cli.main`.
Positive controls show that the checks do not refuse valid input.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nnilc_opt import config as C
from nnilc_opt.cli import main

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"

TASK = '[task]\nreference = "sine:0.5:20"\n'
LAW = '[law]\ntype = "plant-inversion"\n'
OK = TASK + LAW


def _check_one_line(rc: int, err: str, cmd: str, *needles: str) -> str:
    assert rc == 2, err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith(f"nnilc-opt {cmd}: error: "), line
    for n in needles:
        assert n in line, (n, line)
    return line


def _subprocess(args, cwd) -> tuple[int, str]:
    p = subprocess.run([sys.executable, "-m", "nnilc_opt.cli", *args], cwd=cwd, capture_output=True, text=True,
                       timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return p.returncode, p.stderr


# --------------------------------------------------------------------------------------------
# through a real subprocess
# --------------------------------------------------------------------------------------------
def _make_missing(d: Path) -> Path:
    return d / "missing.toml"


def _make_dir(d: Path) -> Path:
    (d / "dir.toml").mkdir()
    return d / "dir.toml"


def _make_empty(d: Path) -> Path:
    (d / "empty.toml").write_text("")
    return d / "empty.toml"


def _make_trials_x(d: Path) -> Path:
    (d / "trials.toml").write_text('[task]\ntrials = "x"\n')
    return d / "trials.toml"


def _make_not_toml(d: Path) -> Path:
    (d / "bad.toml").write_text("not toml [[[")
    return d / "bad.toml"


def _make_binary(d: Path) -> Path:
    (d / "bin.toml").write_bytes(b"\x7fELF\x02\x01\x01\x00\xff\xfe\x00\x00")
    return d / "bin.toml"


def _make_comments(d: Path) -> Path:
    (d / "comments.toml").write_text("# nothing here\n\n# still nothing\n")
    return d / "comments.toml"


def _make_text(text):
    def make(d: Path) -> Path:
        (d / "c.toml").write_text(text)
        return d / "c.toml"
    return make


SUBPROCESS_CASES = [
    ("missing-file", _make_missing, ["missing.toml", "no such configuration file"]),
    ("directory", _make_dir, ["dir.toml", "is a directory"]),
    ("empty-file", _make_empty, ["empty.toml", "empty", "[law]", "[task]"]),
    ("trials-string", _make_trials_x, ["task.trials", "expected an integer in [1, 10000]", '"x"']),
    ("not-toml", _make_not_toml, ["bad.toml", "not valid TOML"]),
    ("binary-file", _make_binary, ["bin.toml", "not a UTF-8 text file"]),
    ("comments-only", _make_comments, ["comments.toml", "empty"]),
    ("trials-float", _make_text(TASK + "trials = 2.7\n" + LAW), ["task.trials: expected an integer in [1, 10000], got 2.7"]),
    ("seed-negative", _make_text("seed = -1\n" + OK), ["seed: expected an integer in [0, 4294967295], got -1"]),
    ("q-order-word", _make_text(OK + 'q = { type = "butterworth", order = "four" }\n'), ["law.q.order", '"four"']),
    ("v-max-bool", _make_text("[rig]\nv_max = true\n" + OK), ["rig.v_max", "true (a boolean)"]),
    ("duration-huge", _make_text(TASK + "duration_s = 1e6\n" + LAW), ["task.duration_s", "516222", "GiB"]),
]


@pytest.mark.parametrize("name,make,needles", SUBPROCESS_CASES, ids=[c[0] for c in SUBPROCESS_CASES])
def test_run_bad_file_subprocess(tmp_path, name, make, needles):
    path = make(tmp_path)
    rc, err = _subprocess(["run", path.name, "--out", str(tmp_path / "out")], cwd=tmp_path)
    _check_one_line(rc, err, "run", *needles)
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_out_is_a_file_subprocess(tmp_path):
    (tmp_path / "c.toml").write_text(OK)
    (tmp_path / "afile").write_text("x")
    rc, err = _subprocess(["run", "c.toml", "--out", "afile"], cwd=tmp_path)
    _check_one_line(rc, err, "run", "--out", "'afile' exists and is not a directory")


def test_out_under_a_file_subprocess(tmp_path):
    (tmp_path / "c.toml").write_text(OK)
    (tmp_path / "afile").write_text("x")
    rc, err = _subprocess(["run", "c.toml", "--out", "afile/sub/dir"], cwd=tmp_path)
    _check_one_line(rc, err, "run", "--out", "'afile' is a file")


def test_simulate_bad_seed_subprocess(tmp_path):
    rc, err = _subprocess(["simulate", "--seed", "-1", "--out", str(tmp_path / "o")], cwd=tmp_path)
    _check_one_line(rc, err, "simulate", "--seed", "[0, 4294967295]")


# --------------------------------------------------------------------------------------------
# in process, through main()
# --------------------------------------------------------------------------------------------
def _run_text(tmp_path, capsys, text, cmd="run", quiet=False):
    p = tmp_path / "c.toml"
    p.write_text(text)
    argv = ["run", str(p), "--out", str(tmp_path / "out")] if cmd == "run" else [cmd, str(p)]
    argv += ["--quiet"] if quiet else []
    rc = main(argv)
    return rc, capsys.readouterr().err


CASES = [
    # [task]
    ("trials-integral-float", TASK + "trials = 20.0\n" + LAW, ["task.trials", "20.0", "without a decimal point"]),
    ("trials-bool", TASK + "trials = true\n" + LAW, ["task.trials", "true (a boolean)"]),
    ("trials-zero", TASK + "trials = 0\n" + LAW, ["task.trials", "[1, 10000]"]),
    ("trials-1e6-float", TASK + "trials = 1e6\n" + LAW, ["task.trials", "1000000.0"]),
    ("trials-too-many", TASK + "trials = 10001\n" + LAW, ["task.trials", "[1, 10000]", "10001"]),
    ("duration-string", TASK + 'duration_s = "abc"\n' + LAW, ["task.duration_s", '"abc"']),
    ("duration-nan", TASK + "duration_s = nan\n" + LAW, ["task.duration_s", "nan"]),
    ("duration-one-sample", TASK + "duration_s = 0.001\n" + LAW, ["task.duration_s", "[0.002"]),
    ("memory-budget", TASK + "trials = 10000\n" + LAW, ["task: estimated memory 3.58 GiB", "budget of 2 GiB"]),
    ("reference-number", '[task]\nreference = 5\n' + LAW, ["task.reference", "expected a string"]),
    ("reference-above-nyquist", '[task]\nreference = "sine:600:1"\n' + LAW, ["task.reference", "Nyquist"]),
    ("reference-and-schedule", TASK + '[[task.schedule]]\nreference = "sine:0.5:20"\ntrials = 2\n' + LAW,
     ["task.reference", "not both"]),
    ("schedule-trials-string", '[[task.schedule]]\nreference = "sine:0.5:20"\ntrials = "3"\n' + LAW,
     ["task.schedule[0].trials", '"3"']),
    # top level
    ("seed-too-big", "seed = 4294967296\n" + OK, ["seed", "[0, 4294967295]"]),
    ("seed-float", "seed = 1.5\n" + OK, ["seed", "1.5"]),
    ("name-bool", "name = true\n" + OK, ["name: expected a string"]),
    ("description-number", "description = 5\n" + OK, ["description: expected a string"]),
    ("on-reference-change", 'on_reference_change = "reset"\n' + OK, ["on_reference_change", '"keep"', '"reset"']),
    # [rig] / [plant]
    ("preset-unknown", '[rig]\npreset = "nope"\n' + OK, ["rig.preset", '"voice-coil"']),
    ("friction-unknown", '[rig]\nfriction = "sticky"\n' + OK, ["rig.friction", '"sticky"']),
    ("rig-name-number", "[rig]\nname = 3\n" + OK, ["rig.name: expected a string"]),
    ("actuator-mass-negative", "[rig]\nactuator = { M = -1.0 }\n" + OK, ["rig.actuator.M", "> 0"]),
    ("actuator-mass-string", '[rig]\nactuator = { M = "1" }\n' + OK, ["rig.actuator.M", '"1"']),
    ("sensor-bits-float", "[rig]\nsensor = { bits = 16.0 }\n" + OK, ["rig.sensor.bits", "[0, 32]"]),
    ("friction-param-negative", "[rig]\nfriction_params = { Fc = -1.0 }\n" + OK, ["rig.friction_params", "Fc"]),
    ("plant-gain-zero", "[plant]\nactuator = { gain = 0 }\n" + OK, ["plant.actuator.gain", "> 0"]),
    # laws
    ("beta-string", OK + 'beta = "0.8"\n', ["law.beta", '"0.8"']),
    ("beta-bool", OK + "beta = true\n", ["law.beta", "true (a boolean)"]),
    ("beta-range", OK + "beta = 3\n", ["law.beta", "(0, 2]"]),
    ("q-order-huge", OK + 'q = { type = "butterworth", order = 100000 }\n', ["law.q.order", "[1, 12]"]),
    ("q-cutoff-above-nyquist", OK + 'q = { type = "butterworth", cutoff_hz = 600.0 }\n', ["law.q.cutoff_hz", "Nyquist"]),
    ("q-zero-phase-int", OK + 'q = { type = "butterworth", zero_phase = 1 }\n', ["law.q.zero_phase", "true or false"]),
    ("q-unstable-coefficients", OK + 'q = { type = "coefficients", b = [1.0], a = [1.0, -1.0] }\n',
     ["law.q: Q must have all poles strictly inside the unit circle"]),
    ("q-type-unknown", OK + 'q = { type = "chebyshev" }\n', ["law.q.type", '"chebyshev"']),
    ("law-type-number", TASK + "[law]\ntype = 3\n", ["law.type", "3 (an integer)"]),
    ("noilc-method", TASK + '[law]\ntype = "noilc"\nmethod = "dense"\n', ["law.method", '"riccati"']),
    ("cnoilc-vmax-beyond-rig", TASK + '[law]\ntype = "constrained-noilc"\nv_max = 2.0\n',
     ["law.v_max", "rig's v_max = 1.5"]),
    ("cnoilc-backend", TASK + '[law]\ntype = "constrained-noilc"\nbackend = "gurobi"\n', ["law.backend", '"banded"']),
    ("cnoilc-margin-negative", TASK + '[law]\ntype = "constrained-noilc"\nmargin_V = -0.1\n', ["law.margin_V", ">= 0"]),
    ("gradient-gamma", TASK + '[law]\ntype = "gradient"\ngamma = 2\n', ["law.gamma", "(0, 2)"]),
    ("pd-kp-string", TASK + '[law]\ntype = "pd-type"\nkp = "a"\n', ["law.kp", '"a"']),
    # [filter]
    ("filter-mode-number", OK + "[filter]\nmode = 1\n", ["filter.mode", '"kalman"']),
    ("filter-R-zero", OK + '[filter]\nmode = "kalman"\nR = 0\n', ["filter.R", "> 0"]),
    ("filter-Qn-ragged", OK + '[filter]\nmode = "kalman"\nQn = [[1.0, 0.0], [0.0]]\n', ["filter.Qn[1]"]),
    ("filter-Qn-indefinite", OK + '[filter]\nmode = "kalman"\nQn = [[-1.0, 0.0], [0.0, 1.0]]\n', ["filter", "Qn"]),
    # variants and seeding
    ("variant-orc", TASK + '[variants.a.law]\ntype = "noilc"\n[variants.a]\non_reference_change = 1\n',
     ["variants.a.on_reference_change"]),
    ("variant-name-path", TASK + '[variants."../evil".law]\ntype = "noilc"\n', ["variants.../evil", "output files"]),
    ("seeding-mode", OK + '[seeding]\nmode = "magic"\n', ["seeding.mode", '"linear+nn"']),
    ("seeding-online-string", TASK + '[variants.a.law]\ntype = "noilc"\n[variants.a.seeding]\nonline = "yes"\n',
     ["variants.a.seeding.online", "true or false"]),
    # [stability]
    ("stability-N-float", OK + "[stability]\nN = 2.5\n", ["stability.N", "2.5"]),
    ("stability-grid-huge", OK + "[stability.uncertainty]\ngrid_points = 1000\n", ["stability.uncertainty.grid_points"]),
    ("stability-bound", OK + "[stability.uncertainty]\nM = 1.5\n", ["stability.uncertainty.M", "[0, 1)"]),
    ("stability-members", OK + "[stability.uncertainty]\ngrid_points = 11\nmax_delay = 5\n",
     ["stability.uncertainty.grid_points", "87846", "at most 10000"]),
    # [nn]
    ("nn-epochs-float", OK + '[nn]\ntrain_law = { type = "plant-inversion" }\nepochs = 10.0\n', ["nn.epochs", "10.0"]),
    ("nn-hidden-item", OK + '[nn]\ntrain_law = { type = "plant-inversion" }\nhidden = [8, "x"]\n', ["nn.hidden[1]"]),
    ("nn-model-and-train", OK + '[nn]\nmodel = "m.nnilc"\ntrain_law = { type = "plant-inversion" }\n',
     ["nn:", "not both"]),
    ("nn-model-train-key", OK + '[nn]\nmodel = "m.nnilc"\ntrain_trials = 5\n', ["nn.train_trials", "nn.model"]),
    ("nn-count-zero", OK + '[nn]\ntrain_law = { type = "plant-inversion" }\n'
                           'train_frequencies_hz = { start = 0.5, stop = 0.9, count = 0 }\n',
     ["nn.train_frequencies_hz.count", "[1, 1000]"]),
    ("nn-train-law-bad", OK + '[nn]\ntrain_law = { type = "plant-inversion", beta = "x" }\n', ["nn.train_law.beta"]),
]


@pytest.mark.parametrize("name,text,needles", CASES, ids=[c[0] for c in CASES])
def test_run_bad_config(tmp_path, capsys, name, text, needles):
    rc, err = _run_text(tmp_path, capsys, text)
    _check_one_line(rc, err, "run", *needles)
    assert not (tmp_path / "out").exists()


def test_check_command_reports_the_same_errors(tmp_path, capsys):
    rc, err = _run_text(tmp_path, capsys, OK + "[stability]\nN = true\n", cmd="check")
    _check_one_line(rc, err, "check", "stability.N", "true (a boolean)")
    (tmp_path / "d.toml").mkdir()
    rc = main(["check", str(tmp_path / "d.toml")])
    _check_one_line(rc, capsys.readouterr().err, "check", "is a directory")


def test_missing_argument_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "x.toml"])
    assert exc.value.code == 2
    _check_one_line(2, capsys.readouterr().err, "run", "--out")


def test_simulate_duration_bound(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--duration", "1e9", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    _check_one_line(2, capsys.readouterr().err, "simulate", "--duration", "516222")


def test_out_not_writable(tmp_path, capsys, monkeypatch):
    """A read-only output directory (as root, ``chmod`` does not make one, so ``os.access`` is faked)."""
    (tmp_path / "c.toml").write_text(OK)
    ro = tmp_path / "ro"
    ro.mkdir()
    import nnilc_opt.cli as cli

    real = os.access
    monkeypatch.setattr(cli.os, "access", lambda p, mode: False if Path(p) == ro else real(p, mode))
    with pytest.raises(SystemExit):
        main(["run", str(tmp_path / "c.toml"), "--out", str(ro / "new")])
    _check_one_line(2, capsys.readouterr().err, "run", "--out", "is not writable")


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores directory permissions")
def test_out_in_read_only_directory(tmp_path, capsys):
    (tmp_path / "c.toml").write_text(OK)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(SystemExit):
            main(["run", str(tmp_path / "c.toml"), "--out", str(ro / "new")])
        _check_one_line(2, capsys.readouterr().err, "run", "--out", "not writable")
    finally:
        ro.chmod(0o755)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root reads any file")
def test_unreadable_config(tmp_path, capsys):
    p = tmp_path / "c.toml"
    p.write_text(OK)
    p.chmod(0o000)
    try:
        rc = main(["run", str(p), "--out", str(tmp_path / "o")])
        _check_one_line(rc, capsys.readouterr().err, "run", "permission denied")
    finally:
        p.chmod(0o644)


def test_os_error_on_an_output_of_another_command_is_one_line(tmp_path, capsys):
    """``train-nn --out`` has no argument type of its own; its mkdir fails on a file in the path."""
    (tmp_path / "afile").write_text("x")
    rc = main(["train-nn", str(EX / "train_nn.toml"), "--out", str(tmp_path / "afile" / "sub")])
    _check_one_line(rc, capsys.readouterr().err, "train-nn", "afile", "is a file, not a directory")


# --------------------------------------------------------------------------------------------
# [nn] model = FILE whose stored settings disagree with the table
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from nnilc_opt import nn

    ts = 1e-3
    t = np.arange(400) * ts
    refs = [20 * np.sin(2 * np.pi * f * t) for f in (0.5, 0.7)]
    tgts = [0.1 * np.cos(2 * np.pi * f * t) for f in (0.5, 0.7)]
    m = nn.fit(refs, tgts, ts, nn.NNSettings(hidden=(4, 4, 4), epochs=1, features=("position", "velocity")))
    p = tmp_path_factory.mktemp("nn") / "tiny.nnilc"
    m.save(p)
    return p


def _nn_config(model_path, extra=""):
    return ('[task]\nreference = "sine:0.5:20"\ntrials = 1\nduration_s = 0.4\n'
            '[variants.pi.law]\ntype = "plant-inversion"\n[variants.pi.seeding]\nmode = "linear+nn"\n'
            f'[nn]\nmodel = "{model_path}"\n{extra}')


@pytest.mark.parametrize("extra,needles", [
    ("hidden = [8, 16, 8]\n", ["nn.hidden", "[4, 4, 4]", "[8, 16, 8]"]),
    ('features = ["position", "velocity", "acceleration"]\n', ["nn.features", "acceleration"]),
    ('third_activation = "linear"\n', ["nn.third_activation", "'relu'", "'linear'"]),
    ("v_smooth_mm_s = 5.0\n", ["nn.v_smooth_mm_s", "5.0"]),
    ("epochs = 7\n", ["nn.epochs", "7"]),
], ids=["hidden", "features", "activation", "normalization", "epochs"])
def test_loaded_model_disagreeing_with_config_is_refused(tmp_path, capsys, tiny_model, extra, needles):
    # --quiet: without it the run prints its "[nn] obtaining the effort network" progress line first
    rc, err = _run_text(tmp_path, capsys, _nn_config(tiny_model, extra), quiet=True)
    _check_one_line(rc, err, "run", *needles, str(tiny_model))


def test_unknown_feature_refused_before_training(tmp_path, capsys):
    """``features`` names are checked by NNSettings before the convergence runs of ``train_law`` start."""
    text = OK + '[seeding]\nmode = "linear+nn"\n[nn]\ntrain_law = { type = "plant-inversion" }\nfeatures = ["pos"]\n'
    rc, err = _run_text(tmp_path, capsys, text, quiet=True)
    _check_one_line(rc, err, "run", "nn:", "features", "'pos'")
    assert not (tmp_path / "out" / "effort_model.nnilc").exists()


def test_loaded_model_trained_at_another_ts_is_refused(tmp_path, capsys, tiny_model):
    from nnilc_opt.nn.workflow import check_loaded_model, parse_nn
    from nnilc_opt.errors import ModelFileError
    from nnilc_opt import nn

    cfg = C.parse_config(_toml(_nn_config(tiny_model)))
    m = nn.TrainedEffortModel.load(tiny_model)
    with pytest.raises(ModelFileError, match=r"nn.model: .* ts = 0.001 s, the rig's ts is 0.002 s"):
        check_loaded_model(m, parse_nn(cfg), 2e-3, str(tiny_model))


def test_loaded_model_matching_config_runs(tmp_path, capsys, tiny_model):
    """Positive control: the same model with matching settings is accepted and used."""
    p = tmp_path / "c.toml"
    p.write_text(_nn_config(tiny_model, 'hidden = [4, 4, 4]\nfeatures = ["position", "velocity"]\n'))
    assert main(["run", str(p), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["nn"]["source"] == str(tiny_model)


# --------------------------------------------------------------------------------------------
# positive controls and the estimate itself
# --------------------------------------------------------------------------------------------
def _toml(text):
    import tomllib

    return tomllib.loads(text)


@pytest.mark.parametrize("name", ["constrained_noilc", "emps_ilc", "multi_task_nn", "paper_single_task",
                                  "reference_change", "train_nn"])
def test_shipped_examples_load(name):
    cfg = C.load_config(EX / f"{name}.toml")
    assert cfg.variants


def test_valid_numbers_are_accepted_as_written():
    cfg = C.parse_config(_toml("seed = 4294967295\n" + TASK + "trials = 3\nduration_s = 2\n[rig]\nv_max = 1\n"
                               "actuator = { M = 2 }\n" + LAW + "beta = 1\n"))
    assert cfg.schedule.trials == 3 and cfg.N == 2000 and cfg.seed == 2**32 - 1
    assert cfg.model.v_max == 1.0 and isinstance(cfg.model.v_max, float) and cfg.model.actuator.M == 2.0
    assert cfg.variants[0].law.beta == 1.0 and isinstance(cfg.variants[0].law.beta, float)


def test_memory_estimate_formula():
    cfg = C.parse_config(_toml('[task]\nreference = "sine:0.5:20"\ntrials = 20\n'
                               '[variants.a.law]\ntype = "plant-inversion"\n[variants.b.law]\ntype = "constrained-noilc"\n'))
    est = C.memory_estimate(cfg)
    assert est.trials_bytes == 20 * 6000 * C.TRIAL_CHANNELS * 8 * 2
    assert est.workspace_bytes == C.LAW_WORKSPACE_BYTES_PER_SAMPLE["constrained-noilc"] * 6000
    assert C.N_MAX == C.MEMORY_BUDGET_BYTES // (8 * C.TRIAL_CHANNELS + 4096)
    # the largest trial count within the budget passes, one more is refused
    per_trial = 6000 * C.TRIAL_CHANNELS * 8
    j_max = (C.MEMORY_BUDGET_BYTES - 512 * 6000) // per_trial
    C.parse_config(_toml(TASK + f"trials = {j_max}\n" + LAW))
    from nnilc_opt.errors import ConfigError

    with pytest.raises(ConfigError, match="estimated memory"):
        C.parse_config(_toml(TASK + f"trials = {j_max + 1}\n" + LAW))
