"""Hypothesis profiles for the whole suite.

``ci``  -- ``derandomize=True``: every property test draws the same examples on every
           run (the random stream is seeded from a hash of the test function, Hypothesis'
           documented deterministic mode), so a CI run is reproducible and a failure seen in
           CI is seen again locally with ``NNILC_HYPOTHESIS_PROFILE=ci``.  ``database=None``:
           a stored example database would replay earlier failures first and make the
           second run differ from the first; derandomization alone already makes the run
           deterministic, and known regressions are pinned as explicit ``@example`` rows
           in the tests.  ``print_blob=True`` prints the reproduction blob of a failure;
           ``deadline=None`` and the ``too_slow`` health check off, because both depend on wall
           time (machine load), which would make the outcome nondeterministic.
``dev`` -- Hypothesis' random exploration (new examples every run, local database),
           ``deadline=None`` for the same reason.

``ci`` is loaded when ``CI`` is set (CI runs with ``CI=true``) or when
``NNILC_HYPOTHESIS_PROFILE=ci``; otherwise ``dev``.  Profiles are loaded here, before
the test modules are imported, so that ``settings(...)`` objects built at import time in
the test modules inherit ``derandomize`` and ``database`` from the loaded profile (a test's
own ``@settings`` only overrides the fields it names).
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile("ci", derandomize=True, database=None, print_blob=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", deadline=None, derandomize=False)  # explicit: under CI Hypothesis derandomizes its own defaults


def _profile_name() -> str:
    explicit = os.environ.get("NNILC_HYPOTHESIS_PROFILE", "").strip()
    if explicit:
        return explicit
    return "ci" if os.environ.get("CI", "").strip() else "dev"


settings.load_profile(_profile_name())


def pytest_report_header(config):
    """The kernels this run got: a failure that depends on the CPU shows which dispatch it ran under."""
    import numpy as np
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    active = [k for k in __cpu_dispatch__ if __cpu_features__.get(k)]
    env = {k: os.environ[k] for k in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", "ATEN_CPU_CAPABILITY")
           if os.environ.get(k)}
    return f"numpy {np.__version__} dispatch: {active or ['baseline only']}; {env or 'no kernel overrides'}"
