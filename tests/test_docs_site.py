"""The documentation site builds with ``mkdocs build --strict`` (offline) and reads as intended.

One build into a temporary folder (about 10 s on 2 cores) is shared by the checks: every public
module has its API page generated from its docstrings (``docs/_hooks/api_pages.py``), no reST
markup survives in them (``docs/_hooks/griffe_rst.py``: ``.. math::`` and ``:math:`` become
MathJax, ``:class:`` / ``:func:`` links), the report's figures are in the site, the pages the nav
names exist. The reST rewrite is also checked on its own, on small texts with known answers.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None,
                                reason="needs the docs extra: pip install -e '.[docs]'")


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-f",
                           str(REPO / "mkdocs.yml"), "-d", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    return out


def test_strict_build_writes_the_home_page(site):
    home = (site / "index.html").read_text()
    assert "iterative learning control" in home.lower()


def test_every_public_module_has_an_api_page(site):
    hook = _load(REPO / "docs" / "_hooks" / "api_pages.py", "api_pages_under_test")
    entries = hook.public_modules()
    names = {e.name for e in entries}
    assert {"nnilc_opt", "nnilc_opt.laws", "nnilc_opt.signals"} <= names
    assert not any(part.startswith("_") for n in names for part in n.split("."))
    missing = [e.name for e in entries
               if not (site / e.uri.removesuffix(".md").removesuffix("/index")).joinpath("index.html").is_file()]
    assert not missing, f"no API page for {missing}"
    # the page holds the module's rendered docstring, not just a title
    page = (site / "api" / "nnilc_opt" / "lifted" / "index.html").read_text()
    assert "ToeplitzOperator" in page and 'class="doc doc-object doc-class"' in page


def test_no_rest_markup_survives_in_the_api_pages(site):
    leftovers = {}
    for page in (site / "api" / "nnilc_opt").rglob("index.html"):
        text = page.read_text()
        found = re.findall(r":(?:math|class|func|meth|attr|mod|data|exc):`|\.\. (?:math|code-block)::", text)
        if found:
            leftovers[str(page.relative_to(site))] = sorted(set(found))
    assert not leftovers, leftovers
    lifted = (site / "api" / "nnilc_opt" / "lifted" / "index.html").read_text()
    assert '<div class="arithmatex">' in lifted and '<span class="arithmatex">' in lifted
    # a :class: role became a link to the class's anchor
    assert 'href="../signals/#nnilc_opt.signals.' in (site / "api" / "nnilc_opt" / "loop" / "index.html").read_text() \
        or 'class="autorefs autorefs-internal"' in lifted


def test_report_and_its_figures_are_in_the_site(site):
    report = REPO / "docs" / "report" / "REPORT.md"
    figures = set(re.findall(r"\]\(([\w.-]+\.png)\)", report.read_text()))
    assert figures, "REPORT.md names no figure"
    missing = [f for f in figures if not (site / "report" / f).is_file()]
    assert not missing
    assert (site / "report" / "REPORT" / "index.html").is_file()


def test_the_build_references_no_fetched_asset_but_mathjax(site):
    """The HTML loads scripts from the site itself; only MathJax comes from a CDN (for readers)."""
    html = (site / "index.html").read_text()
    external = set(re.findall(r'<script src="(https?://[^"]+)"', html))
    assert external == {"https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js"}
    assert "fonts.googleapis.com" not in html


# --- the reST rewrite on its own -------------------------------------------------------------------

@pytest.fixture(scope="module")
def rst():
    return _load(REPO / "docs" / "_hooks" / "griffe_rst.py", "griffe_rst_under_test")


def test_math_directive_becomes_one_block_per_equation(rst):
    text = "Intro.\n\n.. math::\n\n    a = b\n\n    c = d\n\nAfter :math:`x_k` and :math:`y\n= 1`."
    out = rst.rewrite(text)
    assert out.count("$$") == 4 and ".. math::" not in out
    assert "$$\na = b\n$$" in out and "$$\nc = d\n$$" in out
    assert r"After \(x_k\) and \(y" + "\n= 1\\)." in out


def test_math_directive_keeps_its_indentation_inside_a_section(rst):
    text = "x : float\n    The value,\n\n    .. math::\n       :nowrap:\n\n       x = 1\n\n    done."
    out = rst.rewrite(text)
    assert "    $$\n    x = 1\n    $$" in out and ":nowrap:" not in out and "    done." in out


def test_roles_become_optional_autorefs(rst):
    out = rst.rewrite(":class:`~nnilc_opt.signals.Trial` :func:`run <nnilc_opt.loop.run_campaign>` :meth:`x.y`",
                      resolve=lambda t: "full." + t)
    assert '<autoref identifier="full.nnilc_opt.signals.Trial" optional><code>Trial</code></autoref>' in out
    assert '<autoref identifier="full.nnilc_opt.loop.run_campaign" optional><code>run</code></autoref>' in out
    assert '<code>x.y()</code>' in out


def test_code_and_examples_are_left_alone(rst):
    text = ">>> f(':math:`x`')\n'ok'\n\n```python\n:class:`A`\n```\n"
    assert rst.rewrite(text) == text


def test_literal_block_and_code_block_become_fences(rst):
    out = rst.rewrite("Run this::\n\n    nnilc-opt run x\n\nand\n\n.. code-block:: toml\n\n    [law]\n")
    assert "Run this:\n\n```text\nnnilc-opt run x\n```" in out
    assert "```toml\n[law]\n```" in out


def test_multi_name_parameter_entries_are_split(rst):
    text = "Summary.\n\nParameters\n----------\nwe, wdu : float\n    Weights.\nmethod : str\n    How.\n\nNotes\n-----\na, b : not a parameter\n"
    out = rst.rewrite(text)
    assert "we : float\n    Weights.\nwdu : float\n    Weights.\nmethod : str" in out
    assert "a, b : not a parameter" in out


def test_each_name_shows_its_own_default(site):
    """ConstrainedNormOptimalILC documents ``we, wdu, wu : float``; their defaults differ (1, 1e-4, 0)."""
    page = (site / "api" / "nnilc_opt" / "laws" / "constrained" / "index.html").read_text()
    section = page[page.index('id="nnilc_opt.laws.constrained.ConstrainedNormOptimalILC"'):]
    rows = re.findall(r"<td>\s*<code>(we|wdu|wu)</code>\s*</td>.*?<td>\s*<code>([^<]+)</code>\s*</td>\s*</tr>",
                      section, flags=re.DOTALL)
    assert dict(rows[:3]) == {"we": "1.0", "wdu": "0.0001", "wu": "0.0"}, rows[:3]


def test_citations_become_a_list(rst):
    text = "See Kalman [2]_.\n\nReferences\n----------\n.. [1] Paper, Sec. II-C.\n.. [2] R. E. Kalman, \"A new approach\",\n   1960.\n"
    out = rst.rewrite(text)
    assert "See Kalman [2]." in out
    assert "- **[1]** Paper, Sec. II-C.\n- **[2]** R. E. Kalman, \"A new approach\",\n   1960." in out
