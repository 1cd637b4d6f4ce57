"""Running a sweep on dask.distributed: batches of members, parts streamed to disk, resume, summary, plots.

Execution: a ``LocalCluster(n_workers=K, threads_per_worker=1, processes=True)`` by default (no set-up),
or an existing scheduler (``tcp://HOST:PORT``; a dask-jobqueue cluster on SLURM/PBS, ``docs/sweep.md``).
Members are grouped in batches of ``batch_size`` (default: about four batches per worker, at most 64
members), one Dask task per batch, so the per-task overhead (a few ms) is small against the work (a
member is 0.1-5 s). Before the first task every worker parses the configuration and simulates one short
trial of the nominal plant: the compiled simulator kernel of that plant is built once (under the build
lock in :func:`nnilc_opt.sim.kernel_cache_dir`, so the first worker compiles and the others wait
and load it) and cached on disk; members that share the plant (law, reference sweeps; the NN training
data) reuse it. The kernel takes the plant's numbers at run time, so every member whose plant has the
nominal plant's structure (friction kind, controller order, architecture, delay, series-filter order)
runs that one kernel; a member of another structure compiles (or loads) its own once;
``simulator = "vm"`` runs CasADi's virtual machine instead (no compiler, no cache, slower per trial).

Each finished batch is written at once (``DIR/parts/batch-XXXXX.parquet``, atomically). A killed sweep
run again with ``resume=True`` keeps every complete part and runs the other batches; the combined table
is the same as an uninterrupted run's. ``DIR/sweep.json`` records the configuration's digest and the
batching, so a resume of another configuration is refused.

dask and distributed are imported only when a sweep runs.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

from ..jsonout import dumps, finite_json
from ..errors import ConfigError, MissingExtraError
from .member import SweepContext, run_batch
from .spec import SweepSpec, load_sweep
from .table import (canonical_rows, combine_parts, part_path, read_part, schema, table_digest, write_part)

__all__ = ["SweepResult", "run_sweep", "cluster_client", "default_workers", "default_batch_size", "map_batches"]

#: Largest default batch (members per task).
BATCH_MAX = 64


@dataclass(frozen=True, eq=False)
class SweepResult:
    """What :func:`run_sweep` produced: the output folder, the combined table (pyarrow) and the summary."""

    out: Path
    table: object
    summary: dict


def default_workers() -> int:
    """The CPUs this process may use (``os.sched_getaffinity``), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def default_batch_size(members: int, workers: int) -> int:
    """About four batches per worker (load balance at the end of a sweep), at most :data:`BATCH_MAX` members."""
    return max(1, min(BATCH_MAX, math.ceil(members / (4 * max(1, workers)))))


@contextlib.contextmanager
def cluster_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[object]:
    """A ``distributed.Client``: on a new ``LocalCluster(workers, threads_per_worker=1, processes=True)``, or
    connected to ``scheduler`` (an address such as ``tcp://HOST:8786``, or a dask-jobqueue cluster's)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - the sweep extra is installed with make
        raise MissingExtraError("nnilc-opt sweep needs dask.distributed: pip install 'nnilc_opt[sweep]'") from None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler: cannot connect to {scheduler!r} ({exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = default_workers() if workers is None else int(workers)
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def _warm_up(ctx: SweepContext) -> int:
    """On a worker: parse the configuration and build (or load) the nominal plant's simulator kernel."""
    import numpy as np

    from ..sim import simulate_trial

    cfg = ctx.config()
    if ctx.spec.simulator == "compiled":
        simulate_trial(cfg.plant, np.zeros(16), seed=0)
    return os.getpid()


def _progress(total: int, initial: int, enabled: bool):
    if not enabled or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=initial, desc="sweep", unit="member", file=sys.stderr, dynamic_ncols=True)


def map_batches(client, fn: Callable, ctx, batches: Sequence[tuple[int, int, int]],
                on_result: Callable[[int, object], None], key_prefix: str,
                warm_up: Callable | None = None) -> list[dict]:
    """Run ``fn(ctx, start, stop)`` for every ``(batch, start, stop)`` on ``client``; ``on_result(batch, result)``
    in the client process as each finishes (any order). ``ctx`` is sent to every worker once;
    ``warm_up(ctx)`` runs on every worker before the first task.

    Returns the failed batches (``{"batch", "error"}``): a batch whose task failed is not recorded, so a
    resumed run tries it again.
    """
    from distributed import as_completed

    if not batches:
        return []
    if warm_up is not None:
        client.run(warm_up, ctx)
    ctx_f = client.scatter(ctx, broadcast=True, hash=False)
    futs = {client.submit(fn, ctx_f, a, b, key=f"{key_prefix}-{i:05d}", pure=False): i for i, a, b in batches}
    failed = []
    for fut in as_completed(futs):
        i = futs[fut]
        try:
            res = fut.result()
        except Exception as exc:  # noqa: BLE001 - a lost worker loses a batch, not the sweep
            failed.append({"batch": i, "error": f"{type(exc).__name__}: {exc}"})
            continue
        on_result(i, res)
        fut.release()
    return failed


def _manifest(ctx: SweepContext, spec: SweepSpec, batch_size: int) -> dict:
    return {"config": ctx.path, "config_digest": ctx.digest, "members": spec.members, "batch_size": batch_size,
            "seed": spec.seed, "params": [p.key for p in spec.params]}


def _prepare_out(out: Path, manifest: dict, resume: bool) -> None:
    from ..atomic import atomic_write_text

    mpath = out / "sweep.json"
    parts = sorted((out / "parts").glob("batch-*.parquet")) if (out / "parts").is_dir() else []
    if mpath.exists() or parts:
        if not resume:
            raise ConfigError(f"--out: {out} already holds a sweep ({len(parts)} finished batches); pass --resume to "
                              f"continue it or choose another --out")
        from ..validation import SIDECAR_MAX_BYTES, read_text

        try:
            old = json.loads(read_text(mpath, ConfigError, "--out: ", "sweep manifest", max_bytes=SIDECAR_MAX_BYTES))
        except (OSError, ValueError):
            old = None
        if old is not None:
            for k in ("config_digest", "members", "batch_size", "seed"):
                if old.get(k) != manifest[k]:
                    raise ConfigError(f"--resume: {out} holds a sweep with {k} = {old.get(k)!r}, this one has "
                                      f"{manifest[k]!r}; resume with the same configuration and options, or choose "
                                      f"another --out")
    (out / "parts").mkdir(parents=True, exist_ok=True)
    for stale in (out / "parts").glob(".batch-*.tmp"):  # a killed writer's temporary file (ours)
        with contextlib.suppress(OSError):
            stale.unlink()
    from ..atomic import clean_stale_temps

    clean_stale_temps(out)  # a killed write of sweep.json, members.parquet, summary.json or a figure
    atomic_write_text(mpath, dumps(manifest, indent=2) + "\n", what="--out")


def run_sweep(config, out, *, members: int | None = None, workers: int | None = None, scheduler: str | None = None,
              batch_size: int | None = None, quiet: bool = False, resume: bool = False,
              plots: bool = True) -> SweepResult:
    """Run the sweep of the configuration file ``config`` into the folder ``out`` (see the module docstring).

    Parameters
    ----------
    config : path
        A run configuration with a ``[sweep]`` table (:mod:`nnilc_opt.sweep.spec`).
    out : path
        Output folder: ``members.parquet``, ``summary.json``, ``parts/``, ``sweep.json`` and the plots.
    members, batch_size : int, optional
        Override ``sweep.members`` / ``sweep.batch_size``.
    workers : int, optional
        Local worker processes (default: the CPUs available). Not with ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler.
    quiet : bool
        No progress bar (there is none either when stderr is not a terminal).
    resume : bool
        Continue the sweep in ``out``: finished batches are kept, the others run.
    """
    from ..atomic import atomic_path, atomic_write_text

    t_start = time.perf_counter()
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers and --scheduler: give one of them (the scheduler's workers run the sweep)")
    if workers is not None and not 1 <= workers <= 4096:
        raise ConfigError(f"--workers: expected an integer in [1, 4096], got {workers}")
    cfg, spec = load_sweep(config)
    if members is not None:
        if not 1 <= members <= 1_000_000:
            raise ConfigError(f"--members: expected an integer in [1, 1000000], got {members}")
        spec = spec.with_members(members)
    n_workers = default_workers() if workers is None else workers
    bs = batch_size or spec.batch_size or default_batch_size(spec.members, n_workers)
    ctx = SweepContext(cfg.raw, cfg.path, spec)
    out = Path(out)
    _prepare_out(out, _manifest(ctx, spec, bs), resume)
    sch = schema([p.key for p in spec.params])
    all_batches = [(i, a, min(a + bs, spec.members)) for i, a in enumerate(range(0, spec.members, bs))]
    tables: dict[int, object] = {}
    for i, a, b in all_batches:
        if part_path(out, i).exists():
            t = read_part(part_path(out, i), sch, range(a, b))
            if t is not None:
                tables[i] = t
    todo = [x for x in all_batches if x[0] not in tables]
    done_members = sum(b - a for i, a, b in all_batches if i in tables)
    bar = _progress(spec.members, done_members, not quiet)
    timings: list[dict] = []

    def on_result(i: int, res) -> None:
        rows, timing = res
        write_part(out, i, rows, sch)
        tables[i] = read_part(part_path(out, i), sch, range(timing["start"], timing["stop"]))
        timings.append({"batch": i, **timing})
        if bar is not None:
            bar.update(len(rows))

    t_run = time.perf_counter()
    failed: list[dict] = []
    n_live = n_workers if scheduler is None else None
    try:
        if todo:  # a complete sweep resumed again starts no cluster
            with cluster_client(workers, scheduler) as client:
                if scheduler is not None:
                    n_live = len(client.scheduler_info().get("workers", {}))
                failed = map_batches(client, run_batch, ctx, todo, on_result, f"nnilc-sweep-{ctx.digest[:12]}",
                                     warm_up=_warm_up)
    finally:
        if bar is not None:
            bar.close()
    run_s = time.perf_counter() - t_run
    table = combine_parts([tables[i] for i in sorted(tables)], sch)
    from .table import _pa

    _, pq = _pa()
    with atomic_path(out / "members.parquet", "--out") as tmp:
        pq.write_table(table, tmp)
    summary = summarize(table, spec, cfg)
    history: list = []
    if resume and (out / "summary.json").exists():  # the runs before this one (a resumed or re-summarized sweep)
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            from ..validation import SIDECAR_MAX_BYTES, read_text

            old = json.loads(read_text(out / "summary.json", ConfigError, "--out: ", "sweep summary",
                                       max_bytes=16 * SIDECAR_MAX_BYTES))
            history = old.get("timing_history", []) + [old["timing"]]
    summary.update({
        "config": str(cfg.path), "members_requested": spec.members, "batch_size": bs,
        "workers": n_live, "scheduler": scheduler, "complete": not failed and table.num_rows == spec.members,
        "failed_batches": failed, "table_digest": table_digest(table),
        "timing": {"wall_s": time.perf_counter() - t_start, "run_s": run_s, "batches_run": len(timings),
                   "batches_resumed": len(all_batches) - len(todo),
                   "members_run": sum(t["stop"] - t["start"] for t in timings),
                   "members_per_s": (sum(t["stop"] - t["start"] for t in timings) / run_s) if timings else None,
                   "batch_wall_s_sum": sum(t["wall_s"] for t in timings),
                   "batch_cpu_s_sum": sum(t["cpu_s"] for t in timings)},
        "timing_history": history,
    })
    if plots and table.num_rows:
        from .plots import plot_check_vs_simulation, plot_worst_members

        figs = [plot_check_vs_simulation(table, out / "check_vs_simulation.png"),
                plot_worst_members(table, out / "worst_members.png")]
        summary["plots"] = [p.name for p in figs if p is not None]
    atomic_write_text(out / "summary.json", json.dumps(finite_json(json.loads(json.dumps(summary, default=_json_default, allow_nan=True))), indent=2, allow_nan=False) + "\n", what="--out")
    return SweepResult(out, table, summary)


def _json_default(x):
    if hasattr(x, "item"):
        return x.item()
    return str(x)


def _finite(x) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _first_violation(mse, tol: float):
    """``(j, mse[j])`` of the first trial whose MSE exceeds ``(1 + tol)`` times the previous one, or None."""
    for j in range(1, len(mse)):
        if mse[j] > mse[j - 1] * (1.0 + tol):
            return j, mse[j]
    return None


def _stats(xs) -> dict | None:
    xs = sorted(xs)
    return {"min": xs[0], "median": xs[len(xs) // 2], "max": xs[-1]} if xs else None


def summarize(table, spec: SweepSpec, cfg=None, worst: int = 5) -> dict:
    """The figures of ``summary.json``: counts, fractions, agreement of check and simulation, worst members.

    Fractions are over the members whose status is ``ok``. ``agreement`` counts the members the check calls
    monotonic (a certified :math:`\\|T\\| + r < 1`) and how many of them the simulation finds monotonic;
    for the others it gives the trial of the first MSE increase beyond ``monotonic_tol`` and that MSE over
    the member's sensor-noise variance :math:`\\sigma^2 = \\sigma_n^2 + \\mathrm{LSB}^2/12` (with ``cfg``:
    the plant's sensor, ``param.plant.noise_std_mm`` when swept). ``worst_members`` are the lowest
    simulated dB reductions (then the highest check figure).
    """
    rows = table.to_pylist()
    ok = [r for r in rows if r["status"] == "ok"]
    n = len(ok)

    def frac(pred, among=ok):
        return (sum(1 for r in among if pred(r)) / len(among)) if among else None

    red = sorted(r["sim_reduction_dB"] for r in ok)
    cm = [r for r in ok if r["check_monotonic"]]
    doc = {
        "members": len(rows), "ok": n, "errors": len(rows) - n, "seed": spec.seed,
        "error_examples": sorted({r["error"] for r in rows if r["status"] != "ok"})[:5],
        "parameters": [p.__dict__ for p in spec.params],
        "check": None if not spec.check else {
            "monotonic_fraction": frac(lambda r: r["check_monotonic"]),
            "go_fraction": frac(lambda r: r["check_go"]),
            "verdicts": {v: sum(1 for r in ok if r["check_verdict"] == v) for v in sorted({r["check_verdict"] for r in ok})},
            "frequency_sup_max": max((r["check_frequency_sup"] for r in ok), default=None),
            "lifted_norm_max": max((r["check_lifted_norm"] for r in ok), default=None),
        },
        "simulation": {
            "monotonic_fraction": frac(lambda r: r["sim_monotonic"]),
            "monotonic_tol": spec.monotonic_tol,
            "reduction_dB": {"min": _finite(red[0]) if red else None, "median": _finite(red[len(red) // 2]) if red else None,
                             "max": _finite(red[-1]) if red else None},
            "target_mse_mm2": spec.target_mse_mm2,
            "reached_target_fraction": frac(lambda r: r["sim_trials_to_target"] is not None),
            "max_requested_command_V": max((r["sim_max_requested_command_V"] for r in ok), default=None),
            "saturating_fraction": frac(lambda r: r["sim_saturated_fraction"] > 0),
        },
    }
    if spec.check:
        off = [r for r in cm if not r["sim_monotonic"]]
        viol = [_first_violation(r["sim_mse_mm2"], spec.monotonic_tol) for r in off]
        ratio = []
        if cfg is not None:
            sen = cfg.plant.sensor
            for r, v in zip(off, viol):
                sd = r.get("param.plant.noise_std_mm", sen.noise_std_mm)
                var = sd ** 2 + sen.lsb_mm ** 2 / 12.0
                if v is not None and var > 0:
                    ratio.append(v[1] / var)
        doc["agreement"] = {
            "check_monotonic": len(cm),
            "check_monotonic_and_simulation_monotonic": len(cm) - len(off),
            "agreement_fraction": frac(lambda r: r["sim_monotonic"], cm),
            "check_not_monotonic_but_simulation_monotonic": sum(1 for r in ok if not r["check_monotonic"]
                                                                 and r["sim_monotonic"]),
            "disagreeing_first_increase_trial": _stats([v[0] for v in viol if v is not None]),
            "disagreeing_first_increase_mse_over_noise_variance": _stats(ratio),
        }
    keyf = (lambda r: (r["sim_reduction_dB"], -(r.get("check_frequency_sup") or 0.0)))
    doc["worst_members"] = [{k: v for k, v in r.items() if k != "sim_mse_mm2"} for r in sorted(ok, key=keyf)[:worst]]
    if spec.check:
        doc["worst_by_check"] = [{k: v for k, v in r.items() if k != "sim_mse_mm2"}
                                 for r in sorted(ok, key=lambda r: -r["check_lifted_norm"])[:worst]]
    return doc


def tables_equal(a, b) -> bool:
    """Whether two members tables hold the same rows (row order normalized; NaN equals NaN)."""
    return canonical_rows(a) == canonical_rows(b)
