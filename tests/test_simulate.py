"""Nonlinear trial simulator: accuracy, friction physics, limits, bad input."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from nnilc_opt.errors import ParameterError, SignalError, SamplingTimeError
from nnilc_opt.friction import LuGreFriction, NoFriction, friction_preset
from nnilc_opt.lifted import LiftedLoop
from nnilc_opt.plant import Actuator, Controller, Rig, Sensor, rig_preset
from nnilc_opt.signals import Reference
from nnilc_opt.sim import SimOptions, python_reference_trial, simulate_batch, simulate_trial
from nnilc_opt.sim.static import solver_steps_for, static_solver_steps, static_velocity

TS = 1e-3
QUIET = Sensor(noise_std_mm=0.0, bits=0)


def _radau_closed_loop(rig, r):
    """Independent stiff integration: scipy Radau per ZOH interval, PI with the same anti-windup."""
    fr, a = rig.friction, rig.actuator

    def rhs(t, s, Fa):
        x, v, z = s
        g = fr.Fc + (fr.Fs - fr.Fc) * np.exp(-((v / fr.vs) ** 2))
        zd = v - fr.sigma0 * abs(v) / g * z
        F = fr.sigma0 * z + fr.sigma1 * zd + fr.sigma2 * v
        return [v, (Fa - a.Ks * x - a.C * v - F) / a.M, zd]

    s = np.zeros(3)
    xi = 0.0
    pos = np.empty(r.size)
    for k in range(r.size):
        pos[k] = 1000 * s[0]
        e = r[k] - pos[k]
        v = xi + 0.12 * e
        xi_n = xi + 0.5e-3 * e
        va = min(max(v, rig.v_min), rig.v_max)
        if (v > rig.v_max and xi_n > xi) or (v < rig.v_min and xi_n < xi):
            xi_n = xi
        xi = xi_n
        sol = solve_ivp(rhs, (0, TS), s, method="Radau", rtol=1e-11, atol=[1e-15, 1e-13, 1e-15], args=(a.gain * va,))
        s = sol.y[:, -1]
    return pos


def test_agrees_with_radau_on_1s_horizon():
    rig = rig_preset(friction="default").with_(sensor=QUIET)
    r = Reference(duration_s=1.0).samples(TS)
    ref = _radau_closed_loop(rig, r)
    tr = simulate_trial(rig, r, seed=None, options=SimOptions(quantize=False))
    rel = np.linalg.norm(tr.y_true - ref) / np.linalg.norm(ref)
    assert rel < 1e-6


def test_converges_under_step_refinement():
    rig = rig_preset(friction="default").with_(sensor=QUIET)
    r = Reference(duration_s=1.0).samples(TS)
    ys = {n: simulate_trial(rig, r, seed=None, options=SimOptions(substeps=n)).y_true for n in (2, 4, 8, 16, 64)}
    err = {n: np.linalg.norm(ys[n] - ys[64]) for n in (2, 4, 8, 16)}
    # second order: halving the step divides the error by about 4
    assert err[4] < err[2] / 3 and err[8] < err[4] / 3 and err[16] < err[8] / 3


def test_python_loop_equals_compiled_kernel():
    rig = rig_preset(friction="default")
    r = Reference(duration_s=0.5).samples(TS)
    noise = np.random.default_rng(3).standard_normal(r.size)
    tr = simulate_trial(rig, r, noise=noise)
    vm = simulate_trial(rig, r, noise=noise, options=SimOptions(compiled=False))
    py = python_reference_trial(rig, r, noise=noise)
    assert np.allclose(tr.y_true, py, rtol=0, atol=1e-9)
    assert np.array_equal(tr.y_true, vm.y_true) or np.allclose(tr.y_true, vm.y_true, atol=1e-12)


@pytest.mark.parametrize("arch", ["serial", "parallel"])
def test_without_friction_matches_linear_lifted_loop(arch):
    rig = rig_preset(friction="none", architecture=arch).with_(sensor=QUIET)
    r = Reference(amplitude_mm=2.0).samples(TS)
    u = 0.1 * np.sin(2 * np.pi * 1.3 * np.arange(r.size) * TS)
    tr = simulate_trial(rig, r, u, seed=None)
    L = LiftedLoop.from_rig(rig, r.size)
    y = L.T_yr @ r + L.G @ u
    v = L.T_vr @ r + L.T_vu @ u
    assert np.max(np.abs(v)) < 1.5  # linear regime
    assert np.linalg.norm(tr.y_true - y) / np.linalg.norm(y) < 1e-10
    assert np.linalg.norm(tr.v - v) / np.linalg.norm(v) < 1e-10


def test_lugre_force_equals_stribeck_at_constant_velocity():
    fr = friction_preset("default")
    for v in (-0.05, -2e-3, -5e-4, 3e-4, 1e-3, 0.02, 0.1):
        t_end = 40 * float(fr.g(v)) / (fr.sigma0 * abs(v))  # 40 bristle time constants
        sol = solve_ivp(lambda t, z, v=v: [fr.zdot(v, z[0])], (0, t_end), [0.0], method="Radau", rtol=1e-12, atol=1e-16)
        F = fr.force(v, sol.y[0, -1])
        assert F == pytest.approx(float(fr.steady_state_force(v)), rel=1e-9)


def test_default_friction_degrades_pi_tracking_and_respects_limit():
    r = Reference(frequency_hz=0.5, amplitude_mm=20.0).samples(TS)
    fr = simulate_trial(rig_preset(friction="default"), r, seed=0)
    nf = simulate_trial(rig_preset(friction="none"), r, seed=0)
    assert fr.rmse_mm >= 5 * nf.rmse_mm
    assert np.max(np.abs(fr.v_applied)) <= 1.5
    assert fr.max_abs_command_V <= 1.5


def test_paper_table1_runs_and_diagnostic_flags_it():
    rig = rig_preset(friction="paper-table1")
    r = Reference(frequency_hz=0.5, amplitude_mm=20.0).samples(TS)
    tr = simulate_trial(rig, r, seed=0)
    assert np.all(np.isfinite(tr.y_true))
    assert np.ptp(tr.y_true) < 0.1 * np.ptp(r)  # the stage barely moves
    d = rig.diagnostic()
    assert not d.consistent
    assert any("sigma1" in w for w in d.warnings)
    assert rig_preset(friction="default").diagnostic().consistent


def test_saturation_and_anti_windup_bound_the_applied_command():
    rig = rig_preset(friction="default")
    r = Reference(frequency_hz=2.0, amplitude_mm=60.0).samples(TS)
    tr = simulate_trial(rig, r, seed=1)
    assert tr.saturated_fraction > 0
    assert np.all(tr.v_applied <= rig.v_max) and np.all(tr.v_applied >= rig.v_min)
    assert tr.max_abs_command_V > 1.5  # the request may exceed the limit; the applied command may not


def test_batch_equals_single_trials():
    rig = rig_preset()
    R = np.vstack([Reference(frequency_hz=f, duration_s=1.0).samples(TS) for f in (0.5, 0.7, 0.9)])
    batch = simulate_batch(rig, R, seeds=[4, 5, 6])
    for b, s in enumerate((4, 5, 6)):
        single = simulate_trial(rig, R[b], seed=s)
        assert np.array_equal(batch[b].y, single.y)


def test_seed_determinism_and_noise():
    rig = rig_preset()
    r = Reference(duration_s=1.0).samples(TS)
    a, b, c = (simulate_trial(rig, r, seed=s) for s in (7, 7, 8))
    assert np.array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y)
    q = rig.sensor.lsb_mm
    assert np.allclose(a.y / q, np.round(a.y / q), atol=1e-6)
    with pytest.raises(SignalError, match="seed"):
        simulate_trial(rig, r, seed=None)


def test_bad_inputs():
    rig = rig_preset()
    r = np.zeros(100)
    with pytest.raises(SignalError, match="r: expected finite"):
        simulate_trial(rig, np.r_[r[:-1], np.nan])
    with pytest.raises(SignalError, match="u: expected length 100"):
        simulate_trial(rig, r, np.zeros(99))
    with pytest.raises(ParameterError, match="actuator.M"):
        Actuator(M=-1.0)
    with pytest.raises(ParameterError, match="LuGreFriction.sigma0"):
        LuGreFriction(sigma0=0.0)
    with pytest.raises(ParameterError, match="Fs"):
        LuGreFriction(Fc=50.0, Fs=40.0)
    with pytest.raises(SamplingTimeError, match="controller.ts"):
        Rig(controller=Controller.pi(ts=2e-3))
    with pytest.raises(ParameterError, match="rig.v_max"):
        Rig(v_min=1.0, v_max=-1.0)
    with pytest.raises(ParameterError, match="substeps"):
        SimOptions(substeps=0)
    with pytest.raises(ParameterError, match="friction: expected one of"):
        rig_preset(friction="sticky")


# --- static friction: implicit step -------------------------------------------------------------

SINE = Reference.parse("sine:0.5:20", 6.0)  # the default of `nnilc-opt simulate`


def _radau_static_closed_loop(rig, r):
    """Independent stiff integration of the static (tanh-regularized) model: Radau per ZOH interval."""
    fr, a = rig.friction, rig.actuator

    def rhs(t, s, Fa):
        x, v = s
        return [v, (Fa - a.Ks * x - a.C * v - float(fr.steady_state_force(v))) / a.M]

    s = np.zeros(2)
    xi = 0.0
    pos = np.empty(r.size)
    for k in range(r.size):
        pos[k] = 1000 * s[0]
        e = r[k] - pos[k]
        v = xi + 0.12 * e
        xi_n = xi + 0.5e-3 * e
        va = min(max(v, rig.v_min), rig.v_max)
        if (v > rig.v_max and xi_n > xi) or (v < rig.v_min and xi_n < xi):
            xi_n = xi
        xi = xi_n
        sol = solve_ivp(rhs, (0, TS), s, method="Radau", rtol=1e-10, atol=[1e-14, 1e-12], args=(a.gain * va,))
        s = sol.y[:, -1]
    return pos


def test_static_friction_converges_at_default_substeps():
    """The reviewer's case: 33.97 mm RMS at 8 substeps before the implicit step, 2.79 mm converged."""
    rig = rig_preset(friction="static")
    r = SINE.samples(TS)
    rms = {n: simulate_trial(rig, r, seed=0, options=SimOptions(substeps=n)).rmse_mm for n in (1, 8, 128)}
    assert abs(rms[8] / rms[128] - 1) < 0.01
    assert abs(rms[1] / rms[128] - 1) < 0.01  # no run-away even at one step per sample
    tr = simulate_trial(rig, r, seed=0)
    assert tr.max_abs_command_V < 1.0 and not tr.saturated.any()
    assert np.ptp(tr.y_true) == pytest.approx(np.ptp(r), rel=0.02)


@pytest.mark.slow
def test_static_friction_128_substeps_is_converged():
    """The reference of the test above against 512 substeps (slow: compiling 512 unrolled steps takes ~35 s)."""
    rig = rig_preset(friction="static")
    r = SINE.samples(TS)
    rms = {n: simulate_trial(rig, r, seed=0, options=SimOptions(substeps=n)).rmse_mm for n in (128, 512)}
    assert abs(rms[128] / rms[512] - 1) < 1e-3


def test_static_friction_agrees_with_lugre_within_documented_tolerance():
    """docs/rig-model.md: same Fc, Fs, vs, viscous term; RMS errors within 5% (measured 2.8%)."""
    r = SINE.samples(TS)
    st = simulate_trial(rig_preset(friction="static"), r, seed=0).rmse_mm
    lu = simulate_trial(rig_preset(friction="default"), r, seed=0).rmse_mm
    assert abs(st / lu - 1) < 0.05


def test_static_friction_agrees_with_radau_first_order():
    rig = rig_preset(friction="static").with_(sensor=QUIET)
    r = Reference(duration_s=0.5).samples(TS)
    ref = _radau_static_closed_loop(rig, r)
    err = {n: np.linalg.norm(simulate_trial(rig, r, seed=None, options=SimOptions(substeps=n)).y_true - ref)
           / np.linalg.norm(ref) for n in (8, 32)}
    assert err[8] < 2e-3
    assert err[32] < err[8] / 3  # first order: four times the steps, about a quarter of the error


@pytest.mark.parametrize("friction", ["static", "default", "none"])
@pytest.mark.parametrize("quantize", [True, False])
def test_python_loop_equals_compiled_kernel_every_friction_and_option(friction, quantize):
    rig = rig_preset(friction=friction)
    r = Reference(duration_s=0.3).samples(TS)
    noise = np.random.default_rng(5).standard_normal(r.size)
    opt = SimOptions(substeps=4, quantize=quantize)
    tr = simulate_trial(rig, r, noise=noise, options=opt)
    vm = simulate_trial(rig, r, noise=noise, options=dataclasses.replace(opt, compiled=False))
    py = python_reference_trial(rig, r, noise=noise, substeps=4, quantize=quantize)
    assert np.allclose(tr.y_true, py, rtol=0, atol=1e-9)
    assert np.allclose(tr.y_true, vm.y_true, rtol=0, atol=1e-12)


def test_static_step_on_the_emps_rig_matches_python():
    from nnilc_opt.plant import rig_preset as preset

    rig = preset("emps")
    r = 1000 * 0.05 * np.sin(2 * np.pi * 0.5 * np.arange(1500) * TS)  # mm
    tr = simulate_trial(rig, r, seed=None)
    py = python_reference_trial(rig, r)
    assert np.all(np.isfinite(tr.y_true)) and np.ptp(tr.y_true) > 10.0
    assert np.allclose(tr.y_true, py, rtol=0, atol=1e-9)


def _brentq_root(beta, kappa):
    if beta == 0:
        return 0.0
    f = lambda x: x + kappa * math.tanh(x) - beta  # noqa: E731
    return brentq(f, min(0.0, beta), max(0.0, beta), xtol=1e-300, rtol=4 * np.finfo(float).eps, maxiter=500)


@pytest.mark.parametrize("kappa", [0.0, 1e-3, 0.3, 7.0, 75.0, 600.0, 1e4, 1e6])
def test_implicit_static_velocity_solves_its_equation(kappa):
    """Safeguarded Halley from the lower bound with the measured step count, against brentq (independent)."""
    rng = np.random.default_rng(11)
    steps = solver_steps_for(kappa, kappa)
    betas = np.r_[0.0, kappa, -kappa, kappa * (1 + 1e-9), kappa + rng.normal(0, 5, 30), rng.normal(0, 3 * kappa + 3, 30)]
    for beta in betas:
        s = static_velocity(float(beta), kappa, steps)
        ref = _brentq_root(float(beta), kappa)
        assert abs(s - ref) <= 1e-12 * abs(ref) + 32 * np.finfo(float).eps * (1 + kappa)
    # one step fewer than chosen misses the tolerance somewhere near the knee (the count is not padded blindly)
    if kappa >= 1.0:
        worst = max(abs(static_velocity(float(b), kappa, steps - 2) - _brentq_root(float(b), kappa))
                    - 1e-12 * abs(_brentq_root(float(b), kappa)) for b in kappa + np.linspace(-30, 30, 601))
        assert worst > 16 * np.finfo(float).eps * (1 + kappa)


def test_solver_count_covers_the_rig_range():
    rig = rig_preset(friction="static")
    a, fr = rig.actuator, rig.friction
    h = rig.ts / 8
    am = a.M + h * (a.C + fr.Fv) + 0.5 * h * h * a.Ks
    steps = static_solver_steps(rig, 8)
    assert 3 <= steps <= 8
    for g in np.linspace(fr.Fc, fr.Fs, 5):
        kappa = h * g / (am * fr.v_eps)
        for beta in kappa + np.linspace(-30, 30, 121):
            ref = _brentq_root(float(beta), kappa)
            assert abs(static_velocity(float(beta), kappa, steps) - ref) <= 1e-12 * abs(ref) + 32 * np.finfo(float).eps * (1 + kappa)


def test_simulator_options_refused_by_name():
    rig = rig_preset(friction="static")
    r = np.zeros(50)
    with pytest.raises(ParameterError, match="substeps"):
        SimOptions(substeps=True)
    with pytest.raises(ParameterError, match="quantize: expected True or False"):
        SimOptions(quantize="yes")
    with pytest.raises(ParameterError, match="compiled: expected True or False"):
        SimOptions(compiled=1)
    with pytest.raises(ParameterError, match="substeps"):
        python_reference_trial(rig, r, substeps=0)
    with pytest.raises(ParameterError, match="quantize"):
        python_reference_trial(rig, r, quantize=None)
    odd = rig.with_(friction=dataclasses.replace(LuGreFriction(), kind="dahl"))
    for run in (lambda: simulate_trial(odd, r, seed=0), lambda: python_reference_trial(odd, r),
                lambda: simulate_trial(odd, r, seed=0, options=SimOptions(compiled=False))):
        with pytest.raises(ParameterError, match=r"rig.friction: expected .*'lugre', 'none', 'static'.*'dahl'"):
            run()
