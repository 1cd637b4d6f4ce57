r"""The KKT system of the QP for a fixed active set, in LAPACK band storage.

The linear algebra under the banded backend (:mod:`nnilc_opt.qp.banded`): one band LU
(``dgbtrf``/``dgbtrs``) of a matrix of fixed dimension ``N (c + 2n + 1)`` and half-bandwidth
``max(2n, n + c)``, cost ``O(N m b^2)``; never a dense ``N x N`` matrix.  Inactive rows stay
in place as trivial equations, so the pattern (and the scaling) never changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import lapack

from .problem import QPData, QPStructure

__all__ = ["BandedKKT", "ActiveSolve"]


class BandedKKT:
    r"""The KKT system of the QP for a given active set, in LAPACK band storage.

    Unknowns are ordered by time block, ``[mu_k (c), x_k (n), w_k, p_{k+1} (n)]``
    (``m = c + 2n + 1`` per block, ``N`` blocks, fixed dimension ``N m``), equations
    likewise (constraint row, stationarity in ``x_k``, in ``w_k``, dynamics ``k -> k+1``):

    .. math::

        \begin{bmatrix}
          0 & C_c & D_c & 0\\ C_c^\top & Q^{xx}_k & Q^{xw}_k & A^\top \\
          D_c^\top & Q^{wx}_k & Q^{ww}_k + W^w_k & B^\top \\ 0 & A & B & 0
        \end{bmatrix},
        \quad -I \text{ couples } p_{k+1} \leftrightarrow x_{k+1}.

    An inactive constraint row ``(k, i)`` keeps its place as the trivial equation
    ``mu_{k,i} = 0`` (unit row and column).  ``x_0 = x0`` and ``p_N = 0`` are unit rows
    too.  The band half-width is ``max(2n, n + c)``.  A symmetric diagonal (Ruiz)
    scaling, the same for every block, equilibrates the rows and columns.
    """

    def __init__(self, structure: QPStructure) -> None:
        st = structure
        self.st = st
        n, c, N = st.n, st.c, st.N
        self.m = m = c + 2 * n + 1
        self.imu = np.arange(c)
        self.ix = c + np.arange(n)
        self.iw = c + n
        self.ip = c + n + 1 + np.arange(n)
        self.dim = N * m
        # structural pattern of the diagonal block
        pat = np.zeros((m, m), dtype=bool)
        pat[np.ix_(self.imu, self.ix)] = pat[np.ix_(self.imu, [self.iw])] = True
        pat[np.ix_(self.ix, self.ix)] = pat[np.ix_(self.ix, [self.iw])] = True
        pat[self.iw, self.iw] = True
        pat[np.ix_(self.ix, self.ip)] = pat[np.ix_([self.iw], self.ip)] = True
        pat |= pat.T
        pat |= np.eye(m, dtype=bool)
        self.kl = self.ku = max(2 * n, n + c, 1)
        I, J = np.nonzero(pat)
        assert np.all(np.abs(I - J) <= self.kl)
        self.I, self.J = I, J
        self.R = 2 * self.kl + self.ku + 1
        self.off = n + c  # distance of the -I couplings from the diagonal
        base = np.zeros((m, m))
        base[np.ix_(self.imu, self.ix)] = st.Cc
        base[self.imu, self.iw] = st.Dc
        base[np.ix_(self.ip, self.ix)] = st.A
        base[self.ip, self.iw] = st.B
        base = base + base.T
        self.base = base
        self.Ez = np.concatenate([st.Cz, st.Dz[:, None]], axis=1)  # z = Ez [x; w]
        self._cache: dict[str, Any] | None = None

    def blocks(self, data: QPData) -> np.ndarray:
        """Unscaled diagonal blocks ``(N, m, m)`` with all constraint rows active."""
        st = self.st
        xw = np.r_[self.ix, self.iw]
        K = np.broadcast_to(self.base, (st.N, self.m, self.m)).copy()
        K[:, xw[:, None], xw[None, :]] += np.einsum("pi,kp,pj->kij", self.Ez, data.Wz, self.Ez)
        K[:, self.iw, self.iw] += data.Ww
        return K

    def scaling(self, data: QPData, iters: int = 12) -> np.ndarray:
        """Symmetric Ruiz scaling of a representative block (largest ``Wz``, median ``Ww``)."""
        st = self.st
        m = self.m
        K = self.base.copy()
        xw = np.r_[self.ix, self.iw]
        K[np.ix_(xw, xw)] += self.Ez.T @ np.diag(np.max(data.Wz, axis=0)) @ self.Ez
        K[self.iw, self.iw] += float(np.median(data.Ww))
        absK = np.abs(K)
        d = np.ones(m)
        for _ in range(iters):
            S = d[:, None] * absK * d[None, :]
            rn = S.max(axis=1)
            cpl = d[self.ix] * d[self.ip]  # the -I couplings, on x rows and p rows
            rn[self.ix] = np.maximum(rn[self.ix], cpl)
            rn[self.ip] = np.maximum(rn[self.ip], cpl)
            rn[rn == 0] = 1.0
            d = d / np.sqrt(rn)
        return d

    def rhs(self, data: QPData) -> np.ndarray:
        """Right-hand side without the bound entries ``(N, m)``."""
        st = self.st
        b = np.zeros((st.N, self.m))
        wz = data.Wz * data.zref  # (N, p)
        b[:, self.ix] = wz @ st.Cz
        b[:, self.iw] = wz @ st.Dz - data.cw
        return b

    def _matrix(self, data: QPData) -> dict[str, Any]:
        """Scaled band matrix with every constraint row active (depends on ``Wz`` and ``Ww`` only)."""
        st = self.st
        N, m = st.N, self.m
        K = self.blocks(data)
        d = self.scaling(data)
        K0x = K[0][:, self.ix].copy()  # x_0 columns, moved to the right-hand side
        K[0][:, self.ix] = 0.0
        K[0][self.ix, :] = 0.0
        # p_N = 0: drop its columns, unit rows
        K[N - 1][:, self.ip] = 0.0
        K[N - 1][self.ip, :] = 0.0
        Ks = K * d[None, :, None] * d[None, None, :]
        Ks[0, self.ix, self.ix] = 1.0
        Ks[N - 1, self.ip, self.ip] = 1.0
        # band storage (as the transpose, so that the LAPACK array is Fortran-ordered)
        abT = np.zeros((self.dim, self.R))
        kk = self.kl + self.ku
        abT.reshape(N, m, self.R)[:, self.J, kk + self.I - self.J] = Ks[:, self.I, self.J]
        cpl = -d[self.ix] * d[self.ip]
        # row (k+1)m + ix_a, column k m + ip_a  (k = 0..N-2): x_{k+1} rows, p_{k+1} columns
        cols_lo = (np.arange(N - 1)[:, None] * m + self.ip[None, :]).ravel()
        abT[cols_lo, kk + self.off] = np.tile(cpl, N - 1)
        # row k m + ip_a, column (k+1) m + ix_a: dynamics rows, x_{k+1} columns
        cols_up = ((np.arange(N - 1) + 1)[:, None] * m + self.ix[None, :]).ravel()
        abT[cols_up, kk - self.off] = np.tile(cpl, N - 1)
        return {"abT": abT, "d": d, "K0x": K0x, "Wz": data.Wz, "Ww": data.Ww}

    def prepare(self, data: QPData) -> dict[str, Any]:
        """Scaled band matrix and right-hand side, boundary rows fixed (active set free).

        The matrix depends on the data only through ``Wz`` and ``Ww``; it is cached and
        rebuilt only when they change (an ILC campaign normally keeps them fixed).
        """
        st = self.st
        mat = self._cache
        if mat is None or not (np.array_equal(mat["Wz"], data.Wz) and np.array_equal(mat["Ww"], data.Ww)):
            mat = self._cache = self._matrix(data)
        d = mat["d"]
        b = self.rhs(data)
        b[0] -= mat["K0x"] @ st.x0
        bs = b * d[None, :]
        bs[0, self.ix] = st.x0 / d[self.ix]
        bs[st.N - 1, self.ip] = 0.0
        # constraint rows of sample 0 get their bound minus C_c x_0 (added in solve)
        return {"abT": mat["abT"], "bs": bs, "d": d, "mu0_shift": -(st.Cc @ st.x0)}

    def _mask_rows(self, abT: np.ndarray, keep: np.ndarray) -> None:
        """Turn the multiplier unknowns of the rows ``~keep`` (``(N, c)``) into ``mu = 0`` in place.

        Row and column of each such unknown are zeroed and its diagonal set to 1:
        ``K_S = P K P + (I - P)`` with ``P`` the 0/1 diagonal of kept unknowns, applied to the
        transposed band storage ``abT[j, kl + ku + i - j] = K[i, j]`` one band diagonal at a
        time (``O(N m b)``, no fancy indexing).
        """
        N, m = self.st.N, self.m
        dim, kk = self.dim, self.kl + self.ku
        p = np.ones((N, m))
        p[:, self.imu] = keep
        p = p.reshape(-1)
        abT *= p[:, None]
        for r in range(self.kl, abT.shape[1]):
            o = r - kk  # K[j + o, j] sits in column r
            if o > 0:
                abT[: dim - o, r] *= p[o:]
            elif o < 0:
                abT[-o:, r] *= p[: dim + o]
        idx = (np.arange(N)[:, None] * m + self.imu[None, :])[~keep]
        abT[idx, kk] = 1.0

    def factor(self, prep: dict[str, Any], S: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray, int]:
        r"""Band LU of the dual-regularized KKT matrix of the active set ``S``.

        .. math::

            \begin{bmatrix} H & G_A^\top \\ G_A & -\delta I \end{bmatrix} \quad (\text{scaled units}),

        non-singular for every active set (dependent rows included) when ``delta > 0``.
        Returns LAPACK's ``(lu, piv, info)``.
        """
        abT = prep["abT"].copy()
        act = S != 0
        if not np.all(act):
            self._mask_rows(abT, act)
        idx = (np.arange(self.st.N)[:, None] * self.m + self.imu[None, :])[act]
        abT[idx, self.kl + self.ku] = -float(delta)
        return lapack.dgbtrf(abT.T, self.kl, self.ku, overwrite_ab=1)

    def backsolve(self, prep: dict[str, Any], fac: tuple[np.ndarray, np.ndarray, int], S: np.ndarray, data: QPData,
                  y: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        r"""Solve with a :meth:`factor` LU for the multiplier estimate ``y`` (``(N, c)``).

        The active rows read :math:`G_i u - (\delta / d_i^2)(\mu_i - y_i) = b_i` (``d_i`` the
        row scaling), i.e. the Newton step of the augmented Lagrangian with penalty
        :math:`\sigma_i = d_i^2 / \delta` at multiplier ``y``.  Returns ``(w, x, mu)`` or
        ``None`` if LAPACK fails.
        """
        st = self.st
        d = prep["d"]
        dmu = d[self.imu][None, :]
        bs = prep["bs"].copy()
        bnd = np.where(S > 0, data.hi, np.where(S < 0, data.lo, 0.0))
        bnd = np.where(S == 0, 0.0, bnd)
        bnd[0] = np.where(S[0] == 0, 0.0, bnd[0] + prep["mu0_shift"])
        bs[:, self.imu] = np.where(S == 0, 0.0, bnd * dmu - float(delta) * y / dmu)
        sol, info = lapack.dgbtrs(fac[0], self.kl, self.ku, bs.reshape(-1, 1), fac[1])
        if info != 0 or not np.all(np.isfinite(sol)):
            return None
        u = sol.reshape(st.N, self.m) * d[None, :]
        return u[:, self.iw].copy(), u[:, self.ix].copy(), np.where(S == 0, 0.0, u[:, self.imu])

    def solve(self, prep: dict[str, Any], S: np.ndarray, data: QPData, *, reg: float = 0.0,
              mu_init: np.ndarray | None = None, refine: int = 0) -> "ActiveSolve":
        r"""Solve the KKT system for the active set ``S`` (``(N, c)`` in {-1, 0, +1}).

        With ``reg = 0`` this is one band LU of the exact KKT matrix (singular when the
        active rows are linearly dependent).  With ``reg = delta > 0`` the dual block of
        the active rows gets ``-delta`` on its diagonal (in scaled units), which makes the
        matrix non-singular for any active set, and the answer is refined by the proximal
        method of multipliers (Rockafellar, Math. Oper. Res. 1(2), 1976) on the same LU:

        .. math::

            \begin{bmatrix} H & G_A^\top \\ G_A & -\delta I \end{bmatrix}
            \begin{bmatrix} u^{j+1} \\ \mu^{j+1} \end{bmatrix}
            = \begin{bmatrix} -g \\ b_A - \delta \mu^{j} \end{bmatrix},
            \qquad G_A u^{j+1} - b_A = \delta (\mu^{j+1} - \mu^{j}),

        which converges to a solution of the exact system whenever the active rows are
        consistent (the multipliers of dependent rows are then one of the many valid
        splits); for inconsistent rows the primal residual stalls at the least-squares
        mismatch and is reported.

        Returns
        -------
        ActiveSolve
            ``w (N,)``, ``x (N, n)`` (``x_0 .. x_{N-1}``), ``mu (N, c)``, LAPACK's info,
            the largest residual of the active rows ``|G_A u - b_A|`` (scaled units, 0 when
            ``reg = 0``) and the number of refinement solves.
        """
        st = self.st
        N, m, c = st.N, self.m, st.c
        d = prep["d"]
        abT = prep["abT"].copy()
        bs = prep["bs"].copy()
        kk = self.kl + self.ku
        ga = np.zeros(0, dtype=np.int64)
        if c:
            inactive = S == 0
            bnd = np.where(S > 0, data.hi, np.where(S < 0, data.lo, 0.0))
            bnd = np.where(inactive, 0.0, bnd)
            bnd[0] = np.where(inactive[0], 0.0, bnd[0] + prep["mu0_shift"])
            bs[:, self.imu] = bnd * d[self.imu][None, :]
            if np.any(inactive):
                self._mask_rows(abT, ~inactive)
            kac, iac = np.nonzero(~inactive)
            ga = kac * m + self.imu[iac]
        delta = 0.0
        lu, piv, info = lapack.dgbtrf(abT.T, self.kl, self.ku, overwrite_ab=0)
        if info != 0 and reg and ga.size:
            # dependent active rows: the exact matrix is singular; regularize its dual block
            delta = float(reg)
            abT[ga, kk] = -delta
            lu, piv, info = lapack.dgbtrf(abT.T, self.kl, self.ku, overwrite_ab=1)
        if info != 0:
            return ActiveSolve(None, None, None, int(info), math.inf, 0)
        b = bs.reshape(-1)
        y_old = np.zeros(ga.size)
        if delta and mu_init is not None:
            y_old = (np.asarray(mu_init, float)[kac, iac] / d[self.imu][iac])
            b = b.copy()
            b[ga] = bs.reshape(-1)[ga] - delta * y_old
        y, info = lapack.dgbtrs(lu, self.kl, self.ku, b.reshape(-1, 1), piv)
        if info != 0:
            return ActiveSolve(None, None, None, int(info), math.inf, 0)
        y = y.ravel()
        resid, solves = 0.0, 1
        if delta:
            resid = float(np.max(delta * np.abs(y[ga] - y_old)))
            floor = 1e-15 * (1.0 + float(np.max(np.abs(bs.reshape(-1)[ga]))))
            stalls = 0
            for _ in range(refine):
                if resid <= floor:
                    break
                y_old = y[ga].copy()
                b = bs.reshape(-1).copy()
                b[ga] -= delta * y_old
                y_new, info = lapack.dgbtrs(lu, self.kl, self.ku, b.reshape(-1, 1), piv)
                if info != 0:
                    return ActiveSolve(None, None, None, int(info), math.inf, solves)
                solves += 1
                y_new = y_new.ravel()
                r_new = float(np.max(delta * np.abs(y_new[ga] - y_old)))
                y = y_new
                stalls = stalls + 1 if r_new > 0.5 * resid else 0
                resid = r_new
                if stalls >= 2:
                    break
        u = y.reshape(N, m) * d[None, :]
        return ActiveSolve(u[:, self.iw].copy(), u[:, self.ix].copy(), u[:, self.imu].copy(), 0, resid, solves)


@dataclass(frozen=True, eq=False)
class ActiveSolve:
    """Answer of :meth:`BandedKKT.solve` for one active set (arrays ``None`` on a LAPACK failure)."""

    w: np.ndarray | None
    x: np.ndarray | None
    mu: np.ndarray | None
    info: int
    residual: float
    solves: int

