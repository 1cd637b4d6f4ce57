"""The serial rig: the binary protocol of ``docs/rig-protocol.md`` (v2), an emulator of a rig that
speaks it, and the campaign runner that drives a rig through it.

* :mod:`nnilc_opt.rig.serial.framing` — COBS framing, CRC-32 and a frame parser that survives
  garbage and truncation;
* :mod:`nnilc_opt.rig.serial.protocol` — the message structs on those frames (re-exports the framing).
* :mod:`nnilc_opt.rig.serial.emulator` — a rig on a pseudo-terminal: the firmware's state
  machine in Python around the compiled nonlinear simulator, with fault injection
  (``nnilc-opt rig emulate``).
* :mod:`nnilc_opt.rig.serial.runner` — the campaign runner (``nnilc-opt rig run``): the
  persistent ILC session between trials, the run folder, journal and campaign log trial by
  trial, every table checked before it is uploaded and its echo before it is armed, and a safe
  stop (zero learned signal armed) on every link or rig fault.
* :mod:`nnilc_opt.rig.serial.errors` — the exception types of the link.

The reference firmware (C99) implementing the rig side of the same protocol is in ``firmware/``.
"""

from nnilc_opt.rig.serial.errors import (
    BadFrameError,
    DroppedFrameError,
    DuplicateFrameError,
    FirmwareFaultError,
    OutOfOrderChunkError,
    PeerGoneError,
    ProtocolVersionError,
    RigLinkError,
    RigMismatchError,
    RigStoppedError,
    RigTimeoutError,
    SlowLinkError,
    TableEchoError,
)
from nnilc_opt.rig.serial.protocol import (
    MAX_PAYLOAD,
    PROTOCOL_VERSION,
    Frame,
    FrameParser,
    MsgType,
    cobs_decode,
    cobs_encode,
    crc32,
    decode_frame,
    decode_message,
    encode_frame,
    encode_message,
    table_crc,
)

__all__ = [
    "PROTOCOL_VERSION", "MAX_PAYLOAD", "MsgType", "Frame", "FrameParser", "cobs_encode", "cobs_decode", "crc32",
    "encode_frame", "decode_frame", "encode_message", "decode_message", "table_crc",
    "RigLinkError", "BadFrameError", "RigTimeoutError", "DroppedFrameError", "DuplicateFrameError",
    "OutOfOrderChunkError", "ProtocolVersionError", "RigMismatchError", "TableEchoError", "FirmwareFaultError",
    "PeerGoneError", "SlowLinkError", "RigStoppedError",
]
