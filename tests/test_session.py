"""The persistent ILC session: state files, one code path in and out of process, emulated rig trials."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nnilc_opt.laws import ConstrainedNormOptimalILC, PlantInversionILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import rig_preset
from nnilc_opt.session import ILCSession, SessionFileError, read_state_file, write_state_file
from nnilc_opt.signals import Reference

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "nnilc_opt.cli"]

CFG = """name = "emu"
seed = 5
[rig]
preset = "voice-coil"
friction = "default"
[task]
reference = "smooth-sine:1:15"
duration_s = 1.0
trials = 8
[law]
type = "constrained-noilc"
"""


def _sched(trials=6, dur=1.0):
    return Schedule(((Reference(kind="smooth-sine", frequency_hz=1.0, amplitude_mm=15, duration_s=dur), trials // 2),
                     (Reference(kind="smooth-sine", frequency_hz=1.3, amplitude_mm=12, duration_s=dur), trials - trials // 2)))


def test_state_file_round_trip_and_every_corruption_is_refused(tmp_path):
    obj = {"a": np.arange(5.0), "b": [1, 2.5, None, "x", (np.float64(3.0), np.inf)], "c": {"d": np.nan}}
    p = write_state_file(tmp_path / "s.state", obj, "session")
    back = read_state_file(p, "session")
    assert np.array_equal(back["a"], obj["a"]) and back["b"][:4] == [1, 2.5, None, "x"]
    assert back["b"][4] == (3.0, np.inf) and np.isnan(back["c"]["d"])
    raw = p.read_bytes()
    for name, data in (("truncated", raw[:-10]), ("flipped", raw[:-5] + bytes([raw[-5] ^ 1]) + raw[-4:]),
                       ("empty", b""), ("header", b"garbage" + raw[7:])):
        q = tmp_path / f"{name}.state"
        q.write_bytes(data)
        with pytest.raises(SessionFileError):
            read_state_file(q, "session")
    with pytest.raises(SessionFileError, match="expected 'trial'"):
        read_state_file(p, "trial")
    with pytest.raises(SessionFileError, match="missing: no such session file"):
        read_state_file(tmp_path / "missing", "session")
    with pytest.raises(SessionFileError, match="directory"):
        read_state_file(tmp_path, "session")


@pytest.mark.parametrize("law", [ConstrainedNormOptimalILC(), PlantInversionILC(beta=0.8)], ids=["constrained", "inversion"])
def test_trial_by_trial_through_saved_state_equals_one_campaign(tmp_path, law):
    """Save and restore the session between every trial (a fresh session object each time):
    the learned signals, margins and statuses equal the in-process campaign's bit for bit."""
    rig = rig_preset("voice-coil", friction="default")
    sched = _sched()
    ref_c = run_campaign(law, rig, SimulatedPlant(rig), sched, seed=3)
    N = ref_c.records[0].trial.N
    path = tmp_path / "s.state"
    plant = SimulatedPlant(rig)
    for j, ref in enumerate(sched.expand()):
        s = ILCSession(law, rig, N)
        if j:
            s.load(path)
        u = s.begin(ref.samples(rig.ts), ref.label)
        rec = s.end(plant.run(s.r, u, 3 + j))
        s.save(path)
        want = ref_c.records[j]
        assert np.array_equal(rec.u_next, want.u_next), j
        assert np.array_equal(rec.trial.u, want.trial.u), j
        assert rec.status == want.status
        for k in ("margin_V", "prediction_error_V", "command_prediction_error_V"):
            assert rec.info.get(k) == want.info.get(k), (j, k)
    assert all(r.info.get("command_prediction_error_V") is not None for r in ref_c.records)


def test_restore_refuses_another_configuration(tmp_path):
    rig = rig_preset("voice-coil", friction="default")
    s = ILCSession(ConstrainedNormOptimalILC(), rig, 500)
    s.begin(np.zeros(500), "a")
    s.save(tmp_path / "s.state")
    with pytest.raises(SessionFileError, match="another law"):
        ILCSession(ConstrainedNormOptimalILC(we=2.0), rig, 500).load(tmp_path / "s.state")
    with pytest.raises(SessionFileError, match="another law"):
        ILCSession(ConstrainedNormOptimalILC(), rig.with_(v_max=1.4), 500).load(tmp_path / "s.state")


def test_divergence_is_detected_reported_and_learning_held():
    """A law that doubles its learned signal every trial: the guard reports the growth and holds
    the best trial's signal; the requested command stops growing."""
    from nnilc_opt.laws import Update

    class Doubling:
        name = "doubling"

        def prepare(self, model, N):
            return None

        def update(self, ws, u, e, trial=None):
            return Update(2.0 * u + 0.5 * e)

    rig = rig_preset("voice-coil", friction="default")
    c = run_campaign(Doubling(), rig, SimulatedPlant(rig), Schedule.single(Reference(duration_s=1.0), 12))
    st = c.series("status")
    assert "holding-diverged" in st, st
    k = st.index("holding-diverged")
    assert "grew on 3 consecutive trials" in c.records[k].info["divergence"]
    assert all(s == "holding" for s in st[k + 1:])
    held = [r.trial.max_abs_command_V for r in c.records[k + 1:]]
    assert max(held) <= max(r.trial.max_abs_command_V for r in c.records[:k + 1])
    mses = c.series("mse_mm2")
    assert mses[-1] == pytest.approx(min(mses[:k + 1]), rel=1e-2)  # same signal, other noise draw


def _run(args, cwd, check=True):
    p = subprocess.run(CLI + args, cwd=cwd, capture_output=True, text=True, timeout=300)
    if check and p.returncode != 0:
        raise AssertionError(f"{args}: rc {p.returncode}\n{p.stderr}")
    return p


def test_eight_emulated_rig_trials_one_process_each_equal_the_in_process_campaign(tmp_path):
    (tmp_path / "cfg.toml").write_text(CFG)
    _run(["session", "init", "cfg.toml", "--session", "s.state", "--out", "next.csv"], tmp_path)
    outs = []
    for j in range(8):
        _run(["session", "emulate-trial", "--session", "s.state", "--signal", "next.csv", "--log", "rig.h5"], tmp_path)
        outs.append(json.loads(_run(["session", "next", "rig.h5", "--session", "s.state", "--out", "next.csv"],
                                    tmp_path).stdout))
    _run(["run", "cfg.toml", "--out", "inproc", "--quiet"], tmp_path)
    m = json.loads((tmp_path / "inproc" / "metrics.json").read_text())
    from nnilc_opt.io import read_campaign

    a, b = read_campaign(tmp_path / "rig.h5"), read_campaign(tmp_path / "inproc" / "emu.h5" if
                                                                (tmp_path / "inproc" / "emu.h5").exists() else
                                                                tmp_path / "inproc" / "constrained-noilc.h5")
    for x, y in zip(a.trials, b.trials, strict=True):
        assert np.array_equal(x.channels["learned_signal"], y.channels["learned_signal"])
        assert np.array_equal(x.channels["measured_output"], y.channels["measured_output"])
    for j, o in enumerate(outs):
        assert o["status"] == m["status"][j]
        assert o["info"]["margin_V"] == m["margin_V"][j]
        if j:
            assert o["info"]["prediction_error_V"] is not None and o["info"]["prediction_error_V"] > 0
            assert o["info"]["prediction_error_V"] == m["prediction_error_V"][j]
        assert o["max_abs_predicted_command_V"] <= 1.5
    show = json.loads(_run(["session", "show", "--session", "s.state"], tmp_path).stdout)
    assert show["next_trial"] == 8 and show["awaiting_log"] is True


def _strip_timing(doc):
    if isinstance(doc, dict):
        return {k: _strip_timing(v) for k, v in doc.items() if not k.endswith("_time_s")}
    if isinstance(doc, list):
        return [_strip_timing(x) for x in doc]
    return doc


def _kill_resume(tmp_path, kills: int, trials: int = 20):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(CFG.replace("trials = 8", f"trials = {trials}"))
    _run(["run", str(cfg), "--out", str(tmp_path / "ref"), "--quiet"], tmp_path)
    rng = np.random.default_rng(20261215)
    points = sorted(rng.choice(np.arange(1, trials - 1), size=kills, replace=False).tolist())
    out = tmp_path / "killed"
    journal = out / "journal" / "constrained-noilc"
    for n, k in enumerate(points):
        args = CLI + ["run", str(cfg), "--out", str(out), "--quiet"] + (["--resume"] if n else [])
        proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        import time

        t0 = time.time()
        while time.time() - t0 < 600:  # a bound on the condition wait, not a sleep: busy CPUs are slow
            if journal.is_dir() and len(list(journal.glob("*.trial"))) >= k:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.002)
        proc.kill()  # SIGKILL
        proc.wait()
        doc = json.loads((out / "run.json").read_text())
        assert doc["complete"] is False
        # an incomplete folder is never silently reused
        p = _run(["run", str(cfg), "--out", str(out), "--quiet"], tmp_path, check=False)
        assert p.returncode == 2 and "--resume" in p.stderr and "Traceback" not in p.stderr
    _run(["run", str(cfg), "--out", str(out), "--quiet", "--resume"], tmp_path)
    a = json.loads((tmp_path / "ref" / "metrics.json").read_text())
    b = json.loads((out / "metrics.json").read_text())
    assert _strip_timing(a) == _strip_timing(b)
    from nnilc_opt.io import read_campaign

    la, lb = read_campaign(tmp_path / "ref" / "constrained-noilc.h5"), read_campaign(out / "constrained-noilc.h5")
    assert len(la.trials) == len(lb.trials) == trials
    for x, y in zip(la.trials, lb.trials):
        for ch in x.channels:
            assert np.array_equal(x.channels[ch], y.channels[ch]), ch
    assert json.loads((out / "run.json").read_text())["complete"] is True
    return points


def test_kill_and_resume_three_points(tmp_path):
    _kill_resume(tmp_path, kills=3, trials=10)


@pytest.mark.slow
def test_kill_and_resume_ten_random_points_in_twenty_trials(tmp_path):
    pts = _kill_resume(tmp_path, kills=10, trials=20)
    assert len(pts) == 10


def test_resume_refuses_another_configuration(tmp_path, capsys):
    from nnilc_opt.cli import main

    cfg = tmp_path / "cfg.toml"
    cfg.write_text(CFG.replace("trials = 8", "trials = 2"))
    out = tmp_path / "o"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "run.json").read_text())
    doc["complete"] = False
    (out / "run.json").write_text(json.dumps(doc))
    cfg.write_text(CFG.replace("trials = 8", "trials = 2").replace("seed = 5", "seed = 6"))
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--resume"]) == 2
    assert "another configuration" in capsys.readouterr().err


def test_start_signal_of_a_new_reference_is_projected_onto_the_limits_for_every_law():
    """Plant inversion seeded by twice the linear part (a seed that asks too much): where its linear
    prediction leaves the limits it is projected; the margin follows the command prediction errors
    of earlier start trials; every seeded trial after the first requests a command within ±1.5 V;
    the stroke is respected throughout."""
    from nnilc_opt.nn import LinearPart
    from nnilc_opt.projection import LimitProjector

    rig = rig_preset("voice-coil", friction="default")
    N = 2000
    lp = LinearPart(rig, N)
    sched = Schedule(tuple((Reference(kind="smooth-sine", frequency_hz=f, amplitude_mm=a, duration_s=2.0), 3)
                           for f, a in ((1.0, 30), (1.3, 38), (1.15, 36))))
    c = run_campaign(PlantInversionILC(beta=0.8), rig, SimulatedPlant(rig), sched,
                     seeder=lambda r, ts, ctx: 2.0 * lp(r))
    starts = [c.records[j] for j in (0, 3, 6)]
    assert any(r.info["seed_projection"] == "projected" and r.info["seed_violation_before"] > 0.1 for r in starts)
    for k, rec in enumerate(starts):
        if rec.info["seed_projection"] == "projected":
            assert rec.info["seed_violation_after"] <= 1e-9
        if k:
            errs = [s.info["command_prediction_error_V"] for s in starts[:k]]
            assert rec.info["seed_margin_V"] == pytest.approx(min(max(0.15, 1.5 * max(errs)), 0.95 * 1.5))
            assert rec.trial.max_abs_command_V <= 1.5  # the requested command of the seeded trial
    assert all(np.max(np.abs(r.trial.y_true)) <= rig.sensor.stroke_mm / 2 for r in c.records)
    # the projector keeps a signal that is already within the limits, bit for bit
    P = LimitProjector(rig, N)
    r = sched.segments[0][0].samples(rig.ts)
    u = 0.1 * lp(r)
    L = P.loop
    out, st, _ = P.project(u, L.T_vr @ r, L.T_yr @ r, 0.15)
    assert st == "within-limits" and np.array_equal(out, u)


def test_trial_to_trial_filter_gets_the_previous_smoothed_force_through_the_session(tmp_path):
    from nnilc_opt.loop import FilterSettings

    rig = rig_preset("voice-coil", friction="default")
    fs = FilterSettings(mode="kalman", model="trial-to-trial")
    sched = Schedule.single(Reference(kind="smooth-sine", frequency_hz=1.0, amplitude_mm=15, duration_s=1.0), 3)
    c = run_campaign(PlantInversionILC(beta=0.8), rig, SimulatedPlant(rig), sched, filter=fs)
    assert "disturbance_prior_N" not in c.records[0].trial.meta
    for j in (1, 2):
        prior = c.records[j].trial.meta["disturbance_prior_N"]
        assert np.array_equal(prior, c.records[j - 1].trial.meta["disturbance_smoothed_N"])
    # and it survives a save/restore: the prior is part of the session state
    s = ILCSession(PlantInversionILC(beta=0.8), rig, 1000, filter=fs)
    r = sched.segments[0][0].samples(rig.ts)
    s.end(SimulatedPlant(rig).run(r, s.begin(r, "a"), 0))
    s.save(tmp_path / "s.state")
    s2 = ILCSession(PlantInversionILC(beta=0.8), rig, 1000, filter=fs).load(tmp_path / "s.state")
    assert np.array_equal(s2.dist_prior[1], s.dist_prior[1])


def test_resume_of_a_finished_run_does_nothing(tmp_path, capsys):
    from nnilc_opt.cli import main

    cfg = tmp_path / "cfg.toml"
    cfg.write_text(CFG.replace("trials = 8", "trials = 2"))
    out = tmp_path / "o"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.is_file()}
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--resume"]) == 0
    after = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.is_file()}
    assert before == after


def test_session_init_creates_the_folders_it_writes_into(tmp_path):
    """``session init --session out/rig.state --out out2/next.csv`` with neither folder there (as the real-rig
    how-to runs it): the session's folder is made before its writer lock is taken, the signal's by its writer."""
    from nnilc_opt.cli import main

    cfg = Path(__file__).resolve().parents[1] / "examples" / "constrained_noilc.toml"
    assert main(["session", "init", str(cfg), "--session", str(tmp_path / "a" / "rig.state"),
                 "--out", str(tmp_path / "b" / "next.csv")]) == 0
    assert (tmp_path / "a" / "rig.state").is_file() and (tmp_path / "b" / "next.csv").is_file()
