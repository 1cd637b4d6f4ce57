r"""Convergence conditions of an ILC loop: lifted, frequency-domain, robust over uncertainty.

One update of every law in :mod:`nnilc_opt.laws` is, on the linear loop, an affine map
of the learned signal. With the error :math:`e_j = e_0 - G u_j` (``e_0`` the error of
the feedback loop alone, ``G`` the lifted map from learned signal to output) and the
law's homogeneous part :math:`u_{j+1} = A u_j + B e_j` the **trial map** is

.. math::

    u_{j+1} - u_\infty = T\,(u_j - u_\infty), \qquad T = A - B G ,

which for the laws of the form :math:`u_{j+1} = Q(u_j + L e_j)` (paper Eq. 3) is
:math:`T = Q (I - L G)`. This module computes, for the exact operators the law runs
(its own ``learning_operator`` / ``delta``, the Q-filter's own ``apply``):

* **asymptotic convergence**, :math:`\rho(T) < 1` (Bristow, Tharayil, Alleyne, IEEE CSM
  26(3), 2006, "Stability"): exactly from the diagonal when ``T`` is lower-triangular
  Toeplitz (causal Q and causal-after-shift L), else by ARPACK / Arnoldi on the
  matrix-free operator, with a dense cross-check at small ``N``;
* **monotonic convergence** in the 2-norm, :math:`\|T\|_2 < 1` (same source,
  "Monotonic convergence"), the largest singular value of the matrix-free operator by
  Golub-Kahan-Lanczos bidiagonalization (FFT products, never a dense SVD);
* the **frequency-domain** condition
  :math:`\sup_\omega |Q(e^{j\omega})(1 - L(e^{j\omega})G(e^{j\omega}))| < 1`
  (Bristow et al. 2006; Norrlöf and Gunnarsson, IJC 75(14), 2002, for its relation to
  the lifted condition), the paper's Eq. 14 as printed, Harte's condition (paper Eq. 6;
  Harte, Hätönen, Owens, IJC 78(8), 2005) and the admissible range of the learning gain;
* the **norm-optimal** guarantees (Amann, Owens, Rogers, IEE Proc. D 143(2), 1996);
* **Q-filter sanity** and the converged error a DC gain :math:`Q(1) \ne 1` leaves
  (paper Eq. 11);
* **robustness** over an :class:`UncertaintySet` of true plants.

The relative degree
-------------------
A ZOH loop has :math:`h_0 = \dots = h_{d-1} = 0`: the last ``d`` samples of the learned
signal never reach the output within the horizon (the last ``d`` columns of ``G`` are
zero). When the trial map leaves that subspace invariant (causal or no Q), those
samples evolve on their own and never affect the error, so the conditions are
evaluated on the **head block** :math:`\bar T = P T P^{\mathsf T}` (the first
``N - d`` samples), and the tail block is reported separately (with ``Q = 1`` it is
the identity: the tail is simply never updated). Without that reduction every
``Q = 1`` loop would show :math:`\rho(T) = \|T\| = 1`.

Entry points
------------
:func:`check` (a rig model, a law, ``N``) and :func:`check_operators` (a learned-signal
to output system, a learning filter, a Q-filter) return a :class:`StabilityReport`;
``StabilityReport.to_json_dict()`` is what ``nnilc-opt check --json`` prints.
"""

from __future__ import annotations

import itertools
import math
import numbers
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Literal, Mapping, Sequence

import numpy as np
import scipy.linalg as sla
from scipy.sparse.linalg import ArpackError, ArpackNoConvergence, LinearOperator, eigs

from .errors import ParameterError, SamplingTimeError, SolverError, StabilityConfigError
from .filters import QFilter
from .laws.linear import (LearningFilter, LinearUpdate, advance as _advance, advance_adjoint as _advance_adjoint,
                          anticausal_filter as _anticausal_T, causal_filter as _causal_T, delay as _delay,
                          dot_test as _dot_test, filter_update, freqresp, noilc_solver, pick_adjoint as _pick_adjoint,
                          scaled_update as _scaled)
from .lifted import LiftedLoop, ToeplitzOperator, markov_parameters
from .plant import Actuator, DiscreteSS, Rig, closed_loop

__all__ = [
    "LearningFilter",
    "LinearUpdate",
    "UncertaintySet",
    "UncertainMember",
    "LiftedResult",
    "FrequencyResult",
    "HarteResult",
    "QSanity",
    "NormOptimalResult",
    "RobustResult",
    "StabilityReport",
    "as_qfilter",
    "law_update",
    "linear_workspace",
    "filter_update",
    "freqresp",
    "lanczos_svd",
    "arnoldi_ritz",
    "trial_map",
    "lifted_analysis",
    "frequency_analysis",
    "gain_interval",
    "q_sanity",
    "noilc_analysis",
    "noilc_solver",
    "check_operators",
    "check",
    "bench_cases",
]

#: Relative tolerance used to decide that Markov parameters are structurally zero.
_ZERO_TOL = 1e-12


# =============================================================================
# small helpers
# =============================================================================
def _as_int(name: str, v: Any, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or int(v) < lo:
        raise StabilityConfigError(f"{name}: expected an integer >= {lo}, got {v!r}")
    return int(v)


def _as_float(name: str, v: Any, *, lo: float | None = None, lo_open: bool = False, hi: float | None = None,
              hi_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)):
        raise StabilityConfigError(f"{name}: expected a finite number, got {v!r}")
    v = float(v)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise StabilityConfigError(f"{name}: expected a value {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise StabilityConfigError(f"{name}: expected a value {'<' if hi_open else '<='} {hi:g}, got {v!r}")
    return v


def _check_ts(name: str, ts: float, expected: float) -> None:
    if abs(float(ts) - float(expected)) > 1e-12 * float(expected):
        raise SamplingTimeError(f"{name}: expected the model's ts = {expected:g} s, got {ts:g} s")


def _finite_or_str(v):
    """JSON-safe float: non-finite values become the strings ``"inf"``, ``"-inf"``, ``"nan"``."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (numbers.Integral,)):
        return int(v)
    v = float(v)
    if math.isfinite(v):
        return v
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def _jsonify(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonify(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonify(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_jsonify(v) for v in obj.tolist()]
    if isinstance(obj, (str,)) or obj is None:
        return obj
    if isinstance(obj, (numbers.Number, np.bool_)):
        return _finite_or_str(obj)
    return str(obj)


# =============================================================================
# frequency responses
# =============================================================================
# =============================================================================
# Q filter from an object or raw coefficients
# =============================================================================
def as_qfilter(q: Any, ts: float, where: str = "q") -> QFilter | None:
    """A :class:`QFilter` from ``None``, a ``QFilter``, ``(b, a)`` or ``(b, a, zero_phase)``.

    Raw coefficients are in descending powers of z (paper Eq. 20 convention) and are
    applied zero-phase unless the third element says otherwise.

    Raises
    ------
    StabilityConfigError
        A Q with a pole on or outside the unit circle, an improper Q, malformed coefficients.
    SamplingTimeError
        A ``QFilter`` whose ``ts`` differs from ``ts``.
    """
    if q is None:
        return None
    if isinstance(q, QFilter):
        _check_ts(f"{where}.ts", q.ts, ts)
        return q
    if isinstance(q, (tuple, list)) and len(q) in (2, 3):
        zp = bool(q[2]) if len(q) == 3 else True
        try:
            return QFilter(tuple(np.atleast_1d(np.asarray(q[0], float))), tuple(np.atleast_1d(np.asarray(q[1], float))),
                           ts, zero_phase=zp, name="coefficients")
        except StabilityConfigError as exc:
            raise StabilityConfigError(f"{where}: unstable Q-filter: {exc}") from None
        except (ParameterError, ValueError, TypeError) as exc:
            raise StabilityConfigError(f"{where}: invalid Q-filter coefficients: {exc}") from None
    raise StabilityConfigError(f"{where}: expected None, a QFilter, (b, a) or (b, a, zero_phase), got {type(q).__name__}")


# =============================================================================
# learning operators and the homogeneous update
# =============================================================================
def _law_q(law, ws=None, ts: float | None = None):
    """The Q-filter a law runs: the prepared workspace's ``q`` if it has one, else ``law.resolved_q(ts)`` / ``law.q``."""
    if ws is not None and "q" in getattr(ws, "__dict__", {}):
        return ws.q
    if hasattr(law, "resolved_q"):
        return law.resolved_q(ts if ts is not None else ws.loop.dt)
    return getattr(law, "q", None)


def law_update(law, ws) -> LinearUpdate:
    """The :class:`LinearUpdate` of a prepared law: ``law.linear_form(ws)`` (what ``law.update`` does, without
    its affine terms). Every law owns its linear form (:mod:`nnilc_opt.laws.linear`); the checker has no
    per-law code, so a law defined anywhere (a test file) is checked as it is.

    Raises
    ------
    StabilityConfigError
        The law has no ``linear_form``, or it returns something else than a :class:`LinearUpdate`.
    """
    lf = getattr(law, "linear_form", None)
    if not callable(lf):
        raise StabilityConfigError(
            f"law: {type(law).__name__} has no linear_form(ws) -> LinearUpdate; the checker needs the law's linear "
            "form (its lifted trial-to-trial map, adjoint and frequency response, see nnilc_opt.laws.linear)")
    q = _law_q(law, ws)
    if q is not None:
        _check_ts(f"{type(law).__name__}.q.ts", q.ts, ws.loop.dt)
    upd = lf(ws)
    if not isinstance(upd, LinearUpdate):
        raise StabilityConfigError(f"{type(law).__name__}.linear_form: expected a LinearUpdate, got {type(upd).__name__}")
    return upd


def linear_workspace(law, model, N: int):
    """The workspace the law's linear form needs: ``law.linear_workspace(model, N)`` if it has one, else ``prepare``."""
    lw = getattr(law, "linear_workspace", None)
    return lw(model, N) if callable(lw) else law.prepare(model, N)


# =============================================================================
# Krylov building blocks
# =============================================================================
def lanczos_svd(op: LinearOperator, k: int = 1, *, m_max: int = 160, tol: float = 1e-9, seed: int = 0,
                check_every: int = 8) -> tuple[np.ndarray, np.ndarray, int]:
    r"""Largest singular values of a matrix-free operator by Golub-Kahan-Lanczos bidiagonalization.

    .. math::

        A V_m = U_m B_m, \qquad A^{\mathsf T} U_m = V_m B_m^{\mathsf T} + \beta_m v_{m+1} e_m^{\mathsf T},

    with full re-orthogonalization; the Ritz values (singular values of the bidiagonal
    :math:`B_m`) are lower bounds of the true ones and the residual of the Ritz triplet
    ``i`` is :math:`\beta_m |p_{m,i}|` (Golub and Van Loan, *Matrix Computations*, 4th ed.,
    Sec. 10.4). Stops when the top-``k`` residuals fall below ``tol * sigma_1``, when the
    top-``k`` values stagnate (relative change < 1e-13 over ``check_every`` steps: a
    cluster, whose value has converged even if its vectors have not), or at ``m_max``.
    Memory is :math:`O(m N)`.

    Returns
    -------
    s : ndarray, shape (k,)
        Ritz singular values, descending.
    residual : ndarray, shape (k,)
        Their residual norms.
    steps : int
        Number of bidiagonalization steps (each one ``matvec`` and one ``rmatvec``).
    """
    n_out, n_in = op.shape
    m_max = int(max(1, min(m_max, n_in, n_out)))
    k = int(max(1, min(k, m_max)))
    rng = np.random.default_rng(seed)
    V = np.zeros((m_max + 1, n_in))
    U = np.zeros((m_max, n_out))
    alpha = np.zeros(m_max)
    beta = np.zeros(m_max)
    v = rng.standard_normal(n_in)
    V[0] = v / np.linalg.norm(v)
    prev = None
    s = np.zeros(k)
    res = np.full(k, np.inf)
    m = 0
    for j in range(m_max):
        u = np.asarray(op.matvec(V[j]), float).reshape(-1)
        if j > 0:
            u -= beta[j - 1] * U[j - 1]
        for _ in range(2):
            u -= U[:j].T @ (U[:j] @ u)
        alpha[j] = np.linalg.norm(u)
        if alpha[j] <= 1e-300:
            m = j
            break
        U[j] = u / alpha[j]
        v = np.asarray(op.rmatvec(U[j]), float).reshape(-1) - alpha[j] * V[j]
        for _ in range(2):
            v -= V[: j + 1].T @ (V[: j + 1] @ v)
        beta[j] = np.linalg.norm(v)
        m = j + 1
        exhausted = beta[j] <= 1e-14 * max(alpha[: j + 1].max(), 1e-300)
        if not exhausted:
            V[j + 1] = v / beta[j]
        if exhausted or m % check_every == 0 or m == m_max:
            B = np.diag(alpha[:m]) + np.diag(beta[: m - 1], 1)
            P, sv, _ = np.linalg.svd(B)
            kk = min(k, m)
            s = sv[:kk]
            res = (0.0 if exhausted else beta[j]) * np.abs(P[-1, :kk])
            if exhausted or np.all(res <= tol * sv[0]):
                break
            if prev is not None and prev.size == kk and np.all(np.abs(s - prev) <= 1e-13 * sv[0]):
                break
            prev = s.copy()
    if m == 0:
        return np.zeros(k), np.zeros(k), 0
    if s.size < k:
        s = np.r_[s, np.zeros(k - s.size)]
        res = np.r_[res, np.zeros(k - res.size)]
    return s, res, m


def arnoldi_ritz(matvec: Callable, n: int, m: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    r"""Ritz values of an ``m``-step Arnoldi process (full re-orthogonalization) and their residuals.

    :math:`A V_m = V_m H_m + h_{m+1,m} v_{m+1} e_m^{\mathsf T}`; residual of the Ritz pair
    ``(θ_i, V_m y_i)`` is :math:`h_{m+1,m} |e_m^{\mathsf T} y_i|` (Saad, *Numerical Methods
    for Large Eigenvalue Problems*, 2nd ed., Sec. 6.2).
    """
    m = int(max(1, min(m, n)))
    rng = np.random.default_rng(seed)
    V = np.zeros((m + 1, n))
    H = np.zeros((m + 1, m))
    v = rng.standard_normal(n)
    V[0] = v / np.linalg.norm(v)
    mm = m
    for j in range(m):
        w = np.asarray(matvec(V[j]), float).reshape(-1)
        for _ in range(2):
            h = V[: j + 1] @ w
            w = w - V[: j + 1].T @ h
            H[: j + 1, j] += h
        H[j + 1, j] = np.linalg.norm(w)
        if H[j + 1, j] <= 1e-14 * max(np.abs(H[: j + 2, : j + 1]).max(), 1e-300):
            mm = j + 1
            break
        V[j + 1] = w / H[j + 1, j]
    lam, Y = np.linalg.eig(H[:mm, :mm])
    res = np.abs(H[mm, mm - 1]) * np.abs(Y[-1, :]) if mm < m or H[mm, mm - 1] > 0 else np.zeros(mm)
    return lam, res


# =============================================================================
# the trial map
# =============================================================================
def trial_map(G: ToeplitzOperator, upd: LinearUpdate) -> LinearOperator:
    r"""The matrix-free trial map :math:`T = A - B G` (:math:`= Q(I - LG)`) and its adjoint.

    ``matvec``: :math:`x \mapsto` ``upd.step(x, -G x)``; ``rmatvec``:
    :math:`y \mapsto A^{\mathsf T} y - G^{\mathsf T} B^{\mathsf T} y`.
    """
    N = G.N

    def mv(x):
        x = np.asarray(x, float).reshape(-1)
        return np.asarray(upd.step(x, -G.matvec(x)), float)

    def rmv(y):
        y = np.asarray(y, float).reshape(-1)
        a, b = upd.step_adjoint(y)
        return np.asarray(a, float) - G.rmatvec(b)

    return LinearOperator((N, N), matvec=mv, rmatvec=rmv, dtype=np.float64)


def _head_operator(T: LinearOperator, n: int) -> LinearOperator:
    """:math:`P T P^{\\mathsf T}`: the leading ``n x n`` block."""
    N = T.shape[0]

    def mv(x):
        xx = np.zeros(N)
        xx[:n] = np.ravel(x)
        return T.matvec(xx)[:n]

    def rmv(y):
        yy = np.zeros(N)
        yy[:n] = np.ravel(y)
        return T.rmatvec(yy)[:n]

    return LinearOperator((n, n), matvec=mv, rmatvec=rmv, dtype=np.float64)


def _relative_degree(h: np.ndarray) -> int:
    scale = np.max(np.abs(h)) if h.size else 0.0
    nz = np.flatnonzero(np.abs(h) > _ZERO_TOL * scale) if scale > 0 else np.array([], int)
    return int(nz[0]) if nz.size else int(h.size)


def _dense(op: LinearOperator) -> np.ndarray:
    n = op.shape[1]
    out = np.empty(op.shape)
    eye = np.eye(n)
    for i in range(n):
        out[:, i] = op.matvec(eye[:, i])
    return out


def _lt_inverse_column(h: np.ndarray) -> np.ndarray:
    r"""First column ``c`` of the inverse of the lower-triangular Toeplitz matrix of ``h`` (``h[0] != 0``).

    Newton iteration on power series, :math:`c \leftarrow c\,(2 - h c) \bmod z^{2m}`,
    with FFT products: :math:`O(N \log N)`. ``T(h)^{-1} = T(c)``.
    """
    from scipy.signal import fftconvolve  # lazy: scipy.signal costs ~0.5 s of import (docs/install.md)

    n = h.size
    c = np.array([1.0 / h[0]])
    m = 1
    with np.errstate(all="ignore"):
        while m < n:
            m2 = min(2 * m, n)
            hc = fftconvolve(h[:m2], c)[:m2]
            c = 2.0 * np.r_[c, np.zeros(m2 - m)] - fftconvolve(c, hc)[:m2]
            m = m2
            if not np.all(np.isfinite(c)):
                return c
    return c


# =============================================================================
# result types
# =============================================================================
@dataclass(frozen=True)
class LiftedResult:
    r"""Lifted-domain conditions of one trial map.

    Attributes
    ----------
    n : int
        Size of the analysed operator (``N - d`` when ``reduced``).
    reduced : bool
        True when the unobservable tail (last ``d`` samples of ``u``) is invariant and
        removed (see the module docstring).
    relative_degree : int
    spectral_radius : float
        :math:`\rho(\bar T)`; asymptotic convergence iff < 1.
    spectral_radius_method : str
        ``"diagonal"`` (exact, lower-triangular Toeplitz), ``"dense"``, ``"symmetric"``
        (:math:`\rho = \|T\|`), ``"closed-form"`` (norm-optimal), ``"arpack"`` or
        ``"arnoldi"`` (estimates for a non-normal operator).
    spectral_radius_exact : bool
    spectral_radius_upper : float
        A rigorous upper bound :math:`\min_k \|T^k\|^{1/k}` over the powers computed (at least ``k = 1``).
    tail_spectral_radius : float or None
        Spectral radius of the tail block (``None`` if not reduced).
    lifted_norm : float
        :math:`\|\bar T\|_2`; monotonic convergence of the learned signal iff < 1.
    lifted_norm_residual : float
    singular_values : tuple of float
        Top Ritz singular values (descending) for the spectrum plot.
    error_map_norm : float or None
        :math:`\|\tilde G \bar T \tilde G^{-1}\|_2`, the trial map of the error on the
        samples the learned signal reaches, when the error recursion is closed (reduced
        case); equal to ``lifted_norm`` when :math:`\bar T` is Toeplitz.
    asymptotic, monotonic : bool
    error_monotonic : bool or None
    timings : dict
    crosscheck : dict
        Dense values at small ``N`` and the other estimates.
    """

    n: int
    reduced: bool
    relative_degree: int
    spectral_radius: float
    spectral_radius_method: str
    spectral_radius_exact: bool
    spectral_radius_upper: float
    tail_spectral_radius: float | None
    lifted_norm: float
    lifted_norm_residual: float
    singular_values: tuple
    error_map_norm: float | None
    asymptotic: bool
    monotonic: bool
    error_monotonic: bool | None
    lanczos_steps: int = 0
    timings: dict = field(default_factory=dict)
    crosscheck: dict = field(default_factory=dict)
    notes: tuple = ()

    def to_json_dict(self) -> dict:
        return _jsonify({k: getattr(self, k) for k in (
            "n", "reduced", "relative_degree", "spectral_radius", "spectral_radius_method", "spectral_radius_exact",
            "spectral_radius_upper", "tail_spectral_radius", "lifted_norm", "lifted_norm_residual", "singular_values",
            "error_map_norm", "asymptotic", "monotonic", "error_monotonic", "lanczos_steps", "timings", "crosscheck",
            "notes")})


@dataclass(frozen=True, eq=False)
class FrequencyResult:
    r"""Frequency-domain conditions on a grid of ``freqs_hz`` (refined near the maxima).

    Attributes
    ----------
    frequency_condition : bool
        :math:`\sup_\omega |Q(1 - LG)| < 1` (Q the effective response: :math:`|Q|^2` when zero-phase).
    frequency_sup, worst_frequency_hz, frequency_margin : float
        The supremum, where it is attained, and ``1 - sup``.
    paper_eq14 : bool
        Paper Eq. 14 as printed: :math:`\sup|1 - LG| < \sup|1/Q|`.
    eq14_lhs, eq14_rhs : float
        :math:`\sup|1 - LG|` and :math:`\sup|1/Q|` (``inf`` when Q has a zero on the unit circle).
    freqs_hz, G, L, Q, T : ndarray
        The curves (``T = Q (1 - L G)``), kept for plotting; not in the JSON.
    """

    frequency_condition: bool
    frequency_sup: float
    worst_frequency_hz: float
    frequency_margin: float
    paper_eq14: bool
    eq14_lhs: float
    eq14_rhs: float
    freqs_hz: np.ndarray
    G: np.ndarray
    L: np.ndarray
    Q: np.ndarray
    T: np.ndarray

    def to_json_dict(self) -> dict:
        return _jsonify({k: getattr(self, k) for k in (
            "frequency_condition", "frequency_sup", "worst_frequency_hz", "frequency_margin", "paper_eq14",
            "eq14_lhs", "eq14_rhs")})


@dataclass(frozen=True)
class HarteResult:
    r"""Harte's condition, paper Eq. 6: :math:`\sup_\omega|1/\beta - \hat G^{-1}G| < 1/\beta`.

    Equivalent to :math:`|1 - \beta\Delta(\omega)| < 1` for all ω with
    :math:`\Delta = \hat G^{-1} G`, i.e. :math:`0 < \beta < \min_\omega 2\,\mathrm{Re}\,\Delta/|\Delta|^2`
    (requires :math:`\mathrm{Re}\,\Delta > 0` at every ω). It is the ``Q = 1`` condition.
    """

    condition: bool
    lhs: float
    rhs: float
    worst_frequency_hz: float
    beta_range: tuple | None

    def to_json_dict(self) -> dict:
        return _jsonify(self.__dict__)


@dataclass(frozen=True)
class QSanity:
    r"""Q-filter sanity: poles, DC gain, bandwidth and the converged error it implies.

    ``e_inf_gain_dc`` and ``e_inf_gain_ref`` are
    :math:`|E_\infty/(R - D)| = |(1 - Q)/(1 - Q(1 - LG))|` (paper Eq. 11) at DC and at
    the reference frequency, with Q the effective response; ``R - D`` is the error of
    the feedback loop alone.
    """

    name: str
    zero_phase: bool
    stable: bool
    max_pole_modulus: float
    dc_gain: float
    effective_dc_gain: float
    bandwidth_hz: float
    effective_bandwidth_hz: float
    dc_gain_ok: bool
    e_inf_gain_dc: float
    e_inf_gain_ref: float
    reference_hz: float
    notes: tuple = ()

    def to_json_dict(self) -> dict:
        return _jsonify(self.__dict__)


@dataclass(frozen=True)
class NormOptimalResult:
    r"""Guarantees of (constrained) norm-optimal ILC implied by the weights.

    With :math:`w_u = 0`, on a model-exact linear plant the error obeys
    :math:`e_{j+1} = (I + (w_e/w_{\Delta u}) G G^{\mathsf T})^{-1} e_j` (Amann, Owens, Rogers
    1996), so :math:`\|e_{j+1}\| \le r\,\|e_j\|` with the rate bound
    :math:`r = 1/(1 + (w_e/w_{\Delta u})\,\sigma_{\min}^2(\tilde G))` on the samples the learned
    signal reaches. With :math:`w_u > 0` the learned signal converges with rate
    :math:`w_{\Delta u}/(w_{\Delta u} + w_u + w_e \sigma^2_{\min})` to a biased limit.
    """

    we: float
    wdu: float
    wu: float
    sigma_min_G: float
    sigma_max_G: float
    rate_bound: float
    guaranteed_monotonic: bool
    constrained: bool
    conditions: tuple

    def to_json_dict(self) -> dict:
        return _jsonify(self.__dict__)


@dataclass(frozen=True)
class UncertaintySet:
    r"""A set of true plants around a rig: relative bounds and an unmodelled delay.

    Members are ``rig.with_(actuator=Actuator(M (1 + δ_M), C (1 + δ_C), Ks (1 + δ_Ks), gain (1 + δ_g)))``
    with :math:`|δ_x| \le` the bound, plus a delay of ``0..max_delay`` samples.

    Parameters
    ----------
    M, C, Ks, gain : float
        Relative bounds in [0, 1) (``gain`` is ``Kt*Ka``).
    max_delay : int
        Largest unmodelled delay, samples (>= 0).
    delay_location : {"output", "input"}
        ``"output"``: the delay acts on the learned-signal-to-output map as the ILC sees
        it (frequency response times :math:`z^{-d}`, lifted G shifted by ``d`` samples);
        ``"input"``: an actuator input delay inside the feedback loop (changes the
        closed loop, may destabilize it).
    method : {"grid", "montecarlo"}
    grid_points : int
        Points per uncertain parameter on the grid (>= 2; 3 gives {-b, 0, +b}).
    n : int
        Number of Monte-Carlo members.
    seed : int
        Seed of the Monte-Carlo draw (``numpy.random.default_rng(seed)``).
    include_nominal : bool
        Always include the unperturbed plant.
    """

    M: float = 0.2
    C: float = 0.2
    Ks: float = 0.2
    gain: float = 0.2
    max_delay: int = 0
    delay_location: Literal["output", "input"] = "output"
    method: Literal["grid", "montecarlo"] = "grid"
    grid_points: int = 3
    n: int = 64
    seed: int = 0
    include_nominal: bool = True

    def __post_init__(self):
        for f in ("M", "C", "Ks", "gain"):
            _as_float(f"uncertainty.{f}", getattr(self, f), lo=0.0, hi=1.0, hi_open=True)
        _as_int("uncertainty.max_delay", self.max_delay, 0)
        if self.delay_location not in ("output", "input"):
            raise StabilityConfigError(f"uncertainty.delay_location: expected 'output' or 'input', got {self.delay_location!r}")
        if self.method not in ("grid", "montecarlo"):
            raise StabilityConfigError(f"uncertainty.method: expected 'grid' or 'montecarlo', got {self.method!r}")
        _as_int("uncertainty.grid_points", self.grid_points, 2)
        _as_int("uncertainty.n", self.n, 1)
        _as_int("uncertainty.seed", self.seed, 0)
        if not isinstance(self.include_nominal, (bool, np.bool_)):
            raise StabilityConfigError(f"uncertainty.include_nominal: expected a bool, got {self.include_nominal!r}")

    @classmethod
    def from_mapping(cls, d: Mapping | None, where: str = "stability.uncertainty") -> "UncertaintySet | None":
        """Build from a config table (keys = the field names); ``None`` gives ``None``."""
        if d is None:
            return None
        if not isinstance(d, Mapping):
            raise StabilityConfigError(f"{where}: expected a table, got {type(d).__name__}")
        allowed = set(cls.__dataclass_fields__)
        unknown = set(d) - allowed
        if unknown:
            raise StabilityConfigError(f"{where}: unknown key(s) {sorted(unknown)}; expected some of {sorted(allowed)}")
        return cls(**dict(d))

    def members(self, rig: Rig) -> list["UncertainMember"]:
        """The members around ``rig`` (deterministic: the grid in product order, or the seeded draw)."""
        a = rig.actuator
        names = ("M", "C", "Ks", "gain")
        bounds = [getattr(self, k) for k in names]
        delays = list(range(self.max_delay + 1))
        rels: list[tuple] = []
        if self.method == "grid":
            axes = [np.linspace(-b, b, self.grid_points) if b > 0 else np.array([0.0]) for b in bounds]
            for combo in itertools.product(*axes, delays):
                rels.append(tuple(float(x) for x in combo[:4]) + (int(combo[4]),))
        else:
            rng = np.random.default_rng(self.seed)
            for _ in range(self.n):
                dlt = tuple(float(rng.uniform(-b, b)) if b > 0 else 0.0 for b in bounds)
                rels.append(dlt + (int(rng.integers(0, self.max_delay + 1)),))
        nominal = (0.0, 0.0, 0.0, 0.0, 0)
        if self.include_nominal and nominal not in rels:
            rels.insert(0, nominal)
        out = []
        for r in rels:
            act = Actuator(M=a.M * (1 + r[0]), C=a.C * (1 + r[1]), Ks=a.Ks * (1 + r[2]), gain=a.gain * (1 + r[3]))
            params = {"M": act.M, "C": act.C, "Ks": act.Ks, "gain": act.gain, "delay": r[4],
                      "dM": r[0], "dC": r[1], "dKs": r[2], "dgain": r[3]}
            out.append(UncertainMember(rig.with_(actuator=act), r[4], self.delay_location, params))
        return out


@dataclass(frozen=True, eq=False)
class UncertainMember:
    """One true plant of an :class:`UncertaintySet`."""

    rig: Rig
    delay: int
    delay_location: str
    params: dict

    def system(self) -> DiscreteSS:
        """Learned-signal -> output map of the member (with an input delay folded in if asked)."""
        return _member_system(self.rig, self.delay if self.delay_location == "input" else 0)

    def output_delay(self) -> int:
        return self.delay if self.delay_location == "output" else 0


def _member_system(rig: Rig, input_delay: int) -> DiscreteSS:
    p = rig.plant()
    if input_delay:
        n, dly = p.nx, int(input_delay)
        A = np.zeros((n + dly, n + dly))
        A[:n, :n] = p.A
        A[:n, n + dly - 1] = p.B[:, 0]
        for i in range(1, dly):
            A[n + i, n + i - 1] = 1.0
        B = np.zeros((n + dly, 1))
        B[n, 0] = 1.0
        C = np.hstack([p.C, np.zeros((1, dly))])
        p = DiscreteSS(A, B, C, np.zeros((1, 1)), p.dt)
    return closed_loop(p, rig.controller, rig.architecture).siso(0, 1)


@dataclass(frozen=True, eq=False)
class RobustResult:
    r"""The conditions over an :class:`UncertaintySet`.

    Attributes
    ----------
    n_members : int
    robust_frequency : bool
        The pointwise frequency condition holds for every member.
    worst_frequency_sup, worst_frequency_hz : float
    worst_frequency_parameters : dict
    worst_lifted_norm : float
        Largest :math:`\|\bar T\|` among the members evaluated in the lifted domain (the
        ``lifted_top_k`` worst by frequency sup, plus the nominal one).
    worst_parameters : dict
        Parameters of that member.
    worst_spectral_radius : float
    robust_monotonic, robust_asymptotic : bool
        Over the members evaluated in the lifted domain.
    margin : float
        ``1 - worst_lifted_norm``.
    beta_name : str
    beta_max : float or None
        Largest learning gain for which the frequency condition holds for every member
        (closed form, :func:`gain_interval`); ``beta_range`` the whole interval.
    beta_max_lifted_norm : float or None
        :math:`\|\bar T\|` at ``0.999 * beta_max`` of the member that binds there (largest
        frequency sup at that gain): the lifted verification of ``beta_max``.
    beta_max_lifted : float or None
        Largest gain with :math:`\|\bar T\| < 1` for the lifted-evaluated members
        (bisection; only with ``beta_search="lifted"``).
    verdict, verdict_reason : str
        The robust verdict from certified quantities (see :func:`certified_verdict`):
        ``"monotonic"`` needs the frequency condition on every member and
        :math:`\|\bar T\| + r < 1` on every lifted-evaluated member; ``"divergent"`` an
        unstable feedback loop or a certified ρ > 1 of the worst member; otherwise the
        worst member's certified verdict, or ``"undetermined"``.
    q_cutoff_max_hz : float or None
        Largest cut-off of the law's Q family (the same Butterworth order and phase, or
        the 4th-order zero-phase Butterworth when the law has no Q) for which the
        frequency condition holds over every member at the configured gain (every
        cut-off below it down to 1 Hz too); ``None`` if there is none or the Q is not a
        Butterworth. ``q_cutoff_hz`` is the configured one.
    unstable_members : int
        Members whose feedback loop itself is unstable (they fail every condition).
    members : tuple of dict
        Per-member parameters and frequency sup (and lifted values where computed).
    freqs_hz, T_worst, T_envelope : ndarray
        Worst-case curves for plotting.
    """

    n_members: int
    robust_frequency: bool
    worst_frequency_sup: float
    worst_frequency_hz: float
    worst_frequency_parameters: dict
    worst_lifted_norm: float
    worst_parameters: dict
    worst_spectral_radius: float
    robust_monotonic: bool
    robust_asymptotic: bool
    margin: float
    beta_name: str
    beta: float | None
    beta_max: float | None
    beta_range: tuple | None
    beta_max_lifted_norm: float | None
    beta_max_lifted: float | None
    unstable_members: int
    method: str
    seed: int
    members: tuple
    freqs_hz: np.ndarray
    T_nominal: np.ndarray
    T_worst: np.ndarray
    T_envelope: np.ndarray
    timings: dict = field(default_factory=dict)
    verdict: str = ""
    verdict_reason: str = ""
    q_cutoff_max_hz: float | None = None
    q_cutoff_family: str = ""
    q_cutoff_hz: float | None = None

    def to_json_dict(self, include_members: bool = True) -> dict:
        keys = ["verdict", "verdict_reason", "n_members", "robust_frequency", "worst_frequency_sup", "worst_frequency_hz",
                "worst_frequency_parameters", "worst_lifted_norm", "worst_parameters", "worst_spectral_radius",
                "robust_monotonic", "robust_asymptotic", "margin", "beta_name", "beta", "beta_max", "beta_range",
                "beta_max_lifted_norm", "beta_max_lifted", "q_cutoff_hz", "q_cutoff_max_hz", "q_cutoff_family",
                "unstable_members", "method", "seed", "timings"]
        d = {k: getattr(self, k) for k in keys}
        if include_members:
            d["members"] = list(self.members)
        return _jsonify(d)


def certified_verdict(lr: LiftedResult) -> tuple[str, str]:
    r"""The convergence verdict of a :class:`LiftedResult` from certified quantities only, and why.

    * ``"monotonic"``: :math:`\|\bar T\| + r_1 < 1` (Lanczos Ritz value plus its residual:
      the value has converged to below 1) and the tail bounded;
    * not monotonic: the Ritz value itself is :math:`\ge 1` (a Ritz value is a lower
      bound of :math:`\|\bar T\|`); then

      - ``"asymptotic (transient growth possible)"`` if ρ is exact (``diagonal``,
        ``symmetric``, ``closed-form``, a well-conditioned ``dense`` eigenvalue) and < 1,
        or a power bound :math:`(\|\bar T^k\| + r_k)^{1/k} < 1` (Gelfand: :math:`\rho \le
        \|T^k\|^{1/k}` for every k);
      - ``"divergent"`` if ρ is exact and > 1 (or the tail grows);
      - ``"undetermined"`` otherwise: ρ of a non-normal, non-triangular operator is only
        estimated (ARPACK / Arnoldi Ritz values of such operators sit anywhere in the
        pseudospectrum, Trefethen and Embree, *Spectra and Pseudospectra*, 2005), and no
        power bound computed is below 1;
    * ``"undetermined"`` when :math:`\|\bar T\| < 1 \le \|\bar T\| + r_1` (not converged
      to a side of 1).
    """
    norm, res = float(lr.lifted_norm), float(lr.lifted_norm_residual)
    tail_ok = lr.tail_spectral_radius is None or lr.tail_spectral_radius <= 1.0 + 1e-12
    exact = lr.spectral_radius_exact and lr.spectral_radius_method in ("diagonal", "symmetric", "closed-form", "dense")
    if norm + res < 1.0 and tail_ok:
        return "monotonic", f"||T|| = {norm:.6g} (Lanczos residual {res:.2g}) < 1"
    if not tail_ok:
        return "divergent", f"the last {lr.relative_degree} samples of the learned signal grow with rate " \
                            f"{lr.tail_spectral_radius:.4g}"
    if norm < 1.0:
        return "undetermined", (f"||T|| = {norm:.6g} < 1 but its Lanczos residual {res:.2g} reaches 1: "
                                "not converged to one side of 1")
    head = f"not monotonic: ||T|| >= {norm:.6g} (Ritz lower bound)"
    if exact:
        rho = float(lr.spectral_radius)
        if rho < 1.0:
            return "asymptotic (transient growth possible)", f"{head}; rho = {rho:.6g} < 1 ({lr.spectral_radius_method}, exact)"
        return "divergent", f"{head}; rho = {rho:.6g} >= 1 ({lr.spectral_radius_method}, exact)"
    best = None
    for key, val in lr.crosscheck.items():
        if key.startswith("norm_T^") and not key.endswith("_residual"):
            k = int(key[len("norm_T^"):])
            b = (float(val) + float(lr.crosscheck.get(f"{key}_residual", 0.0))) ** (1.0 / k)
            if best is None or b < best[1]:
                best = (k, b)
    if best is not None and best[1] < 1.0:
        return "asymptotic (transient growth possible)", (f"{head}; rho <= ||T^{best[0]}||^(1/{best[0]}) = {best[1]:.6g} "
                                                          "< 1 (certified bound)")
    bound = f"; the best power bound min_k ||T^k||^(1/k) = {best[1]:.6g} (k = {best[0]}) is >= 1" if best else ""
    return "undetermined", (f"{head}; rho estimated {lr.spectral_radius:.6g} by {lr.spectral_radius_method} on a "
                            f"non-normal operator is not certified{bound}")


@dataclass(frozen=True, eq=False)
class StabilityReport:
    r"""Everything :func:`check` found about one configured loop.

    The verdicts: ``asymptotic`` (:math:`\rho(\bar T) < 1`), ``monotonic``
    (:math:`\|\bar T\|_2 < 1`), ``frequency_condition``
    (:math:`\sup_\omega|Q(1 - LG)| < 1`), ``paper_eq14`` (Eq. 14 as printed, weaker),
    ``harte`` (Eq. 6, plant inversion only), ``robust`` (over an uncertainty set).
    """

    law: str
    N: int
    ts: float
    architecture: str
    lifted: LiftedResult
    frequency: FrequencyResult
    q: QSanity
    beta_name: str
    beta: float | None
    beta_range: tuple | None
    harte: HarteResult | None
    norm_optimal: NormOptimalResult | None
    robust: RobustResult | None
    timings: dict
    notes: tuple
    noise: "NoiseResult | None" = None

    # --- the headline numbers -------------------------------------------------
    @property
    def asymptotic(self) -> bool:
        return self.lifted.asymptotic

    @property
    def spectral_radius(self) -> float:
        return self.lifted.spectral_radius

    @property
    def monotonic(self) -> bool:
        return self.lifted.monotonic

    @property
    def lifted_norm(self) -> float:
        return self.lifted.lifted_norm

    @property
    def frequency_condition(self) -> bool:
        return self.frequency.frequency_condition

    @property
    def frequency_sup(self) -> float:
        return self.frequency.frequency_sup

    @property
    def worst_frequency_hz(self) -> float:
        return self.frequency.worst_frequency_hz

    @property
    def paper_eq14(self) -> bool:
        return self.frequency.paper_eq14

    @property
    def q_dc_gain(self) -> float:
        return self.q.dc_gain

    @property
    def nominal_verdict(self) -> str:
        """The verdict on the plant analysed (``plant=`` or the model), from certified quantities only.

        ``"monotonic"``, ``"asymptotic (transient growth possible)"``, ``"divergent"`` or
        ``"undetermined"`` (see :func:`certified_verdict`; the reason is ``nominal_reason``).
        """
        return certified_verdict(self.lifted)[0]

    @property
    def nominal_reason(self) -> str:
        return certified_verdict(self.lifted)[1]

    @property
    def verdict(self) -> str:
        """The top-level convergence verdict: the robust one when an uncertainty set was given, else the nominal one."""
        if self.robust is not None:
            return self.robust.verdict
        return self.nominal_verdict

    @property
    def verdict_scope(self) -> str:
        return f"robust over {self.robust.n_members} members" if self.robust is not None else "nominal"

    @property
    def go_reasons(self) -> tuple:
        """Why the loop is not safe to run (empty: go)."""
        out = []
        if self.verdict != "monotonic":
            why = self.robust.verdict_reason if self.robust is not None else self.nominal_reason
            out.append(f"{self.verdict_scope}: {self.verdict}: {why}")
        if self.robust is not None and self.nominal_verdict != "monotonic":
            out.append(f"nominal: {self.nominal_verdict}: {self.nominal_reason}")
        if self.noise is not None and not self.noise.ok:
            out.append(f"noise: {self.noise.verdict}")
        return tuple(out)

    @property
    def go(self) -> bool:
        """True when the (robust, if given) verdict is ``"monotonic"`` and the noise analysis, if any, is ``"ok"``."""
        return not self.go_reasons

    def to_json_dict(self, include_members: bool = False) -> dict:
        """The JSON object of ``nnilc-opt check --json`` (non-finite numbers as ``"inf"``/``"nan"``)."""
        lf, fr = self.lifted, self.frequency
        d = {
            "law": self.law, "N": self.N, "ts": self.ts, "architecture": self.architecture,
            "go": self.go, "go_reasons": list(self.go_reasons),
            "verdict": self.verdict, "verdict_scope": self.verdict_scope,
            "nominal_verdict": self.nominal_verdict, "nominal_reason": self.nominal_reason,
            "robust_verdict": self.robust.verdict if self.robust is not None else None,
            "robust_reason": self.robust.verdict_reason if self.robust is not None else None,
            "noise_verdict": self.noise.verdict if self.noise is not None else None,
            "asymptotic": lf.asymptotic, "spectral_radius": lf.spectral_radius,
            "spectral_radius_method": lf.spectral_radius_method, "spectral_radius_exact": lf.spectral_radius_exact,
            "spectral_radius_upper": lf.spectral_radius_upper,
            "monotonic": lf.monotonic, "lifted_norm": lf.lifted_norm, "rate_bound": lf.lifted_norm,
            "error_map_norm": lf.error_map_norm, "error_monotonic": lf.error_monotonic,
            "frequency_condition": fr.frequency_condition, "frequency_sup": fr.frequency_sup,
            "worst_frequency_hz": fr.worst_frequency_hz, "frequency_margin": fr.frequency_margin,
            "paper_eq14": fr.paper_eq14, "eq14": {"sup_1_minus_LG": fr.eq14_lhs, "sup_inv_Q": fr.eq14_rhs},
            "q_dc_gain": self.q.dc_gain, "q_effective_dc_gain": self.q.effective_dc_gain,
            "q": self.q.to_json_dict(),
            "beta_name": self.beta_name, "beta": self.beta,
            "beta_range": list(self.beta_range) if self.beta_range is not None else None,
            "harte": self.harte.to_json_dict() if self.harte is not None else None,
            "norm_optimal": self.norm_optimal.to_json_dict() if self.norm_optimal is not None else None,
            "lifted": lf.to_json_dict(),
            "robust": self.robust.to_json_dict(include_members) if self.robust is not None else None,
            "noise": self.noise.to_json_dict() if self.noise is not None else None,
            "timings": self.timings,
            "notes": list(self.notes),
        }
        return _jsonify(d)


# =============================================================================
# lifted analysis
# =============================================================================
def _spectral_radius_general(T: LinearOperator, *, need: bool, seed: int, arpack_maxiter: int):
    """ρ of a non-normal, non-triangular operator: ARPACK (if needed) then Arnoldi; returns (rho, method, info)."""
    n = T.shape[0]
    info: dict = {}
    best = None
    if need and n > 3:
        k = min(3, n - 2)
        try:
            v0 = np.random.default_rng(seed).standard_normal(n)
            vals, vecs = eigs(T, k=k, which="LM", ncv=min(n - 1, 40), tol=1e-9, maxiter=arpack_maxiter, v0=v0)
            resid = [np.linalg.norm(T.matvec(vecs[:, i].real) + 1j * T.matvec(vecs[:, i].imag) - vals[i] * vecs[:, i])
                     / max(abs(vals[i]) * np.linalg.norm(vecs[:, i]), 1e-300) for i in range(vals.size)]
            ok = [abs(v) for v, r in zip(vals, resid) if r < 1e-6]
            info["arpack_residuals"] = [float(r) for r in resid]
            if ok:
                best = (float(max(ok)), "arpack")
        except (ArpackNoConvergence, ArpackError) as exc:
            info["arpack"] = f"no convergence: {type(exc).__name__}"
    lam, res = arnoldi_ritz(T.matvec, n, m=min(60, n), seed=seed)
    i = int(np.argmax(np.abs(lam)))
    info["arnoldi_estimate"] = float(abs(lam[i]))
    info["arnoldi_residual"] = float(res[i])
    if best is None:
        best = (float(abs(lam[i])), "arnoldi")
    return best[0], best[1], info


def lifted_analysis(G: ToeplitzOperator, upd: LinearUpdate, *, spectrum_k: int = 10, dense_max_n: int = 600,
                    gelfand_powers: Sequence[int] = (2, 4, 8, 16, 32), seed: int = 0, arpack_maxiter: int = 60,
                    lanczos_m: int = 160, compute_error_map: bool = True, symmetric_hint: bool | None = None,
                    rho_effort: Literal["full", "cheap"] = "full") -> LiftedResult:
    r"""Asymptotic and monotonic convergence of :math:`T = A - BG` in the lifted domain.

    Parameters
    ----------
    G : ToeplitzOperator
        The *true* learned-signal-to-output map (a plant in the uncertainty set, or the model).
    upd : LinearUpdate
        The law's homogeneous update (prepared on the model).
    spectrum_k : int
        Number of top singular values kept for the spectrum plot.
    dense_max_n : int
        At ``N <= dense_max_n`` the dense matrix is formed and ``np.linalg.eigvals`` /
        ``np.linalg.norm(., 2)`` cross-check (and, for a non-triangular ``T``, replace)
        the matrix-free estimates.
    gelfand_powers : sequence of int
        Powers ``k`` for the upper bound :math:`\rho \le \|T^k\|^{1/k}` (only evaluated
        when :math:`\|T\| \ge 1` and ρ is not exact; in increasing order, stopping at the
        first power whose bound, Ritz value plus residual, is below 1: that certifies
        asymptotic convergence).
    rho_effort : {"full", "cheap"}
        ``"cheap"`` skips ARPACK and the power bounds for a non-triangular operator
        (Arnoldi estimate only; used for the members of an uncertainty set).

    Notes
    -----
    ρ: lower-triangular Toeplitz :math:`\bar T` (causal A, causal-after-shift L, true
    relative degree >= the learning advance), verified by probing: exactly
    :math:`|\bar T_{00}|`. Symmetric :math:`\bar T` (gradient, norm-optimal on the
    nominal plant): :math:`\rho = \|\bar T\|`. Otherwise ARPACK ``eigs`` (which="LM")
    with a residual check, else the largest Arnoldi Ritz value; for a strongly
    non-normal operator these are estimates (its eigenvalues are ill-conditioned, and
    what a finite number of trials shows is governed by :math:`\|T^k\|`, Norrlöf and
    Gunnarsson 2002; Longman 2000).
    """
    t0 = time.perf_counter()
    N = G.N
    T = trial_map(G, upd)
    d = _relative_degree(G.h)
    notes: list[str] = []
    timings: dict = {}
    crosscheck: dict = {}
    if d >= N:
        raise StabilityConfigError("G: the learned signal does not reach the output within the horizon (all Markov parameters zero)")
    # ---- reduction of the unobservable tail
    reduced = False
    tail_rho = None
    n = N
    if d > 0:
        probes = []
        for i in range(N - d, N):
            ei = np.zeros(N)
            ei[i] = 1.0
            probes.append(T.matvec(ei))
        P = np.column_stack(probes)
        head_leak = np.max(np.abs(P[: N - d])) if N - d > 0 else 0.0
        if head_leak <= 1e-12 * max(np.max(np.abs(P)), 1e-300):
            reduced = True
            n = N - d
            tail_rho = float(np.max(np.abs(np.linalg.eigvals(P[N - d:])))) if d else None
    Tb = _head_operator(T, n) if reduced else T
    # ---- structure probes: lower-triangular Toeplitz?
    triangular = False
    diag0 = None
    if reduced and upd.causal_A and upd.causal_L and d >= upd.lead:
        e0 = np.zeros(n)
        e0[0] = 1.0
        c0 = Tb.matvec(e0)
        ok = True
        scale = max(np.max(np.abs(c0)), 1e-300)
        for k in sorted({n // 3, n // 2, n - 1}):
            if k <= 0:
                continue
            ek = np.zeros(n)
            ek[k] = 1.0
            ck = Tb.matvec(ek)
            if np.max(np.abs(ck[:k])) > 1e-10 * scale or np.max(np.abs(ck[k:] - c0[: n - k])) > 1e-8 * scale:
                ok = False
                break
        if ok:
            rng = np.random.default_rng(seed + 1)
            k = n // 2
            x = np.zeros(n)
            x[k:] = rng.standard_normal(n - k)
            y = Tb.matvec(x)
            ok = np.max(np.abs(y[:k])) <= 1e-10 * max(np.max(np.abs(y)), 1e-300)
        if ok:
            triangular = True
            diag0 = float(c0[0])
        else:
            notes.append("structure flags say causal but probing found T not lower-triangular Toeplitz; general route used")
    timings["structure_s"] = time.perf_counter() - t0
    # ---- symmetric?
    if symmetric_hint is None:
        symmetric = (not triangular) and _dot_test(Tb.matvec, Tb.matvec, n, seed=seed + 2, pairs=1) < 1e-10
    else:
        symmetric = bool(symmetric_hint)
    # ---- the 2-norm and top singular values
    t1 = time.perf_counter()
    s, res, steps = lanczos_svd(Tb, k=max(1, spectrum_k), m_max=lanczos_m, seed=seed)
    norm = float(s[0])
    timings["norm_s"] = time.perf_counter() - t1
    # ---- spectral radius
    t2 = time.perf_counter()
    upper = norm
    if triangular:
        rho, method, exact = abs(diag0), "diagonal", True
    elif symmetric:
        rho, method, exact = norm, "symmetric", True
    else:
        rho, method, info = _spectral_radius_general(
            Tb, need=(rho_effort == "full" and norm >= 1.0 and n > dense_max_n), seed=seed,
            arpack_maxiter=arpack_maxiter)
        exact = False
        crosscheck.update(info)
        if norm >= 1.0 and rho_effort == "full":
            # rigorous upper bounds rho <= ||T^k||^(1/k)
            for p in gelfand_powers:
                def mvp(x, p=p):
                    for _ in range(p):
                        x = Tb.matvec(x)
                    return x

                def rmvp(y, p=p):
                    for _ in range(p):
                        y = Tb.rmatvec(y)
                    return y

                Tp = LinearOperator((n, n), matvec=mvp, rmatvec=rmvp, dtype=np.float64)
                sp, rp, _ = lanczos_svd(Tp, k=1, m_max=min(60, lanczos_m), seed=seed)
                crosscheck[f"norm_T^{p}"] = float(sp[0])
                crosscheck[f"norm_T^{p}_residual"] = float(rp[0])
                prev_upper = upper
                upper = min(upper, float(sp[0]) ** (1.0 / p))
                if (float(sp[0]) + float(rp[0])) ** (1.0 / p) < 1.0:
                    break
                if upper > 1.0 and upper > prev_upper - 0.01 * (prev_upper - 1.0):
                    # the bound stalls above 1 (a symbol above 1, or growth over many trials): higher powers
                    # cost k matvecs per step and will not certify convergence
                    crosscheck["power_bounds_stalled_at"] = int(p)
                    break
        rho = min(rho, upper) if method == "arnoldi" else rho
    timings["spectral_radius_s"] = time.perf_counter() - t2
    # ---- dense cross-check at small N
    if n <= dense_max_n:
        t3 = time.perf_counter()
        Td = _dense(Tb)
        norm_d = float(np.linalg.norm(Td, 2))
        crosscheck.update({"lifted_norm_dense": norm_d, "lifted_norm_rel_diff": abs(norm - norm_d) / max(norm_d, 1e-300)})
        if triangular:
            # eigenvalues of a triangular matrix are its diagonal (LAPACK's eigvals of a strongly non-normal
            # triangular matrix are perturbed far from it, so they are not a valid cross-check here)
            rho_d = float(np.max(np.abs(np.diag(Td))))
            crosscheck["dense_upper_triangle_max"] = float(np.max(np.abs(np.triu(Td, 1)))) if n > 1 else 0.0
            crosscheck["spectral_radius_dense"] = rho_d
        else:
            w, vl, vr = sla.eig(Td, left=True, right=True)
            i = int(np.argmax(np.abs(w)))
            rho_d = float(np.abs(w[i]))
            kappa = 1.0 / max(abs(np.vdot(vl[:, i], vr[:, i])) / (np.linalg.norm(vl[:, i]) * np.linalg.norm(vr[:, i])), 1e-300)
            reliable = kappa * np.finfo(float).eps * max(norm_d, 1e-300) <= 1e-8 * max(rho_d, 1e-300)
            crosscheck.update({"spectral_radius_dense": rho_d, "dense_eigenvalue_condition": float(kappa)})
            if not symmetric:
                crosscheck["spectral_radius_" + method] = rho
                rho, method, exact = rho_d, "dense", bool(reliable)
                if not reliable:
                    notes.append(f"dense eigenvalue of largest modulus is ill-conditioned (condition {kappa:.3g}): "
                                 "the spectral radius of this non-normal trial map is not accurately computable")
        crosscheck["spectral_radius_rel_diff"] = abs(rho - rho_d) / max(rho_d, 1e-300)
        timings["dense_crosscheck_s"] = time.perf_counter() - t3
    if not exact:
        notes.append(f"spectral radius of a non-normal, non-triangular trial map estimated by {method}; "
                     f"rigorous upper bound {upper:.6g}")
    # ---- the error map G~ T G~^{-1} (closed only in the reduced case)
    err_norm = None
    if reduced and compute_error_map:
        if triangular:
            err_norm = norm
        else:
            hd = G.h[d:]
            c = _lt_inverse_column(hd)
            if np.all(np.isfinite(c)) and np.max(np.abs(c)) < 1e12:
                Gt, Gi = ToeplitzOperator(hd, G.dt), ToeplitzOperator(c, G.dt)
                E = LinearOperator((n, n), matvec=lambda x: Gt.matvec(Tb.matvec(Gi.matvec(x))),
                                   rmatvec=lambda y: Gi.rmatvec(Tb.rmatvec(Gt.rmatvec(y))), dtype=np.float64)
                se, _, _ = lanczos_svd(E, k=1, m_max=lanczos_m, seed=seed)
                err_norm = float(se[0])
            else:
                notes.append("error map not evaluated: the shifted G is numerically singular (non-minimum-phase?)")
    asym = bool(rho < 1.0 and (tail_rho is None or tail_rho <= 1.0 + 1e-12))
    if tail_rho is not None and tail_rho > 1.0 + 1e-12:
        notes.append(f"the last {d} samples of the learned signal (which the output never sees) grow with rate {tail_rho:.4g}")
    timings["lifted_total_s"] = time.perf_counter() - t0
    return LiftedResult(n=n, reduced=reduced, relative_degree=d, spectral_radius=float(rho),
                        spectral_radius_method=method, spectral_radius_exact=bool(exact),
                        spectral_radius_upper=float(upper),
                        tail_spectral_radius=tail_rho, lifted_norm=norm, lifted_norm_residual=float(res[0]),
                        singular_values=tuple(float(x) for x in s), error_map_norm=err_norm, asymptotic=asym,
                        monotonic=bool(norm < 1.0), error_monotonic=None if err_norm is None else bool(err_norm < 1.0),
                        lanczos_steps=steps, timings=timings, crosscheck=crosscheck, notes=tuple(notes))


# =============================================================================
# frequency domain
# =============================================================================
def _grid(ts: float, n: int) -> np.ndarray:
    return np.linspace(0.0, 0.5 / ts, int(n) + 1)


def _freq_parts(G_freq: Callable, upd: LinearUpdate, ff, ts: float):
    """``(G, L, A, T = A (1 - L G))`` at ``ff``; removable singularities are evaluated just inside the band.

    A pole of L that cancels a zero of G (the plant inverse of the parallel loop has a pole at
    z = 1 where G has its zero) gives ``inf * 0`` on the grid point itself; the limit is
    taken as the value 1e-7 Hz inside [0, Nyquist].
    """
    ff = np.atleast_1d(np.asarray(ff, float))
    with np.errstate(all="ignore"):
        g, a, lf = G_freq(ff), upd.A_freq(ff), upd.L_freq(ff)
        bad = ~(np.isfinite(lf * g) & np.isfinite(a))
        if np.any(bad):
            eps = 1e-7
            fb = ff[bad]
            fb = np.where(fb < 0.25 / ts, fb + eps, fb - eps)
            g, a, lf = g.astype(complex), a.astype(complex), lf.astype(complex)
            g[bad], a[bad], lf[bad] = G_freq(fb), upd.A_freq(fb), upd.L_freq(fb)
        tf = a * (1 - lf * g)
    return g, lf, a, tf


def _refine_max(fun: Callable, grid: np.ndarray, vals: np.ndarray) -> tuple[float, float]:
    """Maximum of ``fun`` (scalar in Hz) near the grid maximum, refined by bounded Brent."""
    i = int(np.argmax(vals))
    best_f, best_v = float(grid[i]), float(vals[i])
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if hi > lo:
        from scipy.optimize import minimize_scalar  # lazy, as scipy.signal

        r = minimize_scalar(lambda f: -float(fun(np.array([f]))[0]), bounds=(lo, hi), method="bounded",
                                           options={"xatol": 1e-9 * (hi - lo) + 1e-12})
        if -r.fun > best_v:
            best_f, best_v = float(r.x), float(-r.fun)
    return best_f, best_v


def frequency_analysis(G_freq: Callable, upd: LinearUpdate, ts: float, *, n_freq: int = 2048) -> FrequencyResult:
    r"""Pointwise frequency condition, paper Eq. 14 as printed, and the curves.

    .. math::

        \text{condition: } \sup_{\omega\in[0,\pi/t_s]} |Q(e^{j\omega})(1 - L(e^{j\omega})G(e^{j\omega}))| < 1,
        \qquad \text{Eq. 14: } \sup_\omega|1 - LG| < \sup_\omega |1/Q| .

    ``Q`` is the effective response of what runs (:math:`|Q|^2` for a zero-phase Q).
    Eq. 14 compares two suprema taken at different frequencies, so it is implied by, but
    much weaker than, the pointwise condition: a low-pass Q makes :math:`\sup|1/Q|`
    huge (infinite for a Butterworth with its zeros at z = -1).
    """
    f = _grid(ts, n_freq)

    def parts(ff):
        return _freq_parts(G_freq, upd, ff, ts)

    g, lf, a, tf = parts(f)
    absT = np.abs(tf)
    wf, sup = _refine_max(lambda ff: np.abs(parts(ff)[3]), f, absT)
    one_m = np.abs(1 - lf * g)
    _, lhs = _refine_max(lambda ff: np.abs(1 - parts(ff)[1] * parts(ff)[0]), f, one_m)
    absA = np.abs(a)
    if np.any(absA == 0):
        rhs = math.inf
    else:
        _, inv_max = _refine_max(lambda ff: 1.0 / np.maximum(np.abs(upd.A_freq(ff)), 1e-300), f, 1.0 / absA)
        rhs = inv_max if inv_max < 1e300 else math.inf
    return FrequencyResult(frequency_condition=bool(sup < 1.0), frequency_sup=float(sup), worst_frequency_hz=float(wf),
                           frequency_margin=float(1.0 - sup), paper_eq14=bool(lhs < rhs), eq14_lhs=float(lhs),
                           eq14_rhs=float(rhs), freqs_hz=f, G=g, L=lf, Q=a, T=tf)


def gain_interval(delta: np.ndarray, qabs: np.ndarray) -> tuple[float, float] | None:
    r"""Gains β with :math:`|Q(\omega)|\,|1 - \beta\Delta(\omega)| < 1` at every ω (closed form).

    At each ω the condition is :math:`|\Delta|^2\beta^2 - 2\,\mathrm{Re}\Delta\,\beta + 1 - 1/|Q|^2 < 0`,
    an open interval :math:`(\beta_-, \beta_+)`,
    :math:`\beta_\pm = (\mathrm{Re}\Delta \pm \sqrt{(\mathrm{Re}\Delta)^2 - |\Delta|^2(1 - 1/|Q|^2)})/|\Delta|^2`;
    the admissible set is their intersection with :math:`\beta > 0`. With ``qabs = 1``
    this is Harte's range :math:`0 < \beta < \min 2\,\mathrm{Re}\Delta/|\Delta|^2`.

    Returns
    -------
    (lo, hi) or None
        ``None`` if no β > 0 satisfies the condition at every frequency.
    """
    delta = np.asarray(delta, complex)
    q = np.abs(np.asarray(qabs, float))
    lo, hi = 0.0, math.inf
    a = np.abs(delta) ** 2
    b = delta.real
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(q > 0, 1.0 - 1.0 / q ** 2, -np.inf)
    for ai, bi, ci in zip(a, b, c):
        if ci == -np.inf:
            continue  # Q = 0: no constraint
        if ai == 0.0:
            if ci >= 0:
                return None  # |Q| >= 1 where L G = 0: no gain helps
            continue
        disc = bi * bi - ai * ci
        if disc <= 0:
            return None
        r = math.sqrt(disc)
        bm, bp = (bi - r) / ai, (bi + r) / ai
        lo, hi = max(lo, bm), min(hi, bp)
        if hi <= lo:
            return None
    if hi <= 0:
        return None
    lo = 0.0 if lo <= 1e-10 * max(hi, 1.0) else lo
    return (float(lo), float(hi))


# =============================================================================
# Q sanity
# =============================================================================
def q_sanity(q: QFilter | None, upd: LinearUpdate, G_freq: Callable, ts: float, reference_hz: float = 0.5) -> QSanity:
    r"""Poles, DC gain, bandwidth of Q and the converged error its DC gain leaves.

    From paper Eq. 11, the converged error is
    :math:`E_\infty = \frac{1 - Q}{1 - Q(1 - LG)}\,(R - D)`: it vanishes at a frequency
    only where the effective :math:`Q = 1`. A DC gain above one also lowers the
    margin :math:`1 - |Q(1 - LG)|` at low frequency and, with a weak learning gain,
    destroys convergence there.
    """
    f = np.array([0.0, float(reference_hz)])
    g, lf, a, _ = _freq_parts(G_freq, upd, f, ts)
    with np.errstate(all="ignore"):
        gain = np.abs((1 - a) / (1 - a * (1 - lf * g)))
    notes = []
    if q is None:
        if upd.noilc is not None:
            return QSanity(name="none (norm-optimal: implicit Q = (we|G|^2 + wdu)/(we|G|^2 + wdu + wu))", zero_phase=False,
                           stable=True, max_pole_modulus=0.0, dc_gain=float(np.real(a[0])),
                           effective_dc_gain=float(np.real(a[0])), bandwidth_hz=math.inf, effective_bandwidth_hz=math.inf,
                           dc_gain_ok=bool(abs(a[0] - 1) < 1e-9), e_inf_gain_dc=float(gain[0]),
                           e_inf_gain_ref=float(gain[1]), reference_hz=float(reference_hz),
                           notes=("wu > 0 acts as a Q with DC gain < 1: the converged error is not zero",)
                           if abs(a[0] - 1) >= 1e-9 else ())
        return QSanity(name="none (Q = 1)", zero_phase=False, stable=True, max_pole_modulus=0.0, dc_gain=1.0,
                       effective_dc_gain=1.0, bandwidth_hz=math.inf, effective_bandwidth_hz=math.inf, dc_gain_ok=True,
                       e_inf_gain_dc=float(gain[0]), e_inf_gain_ref=float(gain[1]), reference_hz=float(reference_hz))
    poles = q.poles()
    mp = float(np.max(np.abs(poles))) if poles.size else 0.0
    dc, edc = q.dc_gain(), q.effective_dc_gain()
    bw_c = q.bandwidth_hz("causal")
    bw_e = q.bandwidth_hz("effective")
    ok = abs(edc - 1.0) <= 1e-3
    if not ok:
        notes.append(
            f"Q(1) = {dc:.6g} (effective {edc:.6g}, {'zero-phase' if q.zero_phase else 'causal'}): the converged error "
            f"is E_inf = (1 - Q)/(1 - Q(1 - LG)) (R - D) (paper Eq. 11), i.e. {gain[0]:.4g} of the feedback-only error "
            f"at DC and {gain[1]:.4g} at {reference_hz:g} Hz instead of 0")
        if edc > 1.0:
            notes.append(f"a DC gain above 1 needs |1 - L G(1)| < {1.0 / edc:.4g} for convergence at low frequency")
    return QSanity(name=q.name or "Q", zero_phase=q.zero_phase, stable=bool(mp < 1.0), max_pole_modulus=mp,
                   dc_gain=float(dc), effective_dc_gain=float(edc), bandwidth_hz=float(bw_c),
                   effective_bandwidth_hz=float(bw_e), dc_gain_ok=bool(ok), e_inf_gain_dc=float(gain[0]),
                   e_inf_gain_ref=float(gain[1]), reference_hz=float(reference_hz), notes=tuple(notes))


# =============================================================================
# norm-optimal
# =============================================================================
def noilc_analysis(G: ToeplitzOperator, we: float, wdu: float, wu: float, *, constrained: bool = False,
                   seed: int = 0) -> NormOptimalResult:
    r"""Rate bound of norm-optimal ILC on the nominal plant (Amann, Owens, Rogers 1996).

    .. math::

        e_{j+1} = (I + \tfrac{w_e}{w_{\Delta u}} G G^{\mathsf T})^{-1} e_j, \qquad
        \|(I + \tfrac{w_e}{w_{\Delta u}} \tilde G \tilde G^{\mathsf T})^{-1}\|_2
        = \frac{1}{1 + (w_e/w_{\Delta u})\,\sigma_{\min}^2(\tilde G)}

    (for :math:`w_u = 0`; :math:`\tilde G` the shifted, invertible part of ``G``).
    :math:`\sigma_{\min}(\tilde G) = 1/\|\tilde G^{-1}\|_2` with :math:`\tilde G^{-1}` the
    Toeplitz matrix of the inverse Markov parameters (FFT Newton iteration), its norm
    by Lanczos: no dense matrix.
    """
    d = _relative_degree(G.h)
    hd = G.h[d:]
    Gt = ToeplitzOperator(hd, G.dt)
    smax = float(lanczos_svd(Gt, k=1, seed=seed)[0][0])
    c = _lt_inverse_column(hd)
    if np.all(np.isfinite(c)) and np.max(np.abs(c)) < 1e14:
        smin = 1.0 / float(lanczos_svd(ToeplitzOperator(c, G.dt), k=1, seed=seed)[0][0])
    else:
        smin = 0.0
    rho = wdu + wu
    rate = wdu / (rho + we * smin ** 2)
    conds = []
    if wu == 0:
        conds.append("wu = 0: ||e_{j+1}|| <= rate_bound * ||e_j|| on a model-exact linear plant (monotone for any "
                     "weights; strict when sigma_min(G) > 0)")
    else:
        conds.append("wu > 0: the learned signal converges monotonically with rate rate_bound to a biased limit; "
                     "the error converges to a non-zero value")
    conds.append("under plant-model mismatch monotonicity holds iff the lifted norm of T = I - M^-1 (we G^T G_true + wu I) "
                 "is < 1 (the lifted check with plant=/uncertainty=)")
    if constrained:
        conds += [
            "constrained: J_j = we||e_j||^2 + wu||u_j||^2 is non-increasing on a model-exact linear plant when (i) u_j is "
            "feasible for the QP of trial j+1 (its command v_j stays inside [v_min + m_{j+1}, v_max - m_{j+1}] and the "
            "slew / u bounds: true if the margin m does not grow between trials), (ii) every QP is solved to optimality "
            "or the law's fallback keeps u_j (J unchanged)",
            "constrained: no uniform rate once a constraint is active; with constraints inactive the unconstrained "
            "rate_bound applies",
            "constrained: friction, noise and saturation of the real plant void the guarantee; the margin only keeps "
            "the command inside the limits",
        ]
    return NormOptimalResult(we=float(we), wdu=float(wdu), wu=float(wu), sigma_min_G=float(smin), sigma_max_G=smax,
                             rate_bound=float(rate), guaranteed_monotonic=bool(wu == 0 or rate < 1), constrained=constrained,
                             conditions=tuple(conds))


def _noilc_nominal_lifted(G: ToeplitzOperator, upd: LinearUpdate, nr: NormOptimalResult, spectrum_k: int,
                          seed: int) -> LiftedResult | None:
    """Closed-form lifted result of NOILC on its own model: :math:`\\bar T = w_{\\Delta u}(w_e \\tilde G^T \\tilde G + \\rho I)^{-1}`.

    Verified against the law's own update on a random vector:
    :math:`(w_e G^T G + \\rho I)\\,T x = w_{\\Delta u} x` on the head samples; ``None`` when the
    identity misses by more than 1e-6 (the generic analysis of the law's update is then used).
    """
    t0 = time.perf_counter()
    N = G.N
    we, wdu, wu = upd.noilc
    rho_w = wdu + wu
    d = _relative_degree(G.h)
    n = N - d
    x = np.zeros(N)
    x[:n] = np.random.default_rng(seed).standard_normal(n)
    Tx = upd.step(x, -G.matvec(x))
    lhs = we * G.rmatvec(G.matvec(Tx)) + rho_w * Tx
    err = np.linalg.norm(lhs - wdu * x) / (wdu * np.linalg.norm(x))
    if err > 1e-6:
        # the law's O(N) Riccati update is accurate to ~1e-5 on badly scaled loops (the voice coil's
        # parallel loop, G in mm/V); the closed form would then describe another map than the one that
        # runs: analyse the law's own update instead (caller's generic route)
        return None
    # top singular values of T <-> smallest of G~: 1/sigma_i(G~^-1)
    hd = G.h[d:]
    c = _lt_inverse_column(hd)
    if np.all(np.isfinite(c)) and np.max(np.abs(c)) < 1e14:
        si, res, steps = lanczos_svd(ToeplitzOperator(c, G.dt), k=max(1, spectrum_k), seed=seed)
        smin = 1.0 / si
    else:
        smin, res, steps = np.zeros(max(1, spectrum_k)), np.zeros(max(1, spectrum_k)), 0
    sv = wdu / (rho_w + we * smin ** 2)
    norm = float(sv[0])
    tail = wdu / rho_w if d else None
    return LiftedResult(n=n, reduced=d > 0, relative_degree=d, spectral_radius=norm, spectral_radius_method="closed-form",
                        spectral_radius_exact=True, spectral_radius_upper=norm, tail_spectral_radius=tail,
                        lifted_norm=norm, lifted_norm_residual=float(res[0]) if np.size(res) else 0.0,
                        singular_values=tuple(float(v) for v in sv), error_map_norm=norm if wu == 0 else None,
                        asymptotic=bool(norm < 1.0), monotonic=bool(norm < 1.0),
                        error_monotonic=bool(norm < 1.0) if wu == 0 else None, lanczos_steps=steps,
                        timings={"lifted_total_s": time.perf_counter() - t0},
                        crosscheck={"update_identity_rel_err": float(err)},
                        notes=("norm-optimal on its own model: T = wdu (we G'G + (wdu + wu) I)^-1 is symmetric; "
                               "rho = ||T|| = wdu / (wdu + wu + we sigma_min(G)^2)",))


# =============================================================================
# robust analysis
# =============================================================================
def _member_toeplitz(sys: DiscreteSS, N: int, out_delay: int) -> ToeplitzOperator:
    h = markov_parameters(sys, N)
    if out_delay:
        h = np.r_[np.zeros(out_delay), h[: N - out_delay]]
    return ToeplitzOperator(h, sys.dt)


def _butterworth_family(q: QFilter | None, ts: float) -> tuple[int, bool, float | None] | None:
    """``(order, zero_phase, cutoff_hz)`` of a Butterworth Q (verified against its coefficients), ``(4, True, None)``
    for no Q, ``None`` for another filter."""
    import re

    if q is None:
        return 4, True, None
    m = re.fullmatch(r"Butterworth order (\d+), ([0-9.eE+-]+) Hz", q.name or "")
    if not m:
        return None
    order, fc = int(m.group(1)), float(m.group(2))
    try:
        ref = QFilter.butterworth(order, fc, ts, zero_phase=q.zero_phase)
    except Exception:  # noqa: BLE001 - a name that does not rebuild is simply not this family
        return None
    if len(ref.b) != len(q.b) or not (np.allclose(ref.b, q.b, rtol=1e-9, atol=0) and np.allclose(ref.a, q.a, rtol=1e-9)):
        return None
    return order, bool(q.zero_phase), fc


def _q_cutoff_max(order: int, zero_phase: bool, ts: float, f: np.ndarray, omlg: np.ndarray) -> float | None:
    r"""Largest cut-off with :math:`\max_{m,\omega} |Q_{f_c}(1 - LG_m)| < 1`, every cut-off from 1 Hz up to it
    passing too (a log grid of 60 points, then bisection)."""
    def ok(fc):
        a = QFilter.butterworth(order, fc, ts, zero_phase=zero_phase).effective_frequency_response(f)
        return bool(np.max(np.abs(a[None, :] * omlg)) < 1.0)

    grid = np.geomspace(1.0, 0.45 / ts, 60)
    last = None
    for i, fc in enumerate(grid):
        if not ok(fc):
            break
        last = i
    if last is None:
        return None
    if last == grid.size - 1:
        return float(grid[-1])
    lo, hi = float(grid[last]), float(grid[last + 1])
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        if hi - lo < 1e-3 * lo:
            break
    return lo


def _robust(model_sys: DiscreteSS, base_rig: Rig, upd: LinearUpdate, N: int, unc: UncertaintySet, *, n_freq: int,
            lifted_top_k: int, beta_search: str, spectrum_k: int, seed: int, lanczos_m: int,
            make_update: Callable[[float], LinearUpdate] | None, q_family: tuple | None = None) -> RobustResult:
    t0 = time.perf_counter()
    ts = model_sys.dt
    members = unc.members(base_rig)
    f = _grid(ts, n_freq)
    a = None
    qabs = None
    gain0 = upd.gain
    table = []
    curves = []
    sups = []
    deltas = []
    omlgs = []
    unstable = 0
    for mem in members:
        sysm = mem.system()
        stable = bool(np.max(np.abs(sysm.poles())) < 1.0)
        row = dict(mem.params)
        row["feedback_stable"] = stable
        if not stable:
            unstable += 1
            row.update(frequency_sup=math.inf, worst_frequency_hz=0.0)
            table.append(row)
            curves.append(np.full(f.size, np.inf, dtype=complex))
            sups.append(math.inf)
            deltas.append(None)
            continue
        od = mem.output_delay()
        g, lf, a, tf = _freq_parts(lambda ff, sysm=sysm, od=od: freqresp(sysm, ff) * np.exp(-2j * np.pi * ff * ts * od),
                                   upd, f, ts)
        qabs = np.abs(a)
        i = int(np.argmax(np.abs(tf)))
        row.update(frequency_sup=float(np.abs(tf[i])), worst_frequency_hz=float(f[i]))
        table.append(row)
        curves.append(tf)
        sups.append(float(np.abs(tf[i])))
        deltas.append(lf * g / gain0 if gain0 else None)
        omlgs.append(1.0 - lf * g)
    sups_a = np.asarray(sups)
    iw = int(np.argmax(sups_a))
    t_freq = time.perf_counter() - t0
    # beta range over the set (closed form, frequency condition)
    beta_rng = None
    if gain0 and unstable == 0:
        lo, hi = 0.0, math.inf
        empty = False
        for dl in deltas:
            r = gain_interval(dl, qabs)
            if r is None:
                empty = True
                break
            lo, hi = max(lo, r[0]), min(hi, r[1])
        beta_rng = None if empty or hi <= lo else (lo, hi)
    # lifted for the worst members by frequency (and the nominal one)
    order = [i for i in np.argsort(-sups_a, kind="stable") if np.isfinite(sups_a[i])][: max(0, lifted_top_k)]
    if 0 not in order and np.isfinite(sups_a[0]):
        order.append(0)
    worst_norm, worst_rho, worst_i = -1.0, 0.0, None
    all_asym = True
    worst_ub = -1.0
    member_G = {}
    for i in order:
        mem = members[i]
        Gm = _member_toeplitz(mem.system(), N, mem.output_delay())
        member_G[i] = Gm
        lr = lifted_analysis(Gm, upd, spectrum_k=1, dense_max_n=0, seed=seed, lanczos_m=min(lanczos_m, 80),
                             compute_error_map=False, rho_effort="cheap")
        table[i].update(lifted_norm=lr.lifted_norm, lifted_norm_residual=lr.lifted_norm_residual,
                        spectral_radius=lr.spectral_radius, spectral_radius_method=lr.spectral_radius_method,
                        spectral_radius_exact=lr.spectral_radius_exact)
        worst_ub = max(worst_ub, lr.lifted_norm + lr.lifted_norm_residual)
        all_asym &= lr.asymptotic
        if lr.lifted_norm > worst_norm:
            worst_norm, worst_i = lr.lifted_norm, i
        worst_rho = max(worst_rho, lr.spectral_radius)
    if unstable:
        worst_norm, all_asym = math.inf, False
        worst_i = next(i for i, r in enumerate(table) if not r["feedback_stable"])
        worst_rho = math.inf
    t_lift = time.perf_counter() - t0 - t_freq
    # verification of beta_max in the lifted domain, optional bisection
    bmax_norm, bmax_lifted = None, None
    if beta_rng is not None and make_update is not None and math.isfinite(beta_rng[1]):
        # the member that binds at beta_max (largest |Q(1 - beta_max Delta)|), verified in the lifted domain
        bb = 0.999 * beta_rng[1]
        ib = int(np.argmax([np.max(np.abs(a * (1 - bb * dl))) for dl in deltas]))
        wm = members[ib]
        Gw = _member_toeplitz(wm.system(), N, wm.output_delay())
        ub = make_update(0.999 * beta_rng[1])
        bmax_norm = float(lanczos_svd(_maybe_head(trial_map(Gw, ub), Gw, ub), k=1, seed=seed, m_max=lanczos_m)[0][0])
        if beta_search == "lifted":
            Gs = [(_member_toeplitz(members[i].system(), N, members[i].output_delay())) for i in order]

            def worst_at(b):
                u_b = make_update(b)
                return max(float(lanczos_svd(_maybe_head(trial_map(Gi, u_b), Gi, u_b), k=1, seed=seed,
                                             m_max=lanczos_m)[0][0]) for Gi in Gs)

            lo_b, hi_b = 1e-6, 2.0 * beta_rng[1]
            if worst_at(lo_b) < 1.0:
                if worst_at(hi_b) < 1.0:
                    bmax_lifted = hi_b
                else:
                    # ||T(beta)|| is convex in beta (norm of an affine map): bisection on the upper crossing
                    for _ in range(30):
                        mid = 0.5 * (lo_b + hi_b)
                        if worst_at(mid) < 1.0:
                            lo_b = mid
                        else:
                            hi_b = mid
                        if hi_b - lo_b < 1e-4 * hi_b:
                            break
                    bmax_lifted = lo_b
    # ---- the robust verdict, from certified quantities only
    robust_freq = bool(np.all(sups_a < 1.0))
    n_fail = int(np.sum(~(sups_a < 1.0)))

    def _desc(row):
        return (f"dM {row['dM']:+.0%}, dC {row['dC']:+.0%}, dKs {row['dKs']:+.0%}, dgain {row['dgain']:+.0%}, "
                f"delay {row['delay']}")

    if unstable:
        verdict, why = "divergent", f"{unstable} of {len(members)} members have an unstable feedback loop (pole modulus >= 1)"
    elif worst_ub < 1.0 and robust_freq:
        verdict, why = "monotonic", (f"sup|Q(1 - LG)| < 1 on all {len(members)} members (worst {sups_a[iw]:.4g}) and "
                                     f"||T|| + residual <= {worst_ub:.4g} < 1 on the {len(order)} evaluated in the lifted "
                                     "domain")
    elif worst_i is not None and worst_norm >= 1.0:
        lr_w = lifted_analysis(member_G[worst_i], upd, spectrum_k=1, dense_max_n=0, seed=seed,
                               lanczos_m=min(lanczos_m, 80), compute_error_map=False, rho_effort="full")
        v_w, why_w = certified_verdict(lr_w)
        table[worst_i].update(certified_verdict=v_w, certified_reason=why_w)
        verdict = v_w if v_w != "monotonic" else "undetermined"
        why = f"worst member ({_desc(table[worst_i])}): {why_w}"
    elif not robust_freq:
        verdict, why = "undetermined", (f"the frequency condition fails on {n_fail} of {len(members)} members (worst "
                                        f"sup|Q(1 - LG)| = {sups_a[iw]:.4g} at {table[iw]['worst_frequency_hz']:.4g} Hz, "
                                        f"{_desc(table[iw])}) while ||T|| < 1 on the {len(order)} evaluated at N = {N}")
    else:
        verdict, why = "undetermined", f"worst ||T|| = {worst_norm:.6g} < 1 but its Lanczos residual reaches 1"
    # ---- largest safe Q cut-off of the law's Q family at the configured gain
    qmax, qfam, qcfg = None, "", None
    if q_family is not None and unstable == 0 and omlgs:
        order_q, zp_q, qcfg = q_family
        qfam = f"Butterworth order {order_q}, {'zero-phase' if zp_q else 'causal'}"
        qmax = _q_cutoff_max(order_q, zp_q, ts, f, np.asarray(omlgs))
    timings_rob = time.perf_counter() - t0
    freq_worst = table[iw]
    return RobustResult(
        verdict=verdict, verdict_reason=why, q_cutoff_max_hz=qmax, q_cutoff_family=qfam, q_cutoff_hz=qcfg,
        n_members=len(members), robust_frequency=robust_freq, worst_frequency_sup=float(sups_a[iw]),
        worst_frequency_hz=float(freq_worst.get("worst_frequency_hz", 0.0)),
        worst_frequency_parameters={k: freq_worst[k] for k in ("M", "C", "Ks", "gain", "delay", "dM", "dC", "dKs", "dgain")},
        worst_lifted_norm=float(worst_norm),
        worst_parameters={k: table[worst_i][k] for k in ("M", "C", "Ks", "gain", "delay", "dM", "dC", "dKs", "dgain")}
        if worst_i is not None else {},
        worst_spectral_radius=float(worst_rho), robust_monotonic=bool(worst_norm < 1.0), robust_asymptotic=bool(all_asym),
        margin=float(1.0 - worst_norm), beta_name=upd.gain_name, beta=gain0,
        beta_max=None if beta_rng is None else float(beta_rng[1]), beta_range=beta_rng,
        beta_max_lifted_norm=bmax_norm, beta_max_lifted=bmax_lifted, unstable_members=unstable, method=unc.method,
        seed=unc.seed, members=tuple(table), freqs_hz=f, T_nominal=curves[0],
        T_worst=curves[iw], T_envelope=np.max(np.abs(np.asarray(curves)), axis=0),
        timings={"frequency_s": t_freq, "lifted_s": t_lift, "total_s": timings_rob})


def _maybe_head(T: LinearOperator, G: ToeplitzOperator, upd: LinearUpdate) -> LinearOperator:
    d = _relative_degree(G.h)
    if d and upd.causal_A:
        return _head_operator(T, G.N - d)
    return T


# =============================================================================
# noise and saturation: variance propagation through the trial map
# =============================================================================
@dataclass(frozen=True)
class NoiseModel:
    r"""White measurement noise of the position sensor, for :func:`noise_analysis`.

    Parameters
    ----------
    noise_std_mm : float
        Standard deviation of the additive white noise, mm (>= 0).
    lsb_mm : float
        Quantization step, mm (>= 0); modelled as white noise of variance
        :math:`\Delta^2/12` (Widrow and Kollár, *Quantization Noise*, 2008, Ch. 4), valid
        when the noise spans several steps.
    in_loop : bool
        True when the feedback controller sees the noisy measurement (the rig and
        :class:`~nnilc_opt.loop.SimulatedPlant`); False when the noise is only added to
        the measurement the law sees (:class:`~nnilc_opt.loop.LinearPlant`).
    """

    noise_std_mm: float = 0.0
    lsb_mm: float = 0.0
    in_loop: bool = True

    def __post_init__(self):
        _as_float("noise.noise_std_mm", self.noise_std_mm, lo=0.0)
        _as_float("noise.lsb_mm", self.lsb_mm, lo=0.0)
        if not isinstance(self.in_loop, (bool, np.bool_)):
            raise StabilityConfigError(f"noise.in_loop: expected a bool, got {self.in_loop!r}")

    @classmethod
    def from_sensor(cls, sensor, in_loop: bool = True) -> "NoiseModel":
        """The noise of a :class:`~nnilc_opt.plant.Sensor` (its std and its ADC step)."""
        return cls(float(sensor.noise_std_mm), float(sensor.lsb_mm), bool(in_loop))

    @property
    def variance_mm2(self) -> float:
        """:math:`\\sigma^2 + \\Delta^2/12`, mm²."""
        return float(self.noise_std_mm) ** 2 + float(self.lsb_mm) ** 2 / 12.0


@dataclass(frozen=True, eq=False)
class NoiseResult:
    r"""Converged error floor and command spread caused by measurement noise (see :func:`noise_analysis`).

    Attributes
    ----------
    verdict : str
        ``"ok"``, ``"command leaves the limits"``, ``"noise floor exceeds the error removed"``,
        ``"not stationary"`` (:math:`|T(e^{j\omega})| \ge 1` somewhere: the learned signal's
        variance grows without bound), or several joined by ``"; "``.
    ok : bool
    variance_mm2 : float
        Noise variance :math:`\sigma^2 + \Delta^2/12`.
    in_loop : bool
    stationary : bool
    error_floor_mse_mm2 : float
        Per-sample variance of the converged *true* error :math:`r - y` due to noise
        (``inf`` when not stationary).
    feedback_floor_mse_mm2 : float
        The same for the feedback loop alone (no learning).
    measured_error_floor_mse_mm2 : float
        Per-sample variance of the measured error the law sees.
    u_std : float
        Standard deviation of the converged learned signal's fluctuation.
    command_std_V : float
        Standard deviation of the converged command's fluctuation.
    command_p999_V : float
        99.9th percentile of :math:`|v|` at convergence (deterministic command plus the
        Gaussian fluctuation, pooled over the samples); without a reference, of the
        fluctuation alone.
    p_outside_limits : float
        Predicted fraction of samples whose requested command is outside
        ``[v_min, v_max]``.
    v_limits : tuple
    reference_given : bool
    mse_e0_mm2, mse_converged_mm2, mse_total_mm2 : float or None
        With a reference: feedback-only error, converged noise-free error (linear fixed
        point of the law's own update), and converged total ``mse_converged + error_floor``.
    error_removed_mse_mm2 : float or None
        ``mse_e0 - mse_converged``.
    v_det_max_V : float or None
        Largest :math:`|v|` of the noise-free converged command.
    fixed_point_iterations : int
    fixed_point_converged : bool
    worst_frequency_hz : float
        Where the command's noise spectrum peaks.
    method : str
    notes : tuple
    """

    verdict: str
    ok: bool
    variance_mm2: float
    in_loop: bool
    stationary: bool
    error_floor_mse_mm2: float
    feedback_floor_mse_mm2: float
    measured_error_floor_mse_mm2: float
    u_std: float
    command_std_V: float
    command_p999_V: float
    p_outside_limits: float
    v_limits: tuple
    reference_given: bool
    mse_e0_mm2: float | None
    mse_converged_mm2: float | None
    mse_total_mm2: float | None
    error_removed_mse_mm2: float | None
    v_det_max_V: float | None
    fixed_point_iterations: int
    fixed_point_converged: bool
    worst_frequency_hz: float
    method: str
    freqs_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))
    command_psd: np.ndarray = field(default_factory=lambda: np.zeros(0))
    notes: tuple = ()

    def to_json_dict(self) -> dict:
        return _jsonify({k: getattr(self, k) for k in (
            "verdict", "ok", "variance_mm2", "in_loop", "stationary", "error_floor_mse_mm2", "feedback_floor_mse_mm2",
            "measured_error_floor_mse_mm2", "u_std", "command_std_V", "command_p999_V", "p_outside_limits", "v_limits",
            "reference_given", "mse_e0_mm2", "mse_converged_mm2", "mse_total_mm2", "error_removed_mse_mm2",
            "v_det_max_V", "fixed_point_iterations", "fixed_point_converged", "worst_frequency_hz", "method", "notes")})


def _noise_system(rig: Rig) -> DiscreteSS:
    r"""The closed loop with the sensor noise as input: outputs ``[y, v]``, input ``n`` (``y_m = y + n``).

    Same state as :func:`nnilc_opt.plant.closed_loop`; the controller's ``y`` input becomes
    ``y + n``: :math:`B_n = [B_p D_y;\ B_y]`, :math:`D_n = [0;\ D_y]`.
    """
    cl = rig.closed_loop()
    p, c = rig.plant(), rig.controller.ss()
    By, Dy = c.B[:, [1]], float(c.D[0, 1])
    Bn = np.vstack([p.B * Dy, By])
    return DiscreteSS(cl.A, Bn, cl.C, np.array([[0.0], [Dy]]), cl.dt)


def _abs_quantile(v: np.ndarray, s: float, p: float) -> float:
    r"""``x`` with :math:`\frac1N\sum_k P(|v_k + s z| \le x) = p`, ``z`` standard normal (bisection)."""
    from scipy.special import ndtr

    v = np.abs(np.asarray(v, float))
    if s <= 0:
        return float(np.quantile(v, p))
    F = lambda x: float(np.mean(ndtr((x - v) / s) - ndtr((-x - v) / s)))
    lo, hi = 0.0, float(v.max()) + 10.0 * s
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if F(mid) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-9 * max(hi, 1e-300):
            break
    return 0.5 * (lo + hi)


def noise_analysis(true_rig: Rig, upd: LinearUpdate, N: int, noise: NoiseModel, *, reference: np.ndarray | None = None,
                   percentile: float = 99.9, max_fixed_point_iterations: int = 400) -> NoiseResult:
    r"""Converged error floor and command spread from sensor noise, by variance propagation over trials.

    With the measured output :math:`y^m_j = y_j + n_j` (:math:`n_j` white in time and
    independent between trials, variance :math:`\sigma^2 = \sigma_n^2 + \Delta^2/12`), the
    linear loop gives :math:`e^m_j = e_0 - G u_j - S_n n_j` with :math:`S_n = 1 + H_{yn}`
    (``H_yn`` the noise-to-output map of the feedback loop; 0 and :math:`S_n = 1` when the
    noise is not in the loop), and the law's update :math:`u_{j+1} = A u_j + B e_j`
    makes the fluctuation :math:`\tilde u_j = u_j - \mathrm E u_j` obey

    .. math::

        \tilde u_{j+1} = T\tilde u_j - B S_n n_j, \qquad
        P_{j+1} = T P_j T^{\mathsf T} + \sigma^2 (B S_n)(B S_n)^{\mathsf T},

    a discrete Lyapunov recursion over trials. On the Toeplitz (circulant) approximation
    of the operators each DFT frequency of the trial decouples, and the stationary
    solution is

    .. math::

        S_u(\omega) = \frac{\sigma^2 |B(\omega) S_n(\omega)|^2}{1 - |T(\omega)|^2},\quad
        S_e = |G|^2 S_u + \sigma^2 |H_{yn}|^2,\quad
        S_v = |T_{vu}|^2 S_u + \sigma^2 |H_{vn}|^2

    (true error :math:`r - y` and command ``v``; :math:`\tilde u_j` is independent of
    :math:`n_j`), finite iff :math:`|T(e^{j\omega})| < 1` at every frequency. The
    per-sample variances are the averages of the spectra over the ``N`` DFT bins.
    ``T``, ``B = A L`` are the law's own frequency responses (``upd.A_freq``,
    ``upd.L_freq``), ``G``, ``T_vu``, ``H_yn``, ``H_vn`` those of ``true_rig``'s linear loop:
    O(N) memory, no matrix. With a ``reference`` the deterministic converged state is the
    fixed point of the law's own update on the lifted loop (iterated, O(N log N) per
    iteration), and the command's 99.9th percentile pools it with the Gaussian
    fluctuation. This is the Toeplitz limit: trial-edge effects of zero-phase filters and
    of the inverse are neglected (checked against simulated campaigns in
    ``tests/test_check_noise.py``).
    """
    N = _as_int("N", N, 2)
    _as_float("percentile", percentile, lo=0.0, lo_open=True, hi=100.0, hi_open=True)
    ts = true_rig.ts
    var = noise.variance_mm2
    k = np.arange(N // 2 + 1)
    f = k / (N * ts)
    w = np.full(k.size, 2.0)
    w[0] = 1.0
    if N % 2 == 0:
        w[-1] = 1.0
    w /= N
    loop = LiftedLoop.from_rig(true_rig, N)
    Gsys = loop.siso("y", "u")
    g, lf, a, tf = _freq_parts(lambda ff: freqresp(Gsys, ff), upd, f, ts)
    tvu = freqresp(loop.siso("v", "u"), f)
    if noise.in_loop:
        ns = _noise_system(true_rig)
        hyn, hvn = freqresp(ns.siso(0, 0), f), freqresp(ns.siso(1, 0), f)
    else:
        hyn, hvn = np.zeros(f.size, complex), np.zeros(f.size, complex)
    Wn = a * lf * (1.0 + hyn)
    absT2 = np.abs(tf) ** 2
    stationary = bool(np.all(absT2 < 1.0))
    notes: list[str] = []
    with np.errstate(divide="ignore", invalid="ignore"):
        Su = np.where(absT2 < 1.0, var * np.abs(Wn) ** 2 / (1.0 - absT2), np.inf)
        Su = np.where(np.abs(Wn) == 0, 0.0, Su)
    Se = np.abs(g) ** 2 * Su + var * np.abs(hyn) ** 2
    Sem = np.abs(g) ** 2 * Su + var * np.abs(1.0 + hyn) ** 2
    Sv = np.abs(tvu) ** 2 * Su + var * np.abs(hvn) ** 2
    with np.errstate(invalid="ignore"):
        var_e, var_em, var_u, var_v = (float(np.sum(w * S)) for S in (Se, Sem, Su, Sv))
    fb_e = float(var * np.sum(w * np.abs(hyn) ** 2))
    if not stationary:
        i = int(np.argmax(absT2))
        notes.append(f"|T| = {math.sqrt(absT2[i]):.4g} >= 1 at {f[i]:.4g} Hz: the noise accumulates over trials without "
                     "bound (no converged spread)")
    s_v = math.sqrt(var_v) if math.isfinite(var_v) else math.inf
    iw = int(np.argmax(np.where(np.isfinite(Sv), Sv, np.inf)))
    vmin, vmax = float(true_rig.v_min), float(true_rig.v_max)
    p = float(percentile) / 100.0
    # ---- deterministic converged state (fixed point of the law's own update on the lifted loop)
    mse0 = msec = removed = vdet_max = None
    iters, conv = 0, True
    vdet = np.zeros(N)
    if reference is not None:
        r = np.asarray(reference, float).reshape(-1)
        if r.size != N:
            raise StabilityConfigError(f"reference: expected {N} samples, got {r.size}")
        Gt = loop.G
        e0 = r - loop.T_yr.matvec(r)
        u = np.zeros(N)
        conv = False
        for iters in range(1, max_fixed_point_iterations + 1):
            un = np.asarray(upd.step(u, e0 - Gt.matvec(u)), float)
            if not np.all(np.isfinite(un)):
                break
            du = np.linalg.norm(un - u)
            u = un
            if du <= 1e-10 * max(np.linalg.norm(u), 1e-300):
                conv = True
                break
        e_inf = e0 - Gt.matvec(u)
        vdet = loop.T_vr.matvec(r) + loop.T_vu.matvec(u)
        mse0, msec = float(np.mean(e0 ** 2)), float(np.mean(e_inf ** 2))
        removed = mse0 - msec
        vdet_max = float(np.max(np.abs(vdet)))
        if not conv:
            notes.append(f"the noise-free fixed point did not converge in {iters} iterations: deterministic values are "
                         f"those after {iters} trials")
    if math.isfinite(s_v):
        from scipy.special import ndtr

        p999 = _abs_quantile(vdet, s_v, p)
        if s_v > 0:
            p_out = float(np.mean(1.0 - ndtr((vmax - vdet) / s_v) + ndtr((vmin - vdet) / s_v)))
        else:
            p_out = float(np.mean((vdet > vmax) | (vdet < vmin)))
    else:
        p999, p_out = math.inf, 1.0
    flags = []
    if not stationary:
        flags.append("not stationary")
    if p_out > 1.0 - p or (vdet_max is not None and vdet_max > max(abs(vmin), vmax)):
        flags.append("command leaves the limits")
        notes.append(f"predicted converged command: {percentile:g}th percentile of |v| = {p999:.4g} V, "
                     f"{100 * p_out:.3g} % of the samples outside [{vmin:g}, {vmax:g}] V (noise std of v: {s_v:.4g} V, "
                     f"peak of its spectrum at {f[iw]:.4g} Hz)")
    added = var_e - fb_e
    if removed is not None and added > removed:
        flags.append("noise floor exceeds the error removed")
        notes.append(f"learning adds {added:.4g} mm² of noise to the error (per-sample MSE) but removes only "
                     f"{removed:.4g} mm² of the feedback-only error")
    verdict = "; ".join(flags) if flags else "ok"
    return NoiseResult(verdict=verdict, ok=not flags, variance_mm2=var, in_loop=noise.in_loop, stationary=stationary,
                       error_floor_mse_mm2=var_e, feedback_floor_mse_mm2=fb_e, measured_error_floor_mse_mm2=var_em,
                       u_std=math.sqrt(var_u) if math.isfinite(var_u) else math.inf, command_std_V=s_v,
                       command_p999_V=float(p999), p_outside_limits=float(p_out), v_limits=(vmin, vmax),
                       reference_given=reference is not None, mse_e0_mm2=mse0, mse_converged_mm2=msec,
                       mse_total_mm2=None if msec is None else msec + var_e, error_removed_mse_mm2=removed,
                       v_det_max_V=vdet_max, fixed_point_iterations=int(iters), fixed_point_converged=bool(conv),
                       worst_frequency_hz=float(f[iw]), method="frequency-domain Lyapunov (DFT bins of the trial)",
                       freqs_hz=f, command_psd=Sv, notes=tuple(notes))


# =============================================================================
# the checks
# =============================================================================
def _assemble(*, name, N, ts, arch, upd, model_sys, G_true, G_freq, base_rig, uncertainty, reference_hz, n_freq,
              spectrum_k, dense_max_n, lifted_top_k, beta_search, seed, lanczos_m, make_update, harte_inverse,
              noilc_nominal, constrained, extra_notes=(), q_family=None, noise=None, reference=None) -> StabilityReport:
    t0 = time.perf_counter()
    timings: dict = {}
    notes = list(extra_notes) + list(upd.notes)
    nr = None
    if upd.noilc is not None:
        we, wdu, wu = upd.noilc
        nr = noilc_analysis(G_true if noilc_nominal else ToeplitzOperator(markov_parameters(model_sys, N), ts),
                            we, wdu, wu, constrained=constrained, seed=seed)
    t1 = time.perf_counter()
    lifted = _noilc_nominal_lifted(G_true, upd, nr, spectrum_k, seed) if upd.noilc is not None and noilc_nominal \
        else None
    if lifted is None:
        lifted = lifted_analysis(G_true, upd, spectrum_k=spectrum_k, dense_max_n=dense_max_n, seed=seed,
                                 lanczos_m=lanczos_m)
    timings["lifted_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    fr = frequency_analysis(G_freq, upd, ts, n_freq=n_freq)
    qs = q_sanity(upd.q, upd, G_freq, ts, reference_hz)
    timings["frequency_s"] = time.perf_counter() - t2
    beta_rng = None
    harte = None
    if upd.gain:
        delta = fr.L * fr.G / upd.gain
        beta_rng = gain_interval(delta, np.abs(fr.Q))
        if harte_inverse:
            # paper Eq. 6 on Delta = Ghat^-1 G (beta-free)
            beta = upd.gain
            D = delta
            with np.errstate(all="ignore"):
                lhs_vals = np.abs(1.0 / beta - D)
            lhs_vals = np.where(np.isfinite(lhs_vals), lhs_vals, np.inf)
            i = int(np.argmax(lhs_vals))
            harte = HarteResult(condition=bool(lhs_vals[i] < 1.0 / beta), lhs=float(lhs_vals[i]), rhs=float(1.0 / beta),
                                worst_frequency_hz=float(fr.freqs_hz[i]),
                                beta_range=gain_interval(D, np.ones(D.size)))
    rob = None
    if uncertainty is not None:
        t3 = time.perf_counter()
        rob = _robust(model_sys, base_rig, upd, N, uncertainty, n_freq=n_freq, lifted_top_k=lifted_top_k,
                      beta_search=beta_search, spectrum_k=spectrum_k, seed=seed, lanczos_m=lanczos_m,
                      make_update=make_update, q_family=q_family)
        timings["robust_s"] = time.perf_counter() - t3
    nz = None
    if noise is not None and base_rig is not None:
        t4 = time.perf_counter()
        nz = noise_analysis(base_rig, upd, N, noise, reference=reference)
        timings["noise_s"] = time.perf_counter() - t4
    # cross-notes: lifted vs frequency
    if fr.paper_eq14 and not fr.frequency_condition:
        notes.append(f"paper Eq. 14 holds (sup|1-LG| = {fr.eq14_lhs:.4g} < sup|1/Q| = {fr.eq14_rhs:.4g}) but the pointwise "
                     f"condition fails at {fr.worst_frequency_hz:.4g} Hz (|Q(1-LG)| = {fr.frequency_sup:.4g}): Eq. 14 "
                     "compares two suprema at different frequencies and does not guarantee convergence")
    if lifted.asymptotic and not lifted.monotonic:
        notes.append(f"asymptotically convergent (rho = {lifted.spectral_radius:.4g}) but not monotonic "
                     f"(||T|| = {lifted.lifted_norm:.4g}): the error can grow over many trials before it decays "
                     "(transient growth, Longman 2000)")
    if not upd.causal_A:
        notes.append("zero-phase / non-causal operators: the frequency condition neglects the trial's end effects; the "
                     "lifted norm is the exact finite-horizon value")
    notes += list(lifted.notes) + list(qs.notes)
    timings["total_s"] = time.perf_counter() - t0
    return StabilityReport(law=name, N=N, ts=ts, architecture=arch, lifted=lifted, frequency=fr, q=qs,
                           beta_name=upd.gain_name, beta=upd.gain, beta_range=beta_rng, harte=harte, norm_optimal=nr,
                           robust=rob, timings=timings, notes=tuple(notes), noise=nz)


def check_operators(G: DiscreteSS, L: LearningFilter | LinearUpdate, Q: Any = None, N: int = 1000, *,
                    plant: DiscreteSS | None = None, reference_hz: float = 0.5, n_freq: int = 2048,
                    spectrum_k: int = 10, dense_max_n: int = 600, seed: int = 0, lanczos_m: int = 160) -> StabilityReport:
    r"""The conditions for primitive objects: a learned-signal-to-output system, a learning filter, a Q.

    Parameters
    ----------
    G : DiscreteSS
        SISO map from learned signal to output of the (nominal) loop, e.g.
        ``LiftedLoop.siso("y", "u")``.
    L : LearningFilter or LinearUpdate
        A proper causal learning filter (with an advance ``lead``) or a ready update.
    Q : QFilter, (b, a), (b, a, zero_phase) or None
        Ignored when ``L`` is a :class:`LinearUpdate`.
    N : int
        Trial length (samples).
    plant : DiscreteSS, optional
        The true learned-signal-to-output system (default ``G``).

    Raises
    ------
    SamplingTimeError
        ``L``, ``Q`` or ``plant`` sampled differently from ``G``.
    StabilityConfigError
        Unstable or improper Q, non-proper L, gain <= 0, an unstable ``G``.
    """
    if not isinstance(G, DiscreteSS):
        raise StabilityConfigError(f"G: expected a DiscreteSS (learned signal -> output), got {type(G).__name__}")
    N = _as_int("N", N, 2)
    ts = G.dt
    true = plant if plant is not None else G
    if not isinstance(true, DiscreteSS):
        raise StabilityConfigError(f"plant: expected a DiscreteSS, got {type(true).__name__}")
    _check_ts("plant.dt", true.dt, ts)
    for s, nm in ((G, "G"), (true, "plant")):
        if s.nx and np.max(np.abs(s.poles())) >= 1.0:
            raise StabilityConfigError(f"{nm}: the feedback loop is unstable (largest pole modulus "
                                       f"{np.max(np.abs(s.poles())):.6g}); ILC needs a stable loop")
    if isinstance(L, LinearUpdate):
        upd = L
        make = None
    elif isinstance(L, LearningFilter):
        _check_ts("L.ts", L.ts, ts)
        q = as_qfilter(Q, ts)
        upd = filter_update(L, q)
        make = (lambda b, up=upd: _scaled(up, b))
    else:
        raise StabilityConfigError(f"L: expected a LearningFilter or LinearUpdate, got {type(L).__name__}")
    Gt = ToeplitzOperator(markov_parameters(true, N), ts)
    return _assemble(name=upd.name, N=N, ts=ts, arch="-", upd=upd, model_sys=G, G_true=Gt,
                     G_freq=lambda f: freqresp(true, f), base_rig=None, uncertainty=None, reference_hz=reference_hz,
                     n_freq=n_freq, spectrum_k=spectrum_k, dense_max_n=dense_max_n, lifted_top_k=0,
                     beta_search="frequency", seed=seed, lanczos_m=lanczos_m, make_update=make, harte_inverse=False,
                     noilc_nominal=False, constrained=False)


def check(model: "Rig | ILCProblem", law, N: int, *, uncertainty: UncertaintySet | None = None,
          plant: "Rig | ILCProblem | None" = None,
          q: Any = None, reference_hz: float = 0.5, n_freq: int = 2048, spectrum_k: int = 10, dense_max_n: int = 600,
          lifted_top_k: int = 2, beta_search: Literal["frequency", "lifted"] = "frequency", seed: int = 0,
          lanczos_m: int = 160, noise: "NoiseModel | Literal['rig'] | None" = "rig",
          reference: np.ndarray | None = None) -> StabilityReport:
    r"""Every convergence condition of a configured ILC loop.

    The law is prepared on ``model`` with ``law.prepare(model, N)`` and the check uses the
    law's own learning operator and Q-filter, so it reflects exactly what runs.

    Parameters
    ----------
    model : Rig or ILCProblem
        The nominal model the law knows (its architecture and closed loop define ``G``); an
        :class:`~nnilc_opt.systems.ILCProblem` is any linear loop (python-control, scipy).
    law : ILC law or LearningFilter
        Any law with ``prepare`` and ``linear_form`` (:mod:`nnilc_opt.laws`, or one defined
        elsewhere), or a custom :class:`LearningFilter` (then ``q`` is its Q).
    N : int
        Trial length in samples (6 s at 1 kHz: 6000).
    uncertainty : UncertaintySet, optional
        Robustness over a set of true plants around ``plant`` (or ``model``).
    plant : Rig or ILCProblem, optional
        The true plant (default: ``model``); same ``ts`` and architecture.
    q : QFilter, (b, a) or None
        Only with a :class:`LearningFilter` law.
    reference_hz : float
        Frequency at which the converged-error gain of Q is reported.
    n_freq : int
        Frequency grid points on [0, Nyquist] (maxima refined by Brent).
    spectrum_k : int
        Top singular values kept for the spectrum plot.
    dense_max_n : int
        Dense cross-check (``np.linalg.eigvals``, 2-norm) when the analysed size is at most this.
    lifted_top_k : int
        Members of the uncertainty set evaluated in the lifted domain (the worst by frequency sup).
    beta_search : {"frequency", "lifted"}
        ``"lifted"`` adds a bisection of the largest gain with :math:`\|\bar T\| < 1` over those members.
    seed : int
        Seed of the Krylov starting vectors (results are deterministic).
    noise : NoiseModel, "rig" or None
        Sensor noise for :func:`noise_analysis` on the true plant: ``"rig"`` (default) takes
        the true plant's sensor (noise std and ADC step, noise inside the feedback loop);
        skipped when that noise is zero or with ``None``.
    reference : array_like, optional
        The trial's reference (``N`` samples): the noise analysis then adds the noise-free
        converged error and command, and compares the noise floor with the error removed.

    Returns
    -------
    StabilityReport

    Raises
    ------
    SamplingTimeError
        ``plant.ts``, ``law.q.ts`` or ``L.ts`` differ from ``model.ts``.
    StabilityConfigError
        Unstable or improper Q, non-proper L, gain <= 0, unsupported law, mismatched
        architectures, an unstable nominal feedback loop, ``q`` given with a law that has its own.
    ParameterError
        From the law itself (e.g. ``PlantInversionILC(beta=0)``).

    Examples
    --------
    >>> from nnilc_opt.plant import rig_preset
    >>> from nnilc_opt.laws import PlantInversionILC
    >>> rep = check(rig_preset("voice-coil", friction="none"), PlantInversionILC(beta=0.8, q=None), 500)
    >>> rep.monotonic, round(rep.lifted_norm, 6)
    (True, 0.2)
    """
    from .systems import ILCProblem

    if not isinstance(model, (Rig, ILCProblem)):
        raise StabilityConfigError(f"model: expected a Rig or an ILCProblem, got {type(model).__name__}")
    N = _as_int("N", N, 2)
    true_rig = plant if plant is not None else model
    if not isinstance(true_rig, (Rig, ILCProblem)):
        raise StabilityConfigError(f"plant: expected a Rig or an ILCProblem, got {type(true_rig).__name__}")
    _check_ts("plant.ts", true_rig.ts, model.ts)
    if true_rig.architecture != model.architecture:
        raise StabilityConfigError(f"plant.architecture: expected the model's {model.architecture!r}, got "
                                   f"{true_rig.architecture!r}")
    if uncertainty is not None and not isinstance(uncertainty, UncertaintySet):
        raise StabilityConfigError(f"uncertainty: expected an UncertaintySet, got {type(uncertainty).__name__}")
    if uncertainty is not None and not isinstance(true_rig, Rig):
        raise StabilityConfigError("uncertainty: the uncertainty set perturbs a Rig's actuator; with an ILCProblem "
                                   "check each member as plant= instead")
    if beta_search not in ("frequency", "lifted"):
        raise StabilityConfigError(f"beta_search: expected 'frequency' or 'lifted', got {beta_search!r}")
    _as_float("reference_hz", reference_hz, lo=0.0, hi=0.5 / model.ts)
    model_sys = LiftedLoop.from_rig(model, N).siso("y", "u")
    if model_sys.nx and np.max(np.abs(model_sys.poles())) >= 1.0:
        raise StabilityConfigError(f"model: the nominal feedback loop is unstable (largest pole modulus "
                                   f"{np.max(np.abs(model_sys.poles())):.6g}); ILC needs a stable loop")
    true_sys = model_sys if true_rig is model else LiftedLoop.from_rig(true_rig, N).siso("y", "u")
    if true_sys.nx and np.max(np.abs(true_sys.poles())) >= 1.0:
        raise StabilityConfigError(f"plant: the feedback loop is unstable (largest pole modulus "
                                   f"{np.max(np.abs(true_sys.poles())):.6g})")
    if isinstance(law, LearningFilter):
        _check_ts("L.ts", law.ts, model.ts)
        qf = as_qfilter(q, model.ts)
        upd = filter_update(law, qf)
        name = law.name
    else:
        if q is not None:
            raise StabilityConfigError("q: only with a LearningFilter law; the ILC laws carry their own Q (law.q)")
        lq = _law_q(law, ts=model.ts)
        if lq is not None:
            as_qfilter(lq, model.ts, where=f"{type(law).__name__}.q")
        if not hasattr(law, "prepare"):
            raise StabilityConfigError(f"law: expected an ILC law with prepare(model, N), got {type(law).__name__}")
        if not callable(getattr(law, "linear_form", None)):
            law_update(law, None)  # raises the missing-linear-form error before any preparation
        upd = law_update(law, linear_workspace(law, model, N))
        name = getattr(law, "name", type(law).__name__)
    make = (lambda b, up=upd: _scaled(up, b)) if upd.gain else None
    G_true = ToeplitzOperator(markov_parameters(true_sys, N), model.ts)
    noilc_nominal = upd.noilc is not None and true_rig is model
    extra = []
    fr_model = getattr(model, "friction", None)
    if fr_model is not None and fr_model.__class__.__name__ != "NoFriction":
        extra.append("the analysis is linear: friction and saturation of the rig are not part of G (noise: see noise)")
    if isinstance(noise, str):
        if noise != "rig":
            raise StabilityConfigError(f"noise: expected a NoiseModel, 'rig' or None, got {noise!r}")
        sensor = getattr(true_rig, "sensor", None)
        nm = NoiseModel.from_sensor(sensor, in_loop=True) if sensor is not None else None
        noise = nm if nm is not None and nm.variance_mm2 > 0 else None
    elif noise is not None and not isinstance(noise, NoiseModel):
        raise StabilityConfigError(f"noise: expected a NoiseModel, 'rig' or None, got {type(noise).__name__}")
    noise_rig = true_rig if isinstance(true_rig, Rig) else getattr(true_rig, "rig", None)
    if noise is not None and noise_rig is None:
        extra.append("noise analysis skipped: the plant is an ILCProblem without the rig that defines its noise path")
        noise = None
    if reference is not None:
        reference = np.asarray(reference, dtype=float).reshape(-1)
        if reference.size != N or not np.all(np.isfinite(reference)):
            raise StabilityConfigError(f"reference: expected {N} finite samples, got {reference.size}")
    q_family = None
    if not isinstance(law, LearningFilter) and hasattr(law, "q"):
        q_family = _butterworth_family(upd.q, model.ts)
    return _assemble(name=name, N=N, ts=model.ts, arch=model.architecture, upd=upd, model_sys=model_sys, G_true=G_true,
                     G_freq=lambda f: freqresp(true_sys, f), base_rig=noise_rig if uncertainty is None else true_rig,
                     uncertainty=uncertainty,
                     reference_hz=reference_hz, n_freq=n_freq, spectrum_k=spectrum_k, dense_max_n=dense_max_n,
                     lifted_top_k=lifted_top_k, beta_search=beta_search, seed=seed, lanczos_m=lanczos_m,
                     make_update=make, harte_inverse=upd.inverse_based, noilc_nominal=noilc_nominal,
                     constrained=upd.constrained, extra_notes=extra, q_family=q_family, noise=noise, reference=reference)


# =============================================================================
# benchmark
# =============================================================================
def _dense_route(model: Rig, law, N: int) -> dict:
    """The dense route: explicit G, L, Q matrices, ``np.linalg.svd`` and ``np.linalg.eigvals`` of T."""
    ws = law.prepare(model, N)
    Gd = ws.loop.G.dense()
    eye = np.eye(N)
    Ld = np.column_stack([law.learning_operator(ws, eye[:, i]) for i in range(N)])
    q = _law_q(law, ws)
    Qd = q.dense(N) if q is not None else eye
    T = Qd @ (eye - Ld @ Gd)
    s = np.linalg.svd(T, compute_uv=False)
    ev = np.linalg.eigvals(T)
    return {"lifted_norm": float(s[0]), "spectral_radius": float(np.max(np.abs(ev)))}


def bench_cases() -> list[dict]:
    """Benchmarks of the stability check (about 30-60 s on 2 cores).

    * ``check-structured`` : full :func:`check` at N = 6000 (voice-coil rig, plant
      inversion β = 0.8, 4th-order 70 Hz zero-phase Butterworth Q), median of 3,
      against the dense route (dense matrices, ``np.linalg.svd`` and ``eigvals``) at
      N = 1500, measured in the same run; ``ratio = baseline / structured``.
    * ``check-memory`` : tracemalloc peak of the structured check at N = 3000 and 6000
      (``ratio`` = peak(6000) / peak(3000); O(N) gives about 2).
    * ``check-robust`` : the same check with an 81-member grid uncertainty set at N = 6000.
    """
    import tracemalloc

    from .laws import PlantInversionILC
    from .plant import rig_preset

    rig = rig_preset("voice-coil", friction="none")
    law = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, rig.ts, zero_phase=True))

    def timed(fn, reps):
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts))

    check(rig, law, 1000)  # warm-up (imports, FFT plans)
    t_struct = timed(lambda: check(rig, law, 6000), 3)
    t_dense = timed(lambda: _dense_route(rig, law, 1500), 1)
    out = [{"name": "check-structured", "n": 6000, "median_s": t_struct, "baseline": "dense svd+eigvals, N=1500",
            "baseline_median_s": t_dense, "ratio": t_dense / t_struct}]
    peaks = {}
    for n in (3000, 6000):
        tracemalloc.start()
        check(rig, law, n)
        peaks[n] = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
    out.append({"name": "check-memory", "n": 6000, "median_s": t_struct, "baseline": "tracemalloc peak at N=3000 (MiB)",
                "baseline_median_s": None, "ratio": peaks[6000] / peaks[3000], "peak_mib": peaks[6000],
                "peak_mib_n3000": peaks[3000], "dense_T_mib_n6000": 6000 * 6000 * 8 / 2 ** 20})
    unc = UncertaintySet(M=0.3, C=0.3, Ks=0.0, gain=0.3, max_delay=2)
    t_rob = timed(lambda: check(rig, law, 6000, uncertainty=unc), 1)
    out.append({"name": "check-robust", "n": 6000, "median_s": t_rob, "baseline": "check-structured (no uncertainty)",
                "baseline_median_s": t_struct, "ratio": t_rob / t_struct, "members": len(unc.members(rig))})
    return out
