"""Benchmarks of the serial rig protocol (group ``rig-serial``).

1. ``sample-stream-encode``: encoding one 6 s trial's sample stream (600 SAMPLES frames of 10 samples,
   COBS + CRC-32) in Python, against the baseline of the time those bytes take on the wire at
   1,000,000 bit/s 8N1 (100,000 bytes/s): ``ratio`` = how many times faster than the link the host
   codec is. Extras: the stream's measured bytes per second of rig time, ``bandwidth_fraction`` of the
   100 kB/s link, and the margin.
2. ``between-trials-N``: the latency between two trials through the emulator on a pty at ``--speed 0``:
   ``session.end`` (filter, law update, checks) + ``session.begin`` + the table check + the upload of the
   learned table (stop-and-wait chunks, CRC echo) + ARM, against the in-process session step
   (``end`` + ``begin``) as the baseline (``ratio`` < 1: the link's share is ``1 - ratio``). Extras:
   the upload alone, and the upload's wire time at 100 kB/s (on a pty the bytes move at memory speed;
   on the rig they move at the link's rate).
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from . import case, median_time

__all__ = ["GROUPS"]

LINK_BYTES_PER_S = 100_000.0


def _stream_case(quick: bool) -> dict:
    from ..rig.serial import protocol as P

    N = 6000
    rng = np.random.default_rng(0)
    rec = np.zeros(N, P.SAMPLE_DTYPE)
    for f in ("r", "y", "v", "v_applied", "u"):
        rec[f] = rng.standard_normal(N)
    K = P.SAMPLES_PER_FRAME

    def encode() -> int:
        return sum(len(P.encode_message(P.Samples(i, rec[i:i + K]), i // K)) for i in range(0, N, K))

    nbytes = encode()
    t = median_time(encode, repeat=3 if quick else 9)
    bps = nbytes / (N * 1e-3)
    return case("sample-stream-encode", N, t, "wire time of the same bytes at 1 Mbit/s 8N1 (100 kB/s)",
                nbytes / LINK_BYTES_PER_S, bytes_per_trial=nbytes, bytes_per_s=bps,
                bandwidth_fraction=bps / LINK_BYTES_PER_S, margin_fraction=1 - bps / LINK_BYTES_PER_S,
                budget_bytes_per_s=P.stream_bytes_per_second(1e-3))


def _latency_case(quick: bool) -> list[dict]:
    from ..laws import ConstrainedNormOptimalILC
    from ..loop import SimulatedPlant
    from ..plant import rig_preset
    from ..rig.serial import protocol as P
    from ..rig.serial.emulator import RigEmulator, open_pty
    from ..rig.serial.runner import HostLink, LinkSettings, check_table, open_serial
    from ..session import ILCSession
    from ..signals import Reference

    rig = rig_preset(friction="default")
    N = 2000 if quick else 6000
    r = Reference(frequency_hz=0.5, amplitude_mm=20.0).samples(rig.ts)[:N]
    law = ConstrainedNormOptimalILC(we=1.0, wdu=1e-4)
    plant = SimulatedPlant(rig)
    sess = ILCSession(law, rig, N)
    u = sess.begin(r, "bench")
    trial = plant.run(r, u, 0)

    def step() -> None:  # the in-process session step, on a copy of the state
        s = ILCSession.__new__(ILCSession)
        s.__dict__.update(sess.__dict__)
        s.records, s.seg_mse, s.seg_vmax, s.seed_errors = [], list(sess.seg_mse), list(sess.seg_vmax), []
        s.end(trial)
        s.begin(r, "bench")

    master, slave, path = open_pty()
    emu = RigEmulator(rig)
    stop = threading.Event()
    th = threading.Thread(target=emu.serve, args=(master, stop), daemon=True)
    th.start()
    port = open_serial(path, 5.0)
    try:
        link = HostLink(port, LinkSettings(timeout_s=5.0))
        link.hello()
        crc_r = link.upload(P.Table.REFERENCE, r)
        state = {}

        def between() -> None:
            s = ILCSession.__new__(ILCSession)
            s.__dict__.update(sess.__dict__)
            s.records, s.seg_mse, s.seg_vmax, s.seed_errors = [], list(sess.seg_mse), list(sess.seg_vmax), []
            s.end(trial)
            un = s.begin(r, "bench")
            check_table(rig, r, un, s.v_pred, allow_violation=True)
            t0 = time.perf_counter()
            crc_u = link.upload(P.Table.LEARNED, un)
            link.arm(N, crc_u, crc_r)
            state.setdefault("upload", []).append(time.perf_counter() - t0)
            link.send(P.Abort())  # back to IDLE for the next repetition
            while not isinstance(link.recv("bench"), P.Ack):
                pass

        rep = 3 if quick else 7
        t_step = median_time(step, repeat=rep)
        t_between = median_time(between, repeat=rep)
        t_upload = float(np.median(state["upload"]))
    finally:
        port.close()
        stop.set()
        th.join(5)
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass
    chunks = -(-N // P.CHUNK_SAMPLES)
    wire = sum(len(P.encode_message(P.TableChunk(0, i, u[i * P.CHUNK_SAMPLES:(i + 1) * P.CHUNK_SAMPLES]), i))
               for i in range(chunks)) + 3 * 40
    return [case(f"between-trials-{N}", N, t_between, "in-process session step (end + begin), constrained NOILC",
                 t_step, upload_arm_s=t_upload, upload_wire_s_at_1Mbit=wire / LINK_BYTES_PER_S,
                 predicted_between_trials_s_at_1Mbit=t_between - t_upload + wire / LINK_BYTES_PER_S, chunks=chunks)]


def _cases(quick: bool) -> list[dict]:
    return [_stream_case(quick), *_latency_case(quick)]


GROUPS = [("rig-serial", _cases)]
