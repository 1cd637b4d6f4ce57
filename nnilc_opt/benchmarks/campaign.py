"""The slowest update of the shipped constrained campaign against its median one (group ``constrained-campaign``).

Issue 29, item 5: no update of ``examples/constrained_noilc.toml`` (N = 6000, default backend) above
100 ms. A wall time depends on the machine and its load, so the case reports the slowest update
against the *median update of the same campaign* (``ratio = median / slowest``, below 1), with the
trial it happened at, the QP path it took and the load average while it ran; the 100 ms reads as
``slowest = median / ratio`` with an idle machine's median (20-30 ms).

Three campaigns: the shipped example as it is (its work budget ``qp_max_factorizations = 8``), the
same with the example's former task and weights (``reference = "sine:0.5:20"``, ``wdu = 1e-4``,
``wu = 0``), where the 4.3 s and 1.0 s updates of the issue were measured (the PDAS of their QPs
cycles or stalls on the trust-region rows), and that form without the budget (``-exact``: the law's
default, the piqp crossover allowed).
"""

from __future__ import annotations

import os
import statistics
import tomllib
from typing import Any

from . import case

__all__ = ["GROUPS", "campaign_update_cases", "SHARP_WEIGHTS"]

#: The shipped example's former task and weights (the issue's 4.3 s / 1.0 s outliers)
SHARP_WEIGHTS = {"task": {"reference": "sine:0.5:20"}, "law": {"wdu": 1e-4, "wu": 0.0}}


def _config(trials: int, override: dict[str, dict] | None = None):
    from ..config.parse import parse_config
    from ..resources import example_path

    path = example_path("constrained_noilc.toml")
    raw = tomllib.loads(path.read_text())
    raw["task"]["trials"] = int(trials)
    for table, values in (override or {}).items():
        for key, value in values.items():
            if value is None:
                raw[table].pop(key, None)  # the law's default
            else:
                raw[table][key] = value
    return parse_config(raw, str(path))


def campaign_update_cases(trials: int = 20) -> list[dict[str, Any]]:
    """Run the shipped constrained campaign (and its sharp-weights form) and report the slowest update
    against the median one, as :func:`nnilc_opt.benchmarks.case` records (``median_s`` holds the slowest
    update, ``baseline_median_s`` the median one; extras: the trial, the QP path, the statuses)."""
    from ..run import run_variant

    out = []
    exact = {"task": SHARP_WEIGHTS["task"], "law": {**SHARP_WEIGHTS["law"], "qp_max_factorizations": None}}
    for suffix, override in (("", None), ("-sharp-weights", SHARP_WEIGHTS), ("-sharp-weights-exact", exact)):
        cfg = _config(trials, override)
        load0 = os.getloadavg()[0]
        c = run_variant(cfg, cfg.variants[0])
        load1 = os.getloadavg()[0]
        times = [float(t) for t in c.series("update_time_s")]
        j = max(range(len(times)), key=times.__getitem__)
        slow, med = times[j], float(statistics.median(times))
        info = c.records[j].info
        statuses: dict[str, int] = {}
        for rec in c.records:
            statuses[rec.status] = statuses.get(rec.status, 0) + 1
        out.append(case(f"slowest-update{suffix}", c.records[0].trial.e.size, slow,
                        f"median update, same campaign (load {max(load0, load1):.1f})", med,
                        trials=len(times), slowest_trial=j + 1, slowest_over_median=slow / med,
                        slowest_qp_iterations=info.get("qp_iterations"), slowest_qp_paths=info.get("qp_paths"),
                        slowest_status=c.records[j].status, statuses=statuses,
                        max_qp_iterations=max(int(r.info.get("qp_iterations") or 0) for r in c.records),
                        budget=info.get("qp_budget"), load_average=[load0, load1]))
    return out


def cases(quick: bool) -> list[dict[str, Any]]:
    """The ``constrained-campaign`` group: 20 trials each (``--quick``: 6)."""
    return campaign_update_cases(6 if quick else 20)


GROUPS = [("constrained-campaign", cases)]
