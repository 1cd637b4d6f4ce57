"""Exception types of the serial rig link (all :class:`~nnilc_opt.errors.NnilcError`, so the CLI
reports them as one line and exits with status 2).

Each names what was expected and what arrived (sequence number, chunk index, CRC, field).
"""

from __future__ import annotations

from ...errors import ConfigError, NnilcError, SafetyError

__all__ = ["RigLinkError", "BadFrameError", "RigTimeoutError", "DroppedFrameError", "DuplicateFrameError",
           "OutOfOrderChunkError", "ProtocolVersionError", "RigMismatchError", "TableEchoError",
           "FirmwareFaultError", "PeerGoneError", "SlowLinkError", "RigStoppedError"]


class RigLinkError(NnilcError, RuntimeError):
    """The serial link to the rig failed; the campaign cannot go on."""


class BadFrameError(RigLinkError):
    """A frame failed to decode (COBS, length, CRC-32): corruption, truncation or garbage on the line.

    ``reason`` is one of ``"crc"``, ``"truncated"``, ``"cobs"``, ``"oversize"``, ``"payload"``.
    """

    def __init__(self, message: str, reason: str = "crc"):
        super().__init__(message)
        self.reason = reason


class RigTimeoutError(RigLinkError):
    """No frame arrived within the timeout."""


class DroppedFrameError(RigLinkError):
    """A sequence number or sample index was skipped: a frame was lost."""


class DuplicateFrameError(RigLinkError):
    """A sequence number arrived twice."""


class OutOfOrderChunkError(RigLinkError):
    """A table chunk was acknowledged with another index than the chunk sent."""


class ProtocolVersionError(RigLinkError):
    """The rig speaks another protocol version."""


class RigMismatchError(ConfigError):
    """The rig's description (limits, sampling time, architecture, controller, stroke) differs from the configuration."""


class TableEchoError(SafetyError):
    """The CRC-32 of the table as stored by the rig differs from the table sent: it is not armed."""


class FirmwareFaultError(RigLinkError):
    """The rig reported a fault (FAULT frame, a fault flag in a sample, or an ERROR reply)."""


class PeerGoneError(RigLinkError):
    """The rig closed the link (the port hung up, the process or MCU died)."""


class SlowLinkError(RigLinkError):
    """The sample stream falls behind the rig's clock: the link carries less than the stream needs."""


class RigStoppedError(NnilcError, RuntimeError):
    """The campaign was stopped safely; the message says why and what the rig was left with."""
