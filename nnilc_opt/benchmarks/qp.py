"""Benchmarks of ``nnilc_opt.qp_bench`` (group ``qp``)."""

from __future__ import annotations


def _cases(quick: bool) -> list[dict]:
    from ..qp_bench import benchmark_cases

    return benchmark_cases()


GROUPS = [("qp", _cases)]
