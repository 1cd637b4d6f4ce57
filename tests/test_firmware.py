"""The reference firmware (``firmware/``): its host unit tests build and pass with the system C compiler, and
its codec and state machine agree with the Python codec and emulator on recorded frames."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from nnilc_opt.rig.serial import protocol as P

FW = Path(__file__).resolve().parents[1] / "firmware"
CC = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc") or shutil.which("clang")
pytestmark = pytest.mark.skipif(CC is None or shutil.which("make") is None, reason="no C compiler (cc) or make")


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    out = tmp_path_factory.mktemp("fw_build")
    res = subprocess.run(["make", "-s", "-C", str(FW), f"BUILD={out}", f"CC={CC}", "test"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    return out, res.stdout


def test_firmware_unit_tests_pass(build):
    _, stdout = build
    last = next(x for x in stdout.splitlines() if x.endswith(" failures"))
    n, f = (int(x.split()[0]) for x in last.split(", "))
    assert f == 0 and n >= 150, last


def _python_decode(wire: bytes) -> list[str]:
    out = []
    for f in P.FrameParser().feed(wire):
        out.append(f"BAD {f.reason}" if isinstance(f, P.BadFrame) else f"OK {f.type} {f.seq} {f.payload.hex()}")
    return out


def _recorded_stream(seed: int = 0) -> bytes:
    """Frames of every size, with corrupted, truncated and garbage pieces between them."""
    rng = np.random.default_rng(seed)
    parts = []
    for i in range(300):
        n = int(rng.choice([0, 1, 5, 253, 254, 255, 507, 508, 1000, 1024, int(rng.integers(0, 1025))]))
        payload = bytes(rng.integers(0, 256, n, dtype=np.uint8)) if i % 3 else bytes(n)  # zeros too
        w = bytearray(P.encode_frame(int(rng.integers(0, 256)), int(rng.integers(0, 65536)), payload))
        kind = i % 7
        if kind == 1:
            k = int(rng.integers(0, len(w) - 1))
            w[k] = (w[k] + int(rng.integers(1, 255))) % 256 or 1
        elif kind == 2:
            w = w[:int(rng.integers(1, len(w) - 1))] + b"\x00"
        elif kind == 3:
            w = bytearray(rng.integers(0, 256, int(rng.integers(1, 80)), dtype=np.uint8)) + b"\x00" + w
        parts.append(bytes(w))
    parts.append(bytes(range(1, 256)) * 6 + b"\x00")  # oversize garbage
    parts.append(P.encode_frame(0x82, 1, b"end"))
    return b"".join(parts)


def test_c_decoder_agrees_with_python_on_recorded_frames(build, tmp_path):
    out, _ = build
    wire = _recorded_stream()
    (tmp_path / "wire.bin").write_bytes(wire)
    subprocess.run([str(out / "codec_tool"), "decode", str(tmp_path / "wire.bin"), str(tmp_path / "dec.txt")],
                   check=True, timeout=60)
    c_lines = (tmp_path / "dec.txt").read_text().splitlines()
    py = _python_decode(wire)
    assert len(py) > 300 and sum(x.startswith("BAD") for x in py) > 50
    assert c_lines == py


def test_c_encoder_agrees_with_python(build, tmp_path):
    out, _ = build
    rng = np.random.default_rng(1)
    specs, want = [], b""
    for i in range(200):
        n = int(rng.integers(0, P.MAX_PAYLOAD + 1)) if i % 4 else int(rng.choice([0, 253, 254, 255, 508]))
        payload = bytes(rng.integers(0, 3, n, dtype=np.uint8)) if i % 2 else bytes(rng.integers(1, 256, n, dtype=np.uint8))
        t, s = int(rng.integers(0, 256)), int(rng.integers(0, 65536))
        specs.append(f"{t} {s} {payload.hex()}")
        want += P.encode_frame(t, s, payload)
    (tmp_path / "spec.txt").write_text("\n".join(specs) + "\n")
    subprocess.run([str(out / "codec_tool"), "encode", str(tmp_path / "spec.txt"), str(tmp_path / "enc.bin")],
                   check=True, timeout=60)
    assert (tmp_path / "enc.bin").read_bytes() == want


def _host_session(N: int = 25) -> tuple[list, np.ndarray, np.ndarray]:
    r = 10.0 * np.sin(0.1 * np.arange(N))
    u = 0.5 * np.cos(0.2 * np.arange(N))
    msgs = [P.Hello(P.PROTOCOL_VERSION), P.Arm(N, 0, 0)]
    for tab, vals in ((P.Table.REFERENCE, r), (P.Table.LEARNED, u)):
        msgs.append(P.TableBegin(tab, N, 8, 4))
        msgs += [P.TableChunk(tab, i, vals[i * 8:(i + 1) * 8]) for i in range(4)]
        msgs.append(P.TableEnd(tab))
    msgs.append(P.Arm(N, P.table_crc(u) ^ 1, P.table_crc(r)))           # refused: CRC mismatch, learned zeroed
    msgs.append(P.TableBegin(P.Table.LEARNED, N, 8, 4))
    msgs += [P.TableChunk(P.Table.LEARNED, i, u[i * 8:(i + 1) * 8]) for i in (0, 2)]  # chunk 2 out of order
    msgs.append(P.Start(0))                                               # refused: not armed
    msgs.append(P.Abort())
    bad = u.copy()
    bad[5] = 401.0
    for vals in (bad, u):
        msgs.append(P.TableBegin(P.Table.LEARNED, N, 8, 4))
        msgs += [P.TableChunk(P.Table.LEARNED, i, vals[i * 8:(i + 1) * 8]) for i in range(4)]
        msgs.append(P.TableEnd(P.Table.LEARNED))
        msgs.append(P.Arm(N, P.table_crc(vals), P.table_crc(r)))          # first refused (out of limits), then armed
    msgs.append(P.Start(5))
    return msgs, r, u


def _summary(m):
    """What both implementations must agree on (texts, names, timing and the simulated plant aside)."""
    if isinstance(m, P.RigInfo):
        return ("RIG_INFO", m.version, m.architecture, m.ts, m.v_min, m.v_max, m.stroke_mm, m.u_abs_max, m.n_c,
                m.controller, m.integrator)
    if isinstance(m, (P.Error, P.Fault)):
        return (type(m).__name__, m.code)
    if isinstance(m, P.Samples):
        return ("SAMPLES", m.first, m.data.size, m.data["r"].tobytes(), m.data["u"].tobytes())
    if isinstance(m, P.TrialEnd):
        return ("TRIAL_END", m.trial, m.n)
    return m


def test_firmware_and_emulator_answer_a_recorded_session_alike(build, tmp_path):
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.rig.serial.emulator import RigEmulator

    out, _ = build
    msgs, r, u = _host_session()
    host = b"".join(P.encode_message(m, i) for i, m in enumerate(msgs))
    (tmp_path / "host.bin").write_bytes(host)
    subprocess.run([str(out / "codec_tool"), "session", str(tmp_path / "host.bin"), str(tmp_path / "fw.bin")],
                   check=True, timeout=60)
    fw = [P.decode_message(f) for f in P.FrameParser().feed((tmp_path / "fw.bin").read_bytes())]
    emu = RigEmulator(rig_preset())
    rd, wr = os.pipe()
    try:
        emu._fd = wr
        for m in msgs:
            emu._handle(m)
        os.close(wr)
        data = b""
        while chunk := os.read(rd, 65536):
            data += chunk
    finally:
        os.close(rd)
    em = [P.decode_message(f) for f in P.FrameParser().feed(data)]
    assert [_summary(m) for m in fw] == [_summary(m) for m in em]
    kinds = [type(m).__name__ for m in fw]
    assert kinds.count("Error") == 4 and kinds.count("Nak") == 1 and kinds[-1] == "TrialEnd"
    assert any(isinstance(m, P.Armed) and m.u_max_abs == float(np.max(np.abs(u))) for m in fw)
    # the firmware's own stream: commands within the limits
    s = np.concatenate([m.data for m in fw if isinstance(m, P.Samples)])
    assert np.array_equal(s["r"], r) and np.all(np.abs(s["v_applied"]) <= 1.5)


def test_firmware_runs_and_reports_a_2khz_pid_as_the_host_models_it(build, tmp_path):
    """A two-state PID at 2 kHz in the firmware (fw_config_t from the host's matrices, as firmware/README.md
    says): its RIG_INFO passes the host's check against the configured rig, and its requested command on
    every streamed sample is the host controller's (``Controller.requested_command``) on the streamed
    reference, learned signal and measured position, saturated samples (held integrator) included."""
    import dataclasses

    from nnilc_opt.plant import rig_preset
    from nnilc_opt.rig.serial.runner import check_rig_info
    from tests.test_rig_contract import PID_2KHZ, pid

    out, _ = build
    ctl = pid(**PID_2KHZ)
    rig = dataclasses.replace(rig_preset(), controller=ctl, ts=ctl.ts)
    n = 2
    flat = [*np.ravel(ctl.Ac), *ctl.Br, *ctl.By, *ctl.Cc, ctl.Dr, ctl.Dy]
    (tmp_path / "ctl.txt").write_text(f"{ctl.ts!r} {n} {ctl.integrator}\n" + " ".join(repr(float(x)) for x in flat) + "\n")
    N = 400
    r = 30.0 * np.sin(2 * np.pi * np.arange(N) / N)  # large enough to saturate the ±1.5 V command
    u = 0.5 * np.cos(2 * np.pi * 3 * np.arange(N) / N)
    msgs = [P.Hello(P.PROTOCOL_VERSION)]
    for tab, vals in ((P.Table.REFERENCE, r), (P.Table.LEARNED, u)):
        k = -(-N // 64)
        msgs.append(P.TableBegin(tab, N, 64, k))
        msgs += [P.TableChunk(tab, i, vals[i * 64:(i + 1) * 64]) for i in range(k)]
        msgs.append(P.TableEnd(tab))
    msgs += [P.Arm(N, P.table_crc(u), P.table_crc(r)), P.Start(0)]
    (tmp_path / "host.bin").write_bytes(b"".join(P.encode_message(m, i) for i, m in enumerate(msgs)))
    subprocess.run([str(out / "codec_tool"), "session", str(tmp_path / "host.bin"), str(tmp_path / "fw.bin"),
                    str(tmp_path / "ctl.txt")], check=True, timeout=60)
    fw = [P.decode_message(f) for f in P.FrameParser().feed((tmp_path / "fw.bin").read_bytes())]
    info = fw[0]
    assert isinstance(info, P.RigInfo) and info.n_c == 2 and info.integrator == 0 and info.ts == 5e-4
    check_rig_info(info, rig, N)
    s = np.concatenate([m.data for m in fw if isinstance(m, P.Samples)])
    assert s.size == N and isinstance(fw[-1], P.TrialEnd)
    want = ctl.requested_command(s["r"] + s["u"], s["y"], rig.v_min, rig.v_max)
    assert np.any(np.abs(want) > rig.v_max)  # the anti-windup was exercised
    np.testing.assert_allclose(s["v"], want, rtol=0, atol=1e-12)
    assert np.all(s["v_applied"] == np.clip(s["v"], rig.v_min, rig.v_max))


def test_rig_info_c_initializer_builds_a_firmware_the_host_accepts(build, tmp_path):
    """``nnilc-opt rig info CONFIG --c`` (:func:`nnilc_opt.cli.rig.fw_config_c`) is the firmware's
    configuration: compiled with the firmware, its RIG_INFO passes the host's check bit for bit (a PID at
    2 kHz, and a controller without an integrator)."""
    import dataclasses

    from nnilc_opt.cli.rig import fw_config_c
    from nnilc_opt.plant import Controller, rig_preset
    from nnilc_opt.rig.serial.runner import check_rig_info
    from tests.test_rig_contract import PID_2KHZ, pid

    main_c = r'''
#include <stdio.h>
#include "app/trial.h"
#include "hal/host.h"
%s
static fw_t fw;
int main(int argc, char **argv)
{
    uint8_t v = PROTOCOL_VERSION, wire[FRAME_MAX_WIRE];
    size_t n;
    FILE *o;
    if (argc != 2 || fw_init(&fw, &RIG) != 0) return 3;
    n = frame_build(MSG_HELLO, 0, &v, 1, wire, sizeof wire);
    fw_rx_bytes(&fw, wire, n);
    o = fopen(argv[1], "wb");
    fwrite(host_tx, 1, host_tx_n, o);
    fclose(o);
    return 0;
}
'''
    srcs = [str(FW / s) for s in ("protocol/crc32.c", "protocol/cobs.c", "protocol/frame.c", "app/trial.c",
                                  "hal/host.c")]
    for k, ctl in enumerate([pid(**PID_2KHZ), Controller.emps(ts=2e-3)]):
        rig = dataclasses.replace(rig_preset(), controller=ctl, ts=ctl.ts)
        (tmp_path / f"rig{k}.c").write_text(main_c % fw_config_c(rig, name="lab rig"))
        exe = tmp_path / f"rig{k}"
        res = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{FW}", "-o", str(exe),
                              str(tmp_path / f"rig{k}.c"), *srcs, "-lm"], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        subprocess.run([str(exe), str(tmp_path / f"info{k}.bin")], check=True, timeout=60)
        (info,) = [P.decode_message(f) for f in P.FrameParser().feed((tmp_path / f"info{k}.bin").read_bytes())]
        assert info.name == "lab rig" and info.ts == ctl.ts
        check_rig_info(info, rig, 1000)
