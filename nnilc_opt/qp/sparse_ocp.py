r"""The sparse OCP-ordered form of the QP shared by the OSQP and casadi backends.

Variables ``v = [x_0, w_0, x_1, w_1, ..., x_{N-1}, w_{N-1}, x_N]`` with scaled states, one
dense Hessian block per stage and ``O(N)`` constraint non-zeros (never a dense ``N x N``
matrix); the ordering is the one HPIPM requires for its OCP structure.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .problem import QPData, QPStructure

__all__ = ["SparseOCP", "csc_with_map"]


class SparseOCP:
    r"""Sparse QP in the OCP ordering ``v = [x_0, w_0, x_1, w_1, ..., x_{N-1}, w_{N-1}, x_N]``.

    States are scaled, ``x = diag(s) x_s`` (:attr:`QPStructure.state_scale`).  Rows:
    per stage ``k`` the dynamics gap ``A_s x_k + B_s w_k - x_{k+1} = 0`` (``n`` rows),
    then the constraint rows ``C_c x_k + D_c w_k`` (``c`` rows).  The Hessian is block
    diagonal, one dense ``(n+1) x (n+1)`` block per stage.
    """

    def __init__(self, structure: QPStructure) -> None:
        st = structure
        self.structure = st
        N, n, c = st.N, st.n, st.c
        s = st.state_scale
        self.s = s
        self.As = st.A * s[None, :] / s[:, None]
        self.Bs = st.B / s
        self.Czs = st.Cz * s[None, :]
        self.Ccs = st.Cc * s[None, :]
        self.x0s = st.x0 / s
        nb = n + 1
        self.nv = N * nb + n
        self.nb = nb
        # Hessian pattern: dense block per stage (full and upper-triangular versions)
        kk, ii, jj = np.meshgrid(np.arange(N), np.arange(nb), np.arange(nb), indexing="ij")
        rows = (kk * nb + ii).ravel()
        cols = (kk * nb + jj).ravel()
        self.h_full = csc_with_map(rows, cols, self.nv, self.nv)
        up = (ii <= jj).ravel()
        self._h_up_mask = up
        self.h_triu = csc_with_map(rows[up], cols[up], self.nv, self.nv)
        # constraint matrix (constant)
        nr = n + c
        self.nr_stage = nr
        self.m = N * nr
        k = np.arange(N)
        r_list, c_list, v_list = [], [], []
        a_i, a_j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        r_list.append((k[:, None] * nr + a_i.ravel()[None, :]).ravel())
        c_list.append((k[:, None] * nb + a_j.ravel()[None, :]).ravel())
        v_list.append(np.tile(self.As.ravel(), N))
        r_list.append((k[:, None] * nr + np.arange(n)[None, :]).ravel())
        c_list.append(np.repeat(k * nb + n, n))
        v_list.append(np.tile(self.Bs, N))
        r_list.append((k[:, None] * nr + np.arange(n)[None, :]).ravel())
        c_list.append(((k + 1)[:, None] * nb + np.arange(n)[None, :]).ravel())
        v_list.append(-np.ones(N * n))
        if c:
            g_i, g_j = np.meshgrid(np.arange(c), np.arange(n), indexing="ij")
            r_list.append((k[:, None] * nr + n + g_i.ravel()[None, :]).ravel())
            c_list.append((k[:, None] * nb + g_j.ravel()[None, :]).ravel())
            v_list.append(np.tile(self.Ccs.ravel(), N))
            r_list.append((k[:, None] * nr + n + np.arange(c)[None, :]).ravel())
            c_list.append(np.repeat(k * nb + n, c))
            v_list.append(np.tile(st.Dc, N))
        self.A_con = sp.csc_matrix(
            (np.concatenate(v_list), (np.concatenate(r_list), np.concatenate(c_list))), shape=(self.m, self.nv)
        )
        self.A_con.sort_indices()
        self.gap_rows = (k[:, None] * nr + np.arange(n)[None, :]).ravel()
        self.con_rows = (k[:, None] * nr + n + np.arange(c)[None, :]).ravel()
        self.x_idx = (np.arange(N + 1)[:, None] * nb + np.arange(n)[None, :])  # (N+1, n)
        self.w_idx = k * nb + n

    def hessian_blocks(self, data: QPData) -> np.ndarray:
        """Stage Hessian blocks ``[[Cz'WzCz, Cz'WzDz], [Dz'WzCz, Dz'WzDz + Ww]]`` (scaled), ``(N, n+1, n+1)``."""
        Cz, Dz = self.Czs, self.structure.Dz
        E = np.concatenate([Cz, Dz[:, None]], axis=1)  # (p, n+1): z = E [x; w]
        Hb = np.einsum("pi,kp,pj->kij", E, data.Wz, E)
        Hb[:, -1, -1] += data.Ww
        return Hb

    def gradient(self, data: QPData) -> np.ndarray:
        """Linear term of the cost in the variable order ``v``: ``-Ez' Wz zref`` per stage, plus ``cw`` on ``w_k``."""
        E = np.concatenate([self.Czs, self.structure.Dz[:, None]], axis=1)
        gb = -(data.Wz * data.zref) @ E  # (N, n+1)
        gb[:, -1] += data.cw
        g = np.zeros(self.nv)
        g[: self.structure.N * self.nb] = gb.ravel()
        return g

    def H_full_values(self, Hb: np.ndarray) -> np.ndarray:
        """Values of the stage blocks ``Hb`` in the CSC order of the full Hessian pattern."""
        return Hb.ravel()[self.h_full[1]]

    def H_triu_values(self, Hb: np.ndarray) -> np.ndarray:
        """Values of the stage blocks ``Hb`` in the CSC order of the upper-triangular pattern (OSQP)."""
        return Hb.ravel()[self._h_up_mask][self.h_triu[1]]

    def bounds(self, data: QPData) -> tuple[np.ndarray, np.ndarray]:
        """Row bounds ``(lba, uba)``: zero on the dynamics gaps, ``lo`` / ``hi`` on the constraint rows."""
        lba = np.zeros(self.m)
        uba = np.zeros(self.m)
        lba[self.con_rows] = data.lo.ravel()
        uba[self.con_rows] = data.hi.ravel()
        return lba, uba

    def primal_vector(self, w: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The variable vector ``v`` of an answer ``(w, x)`` (states scaled), for a warm start."""
        v = np.zeros(self.nv)
        v[self.w_idx] = w
        v[self.x_idx] = x / self.s[None, :]
        return v

    def split(self, v: np.ndarray) -> np.ndarray:
        """The inputs ``w`` (``(N,)``) of a variable vector ``v``."""
        return np.asarray(v, dtype=float).ravel()[self.w_idx]


def csc_with_map(rows: np.ndarray, cols: np.ndarray, nr: int, nc: int) -> tuple[sp.csc_matrix, np.ndarray]:
    """A CSC pattern with explicit entries at ``(rows, cols)`` and the map value-order -> CSC order."""
    ids = np.arange(1, rows.size + 1, dtype=float)
    M = sp.coo_matrix((ids, (rows, cols)), shape=(nr, nc)).tocsc()
    M.sort_indices()
    perm = M.data.astype(np.int64) - 1
    return M, perm
