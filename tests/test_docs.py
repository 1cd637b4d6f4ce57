"""Docs that are right as written: every shell command and Python snippet of README.md and docs/*.md runs,
from where its page says, in a fresh copy of the repository, and prints what the page shows.

What is collected. Every fenced code block of ``README.md`` and ``docs/*.md`` (not ``docs/report/``)
whose info string is ``sh``, ``bash``, ``console`` or ``python``; other fences (``toml``, plain
text) are not run, but a ``text`` block marked as output (below) is compared.

**Where a page runs: a fresh copy of the repository.** Each page's test copies the repository's
tracked files (``git ls-files``, as in a fresh clone) into ``TMP/repo`` and makes that copy the code
that runs: ``PYTHONPATH`` is the copy and a ``sitecustomize`` maps ``nnilc_opt.studies`` and
``nnilc_opt.examples`` to the copy's ``studies/`` and ``examples/`` (what the editable install does for
the checkout); bytecode goes to ``TMP/pycache``. ``NNILC_OPT_DATA_DIR`` is **unset**: the library must
find the data by itself, as in a checkout beside ``../shared/data``. The copy sits where that path
resolves: ``TMP/shared/data`` is a symbolic link to the data folder this test run found
(``$NNILC_OPT_DATA_DIR`` of the pytest process, else ``<repo>/../shared/data``). A page whose text says
its commands run from the repository root carries the mark ``<!-- docs-test: cwd=repository-root -->``
(the visible text must say "repository root" too) and runs in ``TMP/repo``; every other page runs in an
empty folder ``TMP/elsewhere`` ("from any folder"), so a page that needs ``examples/`` without saying
where it runs fails.

**Nothing is written outside ``out/``.** The copy's file listing (paths, sizes, modification times)
is taken before the page runs and after every command and every Python run: a file created, changed
or removed anywhere in the copy but under ``out/`` fails the test, naming the command. (Writes into
``TMP/elsewhere`` are the temporary folder's; the user-level caches, e.g. the simulator's kernel cache
in ``~/.cache/nnilc_opt``, are outside this check.)

What runs, by rule:

* **Shell blocks.** Each line that starts with ``nnilc-opt`` (``$ nnilc-opt`` in a ``console``
  block; a trailing ``\\`` continues a line; a trailing ``# comment`` is kept, the shell ignores it)
  is run by ``bash -c`` with ``nnilc-opt`` replaced by ``<this python> -m nnilc_opt.cli`` and the
  test's Python first on ``PATH`` (so a ``python`` inside ``$(...)`` is the test's too). A line
  ``export NAME=VALUE`` is run by ``bash`` too, and ``NAME`` keeps the value it gets for the rest of
  the page; so is ``mkdir -p DIR`` (e.g. ``out/`` for a command that refuses a missing folder). All
  lines of one page run in page order in one folder (so ``session init`` → ``session emulate-trial``
  → ``session next`` chain); each must exit with status 0 within its timeout. Every other line is **skipped by rule**: ``make``, ``pip``, ``python -m venv`` / ``build``
  and activation lines set up the environment this test already runs in.
* **Python blocks.** The blocks of one page are concatenated in order (a later block may use the
  names of an earlier one) and run as one script in a subprocess, in the page's folder, with a
  timeout; a separator printed before each block splits the script's output by block.
* **Printed output.** A ``text`` block preceded by ``<!-- docs-test: output -->`` is what the closest
  runnable block before it prints: the last command of a shell block, or a whole Python block.
  The page's text and the command's output are compared as sequences of words, whitespace and
  line breaks ignored; numbers are compared as numbers, to every digit printed (``0.2`` matches
  ``0.20`` and ``2e-1``, not ``0.1997``: a page may not round what the command prints); a word ``...``
  in the page stands for any run of printed words (for a number that differs between machines, say). In the printed output the value of a variable the
  page exported is written back as ``$NAME`` (the page shows ``$NNILC_OPT_DATA_DIR/emps/...``, not this
  machine's path).
* **Data that cannot ship.** The measured EMPS logs are under the benchmark authors' licence. A
  Python block or a shell line that names ``NNILC_OPT_DATA_DIR``, ``data_file(`` or ``DATA_EMPS``
  needs them; when ``emps/DATA_EMPS.mat`` is absent from the data folder such a Python block, or
  such a shell line and the rest of its block, is left out and reported as skipped with that reason
  (the rest of the page still runs; so a page puts its data lines last in a block). No code block
  may contain a ``../shared`` path.
* **Heavy blocks.** A block preceded by the HTML comment ``<!-- docs-test: slow -->`` runs only
  under the ``slow`` marker (``pytest -m slow``); ``-m "not slow"`` (CI) runs the rest. A slow
  shell block must be self-contained; a slow Python block runs after the page's other blocks.

**Numbers in prose name their run.** A measured number in the prose is followed by the HTML comment
``<!-- source: FILE KEY -->``: ``FILE`` a JSON record in the repository (``docs/report/metrics.json``
of the committed ``nnilc-opt reproduce`` run, ``docs/sweep/summary.json`` of the committed sweep, or a
record under ``docs/runs/`` written by ``python -m nnilc_opt.docs_gen record NAME``), ``KEY`` a dotted
path into it (``timings_s.kalman``; a list element by its ``name``,
``cases[stability-check-robust].median_s``; ``sum:timings_s`` for the sum of a table; ``KEY*FACTOR``).
The number must equal the recorded value rounded to the digits shown, in the unit written after it
(``s``, ``ms``, ``µs``, ``min`` convert a key in seconds, one ending in ``_s``; any other key is in the
record's own unit). ``python -m nnilc_opt.docs_gen sources PAGE --write`` refills them after a new
record. Every timing in a sentence (or table row) of the prose that cites a run (``docs/report``,
``REPORT.md``, ``make reproduce``, ``nnilc-opt reproduce``, ``docs/runs/``, ``docs/sweep/``,
``nnilc-opt bench``), and every timing on ``docs/stability.md``, must carry such a comment.

Also here: ``docs/cli.md`` is exactly what ``python -m nnilc_opt.docs_gen cli`` writes for the
current parser, every CLI argument has a description, ``simulate``'s help names every reference form
and friction preset it accepts and its default, README links the page; the extras of
``docs/install.md`` are those of ``pyproject.toml`` and the Makefile; the docstring claim of
``docs/api.md`` holds; no library docstring points outside the repository or at a commit.
"""

from __future__ import annotations

import dataclasses
import decimal
import importlib
import inspect
import json
import os
import pkgutil
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA_DIR = Path(os.environ.get("NNILC_OPT_DATA_DIR") or (REPO.parent / "shared" / "data"))
EMPS_MAT = DATA_DIR / "emps" / "DATA_EMPS.mat"
NO_DATA_REASON = (f"needs the EMPS logs (another licence, not shipped): {EMPS_MAT} not found; "
                  f"set NNILC_OPT_DATA_DIR to the folder holding emps/DATA_EMPS.mat (docs/install.md)")

RUN_LANGS = {"sh", "bash", "console", "python"}
SHELL_LANGS = {"sh", "bash", "console"}
SHELL_TIMEOUT_S = 300
PYTHON_TIMEOUT_S = 300
SLOW_TIMEOUT_S = 1800   # the slow blocks (e.g. docs/nn.md's 18 fits) under `-m slow`
DATA_MARKERS = ("NNILC_OPT_DATA_DIR", "data_file(", "DATA_EMPS")
#: set-up lines skipped by rule (see the module docstring)
SKIP_PREFIXES = ("make ", "make\t", "pip ", "python -m venv", "python -m build", "python3 -m venv",
                 ". venv/bin/activate", "source ")
BLOCK_MARKS = ("slow", "output")
#: the page mark: its commands run from the repository root (else from an empty folder)
ROOT_MARK = "<!-- docs-test: cwd=repository-root -->"
_EXPORT = re.compile(r"export\s+(?P<name>[A-Za-z_]\w*)=")
_SEPARATOR = "\x1edocs-test block {}\x1e"
_SEPARATOR_RE = re.compile("\x1edocs-test block (\\d+)\x1e\n?")


def doc_pages() -> list[Path]:
    """README.md and docs/*.md (docs/report/ is generated output, not documentation to run)."""
    return [REPO / "README.md"] + sorted((REPO / "docs").glob("*.md"))


@dataclasses.dataclass(frozen=True)
class Block:
    page: str        # path relative to the repository
    line: int        # 1-based line of the opening fence
    lang: str
    text: str
    mark: str = ""   # "", "slow" or "output" (the HTML comment before the fence)

    @property
    def slow(self) -> bool:
        return self.mark == "slow"

    @property
    def needs_data(self) -> bool:
        return any(m in self.text for m in DATA_MARKERS)

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line}"


_FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})(?P<info>[^`]*)$")
_MARK = re.compile(r"<!--\s*docs-test:\s*(?P<what>[\w-]+)\s*-->")


def parse_blocks(text: str, page: str = "<text>") -> list[Block]:
    """Fenced code blocks of a Markdown text (indented fences inside list items included).

    The block's indentation is removed; its ``mark`` is set by a ``<!-- docs-test: slow -->`` or
    ``<!-- docs-test: output -->`` comment on the closest non-blank line before the opening fence
    (an output mark only on a ``text`` block).
    """
    lines = text.splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, info = m.group("indent"), m.group("fence"), m.group("info").strip()
        lang = info.split()[0].lower() if info else ""
        j = i + 1
        body = []
        while j < len(lines) and not re.match(rf"^[ \t]*{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$", lines[j]):
            ln = lines[j]
            body.append(ln[len(indent):] if ln.startswith(indent) else ln.lstrip())
            j += 1
        k = i - 1
        while k >= 0 and not lines[k].strip():
            k -= 1
        mark = _MARK.search(lines[k]) if k >= 0 else None
        what = mark.group("what") if mark else ""
        if what and what not in BLOCK_MARKS:
            raise ValueError(f"{page}:{k + 1}: unknown docs-test mark {what!r} (expected one of {BLOCK_MARKS})")
        if what == "output" and lang != "text":
            raise ValueError(f"{page}:{i + 1}: an output mark needs a ```text block, got {lang or 'no language'!r}")
        out.append(Block(page, i + 1, lang, "\n".join(body), what))
        i = j + 1
    return out


def shell_commands(block: Block) -> tuple[list[str], list[str]]:
    """``(lines to run: nnilc-opt commands, export and mkdir -p lines; lines skipped by rule)`` of a shell block."""
    run, skipped = [], []
    pending = ""
    for raw in block.text.splitlines():
        line = raw.rstrip()
        if block.lang == "console":
            if not line.startswith("$ "):
                continue  # output of the previous command
            line = line[2:]
        if pending:
            line = pending + " " + line.lstrip()
            pending = ""
        if line.endswith("\\"):
            pending = line[:-1].rstrip()
            continue
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if (stripped.startswith(("nnilc-opt ", "mkdir -p ")) or stripped == "nnilc-opt"
                or _EXPORT.match(stripped)):
            run.append(stripped)
        elif stripped.startswith(SKIP_PREFIXES):
            skipped.append(stripped)
        else:
            raise AssertionError(f"{block.where}: shell line is neither an nnilc-opt command, an export, a mkdir -p "
                                 f"nor a set-up line skipped by rule (make/pip/venv/build/activate): {stripped!r}")
    return run, skipped


# --- printed output ---------------------------------------------------------------------------

_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def _words(text: str) -> list[str | tuple[str, str]]:
    """Whitespace-separated words, each split into numbers (``("num", text)``) and the rest."""
    out: list = []
    for word in text.split():
        if word == "...":
            out.append(word)
            continue
        pos = 0
        for m in _NUMBER.finditer(word):
            if m.start() > pos:
                out.append(word[pos:m.start()])
            out.append(("num", m.group()))
            pos = m.end()
        if pos < len(word):
            out.append(word[pos:])
    return out


def _shown_tolerance(shown: str) -> float:
    """Half a unit in the last digit the text shows (``0.20`` -> 0.005, ``9.3e-05`` -> 5e-07)."""
    mant, _, exp = shown.lower().partition("e")
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    return 0.5 * 10.0 ** (int(exp or 0) - decimals) * (1 + 1e-9)


def _same(doc, got) -> bool:
    """Words are equal; numbers are equal as decimal numbers (``0.2`` = ``0.20`` = ``2e-1`` != ``0.1997``)."""
    if isinstance(doc, tuple) != isinstance(got, tuple):
        return False
    if not isinstance(doc, tuple):
        return doc == got
    return decimal.Decimal(doc[1]) == decimal.Decimal(got[1])


def compare_output(expected: str, printed: str) -> str | None:
    """``None`` when ``printed`` is what ``expected`` shows (rules: module docstring), else where they differ."""
    want, got = _words(expected), _words(printed)

    def show(ws, i):
        return " ".join(w[1] if isinstance(w, tuple) else w for w in ws[max(0, i - 6):i + 6])

    def match(i: int, j: int) -> int | None:  # the first failing page word, or None
        while i < len(want):
            if want[i] == "...":
                if i + 1 == len(want):
                    return None
                for jj in range(j, len(got)):
                    if _same(want[i + 1], got[jj]) and match(i + 1, jj) is None:
                        return None
                return i
            if j >= len(got) or not _same(want[i], got[j]):
                return i
            i, j = i + 1, j + 1
        return None if j == len(got) else len(want)

    bad = match(0, 0)
    if bad is None:
        return None
    # locate the printed word that page word `bad` was compared with (best effort, no wildcard)
    j = min(bad, len(got))
    return (f"the page shows  ...{show(want, bad)}...\n"
            f"the command printed ...{show(got, j)}...")


# --- numbers in prose and the run they come from ------------------------------------------------

from nnilc_opt.docs_gen import SOURCE_RE as _SOURCE  # noqa: E402 - the one syntax of a sourced number
from nnilc_opt.docs_gen import UNIT_SCALE as _UNIT_SCALE  # noqa: E402
from nnilc_opt.docs_gen import record_value  # noqa: E402

_TIMING = re.compile(r"(?<![\w.])\d[\d,]*(?:\.\d+)?(?:\s*[–-]\s*\d+(?:\.\d+)?)?\s+(?:µs|ms|s|min)\b(?!\s*⁻)")
_SENTENCE_END = re.compile(r"(?<=[.;])\s+(?=[A-Z`*(\[])")
_CITES_RUN = re.compile(r"docs/report|REPORT\.md|make reproduce|nnilc-opt reproduce|docs/runs/|docs/sweep/|nnilc-opt bench")


def prose(text: str, code: bool = False) -> str:
    """The page without its fenced code blocks (blank lines instead) and, unless ``code``, with every inline
    code span replaced by ``…`` (HTML comments kept; the line count is unchanged)."""
    out, fence = [], None
    for ln in text.splitlines():
        m = _FENCE.match(ln)
        if fence is None and m:
            fence = m.group("fence")[0]
            out.append("")
            continue
        if fence is not None:
            if re.match(rf"^[ \t]*{re.escape(fence)}{{3,}}[ \t]*$", ln):
                fence = None
            out.append("")
            continue
        out.append(ln if code else re.sub(r"`[^`\n]*`", "`…`", ln))
    return "\n".join(out)


def paragraphs(text: str) -> list[tuple[int, str, str]]:
    """``(first line, text, text with its code)`` of each paragraph of the prose; a table row is one too."""
    out, cur, start = [], [], 0
    plain, raw = prose(text).splitlines(), prose(text, code=True).splitlines()

    def close():
        if cur:
            out.append((start, " ".join(plain[i].strip() for i in cur), " ".join(raw[i].strip() for i in cur)))
            cur.clear()

    for i, ln in enumerate(plain):
        if ln.lstrip().startswith("|"):
            close()
            start = i + 1
            cur.append(i)
            close()
        elif ln.strip():
            if not cur:
                start = i + 1
            cur.append(i)
        else:
            close()
    close()
    return out


def unsourced_timings(page: str, text: str) -> list[str]:
    """Timings in the sentences of the prose that cite a run (every sentence of docs/stability.md) that have
    no ``<!-- source: ... -->``."""
    bad = []
    for line, _, raw in paragraphs(text):
        for sent_raw in _SENTENCE_END.split(raw):  # a sentence (or table row) that cites a run
            if page != "docs/stability.md" and not _CITES_RUN.search(sent_raw):
                continue
            sent = re.sub(r"`[^`\n]*`", "`…`", sent_raw)
            sourced = {m.start("num") for m in _SOURCE.finditer(sent)}
            for m in _TIMING.finditer(sent):
                if m.start() not in sourced:
                    bad.append(f"{page}:{line}: {m.group()!r} in {sent[max(0, m.start() - 60):m.end() + 20]!r}")
    return bad


def source_mismatches(page: str, text: str) -> list[str]:
    """Numbers followed by ``<!-- source: FILE KEY -->`` that differ from the record."""
    bad, cache = [], {}
    for line, para, _ in paragraphs(text):
        for m in _SOURCE.finditer(para):
            f = REPO / m.group("file")
            if not f.is_file():
                bad.append(f"{page}:{line}: source {m.group('file')!r} does not exist")
                continue
            doc = cache.setdefault(f, json.loads(f.read_text(encoding="utf-8")))
            key = m.group("key")
            try:
                val = record_value(doc, key)
            except (LookupError, ValueError, TypeError) as exc:
                bad.append(f"{page}:{line}: {m.group('file')} has no number at {key!r} ({exc})")
                continue
            unit = m.group("unit")
            seconds = key.partition("*")[0].endswith("_s")  # else the record's own unit, as written
            shown = m.group("num").replace(",", "")
            want = val * _UNIT_SCALE[unit] if seconds else val
            if not abs(float(shown) - want) <= _shown_tolerance(shown):
                bad.append(f"{page}:{line}: the page says {m.group('num')} {unit or ''}, "
                           f"{m.group('file')} {key} = {want:.6g}")
    return bad


# --- collection -------------------------------------------------------------------------------

def _page_blocks(rel: str, text: str) -> list[Block]:
    return [b for b in parse_blocks(text, rel) if b.lang in RUN_LANGS or b.mark == "output"]


def _blocks_by_page() -> dict[str, list[Block]]:
    return {p.relative_to(REPO).as_posix(): _page_blocks(p.relative_to(REPO).as_posix(), p.read_text(encoding="utf-8"))
            for p in doc_pages()}


BLOCKS = _blocks_by_page()
TEXTS = {p.relative_to(REPO).as_posix(): p.read_text(encoding="utf-8") for p in doc_pages()}


def output_sources(blocks: list[Block]) -> dict[int, Block]:
    """Line of each output block -> the runnable block whose output it shows (the closest before it)."""
    out, last = {}, None
    for b in blocks:
        if b.mark == "output":
            if last is None:
                raise ValueError(f"{b.where}: an output block with no runnable block before it")
            out[b.line] = last
        elif b.lang in RUN_LANGS:
            last = b
    return out


def runs_from_root(page: str, text: str) -> bool:
    """Whether the page says its commands run from the repository root (and carries the mark)."""
    if ROOT_MARK not in text:
        return False
    if "repository root" not in prose(text.replace(ROOT_MARK, "")):
        raise ValueError(f"{page}: carries {ROOT_MARK} but its text never says 'repository root'")
    return True


def _params(kind_langs: set[str]):
    params = []
    for page, blocks in BLOCKS.items():
        mine = [b for b in blocks if b.lang in kind_langs]
        if any(not b.slow for b in mine):
            params.append(pytest.param(page, False, id=page))
        if any(b.slow for b in mine):
            params.append(pytest.param(page, True, id=f"{page}-slow", marks=pytest.mark.slow))
    return params


# --- the fresh copy ---------------------------------------------------------------------------

_SITECUSTOMIZE = '''\
# written by tests/test_docs.py: nnilc_opt's mapped sub-packages come from the copy, as the editable
# install maps them for a checkout (studies/ -> nnilc_opt.studies, examples/ -> nnilc_opt.examples)
import importlib.machinery as _m
import sys as _sys

_ROOT = {root!r}
_MAP = {{"nnilc_opt.studies", "nnilc_opt.examples"}}


class _CopyFinder:
    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname in _MAP:
            return _m.PathFinder.find_spec(fullname, [_ROOT])  # the copy's root holds studies/, examples/
        return None


_sys.meta_path.insert(0, _CopyFinder)
'''


def _tracked_files() -> list[str]:
    try:
        p = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True, timeout=60)
        files = [f for f in p.stdout.decode().split("\0") if f]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: every file but the usual droppings
        files = [p.relative_to(REPO).as_posix() for p in REPO.rglob("*") if p.is_file()
                 and not any(s in p.parts for s in (".git", ".venv", "__pycache__", "out", "results", "site"))]
    return [f for f in files if (REPO / f).is_file()]


TRACKED = _tracked_files()


def listing(root: Path) -> dict[str, tuple[int, int]]:
    """Every file below ``root`` (symbolic links not followed): path -> (size, mtime_ns)."""
    out = {}
    for d, dirs, files in os.walk(root):
        for f in files:
            p = Path(d, f)
            st = p.lstat()
            out[p.relative_to(root).as_posix()] = (st.st_size, st.st_mtime_ns)
    return out


def writes_outside_out(before: dict, after: dict) -> list[str]:
    """Paths created, changed or removed between two listings, except under ``out/``."""
    changed = {p for p in after if before.get(p) != after[p]} | (set(before) - set(after))
    return sorted(p for p in changed if not p.startswith("out/"))


@dataclasses.dataclass
class Sandbox:
    """The fresh copy (``repo``), the empty folder (``elsewhere``) and the environment of one page."""
    tmp: Path
    repo: Path
    elsewhere: Path
    env: dict
    base: dict = dataclasses.field(default_factory=dict)

    def cwd(self, page: str) -> Path:
        return self.repo if runs_from_root(page, TEXTS[page]) else self.elsewhere

    def snapshot(self) -> None:
        self.base = listing(self.repo)

    def check_writes(self, what: str) -> None:
        now = listing(self.repo)
        bad = writes_outside_out(self.base, now)
        assert not bad, (f"{what} wrote outside out/ in the repository (write into out/, which .gitignore "
                         f"covers): {bad[:10]}")
        self.base = now


def make_sandbox(tmp: Path) -> Sandbox:
    repo = tmp / "repo"
    for rel in TRACKED:
        dst = repo / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, dst)
    (tmp / "shared").mkdir()
    if DATA_DIR.is_dir():
        (tmp / "shared" / "data").symlink_to(DATA_DIR.resolve(), target_is_directory=True)
    shim = tmp / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(_SITECUSTOMIZE.format(root=str(repo)), encoding="utf-8")
    (tmp / "elsewhere").mkdir()
    env = dict(os.environ)
    env.pop("NNILC_OPT_DATA_DIR", None)
    env["MPLBACKEND"] = "Agg"
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = os.pathsep.join([str(shim), str(repo)])
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    box = Sandbox(tmp, repo, tmp / "elsewhere", env)
    box.snapshot()
    return box


def test_the_copy_is_what_runs(tmp_path):
    """In the copy, the package, its studies and examples and the data folder are the copy's."""
    box = make_sandbox(tmp_path)
    code = ("import json, nnilc_opt, nnilc_opt.studies, nnilc_opt.resources as r; print(json.dumps("
            "[nnilc_opt.__file__, list(nnilc_opt.studies.__path__), str(r._examples_dir()), str(r.data_dir())]))")
    p = subprocess.run([sys.executable, "-c", code], cwd=box.elsewhere, env=box.env, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    pkg, studies, examples, data = json.loads(p.stdout)
    assert Path(pkg).is_relative_to(box.repo / "nnilc_opt")
    assert [Path(s) for s in studies] == [box.repo / "studies"]
    assert Path(examples) == box.repo / "examples"
    assert Path(data) == tmp_path / "shared" / "data"  # the checkout's ../shared/data, found with the variable unset
    box.check_writes("importing nnilc_opt")
    (box.repo / "out").mkdir()
    (box.repo / "out" / "x.txt").write_text("ok")
    box.check_writes("a write into out/")
    (box.repo / "stray.csv").write_text("no")
    with pytest.raises(AssertionError, match=r"wrote outside out/ in the repository .*'stray.csv'"):
        box.check_writes("a stray write")


def _select(blocks: list[Block]) -> tuple[list[Block], list[str]]:
    """The Python blocks to run and the skip notes (data absent)."""
    have_data = EMPS_MAT.is_file()
    chosen, notes = [], []
    for b in blocks:
        if b.needs_data and not have_data:
            notes.append(f"{b.where}: skipped, {NO_DATA_REASON}")
            continue
        chosen.append(b)
    return chosen, notes


def _written_back(text: str, exported: dict[str, str]) -> str:
    for name, value in sorted(exported.items(), key=lambda kv: -len(kv[1])):
        if value:
            text = text.replace(value, f"${name}")
    return text


def _check_outputs(page: str, printed: dict[int, str], exported: dict[str, str]) -> list[str]:
    """Compare every output block of the page whose source block ran (``printed``: source line -> stdout)."""
    blocks = BLOCKS[page]
    srcs = output_sources(blocks)
    bad = []
    for b in blocks:
        if b.mark != "output" or srcs[b.line].line not in printed:
            continue
        diff = compare_output(b.text, _written_back(printed[srcs[b.line].line], exported))
        if diff:
            bad.append(f"{b.where}: the output shown differs from what {srcs[b.line].where} prints:\n{diff}")
    return bad


def test_no_code_block_reaches_outside_the_repository():
    bad = [b.where for page in doc_pages()
           for b in parse_blocks(page.read_text(encoding="utf-8"), page.relative_to(REPO).as_posix())
           if "../shared" in b.text or "/work/" in b.text]
    assert not bad, f"code blocks with a path outside the repository (use $NNILC_OPT_DATA_DIR): {bad}"


def test_the_collector_finds_indented_fences_marks_and_commands():
    md = ("text\n\n<!-- docs-test: slow -->\n```sh\nmake test   # set-up\nnnilc-opt bench --json \\\n"
          "  --quick\n```\n\n1. step\n\n   ```bash\n   nnilc-opt session show --session s\n   ```\n"
          "```python\nx = 1\n```\n```toml\na = 1\n```\n```console\n$ nnilc-opt check c.toml\nGO: ...\n```\n"
          "<!-- docs-test: output -->\n```text\nGO: ...\n```\n"
          "```sh\nexport NNILC_OPT_DATA_DIR=\"$(python -m nnilc_opt.resources --data-dir)\"\n```\n")
    blocks = parse_blocks(md)
    assert [(b.lang, b.mark) for b in blocks] == [("sh", "slow"), ("bash", ""), ("python", ""), ("toml", ""),
                                                  ("console", ""), ("text", "output"), ("sh", "")]
    assert shell_commands(blocks[0]) == (["nnilc-opt bench --json --quick"], ["make test   # set-up"])
    assert shell_commands(blocks[1])[0] == ["nnilc-opt session show --session s"]
    assert shell_commands(blocks[4])[0] == ["nnilc-opt check c.toml"]
    assert shell_commands(blocks[6])[0] == ['export NNILC_OPT_DATA_DIR="$(python -m nnilc_opt.resources --data-dir)"']
    assert output_sources([b for b in blocks if b.lang in RUN_LANGS or b.mark])[blocks[5].line] is blocks[4]
    with pytest.raises(AssertionError, match="neither an nnilc-opt command"):
        shell_commands(Block("p", 1, "sh", "rm -rf out"))
    with pytest.raises(ValueError, match="unknown docs-test mark"):
        parse_blocks("<!-- docs-test: fast -->\n```sh\nnnilc-opt bench\n```\n")
    with pytest.raises(ValueError, match="needs a ```text block"):
        parse_blocks("<!-- docs-test: output -->\n```sh\nnnilc-opt bench\n```\n")
    with pytest.raises(ValueError, match="no runnable block before it"):
        output_sources(parse_blocks("<!-- docs-test: output -->\n```text\nok\n```\n"))
    with pytest.raises(ValueError, match="never says 'repository root'"):
        runs_from_root("p", f"{ROOT_MARK}\n`repository root` only in code\n")
    assert runs_from_root("p", f"{ROOT_MARK}\nRun these from the repository root.\n")
    assert not runs_from_root("p", "Run these from the repository root.\n")
    assert sum(len(v) for v in BLOCKS.values()) >= 10  # the real pages are collected too


def test_output_comparison_rules():
    printed = "NO-GO: x, N = 6000; ||T|| = 0.20002 (residual 9.31e-05) at 0 Hz\n  line two [-1.5, 1.5] V"
    assert compare_output("NO-GO: x, N = 6000; ||T|| = 0.20002 (residual 9.31e-5) at 0 Hz line two [-1.5, 1.50] V",
                          printed) is None
    assert compare_output("NO-GO:   x,\n N = 6000; ||T|| = 0.20002 (residual ... ) at 0.0 Hz ...", printed) is None
    assert compare_output("NO-GO: ... at 0 Hz ... V", printed) is None
    bad = compare_output("NO-GO: x, N = 6000; ||T|| = 0.20002 (residual 9.31e-05) at 0.1997 Hz ...", printed)
    assert bad and "0.1997" in bad and "at 0 Hz" in bad
    assert compare_output("||T|| = 0.2", "||T|| = 0.20002") is not None  # no rounding of what is printed
    assert compare_output("at 0 Hz", "at 0.1997 Hz") is not None
    assert compare_output("N = 600", "N = 6000") is not None
    assert compare_output("ok", "ok and more") is not None  # the page shows all of it, or says ...
    assert _written_back("ok /data/x/emps/a.mat: 4", {"NNILC_OPT_DATA_DIR": "/data/x"}) == "ok $NNILC_OPT_DATA_DIR/emps/a.mat: 4"


def test_prose_source_rules():
    rec = {"wall_s": 112.95, "timings_s": {"a": 1.2, "b": 2.6}, "cases": [{"name": "c1", "median_s": 0.4312}]}
    assert record_value(rec, "sum:timings_s") == pytest.approx(3.8)
    assert record_value(rec, "cases[c1].median_s") == 0.4312
    f = "docs/report/metrics.json"
    good = (f"took 113 s<!-- source: {f} wall_s --> (`make reproduce`), fig10 "
            f"{round(record_value(json.loads((REPO / f).read_text()), 'timings_s.fig10'))} s<!-- source: {f} timings_s.fig10 -->\n")
    assert source_mismatches("p", good) == [] and unsourced_timings("p", good) == []
    assert source_mismatches("p", f"took 120 s<!-- source: {f} wall_s -->\n")
    assert source_mismatches("p", f"took 113 s<!-- source: {f} no_such_key -->\n")
    assert unsourced_timings("p", "`make reproduce` took 113 s.\n") == ["p:1: '113 s' in '`…` took 113 s.'"]
    assert unsourced_timings("p", "a 6 s trial, no run cited\n") == []
    assert unsourced_timings("docs/stability.md", "the check takes 0.39–0.45 s\n")


def test_docs_gen_names_its_records_and_refuses_others(capsys):
    from nnilc_opt.docs_gen import RECORDS, SourceError, fill_sources, main, record

    assert {"bench-stability", "check-cli"} <= set(RECORDS)
    for name in RECORDS:  # every record the docs cite exists, made by the command that names it
        doc = json.loads((REPO / "docs" / "runs" / f"{name}.json").read_text(encoding="utf-8"))
        assert doc["name"] == name and doc["what"] == RECORDS[name] and "load_average_1min" in doc
    with pytest.raises(KeyError, match="not one of"):
        record("bench-nothing")
    assert main(["record", "bench-nothing"]) == 2 and "record" in capsys.readouterr().err
    with pytest.raises(SourceError, match=r"'docs/runs/none.json': no such record"):
        fill_sources("1 s<!-- source: docs/runs/none.json wall_s -->")
    with pytest.raises(SourceError, match=r"'docs/report/metrics.json', key wall: no 'wall'"):
        fill_sources("1 s<!-- source: docs/report/metrics.json wall -->")


def test_sourced_numbers_are_filled_from_their_records(capsys, tmp_path):
    from nnilc_opt.docs_gen import fill_sources, main

    f = "docs/report/metrics.json"
    page = f"took 1.0 s<!-- source: {f} wall_s --> and **0 s**<!-- source: {f} timings_s.fig10 -->\n"
    rec = json.loads((REPO / f).read_text())
    assert fill_sources(page) == (f"took {rec['wall_s']:.1f} s<!-- source: {f} wall_s --> and "
                                  f"**{rec['timings_s']['fig10']:.0f} s**<!-- source: {f} timings_s.fig10 -->\n")
    assert source_mismatches("p", fill_sources(page)) == []
    for rel, text in TEXTS.items():
        assert fill_sources(text) == text, f"{rel}: `python -m nnilc_opt.docs_gen sources {rel} --write` changes it"
    g = tmp_path / "p.md"
    g.write_text(page, encoding="utf-8")
    assert main(["sources", str(g)]) == 0 and capsys.readouterr().out == fill_sources(page)


@pytest.mark.parametrize("page", list(TEXTS))
def test_numbers_in_prose_name_their_run_and_match_it(page):
    text = TEXTS[page]
    bad = unsourced_timings(page, text) + source_mismatches(page, text)
    assert not bad, "timings without their run, or differing from it (see the module docstring):\n" + "\n".join(bad)


def _run_export(box: Sandbox, cwd: Path, line: str, where: str) -> tuple[str, str]:
    name = _EXPORT.match(line).group("name")
    p = subprocess.run(["bash", "-c", f'{line}\nprintf "%s" "${{{name}}}"'], cwd=cwd, env=box.env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"{where}: {line!r} exited with {p.returncode}\nstderr: {p.stderr[-2000:]}"
    box.env[name] = p.stdout
    return name, p.stdout


@pytest.mark.parametrize("page, slow", _params(SHELL_LANGS))
def test_shell_commands_of_the_docs_run(page, slow, tmp_path):
    blocks = [b for b in BLOCKS[page] if b.lang in SHELL_LANGS and b.slow == slow]
    box = make_sandbox(tmp_path)
    cwd = box.cwd(page)
    have_data = EMPS_MAT.is_file()
    ran, notes, printed, exported = [], [], {}, {}
    for b in blocks:
        cmds, _ = shell_commands(b)
        for i, cmd in enumerate(cmds):
            if not have_data and any(m in cmd for m in DATA_MARKERS):
                # the rest of the block may use what this line writes: skipped with it
                notes.append(f"{b.where}: {cmds[i:]!r} skipped, {NO_DATA_REASON}")
                break
            t0 = time.perf_counter()
            if _EXPORT.match(cmd):
                name, value = _run_export(box, cwd, cmd, b.where)
                exported[name] = value
                ran.append(f"{time.perf_counter() - t0:6.1f} s  {cmd}  -> {name}={value!r}")
                continue
            line = (f'"{sys.executable}" -m nnilc_opt.cli' + cmd[len("nnilc-opt"):]
                    if cmd.startswith("nnilc-opt") else cmd)
            try:
                p = subprocess.run(["bash", "-c", line], cwd=cwd, env=box.env, capture_output=True, text=True,
                                   timeout=SLOW_TIMEOUT_S if slow else SHELL_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{b.where}: {cmd!r} did not finish within its timeout")
            assert p.returncode == 0, (f"{b.where}: {cmd!r} exited with {p.returncode}\n"
                                       f"stderr: {p.stderr[-2000:]}\nstdout: {p.stdout[-1000:]}")
            box.check_writes(f"{b.where}: {cmd!r}")
            printed[b.line] = p.stdout
            ran.append(f"{time.perf_counter() - t0:6.1f} s  {cmd}")
    print("\n".join(ran + notes))
    bad = _check_outputs(page, printed, exported)
    assert not bad, "\n\n".join(bad)
    if notes and not ran:
        pytest.skip("; ".join(notes))
    assert ran, f"{page}: no nnilc-opt command found in its shell blocks"


@pytest.mark.parametrize("page, slow", _params({"python"}))
def test_python_snippets_of_the_docs_run(page, slow, tmp_path):
    blocks = [b for b in BLOCKS[page] if b.lang == "python" and (slow or not b.slow)]
    chosen, notes = _select(blocks)
    if not chosen or (slow and not any(b.slow for b in chosen)):
        pytest.skip("; ".join(notes) or "nothing to run")
    script = "\n\n".join(f"# --- {b.where}\nprint({_SEPARATOR.format(b.line)!r}, flush=True)\n{b.text}"
                         for b in chosen)
    box = make_sandbox(tmp_path)
    (tmp_path / "snippets").mkdir()
    (tmp_path / "snippets" / "_docs_snippets.py").write_text(script, encoding="utf-8")
    cwd = box.cwd(page)
    t0 = time.perf_counter()
    timeout = SLOW_TIMEOUT_S if slow else PYTHON_TIMEOUT_S
    try:
        p = subprocess.run([sys.executable, "-u", str(tmp_path / "snippets" / "_docs_snippets.py")], cwd=cwd,
                           env=box.env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{page}: the page's Python blocks did not finish within {timeout} s")
    assert p.returncode == 0, (f"{page}: Python blocks {[b.line for b in chosen]} failed\n"
                               f"stderr: {p.stderr[-3000:]}\nstdout: {p.stdout[-1000:]}")
    box.check_writes(f"{page}: the Python blocks {[b.line for b in chosen]}")
    parts = _SEPARATOR_RE.split(p.stdout)
    printed = {int(parts[i]): parts[i + 1] for i in range(1, len(parts) - 1, 2)}
    bad = _check_outputs(page, printed, {})
    assert not bad, "\n\n".join(bad)
    print(f"{time.perf_counter() - t0:.1f} s, blocks at lines {[b.line for b in chosen]}")
    print("\n".join(notes))


def test_an_unset_data_dir_is_named_when_a_data_path_is_missing(monkeypatch):
    """``"$NNILC_OPT_DATA_DIR/emps/DATA_EMPS.mat"`` with the variable unset: the error says so."""
    from nnilc_opt.errors import LogFormatError
    from nnilc_opt.io import import_mat
    from nnilc_opt.io.load import load_log
    from nnilc_opt.resources import data_dir, missing_data_hint

    monkeypatch.delenv("NNILC_OPT_DATA_DIR", raising=False)
    for read in (lambda p: load_log(p, map=REPO / "examples" / "emps_map.toml"),
                 lambda p: import_mat(p, map=REPO / "examples" / "emps_map.toml")):
        with pytest.raises(LogFormatError, match=r"'/emps/DATA_EMPS.mat'.*does not exist.*NNILC_OPT_DATA_DIR is not "
                                                 r"set.*" + re.escape(repr(str(data_dir())))):
            read("/emps/DATA_EMPS.mat")
    assert missing_data_hint("out/x.h5") == ""            # relative: meant as written
    assert missing_data_hint(str(REPO / "no.h5")) == ""   # its first folder exists: meant as written
    monkeypatch.setenv("NNILC_OPT_DATA_DIR", str(REPO))
    assert missing_data_hint("/emps/DATA_EMPS.mat") == ""  # set: the path is what the user meant


def test_resources_prints_the_data_dir(monkeypatch, capsys):
    from nnilc_opt import resources

    monkeypatch.setenv("NNILC_OPT_DATA_DIR", "/some/data")
    assert resources._main(["--data-dir"]) == 0 and capsys.readouterr().out == "/some/data\n"
    monkeypatch.delenv("NNILC_OPT_DATA_DIR")
    monkeypatch.setattr(resources, "checkout_root", lambda: None)
    assert resources._main(["--data-dir"]) == 1
    err = capsys.readouterr()
    assert err.out == "" and "NNILC_OPT_DATA_DIR is not set" in err.err


def test_install_page_lists_the_extras_of_the_package_and_the_makefile():
    import tomllib

    extras = set(tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
                 ["optional-dependencies"])
    page = TEXTS["docs/install.md"]
    table = set(re.findall(r"^\| `(\w+)` \|", page, flags=re.M))
    assert table == extras, f"docs/install.md's extras table {sorted(table)} != pyproject.toml's {sorted(extras)}"
    make = re.search(r'pip install --quiet -e "\.\[([\w,]+)\]"', (REPO / "Makefile").read_text()).group(1)
    assert f'pip install -e ".[{make}]"' in page, f"docs/install.md does not say what make installs: .[{make}]"


def test_simulate_help_names_what_it_accepts_and_its_defaults():
    from nnilc_opt.cli import build_parser
    from nnilc_opt.friction import FRICTION_PRESETS
    from nnilc_opt.signals import REFERENCE_FORMS, Reference

    sim = build_parser()._subparsers._group_actions[0].choices["simulate"]
    acts = {a.dest: a for a in sim._actions}
    ref_help, fr_help = acts["reference"].help, acts["friction"].help
    for form in REFERENCE_FORMS:
        kind = form.split(":", 1)[0]
        example = {"multisine": "multisine:1:2,3:4", "p2p": "p2p:10:0.5:0.5", "csv": None}.get(kind, f"{kind}:0.5:20")
        accepted = example is not None
        if accepted:
            Reference.parse(example)  # what simulate parses its --reference with
        assert (f"`{form}`" in ref_help) == accepted, f"simulate --reference help and {form!r}: {ref_help!r}"
    assert all(f"`{k}`" in fr_help for k in FRICTION_PRESETS), fr_help
    assert acts["friction"].default is None and "(default: " in fr_help, "--friction: say what no value means"


def test_no_library_docstring_points_outside_the_repository_or_at_a_commit():
    bad = []
    for f in sorted((REPO / "nnilc_opt").rglob("*.py")):
        for n, ln in enumerate(f.read_text(encoding="utf-8").splitlines(), 1):
            if "../shared/STYLE" in ln or re.search(r"\b(at|commit) [0-9a-f]{7,40}\b", ln):
                bad.append(f"{f.relative_to(REPO)}:{n}: {ln.strip()}")
    assert not bad, "docstrings that point to a file outside the repository or to a commit:\n" + "\n".join(bad)


# --- the CLI reference ------------------------------------------------------------------------

def test_cli_reference_page_matches_the_parser():
    from nnilc_opt.docs_gen import cli_reference

    page = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    assert page == cli_reference(), ("docs/cli.md differs from the parser: regenerate it with "
                                     "`python -m nnilc_opt.docs_gen cli > docs/cli.md`")


def test_every_cli_argument_is_described_and_no_description_is_stale():
    from nnilc_opt.docs_gen import iter_commands, stale_extra_help, undocumented_arguments

    commands = [" ".join(p) for p, _, _ in iter_commands()]
    assert "session init" in commands and "log convert" in commands  # nested sub-commands are walked
    assert undocumented_arguments() == [], "add help= to the parser (or an EXTRA_HELP entry in nnilc_opt.docs_gen)"
    assert stale_extra_help() == [], "EXTRA_HELP names arguments that are gone or now have their own help text"


def test_cli_reference_lists_every_option_of_the_parser():
    import argparse

    from nnilc_opt.docs_gen import cli_reference, iter_commands

    page = cli_reference()
    for path, _, parser in iter_commands():
        section = page.split(f"## `nnilc-opt {' '.join(path)}`\n", 1)[1].split("\n## ", 1)[0]
        for a in parser._actions:
            if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            for flag in a.option_strings or [a.metavar or a.dest]:
                assert f"`{flag}" in section, f"nnilc-opt {' '.join(path)}: {flag} missing from its section"


def test_docs_gen_command_line(capsys):
    from nnilc_opt.docs_gen import cli_reference, main

    assert main(["cli"]) == 0
    assert capsys.readouterr().out == cli_reference()
    assert main([]) == 2 and "usage" in capsys.readouterr().err


def test_readme_documentation_line_links_the_cli_reference():
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    doc_line = readme.split("Documentation:", 1)[1].split("\n\n", 1)[0]
    assert "(docs/cli.md)" in doc_line


# --- docs/api.md's docstring claim ----------------------------------------------------------------

def _public_objects():
    """Every class and function named in the ``__all__`` of an nnilc_opt module (studies excluded)."""
    import nnilc_opt

    seen = {}
    for info in pkgutil.walk_packages(nnilc_opt.__path__, "nnilc_opt."):
        if info.name.startswith(("nnilc_opt.studies", "nnilc_opt.examples")):
            continue
        mod = importlib.import_module(info.name)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name, None)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                seen.setdefault(f"{obj.__module__}.{obj.__qualname__}", obj)
    return seen


def test_api_docstring_claim_holds():
    """docs/api.md lists the public names without a docstring; no other public name may lack one."""
    text = (REPO / "docs" / "api.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"`(nnilc_opt\.[\w.]+)`", text.split("<!-- no-docstring -->", 1)[1]
                            .split("<!-- /no-docstring -->", 1)[0]))
    objs = _public_objects()
    assert len(objs) > 150
    missing = {k for k, o in objs.items() if not (o.__doc__ or "").strip()}
    assert missing <= listed, f"public names without a docstring, not listed in docs/api.md: {sorted(missing - listed)}"


def test_api_module_table_names_exist():
    """Every name in the module table of docs/api.md is an attribute (or sub-module) of its module."""
    missing, rows = [], 0
    for line in (REPO / "docs" / "api.md").read_text(encoding="utf-8").splitlines():
        if not line.startswith("| `nnilc_opt"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        mods = re.findall(r"`(nnilc_opt[\w.]*)`", cells[0])
        for m in mods:
            importlib.import_module(m)
        if len(mods) != 1:
            continue
        rows += 1
        mod = importlib.import_module(mods[0])
        for name in re.findall(r"`([A-Za-z_]\w*)`", cells[1]):
            if not hasattr(mod, name):
                try:
                    importlib.import_module(f"{mods[0]}.{name}")
                except ImportError:
                    missing.append(f"{mods[0]}.{name}")
    assert rows >= 15 and not missing, f"docs/api.md names that do not exist: {missing}"


# --- every configuration key is documented in docs/config.md --------------------------------------

def _config_keys() -> set[str]:
    """Every key the configuration parser accepts: its key sets and the literal sets given to ``_take``."""
    import ast

    import nnilc_opt.nn.workflow as nnw
    from nnilc_opt.config.docs import schema_tables

    keys: set[str] = {n for t in schema_tables() for n in t.all_names()}
    for mod in (nnw,):
        for name, val in vars(mod).items():
            if name.endswith(("_KEYS", "_SETTINGS")) and isinstance(val, (set, frozenset)):
                keys |= {k for k in val if isinstance(k, str)}
            elif name.endswith("_KEYS") and isinstance(val, dict):
                keys |= set(val) | {k for v in val.values() for k in v}
        tree = ast.parse(Path(mod.__file__).read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and getattr(node.func, "id", "") == "_take" and len(node.args) == 3):
                continue
            arg = node.args[2]
            if isinstance(arg, ast.Set):  # _take(spec, where, {"a", "b"})
                keys |= {e.value for e in arg.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
            elif (isinstance(arg, ast.Call) and getattr(arg.func, "id", "") == "set" and arg.args
                  and isinstance(arg.args[0], ast.Name) and isinstance(vars(mod).get(arg.args[0].id), dict)):
                keys |= set(vars(mod)[arg.args[0].id])  # _take(spec, where, set(_MODULE_TABLE))
    return keys


def test_every_config_key_is_documented():
    text = (REPO / "docs" / "config.md").read_text(encoding="utf-8")
    code = "\n".join(re.findall(r"`([^`\n]+)`", text)) + "\n" + "\n".join(b.text for b in parse_blocks(text))
    keys = _config_keys()
    assert {"rig", "task", "law", "variants", "stability", "seeding", "description", "name",
            "on_reference_change", "uncertainty"} <= keys  # the parser's key sets were found
    missing = sorted(k for k in keys if not re.search(rf"(?<![\w-]){re.escape(k)}(?![\w-])", code))
    assert not missing, f"configuration keys accepted by nnilc_opt.config but not named in docs/config.md: {missing}"


# --- docs/config.md's key tables are generated from the schema -------------------------------------

def test_config_reference_tables_match_the_schema():
    from nnilc_opt.config.docs import drifted_tables, generated_tables

    page = (REPO / "docs" / "config.md").read_text(encoding="utf-8")
    marked = re.findall(r"<!-- generated: ([\w.-]+) -->", page)
    assert {"top", "rig", "task", "filter", "laws", "q", "variants", "nn", "seeding", "stability"} <= set(marked), marked
    assert set(marked) <= set(generated_tables()), marked
    assert drifted_tables(page) == [], ("docs/config.md's key tables differ from nnilc_opt.config.tables: regenerate "
                                        "them with `python -m nnilc_opt.docs_gen config docs/config.md --write`")


def test_config_drift_is_caught(capsys, tmp_path):
    from nnilc_opt.config.docs import drifted_tables
    from nnilc_opt.docs_gen import config_reference, main

    page = (REPO / "docs" / "config.md").read_text(encoding="utf-8")
    edited = page.replace("| `trials` | integer in [1, 10000] | 20 |", "| `trials` | integer in [1, 100] | 20 |", 1)
    assert edited != page and drifted_tables(edited) == ["task"]
    assert config_reference(edited) == page  # regenerating restores the schema's table, and only it
    f = tmp_path / "config.md"
    f.write_text(edited, encoding="utf-8")
    assert main(["config", str(f)]) == 0 and capsys.readouterr().out == page
    assert main(["config", str(f), "--write"]) == 0 and f.read_text(encoding="utf-8") == page
