"""Lifted operators: Toeplitz/FFT products equal time-domain simulation and dense products."""

import numpy as np
import pytest
import control as ct
import scipy.signal as ss

from nnilc_opt.errors import ParameterError, SamplingTimeError
from nnilc_opt.lifted import LiftedLoop, ToeplitzOperator, markov_parameters, as_discrete_ss
from nnilc_opt.plant import rig_preset


@pytest.fixture(scope="module")
def rig():
    return rig_preset("voice-coil")


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("arch", ["serial", "parallel"])
def test_lifted_equals_time_domain_simulation_N6000(rig, arch):
    N = 6000
    L = LiftedLoop.from_rig(rig, N, arch)
    rng = np.random.default_rng(1)
    u = np.cumsum(rng.standard_normal(N)) * 1e-2
    r = 20 * np.sin(2 * np.pi * 0.5 * np.arange(N) * 1e-3)
    # independent time-domain simulation of the same linear loop (scipy dlsim)
    sysd = ss.dlti(L.ss.A, L.ss.B, L.ss.C, L.ss.D, dt=L.ss.dt)
    _, yv, _ = ss.dlsim(sysd, np.column_stack([r, u]))
    y_lift = L.T_yr @ r + L.G @ u
    v_lift = L.T_vr @ r + L.T_vu @ u
    assert _rel(y_lift, yv[:, 0]) < 1e-10
    assert _rel(v_lift, yv[:, 1]) < 1e-10


def test_fft_product_equals_dense_and_adjoint(rig):
    N = 500
    L = LiftedLoop.from_rig(rig, N)
    rng = np.random.default_rng(2)
    x, y = rng.standard_normal(N), rng.standard_normal(N)
    D = L.G.dense()
    assert _rel(L.G @ x, D @ x) < 1e-12
    assert _rel(L.G.rmatvec(y), D.T @ y) < 1e-12
    assert _rel(L.G.T @ y, D.T @ y) < 1e-12
    X = rng.standard_normal((N, 3))
    assert _rel(L.G.matmat(X), D @ X) < 1e-12
    # composition stays Toeplitz and equals the dense product
    C = L.G @ L.T_vu
    assert isinstance(C, ToeplitzOperator)
    assert _rel(C.dense(), D @ L.T_vu.dense()) < 1e-12


def test_markov_parameters_match_simulated_unit_pulse(rig):
    cl = rig.closed_loop("serial")
    N = 300
    h = markov_parameters(cl, N, out=0, inp=1)
    pulse = np.zeros(N)
    pulse[0] = 1.0
    y = cl.simulate(np.column_stack([np.zeros(N), pulse]))[:, 0]
    assert np.allclose(h, y, rtol=0, atol=1e-14 * np.max(np.abs(y)))
    # python-control's discrete impulse response is scaled by 1/dt: h = dt * impulse
    sysc = ct.ss(cl.A, cl.B[:, [1]], cl.C[[0], :], cl.D[[0]][:, [1]], cl.dt)
    resp = ct.impulse_response(sysc, T=np.arange(N) * cl.dt)
    assert np.allclose(h, np.squeeze(resp.outputs) * cl.dt, atol=1e-12 * np.max(np.abs(h)))


def test_accepts_control_and_scipy_systems(rig):
    P = rig.plant()
    s_ct = ct.ss(P.A, P.B, P.C, P.D, P.dt)
    s_sp = ss.dlti(P.A, P.B, P.C, P.D, dt=P.dt)
    h0 = markov_parameters(P, 50)
    assert np.allclose(markov_parameters(s_ct, 50), h0)
    assert np.allclose(markov_parameters(s_sp, 50), h0)
    assert np.allclose(markov_parameters((P.A, P.B, P.C, P.D, P.dt), 50), h0)
    tf = ct.tf([0.12, -0.1195], [1, -1], 1e-3)
    assert markov_parameters(tf, 3)[0] == pytest.approx(0.12)


def test_relative_degree_and_sampling_zero(rig):
    L = LiftedLoop.from_rig(rig, 100)
    assert L.relative_degree() == 1
    assert L.G.h[0] == 0.0
    z = np.roots(ss.ss2tf(rig.plant().A, rig.plant().B, rig.plant().C, rig.plant().D)[0][0])
    z = z[np.abs(z) > 1e-9]
    assert np.min(z.real) == pytest.approx(-0.98, abs=0.01)


def test_bad_inputs_raise_specific_errors(rig):
    with pytest.raises(ParameterError, match="sys: expected"):
        as_discrete_ss("not a system")
    with pytest.raises(SamplingTimeError, match="expected 0.002"):
        as_discrete_ss(rig.plant(), dt=2e-3)
    with pytest.raises(ParameterError, match="N: expected a positive integer"):
        markov_parameters(rig.plant(), 0)
    with pytest.raises(SamplingTimeError, match="continuous|discrete"):
        as_discrete_ss(ct.tf([1], [1, 1]))
