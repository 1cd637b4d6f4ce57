"""Tests of nnilc_opt.filters: exact lifted form, adjoint, design numbers, validation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from scipy.sparse.linalg import LinearOperator

from nnilc_opt.errors import ParameterError, SignalError, StabilityConfigError
from nnilc_opt.filters import QFilter, butterworth_coefficients, paper_eq20_coefficients

TS = 1e-3
N = 300


def _filters() -> list[QFilter]:
    return [
        QFilter.paper_eq20(ts=TS, zero_phase=True),
        QFilter.paper_eq20(ts=TS, zero_phase=False),
        QFilter.butterworth(4, 70.0, TS, zero_phase=True),
        QFilter.butterworth(4, 70.0, TS, zero_phase=False),
    ]


FILTERS = _filters()
IDS = [f"{q.name}-{'zp' if q.zero_phase else 'causal'}" for q in FILTERS]


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# --------------------------------------------------------------------------- lifted algebra
@pytest.mark.parametrize("q", FILTERS, ids=IDS)
def test_apply_equals_dense(q: QFilter) -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal(N)
    assert _rel(q.apply(x), q.dense(N) @ x) < 1e-12


@pytest.mark.parametrize("q", FILTERS, ids=IDS)
def test_rapply_is_adjoint(q: QFilter) -> None:
    rng = np.random.default_rng(1)
    x, y = rng.standard_normal((2, N))
    lhs = float(np.dot(q.apply(x), y))
    rhs = float(np.dot(x, q.rapply(y)))
    assert abs(lhs - rhs) <= 1e-12 * np.linalg.norm(q.apply(x)) * np.linalg.norm(y)
    assert _rel(q.rapply(y), q.dense(N).T @ y) < 1e-12


ZP = [(f, i) for f, i in zip(FILTERS, IDS) if f.zero_phase]


@pytest.mark.parametrize("q", [f for f, _ in ZP], ids=[i for _, i in ZP])
def test_zero_phase_is_symmetric_psd_and_equals_TqT_Tq(q: QFilter) -> None:
    D = q.dense(N)
    np.testing.assert_allclose(D, D.T, rtol=0, atol=1e-15 * np.abs(D).max())
    assert np.linalg.eigvalsh(D).min() > -1e-12
    Tq = QFilter(q.b, q.a, q.ts, zero_phase=False).dense(N)
    np.testing.assert_allclose(D, Tq.T @ Tq, rtol=0, atol=1e-14 * np.abs(D).max())
    rng = np.random.default_rng(2)
    y = rng.standard_normal(N)
    np.testing.assert_array_equal(q.rapply(y), q.apply(y))


def test_zero_phase_is_exactly_forward_backward_lfilter() -> None:
    q = QFilter.paper_eq20(ts=TS)
    b, a = paper_eq20_coefficients()
    x = np.random.default_rng(3).standard_normal(N)
    expected = np.flip(scipy.signal.lfilter(b, a, np.flip(scipy.signal.lfilter(b, a, x))))
    np.testing.assert_array_equal(q.apply(x), expected)


def test_causal_is_lfilter_and_impulse_response_is_dense_first_column() -> None:
    q = QFilter.paper_eq20(ts=TS, zero_phase=False)
    b, a = paper_eq20_coefficients()
    x = np.random.default_rng(4).standard_normal(N)
    np.testing.assert_array_equal(q.apply(x), scipy.signal.lfilter(b, a, x))
    h = q.impulse_response(N)
    np.testing.assert_array_equal(q.dense(N)[:, 0], h)
    assert h[0] == pytest.approx(b[0] / a[0], rel=1e-15)


@pytest.mark.parametrize("q", FILTERS, ids=IDS)
def test_lifted_operator_agrees_with_dense(q: QFilter) -> None:
    op = q.lifted(N)
    assert isinstance(op, LinearOperator)
    assert op.shape == (N, N) and op.dtype == np.float64
    rng = np.random.default_rng(5)
    x = rng.standard_normal(N)
    X = rng.standard_normal((N, 3))
    D = q.dense(N)
    assert _rel(op @ x, D @ x) < 1e-12
    assert _rel(op.rmatvec(x), D.T @ x) < 1e-12
    assert _rel(op @ X, D @ X) < 1e-12
    assert _rel(op.H @ X, D.T @ X) < 1e-12


@pytest.mark.parametrize("q", FILTERS, ids=IDS)
def test_batch_apply_equals_per_row(q: QFilter) -> None:
    X = np.random.default_rng(6).standard_normal((4, 120))
    Y = q.apply(X)
    assert Y.shape == X.shape
    for i in range(X.shape[0]):
        np.testing.assert_allclose(Y[i], q.apply(X[i]), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(q.rapply(X)[i], q.rapply(X[i]), rtol=1e-14, atol=1e-15)


def test_delay_filter_with_short_numerator() -> None:
    # Q(z) = 1 / z: a pure one-sample delay (b shorter than a).
    q = QFilter(b=(1.0,), a=(1.0, 0.0), ts=TS, zero_phase=False)
    x = np.arange(1.0, 6.0)
    np.testing.assert_array_equal(q.apply(x), [0.0, 1.0, 2.0, 3.0, 4.0])
    f = np.array([0.0, 100.0])
    np.testing.assert_allclose(q.frequency_response(f), np.exp(-2j * np.pi * f * TS), rtol=1e-14)


def test_identity() -> None:
    q = QFilter.identity(TS)
    x = np.random.default_rng(7).standard_normal(50)
    np.testing.assert_array_equal(q.apply(x), x)
    np.testing.assert_array_equal(q.dense(5), np.eye(5))
    assert q.dc_gain() == 1.0 and q.is_stable()
    assert q.bandwidth_hz() == np.inf


# --------------------------------------------------------------------------- design numbers
def test_paper_eq20_dc_gain_and_bandwidth() -> None:
    b, a = paper_eq20_coefficients()
    np.testing.assert_array_equal(b, 1e-2 * np.array([0.3, 1, 2, 1, 0.3]))
    np.testing.assert_array_equal(a, [1, -2.61, 2.72, -1.31, 0.24])
    qc = QFilter.paper_eq20(ts=TS, zero_phase=False)
    qz = QFilter.paper_eq20(ts=TS, zero_phase=True)
    dc = b.sum() / a.sum()
    assert qc.dc_gain() == pytest.approx(dc, rel=1e-13)
    assert qc.dc_gain() == pytest.approx(1.15, rel=1e-12)
    assert qz.effective_dc_gain() == pytest.approx(dc**2, rel=1e-13)
    assert qc.frequency_response([0.0])[0] == pytest.approx(dc, rel=1e-13)
    # causal -3 dB point "near 76 Hz"
    f3 = qc.bandwidth_hz()
    assert f3 == pytest.approx(75.85, abs=0.01)
    assert qz.bandwidth_hz("causal") == f3
    assert abs(qc.frequency_response([f3])[0]) == pytest.approx(dc / np.sqrt(2), rel=1e-10)
    # zero-phase effective |Q|^2 has its half-power point lower
    f3z = qz.bandwidth_hz()
    assert f3z == pytest.approx(50.48, abs=0.01)
    assert qz.effective_frequency_response([f3z])[0].real == pytest.approx(dc**2 / np.sqrt(2), rel=1e-10)
    assert qc.is_stable() and np.max(np.abs(qc.poles())) == pytest.approx(0.8156, abs=1e-4)


@pytest.mark.parametrize("order,fc", [(1, 20.0), (2, 70.0), (4, 70.0), (6, 200.0)])
def test_butterworth_dc_and_cutoff(order: int, fc: float) -> None:
    q = QFilter.butterworth(order, fc, TS, zero_phase=False)
    assert q.dc_gain() == pytest.approx(1.0, rel=1e-10)
    assert q.bandwidth_hz() == pytest.approx(fc, rel=1e-9)
    assert abs(q.frequency_response([fc])[0]) == pytest.approx(1 / np.sqrt(2), rel=1e-10)
    qz = QFilter.butterworth(order, fc, TS, zero_phase=True)
    # causal half-power point is the effective -6 dB point
    assert qz.effective_frequency_response([fc])[0].real == pytest.approx(0.5, rel=1e-9)
    assert qz.bandwidth_hz() < fc


def test_frequency_response_matches_freqz() -> None:
    q = QFilter.paper_eq20(ts=TS)
    f = np.linspace(0, 500, 37)
    _, h = scipy.signal.freqz(np.asarray(q.b), np.asarray(q.a), worN=f, fs=1 / TS)
    np.testing.assert_allclose(q.frequency_response(f), h, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(q.effective_frequency_response(f).real, np.abs(h) ** 2, rtol=1e-10, atol=1e-14)
    assert np.all(q.effective_frequency_response(f).imag == 0.0)


def test_interior_response_matches_frequency_response() -> None:
    # Far from the ends, the zero-phase operator acts on a sinusoid as |Q|^2.
    q = QFilter.paper_eq20(ts=TS)
    n = 4000
    t = np.arange(n) * TS
    f0 = 40.0
    y = q.apply(np.sin(2 * np.pi * f0 * t))
    gain = q.effective_frequency_response([f0])[0].real
    mid = slice(1000, 3000)
    np.testing.assert_allclose(y[mid], gain * np.sin(2 * np.pi * f0 * t[mid]), atol=1e-8)


# --------------------------------------------------------------------------- validation
def test_unstable_q_raises_stability_config_error() -> None:
    with pytest.raises(StabilityConfigError, match=r"largest pole modulus is 1\.2"):
        QFilter(b=(1.0, 0.0), a=(1.0, -1.2), ts=TS)
    with pytest.raises(StabilityConfigError, match="pole modulus"):
        QFilter(b=(1.0, 0.0), a=(1.0, -1.0), ts=TS)  # integrator, on the circle


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(order=0, cutoff_hz=70.0, ts=TS), "order"),
        (dict(order=2.5, cutoff_hz=70.0, ts=TS), "order"),
        (dict(order=True, cutoff_hz=70.0, ts=TS), "order"),
        (dict(order=4, cutoff_hz=0.0, ts=TS), "cutoff_hz"),
        (dict(order=4, cutoff_hz=500.0, ts=TS), "cutoff_hz"),
        (dict(order=4, cutoff_hz=float("nan"), ts=TS), "cutoff_hz"),
        (dict(order=4, cutoff_hz=70.0, ts=0.0), "ts"),
    ],
)
def test_butterworth_bad_parameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        butterworth_coefficients(**kwargs)
    with pytest.raises(ParameterError, match=match):
        QFilter.butterworth(**kwargs)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(b=(1.0, np.nan), a=(1.0, -0.5)), "finite"),
        (dict(b=(1.0,), a=(0.0, 1.0)), r"a\[0\]"),
        (dict(b=(1.0, 0.0, 0.0), a=(1.0, -0.5)), "proper"),
        (dict(b=(), a=(1.0,)), "b"),
        (dict(b=(1.0,), a=(1.0,), ts=-1e-3), "ts"),
    ],
)
def test_qfilter_bad_construction(kwargs: dict, match: str) -> None:
    kwargs.setdefault("ts", TS)
    with pytest.raises(ParameterError, match=match):
        QFilter(**kwargs)


def test_bad_signals_raise_signal_error() -> None:
    q = QFilter.paper_eq20(ts=TS)
    x = np.ones(10)
    x[3] = np.nan
    with pytest.raises(SignalError, match="finite"):
        q.apply(x)
    with pytest.raises(SignalError, match="finite"):
        q.rapply(np.array([1.0, np.inf]))
    with pytest.raises(SignalError, match="shape"):
        q.apply(np.ones((2, 2, 2)))
    with pytest.raises(SignalError, match="finite"):
        q.frequency_response([np.nan])
    with pytest.raises(ParameterError, match="N: expected an integer >= 1"):
        q.lifted(0)
    with pytest.raises(ParameterError, match="of must be"):
        q.bandwidth_hz("both")  # type: ignore[arg-type]


def test_frozen_and_hashable() -> None:
    q = QFilter.paper_eq20(ts=TS)
    with pytest.raises(AttributeError):
        q.ts = 2e-3  # type: ignore[misc]
    assert hash(q) == hash(QFilter.paper_eq20(ts=TS))
    assert isinstance(q.b, tuple) and all(isinstance(v, float) for v in q.a)
