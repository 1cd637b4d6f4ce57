"""``nnilc-opt reproduce``: every study, the report, the figures and metrics.json."""

from __future__ import annotations


def _cmd_reproduce(args) -> int:
    from ..reproduce import reproduce

    reproduce(args.out, quick=args.quick, only=args.only, jobs=args.jobs)
    return 0


def register(sub) -> None:
    """Add ``reproduce``."""
    from .types import jobs

    p = sub.add_parser("reproduce", help="run every study; write REPORT.md, figures and metrics.json")
    p.add_argument("--out", default="results")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--only", default=None, help="run only studies whose name contains this text")
    p.add_argument("--jobs", type=jobs, default=None,
                   help="processes to run the studies in (default: the CPUs available, at most 4; 1: in order, in "
                        "this process); the numbers are the same for any value")
    p.set_defaults(func=_cmd_reproduce)
