"""``nnilc-opt sweep``: Monte Carlo sweeps of a campaign and its stability check on Dask (``docs/sweep.md``)."""

from __future__ import annotations

from ..jsonout import dumps


def _cmd_sweep(args) -> int:
    from ..sweep import run_sweep

    res = run_sweep(args.config, args.out, members=args.members, workers=args.workers, scheduler=args.scheduler,
                    batch_size=args.batch_size, quiet=args.quiet, resume=args.resume)
    s = res.summary
    brief = {"out": str(res.out), "members": s["members"], "ok": s["ok"], "errors": s["errors"],
             "complete": s["complete"], "wall_s": round(s["timing"]["wall_s"], 2)}
    if s.get("check"):
        brief["check_monotonic_fraction"] = s["check"]["monotonic_fraction"]
        brief["agreement_fraction"] = s["agreement"]["agreement_fraction"]
    brief["simulated_monotonic_fraction"] = s["simulation"]["monotonic_fraction"]
    print(dumps(brief))
    return 0 if s["complete"] else 1


def register(sub) -> None:
    """Add ``nnilc-opt sweep`` to the parser."""
    from .types import output_dir, positive_int

    p = sub.add_parser("sweep", help="Monte Carlo sweep of the check and a simulated campaign over plants, "
                                     "references and law settings (Dask)")
    p.add_argument("config", help="run configuration with a [sweep] table (docs/sweep.md)")
    p.add_argument("--out", required=True, type=output_dir,
                   help="output folder: members.parquet, summary.json, plots, parts/")
    p.add_argument("--members", type=positive_int, default=None, help="number of members (default: sweep.members)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=positive_int, default=None,
                   help="local worker processes of a new LocalCluster (default: the CPUs available)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler, e.g. tcp://HOST:8786 (its workers run the sweep)")
    p.add_argument("--batch-size", type=positive_int, default=None,
                   help="members per Dask task (default: sweep.batch_size, else about 4 tasks per worker)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--resume", action="store_true", help="continue the killed sweep in --out (finished batches kept)")
    p.set_defaults(func=_cmd_sweep)
