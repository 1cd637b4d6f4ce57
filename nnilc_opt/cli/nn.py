"""``nnilc-opt train-nn``: train the effort network on converged ILC efforts."""

from __future__ import annotations

from ..jsonout import dumps


def _cmd_train_nn(args) -> int:
    from ..nn.workflow import train_main

    doc = train_main(args.config, args.out, quiet=args.quiet, workers=args.workers)
    print(dumps(doc, indent=2))
    return 0


def register(sub) -> None:
    """Add ``train-nn``."""
    from .types import jobs

    p = sub.add_parser("train-nn", help="train the effort network on converged ILC efforts (TOML config)")
    p.add_argument("config")
    p.add_argument("--out", required=True)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--workers", type=jobs, default=None, help="converge the training references on this many Dask "
                   "workers (nnilc-opt sweep's engine; the same training set)")
    p.set_defaults(func=_cmd_train_nn)
