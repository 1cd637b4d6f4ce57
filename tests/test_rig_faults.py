"""Fault injection on the real-rig path, through the CLI (``nnilc-opt session`` / ``replay``).

Every case must end in exactly one of two ways: a clear one-line error (exit 2, no
traceback, the field named) with nothing written and the session unchanged, or a safe
result whose written files hold only finite values within the configured limits.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nnilc_opt.cli import main
from nnilc_opt.io import read_campaign, write_campaign
from nnilc_opt.rig.session_io import read_next_signal

ROOT = Path(__file__).resolve().parents[1]

CFG = """name = "faults"
seed = 2
[rig]
preset = "voice-coil"
friction = "default"
[task]
reference = "smooth-sine:1:15"
duration_s = 1.0
trials = 4
[law]
type = "constrained-noilc"
"""


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A session awaiting trial 1, and a log holding trials 0 and 1 as the rig ran them."""
    d = tmp_path_factory.mktemp("rig")
    (d / "cfg.toml").write_text(CFG)
    (d / "cfg_inv.toml").write_text(CFG.replace('type = "constrained-noilc"',
                                                'type = "plant-inversion"\nbeta = 1.0\n[law.q]\ntype = "none"'))
    (d / "cfg_emps.toml").write_text(CFG.replace('preset = "voice-coil"\nfriction = "default"', 'preset = "emps"'))
    (d / "cfg_par.toml").write_text(CFG.replace('friction = "default"', 'friction = "default"\narchitecture = "parallel"'))
    (d / "cfg_kp.toml").write_text(CFG)  # same law, other controller gain is built below via [rig] edits
    s, log = str(d / "s.state"), str(d / "rig.h5")
    assert main(["session", "init", str(d / "cfg.toml"), "--session", s, "--out", str(d / "next.csv")]) == 0
    assert main(["session", "emulate-trial", "--session", s, "--signal", str(d / "next.csv"), "--log", log]) == 0
    assert main(["session", "next", log, "--session", s, "--out", str(d / "next.csv")]) == 0
    assert main(["session", "emulate-trial", "--session", s, "--signal", str(d / "next.csv"), "--log", log]) == 0
    return d


def _copy(base, tmp_path):
    for f in base.iterdir():
        if f.is_file():
            shutil.copy2(f, tmp_path / f.name)
    return tmp_path


def _mutate(path, fn, trial=1):
    """Apply ``fn`` to the channels of ``trial`` (``None``: of every trial)."""
    log = read_campaign(path)
    trials = []
    for t in log.trials:
        if trial is None or t.index == trial:
            ch = {k: np.array(v, float) for k, v in t.channels.items()}
            fn(ch)
            t = dataclasses.replace(t, channels=ch)
        trials.append(t)
    units = {k: u for k, u in log.units.items() if k == "time" or any(k in t.channels for t in trials)}
    write_campaign(path, dataclasses.replace(log, trials=tuple(trials), units=units))


def _expect_refusal(capsys, argv, *needles, written=None, session=None):
    before = {p: (p.read_bytes() if p.exists() else None) for p in ([written, session] if written else [session]) if p}
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (argv, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, (n, err)
    for p, b in before.items():
        assert (p.read_bytes() if p.exists() else None) == b, f"{p} changed on a refusal"


def _expect_safe(d, out="next.csv", limits=(-1.5, 1.5)):
    u, v, doc = read_next_signal(d / out)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(v))
    assert limits[0] - 1e-6 <= v.min() and v.max() <= limits[1] + 1e-6
    return doc


# ---------------------------------------------------------------- corrupted channels of the logged trial
def _big(x):
    x[:] = np.sign(np.sin(np.arange(x.size))) * 1e307


CHANNEL_FAULTS = {
    "learned-signal-1e307": (lambda c: _big(c["learned_signal"]), "requested_command"),
    "learned-signal-1e6": (lambda c: c.__setitem__("learned_signal", c["learned_signal"] * 0 + 1e6), "requested_command"),
    "learned-signal-unit-x1000": (lambda c: c.__setitem__("learned_signal", c["learned_signal"] * 1000), "requested_command"),
    "learned-signal-sign-flip": (lambda c: c.__setitem__("learned_signal", -c["learned_signal"]), "requested_command"),
    "learned-signal-shifted": (lambda c: c.__setitem__("learned_signal", np.roll(c["learned_signal"], 7)), "requested_command"),
    "learned-signal-zeroed": (lambda c: c.__setitem__("learned_signal", c["learned_signal"] * 0), "requested_command"),
    "measured-output-spike": (lambda c: c["measured_output"].__setitem__(300, c["measured_output"][300] + 50), "requested_command"),
    "measured-output-unit-m": (lambda c: c.__setitem__("measured_output", c["measured_output"] / 1000), "requested_command"),
    "measured-output-delayed": (lambda c: c.__setitem__("measured_output", np.roll(c["measured_output"], 3)), "requested_command"),
    "measured-output-1e300": (lambda c: c["measured_output"].__setitem__(10, 1e300), "requested_command"),
    "reference-other": (lambda c: c.__setitem__("reference", c["reference"] * 1.1), "requested_command"),
    "requested-command-scaled": (lambda c: c.__setitem__("requested_command", c["requested_command"] * 1.5), "requested_command"),
    "requested-command-1e307": (lambda c: c["requested_command"].__setitem__(5, 1e307), "requested_command"),
    "requested-command-missing-at-limit": (
        lambda c: (c.pop("requested_command"), c.__setitem__("command", np.clip(c["command"] * 10, -1.5, 1.5))),
        "no requested command was logged"),
    "learned-signal-one-sample-spike": (lambda c: c["learned_signal"].__setitem__(500, c["learned_signal"][500] + 5),
                                        "requested_command"),
    "reference-consistent-but-not-issued": (
        lambda c: (c.__setitem__("reference", c["reference"] * 0.5)), "requested_command"),
}


@pytest.mark.parametrize("name", sorted(CHANNEL_FAULTS))
@pytest.mark.parametrize("cmd", ["next", "replay"])
def test_corrupted_logged_trial_is_refused(base, tmp_path, capsys, name, cmd):
    d = _copy(base, tmp_path)
    fn, needle = CHANNEL_FAULTS[name]
    _mutate(d / "rig.h5", fn, trial=None if "missing" in name else 1)
    out = d / "out.csv"
    argv = (["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--out", str(out)] if cmd == "next"
            else ["replay", str(d / "rig.h5"), "--config", str(d / "cfg.toml"), "--out", str(out)])
    _expect_refusal(capsys, argv, needle, "trial 1", written=out, session=d / "s.state")


def test_issued_signal_check_catches_a_consistent_but_foreign_trial(base, tmp_path, capsys):
    """A trial the controller explains perfectly but that ran another learned signal: the session refuses."""
    d = _copy(base, tmp_path)
    from nnilc_opt.config import load_config
    from nnilc_opt.loop import SimulatedPlant

    cfg = load_config(d / "cfg.toml")
    log = read_campaign(d / "rig.h5")
    t = log.trials[1]
    tr = SimulatedPlant(cfg.plant).run(np.asarray(t.channels["reference"]), np.asarray(t.channels["learned_signal"]) * 0.9, 7)
    ch = dict(t.channels, learned_signal=tr.u, measured_output=tr.y, command=tr.v_applied, requested_command=tr.v,
              true_position=tr.y_true)
    write_campaign(d / "rig.h5", dataclasses.replace(log, trials=(log.trials[0], dataclasses.replace(t, channels=ch))))
    _expect_refusal(capsys, ["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--out",
                             str(d / "o.csv")], "learned_signal", "did not run the issued table", written=d / "o.csv",
                    session=d / "s.state")
    # the stateless replay has no issued signal to compare with: it accepts the consistent trial, safely
    assert main(["replay", str(d / "rig.h5"), "--config", str(d / "cfg.toml"), "--out", str(d / "o.csv")]) == 0
    _expect_safe(d, "o.csv")


# ---------------------------------------------------------------- configuration vs log
HEADER_FAULTS = {
    "emps-config-on-voice-coil-log": ("cfg_emps.toml", "command_limits"),
    "parallel-config-on-serial-log": ("cfg_par.toml", "architecture"),
}


@pytest.mark.parametrize("name", sorted(HEADER_FAULTS))
def test_log_of_another_rig_is_refused(base, tmp_path, capsys, name):
    d = _copy(base, tmp_path)
    cfg, needle = HEADER_FAULTS[name]
    _expect_refusal(capsys, ["replay", str(d / "rig.h5"), "--config", str(d / cfg), "--out", str(d / "o.csv")], needle,
                    written=d / "o.csv")
    _expect_refusal(capsys, ["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--config",
                             str(d / cfg), "--out", str(d / "o.csv")], written=d / "o.csv", session=d / "s.state")


@pytest.mark.parametrize("edit,needle", [
    (lambda log: dataclasses.replace(log, ts=2e-3), "ts"),
    (lambda log: dataclasses.replace(log, command_limits=(-1.0, 1.0)), "command_limits"),
    (lambda log: dataclasses.replace(log, command_limits=(-10.0, 10.0)), "command_limits"),
    (lambda log: dataclasses.replace(log, architecture="parallel"), "architecture"),
    (lambda log: dataclasses.replace(log, controller={**log.controller, "Dr": 0.5}), "controller.Dr"),
    (lambda log: dataclasses.replace(log, controller={**log.controller, "Dy": -0.5}), "controller.Dy"),
    (lambda log: dataclasses.replace(log, units={**log.units, "measured_output": "m"}), "requested_command"),
    (lambda log: dataclasses.replace(log, units={**log.units, "reference": "furlong"}), "reference"),
    (lambda log: dataclasses.replace(log, trials=(log.trials[0],)), "no trial with index 1"),
    (lambda log: dataclasses.replace(log, trials=(log.trials[0], dataclasses.replace(log.trials[1], complete=False))),
     "partial"),
], ids=["ts", "limits-narrow", "limits-wide", "architecture", "controller-Dr", "controller-Dy", "unit-m", "unit-bad",
        "trial-missing", "trial-partial"])
def test_log_header_mismatch_is_refused(base, tmp_path, capsys, edit, needle):
    d = _copy(base, tmp_path)
    log = read_campaign(d / "rig.h5")
    try:
        write_campaign(d / "rig.h5", edit(log))
    except Exception as exc:  # noqa: BLE001 - the log format itself refuses some edits: that is a refusal too
        from nnilc_opt.errors import NnilcError

        assert isinstance(exc, NnilcError), exc
        return
    _expect_refusal(capsys, ["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--out",
                             str(d / "o.csv")], needle, written=d / "o.csv", session=d / "s.state")


# ---------------------------------------------------------------- files: logs, sessions, outputs
def test_broken_files_are_refused(base, tmp_path, capsys):
    d = _copy(base, tmp_path)
    s, out = d / "s.state", d / "o.csv"
    raw = (d / "rig.h5").read_bytes()
    cases = []
    (d / "trunc.h5").write_bytes(raw[: len(raw) // 2])
    cases.append((["session", "next", str(d / "trunc.h5"), "--session", str(s), "--out", str(out)], "trunc.h5"))
    (d / "noise.h5").write_bytes(np.random.default_rng(0).bytes(4096))
    cases.append((["session", "next", str(d / "noise.h5"), "--session", str(s), "--out", str(out)], "noise.h5"))
    (d / "empty.h5").write_bytes(b"")
    cases.append((["session", "next", str(d / "empty.h5"), "--session", str(s), "--out", str(out)], "empty.h5"))
    cases.append((["session", "next", str(d / "missing.h5"), "--session", str(s), "--out", str(out)], "missing.h5"))
    (d / "adir.h5").mkdir()
    cases.append((["session", "next", str(d / "adir.h5"), "--session", str(s), "--out", str(out)], "adir.h5"))
    cases.append((["replay", str(d / "trunc.h5"), "--config", str(d / "cfg.toml"), "--out", str(out)], "trunc.h5"))
    # session files
    sraw = s.read_bytes()
    (d / "s_trunc.state").write_bytes(sraw[:-100])
    (d / "s_trunc.state.meta.json").write_text((d / "s.state.meta.json").read_text())
    cases.append((["session", "next", str(d / "rig.h5"), "--session", str(d / "s_trunc.state"), "--out", str(out)],
                  "checksum"))
    (d / "s_flip.state").write_bytes(sraw[:-50] + bytes([sraw[-50] ^ 0xFF]) + sraw[-49:])
    (d / "s_flip.state.meta.json").write_text((d / "s.state.meta.json").read_text())
    cases.append((["session", "next", str(d / "rig.h5"), "--session", str(d / "s_flip.state"), "--out", str(out)],
                  "checksum"))
    cases.append((["session", "next", str(d / "rig.h5"), "--session", str(d / "nosuch.state"), "--out", str(out)],
                  "nosuch.state"))
    (d / "s_nometa.state").write_bytes(sraw)
    cases.append((["session", "next", str(d / "rig.h5"), "--session", str(d / "s_nometa.state"), "--out", str(out)],
                  "session init"))
    # outputs that would overwrite an input or cannot be written
    cases.append((["session", "next", str(d / "rig.h5"), "--session", str(s), "--out", str(d / "rig.h5")], "input LOG"))
    cases.append((["session", "next", str(d / "rig.h5"), "--session", str(s), "--out", str(s)], "input --session"))
    cases.append((["replay", str(d / "rig.h5"), "--config", str(d / "cfg.toml"), "--out", str(d / "cfg.toml")],
                  "input --config"))
    cases.append((["replay", str(d / "rig.h5"), "--config", str(d / "cfg.toml"), "--out", str(d / "rig.h5")],
                  "input LOG"))
    (d / "afile").write_text("x")
    cases.append((["session", "next", str(d / "rig.h5"), "--session", str(s), "--out", str(d / "afile" / "o.csv")],
                  "afile"))
    cases.append((["session", "next", str(d / "rig.h5"), "--session", str(s), "--out", str(d)], "directory"))
    cases.append((["session", "init", str(d / "cfg.toml"), "--session", str(s), "--out", str(out)], "exists"))
    cases.append((["session", "init", str(d / "cfg.toml"), "--session", str(d / "n.state"), "--out",
                   str(d / "cfg.toml")], "input CONFIG"))
    cases.append((["session", "emulate-trial", "--session", str(s), "--signal", str(d / "missing.csv"), "--log",
                   str(d / "x.h5")], "missing.csv"))
    for argv, needle in cases:
        _expect_refusal(capsys, argv, needle, written=out if out.name in argv else None, session=s)


def test_mat_log_without_map_names_the_flag(base, tmp_path, capsys):
    from scipy.io import savemat

    savemat(tmp_path / "lab.mat", {"qg": np.zeros(10), "qm": np.zeros(10), "vir": np.zeros(10)})
    _expect_refusal(capsys, ["replay", str(tmp_path / "lab.mat"), "--config", str(base / "cfg.toml"), "--out",
                             str(tmp_path / "o.csv")], "--map", written=tmp_path / "o.csv")


def test_replaying_the_same_trial_twice_is_refused(base, tmp_path, capsys):
    d = _copy(base, tmp_path)
    argv = ["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--out", str(d / "o.csv")]
    assert main(argv) == 0
    capsys.readouterr()
    _expect_safe(d, "o.csv")
    _expect_refusal(capsys, argv, "no trial with index 2", written=d / "o.csv", session=d / "s.state")


def test_stale_or_edited_signal_files_are_detected(base, tmp_path):
    from nnilc_opt.errors import LogFormatError

    d = _copy(base, tmp_path)
    u, v, doc = read_next_signal(d / "next.csv")
    assert doc["trial"] == 1
    raw = (d / "next.csv").read_bytes()
    (d / "next.csv").write_bytes(raw.replace(b"\n5,", b"\n5,0", 1) if b"\n5," in raw else raw + b"1\n")
    with pytest.raises(LogFormatError, match="sidecar|checksum"):
        read_next_signal(d / "next.csv")
    (d / "next.csv").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(LogFormatError):
        read_next_signal(d / "next.csv")
    (d / "next.csv").write_bytes(raw)
    (d / "next.csv.json").unlink()
    with pytest.raises(LogFormatError, match="sidecar"):
        read_next_signal(d / "next.csv")


# ---------------------------------------------------------------- limits on what is written
def test_predicted_command_beyond_the_limits_is_refused_unless_allowed_and_nonfinite_never(base, tmp_path, capsys):
    """Plant inversion without Q at beta 1 on a noisy friction plant: its next table predicts a command
    beyond ±1.5 V; refused by default; --allow-violation writes it (the amplifier saturates)."""
    d = _copy(base, tmp_path)
    cfg = (d / "cfg_inv.toml").read_text().replace("smooth-sine:1:15", "smooth-sine:1:60")
    (d / "big.toml").write_text(cfg)
    assert main(["session", "init", str(d / "big.toml"), "--session", str(d / "b.state"), "--out", str(d / "b.csv")]) == 0
    assert main(["session", "emulate-trial", "--session", str(d / "b.state"), "--signal", str(d / "b.csv"), "--log",
                 str(d / "b.h5")]) == 0
    capsys.readouterr()
    argv = ["session", "next", str(d / "b.h5"), "--session", str(d / "b.state"), "--out", str(d / "b2.csv")]
    _expect_refusal(capsys, argv, "predicted_command", "--allow-violation", written=d / "b2.csv", session=d / "b.state")
    assert main(argv + ["--allow-violation"]) == 0
    u, v, doc = read_next_signal(d / "b2.csv")
    assert np.all(np.isfinite(u)) and doc["predicted_violation_V"] > 0


def test_nonfinite_is_never_written_even_when_allowed(tmp_path):
    from nnilc_opt.errors import SafetyError
    from nnilc_opt.rig.session_io import write_next_signal

    for bad in (np.nan, np.inf, -np.inf):
        u = np.zeros(10)
        u[3] = bad
        with pytest.raises(SafetyError, match="non-finite"):
            write_next_signal(tmp_path / "o.csv", u, np.zeros(10), 1e-3, "mm", {})
        assert not (tmp_path / "o.csv").exists()


def test_a_successful_step_writes_finite_values_within_limits(base, tmp_path, capsys):
    d = _copy(base, tmp_path)
    assert main(["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--out", str(d / "o.csv")]) == 0
    out = json.loads(capsys.readouterr().out)
    doc = _expect_safe(d, "o.csv")
    assert doc["csv"] == "o.csv" and doc["rows"] == 1000 and doc["trial"] == 2
    assert out["info"]["prediction_error_V"] is not None


def test_kill_during_the_write_leaves_the_old_table(base, tmp_path):
    """SIGKILL a child process in the middle of writing the next table (its write is slowed down):
    the table and sidecar on disk are the previous, valid pair."""
    d = _copy(base, tmp_path)
    before = (d / "next.csv").read_bytes()
    code = f"""
import os, time, nnilc_opt.atomic as A
real = os.replace
def slow(a, b):
    time.sleep(30)
    real(a, b)
A.os.replace = slow
from nnilc_opt.cli import main
main(["session", "next", r"{d / 'rig.h5'}", "--session", r"{d / 's.state'}", "--out", r"{d / 'next.csv'}"])
"""
    p = subprocess.Popen([sys.executable, "-c", code])
    import time

    t0 = time.time()
    while time.time() - t0 < 600 and not list(d.glob(".next.csv.*.tmp")):
        time.sleep(0.01)
    p.kill()
    p.wait()
    after = (d / "next.csv").read_bytes()
    assert after == before
    # the pair on disk is consistent, or the sidecar is gone (then the reader refuses): never a mixed valid pair
    from nnilc_opt.errors import LogFormatError

    try:
        u, v, doc = read_next_signal(d / "next.csv")
        assert doc["trial"] == 1
    except LogFormatError as exc:
        assert "sidecar" in str(exc)


def test_replay_trial_selection_and_mat_logs_with_a_map(base, tmp_path, capsys):
    d = _copy(base, tmp_path)
    assert main(["replay", str(d / "rig.h5"), "--config", str(d / "cfg.toml"), "--out", str(d / "o.csv"),
                 "--trials", "0"]) == 0
    assert json.loads(capsys.readouterr().out)["from_trial"] == 0
    _expect_refusal(capsys, ["replay", str(d / "rig.h5"), "--config", str(d / "cfg.toml"), "--out", str(d / "o2.csv"),
                             "--trials", "7"], "7", written=d / "o2.csv")


def test_replay_with_a_session_is_session_next(base, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        _copy(base, d)
    assert main(["session", "next", str(a / "rig.h5"), "--session", str(a / "s.state"), "--out", str(a / "o.csv")]) == 0
    assert main(["replay", str(b / "rig.h5"), "--config", str(b / "cfg.toml"), "--session", str(b / "s.state"),
                 "--out", str(b / "o.csv")]) == 0
    ua, va, _ = read_next_signal(a / "o.csv")
    ub, vb, _ = read_next_signal(b / "o.csv")
    assert np.array_equal(ua, ub) and np.array_equal(va, vb)
