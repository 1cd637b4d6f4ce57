"""The exact stick-slip simulator: one controller (plant.Controller) and one unit convention (mm, V)."""

import numpy as np
import pytest

from nnilc_opt.errors import ParameterError
from nnilc_opt.plant import Controller, rig_preset
from nnilc_opt.rig.replay import CascadeController, simulate_loop
from nnilc_opt.sim import RigidBodyFriction, SimOptions, simulate_stickslip, simulate_trial

TS = 1e-3


def _ref_mm(n=3000):
    t = np.arange(n) * TS
    return 50.0 * (1.0 - np.cos(2 * np.pi * 0.5 * t))


def test_requested_command_is_the_rig_controllers_own():
    """The command the simulator requests is Controller.requested_command of its own readings
    (bit for bit): the simulator steps the rig's controller, it has none of its own."""
    rig = rig_preset("emps")
    body = RigidBodyFriction.from_rig(rig)
    r = _ref_mm()
    add = 0.3 * np.sin(np.arange(r.size) * 0.02)
    s = simulate_stickslip(body, rig.controller, r, gain_N_per_V=rig.actuator.gain, v_min=rig.v_min,
                           v_max=rig.v_max, v_add=add)
    v = rig.controller.requested_command(r, s.y, rig.v_min, rig.v_max, add)
    assert np.array_equal(s.v, v)
    assert np.array_equal(s.v_applied, np.clip(v, rig.v_min, rig.v_max))
    assert np.array_equal(s.saturated, (v > rig.v_max) | (v < rig.v_min))


def test_agrees_with_the_compiled_kernel_on_the_emps_rig():
    """Set-valued Coulomb friction (exact events) vs the kernel's smooth sign (v_eps = 0.1 mm/s, 8
    substeps) on the same rig and controller: the positions agree to about a micrometre over a
    100 mm move (measured 0.90 um), the rms tracking errors (0.7232 mm) to 1e-4."""
    rig = rig_preset("emps")
    r = _ref_mm()
    tr = simulate_trial(rig, r, seed=0, options=SimOptions(quantize=False))
    s = simulate_stickslip(RigidBodyFriction.from_rig(rig), rig.controller, r, gain_N_per_V=rig.actuator.gain,
                           v_min=rig.v_min, v_max=rig.v_max)
    dev = np.max(np.abs(s.y - tr.y_true))
    assert dev < 2e-3, dev
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
    assert rms(r - s.y) == pytest.approx(rms(r - tr.y_true), rel=1e-4)
    assert rms(r - s.y) > 0.5  # not the trivial answer: the error is 0.72 mm rms


def test_log_replay_in_metres_is_the_mm_simulator():
    """rig.replay.simulate_loop (the log's SI units) is simulate_stickslip with units converted."""
    body = RigidBodyFriction.symmetric(80.0, 150.0, 15.0, 2.0)
    c = CascadeController(kp=160.18, kv=243.45, gtau=35.15, ts=TS)
    r_m = _ref_mm(1500) * 1e-3
    m = simulate_loop(body, c, r_m, 0.002, 0.01)
    s = simulate_stickslip(body, Controller.emps(160.18, 243.45, TS), r_m * 1e3, gain_N_per_V=35.15,
                           v_min=-10.0, v_max=10.0, x0_mm=2.0, v0_mm_per_s=10.0,
                           controller_state=c.state_at(0.002, 0.01))
    assert np.array_equal(m.q_m, s.y / 1e3) and np.array_equal(m.command_V, s.v_applied)
    assert m.q_m[0] == 0.002 and np.max(np.abs(np.diff(m.q_m))) > 1e-5


def test_from_rig_and_bad_input():
    body = RigidBodyFriction.from_rig(rig_preset("emps"))
    assert body.Fc_pos == body.Fc_neg == rig_preset("emps").friction.Fc and not body.has_stribeck
    with pytest.raises(ParameterError, match="static friction"):
        RigidBodyFriction.from_rig(rig_preset("voice-coil"))
    rig = rig_preset("emps")
    with pytest.raises(ParameterError, match="controller_state"):
        simulate_stickslip(body, rig.controller, np.zeros(5), gain_N_per_V=1.0, v_min=-1, v_max=1,
                           controller_state=[0.0])
    with pytest.raises(ParameterError, match="v_min"):
        simulate_stickslip(body, rig.controller, np.zeros(5), gain_N_per_V=1.0, v_min=1, v_max=-1)
    with pytest.raises(ParameterError, match="controller"):
        simulate_stickslip(body, CascadeController(1.0, 1.0, 1.0, TS), np.zeros(5), gain_N_per_V=1.0,
                           v_min=-1, v_max=1)
