"""Atomic, durable file writes: a file is either its old content or its complete new content.

Every file the toolkit writes towards a rig (the next learned signal, the session
state, campaign logs, run folders) goes through :func:`atomic_write`: the data are
written to a temporary file in the target's directory, flushed and ``fsync``-ed, then
renamed over the target with :func:`os.replace` (atomic on POSIX), and the directory
is ``fsync``-ed so the rename itself survives a power cut. A process killed at any
point leaves either the previous file or the new one, never a truncated file that
reads as valid.

The writer never renames over anything but a regular file: a FIFO, a device node (``--out
/dev/ttyACM0`` would replace the rig's port when run as root), a socket or a directory at the
target is refused. Its temporary files are named ``.NAME.HOST-PID.XXXXXXXX.tmp`` (HOST: a short
hash of the host name, PID: the writer's process); :func:`clean_stale_temps` removes those of
writers of this host that no longer run, i.e. the leftovers of a killed write, when a folder is
opened again (a run folder, a session's folder). The rule of which paths a command may write at
all is :mod:`nnilc_opt.outputs`.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import socket
import stat
import tempfile
from pathlib import Path
from typing import Callable, Iterator

from .errors import ConfigError

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "atomic_path", "sha256_bytes",
           "sha256_file", "refuse_same_file", "fsync_dir", "refuse_special", "clean_stale_temps", "temp_prefix",
           "save_figure", "default_mode"]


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


_SPECIAL = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
            (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def refuse_special(p: str | Path, what: str = "out") -> None:
    """Refuse a target that exists and is not a regular file (followed through symbolic links): a
    directory, a FIFO, a device node or a socket is never replaced; ``what`` names the option."""
    try:
        mode = os.stat(p).st_mode
    except OSError:
        return  # absent (or a dangling link, which the rename replaces): nothing to protect
    if stat.S_ISREG(mode):
        return
    node = next((name for test, name in _SPECIAL if test(mode)), "not a regular file")
    if node == "a directory":
        raise ConfigError(f"{what}: {p} is a directory, expected a file path")
    raise ConfigError(f"{what}: {p} is {node}, not a regular file; refusing to replace it")


def _check_parent(p: Path, what: str) -> None:
    parent = p.parent
    if parent.exists() and not parent.is_dir():
        raise ConfigError(f"{what}: {p}: a parent path component is a file, not a directory")
    refuse_special(p, what)


def _host_tag() -> str:
    return hashlib.sha256(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:6]


def temp_prefix(name: str) -> str:
    """The prefix of this process's temporary files for the target ``name`` (``.NAME.HOST-PID.``)."""
    return f".{name}.{_host_tag()}-{os.getpid()}."


_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<host>[0-9a-f]{6})-(?P<pid>\d+)\.[A-Za-z0-9_]{8}\.tmp$")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: the process exists (another user's)
        return True
    return True


def clean_stale_temps(folder: str | Path) -> list[Path]:
    """Remove the temporary files a killed write of this writer left in ``folder`` (not recursive).

    Only files named by :func:`temp_prefix` whose writer ran on this host and no longer runs are
    removed: a write in progress in another process is never disturbed, and no other file is touched.
    Returns the removed paths.
    """
    d = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(d))
    except OSError:
        return removed
    host = _host_tag()
    for e in entries:
        m = _TEMP_RE.match(e.name)
        if m is None or m.group("host") != host or _alive(int(m.group("pid"))):
            continue
        try:
            if e.is_file(follow_symlinks=False):
                os.unlink(e.path)
                removed.append(Path(e.path))
        except OSError:
            pass
    return removed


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
        fd, tmp = tempfile.mkstemp(prefix=temp_prefix(p.name), suffix=".tmp", dir=str(p.parent))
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
        refuse_special(p, what)  # a FIFO or device created at the target meanwhile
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


def save_figure(fig, path: str | Path, what: str = "figure", **kw) -> Path:
    """``fig.savefig`` through :func:`atomic_path`: a kill while plotting leaves the previous figure (or
    none), never a 0-byte or truncated image. The format follows ``path``'s suffix (default PNG)."""
    p = Path(path)
    fmt = p.suffix[1:].lower() or "png"
    with atomic_path(p, what, mode=default_mode()) as tmp:
        fig.savefig(tmp, format=fmt, **kw)
    return p


def default_mode() -> int:
    """The permission bits of a file created by ``open`` (0666 less the umask)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_bytes(path: str | Path, data: bytes, what: str = "out", mode: int | None = None) -> Path:
    """Atomically replace ``path`` by ``data`` (permission bits ``mode``, see :func:`atomic_path`)."""
    return atomic_write(path, lambda f: f.write(data), what=what, mode=mode)


def atomic_write_text(path: str | Path, text: str, what: str = "out", mode: int | None = None) -> Path:
    """Atomically replace ``path`` by ``text`` (UTF-8; permission bits ``mode``, see :func:`atomic_path`)."""
    return atomic_write_bytes(path, text.encode("utf-8"), what=what, mode=mode)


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
