r"""Structured quadratic programs of constrained norm-optimal ILC, and their solvers.

One trial of constrained norm-optimal ILC reduces to the QP

.. math::

    \min_{w, x}\; \sum_{k=0}^{N-1} \tfrac12 \lVert z_k - z^\mathrm{ref}_k \rVert^2_{W^z_k}
        + \tfrac12 W^w_k w_k^2 + c^w_k w_k
    \quad\text{s.t.}\quad
    x_{k+1} = A x_k + B w_k,\; x_0 = \bar x_0,\;
    z_k = C_z x_k + D_z w_k,\;
    \ell_k \le C_c x_k + D_c w_k \le h_k,

with a scalar input ``w`` (in constrained NOILC, the change of the learned signal), an
``n``-dimensional state, ``p`` cost outputs and ``c`` constraint rows per sample.  The system
matrices are time invariant (:class:`QPStructure`); the signals change from trial to trial (:class:`QPData`:
``zref``, ``Wz``, ``Ww``, ``cw``, ``lo``, ``hi``).

Every backend keeps the states as variables, so its matrices are banded or sparse with
``O(N)`` non-zeros; no backend builds a dense ``N x N`` matrix, except the benchmark
baseline :func:`condensed_cvxpy_solve`.  Every answer is re-simulated from ``w`` and can be
certified by the independent KKT check (:func:`kkt_residuals`).

Modules, one concept each:

``problem``
    :class:`QPStructure`, :class:`QPData`, :class:`QPResult`, the exact forward recursion.
``certificate``
    Constraint violation and KKT residuals of a candidate answer; the result record.
``registry``
    :data:`BACKENDS`, :data:`DEFAULT_BACKEND`, :func:`make_solver`.
``banded_kkt``, ``banded``
    The KKT system of an active set in LAPACK band storage; the primal-dual active-set
    backend on it (``"banded"``, the default).
``sparse_ocp``, ``osqp``, ``casadi``, ``cvxpy``
    The sparse OCP form and the backends on it (``"osqp"``, ``"casadi-piqp"``,
    ``"casadi-hpipm"``); the cvxpy/Clarabel reference (``"cvxpy"``) and the condensed baseline.
``examples``
    Named test problems (the voice-coil loop from :func:`nnilc_opt.plant.rig_preset`, seeded
    random systems, slew-limited QPs from a simulated campaign) for tests and benchmarks;
    not imported by the package itself.

Backends (``make_solver(structure, backend, **options)``):

``"banded"``
    Exact primal-dual active-set method (Hintermüller, Ito & Kunisch, SIAM J. Optim.
    13(3), 2002) on the KKT system kept in LAPACK band storage with a fixed dimension;
    the answer is certified by an independent KKT check.  PDAS is only locally
    convergent for general constraint rows, so a cold start or a failed warm start goes
    through a crossover (active set and multipliers read from a ``casadi-piqp`` solve,
    finished by a proximal augmented-Lagrangian active-set loop on the same band LU), and
    only if that fails too is the piqp answer returned (``result.backend`` says so).
``"osqp"``
    OSQP 1.x (ADMM), set up once, ``update(q=, l=, u=)`` per trial.
``"cvxpy"``
    The readable reference: cvxpy with Parameters, solved by Clarabel.
``"casadi-piqp"``, ``"casadi-hpipm"``
    ``casadi.conic`` with the sparse OCP structure.

Conventions: constraint multipliers ``mu`` (shape ``(N, c)``) are positive where the
upper bound is active and negative where the lower bound is active.
Units follow the caller: for the rig, ``w`` and ``z`` in mm and constraint rows in V.
"""

from __future__ import annotations

from .banded import BandedPDASSolver
from .casadi import CasadiSolver
from .certificate import KKTResiduals, check_solution, kkt_residuals, verify_kkt
from .cvxpy import CvxpySolver, condensed_cvxpy_solve
from .osqp import OSQPSolver
from .problem import QPData, QPResult, QPStructure, Status, constraint_values, cost_outputs, objective, simulate_states
from .registry import BACKENDS, DEFAULT_BACKEND, Backend, Solver, make_solver

__all__ = [
    "Backend",
    "Status",
    "BACKENDS",
    "DEFAULT_BACKEND",
    "QPStructure",
    "QPData",
    "QPResult",
    "KKTResiduals",
    "Solver",
    "make_solver",
    "simulate_states",
    "constraint_values",
    "cost_outputs",
    "objective",
    "check_solution",
    "kkt_residuals",
    "verify_kkt",
    "condensed_cvxpy_solve",
    "BandedPDASSolver",
    "OSQPSolver",
    "CvxpySolver",
    "CasadiSolver",
]
