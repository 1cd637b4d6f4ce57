"""Benchmarks of ``nnilc_opt.nn`` (group ``nn``)."""

from __future__ import annotations


def _cases(quick: bool) -> list[dict]:
    from ..nn import bench_cases

    return bench_cases()


GROUPS = [("nn", _cases)]
