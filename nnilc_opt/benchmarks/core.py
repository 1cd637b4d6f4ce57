"""Benchmarks of the simulator, the lifted operators and the laws (groups simulate, lifted, law, constrained,
import, constrained-slew)."""

from __future__ import annotations

import statistics
import time
from typing import Callable

import numpy as np

from . import case, median_time

__all__ = ["GROUPS"]


def _simulator_cases(quick: bool) -> list[dict]:
    from ..plant import rig_preset
    from ..signals import Reference
    from ..sim import DEFAULT_SUBSTEPS, SimOptions, python_reference_trial, simulate_batch, simulate_trial

    rig = rig_preset(friction="default")
    r = Reference().samples(rig.ts)
    N = r.size
    rep = 5 if quick else 21
    t_fast = median_time(lambda: simulate_trial(rig, r, seed=0), repeat=rep)
    t_vm = median_time(lambda: simulate_trial(rig, r, seed=0, options=SimOptions(compiled=False)), repeat=5)
    noise = np.random.default_rng(0).standard_normal(N)
    t_py = median_time(lambda: python_reference_trial(rig, r, noise=noise), repeat=1 if quick else 3, warmup=0)
    R = np.vstack([Reference(frequency_hz=f).samples(rig.ts) for f in np.linspace(0.5, 0.9, 30)])
    t_batch = median_time(lambda: simulate_batch(rig, R), repeat=3 if quick else 9)
    return [
        case("simulate-trial-lugre-compiled", N, t_fast, f"python-per-step-loop ({DEFAULT_SUBSTEPS} ROS2 substeps)", t_py,
             substeps=DEFAULT_SUBSTEPS, realtime_factor=6.0 / t_fast),
        case("simulate-trial-lugre-casadi-vm", N, t_vm, "python-per-step-loop", t_py),
        case("simulate-batch30-lugre-compiled", N, t_batch, "python-per-step-loop x30 (one trial measured, times 30)",
             30 * t_py, batch=30),
    ]


def _lifted_cases(quick: bool) -> list[dict]:
    from ..lifted import LiftedLoop
    from ..plant import rig_preset

    N = 6000
    L = LiftedLoop.from_rig(rig_preset(), N)
    G = L.G
    x = np.random.default_rng(0).standard_normal(N)
    D = G.dense()
    t_fft = median_time(lambda: G @ x, repeat=21)
    t_dense = median_time(lambda: D @ x, repeat=11)
    del D
    return [case("lifted-product-fft", N, t_fft, "dense-matvec", t_dense)]


def _law_cases(quick: bool) -> list[dict]:
    from ..laws import NormOptimalILC, PlantInversionILC
    from ..filters import QFilter
    from ..plant import rig_preset

    rig = rig_preset()
    N = 6000
    e = np.random.default_rng(1).standard_normal(N) * 0.1
    u = np.zeros(N)
    law = NormOptimalILC(we=1.0, wdu=1e-4)
    ws = law.prepare(rig, N)
    t_ric = median_time(lambda: law.update(ws, u, e), repeat=5)
    pi = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, rig.ts))
    wsp = pi.prepare(rig, N)
    t_pi = median_time(lambda: pi.update(wsp, u, e), repeat=21)
    Nl = 1500
    lawl = NormOptimalILC(we=1.0, wdu=1e-4, method="lifted")
    t_lprep = median_time(lambda: lawl.prepare(rig, Nl), repeat=1, warmup=0)
    lawr = NormOptimalILC(we=1.0, wdu=1e-4)
    t_rprep = median_time(lambda: lawr.prepare(rig, Nl), repeat=1, warmup=0)
    return [
        case("noilc-riccati-update", N, t_ric, "plant-inversion-update (same N)", t_pi),
        case("noilc-riccati-prepare", Nl, t_rprep, "noilc-lifted-dense-prepare", t_lprep),
    ]


def _constrained_cases(quick: bool) -> list[dict]:
    """The constrained-NOILC update as it runs in a campaign (warm-started, verified), against
    the unconstrained Riccati NOILC update (N = 6000) and the naive condensed cvxpy QP (N = 1000)."""
    from ..laws import ConstrainedNormOptimalILC, NormOptimalILC
    from ..loop import Schedule, SimulatedPlant, run_campaign
    from ..plant import rig_preset
    from ..qp import condensed_cvxpy_solve
    from ..signals import Reference

    rig = rig_preset()
    law = ConstrainedNormOptimalILC()
    out = []
    per_n = {}
    for N in (1000, 3000, 6000):
        trials = 6 if quick else 10
        c = run_campaign(law, rig, SimulatedPlant(rig),
                         Schedule.single(Reference(frequency_hz=0.5, duration_s=N * rig.ts), trials))
        upd = c.series("update_time_s")[2:]  # warm-started updates (trial 3 on)
        per_n[N] = (float(statistics.median(upd)), c)
    t6, c6 = per_n[6000]
    e = c6.records[-1].trial.e
    u = c6.records[-1].trial.u
    ric = NormOptimalILC(we=law.we, wdu=law.wdu, wu=law.wu)
    ws = ric.prepare(rig, 6000)
    t_ric = median_time(lambda: ric.update(ws, u, e), repeat=5)
    frac = float(np.mean([r.info.get("qp_iterations", 0) for r in c6.records[2:]]))
    out.append(case("constrained-noilc-update-warm", 6000, t6, "unconstrained-noilc-riccati-update", t_ric,
                    mean_pdas_iterations=frac))
    for N in (1000, 3000):
        out.append(case(f"constrained-noilc-update-warm-growth", N, per_n[N][0], "constrained-noilc-update-warm N=6000",
                        t6, time_ratio_6000_over_n=t6 / per_n[N][0], n_ratio=6000 / N))
    # N = 1000 against the condensed (dense lifted) cvxpy formulation of the same QP
    t1, c1 = per_n[1000]
    law1 = ConstrainedNormOptimalILC()
    ws1 = law1.prepare(rig, 1000)
    rec = c1.records[-1]
    data = law1.qp_data(ws1, rec.trial.u, rec.trial.e, rec.trial.v)
    t_cvx = median_time(lambda: condensed_cvxpy_solve(ws1.structure, data), repeat=1, warmup=0)
    out.append(case("constrained-noilc-update-warm", 1000, t1, "condensed-cvxpy-qp (same problem)", t_cvx))
    return out


def _import_cases(quick: bool) -> list[dict]:
    """Cold import time of the modules the stability check and the laws need, in a fresh interpreter
    (``python -c "import nnilc_opt.laws"``), against ``python -c "import numpy"`` in the same run.

    ``ratio`` < 1: slower than importing numpy; ``slowdown_vs_numpy`` is its inverse.
    """
    import subprocess
    import sys

    def timed(mod: str) -> Callable[[], object]:
        return lambda: subprocess.run([sys.executable, "-c", f"import {mod}"], check=True)

    rep = 3 if quick else 7
    t_np = median_time(timed("numpy"), repeat=rep)
    out = []
    for mod in ("nnilc_opt.laws", "nnilc_opt.stability"):
        t = median_time(timed(mod), repeat=rep)
        out.append(case(f"import-{mod}", 1, t, "import numpy (fresh interpreter)", t_np, slowdown_vs_numpy=t / t_np))
    return out


def _slew_cases(quick: bool) -> list[dict]:
    """Constrained NOILC slew-limited update (0.01 V/sample) at +-1.5 V and at the tight +-0.8 V
    (limit and slew rows active together), N = 6000, default backend, warm-started along a
    campaign on the nonlinear simulator, against the PIQP backend on the same QPs (measured in
    the same run). ``fallbacks`` counts the updates whose answer is not the default backend's."""
    from ..qp import DEFAULT_BACKEND, make_solver
    from ..qp.examples import slew_limited_problems

    N = 6000
    out = []
    for v_limit, suffix in ((1.5, ""), (0.8, "-0p8V")):
        st, problems = slew_limited_problems(N, v_limit, 3 if quick else 4)
        solver = make_solver(st, DEFAULT_BACKEND)
        piqp = make_solver(st, "casadi-piqp")
        prev = solver.solve(problems[0])
        times, iters, kkts, backends, t_ref = [], [], [], [], []
        for data in problems[1:]:
            t0 = time.perf_counter()
            res = solver.solve(data, warm_start=prev)
            times.append(time.perf_counter() - t0)
            iters.append(res.iterations)
            kkts.append(res.kkt_residual)
            backends.append(res.backend)
            prev = res
            t_ref.append(median_time(lambda: piqp.solve(data), repeat=1, warmup=0))
        out.append(case(f"constrained-noilc-slew-limited-update-warm{suffix}", N, statistics.median(times),
                        "casadi-piqp (same QPs)", statistics.median(t_ref), v_limit=v_limit, iterations=iters,
                        kkt_residuals=kkts, backends=backends,
                        fallbacks=sum(b != DEFAULT_BACKEND for b in backends)))
    return out


#: (group name, function(quick) -> cases) in the order they run
GROUPS = [("simulate", _simulator_cases), ("lifted", _lifted_cases), ("law", _law_cases),
          ("constrained", _constrained_cases), ("import", _import_cases), ("constrained-slew", _slew_cases)]
