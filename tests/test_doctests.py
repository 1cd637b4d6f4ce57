"""The doctests of every module of ``nnilc_opt`` (and of ``nnilc_opt.studies``) run in CI.

Collection: the package folders are walked with :func:`pkgutil.iter_modules` (the walk of
:func:`pkgutil.walk_packages`, without importing a module to find the next), private modules
included (their examples are documentation too). Each module is one test: it is imported, its
examples are found by :class:`doctest.DocTestFinder` (only objects defined in that module, so a
re-exported object is tested once, at home) and run by :class:`doctest.DocTestRunner` with
``ELLIPSIS`` and ``NORMALIZE_WHITESPACE``. A module that fails to import fails its test, except for a
missing optional extra (:class:`~nnilc_opt.errors.MissingExtraError`, e.g. torch), which skips it.

The ``>>>`` examples of ``README.md`` and ``docs/*.md`` run too (``tests/test_docs.py`` runs the
fenced ``python`` / ``sh`` blocks; this test covers interactive examples written outside them).
"""

from __future__ import annotations

import doctest
import importlib
import io
import pkgutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def walk(folder: Path, prefix: str) -> list[str]:
    """Dotted names of every module and package under ``folder`` (sorted, depth first)."""
    names = [prefix]
    for info in sorted(pkgutil.iter_modules([str(folder)]), key=lambda i: i.name):
        if info.name == "__main__":
            continue
        name = f"{prefix}.{info.name}"
        names += walk(folder / info.name, name) if info.ispkg else [name]
    return names


MODULES = walk(REPO / "nnilc_opt", "nnilc_opt") + walk(REPO / "studies", "nnilc_opt.studies")[1:]
PAGES = [REPO / "README.md"] + sorted((REPO / "docs").glob("*.md"))


def run_doctests(tests: list[doctest.DocTest]) -> tuple[int, int, str]:
    """(examples run, failures, report) of ``tests``; each test gets its own copy of the globals."""
    out = io.StringIO()
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    for test in tests:
        runner.run(test, out=out.write, clear_globs=True)
    result = runner.summarize(verbose=False)
    return result.attempted, result.failed, out.getvalue()


def module_doctests(name: str) -> list[doctest.DocTest]:
    from nnilc_opt.errors import MissingExtraError

    try:
        module = importlib.import_module(name)
    except MissingExtraError as exc:
        pytest.skip(f"{name}: {exc}")
    return [t for t in doctest.DocTestFinder(exclude_empty=True).find(module) if t.examples]


def test_the_walk_finds_the_package_layout():
    """Sub-packages and their modules are collected, private ones too; the studies as well."""
    assert "nnilc_opt.laws" in MODULES and "nnilc_opt.laws.norm_optimal" in MODULES
    assert "nnilc_opt.benchmarks" in MODULES
    assert any(m.startswith("nnilc_opt.studies.") for m in MODULES)
    assert len(MODULES) == len(set(MODULES))


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name):
    tests = module_doctests(name)
    attempted, failed, report = run_doctests(tests)
    assert failed == 0, f"{failed} of {attempted} doctest examples of {name} failed:\n{report}"


def test_the_package_has_doctests_and_the_runner_sees_them():
    """Guards the collection against finding nothing: 19 examples in 5 modules at the time of writing."""
    from nnilc_opt.errors import MissingExtraError

    total, modules = 0, 0
    for name in MODULES:
        try:
            module = importlib.import_module(name)
        except MissingExtraError:
            continue
        found = [t for t in doctest.DocTestFinder(exclude_empty=True).find(module) if t.examples]
        total += sum(len(t.examples) for t in found)
        modules += bool(found)
    assert total >= 15 and modules >= 4, (total, modules)


def test_a_wrong_example_fails():
    """The runner used above reports a wrong expected output (the test can fail)."""
    parser = doctest.DocTestParser()
    good = parser.get_doctest(">>> 1 + 1\n2\n", {}, "good", "good.py", 0)
    bad = parser.get_doctest(">>> 1 + 1\n3\n", {}, "bad", "bad.py", 0)
    assert run_doctests([good])[:2] == (1, 0)
    attempted, failed, report = run_doctests([bad])
    assert (attempted, failed) == (1, 1) and "Expected:\n    3\nGot:\n    2" in report


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_markdown_interactive_examples(page):
    text = page.read_text(encoding="utf-8")
    test = doctest.DocTestParser().get_doctest(text, {"__name__": "__main__"}, page.name, str(page), 0)
    attempted, failed, report = run_doctests([test] if test.examples else [])
    assert failed == 0, f"{failed} of {attempted} `>>>` examples of {page.name} failed:\n{report}"
