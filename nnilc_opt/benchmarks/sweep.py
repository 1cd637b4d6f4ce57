"""Benchmark of the sweep engine (group sweep): members per second on 2 local Dask workers against 1 worker.

The same 32 members (24 with ``--quick``) of a small sweep (plant inversion on a 2 s trial, 10 trials,
the check with ``lanczos_m = 24``; reference frequency, amplitude and the learning gain varied, so every
member shares the nominal plant's compiled kernel) run on a ``LocalCluster`` of 1 worker and of 2 workers,
both started and warmed up (configuration parsed, kernel loaded, one batch run) before the clock starts.
``median_s`` is the wall time per member at 2 workers, the baseline the same at 1 worker: the ratio is the
parallel speed-up (2 on two idle cores at best; other load on the machine lowers it).
"""

from __future__ import annotations

import time

__all__ = ["GROUPS"]

_CONFIG = """
name = "bench-sweep"
[rig]
preset = "voice-coil"
friction = "default"
[task]
reference = "sine:1.0:10"
duration_s = 2.0
trials = 10
[law]
type = "plant-inversion"
beta = 0.8
q = { type = "butterworth", order = 4, cutoff_hz = 70.0 }
[sweep]
members = 64
seed = 1
lanczos_m = 24
[sweep.params]
"law.beta" = { dist = "uniform", low = 0.5, high = 1.0 }
"task.frequency_hz" = { dist = "uniform", low = 0.5, high = 1.5 }
"task.amplitude_mm" = { dist = "uniform", low = 5.0, high = 15.0 }
"""


def _throughput(workers: int, members: int, batch: int) -> tuple[float, str]:
    """Seconds per member on ``workers`` local workers (warm), and the members table's digest."""
    import tomllib

    from ..config import parse_config
    from ..sweep.engine import _warm_up, cluster_client, map_batches
    from ..sweep.member import SweepContext, run_batch
    from ..sweep.spec import parse_sweep
    from ..sweep.table import combine_parts, schema, table_digest

    cfg = parse_config(tomllib.loads(_CONFIG), "<bench-sweep>")
    spec = parse_sweep(cfg.raw["sweep"], cfg)
    ctx = SweepContext(cfg.raw, cfg.path, spec)
    sch = schema([p.key for p in spec.params])
    rows: list = []
    with cluster_client(workers) as client:
        # warm-up: one batch per worker (imports, configuration, kernel), not timed
        map_batches(client, run_batch, ctx, [(i, members + i, members + i + 1) for i in range(workers)],
                    lambda i, r: None, f"bench-sweep-warm-{workers}", warm_up=_warm_up)
        batches = [(i, a, min(a + batch, members)) for i, a in enumerate(range(0, members, batch))]
        t0 = time.perf_counter()
        map_batches(client, run_batch, ctx, batches, lambda i, r: rows.extend(r[0]), f"bench-sweep-{workers}")
        dt = time.perf_counter() - t0
    import pyarrow as pa

    table = combine_parts([pa.Table.from_pylist([{f.name: r.get(f.name) for f in sch} for r in rows], schema=sch)], sch)
    return dt / members, table_digest(table)


def _sweep_cases(quick: bool) -> list[dict]:
    from . import case

    members, batch = (24, 3) if quick else (32, 4)
    t1, d1 = _throughput(1, members, batch)
    t2, d2 = _throughput(2, members, batch)
    return [case("members-2-workers", members, t2, "1 worker (same members, same run)", t1,
                 members_per_s_1_worker=1.0 / t1, members_per_s_2_workers=1.0 / t2, batch_size=batch,
                 identical_tables=d1 == d2)]


GROUPS = [("sweep", _sweep_cases)]
