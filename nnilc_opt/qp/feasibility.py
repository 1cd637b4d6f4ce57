r"""Phase-1 feasibility of a QP's constraints: the least uniform violation any input can reach.

.. math::

    t^\star = \min_{w, x, t}\; t \quad\text{s.t.}\quad x_0 = \bar x_0,\;
    x_{k+1} = A x_k + B w_k,\; \mathrm{lo}_k - t \le C_c x_k + D_c w_k \le \mathrm{hi}_k + t,\; t \ge 0 .

:math:`t^\star > 0` proves that no input satisfies every constraint row (an LP optimum,
solved sparse by HiGHS through :func:`scipy.optimize.linprog`). The banded backend asks it
only when its own solve and both interior-point fallbacks ended without an answer, so that
an infeasible QP (e.g. a slew limit below what the measurement noise alone puts through the
controller) is reported ``"infeasible"``, not ``"max_iter"``.
"""

from __future__ import annotations

import numpy as np

from .problem import QPData, QPStructure

__all__ = ["least_violation"]


def least_violation(st: QPStructure, data: QPData) -> float | None:
    """:math:`t^\\star` (constraint units), or None when the LP does not solve."""
    import scipy.sparse as sp
    from scipy.optimize import linprog

    N, n, c = st.N, st.n, st.c
    nw, nx = N, (N + 1) * n
    nv = nw + nx + 1
    iw = np.arange(N)
    ix = nw + np.arange(nx).reshape(N + 1, n)
    it = nv - 1
    A = np.atleast_2d(np.asarray(st.A, float))
    B = np.asarray(st.B, float).reshape(n)
    # equalities: x_0 = x0; x_{k+1} - A x_k - B w_k = 0
    rows, cols, vals = [], [], []
    for i in range(n):
        rows.append(i), cols.append(ix[0, i]), vals.append(1.0)
    r0 = n
    k = np.arange(N)
    for i in range(n):
        rr = r0 + k * n + i
        rows.extend(rr), cols.extend(ix[k + 1, i]), vals.extend(np.ones(N))
        for m in range(n):
            if A[i, m] != 0.0:
                rows.extend(rr), cols.extend(ix[k, m]), vals.extend(np.full(N, -A[i, m]))
        if B[i] != 0.0:
            rows.extend(rr), cols.extend(iw), vals.extend(np.full(N, -B[i]))
    A_eq = sp.csr_matrix((vals, (rows, cols)), shape=(n + N * n, nv))
    b_eq = np.concatenate([np.asarray(st.x0, float).reshape(n), np.zeros(N * n)])
    # inequalities: +-(Cc x_k + Dc w_k) - t <= +-bound, finite bounds only
    Cc = np.atleast_2d(np.asarray(st.Cc, float))
    Dc = np.asarray(st.Dc, float).reshape(c)
    rows, cols, vals, rhs = [], [], [], []
    nr = 0
    for j in range(c):
        for sign, bound in ((1.0, data.hi[:, j]), (-1.0, -data.lo[:, j])):
            ok = np.flatnonzero(np.isfinite(bound))
            if ok.size == 0:
                continue
            rr = nr + np.arange(ok.size)
            for m in range(n):
                if Cc[j, m] != 0.0:
                    rows.extend(rr), cols.extend(ix[ok, m]), vals.extend(np.full(ok.size, sign * Cc[j, m]))
            if Dc[j] != 0.0:
                rows.extend(rr), cols.extend(iw[ok]), vals.extend(np.full(ok.size, sign * Dc[j]))
            rows.extend(rr), cols.extend(np.full(ok.size, it)), vals.extend(np.full(ok.size, -1.0))
            rhs.append(bound[ok])
            nr += ok.size
    if nr == 0:
        return 0.0
    A_ub = sp.csr_matrix((vals, (rows, cols)), shape=(nr, nv))
    cost = np.zeros(nv)
    cost[it] = 1.0
    bounds = [(None, None)] * (nv - 1) + [(0.0, None)]
    try:
        res = linprog(cost, A_ub=A_ub, b_ub=np.concatenate(rhs), A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
    except (ValueError, MemoryError):
        return None
    if res.status != 0 or res.x is None:
        return None
    return float(res.x[it])
