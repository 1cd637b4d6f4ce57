"""Monte Carlo sweeps of campaigns and stability checks, on Dask (``nnilc-opt sweep``, ``docs/sweep.md``).

A sweep is a run configuration plus a ``[sweep]`` table: distributions or grids of the true plant
(mass, damping, spring, force constant, friction, delay, sensor noise), the reference and the law's
settings. Member ``i`` draws its parameters from ``numpy.random.default_rng([seed, i])`` (and its grid
cell from ``i``), so a member depends on the sweep seed and its index only, never on the worker that
runs it. Each member runs the stability check of the law designed on the nominal model against its
plant (:func:`nnilc_opt.stability.check`) and a simulated campaign on it
(:func:`nnilc_opt.loop.run_campaign` with :class:`~nnilc_opt.loop.SimulatedPlant`), and returns one row.

Modules: :mod:`~nnilc_opt.sweep.spec` (the ``[sweep]`` table), :mod:`~nnilc_opt.sweep.member` (one
member: draw, build, check, simulate, row), :mod:`~nnilc_opt.sweep.table` (the row schema, parquet parts
and their combination), :mod:`~nnilc_opt.sweep.engine` (dask.distributed execution, streaming to disk,
resume, summary), :mod:`~nnilc_opt.sweep.plots` (check figure vs simulated outcome; worst members) and
:mod:`~nnilc_opt.sweep.training` (the NN's converged training efforts as sweep members).
"""

from __future__ import annotations

from .engine import SweepResult, run_sweep
from .spec import ParamSpec, SweepSpec, load_sweep, parse_sweep
from .training import converged_efforts_sweep

__all__ = ["ParamSpec", "SweepSpec", "SweepResult", "parse_sweep", "load_sweep", "run_sweep", "converged_efforts_sweep"]
