"""One writer at a time: an advisory lock per session file and per run folder.

:class:`WriterLock` takes a non-blocking ``fcntl.flock`` on a lock file beside what it guards
(``SESSION.lock``; ``OUT/run.lock`` for a run folder) and writes the holder's pid and command
into it. A second writer is refused at once with one :class:`LockedError` naming the holder. The
kernel releases the lock when its process dies, so the lock file of a killed process never
blocks (its stale text is simply overwritten by the next holder). Where ``fcntl`` does not exist
(Windows) the lock is a no-op.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from .errors import ConfigError

__all__ = ["LockedError", "WriterLock"]


class LockedError(ConfigError):
    """Another process writes the same session or run folder."""


def _holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")[:300].strip()
    except OSError:
        return "another process"
    return " ".join(text.split()) or "another process"


class WriterLock:
    """``with WriterLock(path, what):`` holds the lock file ``path`` for the block."""

    def __init__(self, path: str | Path, what: str):
        self.path, self.what = Path(path), what
        self._fd: int | None = None

    def acquire(self) -> "WriterLock":
        try:
            import fcntl
        except ImportError:  # no advisory locks on this platform
            return self
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise ConfigError(f"{self.what}: cannot create the lock file {self.path} ({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise LockedError(f"{self.what}: in use by {_holder(self.path)} (lock {self.path}); "
                              "wait for it to finish") from None
        cmd = " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(sys.argv))[:200]
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} ({cmd})\n".encode("utf-8", "replace"))
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.ftruncate(fd, 0)  # no stale holder text once released
            except OSError:
                pass
            os.close(fd)  # closing the descriptor releases the flock

    def __enter__(self) -> "WriterLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
