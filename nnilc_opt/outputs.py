"""The output-path rule: which existing files a command may replace, one rule for every command and file.

Every file a command writes (its outputs *and* their companions: the next-signal sidecar ``OUT.json``,
a session's meta file, the files of a run folder) is checked by :func:`check_outputs` before any work
is done. A path is refused (:class:`~nnilc_opt.errors.ConfigError` naming the option, the path and the
reason; nothing is written) when

1. it exists and is not a regular file: a directory, a FIFO, a device node (``--out /dev/ttyACM0``),
   a socket (:func:`nnilc_opt.atomic.refuse_special`, which the atomic writer applies again just
   before its rename);
2. it is an input of the command, by path or as the same file (a hard or symbolic link): the
   configuration (also when it is taken from a session's meta file), its ``csv:`` references, the log,
   the MAP file, the session state and its meta file, the next signal read;
3. two outputs of the command are the same file (``--out S.meta`` makes the sidecar ``S.meta.json``,
   the session's meta file);
4. it exists, is not empty, and is not of the kind the command writes there. The kind of an existing
   file is read from its content (:func:`classify`), never from its name: a campaign log is recognised
   by its HDF5 or ``nnilc-rig-csv`` signature under any name, a session state by its magic line, a
   configuration or a MAP file by its TOML tables, a next signal and its sidecar by their format lines,
   a file of a run folder by the folder's ``run.json``. A file nnilc-opt did not write is never replaced;
5. it is of the kind written, but the output is a state the workflow cannot recreate (the session
   state of ``session init``), and ``--force`` is not given. ``--force`` replaces only a file of the
   kind the command would write.

A run folder (``run``, ``rig run``) applies rule 4 to its own files by name: a folder that holds no
``run.json`` of a run may not hold any file the run writes (see :meth:`nnilc_opt.run.RunFolder.open`).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

from .atomic import refuse_special
from .errors import ConfigError

__all__ = ["KINDS", "Output", "classify", "check_outputs", "config_inputs", "config_file_references", "same_file"]

#: The kinds of file the rule tells apart, and how messages name them.
KINDS = {
    "campaign-log": "campaign log (HDF5 or nnilc-rig-csv)",
    "mat-log": "MATLAB log (.mat)",
    "state": "session or journal state file",
    "session-meta": "session meta file",
    "next-signal": "next-learned-signal CSV",
    "next-signal-sidecar": "next-learned-signal sidecar (JSON)",
    "config": "TOML configuration",
    "map": "MAP file (TOML)",
    "nn-model": "effort-network model file",
    "figure": "figure",
    "json": "JSON document",
    "port-file": "port file",
    "run-file": "file of a run folder",
    "other": "file nnilc-opt did not write",
}

_HEAD_BYTES = 2**20
_HDF5 = b"\x89HDF\r\n\x1a\n"
_PNG = b"\x89PNG\r\n\x1a\n"
_CONFIG_TABLES = {"law", "variants", "task", "rig", "plant"}
_RUN_OWN = re.compile(r"^(run\.json|stop(-\d+)?\.json|journal)$")


@dataclass(frozen=True)
class Output:
    """A file a command is about to write.

    Parameters
    ----------
    path : Path
        The file.
    kind : str
        Its kind (a key of :data:`KINDS`): an existing file of another kind is never replaced.
    option : str
        The option (or argument) that names it, for messages (``"--out"``, ``"--session"``).
    force_needed : bool
        An existing file of the same kind is replaced only with ``--force`` (a session state).
    """

    path: Path
    kind: str
    option: str
    force_needed: bool = False

    def __post_init__(self):
        object.__setattr__(self, "path", Path(self.path))
        if self.kind not in KINDS:
            raise ConfigError(f"Output.kind: expected one of {sorted(KINDS)}, got {self.kind!r}")


def _head(p: Path) -> bytes:
    """The first bytes of a regular file (non-blocking open; ``b""`` when it is not one or cannot be read)."""
    import stat

    try:
        if not stat.S_ISREG(os.stat(p).st_mode):
            return b""
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError:
        return b""
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return b""
        return os.read(fd, _HEAD_BYTES + 1)
    except OSError:
        return b""
    finally:
        os.close(fd)


def _run_manifest(folder: Path) -> dict | None:
    from .run import RUN_FORMAT

    doc = _json(_head(folder / "run.json"))
    return doc if isinstance(doc, dict) and doc.get("format") == RUN_FORMAT else None


def _json(data: bytes):
    if not data or len(data) > _HEAD_BYTES:
        return None
    try:
        return json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, ValueError):
        return None


def _content_kind(data: bytes) -> str:
    """The kind of a file from its first bytes (see :func:`classify`)."""
    from .io.campaign import CSV_MAGIC
    from .rig.session_io import SIGNAL_FORMAT
    from .statefile import SESSION_MAGIC

    if data.startswith(_HDF5) or data.startswith(CSV_MAGIC.encode()):
        return "campaign-log"
    if data.startswith(b"MATLAB"):
        return "mat-log"
    if data.startswith(SESSION_MAGIC):
        return "state"
    if data.startswith(f"# {SIGNAL_FORMAT}".encode()):
        return "next-signal"
    if data.startswith(b"PK\x03\x04"):
        return "nn-model"
    if data.startswith(_PNG) or data.startswith(b"%PDF") or (data.lstrip()[:5] in (b"<?xml", b"<svg ")
                                                                and b"<svg" in data[:4096]):
        return "figure"
    if len(data) > _HEAD_BYTES:
        return "other"
    doc = _json(data)
    if doc is not None:
        if isinstance(doc, dict) and doc.get("format") == SIGNAL_FORMAT:
            return "next-signal-sidecar"
        if isinstance(doc, dict) and {"config", "variant", "N"} <= set(doc):
            return "session-meta"
        return "json"
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return "other"
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        table = None
    if table:
        keys = set(table)
        if keys & _CONFIG_TABLES:
            return "config"
        if "channels" in keys or "map_version" in keys:
            return "map"
    if re.fullmatch(r"/[^\s]+\n?", text):
        return "port-file"
    return "other"


def classify(path: str | Path, run_folder: Path | None = None) -> str:
    """The kind of the existing regular file ``path`` (a key of :data:`KINDS`, or ``"empty"``).

    A file of a run folder (its parent holds a run's ``run.json`` that lists it, or it is ``run.json``,
    ``stop.json``, the journal) is ``"run-file"``, unless ``run_folder`` is that folder (the run's own
    writer). Otherwise the kind follows the content; a file that cannot be read is ``"other"``.
    """
    p = Path(path)
    parent = p.parent
    if run_folder is None or not same_file(parent, run_folder):
        man = _run_manifest(parent)
        if man is not None and (p.name in man.get("files", ()) or _RUN_OWN.match(p.name)
                                or p.suffix in (".h5", ".png")):
            return "run-file"
    try:
        if os.stat(p).st_size == 0:
            return "empty"
    except OSError:
        return "other"
    return _content_kind(_head(p))


def same_file(a: str | Path, b: str | Path) -> bool:
    """``a`` and ``b`` name the same file: the same resolved path, or the same inode (a hard link)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    with contextlib.suppress(OSError):
        return os.path.samefile(a, b)
    return False


def config_inputs(cfg, name: str = "CONFIG") -> dict[str, str]:
    """The files a configuration reads: the TOML file, its ``csv:`` references and its ``[nn] model``."""
    out: dict[str, str] = {}
    if cfg.path and not str(cfg.path).startswith("<"):
        out[name] = str(cfg.path)
    nn = cfg.raw.get("nn") if isinstance(getattr(cfg, "raw", None), dict) else None
    if isinstance(nn, dict) and isinstance(nn.get("model"), str):
        m = Path(nn["model"])
        if not m.is_absolute() and cfg.path and not str(cfg.path).startswith("<"):
            m = Path(cfg.path).parent / m
        out["nn.model"] = str(m)
    if cfg.schedule is not None:
        for i, (ref, _) in enumerate(cfg.schedule.segments):
            src = getattr(ref, "source", None)
            if src:
                out[f"the reference CSV of task segment {i}"] = src
    return out


def config_file_references(config: str | Path) -> list[tuple[str, Path]]:
    """``(key, path)`` of every ``csv:`` reference of the configuration file ``config``, read from its TOML
    alone (bounded reader; nothing is built): for commands that must know the inputs before (or without)
    loading the configuration. A file that cannot be read or parsed has none (its loader reports it)."""
    from .signals import csv_reference_path
    from .validation import CONFIG_MAX_BYTES, read_text

    try:
        raw = tomllib.loads(read_text(config, ConfigError, "", "configuration file", max_bytes=CONFIG_MAX_BYTES))
    except (ConfigError, tomllib.TOMLDecodeError):
        return []
    task = raw.get("task") if isinstance(raw.get("task"), dict) else {}
    items = [("task.reference", task.get("reference"))]
    if isinstance(task.get("schedule"), list):
        items += [(f"task.schedule[{i}].reference", s.get("reference")) for i, s in enumerate(task["schedule"])
                  if isinstance(s, dict)]
    base = str(Path(config).parent)
    return [(w, csv_reference_path(r, base)[0]) for w, r in items if isinstance(r, str) and r.startswith("csv:")]


def check_outputs(outputs: Iterable[Output], inputs: Mapping[str, str | Path | None] | None = None, *,
                  force: bool = False, run_folder: str | Path | None = None) -> None:
    """Apply the output-path rule (module docstring) to every file of ``outputs``.

    Parameters
    ----------
    outputs : iterable of Output
        Every file the command writes, companions included.
    inputs : mapping, optional
        Name (as messages print it, e.g. ``"LOG"``, ``"--map"``) -> path of every file the command reads;
        ``None`` values are skipped.
    force : bool
        ``--force``: replace an existing file of the kind written where the output needs it.
    run_folder : path, optional
        The run folder the command owns (its files are not "another run's").

    Raises
    ------
    ConfigError
        Naming the option, the path and what it is.
    """
    ins = {k: Path(v) for k, v in (inputs or {}).items() if v is not None}
    rf = None if run_folder is None else Path(run_folder)
    done: list[Output] = []
    for o in outputs:
        p = o.path
        refuse_special(p, o.option)
        anc = p.parent
        while not anc.exists() and anc.parent != anc:
            anc = anc.parent
        if anc.exists() and not anc.is_dir():
            raise ConfigError(f"{o.option}: {p}: the path component {anc} is a file, not a directory")
        for name, q in ins.items():
            if same_file(p, q):
                raise ConfigError(f"{o.option}: {p} is an input of the command ({name}: {q}); refusing to "
                                  "overwrite an input")
        for other in done:
            if same_file(p, other.path):
                raise ConfigError(f"{o.option}: {p} is also the {KINDS[other.kind]} written for {other.option}; "
                                  "give another path")
        done.append(o)
        if not p.exists():
            continue
        kind = classify(p, rf)
        if kind == "empty":
            continue
        if kind != o.kind:
            raise ConfigError(f"{o.option}: {p} exists and is a {KINDS[kind]}, not a {KINDS[o.kind]}; refusing to "
                              "replace it (remove it or choose another path)")
        if o.force_needed and not force:
            raise ConfigError(f"{o.option}: {p} exists (a {KINDS[kind]}); use --force to replace it")
