"""Validation of settings values: one message format for every frozen settings dataclass of the library.

Every check names the field and the expected value and raises the caller's error type (default
:class:`~nnilc_opt.errors.ParameterError`), e.g. ``Actuator.M: expected a finite number > 0, got -1.0``.
The configuration file's typed getters (:mod:`nnilc_opt.config.values`) are stricter about TOML types
(an integral float is not an integer there) and describe the value got in TOML terms; this module is for
values handed over in Python, where numpy scalars are numbers too.

>>> real("Actuator.M", 2)
2.0
>>> real("Actuator.M", -1.0, lo=0.0, lo_open=True)
Traceback (most recent call last):
...
nnilc_opt.errors.ParameterError: Actuator.M: expected a finite number > 0, got -1.0
"""

from __future__ import annotations

import math
import numbers
import os
import stat
from typing import Any

from .errors import ParameterError

__all__ = ["real", "integer", "sampling_time", "range_text", "read_bytes", "read_text", "decode_text", "check_file", "READ_MAX_BYTES",
           "CONFIG_MAX_BYTES", "MAP_MAX_BYTES", "SIDECAR_MAX_BYTES", "LOG_MAX_BYTES"]


def _number(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def range_text(lo=None, hi=None, lo_open: bool = False, hi_open: bool = False, *, number=_number, ge: str = ">=",
               le: str = "<=") -> str:
    """``"in [lo, hi)"``, ``"> lo"``, ``"<= hi"`` or ``""``: the admissible range in words (``number`` formats
    the bounds; ``ge``/``le`` are the non-strict signs, e.g. ``"≥"`` in the docs)."""
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{number(lo)}, {number(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else ge} {number(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else le} {number(hi)}"
    return ""


def real(name: str, value: Any, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
         hi_open: bool = False, unit: str = "", error: type[Exception] = ParameterError) -> float:
    """``value`` as a finite float within the range (a bool is not a number); else ``error`` naming ``name``."""
    rng = range_text(lo, hi, lo_open, hi_open)
    exp = f"a finite number {rng}".rstrip() + (f" {unit}" if unit else "")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f"{name}: expected {exp}, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) \
            or (hi is not None and (v >= hi if hi_open else v > hi)):
        raise error(f"{name}: expected {exp}, got {value!r}")
    return v


def integer(name: str, value: Any, *, lo: int | None = None, hi: int | None = None,
            error: type[Exception] = ParameterError) -> int:
    """``value`` as an int within ``[lo, hi]`` (numpy integers accepted, bools and floats not)."""
    exp = f"an integer {range_text(lo, hi)}".rstrip()
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise error(f"{name}: expected {exp}, got {value!r}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise error(f"{name}: expected {exp}, got {value!r}")
    return v


def sampling_time(value: Any, name: str = "ts", error: type[Exception] = ParameterError) -> float:
    """A sampling time: a finite number > 0, seconds."""
    return real(name, value, lo=0.0, lo_open=True, unit="s", error=error)


# --------------------------------------------------------------------------- the bounded reader
#: The largest file any reader accepts (the 2 GiB memory budget of a run: a bigger input cannot be held).
READ_MAX_BYTES = 2 * 2**30
#: A TOML configuration: the longest shipped one is 3 KiB; 1 MiB leaves room for any hand-written one.
CONFIG_MAX_BYTES = 2**20
#: A MAP file (TOML, a few hundred bytes in practice).
MAP_MAX_BYTES = 2**20
#: A JSON sidecar or meta file (the next-signal sidecar, a session's meta, ``run.json``).
SIDECAR_MAX_BYTES = 2**20
#: A campaign log read whole into memory (HDF5, ``.mat``, CSV): twice the memory budget of a run.
LOG_MAX_BYTES = 4 * 2**30

_UTF8_BOM = b"\xef\xbb\xbf"
_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")


def _node_kind(mode: int) -> str | None:
    """What a non-regular file is, in words; ``None`` for a regular file."""
    if stat.S_ISREG(mode):
        return None
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _size(n: int) -> str:
    for unit, k in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= k:
            return f"{n / k:.3g} {unit}"
    return f"{n} B"


def check_file(path: Any, error: type[Exception], prefix: str, kind: str, *, max_bytes: int = READ_MAX_BYTES,
               directory: bool = False) -> None:
    """The refusals of :func:`read_bytes` that ``os.stat`` alone decides (nothing is opened): a FIFO, a
    device, a socket (a directory too unless ``directory``), a file larger than ``max_bytes``. A missing
    or unreadable path passes (its reader reports it). The command line applies it to every input
    argument before the modules that read the file are imported, so that a refusal is immediate."""
    try:
        st = os.stat(path)
    except OSError:
        return
    node = _node_kind(st.st_mode)
    if node == "a directory" and directory:
        return
    if node is not None:
        raise error(f"{prefix}{path}: is {node}, expected a {kind} (a regular file)")
    if st.st_size > max_bytes:
        raise error(f"{prefix}{path}: {_size(st.st_size)}, larger than a {kind} can be (at most {_size(max_bytes)})")


def read_bytes(path: Any, error: type[Exception], prefix: str, kind: str, *,
               max_bytes: int = READ_MAX_BYTES) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them.

    Every refusal raises ``error`` whose message starts with ``prefix`` (e.g. ``"session: "``), names the
    path and says what was expected (``kind``, e.g. ``"TOML configuration file"``), never an ``OSError``:
    a missing file, a directory, no permission, a FIFO, a device or a socket (refused from ``os.stat``,
    before anything is opened: opening a FIFO blocks, opening a serial port resets some boards), and a
    file larger than ``max_bytes`` (refused from its size, before it is read; the read itself stops at
    ``max_bytes + 1`` bytes should the file grow meanwhile). The file is opened non-blocking and without
    becoming the controlling terminal, and checked again on the open descriptor.
    """
    from pathlib import Path

    p = Path(path)
    try:
        st = os.stat(p)
        node = _node_kind(st.st_mode)
        if node is not None:
            raise error(f"{prefix}{p}: is {node}, expected a {kind} (a regular file)")
        if st.st_size > max_bytes:
            raise error(f"{prefix}{p}: {_size(st.st_size)}, larger than a {kind} can be (at most "
                        f"{_size(max_bytes)})")
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
                     | getattr(os, "O_CLOEXEC", 0))
        try:
            st = os.fstat(fd)
            node = _node_kind(st.st_mode)
            if node is not None:  # replaced between stat and open
                raise error(f"{prefix}{p}: is {node}, expected a {kind} (a regular file)")
            chunks, left = [], max_bytes + 1
            while left > 0:
                b = os.read(fd, min(left, 1 << 24))
                if not b:
                    break
                chunks.append(b)
                left -= len(b)
        finally:
            os.close(fd)
    except FileNotFoundError:
        raise error(f"{prefix}{p}: no such {kind}") from None
    except IsADirectoryError:
        raise error(f"{prefix}{p}: is a directory, expected a {kind}") from None
    except PermissionError:
        raise error(f"{prefix}{p}: permission denied (cannot read the {kind})") from None
    except OSError as exc:
        raise error(f"{prefix}{p}: cannot read the {kind} ({exc.strerror or exc})") from None
    data = b"".join(chunks)
    if len(data) > max_bytes:
        raise error(f"{prefix}{p}: larger than a {kind} can be (at most {_size(max_bytes)}; the file grows)")
    return data


def decode_text(data: bytes, error: type[Exception], prefix: str, kind: str, path: Any) -> str:
    """``data`` as UTF-8 text, a leading UTF-8 byte-order mark removed (Windows editors, Excel); UTF-16 and
    other non-UTF-8 bytes raise ``error`` naming the file and the offset of the first bad byte."""
    if data.startswith(_UTF8_BOM):
        data = data[len(_UTF8_BOM):]
    elif data[:2] in _UTF16_BOMS:
        raise error(f"{prefix}{path}: is UTF-16 text (byte-order mark 0x{data[:2].hex()}); expected a {kind} "
                    "in UTF-8 (save it as UTF-8)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{prefix}{path}: not a UTF-8 text file (byte 0x{data[exc.start]:02x} at offset "
                    f"{exc.start}); expected a {kind} in UTF-8") from None


def read_text(path: Any, error: type[Exception], prefix: str, kind: str, *,
              max_bytes: int = READ_MAX_BYTES) -> str:
    """The text of the regular file ``path``: :func:`read_bytes` (same refusals and bound), then
    :func:`decode_text` (UTF-8, a byte-order mark accepted)."""
    return decode_text(read_bytes(path, error, prefix, kind, max_bytes=max_bytes), error, prefix, kind, path)
