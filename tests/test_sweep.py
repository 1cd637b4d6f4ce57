"""Monte Carlo sweeps (issue 15): determinism across worker counts, kill and resume, validation, NN training data."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from nnilc_opt.cli import main  # noqa: E402
from nnilc_opt.config import load_config, parse_config  # noqa: E402
from nnilc_opt.errors import ConfigError  # noqa: E402
from nnilc_opt.sweep import load_sweep, run_sweep  # noqa: E402
from nnilc_opt.sweep.engine import tables_equal  # noqa: E402
from nnilc_opt.sweep.table import read_table  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

BASE = """
name = "sweep-test"
seed = 3
[rig]
preset = "voice-coil"
friction = "default"
[task]
reference = "sine:1.0:10"
duration_s = 0.5
trials = 3
[law]
type = "plant-inversion"
beta = 0.8
q = { type = "butterworth", order = 4, cutoff_hz = 70.0 }
"""

#: the plant is the nominal one for every member: one compiled kernel, built once per worker
SWEEP_LAW_REF = """
[sweep]
members = 32
seed = 11
batch_size = 4
lanczos_m = 24
[sweep.params]
"law.beta" = { grid = [0.5, 0.9] }
"task.frequency_hz" = { dist = "uniform", low = 0.8, high = 1.6 }
"task.amplitude_mm" = { dist = "normal", rel = 0.1 }
"""

#: every member has its own plant; a normal mass with rel = 0.9 makes some masses negative: error rows
SWEEP_PLANTS = """
[sweep]
members = 32
seed = 5
batch_size = 2
lanczos_m = 24
simulator = "vm"
[sweep.params]
"plant.M" = { dist = "normal", rel = 0.9 }
"plant.gain" = { dist = "uniform", rel = 0.3 }
"plant.friction.Fc" = { dist = "uniform", low = 20.0, high = 50.0 }
"plant.noise_std_mm" = { choice = [0.0, 0.01] }
"""


def _cfg(tmp_path, sweep: str, name: str = "sweep.toml") -> Path:
    p = tmp_path / name
    p.write_text(BASE + sweep)
    return p


def _parse(sweep: str):
    import tomllib

    return parse_config(tomllib.loads(BASE + sweep))


@pytest.fixture(scope="module")
def plants_reference(tmp_path_factory):
    """The uninterrupted plant sweep on 2 workers."""
    d = tmp_path_factory.mktemp("plants")
    cfg = _cfg(d, SWEEP_PLANTS)
    res = run_sweep(cfg, d / "out", workers=2, quiet=True)
    return cfg, res


def test_one_and_two_workers_give_identical_tables(tmp_path):
    cfg = _cfg(tmp_path, SWEEP_LAW_REF)
    r1 = run_sweep(cfg, tmp_path / "w1", workers=1, quiet=True)
    r2 = run_sweep(cfg, tmp_path / "w2", workers=2, quiet=True)
    t1, t2 = read_table(tmp_path / "w1" / "members.parquet"), read_table(tmp_path / "w2" / "members.parquet")
    assert t1.num_rows == 32 and t1.column("member").to_pylist() == list(range(32))
    assert tables_equal(t1, t2) and r1.summary["table_digest"] == r2.summary["table_digest"]
    assert r2.summary["workers"] == 2 and r1.summary["workers"] == 1
    rows = t1.to_pylist()
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows if r["error"]]
    # the grid cycles, the drawn parameters differ from member to member
    assert [r["param.law.beta"] for r in rows[:4]] == [0.5, 0.9, 0.5, 0.9]
    assert len({r["param.task.frequency_hz"] for r in rows}) == 32
    # a row carries the check's figures and the simulated outcome
    r = rows[0]
    assert r["check_verdict"] == "monotonic" and 0 < r["check_lifted_norm"] < 1 and r["check_go"]
    assert r["sim_reduction_dB"] > 0 and len(r["sim_mse_mm2"]) == 3 and r["sim_max_requested_command_V"] > 0
    assert "wall_s" in r1.summary["timing"] and not any("time" in c or c.endswith("_s") for c in t1.schema.names)
    assert (tmp_path / "w2" / "check_vs_simulation.png").stat().st_size > 0
    assert (tmp_path / "w2" / "worst_members.png").stat().st_size > 0


def test_failing_members_are_rows_and_the_sweep_goes_on(plants_reference):
    _, res = plants_reference
    rows = res.table.to_pylist()
    bad = [r for r in rows if r["status"] == "error"]
    assert res.summary["complete"] and len(rows) == 32
    assert bad and all("actuator.M" in r["error"] and r["param.plant.M"] <= 0 for r in bad)
    assert all(r["param.plant.M"] > 0 for r in rows if r["status"] == "ok")
    assert res.summary["errors"] == len(bad) and res.summary["ok"] == 32 - len(bad)
    assert {r["param.plant.noise_std_mm"] for r in rows} == {0.0, 0.01}


def test_killed_sweep_resumes_to_the_same_table(tmp_path, plants_reference):
    cfg, ref = plants_reference
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "nnilc_opt.cli", "sweep", str(cfg), "--out", str(out),
                             "--workers", "1", "--quiet"], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 600  # a bound on the condition wait (busy CPUs), not a sleep
        while time.monotonic() < deadline and len(list((out / "parts").glob("batch-*.parquet"))) < 3:
            if proc.poll() is not None:
                pytest.fail(f"the sweep ended before it was killed: {proc.stderr.read().decode()[-2000:]}")
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        try:  # the killed CLI's own worker processes (this test's session)
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    done = len(list((out / "parts").glob("batch-*.parquet")))
    assert 3 <= done < 16 and not (out / "members.parquet").exists()
    res = run_sweep(cfg, out, workers=2, quiet=True, resume=True)
    assert res.summary["timing"]["batches_resumed"] >= 3 and res.summary["complete"]
    assert res.summary["timing"]["batches_run"] == 16 - res.summary["timing"]["batches_resumed"]
    assert tables_equal(res.table, ref.table) and res.summary["table_digest"] == ref.summary["table_digest"]
    # a finished sweep resumed again runs nothing and gives the same table
    again = run_sweep(cfg, out, workers=1, quiet=True, resume=True)
    assert again.summary["timing"]["batches_run"] == 0 and tables_equal(again.table, ref.table)


def test_an_output_folder_holding_a_sweep_needs_resume_and_the_same_configuration(tmp_path, plants_reference):
    cfg, ref = plants_reference
    with pytest.raises(ConfigError, match="--resume"):
        run_sweep(cfg, ref.out, workers=1, quiet=True)
    other = _cfg(tmp_path, SWEEP_PLANTS.replace("seed = 5", "seed = 6"))
    with pytest.raises(ConfigError, match="config_digest"):
        run_sweep(other, ref.out, workers=1, quiet=True, resume=True)


def test_member_parameters_depend_on_seed_and_index_only():
    _, spec = None, None
    cfg = _parse(SWEEP_PLANTS)
    from nnilc_opt.sweep import parse_sweep
    from nnilc_opt.sweep.member import nominal_values

    spec = parse_sweep(cfg.raw["sweep"], cfg)
    nom = nominal_values(spec, cfg)
    fwd = [spec.draw(i, nom) for i in range(10)]
    back = [spec.draw(i, nom) for i in reversed(range(10))][::-1]
    assert fwd == back
    assert spec.with_members(1000).draw(7, nom) == fwd[7]  # the sweep's size does not change a member
    other = parse_sweep({**cfg.raw["sweep"], "seed": 6}, cfg)
    assert other.draw(7, nom) != fwd[7]
    assert nom["plant.M"] == 1.0 and nom["plant.friction.Fc"] == 40.0


@pytest.mark.parametrize("sweep, match", [
    ("[sweep]\nmembers = 4\nworkers = 2\n", r"sweep: unknown key\(s\) \['workers'\]"),
    ("[sweep]\nseed = 1\n", r"sweep.members: required"),
    ("[sweep]\nmembers = 0\n", r"sweep.members: expected an integer in \[1, 1000000\], got 0"),
    ("[sweep]\nmembers = 4.0\n", r"sweep.members: expected an integer"),
    ("[sweep]\nmembers = 4\nsimulator = \"gpu\"\n", r"sweep.simulator: expected one of \"compiled\", \"vm\""),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"rig.M" = { dist = "uniform", rel = 0.3 }\n',
     r'sweep.params."rig.M": unknown target .*plant.M'),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"plant.M" = { dist = "uniform", rel = 1.5 }\n',
     r'sweep.params."plant.M".rel: expected a finite number in \[0, 1\), got 1.5'),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"plant.M" = { dist = "gauss", rel = 0.1 }\n',
     r'sweep.params."plant.M".dist: expected one of'),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"plant.M" = { dist = "uniform", low = 2.0, high = 1.0 }\n',
     r'sweep.params."plant.M".high: expected a value >= low = 2'),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"plant.M" = { dist = "uniform", low = -1.0, high = 1.0 }\n',
     r'sweep.params."plant.M": the value -1.0 is refused: .*actuator.M: expected .*> 0'),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"plant.delay_samples" = { grid = [0, 1.5] }\n',
     r'sweep.params."plant.delay_samples".grid\[1\]: expected an integer'),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"plant.friction.Fv" = { dist = "uniform", rel = 0.1 }\n',
     r"the plant's friction model 'lugre' has no parameter 'Fv'"),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"law.beta" = { grid = [0.5, 2.5] }\n',
     r'sweep.params."law.beta": the value 2.5 is refused: law.beta: expected a finite number in \(0, 2\]'),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"law.we" = { grid = [1.0] }\n', r'"law.we".*no number'),
    ('[sweep]\nmembers = 4\n[sweep.params]\n"plant.M" = { dist = "uniform", rel = 0.1, extra = 1 }\n',
     r"unknown key\(s\) \['extra'\]"),
    ('[sweep]\nmembers = 4\nvariant = "other"\n', r'sweep.variant: expected one of "plant-inversion"'),
])
def test_config_validation(sweep, match):
    with pytest.raises(ConfigError, match=match):
        _parse(sweep)


def test_cli_refuses_workers_with_scheduler_and_a_config_without_sweep(tmp_path, capsys):
    cfg = _cfg(tmp_path, SWEEP_PLANTS)
    with pytest.raises(SystemExit) as exc:
        main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--workers", "2", "--scheduler", "tcp://x:1"])
    assert exc.value.code == 2 and "not allowed with argument" in capsys.readouterr().err
    assert main(["sweep", str(ROOT / "examples" / "paper_single_task.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "no [sweep] table" in capsys.readouterr().err


def test_shipped_sweep_example_loads():
    cfg, spec = load_sweep(ROOT / "examples" / "sweep_default.toml")
    assert spec.members == 1000 and {p.key for p in spec.params} >= {"plant.M", "plant.C", "plant.Ks", "plant.gain"}
    assert load_config(ROOT / "examples" / "sweep_default.toml").schedule.trials == 20


def test_training_efforts_on_the_engine_equal_the_in_process_generator():
    from nnilc_opt.nn.data import converged_efforts
    from nnilc_opt.loop import SimulatedPlant
    from nnilc_opt.signals import Reference
    from nnilc_opt.sweep import converged_efforts_sweep

    cfg = _parse(SWEEP_LAW_REF)
    law = cfg.variants[0].law
    refs = [Reference(frequency_hz=f, amplitude_mm=a, duration_s=0.5) for f, a in ((0.8, 10.0), (1.2, 8.0), (1.6, 12.0))]
    want = converged_efforts(law, cfg.model, SimulatedPlant(cfg.plant), refs, trials=3, seed=cfg.seed + 7919)
    got = converged_efforts_sweep(law, cfg.model, SimulatedPlant(cfg.plant), refs, trials=3, seed=cfg.seed + 7919,
                                  workers=2, batch_size=1)
    assert len(got) == 3 and all(np.array_equal(a, b) for a, b in zip(want, got))
    assert not np.array_equal(got[0], got[1])


def test_train_nn_with_workers_trains_on_the_same_set(tmp_path):
    pytest.importorskip("torch")
    cfg = tmp_path / "nn.toml"
    cfg.write_text(BASE + """
[nn]
train_law = { type = "plant-inversion", beta = 0.8, q = { type = "butterworth", order = 4, cutoff_hz = 70.0 } }
train_frequencies_hz = { start = 0.8, stop = 1.6, count = 3 }
train_amplitude_mm = 10.0
train_trials = 3
epochs = 3
seed = 0
""")
    docs = []
    for extra in ([], ["--workers", "2"]):
        out = tmp_path / f"o{len(extra)}"
        assert main(["train-nn", str(cfg), "--out", str(out), "--quiet", *extra]) == 0
        docs.append(json.loads((out / "training.json").read_text()))
    assert docs[0]["final_loss"] == docs[1]["final_loss"] and docs[0]["loss_curve"] == docs[1]["loss_curve"]
    assert docs[0]["references"] == docs[1]["references"] and len(docs[0]["references"]) == 3
