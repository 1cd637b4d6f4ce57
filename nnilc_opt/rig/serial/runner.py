r"""The campaign runner on a serial rig (``nnilc-opt rig run CONFIG --port PORT --trials N --out DIR``).

Between two trials the runner does what ``nnilc-opt session next`` does by hand, over the link
of ``docs/rig-protocol.md``:

.. code-block:: text

    HELLO -> RIG_INFO              refuse a rig whose version, limits, ts, architecture, stroke
                                   or controller differ from the configuration
    for j in trials:
        u_j <- session.begin(r_j)  the persistent ILCSession (nnilc_opt.session)
        check u_j                  finite, within its physical bound, predicted command within limits
        upload r_j (when new), u_j TABLE_BEGIN / TABLE_CHUNK (ACK per chunk) / TABLE_END
        verify TABLE_CRC == CRC-32 of what was sent, then ARM(crc) -> ARMED
        START -> SAMPLES ... -> TRIAL_END   sequence, sample index, flags, lag and stream CRC checked
        session.end(trial_j)       journal + campaign log written (nnilc_opt.run.RunFolder)

Any fault (timeout, CRC error, truncated/garbled frame, dropped or duplicated frame, out-of-order
chunk acknowledgement, wrong table echo, firmware fault, the peer gone, a slow link, a table that
fails its check) stops the campaign safely: ABORT, CLEAR, a zero learned signal uploaded and
armed, a ``stop.json`` saying why, and a :class:`~nnilc_opt.rig.serial.errors.RigStoppedError`
whose one-line message names the fault, what the rig was left with and the log of the completed
trials (which stays valid: it is rewritten atomically after each trial).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...jsonout import dumps, finite_json
from ...errors import ConfigError, NnilcError, SafetyError
from . import protocol as P
from .errors import (BadFrameError, DroppedFrameError, DuplicateFrameError, FirmwareFaultError, OutOfOrderChunkError,
                     PeerGoneError, ProtocolVersionError, RigLinkError, RigMismatchError, RigStoppedError,
                     RigTimeoutError, SlowLinkError, TableEchoError)

__all__ = ["LinkSettings", "HostLink", "check_rig_info", "check_table", "run_rig_campaign", "open_serial",
           "port_from_file", "PORT_WAIT_S", "RIG_INFO_RTOL", "CONTROLLER_RTOL"]


@dataclass(frozen=True)
class LinkSettings:
    """Timing of the host side of the link.

    Parameters
    ----------
    timeout_s : float
        Longest silence while an answer or the next SAMPLES frame is due (s).
    handshake_s : float
        Longest wait for RIG_INFO after HELLO (s; a rig may be booting).
    stop_timeout_s : float
        Longest wait for each answer during the safe stop (s).
    max_lag_s : float
        Largest lag of the sample stream behind the rig's clock (rig seconds) before the link is
        declared too slow (only when the rig reports a time scale > 0).
    chunk_samples : int
        Learned-signal samples per TABLE_CHUNK (1..127).
    """

    timeout_s: float = 2.0
    handshake_s: float = 5.0
    stop_timeout_s: float = 5.0
    max_lag_s: float = 0.25
    chunk_samples: int = P.CHUNK_SAMPLES

    def __post_init__(self):
        for f in ("timeout_s", "handshake_s", "stop_timeout_s", "max_lag_s"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ConfigError(f"link.{f}: expected a finite number of seconds > 0, got {v!r}")
        c = self.chunk_samples
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= (P.MAX_PAYLOAD - 5) // 8:
            raise ConfigError(f"link.chunk_samples: expected an integer in [1, {(P.MAX_PAYLOAD - 5) // 8}], got {c!r}")


#: Default bound of the wait for a port (or a port file) that does not exist yet (s): a USB rig being
#: enumerated, or an emulator started in the background a moment before (``rig emulate ... &``).
PORT_WAIT_S = 10.0


def _wait_until(cond, wait_s: float, poll_s: float = 0.02):
    """Poll ``cond()`` until it returns a true value or ``wait_s`` s have passed; return its last value."""
    deadline = time.monotonic() + wait_s
    while True:
        got = cond()
        if got or time.monotonic() >= deadline:
            return got
        time.sleep(min(poll_s, max(deadline - time.monotonic(), 0.0)))


def port_from_file(port_file: str | Path, wait_s: float = PORT_WAIT_S) -> str:
    """The port named in ``port_file`` (the one line ``nnilc-opt rig emulate --port-file`` writes), waiting
    at most ``wait_s`` s for the file to appear and for the port it names to exist.

    The emulator writes the file atomically, after its pseudo-terminal is open, so a file that exists
    names a port that serves; the file is read again on every poll (a file left by an earlier emulator
    names a port that is gone; the new emulator replaces it).

    Raises
    ------
    PeerGoneError
        ``--port-file`` naming the file and what was missing after the wait.
    """
    p = Path(port_file)

    def ready():
        try:
            text = p.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError):
            return None
        return text if text and "\n" not in text and Path(text).exists() else None

    got = _wait_until(ready, wait_s)
    if got:
        return got
    try:
        text = p.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        why = (exc.strerror or type(exc).__name__) if isinstance(exc, OSError) else "not UTF-8"
        raise PeerGoneError(f"--port-file: {str(p)!r} does not exist or is unreadable after waiting {wait_s:g} s "
                            f"({why}): is the rig emulator running (nnilc-opt rig emulate --port-file ...)?") from None
    raise PeerGoneError(f"--port-file: {str(p)!r} names {text[:120]!r}, which does not exist after waiting {wait_s:g} s "
                        "(a file left by an emulator that has stopped?)")


def open_serial(port: str, timeout_s: float, wait_s: float = 0.0):
    """Open ``port`` at 1,000,000 bit/s 8N1 (pyserial); a pty path works too. A port path that does not
    exist yet is waited for, at most ``wait_s`` s (then :class:`PeerGoneError` naming it)."""
    try:
        import serial
    except ImportError:
        from ...errors import MissingExtraError

        raise MissingExtraError("pyserial is not installed: pip install 'nnilc_opt[rig]'") from None
    local = "://" not in port  # pyserial URLs (socket://, rfc2217://, loop://) are not paths
    if local and wait_s > 0 and not _wait_until(lambda: os.path.exists(port), wait_s):
        raise PeerGoneError(f"--port: {port!r} does not exist (waited {wait_s:g} s): a mistyped port, or the rig "
                            "(or emulator) is not up; nothing was written")
    try:
        return serial.Serial(port, baudrate=1_000_000, bytesize=8, parity="N", stopbits=1, timeout=0.02,
                             write_timeout=timeout_s)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise PeerGoneError(f"--port: cannot open {port!r} ({exc})") from None


class HostLink:
    """The host side of the protocol over a byte port (``read(n)``, ``write(b)``, pyserial-like)."""

    def __init__(self, port, settings: LinkSettings = LinkSettings()):
        self.port, self.s = port, settings
        self.parser = P.FrameParser()
        self.queue: list = []
        self.tx_seq = 0
        self.rx_seq: int | None = None
        self.strict = False     # after the handshake every bad or out-of-sequence frame is an error
        self.info: P.RigInfo | None = None
        self.tolerated = 0      # bad frames skipped before the handshake (a rig's boot text)
        self.bytes_in = 0

    # ---------------------------------------------------------------- bytes
    def send(self, msg) -> None:
        data = P.encode_message(msg, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF
        try:
            self.port.write(data)
        except Exception as exc:  # noqa: BLE001 - SerialException, OSError, write timeout: the peer is gone
            raise PeerGoneError(f"the link failed while sending {type(msg).__name__} ({_short(exc)})") from None

    def _read(self) -> bytes:
        try:
            n = getattr(self.port, "in_waiting", 0) or 1
            data = self.port.read(n)
        except Exception as exc:  # noqa: BLE001 - SerialException / OSError EIO: hang-up
            raise PeerGoneError(f"the rig closed the link ({_short(exc)})") from None
        self.bytes_in += len(data)
        return data

    def _pump(self, what: str) -> None:
        for f in self.parser.feed(self._read()):
            if isinstance(f, P.BadFrame):
                if self.strict:
                    raise BadFrameError(f"{what}: invalid frame on the line ({f.message})", f.reason)
                self.tolerated += 1
                continue
            if self.strict and self.rx_seq is not None:
                if f.seq == self.rx_seq:
                    raise DuplicateFrameError(f"{what}: duplicated frame (sequence number {f.seq} twice)")
                want = (self.rx_seq + 1) & 0xFFFF
                if f.seq != want:
                    raise DroppedFrameError(f"{what}: dropped frame(s): sequence number {f.seq}, expected {want} "
                                            f"({(f.seq - want) & 0xFFFF} frame(s) lost)")
            self.rx_seq = f.seq
            try:
                self.queue.append(P.decode_message(f))
            except BadFrameError as exc:
                if self.strict:
                    raise BadFrameError(f"{what}: {exc}", exc.reason) from None
                self.tolerated += 1

    def recv(self, what: str, timeout_s: float | None = None, tick=None):
        """The next message; FAULT raises :class:`FirmwareFaultError`, silence :class:`RigTimeoutError`."""
        timeout_s = self.s.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        while not self.queue:
            if tick is not None:
                tick()
            if time.monotonic() > deadline:
                raise RigTimeoutError(f"{what}: timeout, no frame from the rig for {timeout_s:g} s")
            self._pump(what)
        m = self.queue.pop(0)
        if isinstance(m, P.Fault) and self.strict:
            raise FirmwareFaultError(f"{what}: the rig reported a fault ({_code(m.code)}: {m.text})")
        return m

    def expect(self, cls, what: str, timeout_s: float | None = None, tick=None):
        m = self.recv(what, timeout_s, tick)
        while (cls is not P.RigInfo and isinstance(m, P.RigInfo) and getattr(self, "_extra_infos", 0) > 0
               and m == self.info):
            # the late answer to a HELLO sent while the rig was still streaming an earlier trial (hello()
            # said HELLO again): the same RIG_INFO twice, skipped once per extra HELLO
            self._extra_infos -= 1
            m = self.recv(what, timeout_s, tick)
        if isinstance(m, cls):
            return m
        if isinstance(m, P.Nak):
            raise FirmwareFaultError(f"{what}: the rig refused it (NAK {_code(m.reason)}, index {m.index})")
        if isinstance(m, (P.Error, P.Fault)):
            raise FirmwareFaultError(f"{what}: the rig refused it ({_code(m.code)}: {m.text})")
        raise RigLinkError(f"{what}: expected {cls.__name__}, the rig sent {type(m).__name__}")

    # ---------------------------------------------------------------- protocol steps
    #: Longest wait for the end of a trial the rig is still streaming at HELLO (s): the trial of a
    #: host that was killed mid-trial on a rig paced at real time.
    STALE_TRIAL_WAIT_S = 120.0

    def hello(self, notice=None) -> P.RigInfo:
        """HELLO -> RIG_INFO (garbage before it is skipped: a rig's boot text).

        A rig still streaming the trial of an earlier, killed host answers with SAMPLES (and
        refuses HELLO while running): the host says so through ``notice(text)``, waits for that
        trial's TRIAL_END (at most :attr:`STALE_TRIAL_WAIT_S`) and says HELLO again."""
        try:
            self.port.reset_input_buffer()
        except Exception:  # noqa: BLE001 - not every port has it
            pass
        self.send(P.Hello(P.PROTOCOL_VERSION))
        hellos = 1
        t0 = time.monotonic()
        deadline = t0 + self.s.handshake_s
        stale: int | None = None  # samples of the earlier trial seen so far
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                if stale is not None:
                    raise RigTimeoutError(f"HELLO: the rig is still streaming a trial of an earlier run (killed host?): "
                                          f"{stale} samples seen, no TRIAL_END within {self.STALE_TRIAL_WAIT_S:g} s; "
                                          "reset the rig")
                raise RigTimeoutError(f"HELLO: timeout, no RIG_INFO from the rig within {self.s.handshake_s:g} s")
            m = self.recv("HELLO", left)
            if isinstance(m, P.RigInfo):
                self.info, self.strict = m, True
                self._extra_infos = hellos - 1  # HELLOs whose RIG_INFO may still come
                return m
            if isinstance(m, P.Samples):
                if stale is None and notice is not None:
                    notice(f"the rig is still streaming a trial of an earlier run (killed host?), at sample {m.first}: "
                           "waiting for its end")
                stale = m.first + m.data.size
                deadline = min(t0 + self.STALE_TRIAL_WAIT_S, time.monotonic() + self.s.handshake_s)
            elif isinstance(m, P.TrialEnd) and stale is not None:
                if notice is not None:
                    notice(f"the earlier trial ended ({m.n} samples); HELLO again")
                self.send(P.Hello(P.PROTOCOL_VERSION))
                hellos += 1
                deadline = time.monotonic() + self.s.handshake_s

    def upload(self, table: int, values: np.ndarray) -> int:
        """Upload a table in chunks (stop-and-wait, one ACK per chunk); verify the echoed CRC-32."""
        name = P.Table(table).name.lower()
        values = np.ascontiguousarray(values, dtype="<f8")
        k = self.s.chunk_samples
        n_chunks = -(-values.size // k)
        self.send(P.TableBegin(table, values.size, k, n_chunks))
        self.expect(P.Ack, f"upload of the {name} table (TABLE_BEGIN)")
        for i in range(n_chunks):
            self.send(P.TableChunk(table, i, values[i * k:(i + 1) * k]))
            a = self.expect(P.Ack, f"upload of the {name} table (chunk {i} of {n_chunks})")
            if a.of != P.MsgType.TABLE_CHUNK or a.index != i:
                raise OutOfOrderChunkError(f"upload of the {name} table: out-of-order chunk acknowledgement: chunk {i} "
                                           f"sent, the rig acknowledged chunk {a.index}")
        self.send(P.TableEnd(table))
        echo = self.expect(P.TableCrc, f"upload of the {name} table (TABLE_END)")
        want = P.table_crc(values)
        if echo.table != table or echo.n != values.size or echo.crc != want:
            raise TableEchoError(f"upload of the {name} table: CRC error: the rig stored {echo.n} values with CRC-32 "
                                 f"0x{echo.crc:08X}, the table sent has {values.size} values with 0x{want:08X}; not armed")
        return want

    def arm(self, n: int, crc_u: int, crc_r: int) -> P.Armed:
        self.send(P.Arm(n, crc_u, crc_r))
        a = self.expect(P.Armed, "ARM")
        if (a.n, a.crc_learned, a.crc_reference) != (n, crc_u, crc_r):
            raise TableEchoError(f"ARM: the rig armed {a.n} samples with CRC 0x{a.crc_learned:08X}/0x{a.crc_reference:08X}, "
                                 f"expected {n} with 0x{crc_u:08X}/0x{crc_r:08X}")
        return a

    def run_trial(self, j: int, N: int) -> np.ndarray:
        """START trial ``j``; collect its ``N`` samples (a :data:`~.protocol.SAMPLE_DTYPE` array)."""
        info = self.info
        out = np.zeros(N, P.SAMPLE_DTYPE)
        got = 0
        crc = 0
        import zlib

        self.send(P.Start(j))
        t0 = time.monotonic()
        what = f"trial {j}"

        def lag_check():
            if info is None or info.time_scale <= 0:
                return
            behind = (time.monotonic() - t0) * info.time_scale - got * info.ts  # rig seconds
            if behind > self.s.max_lag_s + P.SAMPLES_PER_FRAME * info.ts:
                need = P.stream_bytes_per_second(info.ts) * info.time_scale
                raise SlowLinkError(f"{what}: slow link: the sample stream is {behind:.3g} s behind the rig's clock "
                                    f"({got} of {int((time.monotonic() - t0) * info.time_scale / info.ts)} samples "
                                    f"received); the stream needs {need / 1e3:.1f} kB/s")

        while got < N:
            m = self.recv(f"{what} (sample {got} of {N})", tick=lag_check)
            if isinstance(m, (P.Error, P.Nak)):
                raise FirmwareFaultError(f"{what}: the rig refused START ({_code(getattr(m, 'code', getattr(m, 'reason', 0)))})")
            if isinstance(m, P.TrialEnd):
                raise DroppedFrameError(f"{what}: TRIAL_END after {got} of {N} samples ({m.n} streamed by the rig)")
            if not isinstance(m, P.Samples):
                raise RigLinkError(f"{what}: expected SAMPLES, the rig sent {type(m).__name__}")
            if m.first != got:
                raise DroppedFrameError(f"{what}: dropped samples: a frame starts at sample {m.first}, expected {got}")
            if got + m.data.size > N:
                raise RigLinkError(f"{what}: {got + m.data.size} samples streamed, the trial has {N}")
            bad = np.flatnonzero(m.data["flags"] & P.Flag.FAULT)
            if bad.size:
                raise FirmwareFaultError(f"{what}: firmware fault flag set at sample {m.first + int(bad[0])}")
            out[got:got + m.data.size] = m.data
            crc = zlib.crc32(m.data.tobytes(), crc)
            got += m.data.size
            lag_check()
        end = self.expect(P.TrialEnd, f"{what} (TRIAL_END)")
        if end.trial != j or end.n != N or end.crc != (crc & 0xFFFFFFFF):
            raise BadFrameError(f"{what}: TRIAL_END (trial {end.trial}, {end.n} samples, CRC 0x{end.crc:08X}) does not "
                                f"match the stream received (trial {j}, {N} samples, CRC 0x{crc & 0xFFFFFFFF:08X})", "crc")
        if end.flags & (P.Flag.FAULT | P.Flag.TX_OVERRUN | P.Flag.ABORTED):
            raise FirmwareFaultError(f"{what}: TRIAL_END flags 0x{end.flags:04X} (fault, overrun or aborted)")
        return out

    def safe_stop(self, N: int, r_last: np.ndarray | None) -> str:
        """ABORT, CLEAR, upload and arm a zero learned signal; return what the rig was left with."""
        self.strict, self.queue = False, []
        to = self.s.stop_timeout_s

        def until(cls, what):
            deadline = time.monotonic() + to
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RigTimeoutError(f"{what}: no answer within {to:g} s")
                m = self.recv(what, left)
                if isinstance(m, cls) and (not isinstance(m, P.Ack) or m.of in (P.MsgType.ABORT, P.MsgType.CLEAR)):
                    return m

        try:
            self.send(P.Abort())
            until(P.Ack, "ABORT")
            self.send(P.Clear())
            until(P.Ack, "CLEAR")
            self.queue, self.strict, self.rx_seq = [], True, None
            r = np.zeros(N) if r_last is None or r_last.size != N else np.asarray(r_last, float)
            crc_r = self.upload(P.Table.REFERENCE, r)
            crc_u = self.upload(P.Table.LEARNED, np.zeros(N))
            a = self.arm(N, crc_u, crc_r)
        except NnilcError as exc:
            return (f"the rig did not confirm a zero learned signal ({_short(exc)}): reset it before any further trial "
                    "(the firmware zeroes its tables at boot)")
        return f"zero learned signal armed on the rig (CRC-32 0x{a.crc_learned:08X}, max |u| {a.u_max_abs:g})"


def _short(exc) -> str:
    return " ".join(str(exc).split())[:160]


def _code(c: int) -> str:
    try:
        return P.ErrorCode(c).name
    except ValueError:
        return f"code {c}"


# --------------------------------------------------------------------------- checks
#: Relative tolerance of the RIG_INFO comparison of ``ts`` and ``stroke_mm`` (and of the command limits,
#: absolute in V): the rig reports the configuration's numbers, not rounded ones.
RIG_INFO_RTOL = 1e-9
#: Relative tolerance of the RIG_INFO comparison of the controller: every entry of each matrix ``M`` of
#: ``(Ac, Br, By, Cc, Dr, Dy)`` within ``CONTROLLER_RTOL * max(|M_rig|, |M_cfg|)`` (its largest entry)
#: ``+ CONTROLLER_RTOL * 1e-3 * max(|entries of both controllers|)``.
CONTROLLER_RTOL = 1e-9


def _fmt_matrix(a) -> str:
    a = np.asarray(a, float)
    if a.ndim == 2:
        return "[" + "; ".join(" ".join(f"{x:.10g}" for x in row) for row in a) + "]"
    return f"{a[0]:.10g}" if a.size == 1 else "[" + " ".join(f"{x:.10g}" for x in a) + "]"


def check_rig_info(info: P.RigInfo, model, N: int) -> None:
    """Refuse a rig whose RIG_INFO differs from the configuration's model (version, architecture,
    ts, limits, stroke, controller matrices and anti-windup integrator, N max); the message names the
    field and both values (:class:`RigMismatchError`; :class:`ProtocolVersionError` for the version).

    Tolerances: :data:`RIG_INFO_RTOL` (ts, stroke; the limits within that many volts),
    :data:`CONTROLLER_RTOL` (the controller, see there); the architecture, the number of controller
    states and the integrator index are compared exactly.
    """
    from .emulator import controller_flat

    if info.version != P.PROTOCOL_VERSION:
        raise ProtocolVersionError(f"RIG_INFO: wrong version: the rig speaks protocol v{info.version}, this runner "
                                   f"v{P.PROTOCOL_VERSION}")
    arch = "serial" if info.architecture == 0 else "parallel" if info.architecture == 1 else f"#{info.architecture}"

    def bad(field, rig, cfg, unit="", what="wrong limits/description"):
        raise RigMismatchError(f"RIG_INFO.{field}: {what}: the rig reports {rig}{unit}, the "
                               f"configuration {cfg}{unit}; refusing to start")

    if arch != model.architecture:
        bad("architecture", repr(arch), repr(model.architecture))
    if not abs(info.ts - model.ts) <= RIG_INFO_RTOL * model.ts:
        bad("ts", f"{info.ts:g}", f"{model.ts:g}", " s",
            f"wrong sampling time (relative tolerance {RIG_INFO_RTOL:g})")
    for f in ("v_min", "v_max"):
        if not abs(getattr(info, f) - getattr(model, f)) <= RIG_INFO_RTOL:
            bad(f, f"{getattr(info, f):g}", f"{getattr(model, f):g}", " V")
    if not abs(info.stroke_mm - model.sensor.stroke_mm) <= RIG_INFO_RTOL * model.sensor.stroke_mm:
        bad("stroke_mm", f"{info.stroke_mm:g}", f"{model.sensor.stroke_mm:g}", " mm")
    n_c, ctl, integ = controller_flat(model.controller)
    if info.n_c != n_c:
        bad("controller.n_c", f"{info.n_c} state(s)", f"{n_c} state(s)", "",
            "wrong controller (the rig's own controller is not the configuration's [rig.controller]; the firmware "
            "must report, and run, the state-space realization the configuration describes)")
    rig_m, cfg_m = info.controller_matrices(), P.controller_matrices(n_c, ctl)
    big = max(float(np.max(np.abs(info.controller), initial=0.0)), float(np.max(np.abs(ctl), initial=0.0)))
    for f in P.CONTROLLER_FIELDS:
        a, b = rig_m[f], cfg_m[f]
        scale = max(float(np.max(np.abs(a), initial=0.0)), float(np.max(np.abs(b), initial=0.0)))
        tol = CONTROLLER_RTOL * scale + CONTROLLER_RTOL * 1e-3 * big
        if not np.all(np.abs(a - b) <= tol):  # NaN-proof
            bad(f"controller.{f}", _fmt_matrix(a), _fmt_matrix(b), "",
                f"wrong controller (relative tolerance {CONTROLLER_RTOL:g}; the rig's own controller is not the "
                "configuration's [rig.controller])")
    if info.integrator != integ:
        def nm(i):
            return ("not reported (a firmware before RIG_INFO.integrator: update it)" if i == P.INTEGRATOR_UNREPORTED
                    else "none" if i == P.INTEGRATOR_NONE else f"state {i}")
        bad("controller.integrator", nm(info.integrator), nm(integ), "",
            "wrong anti-windup integrator (the state the conditional integration holds)")
    if info.n_max < N:
        bad("n_max", info.n_max, f"a trial of {N} samples")


def check_table(model, r, u, v_pred, allow_violation: bool = False, j: int = 0, *, law=None,
                status: str | None = None) -> None:
    """The checks of every table before it is uploaded (:func:`nnilc_opt.rig.trial_check.check_table`,
    as ``nnilc-opt session next``): finite, within the learned signal's physical bound, predicted command
    within the limits (:class:`SafetyError`)."""
    from ..trial_check import check_table as _check

    _check(model, r, u, v_pred, allow_violation, j, law=law, status=status, action="not uploaded")


# --------------------------------------------------------------------------- the campaign
def _schedule(cfg, trials: int | None):
    from ...loop import Schedule

    if cfg.schedule is None:
        raise ConfigError(f"{cfg.path}: missing [task] table: nothing to run")
    if trials is None:
        return cfg
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"--trials: expected an integer >= 1, got {trials!r}")
    segs, left = [], trials
    for ref, n in cfg.schedule.segments:
        if left == 0:
            break
        segs.append((ref, min(n, left)))
        left -= segs[-1][1]
    if left:
        segs[-1] = (segs[-1][0], segs[-1][1] + left)
    raw = dict(cfg.raw, rig_run={"trials": trials})
    return cfg.with_(schedule=Schedule(tuple(segs)), raw=raw)


def _session(cfg, v, N, folder=None, resuming: bool = False):
    """The variant's session; a seeding variant's network is saved in the run folder (``effort_model.nnilc``)
    and, on a resume, read back from it, so a resumed run seeds with the very network it started with."""
    from ...session import ILCSession

    seeder = None
    if v.seeding:
        from ...nn.workflow import build_seeders, obtain_effort_model, parse_nn

        spec = parse_nn(cfg)
        if spec is None:
            raise ConfigError(f"{cfg.path}: variant {v.name!r} seeds but there is no [nn] table")
        model_file = None if folder is None else folder.out / "effort_model.nnilc"
        if resuming and model_file is not None and model_file.exists():
            from ... import nn

            effort = nn.TrainedEffortModel.load(model_file)
        else:
            effort, _ = obtain_effort_model(cfg, spec, base_dir=Path(cfg.path).parent)
            if model_file is not None:
                effort.save(model_file)
        seeder = build_seeders(cfg, effort).get(v.name)
        if model_file is not None and seeder is not None:  # the journal records which network seeded
            from ...run import set_seeder_identities

            set_seeder_identities({v.name: seeder}, model_file)
        if resuming and type(seeder).__name__ == "OnlineNNSeeder":
            raise ConfigError("--resume: online fine-tuning changes the network during the run; "
                              "such a run cannot be resumed (run it again without --resume)")
    return ILCSession(v.law, cfg.model, N, filter=v.filter, seeder=seeder, on_reference_change=v.on_reference_change)


def _set_aside_stop(out: Path) -> None:
    """Keep the ``stop.json`` of an earlier stop as ``stop-K.json`` (K = 1, 2, ...) when a run resumes."""
    stop = out / "stop.json"
    if stop.exists():
        k = 1
        while (out / f"stop-{k}.json").exists():
            k += 1
        stop.replace(out / f"stop-{k}.json")


def run_rig_campaign(cfg, port, out, *, trials: int | None = None, variant: str | None = None,
                     settings: LinkSettings = LinkSettings(), allow_violation: bool = False, quiet: bool = True,
                     resume: bool = False, port_wait_s: float = 0.0) -> dict:
    """Run a campaign of ``cfg``'s variant on the rig at ``port`` (a path, or an open pyserial-like port).

    The run folder is not touched (not even created) until the rig has answered HELLO and its
    RIG_INFO matches the configuration: a mistyped port, a rig that is not up, or a rig of another
    configuration leaves nothing behind, and the same command can be retried as it is. A port path
    that does not exist yet is waited for, at most ``port_wait_s`` s.

    With ``resume``, continue the stopped or killed run in ``out`` (same configuration, same ``trials``):
    the session is restored from the journal of the last completed trial and the campaign goes on from
    the next trial, after the same HELLO and checks as a new run (the tables are uploaded again); the
    earlier ``stop.json`` is kept as ``stop-K.json``. A complete run of the same configuration is
    returned as it is, without touching the rig.

    Returns the metrics (also in ``out/metrics.json``); raises :class:`RigStoppedError` after a safe stop.
    """
    from ...run import RunFolder

    cfg = _schedule(cfg, trials)
    v = cfg.variants[0] if variant is None else next((x for x in cfg.variants if x.name == variant), None)
    if v is None:
        raise ConfigError(f"--variant: {variant!r} is not in the configuration ({[x.name for x in cfg.variants]})")
    refs = cfg.schedule.expand()
    N = cfg.N
    folder = RunFolder(out, cfg)
    if resume:  # read-only, before the lock: a resume of a finished run touches no file
        done = folder.finished()
        if done is not None:  # --resume of a finished run: nothing is left to do
            return done
    # every refusal of the run folder (and of a resumed run's journal) before the rig is contacted, with
    # nothing written: the folder is written only once the rig has answered HELLO and matches
    if folder.out.is_dir():
        folder.lock()  # an existing folder: one writer (the lock file is no run state: it blocks no retry)
    try:
        resuming = folder.open(resume, write=False)
        journal = folder.load_journal(v.name) if resuming else None
        own = isinstance(port, str)
        port_name = port if own else type(port).__name__
        ser = open_serial(port, settings.timeout_s, port_wait_s) if own else port
        try:
            link = HostLink(ser, settings)
            info = _handshake(link, cfg.model, N, folder.out)
            folder.lock()  # a new folder: created now, with its lock
            return _run_locked(cfg, v, refs, N, folder, link, info, port, port_name, allow_violation, quiet, resume,
                               journal)
        finally:
            if own:
                try:
                    ser.close()
                except Exception:  # noqa: BLE001
                    pass
    finally:
        folder.unlock()


def _handshake(link: HostLink, model, N: int, out: Path) -> P.RigInfo:
    """HELLO and the RIG_INFO check, before anything is written: on a failure the rig is stopped safely
    (a rig that answered but differs gets ABORT and a zero table armed) and nothing is left in ``out``."""
    import sys

    try:
        info = link.hello(notice=lambda t: print(f"warning: [rig] {t}", file=sys.stderr))
        check_rig_info(info, model, N)
        return info
    except (NnilcError, KeyboardInterrupt) as exc:
        why = "interrupted" if isinstance(exc, KeyboardInterrupt) else " ".join(str(exc).split())
        if isinstance(exc, ProtocolVersionError) or link.info is None:
            left = "nothing was sent after HELLO (the rig keeps its boot state: tables zero)"
        else:
            left = link.safe_stop(N, None)
        raise RigStoppedError(f"stopped safely at trial 0: {why}; {left}; nothing was written to {out} "
                              "(no run was started: the same command can be retried)") from None


def _run_locked(cfg, v, refs, N, folder, link, info, port, port_name, allow_violation, quiet, resume,
                journal) -> dict:
    import sys

    from ...atomic import atomic_write_text
    from ...run import LOG_REWRITE_BYTES
    from ...signals import Campaign, Trial
    from ...io import write_campaign
    from ..next_trial import campaign_to_log
    from ..trial_check import check_trial

    j, r_last, crc_r = 0, None, None
    sess = None
    try:
        resuming = folder.open(resume)
        log_path = folder.out / f"{v.name}.h5"
        sess = _session(cfg, v, N, folder, resuming)
        start = 0
        if resuming:
            if journal is not None:
                state, records = journal
                sess.restore(state, where="journal")
                sess.records = list(records)
                start = sess.j
            _set_aside_stop(folder.out)
        j = start
    except BaseException:
        link.safe_stop(N, None)  # the rig answered HELLO: leave it with a zero learned signal armed
        raise
    try:
        for j in range(start, len(refs)):
            u = sess.begin(refs[j].samples(cfg.model.ts), refs[j].label)
            r = sess.r
            check_table(cfg.model, r, u, sess.v_pred, allow_violation, j, law=v.law,
                        status=sess.records[-1].status if sess.records else None)
            if r_last is None or not np.array_equal(r, r_last):
                crc_r = link.upload(P.Table.REFERENCE, r)
                r_last = r.copy()
            crc_u = link.upload(P.Table.LEARNED, u)
            link.arm(N, crc_u, crc_r)
            s = link.run_trial(j, N)
            for nm, issued in (("r", r), ("u", u)):
                if not np.array_equal(s[nm], issued):
                    k = int(np.argmax(s[nm] != issued))
                    raise SafetyError(f"trial {j}: the rig streamed another {nm} than the table armed (sample {k}: "
                                      f"{s[nm][k]!r} vs {issued[k]!r})")
            # the one trial check of every path (as `session next` on a logged trial), before the
            # session learns from the trial or it is journaled: a refused trial stops the run here
            check_trial(cfg.model, r=s["r"], y=s["y"], u=s["u"], v_applied=s["v_applied"], v_requested=s["v"],
                        flags=s["flags"], source=f"the rig's stream on {port_name!r}", j=j)
            trial = Trial(r=s["r"].copy(), y=s["y"].copy(), y_true=s["y"].copy(), u=s["u"].copy(), v=s["v"].copy(),
                          v_applied=s["v_applied"].copy(), saturated=(s["flags"] & P.Flag.SATURATED) != 0,
                          meta={"source": "serial rig", "rig": info.name, "flags": int(np.bitwise_or.reduce(s["flags"]))})
            rec = sess.end(trial)
            # the trial as the log will hold it, validated before the journal entry: a trial the
            # log format refuses is never journaled (log and journal stay equal)
            campaign_to_log(Campaign(law=v.name, records=(rec,)), cfg.model, name=v.name)
            folder.journal(v.name, j, rec, sess)
            if (j + 1) * N * 6 * 8 <= LOG_REWRITE_BYTES or (j + 1) & j == 0:
                write_campaign(log_path, campaign_to_log(Campaign(law=v.name, records=tuple(sess.records)),
                                                         cfg.model, name=v.name))
            if not quiet:
                print(f"[rig] trial {j + 1}/{len(refs)}: MSE {rec.mse_mm2:.4g} mm² (measured), "
                      f"max|v| {trial.max_abs_command_V:.3f} V, {rec.status}", file=sys.stderr)
    except (NnilcError, KeyboardInterrupt) as exc:
        why = "interrupted" if isinstance(exc, KeyboardInterrupt) else " ".join(str(exc).split())
        left = link.safe_stop(N, r_last)
        done = len(sess.records)
        note = (f"the log of the {done} completed trial(s) is intact: {log_path}" if done else
                f"no trial completed; {folder.out} holds an incomplete run")
        atomic_write_text(folder.out / "stop.json", dumps({"stopped_at_trial": j, "reason": why,
                                                           "rig_left_with": left, "completed_trials": done,
                                                           "log": str(log_path) if done else None}, indent=2))
        raise RigStoppedError(f"stopped safely at trial {j}: {why}; {left}; {note}") from None
    camp = Campaign(law=v.name, records=tuple(sess.records), meta={"rig": info.name, "port": str(port)})
    write_campaign(log_path, campaign_to_log(camp, cfg.model, name=v.name))
    doc = dict(camp.metrics())
    doc.update({"config": cfg.path, "rig": info.name, "mse_note": "measured output (a rig has no true position)",
                "link_bytes_in": link.bytes_in})
    doc = finite_json(doc)  # what the file holds is what is returned (no Infinity/NaN: null plus a status)
    atomic_write_text(folder.out / "metrics.json", dumps(doc, indent=2))
    folder.complete(["run.json", "metrics.json", log_path.name]
                    + (["effort_model.nnilc"] if (folder.out / "effort_model.nnilc").exists() else []))
    return doc
