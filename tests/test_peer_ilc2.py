"""A peer's test suite, passed: IterativeLearningControl2.jl's SISO cases on its double-mass plant.

The peer (``test/runtests.jl``) asserts the error norm of the 5th rollout of its heuristic
(plant-inversion) law for reference and plant-input injection. We reproduce both to 1e-6
through the public problem object (:class:`nnilc_opt.systems.ILCProblem`), the ordinary
campaign loop (:func:`nnilc_opt.loop.run_campaign`) and a :class:`~nnilc_opt.loop.LinearPlant`
of the actual plant, with the peer's conventions switched on (``edges="peer"``,
:class:`~nnilc_opt.laws.linear.BackwardForwardQFilter`). The peer asserts these numbers only
to 1e-2; our 1e-6 is what an exact reproduction of the same arithmetic gives (measured
differences 8e-11 and 5e-10). The optimization-based and gradient laws with the peer's
weights are documented examples (their norms are checked against the peer's numbers too).
See ``docs/problem.md`` and ``studies/peer_benchmark.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

ct = pytest.importorskip("control")

from nnilc_opt.errors import ParameterError  # noqa: E402
from nnilc_opt.laws import ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PlantInversionILC  # noqa: E402
from nnilc_opt.laws.linear import BackwardForwardQFilter  # noqa: E402
from nnilc_opt.loop import LinearPlant, Schedule, run_campaign  # noqa: E402
from nnilc_opt.signals import SampledReference  # noqa: E402
from nnilc_opt.studies.peer_benchmark import (PEER_NORMS, double_mass, peer_controller, peer_problem,  # noqa: E402
                                              peer_q, peer_reference)

TS = 0.02


def _norms(law, model, actual, r, trials=5):
    camp = run_campaign(law, model, LinearPlant(actual, r.size), Schedule.single(SampledReference(r, TS, "peer"), trials))
    return np.array([np.linalg.norm(rec.trial.r - rec.trial.y) for rec in camp.records]), camp


def test_reference_and_time_grid_are_the_peers():
    r = peer_reference()
    assert r.size == 472  # t = 0:0.02:3pi
    x = np.sin(np.arange(472) * TS)
    assert np.allclose(r, np.sign(x) * ((np.abs(x) + 0.01) ** 0.2 - 0.01 ** 0.2), atol=0, rtol=0)


@pytest.mark.parametrize("arch, tau, key", [("serial", 0.05, "heuristic-ref"), ("parallel", 0.1, "heuristic-input")])
def test_heuristic_ilc_reproduces_the_peer_to_1e_6(arch, tau, key):
    model, actual = peer_problem(arch, 1.0), peer_problem(arch, 1.5)
    law = PlantInversionILC(beta=0.5, q=peer_q(tau), edges="peer")
    norms, camp = _norms(law, model, actual, peer_reference())
    assert abs(norms[-1] - PEER_NORMS[key]) < 1e-6, (norms[-1], PEER_NORMS[key])
    assert np.all(np.diff(norms) < 0)  # the peer's other assertion: every rollout better than the last
    assert camp.meta["model"] == "double-mass Jl=1"


@pytest.mark.parametrize("arch, tau, key", [("serial", 0.05, "heuristic-ref"), ("parallel", 0.1, "heuristic-input")])
def test_peer_form_from_closed_loops_gives_the_same_numbers(arch, tau, key):
    """ILCProblem(r, Gr, Gu) of the peer: Gr = c2d(feedback(G C)), Gu = c2d(feedback(G, C)) (python-control)."""
    C = peer_controller()

    def prob(Jl):
        G = double_mass(Jl)
        Gr = ct.c2d(ct.ss(ct.feedback(G * C)), TS, "zoh")
        Gu = ct.c2d(ct.ss(ct.feedback(G, C)), TS, "zoh")
        from nnilc_opt.systems import ILCProblem

        return ILCProblem.from_closed_loops(Gr, Gu, architecture=arch, name=f"Jl={Jl}")

    norms, _ = _norms(PlantInversionILC(beta=0.5, q=peer_q(tau), edges="peer"), prob(1.0), prob(1.5), peer_reference())
    assert abs(norms[-1] - PEER_NORMS[key]) < 1e-6


def test_our_conventions_differ_from_the_peers_only_at_the_edges():
    """Default edge handling (advance and hold) and forward-first zero-phase Q: another 5th-rollout norm."""
    model, actual = peer_problem("serial", 1.0), peer_problem("serial", 1.5)
    qp = peer_q(0.05)
    from nnilc_opt.filters import QFilter

    ours = PlantInversionILC(beta=0.5, q=QFilter(qp.b, qp.a, TS, zero_phase=True))
    norms, _ = _norms(ours, model, actual, peer_reference())
    assert np.all(np.diff(norms) < 0)
    assert abs(norms[-1] - PEER_NORMS["heuristic-ref"]) > 1e-4  # the conventions matter at this precision


def test_backward_forward_q_is_symmetric_and_differs_from_forward_backward():
    q = peer_q(0.05)
    rng = np.random.default_rng(3)
    x, y = rng.standard_normal(60), rng.standard_normal(60)
    assert abs(q.apply(x) @ y - x @ q.rapply(y)) < 1e-12 * np.linalg.norm(x) * np.linalg.norm(y)
    assert np.allclose(q.dense(60) @ x, q.apply(x), atol=1e-13)
    from nnilc_opt.filters import QFilter

    fb = QFilter(q.b, q.a, TS, zero_phase=True)
    assert np.max(np.abs(fb.apply(x) - q.apply(x))) > 1e-3


def test_optimization_ilc_with_the_peers_weights():
    """OptimizationILC(rho=1e-5, lambda=1e-4) is NormOptimalILC(we=1, wdu=lambda, wu=rho), input injection."""
    law = NormOptimalILC(we=1.0, wdu=1e-4, wu=1e-5)
    norms, _ = _norms(law, peer_problem("parallel", 1.0), peer_problem("parallel", 1.5), peer_reference())
    assert abs(norms[-1] - PEER_NORMS["optimization"]) < 1e-6
    assert np.all(np.diff(norms) < 0)


def test_gradient_ilc_with_the_peers_step():
    """GradientILC(500), 10 rollouts, input injection."""
    norms, _ = _norms(GradientILC(beta=500.0), peer_problem("parallel", 1.0), peer_problem("parallel", 1.5),
                      peer_reference(), trials=10)
    assert abs(norms[-1] - PEER_NORMS["gradient"]) < 1e-6
    assert np.all(np.diff(norms) < 0)


def test_constrained_law_runs_on_the_peer_problem_with_its_bound_on_the_learned_signal():
    """The peer's ConstrainedILC (Q = 1000, R = 0.001, |a| <= 25, |y| <= 1.1) on the step reference: ours has the
    learned-signal bound but no output bound; its norm is ours (documented), the bound is checked."""
    model = peer_problem("parallel", 1.0)
    law = ConstrainedNormOptimalILC(we=1000.0, wdu=1e-3, wu=0.0, u_min=-25.0, u_max=25.0)
    r = np.sign(peer_reference())
    norms, camp = _norms(law, model, model, r)
    assert all(rec.status == "optimal" for rec in camp.records[1:])
    assert max(float(np.max(np.abs(rec.trial.u))) for rec in camp.records) <= 25.0 + 1e-6
    assert np.all(np.diff(norms) <= 1e-9) and norms[-1] < 0.7 * norms[0]


def test_constrained_law_refuses_a_problem_without_command_maps():
    from nnilc_opt.systems import ILCProblem

    C = peer_controller()
    G = double_mass(1.0)
    p = ILCProblem.from_closed_loops(ct.feedback(G * C), ct.feedback(G, C), TS, architecture="parallel")
    assert not p.has_command
    with pytest.raises(ParameterError, match="no command maps"):
        ConstrainedNormOptimalILC(u_min=-25.0, u_max=25.0).prepare(p, 50)
    assert isinstance(BackwardForwardQFilter, type)
