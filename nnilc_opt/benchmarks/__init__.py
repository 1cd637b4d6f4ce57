"""``nnilc-opt bench``: benchmarks, kept out of the library modules; each prints its ratio against a baseline
measured in the same run.

Each case is ``{"name", "n", "median_s", "baseline", "baseline_median_s", "ratio"}`` with
``ratio = baseline_median_s / median_s`` (a speed-up: > 1 means faster than the baseline), plus
case-specific extras (iterations, memory). A case whose ``baseline_median_s`` is ``None`` is a memory
record: it is attached to the timing case before it.

Every module of this package defines ``GROUPS``, a list of ``(group name, cases(quick) -> list[dict])``;
:func:`run_benchmarks` runs them all, module by module in alphabetical order (``core`` first), and
``--only TEXT`` keeps the groups whose name contains TEXT.
"""

from __future__ import annotations

import importlib
import pkgutil
import statistics
import time
from typing import Callable

__all__ = ["run_benchmarks", "median_time", "case", "groups"]


def median_time(fn: Callable[[], object], repeat: int = 7, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` over ``repeat`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(statistics.median(ts))


def case(name: str, n: int, median_s: float, baseline: str, baseline_median_s: float, **extra) -> dict:
    """One benchmark record; ``ratio = baseline_median_s / median_s``."""
    d = {"name": name, "n": int(n), "median_s": float(median_s), "baseline": baseline,
         "baseline_median_s": float(baseline_median_s), "ratio": float(baseline_median_s / median_s)}
    d.update(extra)
    return d


def groups() -> list[tuple[str, Callable[[bool], list[dict]]]]:
    """Every benchmark group of every module of this package (``core`` first, then alphabetical)."""
    names = sorted((m.name for m in pkgutil.iter_modules(__path__)), key=lambda n: (n != "core", n))
    out = []
    for name in names:
        out.extend(importlib.import_module(f"{__name__}.{name}").GROUPS)
    return out


def run_benchmarks(quick: bool = False, only: str | None = None) -> list[dict]:
    """Run every benchmark group (or those whose name contains ``only``) and return the list of cases."""
    out: list[dict] = []
    for name, fn in groups():
        if only and only not in name:
            continue
        for c in fn(quick):
            if c.get("baseline_median_s") is None:
                extra = {k: v for k, v in c.items() if k not in ("name", "n", "median_s", "baseline",
                                                                   "baseline_median_s", "ratio")}
                extra["memory_growth_ratio"] = c.get("ratio")
                if out:
                    out[-1].update(extra)
                continue
            c = dict(c, name=c["name"] if c["name"].startswith(name) else f"{name}-{c['name']}",
                     ratio=c["baseline_median_s"] / c["median_s"])
            out.append(c)
    return out
