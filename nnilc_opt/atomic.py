"""Atomic, durable file writes: a file is either its old content or its complete new content.

Every file the toolkit writes towards a rig (the next learned signal, the session
state, campaign logs, run folders) goes through :func:`atomic_write`: the data are
written to a temporary file in the target's directory, flushed and ``fsync``-ed, then
renamed over the target with :func:`os.replace` (atomic on POSIX), and the directory
is ``fsync``-ed so the rename itself survives a power cut. A process killed at any
point leaves either the previous file or the new one, never a truncated file that
reads as valid.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterator

from .errors import ConfigError

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "atomic_path", "sha256_bytes",
           "sha256_file", "refuse_same_file", "fsync_dir"]


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fsync_dir(path: str | Path) -> None:
    """``fsync`` a directory so that a rename inside it is durable (no-op where unsupported)."""
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _check_parent(p: Path, what: str) -> None:
    parent = p.parent
    if parent.exists() and not parent.is_dir():
        raise ConfigError(f"{what}: {p}: a parent path component is a file, not a directory")
    if p.exists() and p.is_dir():
        raise ConfigError(f"{what}: {p} is a directory, expected a file path")


@contextlib.contextmanager
def atomic_path(path: str | Path, what: str = "out", mode: int | None = None) -> Iterator[Path]:
    """A temporary path beside ``path`` to write into; renamed over ``path`` on success.

    For writers that need a file name (HDF5, matplotlib). On an exception the temporary
    file is removed and ``path`` is untouched. ``mode``: the file's permission bits (default:
    ``mkstemp``'s 0600), e.g. 0o644 for a cache other users read.
    """
    p = Path(path)
    _check_parent(p, what)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=str(p.parent))
    except OSError as exc:
        raise ConfigError(f"{what}: cannot write {p} ({exc.strerror or exc})") from None
    os.close(fd)
    tmp_p = Path(tmp)
    try:
        if mode is not None:
            os.chmod(tmp_p, mode)
        yield tmp_p
        with open(tmp_p, "rb+") as f:
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_p, p)
        fsync_dir(p.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_p.unlink()
        raise


def atomic_write(path: str | Path, write: Callable[[object], None], *, binary: bool = True,
                 what: str = "out", mode: int | None = None) -> Path:
    """Write a file atomically: ``write(fileobj)`` fills a temporary file, which then replaces ``path``
    (permission bits ``mode``, see :func:`atomic_path`)."""
    p = Path(path)
    with atomic_path(p, what, mode) as tmp:
        with open(tmp, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    return p


def atomic_write_bytes(path: str | Path, data: bytes, what: str = "out", mode: int | None = None) -> Path:
    """Atomically replace ``path`` by ``data`` (permission bits ``mode``, see :func:`atomic_path`)."""
    return atomic_write(path, lambda f: f.write(data), what=what, mode=mode)


def atomic_write_text(path: str | Path, text: str, what: str = "out") -> Path:
    """Atomically replace ``path`` by ``text`` (UTF-8)."""
    return atomic_write_bytes(path, text.encode("utf-8"), what=what)


def refuse_same_file(out: str | Path, inputs: dict[str, str | Path | None], what: str = "--out") -> None:
    """Refuse an output path that is (or resolves to) one of the inputs.

    Raises
    ------
    ConfigError
        Naming the option and the input it would overwrite.
    """
    o = Path(out)
    ro = os.path.realpath(o)
    for name, path in inputs.items():
        if path is None:
            continue
        q = Path(path)
        same = os.path.realpath(q) == ro
        if not same and o.exists() and q.exists():
            with contextlib.suppress(OSError):
                same = os.path.samefile(o, q)
        if same:
            raise ConfigError(f"{what}: {o} is the input {name} ({q}); refusing to overwrite an input")
