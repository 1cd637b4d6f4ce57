"""The backends by name: :data:`BACKENDS`, :data:`DEFAULT_BACKEND`, the :class:`Solver` protocol and
:func:`make_solver`, the one place a backend name becomes a solver object.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, get_args

from ..errors import ConfigError
from .banded import BandedPDASSolver
from .casadi import CasadiSolver
from .cvxpy import CvxpySolver
from .osqp import OSQPSolver
from .problem import QPData, QPResult, QPStructure

__all__ = ["Backend", "BACKENDS", "DEFAULT_BACKEND", "Solver", "make_solver", "pop_options"]

Backend = Literal["banded", "osqp", "cvxpy", "casadi-piqp", "casadi-hpipm"]
BACKENDS: tuple[str, ...] = get_args(Backend)

#: Fastest exact backend by measurement (``nnilc_opt.benchmarks.qp``, realistic rig problem,
#: ~35 % active, N = 6000, warm after a 1-5 % change of zref): banded 17-30 ms at
#: Ww = 1e-3 (piqp 200 ms, hpipm 240 ms, cvxpy/Clarabel 330 ms; OSQP 76 ms but only to
#: ~1e-3); at Ww = 1e-6, 30-80 ms, and ~0.3 s when PDAS needs the crossover.
#: Its answers are certified by the KKT check to ~1e-14.
DEFAULT_BACKEND: Backend = "banded"


class Solver(Protocol):
    """Set up once for a :class:`QPStructure`; :meth:`solve` updates only the data."""

    backend: str
    structure: QPStructure
    setup_time_s: float

    def solve(self, data: QPData, warm_start: QPResult | None = None) -> QPResult:  # pragma: no cover - protocol
        ...


def pop_options(backend: str, options: dict[str, Any], allowed: dict[str, Any]) -> dict[str, Any]:
    """``allowed`` (the defaults) updated by ``options``; :class:`ConfigError` naming any unknown option."""
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"unknown option(s) {unknown} for backend {backend!r}; allowed: {sorted(allowed)}")
    out = dict(allowed)
    out.update(options)
    return out


def make_solver(structure: QPStructure, backend: Backend = DEFAULT_BACKEND, **options: Any) -> Solver:
    """Build a solver for ``structure``, doing all set-up once.

    Parameters
    ----------
    structure : QPStructure
    backend : {"banded", "osqp", "cvxpy", "casadi-piqp", "casadi-hpipm"}
    **options
        Backend options (unknown names raise :class:`ConfigError`):

        - ``banded``: ``max_iter`` (25, warm), ``cold_iter`` (6), ``kkt_tol`` (1e-7),
          ``fallback`` (True).
        - ``osqp``: ``eps_abs`` (1e-3), ``eps_rel`` (1e-3), ``max_iter`` (4000),
          ``polishing`` (False), ``time_limit`` (0 = none).
        - ``cvxpy``: ``tol`` (1e-9, Clarabel's gap and feasibility tolerances), ``max_iter`` (200).
        - ``casadi-piqp``: ``eps_abs`` (1e-9), ``eps_rel`` (1e-10), ``max_iter`` (250).
        - ``casadi-hpipm``: ``tol`` (1e-6, HPIPM's absolute residual bounds; 1e-8 is never
          reached on the rig problem), ``max_iter`` (100), ``inf`` (1e8), ``mode`` ("balance").

    Returns
    -------
    Solver
    """
    if not isinstance(structure, QPStructure):
        raise ConfigError(f"structure must be a QPStructure, got {type(structure).__name__}")
    if backend == "banded":
        return BandedPDASSolver(structure, **pop_options(backend, options, BandedPDASSolver.DEFAULTS))
    if backend == "osqp":
        return OSQPSolver(structure, **pop_options(backend, options, OSQPSolver.DEFAULTS))
    if backend == "cvxpy":
        return CvxpySolver(structure, **pop_options(backend, options, CvxpySolver.DEFAULTS))
    if backend == "casadi-piqp":
        return CasadiSolver(structure, "piqp", **pop_options(backend, options, CasadiSolver.DEFAULTS["piqp"]))
    if backend == "casadi-hpipm":
        return CasadiSolver(structure, "hpipm", **pop_options(backend, options, CasadiSolver.DEFAULTS["hpipm"]))
    raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
