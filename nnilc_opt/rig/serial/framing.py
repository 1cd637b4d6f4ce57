r"""The rig protocol's framing (``docs/rig-protocol.md``): COBS, CRC-32, frames and the stream parser.

A frame on the wire is

.. code-block:: text

    COBS( type:u8 | seq:u16 | len:u16 | payload[len] | crc32:u32 ) | 0x00

all integers little-endian, ``crc32`` the zlib/IEEE CRC-32 (polynomial 0xEDB88320 reflected,
initial value and final XOR 0xFFFFFFFF) of ``type .. payload``, and COBS (consistent overhead
byte stuffing, Cheshire & Baker, IEEE/ACM Trans. Netw. 7(2), 1999) removing every 0x00 from the
frame so that 0x00 delimits frames. A COBS frame of ``n`` bytes is at most
:math:`n + 1 + \lfloor n / 254 \rfloor` bytes long, plus the delimiter.

:class:`FrameParser` cuts a byte stream at the delimiters and decodes each piece; a piece
that fails (COBS, length, CRC, oversize) is reported as a :class:`BadFrame` with its reason
and the parser goes on with the next delimiter, so garbage or a truncated frame never
desynchronises it for more than one frame. The C twin is ``firmware/protocol/``.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from .errors import BadFrameError

__all__ = ["MAX_PAYLOAD", "FRAME_OVERHEAD", "MAX_ENCODED", "crc32", "cobs_encode", "cobs_decode", "Frame", "BadFrame",
           "encode_frame", "decode_frame", "FrameParser"]

#: Largest payload of a frame (bytes).
MAX_PAYLOAD = 1024
#: Header (type, seq, len) and trailer (CRC-32) bytes of a frame.
FRAME_OVERHEAD = 1 + 2 + 2 + 4
#: Largest COBS-encoded frame, delimiter excluded.
MAX_ENCODED = MAX_PAYLOAD + FRAME_OVERHEAD + 1 + (MAX_PAYLOAD + FRAME_OVERHEAD) // 254


# --------------------------------------------------------------------------- CRC, COBS
def crc32(data: bytes) -> int:
    """CRC-32 (zlib/IEEE 802.3) of ``data``, as an unsigned 32-bit integer."""
    return zlib.crc32(data) & 0xFFFFFFFF


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data``: the result holds no 0x00 byte (the delimiter is not appended)."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; raises :class:`BadFrameError` (``reason`` ``"cobs"`` or
    ``"truncated"``) on a 0x00 inside or a block running past the end."""
    out = bytearray()
    i, n = 0, len(enc)
    while i < n:
        code = enc[i]
        if code == 0:
            raise BadFrameError(f"COBS: a 0x00 byte inside the frame at offset {i}", "cobs")
        end = i + code
        if end > n:
            raise BadFrameError(f"truncated frame: a COBS block of {code - 1} bytes at offset {i} runs past the "
                                f"end of the {n}-byte frame", "truncated")
        block = enc[i + 1:end]
        if 0 in block:
            raise BadFrameError(f"COBS: a 0x00 byte inside the frame at offset {i + 1 + block.index(0)}", "cobs")
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


# --------------------------------------------------------------------------- frames
@dataclass(frozen=True)
class Frame:
    """A decoded frame."""

    type: int
    seq: int
    payload: bytes


@dataclass(frozen=True)
class BadFrame:
    """A piece of the byte stream between two delimiters that is not a valid frame."""

    reason: str
    message: str
    size: int


def encode_frame(type_: int, seq: int, payload: bytes = b"") -> bytes:
    """The bytes on the wire of one frame (COBS, delimiter included)."""
    if not 0 <= type_ <= 255:
        raise ValueError(f"type: expected 0..255, got {type_}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload: expected at most {MAX_PAYLOAD} bytes, got {len(payload)}")
    body = struct.pack("<BHH", type_, seq & 0xFFFF, len(payload)) + bytes(payload)
    return cobs_encode(body + struct.pack("<I", crc32(body))) + b"\x00"


def decode_frame(enc: bytes) -> Frame:
    """Decode one frame (COBS bytes without the delimiter); every defect raises :class:`BadFrameError`."""
    if len(enc) > MAX_ENCODED:
        raise BadFrameError(f"oversize frame: {len(enc)} bytes without a delimiter (at most {MAX_ENCODED})", "oversize")
    raw = cobs_decode(enc)
    if len(raw) < FRAME_OVERHEAD:
        raise BadFrameError(f"truncated frame: {len(raw)} bytes, a frame has at least {FRAME_OVERHEAD}", "truncated")
    type_, seq, n = struct.unpack_from("<BHH", raw)
    if n > MAX_PAYLOAD:
        raise BadFrameError(f"invalid frame: the header says {n} payload bytes (at most {MAX_PAYLOAD})", "payload")
    if len(raw) < FRAME_OVERHEAD + n:
        raise BadFrameError(f"truncated frame: the header says {n} payload bytes, the frame holds "
                            f"{len(raw) - FRAME_OVERHEAD}", "truncated")
    if len(raw) > FRAME_OVERHEAD + n:
        raise BadFrameError(f"invalid frame: {len(raw) - FRAME_OVERHEAD - n} bytes after the payload of {n}", "payload")
    (crc,) = struct.unpack_from("<I", raw, 5 + n)
    got = crc32(raw[:5 + n])
    if crc != got:
        raise BadFrameError(f"CRC error: frame type 0x{type_:02X} seq {seq} carries CRC 0x{crc:08X}, its bytes give "
                            f"0x{got:08X}", "crc")
    return Frame(type_, seq, bytes(raw[5:5 + n]))


class FrameParser:
    """Cut a byte stream into frames at the 0x00 delimiters; :meth:`feed` returns the frames and
    :class:`BadFrame` records completed by the bytes given (empty pieces are skipped)."""

    def __init__(self):
        self._buf = bytearray()
        self._dropping = False
        self.bad = 0

    def feed(self, data: bytes) -> list:
        out = []
        for piece_end in _split(data):
            chunk, ended = piece_end
            if not self._dropping:
                self._buf += chunk
                if len(self._buf) > MAX_ENCODED:  # no delimiter in sight: garbage; resync at the next 0x00
                    out.append(BadFrame("oversize", f"oversize frame: more than {MAX_ENCODED} bytes without a "
                                        "delimiter", len(self._buf)))
                    self.bad += 1
                    self._buf.clear()
                    self._dropping = True
            if ended:
                if self._dropping:
                    self._dropping = False
                elif self._buf:
                    try:
                        out.append(decode_frame(bytes(self._buf)))
                    except BadFrameError as exc:
                        out.append(BadFrame(exc.reason, str(exc), len(self._buf)))
                        self.bad += 1
                self._buf.clear()
        return out


def _split(data: bytes):
    start = 0
    while True:
        k = data.find(0, start)
        if k < 0:
            if start < len(data):
                yield data[start:], False
            return
        yield data[start:k], True
        start = k + 1
