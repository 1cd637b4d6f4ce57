r"""Projection of a learned signal onto the command and stroke limits through the lifted model.

Used by the session (:mod:`nnilc_opt.session`) for the signal a new reference starts from
(an NN seed, the linear part, a kept signal) for every law that has no projection of its
own (constrained NOILC projects its seeds itself):

.. math::

    u^\star = \arg\min_u \|u - u_c\|^2 \quad\text{s.t.}\quad
    v_{\min} + m \le \hat v_0 + T_{vu} u \le v_{\max} - m,\qquad
    -S \le \hat y_0 + G u \le S,

where :math:`\hat v_0, \hat y_0` are the predicted command and output of the new trial
with a zero learned signal (the last measured trial plus the lifted change of reference,
or the linear prediction before any trial), :math:`m` a margin for what the linear model
misses and :math:`S` the stroke limit (half the sensor range). The QP is the structured
one of :mod:`nnilc_opt.qp` (closed-loop states as variables, a banded KKT system, never an
N×N matrix); every answer is verified with the lifted operators before it is used. When
no projection is needed the candidate is returned unchanged. When the projection would change the
candidate's predicted output more than the zero signal would, :math:`\|G(u^\star - u_c)\| >
\|G u_c\|` (:func:`farther_than_zero`), the reference starts from the zero signal, feedback alone.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LimitProjector", "farther_than_zero"]


def farther_than_zero(loop, u: np.ndarray, u_c: np.ndarray) -> bool:
    r"""Whether ``u``, a projection of the candidate ``u_c``, is predicted to change the output more than
    the zero signal would: :math:`\|G (u - u_c)\| > \|G u_c\|` on the lifted model.

    Where the limits, tightened by the margin, leave too little room for the candidate, its projection
    can distort it so far that feedback alone (``u = 0``, what every campaign's first trial runs) is
    closer to what the candidate would do; then the new reference starts from the zero signal.
    The ``stress`` study of the report measures it on binding reference changes.
    """
    d = loop.G @ (np.asarray(u, float) - u_c)
    z = loop.G @ np.asarray(u_c, float)
    return float(d @ d) > float(z @ z)


class LimitProjector:
    """Projection onto the command (and stroke) limits of ``model`` for trials of ``N`` samples."""

    def __init__(self, model, N: int, loop=None):
        from . import qp
        from .lifted import LiftedLoop

        self.model, self.N = model, int(N)
        self.loop = loop if loop is not None else LiftedLoop.from_rig(model, self.N)
        ss = self.loop.ss
        A, B = ss.A, ss.B[:, 1]
        Cy, Cv = ss.C[0], ss.C[1]
        Dy, Dv = ss.D[0, 1], ss.D[1, 1]
        sensor = getattr(model, "sensor", None)
        self.stroke = sensor.stroke_mm / 2.0 if getattr(sensor, "bits", 0) else None
        rows_C, rows_D = [Cv], [Dv]
        if self.stroke is not None:
            rows_C.append(Cy)
            rows_D.append(Dy)
        self.structure = qp.QPStructure(A=A, B=B, Cz=Cy[None, :], Dz=np.array([Dy]), Cc=np.vstack(rows_C),
                                        Dc=np.asarray(rows_D, float), N=self.N)
        self._solver = None

    def _bounds(self, base_v, base_y, margin):
        lo = [np.full(self.N, self.model.v_min + margin) - base_v]
        hi = [np.full(self.N, self.model.v_max - margin) - base_v]
        if self.stroke is not None:
            lo.append(np.full(self.N, -self.stroke) - base_y)
            hi.append(np.full(self.N, self.stroke) - base_y)
        return np.column_stack(lo), np.column_stack(hi)

    def violation(self, u, base_v, base_y, margin) -> float:
        """Largest violation of the tightened limits by ``u`` (V or mm; 0 when within)."""
        v = base_v + self.loop.T_vu @ u
        out = max(np.max(v - (self.model.v_max - margin)), np.max((self.model.v_min + margin) - v), 0.0)
        if self.stroke is not None:
            y = base_y + self.loop.G @ u
            out = max(out, np.max(np.abs(y)) - self.stroke)
        return float(out)

    def project(self, u_c, base_v, base_y, margin: float, tol: float = 1e-6) -> tuple[np.ndarray, str, dict]:
        """``(u, status, info)``: ``u_c`` if it is within the limits, else its projection.

        Status ``"within-limits"``, ``"projected"``, or ``"projection-failed"`` / ``"no-room"`` /
        ``"fallback-zero"`` (the projection would change the predicted output more than the zero
        signal, :func:`farther_than_zero`); then ``u`` is the zero signal, feedback alone.
        """
        from . import qp

        u_c = np.asarray(u_c, float)
        m = float(margin)
        half = 0.5 * (self.model.v_max - self.model.v_min)
        if m >= half:
            return np.zeros(self.N), "no-room", {"margin_V": m}
        before = self.violation(u_c, base_v, base_y, m)
        info = {"margin_V": m, "violation_before": before}
        if before <= tol:
            return u_c.copy(), "within-limits", info
        if self._solver is None:
            self._solver = qp.make_solver(self.structure)
        lo, hi = self._bounds(base_v, base_y, m)
        if np.any(lo > hi):
            return np.zeros(self.N), "no-room", info
        res = self._solver.solve(qp.QPData(zref=np.zeros(self.N), Wz=0.0, Ww=2.0, cw=-2.0 * u_c, lo=lo, hi=hi))
        info["qp_status"] = res.status
        if res.status != "optimal" or not np.all(np.isfinite(res.w)):
            return np.zeros(self.N), "projection-failed", info
        after = self.violation(res.w, base_v, base_y, m)
        info["violation_after"] = after
        if after > tol:
            return np.zeros(self.N), "projection-failed", info
        info["change_rms"] = float(np.sqrt(np.mean((res.w - u_c) ** 2)))
        if farther_than_zero(self.loop, res.w, u_c):
            return np.zeros(self.N), "fallback-zero", info
        return np.asarray(res.w, float), "projected", info
