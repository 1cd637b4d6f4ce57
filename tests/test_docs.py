"""Docs that run: every shell command and Python snippet of README.md and docs/*.md is executed.

What is collected. Every fenced code block of ``README.md`` and ``docs/*.md`` (not ``docs/report/``)
whose info string is ``sh``, ``bash``, ``console`` or ``python``; other fences (``toml``, plain
text, output listings) are not run.

What runs, by rule:

* **Shell blocks.** Each line that starts with ``nnilc-opt`` (``$ nnilc-opt`` in a ``console``
  block; a trailing ``\\`` continues a line; a trailing ``# comment`` is kept, the shell ignores it)
  is run by ``bash -c`` with ``nnilc-opt`` replaced by ``<this python> -m nnilc_opt.cli`` and the
  test's Python first on ``PATH`` (so a ``python`` inside ``$(...)`` is the test's too). All lines of
  one page run in page order in one temporary folder that holds a copy of the repository's
  ``examples/`` (so ``session init`` → ``session emulate-trial`` → ``session next`` chain), each must
  exit with status 0 within its timeout. Every other line is **skipped by rule**: ``make``, ``pip``,
  ``python -m venv`` / ``build`` and activation lines set up the environment this test already
  runs in, and ``export NNILC_OPT_DATA_DIR=...`` is replaced by the test's own data folder.
* **Python blocks.** The blocks of one page are concatenated in order (a later block may use the
  names of an earlier one) and run as one script in a subprocess, in the same kind of temporary
  folder, with a timeout.
* **Data that cannot ship.** The measured EMPS logs are under the benchmark authors' licence. They
  are found in ``$NNILC_OPT_DATA_DIR`` (default ``<repo>/../shared/data``, as
  ``nnilc_opt.resources.data_dir``), which the test exports to every command. A Python block or a
  shell line that names ``NNILC_OPT_DATA_DIR``, ``data_file(`` or ``DATA_EMPS`` needs them; when
  ``$NNILC_OPT_DATA_DIR/emps/DATA_EMPS.mat`` is absent such a Python block, or such a shell line and
  the rest of its block, is left out and reported as skipped with that reason (the rest of the page
  still runs; so a page puts its data lines last in a block). No code block may contain a
  ``../shared`` path.
* **Heavy blocks.** A block preceded by the HTML comment ``<!-- docs-test: slow -->`` runs only
  under the ``slow`` marker (``pytest -m slow``); ``-m "not slow"`` (CI) runs the rest. A slow
  shell block must be self-contained; a slow Python block runs after the page's other blocks.

Also here: ``docs/cli.md`` is exactly what ``python -m nnilc_opt.docs_gen cli`` writes for the
current parser, every CLI argument has a description, README links the page; and the docstring
claim of ``docs/api.md`` holds.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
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
                 ". venv/bin/activate", "source ", "export NNILC_OPT_DATA_DIR=")


def doc_pages() -> list[Path]:
    """README.md and docs/*.md (docs/report/ is generated output, not documentation to run)."""
    return [REPO / "README.md"] + sorted((REPO / "docs").glob("*.md"))


@dataclasses.dataclass(frozen=True)
class Block:
    page: str        # path relative to the repository
    line: int        # 1-based line of the opening fence
    lang: str
    text: str
    slow: bool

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

    The block's indentation is removed; ``slow`` is set by a ``<!-- docs-test: slow -->`` comment
    on the closest non-blank line before the opening fence.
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
        if mark and mark.group("what") != "slow":
            raise ValueError(f"{page}:{k + 1}: unknown docs-test mark {mark.group('what')!r} (expected 'slow')")
        out.append(Block(page, i + 1, lang, "\n".join(body), bool(mark)))
        i = j + 1
    return out


def shell_commands(block: Block) -> tuple[list[str], list[str]]:
    """``(commands to run, lines skipped by rule)`` of a shell block."""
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
        if stripped.startswith("nnilc-opt ") or stripped == "nnilc-opt":
            run.append(stripped)
        elif stripped.startswith(SKIP_PREFIXES):
            skipped.append(stripped)
        else:
            raise AssertionError(f"{block.where}: shell line is neither an nnilc-opt command nor a set-up line "
                                 f"skipped by rule (make/pip/venv/build/export NNILC_OPT_DATA_DIR): {stripped!r}")
    return run, skipped


def _blocks_by_page() -> dict[str, list[Block]]:
    out = {}
    for p in doc_pages():
        rel = p.relative_to(REPO).as_posix()
        out[rel] = [b for b in parse_blocks(p.read_text(encoding="utf-8"), rel) if b.lang in RUN_LANGS]
    return out


BLOCKS = _blocks_by_page()


def _params(kind_langs: set[str]):
    params = []
    for page, blocks in BLOCKS.items():
        mine = [b for b in blocks if b.lang in kind_langs]
        if any(not b.slow for b in mine):
            params.append(pytest.param(page, False, id=page))
        if any(b.slow for b in mine):
            params.append(pytest.param(page, True, id=f"{page}-slow", marks=pytest.mark.slow))
    return params


def _workdir(tmp_path: Path) -> Path:
    shutil.copytree(REPO / "examples", tmp_path / "examples")
    return tmp_path


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["NNILC_OPT_DATA_DIR"] = str(DATA_DIR)
    env["MPLBACKEND"] = "Agg"
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env.pop("PYTHONPATH", None)
    return env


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


def test_no_code_block_reaches_outside_the_repository():
    bad = [b.where for page in doc_pages()
           for b in parse_blocks(page.read_text(encoding="utf-8"), page.relative_to(REPO).as_posix())
           if "../shared" in b.text or "/work/" in b.text]
    assert not bad, f"code blocks with a path outside the repository (use $NNILC_OPT_DATA_DIR): {bad}"


def test_the_collector_finds_indented_fences_marks_and_commands():
    md = ("text\n\n<!-- docs-test: slow -->\n```sh\nmake test   # set-up\nnnilc-opt bench --json \\\n"
          "  --quick\n```\n\n1. step\n\n   ```bash\n   nnilc-opt session show --session s\n   ```\n"
          "```python\nx = 1\n```\n```toml\na = 1\n```\n```console\n$ nnilc-opt check c.toml\nGO: ...\n```\n")
    blocks = parse_blocks(md)
    assert [(b.lang, b.slow) for b in blocks] == [("sh", True), ("bash", False), ("python", False),
                                                  ("toml", False), ("console", False)]
    assert shell_commands(blocks[0]) == (["nnilc-opt bench --json --quick"], ["make test   # set-up"])
    assert shell_commands(blocks[1])[0] == ["nnilc-opt session show --session s"]
    assert shell_commands(blocks[4])[0] == ["nnilc-opt check c.toml"]
    with pytest.raises(AssertionError, match="neither an nnilc-opt command"):
        shell_commands(Block("p", 1, "sh", "rm -rf out", False))
    with pytest.raises(ValueError, match="unknown docs-test mark"):
        parse_blocks("<!-- docs-test: fast -->\n```sh\nnnilc-opt bench\n```\n")
    assert sum(len(v) for v in BLOCKS.values()) >= 10  # the real pages are collected too


@pytest.mark.parametrize("page, slow", _params(SHELL_LANGS))
def test_shell_commands_of_the_docs_run(page, slow, tmp_path):
    blocks = [b for b in BLOCKS[page] if b.lang in SHELL_LANGS and b.slow == slow]
    cwd, env = _workdir(tmp_path), _env()
    have_data = EMPS_MAT.is_file()
    ran, notes = [], []
    for b in blocks:
        cmds, _ = shell_commands(b)
        for i, cmd in enumerate(cmds):
            if not have_data and any(m in cmd for m in DATA_MARKERS):
                # the rest of the block may use what this line writes: skipped with it
                notes.append(f"{b.where}: {cmds[i:]!r} skipped, {NO_DATA_REASON}")
                break
            line = f'"{sys.executable}" -m nnilc_opt.cli' + cmd[len("nnilc-opt"):]
            t0 = time.perf_counter()
            try:
                p = subprocess.run(["bash", "-c", line], cwd=cwd, env=env, capture_output=True, text=True,
                                   timeout=SLOW_TIMEOUT_S if slow else SHELL_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{b.where}: {cmd!r} did not finish within its timeout")
            assert p.returncode == 0, (f"{b.where}: {cmd!r} exited with {p.returncode}\n"
                                       f"stderr: {p.stderr[-2000:]}\nstdout: {p.stdout[-1000:]}")
            ran.append(f"{time.perf_counter() - t0:6.1f} s  {cmd}")
    print("\n".join(ran + notes))
    if notes and not ran:
        pytest.skip("; ".join(notes))
    assert ran, f"{page}: no nnilc-opt command found in its shell blocks"


@pytest.mark.parametrize("page, slow", _params({"python"}))
def test_python_snippets_of_the_docs_run(page, slow, tmp_path):
    blocks = [b for b in BLOCKS[page] if b.lang == "python" and (slow or not b.slow)]
    chosen, notes = _select(blocks)
    if not chosen or (slow and not any(b.slow for b in chosen)):
        pytest.skip("; ".join(notes) or "nothing to run")
    script = "\n\n".join(f"# --- {b.where}\n{b.text}" for b in chosen)
    (tmp_path / "_docs_snippets.py").write_text(script, encoding="utf-8")
    cwd = _workdir(tmp_path)
    t0 = time.perf_counter()
    timeout = SLOW_TIMEOUT_S if slow else PYTHON_TIMEOUT_S
    try:
        p = subprocess.run([sys.executable, "_docs_snippets.py"], cwd=cwd, env=_env(), capture_output=True,
                           text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{page}: the page's Python blocks did not finish within {timeout} s")
    assert p.returncode == 0, (f"{page}: Python blocks {[b.line for b in chosen]} failed\n"
                               f"stderr: {p.stderr[-3000:]}\nstdout: {p.stdout[-1000:]}")
    print(f"{time.perf_counter() - t0:.1f} s, blocks at lines {[b.line for b in chosen]}")
    print("\n".join(notes))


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
