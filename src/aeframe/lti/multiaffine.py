r"""Frequency responses of a batch whose varying rows enter multi-affinely: one matrix product.

When a batch of systems differs from a base system :math:`(A_0, B_0, C_0, D_0)` only in a few
entries of a few rows ``R`` of :math:`[A\ B]` (``C, D`` unchanged), write the changes as
:math:`\Delta A = E_R\,\Delta A_R`, :math:`\Delta B = E_R\,\Delta B_R` and
:math:`G = (sI - A_0)^{-1}`. With :math:`w = \Delta A_R x + \Delta B_R u`,

.. math::

    (I - \Delta A_R G E_R)\,w = (\Delta A_R G B_0 + \Delta B_R)\,u,\qquad
    y = H_0 u + C_0 G E_R\,w,

so :math:`H_{yu} = N_{yu}/d` with :math:`d = \det(I - \Delta A_R G E_R)` and :math:`N_{yu}` the
determinant of the bordered matrix

.. math::

    Z_{yu} = \begin{bmatrix} I - \Delta A_R G E_R & -(\Delta A_R G B_0 + \Delta B_R)_u \\
                             (C_0 G E_R)_y & H_{0,yu} \end{bmatrix}.

Row ``k`` of both matrices is affine in row ``k`` of :math:`[\Delta A_R\ \Delta B_R]` alone, so
both determinants are *multi-affine* in the rows: sums over the monomials that pick, for every
varying row, either nothing or one of its varying entries (:math:`\prod_k (1 + J_k)` monomials
for ``J_k`` varying entries in row ``k``; ``3**4 = 81`` for four modes with free
:math:`\omega_i, \zeta_i`). The coefficient of a monomial is a small determinant of entries of
:math:`G`, :math:`GB_0`, :math:`C_0 G` and :math:`H_0` (the rows not picked are unit rows and drop
out), a function of frequency only, computed once per grid by linear solves. A batch then costs
its monomials ``V (b, m)``, one real matrix product ``V @ F`` giving every denominator and
numerator, and one division: exact (no linearization), no per-set or per-frequency solves.

At the base point ``d = 1`` and ``N = H_0``: the monomials are the offsets from the base, so
their sums stay well scaled for batches around it (see :func:`condition`).
"""

from __future__ import annotations

import itertools

import numpy as np

#: largest number of monomials a plan is built for (the product costs ``b * m`` times the
#: coefficient row length; above this the batched elimination is cheaper)
MAX_MONOMIALS = 256


class MultiAffinePlan:
    """Frequency-only coefficients of the monomial form for one pattern of varying entries.

    Parameters
    ----------
    A0, B0, C0, D0
        The base system.
    rows
        The rows ``R`` of ``[A B]`` that may vary, ``(q,)``.
    mask
        ``(q, n + nu)`` booleans: which entries of those rows vary (columns of ``A``, then ``B``).
    s
        ``1j * omega``, ``(nf,)``.
    """

    def __init__(self, A0, B0, C0, D0, rows, mask, s) -> None:
        A0, B0, C0, D0 = (np.asarray(x, dtype=float) for x in (A0, B0, C0, D0))
        n, nu = B0.shape
        ny = C0.shape[0]
        nf = s.size
        rows = np.asarray(rows, dtype=int)
        q = rows.size
        self.mask = np.asarray(mask, dtype=bool).copy()
        self.rows = rows
        self.cols = [np.flatnonzero(self.mask[k]) for k in range(q)]
        # where each varying entry is in the flattened A (or B) and its base value
        self.flatA = [rows[k] * n + c[c < n] for k, c in enumerate(self.cols)]
        self.flatB = [rows[k] * nu + (c[c >= n] - n) for k, c in enumerate(self.cols)]
        self.baseA = [A0.reshape(-1)[i] for i in self.flatA]
        self.baseB = [B0.reshape(-1)[i] for i in self.flatB]
        self.n_monomials = m = int(np.prod([1 + c.size for c in self.cols]))
        # G E_R and G B0 by one solve per frequency, then C0 G E_R and H0
        M = s[:, None, None] * np.eye(n) - A0
        rhs = np.concatenate([np.eye(n)[:, rows], B0], axis=1)
        X = np.linalg.solve(M, np.broadcast_to(rhs, (nf,) + rhs.shape))
        Gc, GB = X[..., :q], X[..., q:]                        # (nf, n, q), (nf, n, nu)
        CG = C0 @ Gc                                           # (nf, ny, q)
        H0 = C0 @ GB + D0                                      # (nf, ny, nu)
        den = np.zeros((m, nf), complex)
        num = np.zeros((m, ny, nu, nf), complex)
        choices = itertools.product(*[range(-1, c.size) for c in self.cols])   # row 0 slowest
        for i, choice in enumerate(choices):
            picked = [(k, int(self.cols[k][j])) for k, j in enumerate(choice) if j >= 0]
            t = len(picked)
            if not t:
                den[i] = 1.0
                num[i] = np.moveaxis(H0, 0, -1)
                continue
            ks = [k for k, _ in picked]
            # the bordered matrix for every (y, u) at once: (nf, ny, nu, t + 1, t + 1)
            Z = np.zeros((nf, ny, nu, t + 1, t + 1), complex)
            for a, (_, c) in enumerate(picked):
                if c < n:                                      # an entry of A: -row c of G E_R
                    Z[:, :, :, a, :t] = -Gc[:, c, ks][:, None, None, :]
                    Z[:, :, :, a, t] = -GB[:, c][:, None, :]
                else:                                          # an entry of B: -e_u on input u
                    Z[:, :, c - n, a, t] = -1.0
            Z[:, :, :, t, :t] = CG[:, :, ks][:, :, None, :]
            Z[:, :, :, t, t] = H0
            num[i] = np.moveaxis(np.linalg.det(Z), 0, -1)
            if all(c < n for _, c in picked):
                den[i] = np.linalg.det(Z[:, 0, 0, :t, :t])
        self.den, self.num = den, num
        #: outputs whose numerators enter the product; every other output ``y`` is
        #: ``sum_j coef[y][j] H_kept[j] + offset[y]`` (frequency-only, see :func:`_dependent`)
        self.kept, self.derived = _dependent(den, num, np.moveaxis(H0, 0, -1))
        G = np.concatenate([den[:, None], num[:, self.kept].reshape(m, -1, nf)], axis=1)
        #: ``F.T``: rows ``(function, re|im, frequency)``, for the product ``F.T @ V.T`` whose
        #: every real or imaginary part is one contiguous ``(nf, b)`` block
        self.FT = np.ascontiguousarray(np.stack([G.real, G.imag], axis=2).reshape(m, -1).T)
        #: ``|F|`` entrywise, ``(m, n_functions * nf)``, for :meth:`condition`
        self.Fabs = np.abs(G).reshape(m, -1)
        self.dims = (nf, ny, nu)
        # flat positions of every varying entry in A (then B), and their base values
        self._takeA = np.concatenate(self.flatA) if q else np.zeros(0, int)
        self._takeB = np.concatenate(self.flatB) if q else np.zeros(0, int)
        self._base = np.r_[np.concatenate(self.baseA) if q else [], np.concatenate(self.baseB) if q else []]
        # where row k's offsets sit in [A entries | B entries]
        offA = np.cumsum([0] + [f.size for f in self.flatA])
        offB = offA[-1] + np.cumsum([0] + [f.size for f in self.flatB])
        self._row_cols = [np.r_[np.arange(offA[k], offA[k + 1]), np.arange(offB[k], offB[k + 1])]
                          for k in range(q)]

    def covers(self, mask: np.ndarray) -> bool:
        """Whether this plan's varying entries include every entry ``mask`` marks."""
        return bool(not np.any(mask & ~self.mask))

    def monomials(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``V (b, m)``: every product of one factor per varying row (``1`` or one offset of the
        batch's entry from the base), row 0 slowest."""
        b = A.shape[0]
        d = np.concatenate([A.reshape(b, -1)[:, self._takeA], B.reshape(b, -1)[:, self._takeB]],
                           axis=1)
        d -= self._base
        V = np.ones((b, 1))
        for cols in self._row_cols:
            v = np.empty((b, 1 + cols.size))
            v[:, 0] = 1.0
            v[:, 1:] = d[:, cols]
            V = (V[:, :, None] * v[:, None, :]).reshape(b, -1)
        return V

    def response(self, V: np.ndarray, matmul, scratch) -> np.ndarray:
        """``H (b, nf, ny, nu)`` (a view of an ``(nf, ny, nu, b)`` array) for monomials ``V``.

        ``matmul(X, Y, out)`` is the product to use, ``scratch(name, shape)`` hands out reusable
        float arrays. All arithmetic is real, on contiguous ``(nf, b)`` blocks.
        """
        nf, ny, nu = self.dims
        b = V.shape[0]
        nk = len(self.kept)
        R = matmul(self.FT, np.ascontiguousarray(V.T), scratch("ma_R", (self.FT.shape[0], b)))
        R = R.reshape(1 + nk * nu, 2, nf, b)
        dr, di = R[0, 0], R[0, 1]
        g = scratch("ma_g", (nf, b))
        t = scratch("ma_t", (nf, b))
        np.multiply(dr, dr, out=g)
        g += np.multiply(di, di, out=t)
        np.divide(1.0, g, out=g)                                  # 1 / |d|^2
        np.multiply(dr, g, out=dr)                                # conj(d) / |d|^2
        np.multiply(di, g, out=di)
        out = np.empty((nf, ny, nu, b), complex)
        # real and imaginary parts of the kept outputs in contiguous scratch (strided writes into
        # the complex result cost ~3x), copied into it once
        Hk = scratch("ma_H", (nk, nu, 2, nf, b))
        for c, y in enumerate(self.kept):
            for u in range(nu):
                nr, ni = R[1 + c * nu + u]
                hr, hi = Hk[c, u]
                np.multiply(nr, dr, out=hr)
                hr += np.multiply(ni, di, out=t)
                np.multiply(ni, dr, out=hi)
                hi -= np.multiply(nr, di, out=t)
                out[:, y, u].real = hr
                out[:, y, u].imag = hi
        hr, hi = g, scratch("ma_hi", (nf, b))           # (g no longer needed)
        for y, (coef, off, j) in self.derived.items():
            for u in range(nu):
                hr[...] = off[u].real[:, None]
                hi[...] = off[u].imag[:, None]
                for c in range(j):
                    xr, xi = Hk[c, u]
                    cr, ci = coef[c].real[:, None], coef[c].imag[:, None]
                    hr += np.multiply(xr, cr, out=t)
                    hr -= np.multiply(xi, ci, out=t)
                    hi += np.multiply(xi, cr, out=t)
                    hi += np.multiply(xr, ci, out=t)
                out[:, y, u].real = hr
                out[:, y, u].imag = hi
        return out.transpose(3, 0, 1, 2)

    def condition(self, V: np.ndarray) -> np.ndarray:
        """``sum_m |V_m F_m| / |sum_m V_m F_m|`` per set, denominator and the kept numerators
        ``(b, 1 + n_kept nu, nf)``: the factor by which rounding in the sums is amplified."""
        nf = self.dims[0]
        b = V.shape[0]
        mag = (np.abs(V) @ self.Fabs).reshape(b, -1, nf)
        R = (V @ self.FT.T).reshape(b, -1, 2, nf)
        val = np.hypot(R[:, :, 0], R[:, :, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            return mag / val


def _dependent(den: np.ndarray, num: np.ndarray, H0: np.ndarray, rtol: float = 1e-12):
    """Outputs whose numerators are frequency-only combinations of earlier outputs' and ``den``.

    ``num (m, ny, nu, nf)``: output ``y`` is *derived* when for every frequency
    ``num[:, y, u] = sum_j c_j num[:, kept_j, u] + e_u den`` (all monomials and inputs at once,
    least squares on equilibrated rows, residual at rounding level), so that
    ``H_y = sum_j c_j H_kept_j + e_u`` after the division -- for instance
    :math:`a_z = (u_0/g)(\dot\alpha - q)` with :math:`\dot\alpha = s\alpha` when the
    :math:`\alpha` row does not vary. The rewrite is kept only if it reproduces ``H0``
    (``(ny, nu, nf)``, the base point) to ``rtol`` (no cancellation there). Returns
    ``kept`` (output indices) and ``{y: (c (n_kept_y, nf), e (nu, nf), n_kept_y)}``.
    """
    m, ny, nu, nf = num.shape
    kept: list[int] = []
    derived: dict[int, tuple[np.ndarray, np.ndarray, int]] = {}
    for y in range(ny):
        if kept:
            j = len(kept)
            # rows (f, m, u), columns: kept outputs, then one offset per input
            basis = np.zeros((nf, m, nu, j + nu), complex)
            for c, yk in enumerate(kept):
                basis[..., c] = np.moveaxis(num[:, yk], -1, 0)
            for u in range(nu):
                basis[:, :, u, j + u] = den.T
            target = np.moveaxis(num[:, y], -1, 0)            # (nf, m, nu)
            basis = basis.reshape(nf, m * nu, j + nu)
            target = target.reshape(nf, m * nu)
            scale = np.maximum(np.abs(basis).max(axis=-1), np.abs(target))
            ok = scale > 0
            scale = np.where(ok, scale, 1.0)
            Qm, Rm = np.linalg.qr(basis / scale[..., None])
            x = np.linalg.solve(Rm, np.einsum("fmk,fm->fk", Qm.conj(), target / scale)[..., None])
            x = x[..., 0]                                     # (nf, j + nu)
            resid = np.abs(np.einsum("fmk,fk->fm", basis, x) - target) / scale
            if np.all(np.isfinite(x)) and resid.max() <= 1e-10:
                coef, off = x[:, :j].T, x[:, j:].T            # (j, nf), (nu, nf)
                approx = np.einsum("jf,juf->uf", coef, H0[kept]) + off
                if np.all(np.abs(approx - H0[y]) <= rtol * np.abs(H0[y])):
                    derived[y] = (np.ascontiguousarray(coef), np.ascontiguousarray(off), j)
                    continue
        kept.append(y)
    return kept, derived

