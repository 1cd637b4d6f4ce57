r"""Convergence conditions of an ILC loop: lifted, frequency-domain, robust over uncertainty.

One update of every law in :mod:`nnilc_opt.laws` is, on the linear loop, an affine map
of the learned signal. With the error :math:`e_j = e_0 - G u_j` (``e_0`` the error of
the feedback loop alone, ``G`` the lifted map from learned signal to output) and the
law's homogeneous part :math:`u_{j+1} = A u_j + B e_j` the **trial map** is

.. math::

    u_{j+1} - u_\infty = T\,(u_j - u_\infty), \qquad T = A - B G ,

which for the laws of the form :math:`u_{j+1} = Q(u_j + L e_j)` (paper Eq. 3) is
:math:`T = Q (I - L G)`. This package computes, for the exact operators the law runs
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
* **robustness** over an :class:`UncertaintySet` of true plants;
* the converged error floor and command spread from **measurement noise**.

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
:func:`check` (a model, a law, ``N``) and :func:`check_operators` (a learned-signal
to output system, a learning filter, a Q-filter) return a :class:`StabilityReport`;
``StabilityReport.to_json_dict()`` is what ``nnilc-opt check --json`` prints and
:func:`plot_report` draws it (``--plot DIR``).

Layout
------
One module per concept; this ``__init__`` re-exports the public API, so
``from nnilc_opt.stability import check`` is the import to use.

* :mod:`~nnilc_opt.stability.operators`: the law's linear update, the trial map, Krylov tools;
* :mod:`~nnilc_opt.stability.lifted`: spectral radius, lifted norm, monotonicity;
* :mod:`~nnilc_opt.stability.frequency`: frequency condition, paper Eq. 14 and Eq. 6, gain range, Q sanity;
* :mod:`~nnilc_opt.stability.norm_optimal`: the guarantees of norm-optimal ILC;
* :mod:`~nnilc_opt.stability.robust`: uncertainty sets, their members, the robust verdict;
* :mod:`~nnilc_opt.stability.noise`: the noise floor and command spread;
* :mod:`~nnilc_opt.stability.report`: :class:`StabilityReport`, certified verdicts, go / no-go;
* :mod:`~nnilc_opt.stability.checker`: :func:`check` and :func:`check_operators`;
* :mod:`~nnilc_opt.stability.plots`: the figures of a report.

The benchmarks of the check are in :mod:`nnilc_opt.benchmarks.stability`.
"""

from __future__ import annotations

from ..laws.linear import LearningFilter, LinearUpdate, filter_update, noilc_solver
from ..plant import freqresp
from .checker import check, check_operators
from .frequency import (FrequencyResult, HarteResult, QSanity, frequency_analysis, gain_interval, harte_condition,
                        q_sanity)
from .lifted import LiftedResult, lifted_analysis
from .noise import NoiseModel, NoiseResult, noise_analysis
from .norm_optimal import NormOptimalResult, noilc_analysis
from .operators import arnoldi_ritz, as_qfilter, lanczos_svd, law_update, linear_workspace, trial_map
from .plots import plot_report
from .report import StabilityReport, certified_verdict
from .robust import RobustResult, UncertainMember, UncertaintySet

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
    "NoiseModel",
    "NoiseResult",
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
    "harte_condition",
    "q_sanity",
    "noilc_analysis",
    "noilc_solver",
    "noise_analysis",
    "certified_verdict",
    "check_operators",
    "check",
    "plot_report",
]
