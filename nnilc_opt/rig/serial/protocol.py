r"""The rig protocol v2 (``docs/rig-protocol.md``): the message structs on top of the framing of
:mod:`nnilc_opt.rig.serial.framing` (COBS, CRC-32, :class:`FrameParser`, re-exported here).

Every message is a frame ``type | seq | len | payload | crc32``; this module holds the message types,
their payload layouts (little-endian ``struct`` formats), :func:`encode_message` /
:func:`decode_message` and the table CRC. The same codec is implemented in C in
``firmware/protocol/`` and the two are tested against each other on recorded frames.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from .errors import BadFrameError
from .framing import (FRAME_OVERHEAD, MAX_ENCODED, MAX_PAYLOAD, BadFrame, Frame, FrameParser, cobs_decode, cobs_encode,
                      crc32, decode_frame, encode_frame)

__all__ = ["PROTOCOL_VERSION", "MAX_PAYLOAD", "MAX_ENCODED", "FRAME_OVERHEAD", "SAMPLES_PER_FRAME", "SAMPLE_DTYPE", "MsgType", "Flag", "Table",
           "ErrorCode", "crc32", "cobs_encode", "cobs_decode", "Frame", "BadFrame", "encode_frame", "decode_frame",
           "FrameParser", "table_crc", "INTEGRATOR_NONE", "INTEGRATOR_UNREPORTED", "CONTROLLER_FIELDS",
           "controller_matrices", "encode_message", "decode_message", "Hello", "RigInfo", "TableBegin",
           "TableChunk", "TableEnd", "TableCrc", "Arm", "Armed", "Start", "Samples", "TrialEnd", "Abort", "Clear",
           "Ack", "Nak", "Error", "Fault", "stream_bytes_per_second"]

#: v2 (issue 28): RIG_INFO ends with the controller's anti-windup integrator index (one byte).
PROTOCOL_VERSION = 2
#: Samples per SAMPLES frame (10 ms of the 1 kHz stream).
SAMPLES_PER_FRAME = 10
#: One streamed sample: reference (mm), measured position (mm), requested and applied command (V),
#: learned signal (mm serial, V parallel), status flags.
SAMPLE_DTYPE = np.dtype([("r", "<f8"), ("y", "<f8"), ("v", "<f8"), ("v_applied", "<f8"), ("u", "<f8"),
                         ("flags", "<u2")])
#: Learned-signal samples per TABLE_CHUNK frame (512 payload bytes).
CHUNK_SAMPLES = 64


class MsgType(IntEnum):
    """Message types: host (PC) to rig below 0x80, rig to host from 0x80."""

    HELLO = 0x01
    TABLE_BEGIN = 0x02
    TABLE_CHUNK = 0x03
    TABLE_END = 0x04
    ARM = 0x05
    START = 0x06
    ABORT = 0x07
    CLEAR = 0x08
    RIG_INFO = 0x81
    ACK = 0x82
    NAK = 0x83
    TABLE_CRC = 0x84
    ARMED = 0x85
    SAMPLES = 0x86
    TRIAL_END = 0x87
    ERROR = 0x8E
    FAULT = 0x8F


class Table(IntEnum):
    """Table identifiers."""

    LEARNED = 0
    REFERENCE = 1


class Flag(IntEnum):
    """Bits of a sample's (and TRIAL_END's) status flags."""

    SATURATED = 0x0001      # the requested command was clipped to the limits on this sample
    FAULT = 0x0002          # the firmware is in FAULT (the learned signal is zeroed from here)
    TX_OVERRUN = 0x0004     # the transmit queue overflowed: samples were lost
    SENSOR_RANGE = 0x0008   # the position reading is at the end of the sensor's range
    ABORTED = 0x0010        # the trial was aborted (TRIAL_END only)


class ErrorCode(IntEnum):
    """Codes of ERROR and FAULT frames and NAK reasons."""

    BAD_FRAME = 1        # a host frame failed its CRC or COBS decoding
    BAD_STATE = 2        # the request is not valid in the current state
    BAD_LENGTH = 3       # a table length or chunk size is invalid (e.g. N > N max)
    OUT_OF_ORDER = 4     # a chunk index is not the next expected one
    INCOMPLETE = 5       # TABLE_END before every chunk arrived
    CRC_MISMATCH = 6     # ARM with another CRC than the stored table's
    OUT_OF_LIMITS = 7    # a table value is non-finite or outside the limits: refused to arm
    VERSION = 8          # unsupported protocol version
    OVERRUN = 9          # transmit queue overflow
    SENSOR = 10          # sensor or amplifier fault
    WATCHDOG = 11        # the 1 kHz interrupt missed its deadline


def table_crc(values) -> int:
    """CRC-32 of a table as stored: its values as little-endian IEEE-754 doubles."""
    return crc32(np.ascontiguousarray(values, dtype="<f8").tobytes())


# --------------------------------------------------------------------------- messages
def _s(fmt: str):
    return struct.Struct("<" + fmt)


@dataclass(frozen=True)
class Hello:
    """HELLO (host): the protocol version the host speaks."""

    version: int = PROTOCOL_VERSION
    TYPE = MsgType.HELLO
    _S = _s("B")

    def pack(self) -> bytes:
        return self._S.pack(self.version)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


#: ``RigInfo.integrator`` of a controller without an integrator state (no anti-windup).
INTEGRATOR_NONE = 0xFF
#: ``RigInfo.integrator`` of a RIG_INFO that ends after the name (a firmware before the field): refused.
INTEGRATOR_UNREPORTED = -1
#: The controller's matrices in RIG_INFO, in wire order.
CONTROLLER_FIELDS = ("Ac", "Br", "By", "Cc", "Dr", "Dy")


@dataclass(frozen=True)
class RigInfo:
    """RIG_INFO (rig): what the rig is.

    ``architecture`` 0 serial, 1 parallel; ``u_abs_max`` the bound the firmware checks every
    learned-signal value against (serial: the stroke, mm; parallel: the command span, V);
    ``time_scale`` the rig's clock against real time (1 for hardware, the emulator's ``--speed``;
    0: not paced); ``controller`` the controller's state-space ``(Ac, Br, By, Cc, Dr, Dy)``
    flattened (``Ac`` row-major, ``n_c`` states, 1 <= ``n_c`` <= 8); ``integrator`` the index of the
    state the anti-windup holds (:data:`INTEGRATOR_NONE`: none), one byte after the name
    (:data:`INTEGRATOR_UNREPORTED` when a rig's RIG_INFO ends after the name).
    """

    version: int
    architecture: int
    ts: float
    v_min: float
    v_max: float
    stroke_mm: float
    u_abs_max: float
    n_max: int
    time_scale: float
    n_c: int
    controller: tuple
    name: str = ""
    integrator: int = INTEGRATOR_NONE
    TYPE = MsgType.RIG_INFO
    _S = _s("BBdddddIdB")
    #: Most controller states a RIG_INFO carries (its payload stays within MAX_PAYLOAD).
    N_C_MAX = 8

    def pack(self) -> bytes:
        nm = self.name.encode("utf-8")[:64]
        k = self.n_c * self.n_c + 3 * self.n_c + 2
        if not 1 <= self.n_c <= self.N_C_MAX:
            raise ValueError(f"n_c: expected 1..{self.N_C_MAX} controller states, got {self.n_c}")
        if len(self.controller) != k:
            raise ValueError(f"controller: expected {k} values for n_c = {self.n_c}, got {len(self.controller)}")
        tail = b"" if self.integrator == INTEGRATOR_UNREPORTED else struct.pack("<B", self.integrator)
        return (self._S.pack(self.version, self.architecture, self.ts, self.v_min, self.v_max, self.stroke_mm,
                             self.u_abs_max, self.n_max, self.time_scale, self.n_c)
                + struct.pack(f"<{k}d", *self.controller) + struct.pack("<B", len(nm)) + nm + tail)

    @classmethod
    def unpack(cls, p: bytes):
        h = cls._S.unpack_from(p)
        n_c = h[-1]
        k = n_c * n_c + 3 * n_c + 2
        off = cls._S.size
        ctl = struct.unpack_from(f"<{k}d", p, off)
        off += 8 * k
        (ln,) = struct.unpack_from("<B", p, off)
        name = p[off + 1:off + 1 + ln]
        end = off + 1 + ln
        if len(name) != ln or len(p) not in (end, end + 1):
            raise struct.error("RIG_INFO: name length")
        integ = p[end] if len(p) == end + 1 else INTEGRATOR_UNREPORTED
        return cls(*h, controller=tuple(ctl), name=name.decode("utf-8", "replace"), integrator=integ)

    def controller_matrices(self) -> dict:
        """The reported controller as arrays: ``{"Ac": (n_c, n_c), "Br", "By", "Cc": (n_c,), "Dr", "Dy": (1,)}``."""
        return controller_matrices(self.n_c, self.controller)


def controller_matrices(n_c: int, flat) -> dict:
    """Split a flattened controller (RIG_INFO order ``Ac`` row-major, ``Br``, ``By``, ``Cc``, ``Dr``, ``Dy``)."""
    a = np.asarray(flat, float)
    n2 = n_c * n_c
    return {"Ac": a[:n2].reshape(n_c, n_c), "Br": a[n2:n2 + n_c], "By": a[n2 + n_c:n2 + 2 * n_c],
            "Cc": a[n2 + 2 * n_c:n2 + 3 * n_c], "Dr": a[n2 + 3 * n_c:n2 + 3 * n_c + 1],
            "Dy": a[n2 + 3 * n_c + 1:n2 + 3 * n_c + 2]}


@dataclass(frozen=True)
class TableBegin:
    """TABLE_BEGIN (host): a table of ``n`` doubles follows in ``n_chunks`` chunks of ``chunk_samples``."""

    table: int
    n: int
    chunk_samples: int
    n_chunks: int
    TYPE = MsgType.TABLE_BEGIN
    _S = _s("BIHH")

    def pack(self) -> bytes:
        return self._S.pack(self.table, self.n, self.chunk_samples, self.n_chunks)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True, eq=False)
class TableChunk:
    """TABLE_CHUNK (host): chunk ``index`` of table ``table`` (doubles)."""

    table: int
    index: int
    values: np.ndarray
    TYPE = MsgType.TABLE_CHUNK
    _S = _s("BHH")

    def pack(self) -> bytes:
        v = np.ascontiguousarray(self.values, dtype="<f8")
        return self._S.pack(self.table, self.index, v.size) + v.tobytes()

    @classmethod
    def unpack(cls, p: bytes):
        t, i, n = cls._S.unpack_from(p)
        if len(p) != cls._S.size + 8 * n:
            raise struct.error("TABLE_CHUNK: count")
        return cls(t, i, np.frombuffer(p, "<f8", n, cls._S.size).astype(float))


@dataclass(frozen=True)
class TableEnd:
    """TABLE_END (host): the table is complete; the rig answers TABLE_CRC."""

    table: int
    TYPE = MsgType.TABLE_END
    _S = _s("B")

    def pack(self) -> bytes:
        return self._S.pack(self.table)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True)
class TableCrc:
    """TABLE_CRC (rig): the length and CRC-32 of the table as stored."""

    table: int
    n: int
    crc: int
    TYPE = MsgType.TABLE_CRC
    _S = _s("BII")

    def pack(self) -> bytes:
        return self._S.pack(self.table, self.n, self.crc)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True)
class Arm:
    """ARM (host): arm the stored tables if their CRCs are these (and every value is within the limits)."""

    n: int
    crc_learned: int
    crc_reference: int
    TYPE = MsgType.ARM
    _S = _s("III")

    def pack(self) -> bytes:
        return self._S.pack(self.n, self.crc_learned, self.crc_reference)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True)
class Armed:
    """ARMED (rig): the tables armed, their CRCs and the largest learned-signal magnitude armed."""

    n: int
    crc_learned: int
    crc_reference: int
    u_max_abs: float
    TYPE = MsgType.ARMED
    _S = _s("IIId")

    def pack(self) -> bytes:
        return self._S.pack(self.n, self.crc_learned, self.crc_reference, self.u_max_abs)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True)
class Start:
    """START (host): run the armed trial; ``trial`` is the host's trial index (echoed in TRIAL_END)."""

    trial: int
    TYPE = MsgType.START
    _S = _s("I")

    def pack(self) -> bytes:
        return self._S.pack(self.trial)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True, eq=False)
class Samples:
    """SAMPLES (rig): ``data`` (a :data:`SAMPLE_DTYPE` array) of samples ``first, first + 1, ...``."""

    first: int
    data: np.ndarray = field(repr=False)
    TYPE = MsgType.SAMPLES
    _S = _s("IB")

    def pack(self) -> bytes:
        d = np.ascontiguousarray(self.data, dtype=SAMPLE_DTYPE)
        return self._S.pack(self.first, d.size) + d.tobytes()

    @classmethod
    def unpack(cls, p: bytes):
        first, n = cls._S.unpack_from(p)
        if len(p) != cls._S.size + n * SAMPLE_DTYPE.itemsize:
            raise struct.error("SAMPLES: count")
        return cls(first, np.frombuffer(p, SAMPLE_DTYPE, n, cls._S.size).copy())


@dataclass(frozen=True)
class TrialEnd:
    """TRIAL_END (rig): ``n`` samples were streamed; ``flags`` the OR of theirs (plus ABORTED);
    ``crc`` the CRC-32 of every sample record streamed, in order."""

    trial: int
    n: int
    flags: int
    crc: int
    TYPE = MsgType.TRIAL_END
    _S = _s("IIHI")

    def pack(self) -> bytes:
        return self._S.pack(self.trial, self.n, self.flags, self.crc)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True)
class _Empty:
    def pack(self) -> bytes:
        return b""

    @classmethod
    def unpack(cls, p: bytes):
        if p:
            raise struct.error("payload must be empty")
        return cls()


@dataclass(frozen=True)
class Abort(_Empty):
    """ABORT (host): stop the trial, zero the learned signal, go to IDLE; answered by ACK."""

    TYPE = MsgType.ABORT


@dataclass(frozen=True)
class Clear(_Empty):
    """CLEAR (host): leave FAULT for IDLE (the learned signal stays zero); answered by ACK."""

    TYPE = MsgType.CLEAR


@dataclass(frozen=True)
class Ack:
    """ACK (rig): the host frame of type ``of`` (and chunk ``index``) was accepted."""

    of: int
    index: int = 0
    TYPE = MsgType.ACK
    _S = _s("BH")

    def pack(self) -> bytes:
        return self._S.pack(self.of, self.index)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True)
class Nak:
    """NAK (rig): the host frame of type ``of`` (chunk ``index``) was refused (``reason``: :class:`ErrorCode`)."""

    of: int
    index: int
    reason: int
    TYPE = MsgType.NAK
    _S = _s("BHB")

    def pack(self) -> bytes:
        return self._S.pack(self.of, self.index, self.reason)

    @classmethod
    def unpack(cls, p: bytes):
        return cls(*cls._S.unpack(p))


@dataclass(frozen=True)
class Error:
    """ERROR (rig): a request was refused (state unchanged); ``code`` an :class:`ErrorCode`, ``text`` why."""

    code: int
    text: str = ""
    TYPE = MsgType.ERROR
    _S = _s("H")

    def pack(self) -> bytes:
        return self._S.pack(self.code) + self.text.encode("utf-8")[:200]

    @classmethod
    def unpack(cls, p: bytes):
        (c,) = cls._S.unpack_from(p)
        return cls(c, p[2:].decode("utf-8", "replace"))


@dataclass(frozen=True)
class Fault(Error):
    """FAULT (rig): the rig entered FAULT (learned signal zeroed, disarmed); cleared by CLEAR."""

    TYPE = MsgType.FAULT


MESSAGES = {c.TYPE: c for c in (Hello, RigInfo, TableBegin, TableChunk, TableEnd, TableCrc, Arm, Armed, Start,
                                Samples, TrialEnd, Abort, Clear, Ack, Nak, Error, Fault)}


def encode_message(msg, seq: int) -> bytes:
    """The wire bytes of message ``msg`` with sequence number ``seq``."""
    return encode_frame(int(msg.TYPE), seq, msg.pack())


def decode_message(frame: Frame):
    """The message struct of a decoded frame; an unknown type or malformed payload raises
    :class:`BadFrameError` (``reason`` ``"payload"``)."""
    cls = MESSAGES.get(frame.type)
    if cls is None:
        raise BadFrameError(f"invalid frame: unknown message type 0x{frame.type:02X} (seq {frame.seq})", "payload")
    try:
        return cls.unpack(frame.payload)
    except (struct.error, ValueError) as exc:
        raise BadFrameError(f"invalid frame: malformed {cls.__name__} payload of {len(frame.payload)} bytes "
                            f"(seq {frame.seq}: {exc})", "payload") from None


def stream_bytes_per_second(ts: float = 1e-3, per_frame: int = SAMPLES_PER_FRAME) -> float:
    r"""Bytes per second on the wire of the sample stream: one SAMPLES frame of ``per_frame`` samples
    every ``per_frame * ts`` s, its worst-case COBS overhead and delimiter included.

    .. math:: B = \frac{n + 1 + \lfloor n/254 \rfloor + 1}{k\,t_s}, \quad
              n = 9 + 5 + 42 k \ \text{(frame bytes of } k \text{ samples)}
    """
    n = FRAME_OVERHEAD + Samples._S.size + per_frame * SAMPLE_DTYPE.itemsize
    return (n + 1 + n // 254 + 1) / (per_frame * ts)
