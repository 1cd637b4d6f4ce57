"""Benchmarks of ``nnilc_opt.stability`` (group ``stability``)."""

from __future__ import annotations


def _cases(quick: bool) -> list[dict]:
    from ..stability import bench_cases

    return bench_cases()


GROUPS = [("stability", _cases)]
