"""The ``ci`` Hypothesis profile (tests/conftest.py) makes property tests deterministic."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst

ROOT = Path(__file__).resolve().parents[1]


def _draws() -> list[tuple[int, int, int, int]]:
    """The examples one property test function draws under the ``ci`` profile."""
    seen: list[tuple[int, int, int, int]] = []

    @settings(settings.get_profile("ci"), max_examples=15)
    @given(seed=hst.integers(0, 10_000), n=hst.integers(2, 4), c=hst.integers(1, 2), N=hst.integers(20, 60))
    def prop(seed, n, c, N):
        seen.append((seed, n, c, N))

    prop()
    return seen


def test_ci_profile_draws_identical_examples_twice():
    a, b = _draws(), _draws()
    assert len(a) >= 10
    assert a == b
    assert len(set(a)) > 1  # not one example repeated: the draws do explore


def test_ci_profile_settings():
    ci = settings.get_profile("ci")
    assert ci.derandomize is True and ci.database is None and ci.print_blob is True and ci.deadline is None
    dev = settings.get_profile("dev")
    assert dev.derandomize is False


def _run_property_tests() -> dict[str, str]:
    env = {**os.environ, "CI": "true"}
    env.pop("NNILC_HYPOTHESIS_PROFILE", None)
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:randomly", "-p", "no:cacheprovider",
                          "tests/test_qp.py", "tests/test_laws.py", "-k", "property or never_increases or converges_in_one",
                          "--hypothesis-show-statistics"],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    outcomes = {}
    for line in out.stdout.splitlines():
        for word in ("PASSED", "FAILED", "ERROR"):
            if line.startswith(word + " "):
                outcomes[line.split()[1]] = word
    assert outcomes, out.stdout[-2000:] + out.stderr[-2000:]
    return outcomes


@pytest.mark.slow
def test_property_tests_give_the_same_result_twice_under_ci():
    assert _run_property_tests() == _run_property_tests()
