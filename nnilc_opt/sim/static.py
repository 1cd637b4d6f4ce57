"""The implicit (Moreau-type) step of static friction and its fixed iteration count.

**Static friction** :math:`F(v) = g(v)\\tanh(v/v_\\epsilon) + F_v v + F_0`: an implicit
(Moreau-type) step. The smooth sign is taken at the *new* velocity, the Stribeck
magnitude :math:`g` at the old one, the spring by the trapezoid rule:

.. math::

    a\\, v_{n+1} + h\\, g(v_n) \\tanh(v_{n+1}/v_\\epsilon) = b,\\quad
    a = M + h (C + F_v) + \\tfrac{1}{2} h^2 K_s,\\quad
    b = M v_n + h\\left(F_a - F_0 - K_s x_n - \\tfrac{1}{2} h K_s v_n\\right),\\quad
    x_{n+1} = x_n + \\tfrac{1}{2} h (v_n + v_{n+1}).

The left side is strictly increasing in :math:`v_{n+1}`, so the root is unique for
every step size; it is found by a fixed number of safeguarded Halley steps inside a
bracket of the root (see :func:`static_velocity`; the count is measured per rig). As
:math:`v_\\epsilon \\to 0` this is the stick/slip projection ("stick if
:math:`|b| \\le h g`, else slide with the sign of :math:`b`"). A linearly implicit
(Rosenbrock) step does not work here: its Jacobian is taken where the smooth sign is
either flat (sliding) or steep (sticking), and the step chatters across
:math:`v = 0` with an amplitude of :math:`h F_s / M \\gg v_\\epsilon` (measured:
33.97 mm RMS error at 8 substeps instead of 2.79 mm, docs/rig-model.md).
The scheme is first order; at the default 8 substeps the RMS tracking error of the
default sine is within 5e-4 (relative) of a 512-substep solution.

The same functions serve floats (``ops=math``), arrays (``ops=numpy``) and CasADi symbols
(``ops=casadi``): the Python reference and the generated kernel run one implementation.
"""

from __future__ import annotations

import math
from functools import lru_cache

import casadi as ca
import numpy as np

from ..errors import SolverError
from ..plant import Rig

__all__ = ["SOLVER_RTOL", "static_solver_steps", "solver_tolerance", "solver_steps_for", "static_velocity",
           "static_substep"]

#: Relative accuracy of the implicit static-friction velocity (far below the step's truncation error).
SOLVER_RTOL = 1e-12


def static_solver_steps(rig: Rig, substeps: int) -> int:
    """Iterations of :func:`static_velocity` that solve the implicit static-friction equation
    to :data:`SOLVER_RTOL` for this rig and sub-step count.

    The equation :math:`s + \\kappa \\tanh s = \\beta` has the stiffness
    :math:`\\kappa = h g / (a v_\\epsilon)`, with :math:`g` between ``Fc`` and ``Fs``; the
    iteration needs more steps as :math:`\\kappa` grows (measured: 4 at 75, the preset at 8
    substeps; 6 at 1e4; 10 at 1e8). The count is measured for the rig's range of
    :math:`\\kappa` (see :func:`solver_steps_for`).
    """
    a, fr = rig.actuator, rig.friction
    h = rig.ts / substeps
    am = a.M + h * (a.C + fr.Fv) + 0.5 * h * h * a.Ks
    return solver_steps_for(h * fr.Fc / (am * fr.v_eps), h * max(fr.Fs, fr.Fc) / (am * fr.v_eps))


def solver_tolerance(s, kappa: float):
    """Attainable accuracy of the scaled velocity ``s``: :data:`SOLVER_RTOL` relative, but no
    finer than the rounding of :math:`\\kappa \\tanh s` (16 ulp of :math:`1 + \\kappa`)."""
    return SOLVER_RTOL * np.abs(s) + 16.0 * np.finfo(float).eps * (1.0 + kappa)


@lru_cache(maxsize=256)
def solver_steps_for(kappa_min: float, kappa_max: float) -> int:
    """Smallest fixed iteration count of :func:`static_velocity` that reaches
    :func:`solver_tolerance` on five values of :math:`\\kappa` in ``[kappa_min, kappa_max]``
    and, for each, 8000 right-hand sides :math:`\\beta` (log-spaced over 1e-8..1e12, relative
    to :math:`\\kappa` over 1e-3..1e3, and dense around the knee :math:`\\beta \\approx \\kappa`
    where convergence is slowest), plus one step of margin. The reference is 64 plain
    Newton steps from the lower bound (monotone, hence convergent).
    """
    kappas = np.unique(np.geomspace(max(kappa_min, 1e-12), max(kappa_max, 1e-12), 5))
    need = 0
    for k in kappas:
        beta = np.concatenate([np.geomspace(1e-8, 1e12, 3000), k * np.geomspace(1e-3, 1e3, 2000),
                               k + np.linspace(-30.0, 30.0, 3000)])
        beta = beta[beta >= 0.0]
        ref = np.maximum(beta / (1.0 + k), beta - k)
        for _ in range(64):
            t = np.tanh(ref)
            ref = ref - (ref + k * t - beta) / (1.0 + k * (1.0 - t * t))
        trace: list = []
        static_velocity(beta, float(k), 40, ops=np, trace=trace)
        tol = solver_tolerance(ref, k)
        ok = [bool(np.all(np.abs(x - ref) <= tol)) for x in trace]
        if not ok[-1]:
            raise SolverError(f"static friction: the implicit velocity iteration did not converge for kappa = {k:g}")
        n = len(ok) - 1  # trace[i] is the iterate after i steps
        while n > 0 and ok[n - 1]:
            n -= 1
        need = max(need, n)
    return need + 1


def static_velocity(beta, kappa, steps: int, ops=math, trace: list | None = None):
    """Root :math:`s` of :math:`s + \\kappa \\tanh s = \\beta` (:math:`\\kappa \\ge 0`), the scaled
    new velocity :math:`v_{n+1}/v_\\epsilon` of the implicit static-friction step.

    The left side :math:`\\phi(s)` is odd and strictly increasing, so the root is unique and
    has the sign of :math:`\\beta`; for :math:`|\\beta|` it lies in the bracket
    :math:`[s_-, |\\beta|]` with :math:`s_- = \\max(|\\beta| / (1 + \\kappa),\\ |\\beta| - \\kappa)`
    (from :math:`0 \\le \\tanh s \\le \\min(s, 1)`); :math:`s_-` is already the answer in the
    linear part of the sticking cone and in deep sliding. From :math:`s_-`, ``steps`` Halley
    steps (cubic convergence)

    .. math::

        s \\leftarrow s - \\frac{2 \\phi \\phi'}{2 \\phi'^2 - \\phi \\phi''},

    each replaced by a Newton step :math:`s - \\phi/\\phi'` when its denominator falls below
    :math:`\\phi'^2`, and clipped to the bracket (E. Halley, Phil. Trans. 18, 1694; T. R. Scavo
    and J. B. Thoo, Amer. Math. Monthly 102(5), 1995). They need about half the steps of Newton's
    method (4 instead of 7 for the preset's :math:`\\kappa = 75`); the count is measured per
    rig (:func:`solver_steps_for`), the result tested against ``brentq``. ``ops``: ``math``
    for floats, :mod:`numpy` for arrays, :mod:`casadi` for symbols (a fixed number of
    steps, no data-dependent branch). ``trace`` (a list) collects the iterates.
    """
    if ops is math:
        sg = math.copysign(1.0, beta) if beta != 0.0 else 0.0
        ab, fmax, fmin = abs(beta), max, min
        where = lambda c, x, y: x if c else y  # noqa: E731
    elif ops is np:
        sg, ab, fmax, fmin, where = np.sign(beta), np.abs(beta), np.maximum, np.minimum, np.where
    else:
        sg, ab, fmax, fmin, where = ca.sign(beta), ca.fabs(beta), ca.fmax, ca.fmin, ca.if_else
    lo = fmax(ab / (1.0 + kappa), ab - kappa)
    s = lo
    if trace is not None:
        trace.append(s)
    for _ in range(steps):
        t = ops.tanh(s)
        f = s + kappa * t - ab
        d1 = 1.0 + kappa * (1.0 - t * t)
        d2 = -2.0 * kappa * t * (1.0 - t * t)
        den = 2.0 * d1 * d1 - f * d2
        halley = den > d1 * d1
        s = fmin(fmax(s - f * where(halley, 2.0 * d1, 1.0) / where(halley, den, d1), lo), ab)
        if trace is not None:
            trace.append(s)
    return sg * s


def static_substep(x, v, Fa, M, C, Ks, Fc, dF, ivs, Fv, veps, offset, h, steps, ops=math):
    """One implicit static-friction sub-step (module docstring): returns ``(x_{n+1}, v_{n+1})``."""
    w = v * ivs
    g = Fc + dF * ops.exp(-w * w)
    a = M + h * (C + Fv) + 0.5 * h * h * Ks
    b = M * v + h * (Fa - offset - Ks * x - 0.5 * h * Ks * v)
    vn = veps * static_velocity(b / (a * veps), h * g / (a * veps), steps, ops)
    return x + 0.5 * h * (v + vn), vn
