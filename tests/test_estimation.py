"""Tests of nnilc_opt.estimation: discretization, Kalman/RTS algebra, class == functional."""

from __future__ import annotations


import numpy as np
import pytest
import scipy.signal

from nnilc_opt.errors import ParameterError, SignalError
from nnilc_opt.estimation import (
    KalmanFilter,
    KalmanResult,
    KalmanSettings,
    actuator_disturbance_model,
    actuator_two_state_model,
    estimate_states,
    filter_trial,
    kalman_filter,
    kf_predict,
    kf_update,
    rts_smoother,
    steady_state_gain,
)

TS = 1e-3
PLANT = dict(M=1.0, C=60.0, Ks=200.0, gain=80.0, ts=TS)


@pytest.fixture(scope="module")
def model() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return actuator_two_state_model(**PLANT)


def _random_psd(rng: np.random.Generator, scale: np.ndarray) -> np.ndarray:
    A = rng.standard_normal((2, 2)) * scale[:, None]
    return A @ A.T + np.diag(1e-3 * scale**2)


def _simulate(F, B, u, Qn, r_std, seed):
    rng = np.random.default_rng(seed)
    N = u.size
    w = rng.multivariate_normal(np.zeros(2), Qn, size=N)
    v = r_std * rng.standard_normal(N)
    x = np.zeros((N, 2))
    for k in range(N - 1):
        x[k + 1] = F @ x[k] + B[:, 0] * u[k] + w[k]
    return x, x[:, 0] + v


def _batch_posterior(y, u, F, B, H, Qn, R, x0, P0):
    """Posterior mean / covariance of all states by one dense least-squares solve."""
    N = y.size
    n = 2 * N
    Qi, P0i = np.linalg.inv(Qn), np.linalg.inv(P0)
    Hv = H.reshape(2)
    Bv = B.reshape(2)
    A = np.zeros((n, n))
    g = np.zeros(n)
    A[:2, :2] += P0i
    g[:2] += P0i @ x0
    for k in range(N):
        s = slice(2 * k, 2 * k + 2)
        A[s, s] += np.outer(Hv, Hv) / R
        g[s] += Hv * y[k] / R
        if k + 1 < N:
            t = slice(2 * k + 2, 2 * k + 4)
            # (x_{k+1} - F x_k - B u_k)' Qi (...)
            A[t, t] += Qi
            A[s, s] += F.T @ Qi @ F
            A[s, t] -= F.T @ Qi
            A[t, s] -= Qi @ F
            g[t] += Qi @ Bv * u[k]
            g[s] -= F.T @ Qi @ Bv * u[k]
    cov = np.linalg.inv(A)
    mean = cov @ g
    return mean.reshape(N, 2), np.array([cov[2 * k:2 * k + 2, 2 * k:2 * k + 2] for k in range(N)])


# --------------------------------------------------------------------------- model
def test_discretization_matches_cont2discrete_and_fine_simulation(model) -> None:
    F, B, H = model
    M, C, Ks, gain = PLANT["M"], PLANT["C"], PLANT["Ks"], PLANT["gain"]
    A = np.array([[0.0, 1.0], [-Ks / M, -C / M]])
    Bc = np.array([[0.0], [1000.0 * gain / M]])
    Fd, Bd, Hd, Dd, _ = scipy.signal.cont2discrete((A, Bc, np.array([[1.0, 0.0]]), np.zeros((1, 1))), TS, "zoh")
    np.testing.assert_allclose(F, Fd, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(B, Bd, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(H, [[1.0, 0.0]])
    assert F.shape == (2, 2) and B.shape == (2, 1) and H.shape == (1, 2)

    # fine RK4 simulation of M x'' + C x' + Ks x = gain u in SI, converted to mm
    def rhs(z, uu):
        return np.array([z[1], (gain * uu - C * z[1] - Ks * z[0]) / M])

    def one_sample(z, uu, n=200):
        h = TS / n
        for _ in range(n):
            k1 = rhs(z, uu)
            k2 = rhs(z + 0.5 * h * k1, uu)
            k3 = rhs(z + 0.5 * h * k2, uu)
            k4 = rhs(z + h * k3, uu)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return z

    z0 = np.array([1e-3, -2e-2])  # 1 mm, -20 mm/s
    z1 = one_sample(z0, 0.7)
    np.testing.assert_allclose(1000 * z1, F @ (1000 * z0) + B[:, 0] * 0.7, rtol=1e-10)


def test_static_gain_of_discretized_model(model) -> None:
    F, B, H = model
    dc = (H @ np.linalg.solve(np.eye(2) - F, B)).item()
    assert dc == pytest.approx(1000 * PLANT["gain"] / PLANT["Ks"], rel=1e-10)  # mm per V


@pytest.mark.parametrize(
    "field,value",
    [("M", 0.0), ("M", -1.0), ("C", -1.0), ("Ks", -5.0), ("gain", 0.0), ("ts", 0.0), ("ts", float("nan"))],
)
def test_model_bad_parameters(field: str, value: float) -> None:
    kwargs = dict(PLANT)
    kwargs[field] = value
    with pytest.raises(ParameterError, match=rf"^{field}\b"):
        actuator_two_state_model(**kwargs)


# --------------------------------------------------------------------------- settings
def test_table2_settings() -> None:
    s = KalmanSettings.table2()
    assert s == KalmanSettings()
    np.testing.assert_array_equal(s.Qn_array, np.diag([1e-5, 1e4]))
    assert s.R == 1.0
    np.testing.assert_array_equal(s.x0_array, np.zeros(2))
    np.testing.assert_array_equal(s.P0_array, np.zeros((2, 2)))
    assert isinstance(s.Qn, tuple) and hash(s) == hash(KalmanSettings.table2())
    s2 = KalmanSettings(Qn=np.eye(2), R=np.array([[2.0]]), x0=np.array([1.0, 2.0]), P0=np.eye(2))
    assert s2.R == 2.0 and s2.x0 == (1.0, 2.0) and s2.Qn == ((1.0, 0.0), (0.0, 1.0))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(Qn=((1.0, 0.5), (0.0, 1.0))), "Qn must be symmetric"),
        (dict(Qn=((1.0, 0.0), (0.0, -1.0))), "Qn must be positive semi-definite"),
        (dict(Qn=np.ones((2, 3))), r"Qn must be a square array"),
        (dict(Qn=np.eye(3), x0=(0.0, 0.0)), r"x0 must have shape \(3,\)"),
        (dict(P0=((1.0, 2.0), (2.0, 1.0))), "P0 must be positive semi-definite"),
        (dict(R=0.0), "R must be"),
        (dict(R=-1.0), "R must be"),
        (dict(R="big"), "R must be"),
        (dict(R=np.ones(2)), "R must be"),
        (dict(x0=(0.0, 0.0, 0.0)), r"x0 must have shape \(2,\)"),
        (dict(x0=(np.nan, 0.0)), "x0 must be finite"),
    ],
)
def test_settings_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        KalmanSettings(**kwargs)


# --------------------------------------------------------------------------- algebra
def _second_setting(seed: int = 7) -> KalmanSettings:
    rng = np.random.default_rng(seed)
    return KalmanSettings(
        Qn=_random_psd(rng, np.array([1e-3, 1.0])),
        R=0.3,
        x0=(0.5, -1.0),
        P0=_random_psd(rng, np.array([0.1, 10.0])),
    )


@pytest.mark.parametrize("settings", [KalmanSettings.table2(), _second_setting()], ids=["table2", "random"])
def test_gain_converges_to_steady_state(model, settings: KalmanSettings) -> None:
    F, B, H = model
    N = 400
    rng = np.random.default_rng(3)
    res = kalman_filter(rng.standard_normal(N), rng.standard_normal(N), F, B, H, settings)
    K_inf = steady_state_gain(F, H, settings.Qn_array, settings.R)
    assert K_inf.shape == (2,)
    np.testing.assert_allclose(res.gain[-50:], np.broadcast_to(K_inf, (50, 2)), rtol=1e-8, atol=0)
    # the gain is P_pred H' / (H P_pred H' + R)
    Hv = H.ravel()
    PH = res.P_pred @ Hv
    np.testing.assert_allclose(res.gain, PH / (PH @ Hv + settings.R)[:, None], rtol=1e-12, atol=1e-300)


def test_table2_zero_prior_covariance(model) -> None:
    F, B, H = model
    s = KalmanSettings.table2()
    y = np.array([3.0, 1.0, 2.0])
    res = kalman_filter(y, np.zeros(3), F, B, H, s)
    # P0 = 0 -> zero gain at k = 0: the estimate stays at x0
    np.testing.assert_array_equal(res.gain[0], [0.0, 0.0])
    np.testing.assert_array_equal(res.x_filt[0], [0.0, 0.0])
    np.testing.assert_array_equal(res.P_pred[1], s.Qn_array)
    assert np.all(np.isfinite(res.P_filt))
    sm = rts_smoother(res, F, B, np.zeros(3), s.Qn_array)
    assert np.all(np.isfinite(sm.x_smooth)) and np.all(np.isfinite(sm.P_smooth))


def test_one_step_functions_match_loop(model) -> None:
    F, B, H = model
    s = _second_setting()
    y, u = np.array([0.3, -0.1]), np.array([0.2, 0.0])
    x, P, K = kf_update(s.x0_array, s.P0_array, y[0], H, s.R)
    x, P = kf_predict(x, P, F, B, u[0], s.Qn_array)
    res = kalman_filter(y, u, F, B, H, s)
    np.testing.assert_allclose(res.x_pred[1], x, rtol=1e-12)
    np.testing.assert_allclose(res.P_pred[1], P, rtol=1e-12)
    np.testing.assert_allclose(res.gain[0], K, rtol=1e-12)


def test_filter_and_smoother_equal_batch_posterior(model) -> None:
    F, B, H = model
    Qn = np.diag([1e-4, 1.0])
    s = KalmanSettings(Qn=Qn, R=0.05**2, x0=(0.1, 0.0), P0=np.diag([1e-2, 1.0]))
    N = 40
    u = 0.3 * np.sin(np.linspace(0, 3, N))
    _, y = _simulate(F, B, u, Qn, 0.05, seed=11)
    res = kalman_filter(y, u, F, B, H, s)
    sm = rts_smoother(res, F, B, u, s.Qn_array)
    mean, cov = _batch_posterior(y, u, F, B, H, Qn, s.R, s.x0_array, s.P0_array)
    np.testing.assert_allclose(sm.x_smooth, mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(sm.P_smooth, cov, rtol=1e-7, atol=1e-12)
    # filtered estimate at k = the batch posterior given y[0..k] only
    for k in (0, 5, N - 1):
        m_k, c_k = _batch_posterior(y[: k + 1], u[: k + 1], F, B, H, Qn, s.R, s.x0_array, s.P0_array)
        np.testing.assert_allclose(res.x_filt[k], m_k[-1], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(res.P_filt[k], c_k[-1], rtol=1e-7, atol=1e-12)
    np.testing.assert_array_equal(sm.x_smooth[-1], res.x_filt[-1])


def test_class_equals_functional(model) -> None:
    F, B, H = model
    for s in (KalmanSettings.table2(), _second_setting()):
        rng = np.random.default_rng(5)
        N = 300
        y, u = rng.standard_normal(N), rng.standard_normal(N)
        res = kalman_filter(y, u, F, B, H, s)
        kf = KalmanFilter(F, B, H, s)
        xs, Ps = [], []
        for k in range(N):
            kf.step(None if k == 0 else u[k - 1], y[k])
            xs.append(kf.x.copy())
            Ps.append(kf.P.copy())
        np.testing.assert_allclose(np.array(xs), res.x_filt, rtol=1e-12, atol=1e-12 * np.abs(res.x_filt).max())
        np.testing.assert_allclose(np.array(Ps), res.P_filt, rtol=1e-12, atol=1e-12 * np.abs(res.P_filt).max())
        np.testing.assert_allclose(kf.K, res.gain[-1], rtol=1e-12)
        kf.reset()
        np.testing.assert_array_equal(kf.x, s.x0_array)
        np.testing.assert_array_equal(kf.P, s.P0_array)
        # predict / update separately give the prior then the posterior
        kf.update(y[0])
        kf.predict(u[0])
        np.testing.assert_allclose(kf.x, res.x_pred[1], rtol=1e-12, atol=1e-15)


def test_results_are_read_only(model) -> None:
    F, B, H = model
    res = kalman_filter(np.zeros(5), np.zeros(5), F, B, H, KalmanSettings.table2())
    assert isinstance(res, KalmanResult)
    with pytest.raises(ValueError):
        res.x_filt[0, 0] = 1.0
    assert res.x_filt.shape == (5, 2) and res.P_filt.shape == (5, 2, 2)
    assert res.x_pred.shape == (5, 2) and res.P_pred.shape == (5, 2, 2)


# --------------------------------------------------------------------------- estimation quality
def test_smoother_beats_filter_beats_measurement(model) -> None:
    F, B, H = model
    N = 6000
    t = np.arange(N) * TS
    u = 0.5 * np.sin(2 * np.pi * 0.5 * t) * (1 - np.exp(-t / 0.2))
    Qn = np.diag([1e-6, 1e-1])  # mm^2, (mm/s)^2 per sample
    r_std = 0.05  # mm
    x, y = _simulate(F, B, u, Qn, r_std, seed=42)
    s = KalmanSettings(Qn=Qn, R=r_std**2)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    e_meas = rms(y - x[:, 0])
    e_kf = rms(filter_trial(y, u, F, B, H, s, mode="kalman") - x[:, 0])
    e_rts = rms(filter_trial(y, u, F, B, H, s, mode="rts") - x[:, 0])
    assert e_rts < e_kf < e_meas
    assert e_kf < 0.5 * e_meas  # measured: 0.050 -> 0.0136 -> 0.0080 mm
    # mean filter covariance is consistent with the actual error (within 20 %)
    res = kalman_filter(y, u, F, B, H, s)
    assert rms(res.x_filt[:, 0] - x[:, 0]) ** 2 == pytest.approx(np.mean(res.P_filt[1000:, 0, 0]), rel=0.2)


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "y,u,match",
    [
        (np.ones((3, 2)), np.ones(3), r"^y: expected a 1-D signal, got shape \(3, 2\)"),
        (np.ones(3), np.ones((3, 2)), r"^u must be 1-D of shape \(N,\) or \(N, 1\)"),
        (np.ones(3), np.ones(4), "same length"),
        (np.array([1.0, np.nan]), np.ones(2), r"^y: expected finite values, found NaN or inf at sample 1"),
        (np.ones(2), np.array([np.inf, 0.0]), r"^u must be finite"),
        (np.ones(0), np.ones(0), r"^y: expected a non-empty signal"),
    ],
)
def test_bad_signals(model, y, u, match) -> None:
    F, B, H = model
    with pytest.raises(SignalError, match=match):
        kalman_filter(y, u, F, B, H, KalmanSettings.table2())
    with pytest.raises(SignalError, match=match):
        filter_trial(y, u, F, B, H, KalmanSettings.table2(), mode="rts")


def test_bad_model_mode_and_smoother_provenance(model) -> None:
    F, B, H = model
    s = KalmanSettings.table2()
    y = u = np.zeros(4)
    with pytest.raises(ParameterError, match=r"F must have shape \(2, 2\)"):
        kalman_filter(y, u, np.eye(3), B, H, s)
    with pytest.raises(ParameterError, match="B must have shape"):
        kalman_filter(y, u, F, np.ones(3), H, s)
    with pytest.raises(ParameterError, match="H must have shape"):
        kalman_filter(y, u, F, B, np.ones((2, 2)), s)
    with pytest.raises(ParameterError, match="settings must be a KalmanSettings"):
        kalman_filter(y, u, F, B, H, {"R": 1.0})  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="mode must be 'kalman' or 'rts'"):
        filter_trial(y, u, F, B, H, s, mode="ukf")  # type: ignore[arg-type]
    rng = np.random.default_rng(1)
    y, u = rng.standard_normal(20), rng.standard_normal(20)
    res = kalman_filter(y, u, F, B, H, s)
    with pytest.raises(ParameterError, match="result was not produced"):
        rts_smoother(res, F, B, u, 2 * s.Qn_array)
    with pytest.raises(ParameterError, match="result was not produced"):
        rts_smoother(res, F, B, u + 1.0, s.Qn_array)
    with pytest.raises(SignalError, match="u must have the filter's length"):
        rts_smoother(res, F, B, u[:-1], s.Qn_array)
    with pytest.raises(ParameterError, match="R must be > 0"):
        steady_state_gain(F, H, s.Qn_array, 0.0)
    kf = KalmanFilter(F, B, H, s)
    with pytest.raises(SignalError, match="y must be a finite"):
        kf.update(float("nan"))
    with pytest.raises(SignalError, match="u must be a finite"):
        kf.predict(float("inf"))


def test_singular_process_noise_smoother_uses_pinv(model) -> None:
    F, B, H = model
    # Qn singular and P0 = 0: P_pred[1] = Qn is singular; the smoother must stay finite
    s = KalmanSettings(Qn=np.diag([0.0, 1.0]), R=0.01)
    rng = np.random.default_rng(2)
    y, u = rng.standard_normal(30), rng.standard_normal(30)
    res = kalman_filter(y, u, F, B, H, s)
    sm = rts_smoother(res, F, B, u, s.Qn_array)
    assert np.all(np.isfinite(sm.x_smooth)) and np.all(np.isfinite(sm.P_smooth))
    assert np.all(np.linalg.eigvalsh(sm.P_smooth) > -1e-9)


# --------------------------------------------------------------------------- n states, several inputs
DPLANT = dict(M=1.0, C=60.0, Ks=200.0, gain=80.0, ts=TS)


def _batch_posterior_n(y, U, F, B, H, Qn, R, x0, P0):
    """Posterior mean / marginal covariances of all states of an n-state model by one dense
    least-squares solve (the independent route; small N only)."""
    N, n = y.size, F.shape[0]
    Qi, P0i = np.linalg.inv(Qn), np.linalg.inv(P0)
    Hv = H.reshape(n)
    A = np.zeros((n * N, n * N))
    g = np.zeros(n * N)
    A[:n, :n] += P0i
    g[:n] += P0i @ x0
    for k in range(N):
        s = slice(n * k, n * k + n)
        A[s, s] += np.outer(Hv, Hv) / R
        g[s] += Hv * y[k] / R
        if k + 1 < N:
            t = slice(n * k + n, n * k + 2 * n)
            bu = B @ U[k]
            A[t, t] += Qi
            A[s, s] += F.T @ Qi @ F
            A[s, t] -= F.T @ Qi
            A[t, s] -= Qi @ F
            g[t] += Qi @ bu
            g[s] -= F.T @ Qi @ bu
    cov = np.linalg.inv(A)
    mean = cov @ g
    return mean.reshape(N, n), np.array([cov[n * k:n * k + n, n * k:n * k + n] for k in range(N)])


def _dist_settings(N_conv_fast: bool = True) -> KalmanSettings:
    Qn = np.diag([1e-6, 1.0, 4.0])  # mm^2, (mm/s)^2, N^2 per sample
    return KalmanSettings(Qn=Qn, R=0.02**2, x0=(0.05, 0.0, 1.0), P0=np.diag([1e-3, 1.0, 25.0]))


def test_disturbance_model_discretization() -> None:
    F, B, H = actuator_disturbance_model(**DPLANT)
    M, C, Ks, gain = 1.0, 60.0, 200.0, 80.0
    A = np.array([[0.0, 1.0, 0.0], [-Ks / M, -C / M, -1000.0 / M], [0.0, 0.0, 0.0]])
    Bc = np.array([[0.0, 0.0], [1000.0 * gain / M, -1000.0 / M], [0.0, 0.0]])
    Fd, Bd, *_ = scipy.signal.cont2discrete((A, Bc, np.eye(3), np.zeros((3, 2))), TS, method="zoh")
    np.testing.assert_allclose(F, Fd, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(B, Bd, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(H, [[1.0, 0.0, 0.0]])
    # the position/velocity block is the two-state model; the known force acts like -d
    F2, B2, _ = actuator_two_state_model(**DPLANT)
    np.testing.assert_allclose(F[:2, :2], F2, rtol=1e-12)
    np.testing.assert_allclose(B[:2, :1], B2, rtol=1e-12)
    np.testing.assert_allclose(F[2], [0.0, 0.0, 1.0])  # random walk
    Fg, _, _ = actuator_disturbance_model(**DPLANT, tau_s=0.02)
    assert Fg[2, 2] == pytest.approx(np.exp(-TS / 0.02), rel=1e-12)
    with pytest.raises(ParameterError, match=r"^tau_s"):
        actuator_disturbance_model(**DPLANT, tau_s=0.0)


@pytest.mark.parametrize("N", [30, 400])
def test_n_state_filter_and_smoother_equal_batch_posterior(N: int) -> None:
    """Three states, two inputs (command and a known force): the KF at each k and the RTS smoother equal
    the dense least-squares posterior; N = 400 runs past the gain convergence (the modal lfilter path)."""
    F, B, H = actuator_disturbance_model(**DPLANT)
    s = _dist_settings()
    rng = np.random.default_rng(21)
    U = np.column_stack([0.3 * np.sin(np.linspace(0, 6, N)), 5.0 * np.sign(np.sin(np.linspace(0, 9, N)))])
    y = 0.1 * np.sin(np.linspace(0, 4, N)) + 0.02 * rng.standard_normal(N)
    res = kalman_filter(y, U, F, B, H, s)
    if N == 400:
        assert 0 < res.converged_at < N  # both paths are exercised
    else:
        assert res.converged_at == N
    sm = rts_smoother(res, F, B, U, s.Qn_array)
    mean, cov = _batch_posterior_n(y, U, F, B, H, s.Qn_array, s.R, s.x0_array, s.P0_array)
    scale = np.abs(mean).max(axis=0)
    np.testing.assert_allclose(sm.x_smooth, mean, rtol=0, atol=1e-9 * scale.max())
    np.testing.assert_allclose(sm.P_smooth, cov, rtol=1e-7, atol=1e-10 * np.abs(cov).max())
    for k in (0, 7, N - 1):
        m_k, c_k = _batch_posterior_n(y[: k + 1], U[: k + 1], F, B, H, s.Qn_array, s.R, s.x0_array, s.P0_array)
        np.testing.assert_allclose(res.x_filt[k], m_k[-1], rtol=0, atol=1e-9 * scale.max())
        np.testing.assert_allclose(res.P_filt[k], c_k[-1], rtol=1e-7, atol=1e-10 * np.abs(c_k[-1]).max())


def test_steady_state_gain_independent_routes() -> None:
    """DARE gain (scipy.linalg.solve_discrete_are) = fixed point of the Riccati recursion iterated by hand
    = the time-varying gains once converged; the steady-state filter = a plain loop with the constant gain."""
    F, B, H = actuator_disturbance_model(**DPLANT)
    s = _dist_settings()
    K = steady_state_gain(F, H, s.Qn_array, s.R)
    P = np.eye(3)
    Hv = H.ravel()
    for _ in range(20000):
        S = Hv @ P @ Hv + s.R
        P = F @ (P - np.outer(P @ Hv, Hv @ P) / S) @ F.T + s.Qn_array
    K_iter = P @ Hv / (Hv @ P @ Hv + s.R)
    np.testing.assert_allclose(K, K_iter, rtol=1e-9)
    N = 600
    rng = np.random.default_rng(4)
    y, U = rng.standard_normal(N), rng.standard_normal((N, 2))
    res = kalman_filter(y, U, F, B, H, s)
    np.testing.assert_allclose(res.gain[-1], K, rtol=1e-10)
    ss = kalman_filter(y, U, F, B, H, s, gain="steady-state")
    assert ss.converged_at == 0
    np.testing.assert_array_equal(ss.gain, np.broadcast_to(K, (N, 3)))
    x = s.x0_array.copy()
    xs = []
    for k in range(N):
        if k:
            x = F @ x + B @ U[k - 1]
        x = x + K * (y[k] - Hv @ x)
        xs.append(x)
    np.testing.assert_allclose(ss.x_filt, np.array(xs), rtol=0, atol=1e-10 * np.abs(xs).max())
    # the smoother of the steady-state filter equals the plain backward recursion with its constant gain
    sm = rts_smoother(ss, F, B, U, s.Qn_array)
    Pp = ss.P_pred[0]
    Cg = ss.P_filt[0] @ F.T @ np.linalg.inv(Pp)
    x_s = ss.x_filt[-1].copy()
    back = [x_s]
    for k in range(N - 2, -1, -1):
        x_s = ss.x_filt[k] + Cg @ (x_s - ss.x_pred[k + 1])
        back.append(x_s)
    np.testing.assert_allclose(sm.x_smooth, np.array(back[::-1]), rtol=0, atol=1e-9 * np.abs(back).max())
    with pytest.raises(ParameterError, match="gain must be"):
        kalman_filter(y, U, F, B, H, s, gain="fixed")  # type: ignore[arg-type]


def test_n_state_class_equals_functional() -> None:
    F, B, H = actuator_disturbance_model(**DPLANT)
    s = _dist_settings()
    rng = np.random.default_rng(8)
    N = 250
    y, U = rng.standard_normal(N), rng.standard_normal((N, 2))
    res = kalman_filter(y, U, F, B, H, s)
    kf = KalmanFilter(F, B, H, s)
    xs = [kf.step(None if k == 0 else U[k - 1], y[k]) for k in range(N)]
    np.testing.assert_allclose(np.array(xs), res.x_filt, rtol=0, atol=1e-10 * np.abs(res.x_filt).max())
    np.testing.assert_allclose(kf.P, res.P_filt[-1], rtol=1e-9)
    with pytest.raises(SignalError, match=r"2 value"):
        kf.predict(1.0)
    with pytest.raises(ParameterError, match=r"F must have shape \(3, 3\)"):
        KalmanFilter(np.eye(2), B, H, s)
    with pytest.raises(SignalError, match=r"shape \(N, 2\)"):
        kalman_filter(y, y, F, B, H, s)


def test_disturbance_state_removes_a_force_bias() -> None:
    """A constant unknown force of 20 N on the actuator: the two-state filter (Table 2) is biased, the
    force-augmented filter is not and estimates the force."""
    F, B, H = actuator_disturbance_model(**DPLANT)
    N = 3000
    rng = np.random.default_rng(13)
    t = np.arange(N) * TS
    v = 0.6 * np.sin(2 * np.pi * 1.0 * t)
    d = 20.0 * np.ones(N)
    x = np.zeros((N, 3))
    for k in range(N - 1):
        x[k + 1] = F @ x[k] + B @ np.array([v[k], d[k]])
    y = x[:, 0] + 0.01 * rng.standard_normal(N)
    F2, B2, H2 = actuator_two_state_model(**DPLANT)
    e2 = filter_trial(y, v, F2, B2, H2, KalmanSettings.table2()) - x[:, 0]
    sd = KalmanSettings(Qn=np.diag([0.0, 1.0, 1.0]), R=1e-4)
    X = estimate_states(y, np.column_stack([v, np.zeros(N)]), F, B, H, sd)
    e3 = X[:, 0] - x[:, 0]
    late = slice(1000, None)
    assert abs(np.mean(e2[late])) > 0.05  # measured: 0.30 mm of bias
    assert abs(np.mean(e3[late])) < 2e-3
    raw = np.sqrt(np.mean((y - x[:, 0])[late] ** 2))
    assert np.sqrt(np.mean(e3[late] ** 2)) < 0.8 * raw  # measured: 0.0072 against 0.0100 mm
    assert np.mean(X[late, 2]) == pytest.approx(20.0, abs=0.5)


# --------------------------------------------------------------------------- the loop's filter settings
def test_filter_settings_defaults_and_validation() -> None:
    from nnilc_opt.errors import ConfigError
    from nnilc_opt.loop import DISTURBANCE_QN, TABLE2_QN, FilterSettings
    from nnilc_opt.plant import Sensor, rig_preset

    rig = rig_preset().with_(sensor=Sensor(noise_std_mm=0.03))
    fs = FilterSettings(mode="kalman")
    assert fs.Qn == TABLE2_QN and fs.r_for(rig) == 1.0
    fd = FilterSettings(mode="kalman", model="disturbance")
    assert fd.Qn == DISTURBANCE_QN
    assert fd.r_for(rig) == pytest.approx(0.03 ** 2 + (400 / 2 ** 16) ** 2 / 12, rel=1e-12)
    assert FilterSettings(mode="rts", model="disturbance", R=0.5).r_for(rig) == 0.5
    for kw, needle in ((dict(model="ukf"), "filter.model"), (dict(Qd=-1.0), "filter.Qd"),
                       (dict(tau_s=0.0), "filter.tau_s"), (dict(gain="fixed"), "filter.gain"),
                       (dict(disturbance="white"), "filter.disturbance"), (dict(Qn=np.eye(3)), "filter.Qn"),
                       (dict(Qn=((1.0, 0.0), (0.0, -1.0))), "positive semi-definite"), (dict(R=0.0), "R must be")):
        with pytest.raises(ConfigError, match=needle):
            FilterSettings(mode="kalman", **kw)


def test_config_filter_table() -> None:
    from nnilc_opt import config as C
    from nnilc_opt.errors import ConfigError

    base = {"task": {"reference": "sine:0.5:20"}, "law": {"type": "plant-inversion"}}
    cfg = C.parse_config({**base, "filter": {"mode": "rts", "model": "trial-to-trial", "Qd": 0.02, "R": 1e-4,
                                             "disturbance": "gauss-markov", "tau_s": 0.02, "gain": "steady-state"}})
    fs = cfg.variants[0].filter
    assert (fs.mode, fs.model, fs.Qd, fs.R, fs.disturbance, fs.tau_s, fs.gain) == \
        ("rts", "trial-to-trial", 0.02, 1e-4, "gauss-markov", 0.02, "steady-state")
    for bad, needle in (({"Qd": -1.0}, "filter.Qd"), ({"tau_s": 0}, "filter.tau_s"), ({"gain": "x"}, "filter.gain"),
                        ({"model": "dist"}, "filter.model"), ({"Qd": "big"}, "filter.Qd")):
        with pytest.raises(ConfigError, match=needle):
            C.parse_config({**base, "filter": {"mode": "kalman", **bad}})


def _linear_trial(u_scale: float = 0.2):
    from nnilc_opt.loop import LinearPlant
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.signals import Reference

    rig = rig_preset(friction="none")
    N = 1500
    r = Reference(frequency_hz=1.0, duration_s=N * rig.ts).samples(rig.ts)
    u = u_scale * np.sin(np.linspace(0, 20, N))
    return rig, LinearPlant(rig, N).run(r, u, seed=0)


@pytest.mark.parametrize("model", ["actuator", "disturbance", "trial-to-trial"])
@pytest.mark.parametrize("mode", ["kalman", "rts"])
def test_filter_leaves_the_nominal_learned_map_unchanged(model: str, mode: str) -> None:
    """On the nominal linear loop without noise the innovation is zero: a filter whose model is the
    nominal actuator returns y exactly, so the learned map T = Q (I - L G) is unchanged (what
    nnilc_opt.stability checks); the kinematic model, with no input, does not."""
    from nnilc_opt.loop import FilterSettings, _filter_output

    rig, trial = _linear_trial()
    assert not trial.saturated.any()
    yf = _filter_output(FilterSettings(mode=mode, model=model), rig, trial)
    np.testing.assert_allclose(yf, trial.y, rtol=0, atol=1e-9 * np.abs(trial.y).max())
    yk = _filter_output(FilterSettings(mode=mode, model="kinematic"), rig, trial)
    assert np.abs(yk - trial.y).max() > 1e-4 * np.abs(trial.y).max()  # measured: 0.0092 mm of 20 mm (lag)


def test_trial_to_trial_uses_the_previous_estimate() -> None:
    """The prior in trial.meta is a known force: a prior of the true force (zero here) leaves y, a wrong
    prior moves the estimate; the filter records its smoothed force estimate for the next trial."""
    from nnilc_opt.errors import SignalError as SE
    from nnilc_opt.loop import FilterSettings, _filter_output

    rig, trial = _linear_trial()
    fs = FilterSettings(mode="kalman", model="trial-to-trial", Qd=1e-4)
    trial.meta["disturbance_prior_N"] = np.zeros(trial.N)
    y0 = _filter_output(fs, rig, trial)
    np.testing.assert_allclose(y0, trial.y, rtol=0, atol=1e-9 * np.abs(trial.y).max())
    np.testing.assert_allclose(trial.meta["disturbance_smoothed_N"], 0.0, atol=1e-6)
    trial.meta["disturbance_prior_N"] = 5.0 * np.ones(trial.N)
    y5 = _filter_output(fs, rig, trial)
    assert np.abs(y5 - trial.y).max() > 1e-3
    # the total force estimate comes back towards the truth (0 N) from the wrong 5 N prior
    assert abs(np.mean(trial.meta["disturbance_smoothed_N"][500:])) < 1.0
    trial.meta["disturbance_prior_N"] = np.ones(3)
    with pytest.raises(SE, match="disturbance_prior_N"):
        _filter_output(fs, rig, trial)


def test_friction_bias_removed_at_reversals() -> None:
    """On the LuGre simulator (PI only, no ILC) the Table-2 filter's position estimate is biased by the
    friction force; the force state removes the bias, the previous trial's force estimate as a known
    input reduces the error at the reversals further."""
    from nnilc_opt.loop import FilterSettings, SimulatedPlant, _filter_output
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.signals import Reference

    rig = rig_preset(friction="default")
    ref = Reference(frequency_hz=0.5, duration_s=3.0)
    r = ref.samples(rig.ts)
    plant = SimulatedPlant(rig)
    t1, t2 = plant.run(r, np.zeros(r.size), 1), plant.run(r, np.zeros(r.size), 2)
    rev = np.flatnonzero(np.diff(np.sign(np.diff(r))) != 0) + 1
    win = np.zeros(r.size, bool)
    for k in rev:
        win[k - 50:k + 50] = True
    rms = lambda e: float(np.sqrt(np.mean(e[win] ** 2)))  # noqa: E731
    e_raw = rms(t2.y - t2.y_true)
    e_t2 = rms(_filter_output(FilterSettings(mode="kalman"), rig, t2) - t2.y_true)
    e_d = rms(_filter_output(FilterSettings(mode="kalman", model="disturbance"), rig, t2) - t2.y_true)
    _filter_output(FilterSettings(mode="kalman", model="trial-to-trial", Qd=0.01), rig, t1)
    t2.meta["disturbance_prior_N"] = t1.meta["disturbance_smoothed_N"]
    e_tt = rms(_filter_output(FilterSettings(mode="kalman", model="trial-to-trial", Qd=0.01), rig, t2) - t2.y_true)
    assert e_t2 > 10 * e_raw
    assert e_d < e_raw
    assert e_tt < e_d
