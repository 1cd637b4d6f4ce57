r"""Guarantees of (constrained) norm-optimal ILC (Amann, Owens, Rogers, IEE Proc. D 143(2), 1996).

:func:`noilc_analysis` gives the rate bound the weights imply on the nominal plant;
:func:`noilc_nominal_lifted` the closed-form lifted result of the law on its own model (verified
against the law's own update before it is used).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..laws.linear import LinearUpdate
from ..lifted import ToeplitzOperator, relative_degree
from ._common import jsonify
from .lifted import LiftedResult
from .operators import lanczos_svd, lt_inverse_column

__all__ = ["NormOptimalResult", "noilc_analysis", "noilc_nominal_lifted"]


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
        return jsonify(self.__dict__)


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
    d = relative_degree(G.h)
    hd = G.h[d:]
    Gt = ToeplitzOperator(hd, G.dt)
    smax = float(lanczos_svd(Gt, k=1, seed=seed)[0][0])
    c = lt_inverse_column(hd)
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


def noilc_nominal_lifted(G: ToeplitzOperator, upd: LinearUpdate, nr: NormOptimalResult, spectrum_k: int,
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
    d = relative_degree(G.h)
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
    c = lt_inverse_column(hd)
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
