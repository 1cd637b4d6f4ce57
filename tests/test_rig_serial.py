"""The serial rig: protocol codec properties, the runner against the emulator over a pty (a campaign equal
to the in-process one; every fault kind ends in a safe stop with a zero learned signal and an intact log),
and the two CLI commands in subprocesses."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from tests.rigemu import EmulatedRig, campaign_config, rig_and_inprocess
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("serial")

from nnilc_opt.rig.serial import protocol as P  # noqa: E402
from nnilc_opt.rig.serial.errors import BadFrameError, RigStoppedError  # noqa: E402

CFG = campaign_config("rig-serial-test", 3)


# --------------------------------------------------------------------------- codec
@given(st.binary(max_size=1200))
def test_cobs_round_trip_and_no_zero(data):
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + 1 + len(data) // 254
    assert P.cobs_decode(enc) == data


@given(st.integers(0, 255), st.integers(0, 0xFFFF), st.binary(max_size=P.MAX_PAYLOAD))
def test_frame_round_trip(t, seq, payload):
    wire = P.encode_frame(t, seq, payload)
    assert wire.endswith(b"\x00") and 0 not in wire[:-1]
    (f,) = P.FrameParser().feed(wire)
    assert f == P.Frame(t, seq, payload)


@settings(max_examples=300)
@given(st.binary(min_size=1, max_size=300), st.data())
def test_any_corruption_is_detected(payload, data):
    """A byte changed anywhere in a frame never yields a frame that differs from the one sent."""
    wire = bytearray(P.encode_frame(0x86, 77, payload))
    k = data.draw(st.integers(0, len(wire) - 2))
    new = data.draw(st.integers(1, 255).filter(lambda b: b != wire[k]))
    wire[k] = new
    out = P.FrameParser().feed(bytes(wire))
    assert out, "a corrupted frame vanished without a report"
    assert any(isinstance(x, P.BadFrame) for x in out)
    assert all(isinstance(x, P.BadFrame) for x in out)


@given(st.binary(min_size=1, max_size=300), st.data())
def test_truncation_is_detected(payload, data):
    wire = P.encode_frame(0x86, 5, payload)
    cut = data.draw(st.integers(1, len(wire) - 2))
    (x,) = P.FrameParser().feed(wire[:cut] + b"\x00")
    assert isinstance(x, P.BadFrame)
    assert x.reason in ("truncated", "crc", "cobs", "payload")


@given(st.binary(max_size=400), st.binary(max_size=100))
def test_parser_resyncs_after_garbage(garbage, payload):
    f = P.encode_frame(0x82, 9, payload)
    out = P.FrameParser().feed(garbage + b"\x00" + f + f[:3])
    assert out[-1] == P.Frame(0x82, 9, payload)


def test_parser_survives_oversize_garbage_and_byte_by_byte_feed():
    p = P.FrameParser()
    junk = bytes(range(1, 256)) * 8  # 2040 bytes without a delimiter
    f = P.encode_frame(0x81, 1, b"x" * 20)
    out = []
    for b in junk + b"\x00" + f:
        out += p.feed(bytes([b]))
    assert [x.reason for x in out if isinstance(x, P.BadFrame)] == ["oversize"]
    assert out[-1] == P.Frame(0x81, 1, b"x" * 20)


def test_crc_is_zlib_ieee():
    assert P.crc32(b"123456789") == 0xCBF43926  # the CRC-32/ISO-HDLC check value


def test_every_message_round_trips():
    rec = np.zeros(3, P.SAMPLE_DTYPE)
    rec["r"], rec["flags"] = [1.0, 2.0, 3.5], [0, 1, 9]
    msgs = [P.Hello(1), P.RigInfo(1, 0, 1e-3, -1.5, 1.5, 400.0, 400.0, 6000, 1.0, 1, (1.0, 5e-4, -5e-4, 1.0, .12, -.12),
                                  "rig"),
            P.TableBegin(0, 6000, 64, 94), P.TableEnd(1), P.TableCrc(0, 6000, 0xDEADBEEF), P.Arm(6000, 1, 2),
            P.Armed(6000, 1, 2, 0.25), P.Start(4), P.TrialEnd(4, 6000, 1, 7), P.Abort(), P.Clear(), P.Ack(3, 9),
            P.Nak(3, 9, 4), P.Error(6, "crc"), P.Fault(10, "over-current")]
    for i, m in enumerate(msgs):
        back = P.decode_message(P.FrameParser().feed(P.encode_message(m, i))[0])
        assert back == m and type(back) is type(m)
    c = P.decode_message(P.decode_frame(P.encode_message(P.TableChunk(0, 3, np.array([1.5, -2.0])), 0)[:-1]))
    assert (c.table, c.index) == (0, 3) and np.array_equal(c.values, [1.5, -2.0])
    s = P.decode_message(P.decode_frame(P.encode_message(P.Samples(10, rec), 0)[:-1]))
    assert s.first == 10 and s.data.tobytes() == rec.tobytes()
    with pytest.raises(BadFrameError, match="malformed Samples"):
        P.decode_message(P.Frame(int(P.MsgType.SAMPLES), 0, struct.pack("<IB", 0, 2) + b"\x01" * 10))
    with pytest.raises(BadFrameError, match="unknown message type 0x55"):
        P.decode_message(P.Frame(0x55, 0, b""))


def test_sample_stream_fits_the_link_with_margin():
    """10 samples of 42 bytes per frame, 9 bytes of framing, COBS and delimiter: 43.7 kB/s of 100 kB/s."""
    bps = P.stream_bytes_per_second(1e-3)
    rec = np.zeros(P.SAMPLES_PER_FRAME, P.SAMPLE_DTYPE)
    rec["r"] = np.linspace(1, 2, rec.size)
    wire = len(P.encode_message(P.Samples(0, rec), 0))
    assert wire <= bps * P.SAMPLES_PER_FRAME * 1e-3
    assert bps == pytest.approx(43_700.0)
    assert bps < 0.5 * 100_000


# --------------------------------------------------------------------------- runner + emulator over a pty
def _cfg(tmp_path, dur=0.5, trials=3):
    from nnilc_opt.config import load_config

    p = tmp_path / "cfg.toml"
    p.write_text(CFG.format(dur=dur, trials=trials))
    return load_config(p)


def test_campaign_through_the_emulator_equals_the_in_process_campaign(tmp_path):
    from nnilc_opt.io import read_campaign
    from nnilc_opt.session import learned_signal_bounds

    cfg = _cfg(tmp_path, dur=1.0, trials=10)
    doc, camp, rig = rig_and_inprocess(cfg, tmp_path)
    v = cfg.variants[0]
    # a rig has no true position: the runner's MSE is that of the measured output, compared exactly
    mse_in = [float(np.mean((rec.trial.r - rec.trial.y) ** 2)) for rec in camp.records]
    assert doc["trials"] == 10
    assert doc["mse_mm2"] == mse_in
    assert mse_in[-1] < 0.01 * mse_in[0]  # it learned
    log = read_campaign(tmp_path / "out" / f"{v.name}.h5")
    assert len(log.trials) == 10
    for rec, tl in zip(camp.records, log.trials):
        assert np.array_equal(tl.channels["learned_signal"], rec.trial.u)
        assert np.array_equal(tl.channels["measured_output"], rec.trial.y)
    # every table the rig armed was within its bound, and no command outside the limits was applied
    assert len(rig.emu.armed_history) == 10
    for (u, r), tl in zip(rig.emu.armed_history, log.trials):
        lo, hi = learned_signal_bounds(cfg.model, r)
        assert np.all(u >= lo) and np.all(u <= hi)
        vap = tl.channels["command"]
        assert np.all(vap >= cfg.model.v_min) and np.all(vap <= cfg.model.v_max)
    assert json.loads((tmp_path / "out" / "run.json").read_text())["complete"] is True


#: fault kind -> (emulator options, what the one-line message must say)
# Link timeouts, chosen so that a busy machine (two busy-loop processes beside the suite) cannot hit them
# on a healthy frame stream, while the timeout faults (the emulator goes silent for 3 s) still must:
# 1 s for the fault cases (their healthy trial 0 included), the runner's 2 s default elsewhere.
FAULT_LINK_TIMEOUT_S = 1.0


def _link(timeout_s):
    from nnilc_opt.rig.serial.runner import LinkSettings

    return LinkSettings(timeout_s=timeout_s, stop_timeout_s=3.0)


FAULTS = {
    "timeout": (dict(delay_s=3.0), r"TABLE_END\): timeout, no frame from the rig for 1 s"),
    "corrupt": ({}, r"CRC error: frame type 0x86"),
    "table-crc": ({}, r"CRC error: the rig stored 500 values with CRC-32 0x[0-9A-F]{8}, the table sent .* not armed"),
    "truncate": ({}, r"truncated frame"),
    "drop": ({}, r"dropped frame\(s\): sequence number \d+, expected \d+"),
    "duplicate": ({}, r"duplicated frame \(sequence number \d+ twice\)"),
    "reorder-acks": ({}, r"out-of-order chunk acknowledgement: chunk 3 sent, the rig acknowledged chunk 4"),
    "wrong-version": ({}, r"wrong version: the rig speaks protocol v3, this runner v2"),
    "wrong-limits": ({}, r"RIG_INFO.v_max: wrong limits/description: the rig reports 2 V, the configuration 1.5 V"),
    "wrong-ts": ({}, r"RIG_INFO.ts: .* 0.002 s, the configuration 0.001 s"),
    "wrong-architecture": ({}, r"RIG_INFO.architecture: .*'parallel', the configuration 'serial'"),
    "wrong-controller": ({}, r"RIG_INFO.controller.Dr: wrong controller \(relative tolerance 1e-09; .*\): the rig "
                             r"reports 0.1212, the configuration 0.12; refusing to start"),
    "fault-flag": ({}, r"firmware fault flag set at sample 30"),
    "die-mid-trial": ({}, r"the rig closed the link"),
    "die-mid-upload": ({}, r"the rig closed the link"),
    "delay": (dict(delay_s=3.0), r"trial 1 \(sample 30 of 500\): timeout"),
    "slow-link": (dict(speed=2.0, link_bytes_per_s=30000.0), r"slow link: the sample stream is .* behind the rig's clock"),
    "garbage": ({}, r"invalid frame on the line"),
}


@pytest.mark.parametrize("kind", sorted(FAULTS))
def test_every_fault_stops_safely(kind, tmp_path):
    from nnilc_opt.io import read_campaign
    from nnilc_opt.rig.serial.emulator import FaultPlan
    from nnilc_opt.rig.serial.runner import LinkSettings, run_rig_campaign
    from nnilc_opt.run import RunFolder

    opts, pattern = FAULTS[kind]
    opts = dict(opts)
    speed = opts.pop("speed", 0.0)
    cfg = _cfg(tmp_path)
    rig = EmulatedRig(cfg, tmp_path, speed=speed, fault=FaultPlan(kind=kind, trial=1, frame=3, **opts))
    out = tmp_path / "out"
    try:
        with pytest.raises(RigStoppedError, match=pattern) as ei:
            run_rig_campaign(cfg, rig.path, out, settings=_link(FAULT_LINK_TIMEOUT_S))
        rig.close()  # the emulator's thread has ended: its state file is final (no sleep to wait for it)
        rep = rig.report()
    finally:
        rig.close()
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("stopped safely at trial ")
    # the rig holds no non-zero learned signal: armed zero after the safe stop, or reset (died), or never given one
    assert rep["learned_max_abs"] == 0.0
    if kind.startswith("die"):
        assert rep["state"] == "DEAD" and "reset it before any further trial" in msg
    elif kind == "wrong-version":
        assert not rep["armed"] and "nothing was sent after HELLO" in msg
    else:
        assert rep["armed"] and rep["armed_learned_max_abs"] == 0.0 and "zero learned signal armed" in msg
        assert rep["armed_learned_crc"] == P.table_crc(np.zeros(500))
    if kind.startswith("wrong-"):  # refused at HELLO: no run was started, nothing in the run folder
        assert "nothing was written to" in msg and not out.exists()
        return
    # the log of the completed trials is intact
    stop = json.loads((out / "stop.json").read_text())
    done = 1
    assert stop["completed_trials"] == done
    if done:
        log = read_campaign(out / f"{cfg.variants[0].name}.h5")
        assert [t.index for t in log.trials] == [0] and log.trials[0].complete
        state, records = RunFolder(out, cfg).load_journal(cfg.variants[0].name)
        assert len(records) == 1 and state["j"] == 1
    assert json.loads((out / "run.json").read_text())["complete"] is False


def test_firmware_refuses_to_arm_a_table_outside_the_limits_or_with_another_crc(tmp_path):
    from nnilc_opt.rig.serial.errors import FirmwareFaultError
    from nnilc_opt.rig.serial.runner import HostLink, LinkSettings, open_serial

    cfg = _cfg(tmp_path)
    rig = EmulatedRig(cfg, tmp_path)
    try:
        link = HostLink(open_serial(rig.path, 1.0), LinkSettings(timeout_s=1.0))
        info = link.hello()
        r = np.zeros(500)
        crc_r = link.upload(P.Table.REFERENCE, r)
        u = np.full(500, info.u_abs_max * 1.01)
        crc_u = link.upload(P.Table.LEARNED, u)
        with pytest.raises(FirmwareFaultError, match="OUT_OF_LIMITS: ARM refused: learned signal"):
            link.arm(500, crc_u, crc_r)
        assert rig.report()["learned_max_abs"] == 0.0 and not rig.report()["armed"]
        crc_u = link.upload(P.Table.LEARNED, np.full(500, 0.5))
        with pytest.raises(FirmwareFaultError, match="CRC_MISMATCH"):
            link.arm(500, crc_u ^ 1, crc_r)
        assert rig.report()["learned_max_abs"] == 0.0
        link.port.close()
    finally:
        rig.close()


def test_runner_checks_every_table_before_upload():
    from nnilc_opt.errors import SafetyError
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.rig.serial.runner import check_table

    m = rig_preset()
    r = np.zeros(100)
    check_table(m, r, np.zeros(100), np.zeros(100))
    with pytest.raises(SafetyError, match="physical bound by 1 mm"):
        check_table(m, r, np.full(100, 201.0), np.zeros(100))
    with pytest.raises(SafetyError, match="predicted_command: trial 0: leaves \\[-1.5, 1.5\\] V by 0.1 V"):
        check_table(m, r, np.zeros(100), np.full(100, 1.6))
    check_table(m, r, np.zeros(100), np.full(100, 1.6), allow_violation=True)
    with pytest.raises(SafetyError, match="non-finite"):
        check_table(m, r, np.full(100, np.nan), np.zeros(100), allow_violation=True)


# --------------------------------------------------------------------------- the CLI in subprocesses
def _emulate(tmp_path, cfg_path, *extra):
    port_file = tmp_path / "port.txt"
    port_file.unlink(missing_ok=True)  # a second emulator in the same folder: never read the first one's port
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.Popen([sys.executable, "-m", "nnilc_opt.cli", "rig", "emulate", "--port-file", str(port_file),
                          "--config", str(cfg_path), "--speed", "0", "--state-file", str(tmp_path / "st.json"), *extra],
                         env=env, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not port_file.exists():
        assert p.poll() is None, p.stderr.read()
        assert time.monotonic() - t0 < 120, "the emulator did not start"  # a bound, not a wait: busy CPUs
        time.sleep(0.05)
    return p, port_file.read_text().strip(), env


def test_cli_rig_run_and_emulate(tmp_path):
    cfg_path = tmp_path / "cfg.toml"
    cfg_path.write_text(CFG.format(dur=0.5, trials=5))
    p, port, env = _emulate(tmp_path, cfg_path)
    try:
        ok = subprocess.run([sys.executable, "-m", "nnilc_opt.cli", "rig", "run", str(cfg_path), "--port", port,
                             "--trials", "2", "--out", str(tmp_path / "ok"), "--quiet"], env=env, capture_output=True,
                            text=True, timeout=300)
        assert ok.returncode == 0, ok.stderr
        assert json.loads(ok.stdout)["trials"] == 2
    finally:
        p.terminate()
        p.wait(10)
    assert p.returncode == 0
    p, port, env = _emulate(tmp_path, cfg_path, "--fault", "corrupt", "--fault-trial", "1")
    try:
        bad = subprocess.run([sys.executable, "-m", "nnilc_opt.cli", "rig", "run", str(cfg_path), "--port", port,
                              "--out", str(tmp_path / "bad"), "--timeout", "0.5"], env=env, capture_output=True,
                             text=True, timeout=300)
    finally:
        p.terminate()
        p.wait(10)
    assert bad.returncode == 2
    lines = [x for x in bad.stderr.splitlines() if "error" in x]
    assert len(lines) == 1 and lines[0].startswith("nnilc-opt rig: error: stopped safely at trial 1: ")
    assert "CRC error" in lines[0] and "zero learned signal armed" in lines[0]
    assert json.loads((tmp_path / "st.json").read_text())["armed_learned_max_abs"] == 0.0


def test_a_stopped_rig_run_resumes_from_its_journal(tmp_path):
    """A run that stopped safely (here: a corrupt frame in trial 1) continues with ``resume=True`` from
    its last completed trial on a fresh rig: the learned signals and measured MSEs equal those of the
    campaign that never stopped, the earlier stop.json is kept as stop-1.json, and a resume of the
    finished run returns its metrics without opening the port."""
    from nnilc_opt.errors import ConfigError
    from nnilc_opt.loop import SimulatedPlant, run_campaign
    from nnilc_opt.rig.serial.emulator import FaultPlan
    from nnilc_opt.rig.serial.runner import LinkSettings, run_rig_campaign

    cfg = _cfg(tmp_path, dur=0.5, trials=4)
    out = tmp_path / "out"
    st = _link(2.0)
    rig = EmulatedRig(cfg, tmp_path, fault=FaultPlan(kind="corrupt", trial=2, frame=3))
    try:
        with pytest.raises(RigStoppedError, match="stopped safely at trial 2"):
            run_rig_campaign(cfg, rig.path, out, settings=st)
    finally:
        rig.close()
    with pytest.raises(ConfigError, match="incomplete run"):  # no silent restart over a stopped run
        run_rig_campaign(cfg, "/nonexistent-port", out, settings=st)
    rig = EmulatedRig(cfg, tmp_path)
    try:
        doc = run_rig_campaign(cfg, rig.path, out, settings=st, resume=True)
    finally:
        rig.close()
    assert len(rig.emu.armed_history) == 2  # trials 2 and 3 only
    v = cfg.variants[0]
    camp = run_campaign(v.law, cfg.model, SimulatedPlant(cfg.plant), cfg.schedule, seed=cfg.seed, filter=v.filter,
                        on_reference_change=v.on_reference_change)
    assert doc["trials"] == 4
    assert doc["mse_mm2"] == [float(np.mean((rec.trial.r - rec.trial.y) ** 2)) for rec in camp.records]
    for (u, _), rec in zip(rig.emu.armed_history, camp.records[2:]):
        assert np.array_equal(u, rec.trial.u)
    assert json.loads((out / "stop-1.json").read_text())["completed_trials"] == 2 and not (out / "stop.json").exists()
    assert json.loads((out / "run.json").read_text())["complete"] is True
    assert run_rig_campaign(cfg, "/nonexistent-port", out, settings=st, resume=True) == doc


SEEDED_CFG = CFG.replace('''[task]
reference = "smooth-sine:0.5:20"
duration_s = {dur}
trials = {trials}
''', '''[task]
duration_s = {dur}
[[task.schedule]]
reference = "smooth-sine:0.5:20"
trials = 2
[[task.schedule]]
reference = "smooth-sine:0.7:20"
trials = 2

[nn]
train_law = {{ type = "plant-inversion", beta = 0.8 }}
train_references = ["smooth-sine:0.5:20", "smooth-sine:0.6:20", "smooth-sine:0.8:20"]
train_trials = 3
epochs = 3
seed = 1
''') + '''
[seeding]
mode = "linear+nn"
'''


def test_a_seeded_rig_run_resumes_with_the_network_it_started_with(tmp_path):
    """A seeding run saves its network in the run folder; a resume reads it back (the journal checks its
    SHA-256), so the resumed campaign equals the one that never stopped; a resume over a folder whose
    network was swapped is refused."""
    from nnilc_opt.config import load_config
    from nnilc_opt.rig.serial.emulator import FaultPlan
    from nnilc_opt.rig.serial.runner import LinkSettings, run_rig_campaign
    from nnilc_opt.session import SessionFileError

    p = tmp_path / "seeded.toml"
    p.write_text(SEEDED_CFG.format(dur=0.5))
    cfg = load_config(p)
    st = _link(2.0)
    rig = EmulatedRig(cfg, tmp_path)
    try:
        whole = run_rig_campaign(cfg, rig.path, tmp_path / "whole", settings=st)
    finally:
        rig.close()
    out = tmp_path / "out"
    rig = EmulatedRig(cfg, tmp_path, fault=FaultPlan(kind="corrupt", trial=2, frame=3))  # the seeded trial
    try:
        with pytest.raises(RigStoppedError, match="stopped safely at trial 2"):
            run_rig_campaign(cfg, rig.path, out, settings=st)
    finally:
        rig.close()
    from nnilc_opt import nn

    saved = nn.TrainedEffortModel.load(out / "effort_model.nnilc")
    assert np.array_equal(saved.state.params.numpy(),
                          nn.TrainedEffortModel.load(tmp_path / "whole" / "effort_model.nnilc").state.params.numpy())
    swapped = tmp_path / "swapped"
    shutil.copytree(out, swapped)
    rig = EmulatedRig(cfg, tmp_path)
    try:
        doc = run_rig_campaign(cfg, rig.path, out, settings=st, resume=True)
    finally:
        rig.close()
    assert whole["seeded"] == [True, False, True, False]  # each reference starts from u_l + NN
    assert doc["mse_mm2"] == whole["mse_mm2"] and doc["trials"] == 4 and doc["seeded"] == whole["seeded"]
    # another network in the folder: the journal's seeder identity no longer matches
    saved.fine_tune([], [], epochs=1).save(swapped / "effort_model.nnilc")
    # (the folder is opened once the rig has answered HELLO: a run folder is never touched before)
    rig = EmulatedRig(cfg, tmp_path)
    try:
        with pytest.raises(SessionFileError, match="effort network differs"):
            run_rig_campaign(cfg, rig.path, swapped, settings=st, resume=True)
    finally:
        rig.close()
    assert rig.report()["learned_max_abs"] == 0.0
