"""A content-addressed cache shared by the studies of one ``nnilc-opt reproduce`` run.

Several studies share expensive artefacts: the Fig. 10 network is also the seed of ``laws_compared`` and
``stress``, and ``nn_features`` and ``nn_generalization`` share their converged efforts. :class:`StudyCache`
makes each such artefact once per run: its key is the SHA-256 of everything that determines it (settings
reprs and array bytes), its value lives in memory and, when the cache has a folder, on disk, so studies
that run in other processes (``reproduce --jobs 2``) find it too. A file lock per key makes a second
process wait for the first one's result instead of computing it again.

The cache never changes a result: a value is only ever made by the same function from the same inputs,
and what is stored on disk is read back exactly (``numpy.save`` arrays; model files whose weights are
stored bit for bit).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TypeVar

import numpy as np

__all__ = ["StudyCache", "digest"]

T = TypeVar("T")


def _feed(h, obj: Any) -> None:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"nd{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    elif isinstance(obj, (list, tuple)):
        h.update(f"{type(obj).__name__}{len(obj)}(".encode())
        for x in obj:
            _feed(h, x)
        h.update(b")")
    elif isinstance(obj, dict):
        h.update(f"dict{len(obj)}(".encode())
        for k in sorted(obj, key=repr):
            _feed(h, k)
            _feed(h, obj[k])
        h.update(b")")
    else:
        import re

        # frozen settings dataclasses: their repr is their content (object addresses masked)
        h.update(re.sub(r" at 0x[0-9a-fA-F]+", " at 0x?", repr(obj)).encode())


def digest(*parts: Any) -> str:
    """SHA-256 (hex, 16 characters) of ``parts``: arrays by dtype, shape and bytes, containers element by
    element, anything else by its ``repr`` (frozen dataclasses)."""
    h = hashlib.sha256()
    for p in parts:
        _feed(h, p)
    return h.hexdigest()[:16]


@dataclass
class StudyCache:
    """Memo of expensive study artefacts, in memory and (with ``root``) on disk.

    Parameters
    ----------
    root : Path or None
        Folder of the on-disk entries (``reproduce`` uses ``OUT/.cache``); ``None``: memory only.
    """

    root: Path | None = None
    _memory: dict = field(default_factory=dict)
    hits: int = 0
    misses: int = 0

    @contextmanager
    def _locked(self, key: str):
        if self.root is None:
            yield
            return
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / f"{key}.lock", "w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def get(self, kind: str, key_parts: tuple, make: Callable[[], T], *,
            save: Callable[[T, Path], None] | None = None, load: Callable[[Path], T] | None = None,
            suffix: str = "") -> T:
        """The artefact of ``kind`` for ``key_parts``: from memory, from disk, or ``make()`` (then stored).

        ``save(value, path)`` / ``load(path)`` store it on disk (both or neither; without them the
        artefact is kept in memory only).
        """
        key = f"{kind}-{digest(kind, *key_parts)}"
        if key in self._memory:
            self.hits += 1
            return self._memory[key]
        with self._locked(key):
            path = None if self.root is None or save is None else self.root / f"{key}{suffix}"
            if path is not None and load is not None and path.exists():
                value = load(path)
                self.hits += 1
            else:
                value = make()
                self.misses += 1
                if path is not None:
                    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
                    save(value, tmp)
                    os.replace(tmp, path)
        self._memory[key] = value
        return value

    def arrays(self, kind: str, key_parts: tuple, make: Callable[[], np.ndarray]) -> np.ndarray:
        """:meth:`get` for one float array, stored as ``.npy``."""
        def save(a, p: Path) -> None:
            with open(p, "wb") as fh:  # a file object: np.save would append ".npy" to a path
                np.save(fh, np.asarray(a), allow_pickle=False)

        return self.get(kind, key_parts, make, save=save, load=lambda p: np.load(p, allow_pickle=False),
                        suffix=".npy")
