"""The rig-side contract of the serial path (issue 28, item 7, and the RIG_INFO part of item 1): a rig with
its own controller (any order, any sampling time) reports it in RIG_INFO and runs through ``rig run``; a rig
whose controller differs is refused naming the field and both values; ``rig run`` writes nothing before the
rig has answered HELLO; and the documented ``rig emulate ... &`` / ``rig run --port-file`` pair is race-free.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.rigemu import EmulatedRig, campaign_config, rig_and_inprocess, two_trial_session

pytest.importorskip("serial")

from nnilc_opt.plant import Controller  # noqa: E402
from nnilc_opt.rig.serial import protocol as P  # noqa: E402
from nnilc_opt.rig.serial.errors import PeerGoneError, RigMismatchError, RigStoppedError  # noqa: E402

CFG = campaign_config("rig-contract-test", 5)


def pid(kp, ki, kd, tf, ts):
    r"""A PID on the error ``e = r - y`` (mm -> V) with a filtered derivative, two states (the contract's
    discretization): the integrator :math:`I_{k+1} = I_k + k_i t_s e_k` (state 0, held by the anti-windup) and
    the derivative :math:`D(z) = k_d (z - 1) / ((t_f + t_s) z - t_f) = b + b (a - 1) / (z - a)`, with
    :math:`a = t_f/(t_f + t_s)`, :math:`b = k_d/(t_f + t_s)`: state :math:`w_{k+1} = a w_k + e_k`."""
    a, b = tf / (tf + ts), kd / (tf + ts)
    B = (ki * ts, 1.0)
    return Controller(((1.0, 0.0), (0.0, a)), B, tuple(-x for x in B), (1.0, b * (a - 1.0)), kp + b, -(kp + b), ts,
                      integrator=0, name="pid")


def _cfg(tmp_path, controller=None, ts=None, dur=0.3, trials=3, name="cfg.toml"):
    """A configuration whose rig has ``controller`` at ``ts`` (built in Python: the configuration keys for
    controllers are another part of the issue)."""
    from nnilc_opt.config import load_config

    p = tmp_path / name
    p.write_text(CFG.format(dur=dur, trials=trials))
    cfg = load_config(p)
    if controller is None:
        return cfg
    plant = dataclasses.replace(cfg.plant, controller=controller, ts=ts)
    model = dataclasses.replace(cfg.model, controller=controller, ts=ts)
    return cfg.with_(plant=plant, model=model)


def pi_lead(kp, ki, zc, pc, ts):
    r"""A PI in series with a lead filter of unit DC gain, two states: the integrator
    :math:`x_1' = x_1 + k_i t_s e` (state 0) and the lead's :math:`x_2' = p_c x_2 + p`, on the PI's output
    :math:`p = x_1 + k_p e`: :math:`L(z) = g (z - z_c)/(z - p_c) = g + g (p_c - z_c)/(z - p_c)`,
    :math:`g = (1 - p_c)/(1 - z_c)`."""
    g = (1 - pc) / (1 - zc)
    B = (ki * ts, kp)
    return Controller(((1.0, 0.0), (1.0, pc)), B, tuple(-x for x in B), (g, g * (pc - zc)), g * kp, -g * kp, ts,
                      integrator=0, name="pi-lead")


PID_2KHZ = dict(kp=0.12, ki=0.5, kd=2e-4, tf=2e-3, ts=5e-4)


# --------------------------------------------------------------------------- RIG_INFO carries any controller
@pytest.mark.parametrize("ctl", [
    Controller.pi(0.12, 0.5e-3, 1e-3),
    pid(**PID_2KHZ),
    pid(0.2, 1.0, 1e-4, 0.0, 2e-3),  # unfiltered derivative (tf = 0)
    pi_lead(0.12, 0.5, 0.9, 0.7, 2e-3),
    Controller.emps(),  # two states, no integrator
])
def test_rig_info_round_trips_any_controller(ctl):
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.rig.serial.emulator import rig_info_for
    from nnilc_opt.rig.serial.runner import check_rig_info

    rig = dataclasses.replace(rig_preset(), controller=ctl, ts=ctl.ts)
    info = rig_info_for(rig, 8192, 1.0)
    back = P.decode_message(P.decode_frame(P.encode_message(info, 7)[:-1]))
    assert back == info
    assert back.integrator == (P.INTEGRATOR_NONE if ctl.integrator is None else ctl.integrator)
    m = back.controller_matrices()
    assert np.array_equal(m["Ac"], np.atleast_2d(np.asarray(ctl.Ac, float)))
    assert np.array_equal(m["Cc"], np.asarray(ctl.Cc, float)) and m["Dy"][0] == ctl.Dy
    check_rig_info(back, rig, 1000)  # what it reports is what the configuration says


def test_rig_info_of_a_firmware_without_the_integrator_byte_is_refused_by_name():
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.rig.serial.emulator import rig_info_for
    from nnilc_opt.rig.serial.runner import check_rig_info

    rig = rig_preset()
    old = dataclasses.replace(rig_info_for(rig, 8192, 1.0), integrator=P.INTEGRATOR_UNREPORTED)
    back = P.RigInfo.unpack(old.pack())  # the v1 layout before the field: ends after the name
    assert back.integrator == P.INTEGRATOR_UNREPORTED
    with pytest.raises(RigMismatchError, match=r"RIG_INFO.controller.integrator: .* the rig reports not reported "
                                               r"\(a firmware before RIG_INFO.integrator: update it\), the "
                                               r"configuration state 0"):
        check_rig_info(back, rig, 1000)


@pytest.mark.parametrize("field, change, pattern", [
    ("Dr", lambda c: dataclasses.replace(c, Dr=c.Dr * (1 + 1e-6), Dy=c.Dy), r"controller.Dr: wrong controller"),
    ("Ac", lambda c: dataclasses.replace(c, Ac=((1.0, 0.0), (0.0, 0.5))), r"controller.Ac: wrong controller .* "
                                                                           r"the rig reports \[1 0; 0 0.5\]"),
    ("integrator", lambda c: dataclasses.replace(c, integrator=None), r"controller.integrator: .* reports none, "
                                                                       r"the configuration state 0"),
    ("n_c", lambda c: Controller.pi(0.12, 0.5 * 5e-4, 5e-4), r"controller.n_c: .* reports 1 state\(s\), the "
                                                             r"configuration 2 state\(s\)"),
])
def test_a_rig_with_another_controller_is_refused_naming_the_field(field, change, pattern):
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.rig.serial.emulator import rig_info_for
    from nnilc_opt.rig.serial.runner import CONTROLLER_RTOL, check_rig_info

    c = pid(**PID_2KHZ)
    cfg_rig = dataclasses.replace(rig_preset(), controller=c, ts=c.ts)
    rig = dataclasses.replace(cfg_rig, controller=change(c))
    with pytest.raises(RigMismatchError, match=pattern):
        check_rig_info(rig_info_for(rig, 8192, 1.0), cfg_rig, 1000)
    # within the stated tolerance it is the same controller
    c2 = dataclasses.replace(c, Dr=c.Dr * (1 + 0.1 * CONTROLLER_RTOL))
    check_rig_info(rig_info_for(dataclasses.replace(cfg_rig, controller=c2), 8192, 1.0), cfg_rig, 1000)


# --------------------------------------------------------------------------- a 2 kHz PID rig through rig run
@pytest.mark.parametrize("ctl, N", [(pid(**PID_2KHZ), 600), (pi_lead(0.12, 0.5, 0.9, 0.7, 2e-3), 150)],
                         ids=["pid-2kHz", "pi-lead-500Hz"])
def test_a_rig_with_its_own_controller_runs_through_rig_run_and_equals_the_in_process_campaign(ctl, N, tmp_path):
    cfg = _cfg(tmp_path, ctl, ctl.ts, dur=0.3, trials=4)
    assert cfg.N == N and cfg.model.ts == ctl.ts
    doc, camp, rig = rig_and_inprocess(cfg, tmp_path)
    assert rig.emu.info.ts == ctl.ts and rig.emu.info.n_c == 2 and rig.emu.info.integrator == 0
    assert doc["mse_mm2"] == [float(np.mean((rec.trial.r - rec.trial.y) ** 2)) for rec in camp.records]
    assert doc["mse_mm2"][-1] < doc["mse_mm2"][0]
    for u, _ in rig.emu.armed_history:
        assert u.size == N
    assert rig.report()["learned_max_abs"] == 0.0  # every table ran once


def test_a_rig_whose_own_controller_differs_is_refused_before_anything_is_written(tmp_path):
    from nnilc_opt.rig.serial.runner import run_rig_campaign

    rig_cfg = _cfg(tmp_path, pid(**PID_2KHZ), 5e-4, name="rig.toml")
    other = dict(PID_2KHZ, kd=3e-4)  # the lab's derivative gain is not the configuration's
    host_cfg = _cfg(tmp_path, pid(**other), 5e-4, name="host.toml")
    rig = EmulatedRig(rig_cfg, tmp_path)
    out = tmp_path / "out"
    try:
        with pytest.raises(RigStoppedError, match=r"stopped safely at trial 0: RIG_INFO.controller.Cc: wrong "
                                                  r"controller .* the rig reports \[1 -0.016\], the configuration "
                                                  r"\[1 -0.024\]; .*nothing was written to"):
            run_rig_campaign(host_cfg, rig.path, out)
    finally:
        rig.close()
    assert not out.exists()
    assert rig.report()["learned_max_abs"] == 0.0 and rig.report()["trials_run"] == 0


# --------------------------------------------------------------------------- no state before HELLO
def test_a_mistyped_port_leaves_nothing_and_the_retry_runs(tmp_path):
    from nnilc_opt.rig.serial.runner import LinkSettings, run_rig_campaign

    cfg = _cfg(tmp_path, trials=2)
    out = tmp_path / "runs" / "rig1"
    with pytest.raises(PeerGoneError, match=r"--port: '/dev/ttyNNILC-nope' does not exist \(waited 0.2 s\)"):
        run_rig_campaign(cfg, "/dev/ttyNNILC-nope", out, port_wait_s=0.2)
    assert not out.exists() and not out.parent.exists()
    # a port that opens but no rig answers HELLO: nothing written either
    from nnilc_opt.rig.serial.emulator import open_pty

    master, slave, path = open_pty()
    try:
        with pytest.raises(RigStoppedError, match=r"HELLO: timeout, .*nothing was sent after HELLO.*"
                                                  r"nothing was written to"):
            run_rig_campaign(cfg, path, out, settings=LinkSettings(handshake_s=0.3))
    finally:
        os.close(master)
        os.close(slave)
    assert not out.exists()
    rig = EmulatedRig(cfg, tmp_path)  # the same command, retried as it is
    try:
        doc = run_rig_campaign(cfg, rig.path, out)
    finally:
        rig.close()
    assert doc["trials"] == 2 and json.loads((out / "run.json").read_text())["complete"] is True


def test_port_from_file_waits_for_the_file_and_times_out_clearly(tmp_path):
    import threading

    from nnilc_opt.rig.serial.runner import port_from_file

    pf = tmp_path / "rig.port"
    with pytest.raises(PeerGoneError, match=r"--port-file: .*rig.port' does not exist or is unreadable after "
                                            r"waiting 0.1 s"):
        port_from_file(pf, 0.1)
    pf.write_text("/dev/ttyNNILC-gone\n")
    with pytest.raises(PeerGoneError, match=r"names '/dev/ttyNNILC-gone', which does not exist after waiting 0.1 s"):
        port_from_file(pf, 0.1)
    pf.unlink()
    target = tmp_path / "fake-port"
    target.write_text("")

    def later():  # the emulator comes up while port_from_file waits
        pf.write_text(str(target) + "\n")

    t = threading.Timer(0.3, later)
    t.start()
    try:
        assert port_from_file(pf, 60.0) == str(target)
    finally:
        t.join()


# --------------------------------------------------------------------------- the documented pair, as written
def test_the_documented_emulate_and_run_pair_is_race_free(tmp_path):
    """``nnilc-opt rig emulate --port-file F ... &`` followed at once by ``nnilc-opt rig run --port-file F``
    (docs/howto-real-rig.md), in one shell script: the runner waits for the file and the port it names."""
    import shutil

    cfg_path = tmp_path / "cfg.toml"
    cfg_path.write_text(CFG.format(dur=0.3, trials=2))
    bindir = Path(sys.executable).parent
    exe = bindir / "nnilc-opt"
    if not exe.exists():
        pytest.skip("the nnilc-opt entry point is not installed beside this interpreter")
    (tmp_path / "out").mkdir()
    script = f"""set -e
nnilc-opt rig emulate --port-file out/rig.port --config cfg.toml --speed 0 &
EMU=$!
trap 'kill $EMU 2>/dev/null || true' EXIT
nnilc-opt rig run cfg.toml --port-file out/rig.port --trials 2 --out out/runs/emulated --quiet
"""
    env = dict(os.environ, PATH=f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}")
    t0 = time.monotonic()
    res = subprocess.run([shutil.which("bash") or "/bin/bash", "-c", script], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1])["trials"] == 2
    assert json.loads((tmp_path / "out/runs/emulated/run.json").read_text())["complete"] is True
    assert time.monotonic() - t0 < 600


# --------------------------------------------------------------------------- a log rounded by its logger
def _round_log(src: Path, dst: Path, digits: int, perturb: float = 0.0) -> None:
    """``src`` with every channel written with ``digits`` significant digits (as a CSV of ``%.{digits}g``
    would hold it), and ``perturb`` mm added to one reference sample (a table the rig did not run)."""
    from nnilc_opt.io import read_campaign, write_campaign

    log = read_campaign(src)

    def rnd(x):
        return np.array([float(f"{v:.{digits}g}") for v in np.asarray(x, float)])

    trials = []
    for t in log.trials:
        ch = {k: rnd(v) for k, v in t.channels.items()}
        ch["reference"][len(ch["reference"]) // 3] += perturb
        trials.append(dataclasses.replace(t, channels=ch))
    write_campaign(dst, dataclasses.replace(log, trials=tuple(trials)))


@pytest.fixture(scope="module")
def awaiting(tmp_path_factory):
    """A session awaiting the log of trial 1 (non-zero learned signal), and that log (float64)."""
    return two_trial_session(tmp_path_factory.mktemp("rounded"), CFG.format(dur=0.5, trials=4))


def _next(d: Path, tmp_path: Path, log: Path):
    from nnilc_opt.rig.session_io import session_next

    work = tmp_path / "w"
    import shutil

    shutil.copytree(d, work)
    return session_next(log, work / "s.state", work / "next2.csv", config_path=work / "cfg.toml")


def test_a_log_rounded_to_5_digits_is_accepted_with_a_note_and_learns_like_the_exact_one(awaiting, tmp_path):
    exact = _next(awaiting, tmp_path / "a", awaiting / "rig.h5")
    _round_log(awaiting / "rig.h5", tmp_path / "r5.h5", 5)
    doc = _next(awaiting, tmp_path / "b", tmp_path / "r5.h5")
    notes = " ".join(doc["notes"])
    assert "reference: the log is rounded to 5 significant digits" in notes
    assert "learned_signal: the log is rounded to" in notes and "learns from the issued values" in notes
    # the session learned from the issued tables: the next signal differs from the exact log's only through
    # the rounded measured output and command (a few 1e-4 of the learned signal's size)
    u_a = np.loadtxt(tmp_path / "a" / "w" / "next2.csv", delimiter=",", skiprows=1, usecols=-1, ndmin=1)
    u_b = np.loadtxt(tmp_path / "b" / "w" / "next2.csv", delimiter=",", skiprows=1, usecols=-1, ndmin=1)
    assert exact["trial"] == doc["trial"] == 2
    assert np.max(np.abs(u_a - u_b)) <= 1e-2 * np.max(np.abs(u_a))


def test_a_log_rounded_to_4_digits_is_refused_naming_the_rounding_and_the_precision_needed(awaiting, tmp_path):
    from nnilc_opt.errors import LogFormatError

    _round_log(awaiting / "rig.h5", tmp_path / "r4.h5", 4)
    with pytest.raises(LogFormatError, match=r"field 'reference': differs from the one this session issued for "
                                             r"trial 1 by .* mm at sample \d+ \(tolerance 2e-05 mm = 1e-06 x max\(1, "
                                             r"19.9999 mm, the issued reference's largest magnitude\)\): the log is rounded to 4 significant digits .*the likely "
                                             r"cause is the logger's number format, not the rig; .*at least 7 "
                                             r"significant digits"):
        _next(awaiting, tmp_path, tmp_path / "r4.h5")


def test_a_rounded_log_of_another_table_is_refused_as_not_run(awaiting, tmp_path):
    from nnilc_opt.errors import LogFormatError

    _round_log(awaiting / "rig.h5", tmp_path / "bad.h5", 5, perturb=0.01)  # 0.01 mm: 20 rounding half-steps
    with pytest.raises(LogFormatError, match=r"field 'reference': differs .* by 0.0099\d* mm .*: the rig did not run "
                                             r"the issued table$"):
        _next(awaiting, tmp_path, tmp_path / "bad.h5")


def test_the_documented_tolerances_are_the_code_constants():
    """docs/log-format.md states the issued-table tolerance, the rounding rule and the consistency default
    in the terms of the constants the check uses."""
    from nnilc_opt.rig import trial_check as tc
    from nnilc_opt.rig.serial import runner

    text = (Path(__file__).resolve().parents[1] / "docs" / "log-format.md").read_text()
    assert f"`{tc.SIGNAL_REL_TOL:g} x max(1, max |issued|)`" in text  # the message's own terms
    assert f"`{tc.ROUNDING_REL_MAX:g} x max(1, max |issued|)`" in text
    assert f"{100 * tc.CONSISTENCY_REL_TOL:g} % of the command span" in text
    proto = (Path(__file__).resolve().parents[1] / "docs" / "rig-protocol.md").read_text()
    assert f"relative {runner.CONTROLLER_RTOL:g}" in proto and "requested_command" in text


def test_a_logged_flags_channel_is_checked_like_the_stream(awaiting, tmp_path):
    """A log that carries the rig protocol's sample flags as an extra channel (docs/log-format.md) gets the
    stream's check: SENSOR_RANGE on a sample refuses the trial; a non-integer flag is refused by name."""
    from nnilc_opt.errors import LogFormatError
    from nnilc_opt.io import read_campaign, write_campaign

    log = read_campaign(awaiting / "rig.h5")
    for name, value, pattern in (("range.h5", 8.0, r"field 'flags': SENSOR_RANGE on 1 sample\(s\) \(first 40\)"),
                                 ("float.h5", 0.5, r"field 'flags': 0.5 at sample 40 \(expected the rig protocol's")):
        trials = []
        for t in log.trials:
            fl = np.zeros(t.channels["reference"].size)
            fl[40] = value
            trials.append(dataclasses.replace(t, channels={**t.channels, "flags": fl}))
        units = {**log.units, "flags": "1"}
        write_campaign(tmp_path / name, dataclasses.replace(log, trials=tuple(trials), units=units))
        with pytest.raises(LogFormatError, match=pattern):
            _next(awaiting, tmp_path / name.split(".")[0], tmp_path / name)
