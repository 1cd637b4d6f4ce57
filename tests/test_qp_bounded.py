"""Bounded solve time of constrained NOILC (issue 29, item 5): the work budget of an update on the banded
backend, its two fallbacks, and what they keep.

The budget counts band factorizations, so every test here forces it with a tiny budget and checks
numbers, never a wall time (the slowest update against the median one is ``nnilc-opt bench --only
constrained-campaign``).
"""

from __future__ import annotations

import numpy as np
import pytest

from nnilc_opt.errors import ParameterError
from nnilc_opt.laws import ConstrainedNormOptimalILC
from nnilc_opt.loop import Schedule, SimulatedPlant, run_campaign
from nnilc_opt.plant import rig_preset
from nnilc_opt.qp import make_solver
from nnilc_opt.qp.banded import BUDGET_NOTE
from nnilc_opt.signals import Reference

N = 800
TRIALS = 5


@pytest.fixture(scope="module")
def rig():
    return rig_preset()


def _sched(rig, amp=20.0, f=1.0):
    return Schedule.single(Reference(frequency_hz=f, amplitude_mm=amp, duration_s=N * rig.ts), TRIALS)


def _run(rig, law, sched=None):
    return run_campaign(law, rig, SimulatedPlant(rig), sched or _sched(rig), seed=0)


@pytest.fixture(scope="module")
def tight(rig):
    """+-0.8 V, 20 mm at 1 Hz: the exact QPs need 11-20 factorizations per update; budget 2."""
    return _run(rig, ConstrainedNormOptimalILC(v_min=-0.8, v_max=0.8, qp_max_factorizations=2))


def test_budget_scaled_step_plans_within_the_limits(tight):
    recs = tight.records
    assert {r.status for r in recs[:-1]} == {"budget-scaled-step"}
    for r in recs:
        i = r.info
        assert i["qp_iterations"] <= 2  # the budget holds
        assert 0.0 < i["budget_step_scale"] <= 1.0
        assert all("piqp" not in p for p in i["qp_paths"])  # the unbounded crossover never runs
        # the planned (predicted) command within the limits less the margin reserved for it
        assert i["predicted_max_abs_command_V"] <= 0.8 - i["margin_V"] + 1e-6
        assert i["verified_violation_V"] == 0.0
    # and, the prediction holding here, every requested command after the first trial within the limits
    law = ConstrainedNormOptimalILC()
    for r in recs[1:]:
        assert r.trial.v.max() <= 0.8 + law.limit_tol_V and r.trial.v.min() >= -0.8 - law.limit_tol_V
    # the fallback steps still learn
    m = tight.series("mse_mm2")
    assert m[-1] < 0.9 * m[0]


def test_budget_fallback_keeps_the_last_safe_signal_and_marks_it(rig):
    """A base command with no room for the margin (margin_min_V above its room) and a budget of one
    factorization: no QP answer and no scale of a step fits, so the base signal is kept."""
    free = _run(rig, ConstrainedNormOptimalILC(qp_max_factorizations=None), Schedule.single(
        Reference(frequency_hz=1.0, amplitude_mm=20.0, duration_s=N * rig.ts), 1))
    lim = 1.05 * free.records[0].trial.max_abs_command_V
    law = ConstrainedNormOptimalILC(v_min=-lim, v_max=lim, margin_min_V=0.1 * lim, qp_max_factorizations=1)
    c = _run(rig, law)
    for j, r in enumerate(c.records[:-1]):
        assert r.status == "fallback-budget", (j, r.status, r.info.get("reason"))
        assert r.info["qp_status"] == "max_iter" and r.info["qp_iterations"] <= 1
        assert "work budget" in r.info["reason"]
        assert not r.info["limit_missed"]
        # the trial within the limits is the base: its learned signal is kept, bit for bit
        assert np.array_equal(c.records[j + 1].trial.u, r.trial.u)
    # the kept signal is feedback alone here: every trial's requested command stays within the limits
    assert all(np.max(np.abs(r.trial.v)) <= lim for r in c.records)


def test_bounded_campaign_is_deterministic(rig, tight):
    again = _run(rig, ConstrainedNormOptimalILC(v_min=-0.8, v_max=0.8, qp_max_factorizations=2))
    for a, b in zip(tight.records, again.records):
        assert a.status == b.status
        for name in ("u", "y", "v", "e"):
            assert np.array_equal(getattr(a.trial, name), getattr(b.trial, name)), name
        assert a.info["budget_step_scale"] == b.info["budget_step_scale"]
        assert a.info["qp_paths"] == b.info["qp_paths"]


def test_first_trial_unchanged_by_the_budget(rig, tight):
    sched = _sched(rig)
    for budget in (None, 8, 1):
        c = run_campaign(ConstrainedNormOptimalILC(v_min=-0.8, v_max=0.8, qp_max_factorizations=budget), rig,
                         SimulatedPlant(rig), Schedule.single(sched.segments[0][0], 2), seed=0)
        for name in ("u", "y", "v", "e"):
            assert np.array_equal(getattr(c.records[0].trial, name), getattr(tight.records[0].trial, name)), name
    assert not np.any(tight.records[0].trial.u)  # feedback alone


def test_unbounded_law_takes_the_exact_path(rig):
    """``qp_max_factorizations=None``: the exact answers (crossover allowed), no budget statuses."""
    c = _run(rig, ConstrainedNormOptimalILC(v_min=-0.8, v_max=0.8, qp_max_factorizations=None))
    assert all(r.status in ("optimal", "prediction-unreliable") for r in c.records), [r.status for r in c.records]
    assert all("budget_step_scale" not in r.info for r in c.records)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_budget_setting_is_validated(bad):
    with pytest.raises(ParameterError, match="qp_max_factorizations"):
        ConstrainedNormOptimalILC(qp_max_factorizations=bad)


def test_budget_setting_from_the_config():
    from nnilc_opt.config.parse import parse_config

    raw = {"rig": {"preset": "voice-coil"}, "task": {"reference": "sine:0.5:1", "trials": 2},
           "law": {"type": "constrained-noilc", "qp_max_factorizations": 3}}
    assert parse_config(raw).variants[0].law.qp_max_factorizations == 3
    assert ConstrainedNormOptimalILC().qp_max_factorizations is None  # exact by default


def test_banded_budget_stops_before_the_crossover():
    """The solver's own bound: within ``max_factorizations`` only PDAS runs; past it status max_iter with
    the last iterate, never the piqp crossover; a sufficient budget gives the unbounded answer exactly."""
    from nnilc_opt.qp.examples import realistic_data, realistic_structure

    st = realistic_structure(1000)
    solver = make_solver(st, "banded")
    prev = solver.solve(realistic_data(1000, Ww=1e-3))
    data = realistic_data(1000, Ww=1e-3, perturb=0.03, seed=1)
    exact = solver.solve(data, warm_start=prev)
    assert exact.status == "optimal" and exact.iterations > 1 and exact.message == "warm PDAS"
    res = solver.solve(data, warm_start=prev, max_factorizations=1)
    assert res.status == "max_iter" and BUDGET_NOTE in res.message and "piqp" not in res.message
    assert res.iterations <= 1 and res.backend == "banded"
    assert np.all(np.isfinite(res.w))  # the last PDAS iterate, a direction for the law's fallback
    enough = solver.solve(data, warm_start=prev, max_factorizations=exact.iterations)
    assert enough.status == "optimal" and np.array_equal(enough.w, exact.w)
    with pytest.raises(Exception, match="max_factorizations"):
        solver.solve(data, max_factorizations=0)
