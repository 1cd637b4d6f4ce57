r"""Lifted-domain conditions of one trial map: spectral radius, 2-norm, monotonicity, the error map.

:func:`lifted_analysis` returns a :class:`LiftedResult`: asymptotic convergence
:math:`\rho(\bar T) < 1` and monotonic convergence :math:`\|\bar T\|_2 < 1` (Bristow,
Tharayil, Alleyne, IEEE CSM 26(3), 2006) of the head block :math:`\bar T` of the trial map, with
certified bounds (Lanczos residuals, Gelfand power bounds) and a dense cross-check at small ``N``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np
import scipy.linalg as sla
from scipy.sparse.linalg import ArpackError, ArpackNoConvergence, LinearOperator, eigs

from ..errors import StabilityConfigError
from ..laws.linear import LinearUpdate, dot_test
from ..lifted import ToeplitzOperator, relative_degree
from ._common import jsonify
from .operators import arnoldi_ritz, head_operator, lanczos_svd, lt_inverse_column, trial_map

__all__ = ["LiftedResult", "lifted_analysis"]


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
        return jsonify({k: getattr(self, k) for k in (
            "n", "reduced", "relative_degree", "spectral_radius", "spectral_radius_method", "spectral_radius_exact",
            "spectral_radius_upper", "tail_spectral_radius", "lifted_norm", "lifted_norm_residual", "singular_values",
            "error_map_norm", "asymptotic", "monotonic", "error_monotonic", "lanczos_steps", "timings", "crosscheck",
            "notes")})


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


def _dense(op: LinearOperator) -> np.ndarray:
    n = op.shape[1]
    out = np.empty(op.shape)
    eye = np.eye(n)
    for i in range(n):
        out[:, i] = op.matvec(eye[:, i])
    return out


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
    d = relative_degree(G.h)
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
    Tb = head_operator(T, n) if reduced else T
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
        symmetric = (not triangular) and dot_test(Tb.matvec, Tb.matvec, n, seed=seed + 2, pairs=1) < 1e-10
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
            c = lt_inverse_column(hd)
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
