"""Peer benchmark: IterativeLearningControl2.jl's SISO test cases, run through the public problem object.

Question: on the peer's double-mass plant (model Jl = 1, actual Jl = 1.5; series PID with a
first-order filter; closed loops ZOH-discretized at 0.02 s; N = 472), built with
``ILCProblem.from_plant_controller`` from python-control systems and run by the ordinary
campaign loop against a ``LinearPlant`` of the actual plant, does the heuristic (plant-inversion)
law give the peer's asserted error norms of the 5th rollout, 0.6358364794186305 (reference
injection) and 1.416392979780404 (plant-input injection)? And what do the optimization-based,
gradient and constrained laws give with the peer's weights?
Expected answer: both heuristic norms within 1e-6 with the peer's conventions (L applied as
L z^-d then shifted left by d, the Q filtered backward then forward); with our default
conventions the norms differ in the 4th digit (edge effects only); the optimization-based law
(rho = 1e-5, lambda = 1e-4) and the gradient law (step 500, 10 rollouts) also give the peer's
numbers (0.5615131021547797, 0.8851911872861579); the constrained law runs with the peer's
bound |u| <= 25 on the step reference (its norm is ours: the peer also bounds the output).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nnilc_opt.filters import QFilter
from nnilc_opt.laws import ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PlantInversionILC
from nnilc_opt.laws.linear import BackwardForwardQFilter
from nnilc_opt.loop import LinearPlant, Schedule, run_campaign
from nnilc_opt.plotting import plot_mse
from nnilc_opt.signals import SampledReference
from nnilc_opt.systems import ILCProblem, zoh

CLAIM = ("(peer suite) IterativeLearningControl2.jl's asserted error norms of its heuristic ILC, "
         "0.6358364794186305 (reference injection) and 1.416392979780404 (input injection), to 1e-6.")

#: The peer's asserted norms (``test/runtests.jl``; the peer's own tolerance is 1e-2).
PEER_NORMS = {"heuristic-ref": 0.6358364794186305, "heuristic-input": 1.416392979780404,
              "optimization": 0.5615131021547797, "gradient": 0.8851911872861579, "constrained": 4.4544077312015835}
TS = 0.02
TOL = 1e-6


def double_mass(Jl: float, Jm: float = 1.0, k: float = 100.0, c0: float = 1.0, c1: float = 1.0, c2: float = 1.0):
    """The peer's ``double_mass_model``: states [motor pos, motor vel, load pos, load vel], motor position out."""
    import control as ct

    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-k / Jm, -(c1 + c0) / Jm, k / Jm, c1 / Jm],
                  [0.0, 0.0, 0.0, 1.0],
                  [k / Jl, c1 / Jl, -k / Jl, -(c1 + c2) / Jl]])
    return ct.ss(A, [[0.0], [1.0 / Jm], [0.0], [0.0]], [[1.0, 0.0, 0.0, 0.0]], 0.0)


def peer_controller():
    """``pid(10, 1, 1, form=:series) * tf(1, [0.02, 1])`` = (10 s^2 + 20 s + 10) / (0.02 s^2 + s)."""
    import control as ct

    return ct.tf([10.0, 20.0, 10.0], [0.02, 1.0, 0.0])


def peer_problem(architecture: str, Jl: float) -> ILCProblem:
    """The peer's problem: closed loops discretized with ZOH (``discretization="closed-loop"``)."""
    return ILCProblem.from_plant_controller(double_mass(Jl), peer_controller(), TS, architecture,
                                            discretization="closed-loop", name=f"double-mass Jl={Jl:g}",
                                            y_unit="rad", v_unit="N m")


def peer_q(tau: float) -> BackwardForwardQFilter:
    """``c2d(tf(1, [tau, 1]), Ts)`` (ZOH), applied as the peer's ``lsim_zerophase``."""
    Ad, Bd = zoh([[-1.0 / tau]], [[1.0 / tau]], TS)  # the package's one ZOH; equals 1 - a
    return BackwardForwardQFilter((float(Bd[0, 0]),), (1.0, -float(Ad[0, 0])), TS, name=f"c2d(1/({tau:g}s+1))")


def peer_reference() -> np.ndarray:
    """``funnysin.(0:0.02:3pi)``: sign(sin t)((|sin t| + 0.01)^0.2 - 0.01^0.2), 472 samples."""
    t = np.arange(int(np.floor(3 * np.pi / TS + 1e-9)) + 1) * TS
    x = np.sin(t)
    return np.sign(x) * ((np.abs(x) + 0.01) ** 0.2 - 0.01 ** 0.2)


def _run(law, model, actual, r, trials):
    camp = run_campaign(law, model, LinearPlant(actual, r.size), Schedule.single(SampledReference(r, TS, "peer"), trials))
    return [float(np.linalg.norm(rec.trial.r - rec.trial.y)) for rec in camp.records], [rec.status for rec in camp.records]


def main(out: Path, quick: bool = False, cache=None) -> dict:
    r = peer_reference()
    cases = {}
    for arch, tau, key in (("serial", 0.05, "heuristic-ref"), ("parallel", 0.1, "heuristic-input")):
        model, actual = peer_problem(arch, 1.0), peer_problem(arch, 1.5)
        q = peer_q(tau)
        cases[key] = (PlantInversionILC(beta=0.5, q=q, edges="peer"), model, actual, r, 5)
        cases[key + " (our conventions)"] = (PlantInversionILC(beta=0.5, q=QFilter(q.b, q.a, TS, zero_phase=True)),
                                             model, actual, r, 5)
    pm, pa = peer_problem("parallel", 1.0), peer_problem("parallel", 1.5)
    cases["optimization"] = (NormOptimalILC(we=1.0, wdu=1e-4, wu=1e-5), pm, pa, r, 5)
    if not quick:
        cases["gradient"] = (GradientILC(beta=500.0), pm, pa, r, 10)
        cases["constrained"] = (ConstrainedNormOptimalILC(we=1000.0, wdu=1e-3, wu=0.0, u_min=-25.0, u_max=25.0),
                                pm, pm, np.sign(r), 5)
    table, series = {}, {}
    for name, (law, model, actual, ref, n) in cases.items():
        norms, statuses = _run(law, model, actual, ref, n)
        peer = PEER_NORMS.get(name)
        table[name] = {"norms": norms, "statuses": sorted(set(statuses)), "peer": peer,
                       "difference": None if peer is None else norms[-1] - peer}
        series[name] = [x ** 2 for x in norms]
    ok = all(abs(table[k]["difference"]) < TOL for k in ("heuristic-ref", "heuristic-input", "optimization")
             + (() if quick else ("gradient",)))
    fig = plot_mse(series, Path(out) / "peer_benchmark.png",
                   title="IterativeLearningControl2.jl's SISO cases: squared error norm per rollout")
    lines = ["| case | error norm per rollout | peer's | difference |", "|---|---|---|---|"]
    for k, v in table.items():
        d = v["difference"]
        lines.append(f"| {k} | {', '.join(f'{x:.10g}' for x in v['norms'])} | "
                     f"{'-' if v['peer'] is None else repr(v['peer'])} | {'-' if d is None else f'{d:.2e}'} |")
    summary = ("\n\n" + "\n".join(lines) + "\n\nThe constrained case is not the peer's problem (the peer also bounds "
               "the output by 1.1 and its weights act on its own variables): its number is ours. Conventions: "
               "docs/problem.md.")
    dev = [] if ok else ["a norm missed the peer's value by more than 1e-6 (see the table)"]
    return {"name": "peer_benchmark", "claim": CLAIM, "reproduced": bool(ok), "summary": summary,
            "figures": [fig.name], "metrics": {"table": table, "tolerance": TOL}, "deviations": dev}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
