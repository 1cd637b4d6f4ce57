r"""A rig on a pseudo-terminal: the reference firmware's state machine in Python around the compiled
nonlinear simulator (``nnilc-opt rig emulate``), with fault injection.

The emulator behaves as ``firmware/app/trial.c`` does (``docs/rig-protocol.md``, section 4):

.. code-block:: text

    IDLE --TABLE_BEGIN--> TABLE --TABLE_END--> IDLE (table stored, TABLE_CRC echoed)
    IDLE --ARM(crc)--> ARMED   only if both tables are stored, their CRC-32 are the ARM's and
                               every value is finite and within the limits (else ERROR, learned zeroed)
    ARMED --START--> RUNNING --(N samples streamed)--> DONE (learned table consumed: zeroed)
    any --ABORT--> IDLE (learned zeroed);  any fault --> FAULT (learned zeroed) --CLEAR--> IDLE

A trial runs the compiled simulator (:class:`nnilc_opt.loop.SimulatedPlant`, as ``nnilc-opt run``) on the configured rig with the armed
reference and learned signal (noise seed ``seed + trial index``), so a campaign through the
emulator equals the same campaign in-process; the command is clipped to the rig's limits as
the firmware's amplifier stage does, and both the requested and the applied command are
streamed. Samples are paced at ``speed`` times real time (``speed = 0``: as fast as possible).

After every state change the emulator writes ``state_file`` (JSON, atomically): its state, the
largest learned-signal magnitude stored and armed, the trials run and the faults injected; the
tests read it to check what the rig was left with. A rig that "dies" closes the link and is left
as after a reset (the firmware zeroes its tables at boot).
"""

from __future__ import annotations

import os
import select
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ...jsonout import dumps
from ...errors import ConfigError
from ...plant import Rig
from . import protocol as P

__all__ = ["FAULT_KINDS", "LYING_FAULTS", "FaultPlan", "RigEmulator", "rig_info_for", "controller_flat", "open_pty"]

#: Fault kinds of :class:`FaultPlan` (``--fault``).
FAULT_KINDS = ("none", "drop", "corrupt", "truncate", "delay", "duplicate", "garbage", "fault-flag", "die-mid-trial",
               "die-mid-upload", "reorder-acks", "table-crc", "timeout", "slow-link", "wrong-version", "wrong-limits",
               "wrong-ts", "wrong-architecture", "wrong-controller", "nan-sample", "position-beyond-stroke", "command-beyond-limits",
               "sensor-range")
#: Faults of a rig that streams a well-formed trial with lying samples (the host's trial check must refuse it).
LYING_FAULTS = ("nan-sample", "position-beyond-stroke", "command-beyond-limits", "sensor-range")


@dataclass(frozen=True)
class FaultPlan:
    """One injected fault.

    Parameters
    ----------
    kind : str
        One of :data:`FAULT_KINDS`. Stream faults (drop, corrupt, truncate, delay, duplicate,
        garbage, fault-flag, die-mid-trial) hit SAMPLES frame ``frame`` of trial ``trial``;
        upload faults (die-mid-upload, reorder-acks: chunk ``frame``; table-crc: the stored
        learned table; timeout: no answer to TABLE_END for ``delay_s``) hit the upload before
        trial ``trial``; slow-link throttles the link to ``link_bytes_per_s`` from trial ``trial``
        on; wrong-* change the RIG_INFO. Lying samples in a well-formed stream of trial ``trial``,
        from sample ``frame * SAMPLES_PER_FRAME``: nan-sample (one NaN measured sample),
        position-beyond-stroke (1e6 mm from there on), command-beyond-limits (twice the upper
        limit applied on that sample), sensor-range (every sample flagged SENSOR_RANGE).
    trial, frame : int
        Where the fault hits (>= 0).
    delay_s : float
        Delay of the delayed frame / silence of the timeout (s, > 0).
    link_bytes_per_s : float
        Throughput of the slow link (bytes per real second, > 0).
    """

    kind: str = "none"
    trial: int = 1
    frame: int = 3
    delay_s: float = 1.0
    link_bytes_per_s: float = 20000.0

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"fault.kind: expected one of {', '.join(FAULT_KINDS)}, got {self.kind!r}")
        for f in ("trial", "frame"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"fault.{f}: expected an integer >= 0, got {v!r}")
        for f in ("delay_s", "link_bytes_per_s"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ConfigError(f"fault.{f}: expected a finite number > 0, got {v!r}")


def controller_flat(controller) -> tuple[int, tuple, int]:
    """A :class:`~nnilc_opt.plant.Controller` as RIG_INFO carries it: ``(n_c, flat matrices, integrator)``
    (``Ac`` row-major, ``Br``, ``By``, ``Cc``, ``Dr``, ``Dy``; integrator :data:`~.protocol.INTEGRATOR_NONE`
    when there is none)."""
    c = controller
    Ac = np.atleast_2d(np.asarray(c.Ac, float))
    n = Ac.shape[0]
    vals = list(Ac.ravel()) + [float(x) for x in np.asarray(c.Br, float).ravel()] \
        + [float(x) for x in np.asarray(c.By, float).ravel()] + [float(x) for x in np.asarray(c.Cc, float).ravel()] \
        + [float(c.Dr), float(c.Dy)]
    integ = P.INTEGRATOR_NONE if c.integrator is None else int(c.integrator)
    return n, tuple(float(x) for x in vals), integ


def u_abs_max_for(rig: Rig) -> float:
    """The bound the firmware checks every learned-signal value against: serial, the stroke (mm);
    parallel, the command span (V) (the session's bound, :func:`~nnilc_opt.session.learned_signal_bounds`,
    is never wider)."""
    return float(rig.sensor.stroke_mm) if rig.architecture == "serial" else float(rig.v_max - rig.v_min)


def rig_info_for(rig: Rig, n_max: int, time_scale: float, name: str = "nnilc-opt emulator") -> P.RigInfo:
    """The RIG_INFO a rig with this description reports."""
    n_c, ctl, integ = controller_flat(rig.controller)
    if n_c > P.RigInfo.N_C_MAX:
        raise ConfigError(f"rig.controller: {n_c} states; RIG_INFO carries at most {P.RigInfo.N_C_MAX}")
    return P.RigInfo(version=P.PROTOCOL_VERSION, architecture=0 if rig.architecture == "serial" else 1, ts=rig.ts,
                     v_min=rig.v_min, v_max=rig.v_max, stroke_mm=rig.sensor.stroke_mm, u_abs_max=u_abs_max_for(rig),
                     n_max=int(n_max), time_scale=float(time_scale), n_c=n_c, controller=ctl, name=name,
                     integrator=integ)


def open_pty() -> tuple[int, int, str]:
    """A raw pseudo-terminal: ``(master fd, slave fd, slave path)``."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    return master, slave, os.ttyname(slave)


class _Died(Exception):
    pass


class RigEmulator:
    """The emulated rig (see the module docstring).

    Parameters
    ----------
    rig : Rig
        What is simulated (a configuration's ``plant``).
    seed : int
        Trial ``j`` uses noise seed ``seed + j`` (as :func:`nnilc_opt.loop.run_campaign`).
    speed : float
        Pace of the sample stream against real time (0: unpaced).
    fault : FaultPlan
    state_file : path, optional
    n_max : int
        Largest table the rig accepts (default :data:`nnilc_opt.config.N_MAX`).
    keep_tables : bool
        Keep a copy of every armed ``(u, r)`` in :attr:`armed_history` (for tests).
    """

    def __init__(self, rig: Rig, *, seed: int = 0, speed: float = 0.0, fault: FaultPlan = FaultPlan(),
                 state_file: str | Path | None = None, n_max: int | None = None, keep_tables: bool = False):
        from ...config import N_MAX

        if not isinstance(rig, Rig):
            raise ConfigError(f"rig: expected a Rig, got {type(rig).__name__}")
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not np.isfinite(speed) or speed < 0:
            raise ConfigError(f"--speed: expected a finite number >= 0, got {speed!r}")
        if not isinstance(fault, FaultPlan):
            raise ConfigError(f"fault: expected a FaultPlan, got {type(fault).__name__}")
        self.rig, self.seed, self.speed, self.fault = rig, int(seed), float(speed), fault
        self.state_file = None if state_file is None else Path(state_file)
        self.n_max = N_MAX if n_max is None else int(n_max)
        self.info = self._info()
        self.state: Literal["IDLE", "TABLE", "ARMED", "RUNNING", "DONE", "FAULT", "DEAD"] = "IDLE"
        self.tables: dict[int, np.ndarray] = {}
        self.armed: tuple | None = None        # (u, r) armed
        self.upload: dict | None = None
        self.trials_run = 0
        self.seq = 0
        self.events: list[str] = []
        self.last_error: str | None = None
        self._fd = -1
        self._parser = P.FrameParser()
        self._rng = np.random.default_rng(self.seed + 7919)
        self._throttle: tuple[float, int] | None = None  # (t0, bytes) of the slow link
        self._fired = False
        self.keep_tables = bool(keep_tables)
        self.armed_history: list[tuple[np.ndarray, np.ndarray]] = []
        self._warm_up()

    def _warm_up(self) -> None:
        """Build (or load) the compiled simulator of this rig now, not at the first START: a rig whose
        kernel is not cached yet (another controller order, another ts) would otherwise go silent for the
        compilation during trial 0, longer than the host's ``--timeout`` on a busy machine. Run before the
        port exists (``rig emulate`` writes its port file after this)."""
        from ...loop import SimulatedPlant

        SimulatedPlant(self.rig).run(np.zeros(2), np.zeros(2), 0)

    # ---------------------------------------------------------------- description
    def _info(self) -> P.RigInfo:
        info = rig_info_for(self.rig, self.n_max, self.speed)
        k = self.fault.kind
        from dataclasses import replace

        if k == "wrong-version":
            info = replace(info, version=P.PROTOCOL_VERSION + 1)
        elif k == "wrong-limits":
            info = replace(info, v_max=info.v_max + 0.5)
        elif k == "wrong-ts":
            info = replace(info, ts=2 * info.ts)
        elif k == "wrong-architecture":
            info = replace(info, architecture=1 - info.architecture)
        elif k == "wrong-controller":  # Dr 1 % off: a rig whose own controller is not the configuration's
            ctl = list(info.controller)
            ctl[-2] *= 1.01
            info = replace(info, controller=tuple(ctl))
        return info

    def report(self) -> dict:
        """What the rig holds (written to ``state_file``)."""
        u = self.tables.get(P.Table.LEARNED)
        return {"state": self.state, "armed": self.armed is not None,
                "armed_learned_max_abs": None if self.armed is None else float(np.max(np.abs(self.armed[0]), initial=0.0)),
                "armed_learned_crc": None if self.armed is None else P.table_crc(self.armed[0]),
                "learned_max_abs": 0.0 if u is None else float(np.max(np.abs(u), initial=0.0)),
                "trials_run": self.trials_run, "fault": self.fault.kind, "events": self.events[-20:],
                "last_error": self.last_error, "pid": os.getpid()}

    def _write_state(self) -> None:
        if self.state_file is None:
            return
        from ...atomic import refuse_special

        # written on every event: a rename without fsync (a test's view of the rig, not a record); never over
        # a FIFO, a device or a folder
        refuse_special(self.state_file, "--state-file")
        tmp = self.state_file.with_name(self.state_file.name + f".{os.getpid()}.tmp")
        tmp.write_text(dumps(self.report(), indent=1))
        os.replace(tmp, self.state_file)

    def _event(self, text: str) -> None:
        self.events.append(text)
        self._write_state()

    # ---------------------------------------------------------------- link
    def _send(self, msg, *, corrupt=False, truncate=False, duplicate=False, drop=False) -> None:
        seq = self.seq
        self.seq = (self.seq + 1) & 0xFFFF
        if drop:
            return
        if corrupt:  # a bit error on the line: one payload byte flipped after the CRC was computed
            import struct

            body = bytearray(struct.pack("<BHH", int(msg.TYPE), seq, 0) + msg.pack())
            body[3:5] = struct.pack("<H", len(body) - 5)
            crc = P.crc32(bytes(body))
            body[5 + (len(body) - 5) // 2] ^= 0x10
            data = P.cobs_encode(bytes(body) + struct.pack("<I", crc)) + b"\x00"
        else:
            data = P.encode_message(msg, seq)
        if truncate:
            data = data[:len(data) // 2] + b"\x00"
        self._write(data)
        if duplicate:
            self._write(data)

    def _write(self, data: bytes) -> None:
        if self._throttle is not None:
            t0, sent = self._throttle
            sent += len(data)
            self._throttle = (t0, sent)
            due = t0 + sent / self.fault.link_bytes_per_s
            while (d := due - time.monotonic()) > 0:
                time.sleep(min(d, 0.05))
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._fd, view)
            except BlockingIOError:
                select.select([], [self._fd], [], 0.05)
                continue
            view = view[n:]

    def _poll(self, timeout: float) -> list:
        """Messages received within ``timeout`` s (bad frames are answered with ERROR)."""
        r, _, _ = select.select([self._fd], [], [], timeout)
        if not r:
            return []
        try:
            data = os.read(self._fd, 65536)
        except OSError:
            return []
        out = []
        for f in self._parser.feed(data):
            if isinstance(f, P.BadFrame):
                self._send(P.Error(P.ErrorCode.BAD_FRAME, f.message[:200]))
                continue
            try:
                out.append(P.decode_message(f))
            except Exception as exc:  # noqa: BLE001 - a malformed host frame is answered, not fatal
                self._send(P.Error(P.ErrorCode.BAD_FRAME, str(exc)[:200]))
        return out

    def _die(self, where: str) -> None:
        self.tables, self.armed, self.upload = {}, None, None  # as after a reset: tables zeroed at boot
        self.state = "DEAD"
        self._event(f"died {where}")
        raise _Died(where)

    # ---------------------------------------------------------------- serve
    def serve(self, fd: int, stop=None) -> str:
        """Serve the protocol on ``fd`` (the pty master) until ``stop`` (a ``threading.Event``) is set,
        the link fails, or the rig dies; return why it ended."""
        self._fd = fd
        self._write_state()
        try:
            while stop is None or not stop.is_set():
                for m in self._poll(0.05):
                    self._handle(m)
            return "stopped"
        except _Died as exc:
            try:
                os.close(fd)
            except OSError:
                pass
            return f"died {exc}"
        except OSError as exc:
            return f"link closed ({exc})"

    def _fault_here(self, *kinds) -> bool:
        """Is this the place of the (one-shot) fault? A fault fires once: the safe stop that follows
        it talks to a healthy rig."""
        hit = self.fault.kind in kinds and self.trials_run == self.fault.trial and not self._fired
        return hit

    def _fire(self, text: str) -> None:
        self._fired = True
        self._event(f"fault: {text}")

    def _refuse(self, code: int, text: str, of: int | None = None, index: int = 0) -> None:
        self.last_error = text
        self._event(f"refused: {text}")  # the report is written before the answer: what the host sees is on file
        if of is None:
            self._send(P.Error(code, text))
        else:
            self._send(P.Nak(of, index, code))

    def _handle(self, m) -> None:
        T = P.MsgType
        if isinstance(m, P.Hello):
            self._send(self.info)
            return
        if isinstance(m, P.Abort):
            self.tables.pop(P.Table.LEARNED, None)
            self.armed, self.upload, self.state = None, None, "IDLE"
            self._event("aborted: learned signal zeroed")
            self._send(P.Ack(T.ABORT))
            return
        if isinstance(m, P.Clear):
            if self.state == "FAULT":
                self.state = "IDLE"
            self._send(P.Ack(T.CLEAR))
            self._event("cleared")
            return
        if self.state == "FAULT":
            self._refuse(P.ErrorCode.BAD_STATE, f"in FAULT: {type(m).__name__} refused (CLEAR first)")
            return
        if isinstance(m, P.TableBegin):
            self._table_begin(m)
        elif isinstance(m, P.TableChunk):
            self._table_chunk(m)
        elif isinstance(m, P.TableEnd):
            self._table_end(m)
        elif isinstance(m, P.Arm):
            self._arm(m)
        elif isinstance(m, P.Start):
            self._start(m)
        else:
            self._refuse(P.ErrorCode.BAD_STATE, f"unexpected {type(m).__name__} from the host")

    def _table_begin(self, m: P.TableBegin) -> None:
        T = P.MsgType
        if self.state == "RUNNING":
            return self._refuse(P.ErrorCode.BAD_STATE, "TABLE_BEGIN while running", T.TABLE_BEGIN)
        ok = m.table in (0, 1) and 1 <= m.n <= self.n_max and 1 <= m.chunk_samples <= P.MAX_PAYLOAD // 8 - 1 \
            and m.n_chunks == -(-m.n // m.chunk_samples)
        if not ok:
            return self._refuse(P.ErrorCode.BAD_LENGTH, f"bad table {m}", T.TABLE_BEGIN)
        self.armed = None  # a new upload disarms and drops the stored table (the firmware writes in place)
        self.tables.pop(m.table, None)
        self.upload = {"m": m, "buf": np.zeros(m.n), "next": 0}
        self.state = "TABLE"
        self._send(P.Ack(T.TABLE_BEGIN, 0))

    def _table_chunk(self, m: P.TableChunk) -> None:
        T = P.MsgType
        up = self.upload
        if self.state != "TABLE" or up is None or m.table != up["m"].table:
            return self._refuse(P.ErrorCode.BAD_STATE, "TABLE_CHUNK outside an upload", T.TABLE_CHUNK, m.index)
        if m.index != up["next"]:
            return self._refuse(P.ErrorCode.OUT_OF_ORDER, f"chunk {m.index}, expected {up['next']}", T.TABLE_CHUNK,
                                m.index)
        b = m.index * up["m"].chunk_samples
        want = min(up["m"].chunk_samples, up["m"].n - b)
        if m.values.size != want:
            return self._refuse(P.ErrorCode.BAD_LENGTH, f"chunk {m.index}: {m.values.size} values, expected {want}",
                                T.TABLE_CHUNK, m.index)
        if m.table == P.Table.LEARNED and self._fault_here("die-mid-upload") and m.index == self.fault.frame:
            self._fired = True
            self._die(f"mid-upload (chunk {m.index})")
        up["buf"][b:b + want] = m.values
        up["next"] += 1
        idx = m.index
        if m.table == P.Table.LEARNED and self._fault_here("reorder-acks") and m.index == self.fault.frame:
            idx = m.index + 1
            self._fire(f"chunk {m.index} acknowledged as {idx}")
        self._send(P.Ack(T.TABLE_CHUNK, idx))

    def _table_end(self, m: P.TableEnd) -> None:
        T = P.MsgType
        up = self.upload
        if self.state != "TABLE" or up is None or m.table != up["m"].table:
            return self._refuse(P.ErrorCode.BAD_STATE, "TABLE_END outside an upload", T.TABLE_END)
        if up["next"] != up["m"].n_chunks:
            return self._refuse(P.ErrorCode.INCOMPLETE, f"{up['next']} of {up['m'].n_chunks} chunks", T.TABLE_END)
        tab = up["buf"].copy()
        if m.table == P.Table.LEARNED and self._fault_here("table-crc"):
            tab[tab.size // 2] = np.nextafter(tab[tab.size // 2], np.inf)  # a bit flipped in the table memory
            self._fire("one stored value altered")
        if m.table == P.Table.LEARNED and self._fault_here("timeout"):
            self._fire(f"silent for {self.fault.delay_s} s")
            time.sleep(self.fault.delay_s)
        self.tables[m.table] = tab
        self.upload, self.state = None, "IDLE"
        self._send(P.TableCrc(m.table, tab.size, P.table_crc(tab)))
        self._event(f"table {m.table} stored ({tab.size} values)")

    def _check_tables(self, u: np.ndarray, r: np.ndarray) -> str | None:
        """The firmware's arming check: finite, ``|u| <= u_abs_max``, ``|r| <= stroke/2`` (serial:
        ``|r + u| <= stroke/2``)."""
        half = self.rig.sensor.stroke_mm / 2.0
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(r))):
            return "a table value is not finite"
        if np.max(np.abs(u)) > self.info.u_abs_max:
            return f"learned signal {np.max(np.abs(u)):.6g} beyond {self.info.u_abs_max:g}"
        if np.max(np.abs(r)) > half:
            return f"reference {np.max(np.abs(r)):.6g} mm beyond the stroke {half:g} mm"
        if self.rig.architecture == "serial" and np.max(np.abs(r + u)) > half:
            return f"reference + learned signal {np.max(np.abs(r + u)):.6g} mm beyond the stroke {half:g} mm"
        return None

    def _arm(self, m: P.Arm) -> None:
        u, r = self.tables.get(P.Table.LEARNED), self.tables.get(P.Table.REFERENCE)
        if self.state not in ("IDLE", "DONE", "ARMED"):
            return self._refuse(P.ErrorCode.BAD_STATE, f"ARM in {self.state}")
        if u is None or r is None or u.size != m.n or r.size != m.n:
            return self._refuse(P.ErrorCode.BAD_LENGTH, f"ARM for {m.n} samples: tables not stored")
        if P.table_crc(u) != m.crc_learned or P.table_crc(r) != m.crc_reference:
            self.tables.pop(P.Table.LEARNED, None)
            return self._refuse(P.ErrorCode.CRC_MISMATCH, "ARM: the tables' CRC differ from the ARM's; learned zeroed")
        why = self._check_tables(u, r)
        if why is not None:
            self.tables.pop(P.Table.LEARNED, None)
            return self._refuse(P.ErrorCode.OUT_OF_LIMITS, f"ARM refused: {why}; learned zeroed")
        self.armed = (u.copy(), r.copy())
        if self.keep_tables:
            self.armed_history.append(self.armed)
        self.state = "ARMED"
        self._event(f"armed (max |u| {float(np.max(np.abs(u), initial=0.0)):.6g})")
        self._send(P.Armed(m.n, m.crc_learned, m.crc_reference, float(np.max(np.abs(u), initial=0.0))))

    def _start(self, m: P.Start) -> None:
        from ...loop import SimulatedPlant

        if self.state != "ARMED" or self.armed is None:
            return self._refuse(P.ErrorCode.BAD_STATE, f"START in {self.state}: not armed")
        u, r = self.armed
        self.state = "RUNNING"
        self._event(f"running trial {m.trial}")
        tr = SimulatedPlant(self.rig).run(r, u, self.seed + int(m.trial))  # what run_campaign runs
        lo, hi = self.rig.v_min, self.rig.v_max
        v_app = np.clip(tr.v_applied, lo, hi)  # the amplifier stage: never outside the limits
        rec = np.zeros(r.size, P.SAMPLE_DTYPE)
        rec["r"], rec["y"], rec["v"], rec["v_applied"], rec["u"] = r, tr.y, tr.v, v_app, u
        rec["flags"] = np.where(tr.v != v_app, P.Flag.SATURATED, 0)
        half = self.rig.sensor.stroke_mm / 2.0
        rec["flags"] |= np.where(np.abs(tr.y) >= half - self.rig.sensor.lsb_mm, P.Flag.SENSOR_RANGE, 0).astype("<u2")
        if self._fault_here(*LYING_FAULTS):
            k, i0 = self.fault.kind, min(self.fault.frame * P.SAMPLES_PER_FRAME, r.size - 1)
            self._fire(f"{k} from sample {i0} of trial {m.trial}")
            if k == "nan-sample":
                rec["y"][i0] = np.nan
            elif k == "position-beyond-stroke":
                rec["y"][i0:] = 1e6
            elif k == "command-beyond-limits":
                rec["v_applied"][i0] = 2.0 * hi
            else:
                rec["flags"] |= np.uint16(P.Flag.SENSOR_RANGE)
        self._stream(m.trial, rec)

    def _stream(self, trial: int, rec: np.ndarray) -> None:
        K = P.SAMPLES_PER_FRAME
        kind = self.fault.kind if self._fault_here(self.fault.kind) else "none"
        if kind in ("drop", "corrupt", "truncate", "delay", "duplicate", "garbage", "fault-flag", "die-mid-trial"):
            self._fire(f"{kind} at SAMPLES frame {self.fault.frame} of trial {trial}")
        if self.fault.kind == "slow-link" and self.trials_run >= self.fault.trial and self._throttle is None:
            self._throttle = (time.monotonic(), 0)
        t0 = time.monotonic()
        crc = 0
        flags = 0
        n_frames = -(-rec.size // K)
        for i in range(n_frames):
            if self.speed > 0:
                due = t0 + (i + 1) * K * self.rig.ts / self.speed
                while (d := due - time.monotonic()) > 0:
                    time.sleep(min(d, 0.02))
            for mm in self._poll(0.0):  # an ABORT (or anything) arriving mid-trial
                if isinstance(mm, P.Abort):
                    self._handle(mm)
                    return
                self._refuse(P.ErrorCode.BAD_STATE, f"{type(mm).__name__} while running")
            part = rec[i * K:(i + 1) * K].copy()
            hit = i == self.fault.frame
            if kind == "fault-flag" and hit:
                part["flags"] = part["flags"] | np.uint16(P.Flag.FAULT)
                self._send(P.Samples(i * K, part))
                self.tables.pop(P.Table.LEARNED, None)
                self.armed, self.state = None, "FAULT"
                self.last_error = "amplifier over-current"
                self._send(P.Fault(P.ErrorCode.SENSOR, "amplifier over-current; learned signal zeroed"))
                self._event("fault: amplifier over-current (FAULT, learned zeroed)")
                return
            if kind == "die-mid-trial" and hit:
                self._die(f"mid-trial (frame {i})")
            if kind == "delay" and hit:
                time.sleep(self.fault.delay_s)
            if kind == "garbage" and hit:
                g = bytearray(self._rng.integers(0, 256, 48, dtype=np.uint8).tobytes())
                g[17] = 0
                self._write(bytes(g) + b"\x00")
            crc = zlib.crc32(part.tobytes(), crc)
            flags |= int(np.bitwise_or.reduce(part["flags"]))
            self._send(P.Samples(i * K, part), corrupt=kind == "corrupt" and hit, truncate=kind == "truncate" and hit,
                       duplicate=kind == "duplicate" and hit, drop=kind == "drop" and hit)
        self.tables.pop(P.Table.LEARNED, None)  # a table runs once: the next trial needs a new upload
        self.armed, self.state = None, "DONE"
        self.trials_run += 1
        self._send(P.TrialEnd(trial, rec.size, flags, crc & 0xFFFFFFFF))
        self._event(f"trial {trial} done")
