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
their sums stay well scaled for batches around it (see :meth:`MultiAffinePlan.condition`).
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
        self.n_monomials = int(np.prod([1 + c.size for c in self.cols]))
        # G E_R and G B0 by one solve per frequency, then C0 G E_R and H0
        M = s[:, None, None] * np.eye(n) - A0
        rhs = np.concatenate([np.eye(n)[:, rows], B0], axis=1)
        X = np.linalg.solve(M, np.broadcast_to(rhs, (nf,) + rhs.shape))
        Gc, GB = X[..., :q], X[..., q:]                        # (nf, n, q), (nf, n, nu)
        CG = C0 @ Gc                                           # (nf, ny, q)
        H0 = C0 @ GB + D0                                      # (nf, ny, nu)
        rep = [[_integral_of(A0, B0, rows, int(c), cols) for c in cols] for cols in self.cols]
        keys: dict[tuple, int] = {}
        dets: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        fns: list[tuple[np.ndarray, np.ndarray]] = []
        pick = []
        choices = itertools.product(*[range(-1, c.size) for c in self.cols])   # row 0 slowest
        for choice in choices:
            # an entry whose state integrates another entry's state has that entry's
            # coefficients over s (see _integral_of): only the power of 1/s is new
            base = tuple(-1 if j < 0 else rep[k][j][0] for k, j in enumerate(choice))
            power = sum(rep[k][j][1] for k, j in enumerate(choice) if j >= 0)
            key = (base, power)
            if key not in keys:
                if base not in dets:
                    dets[base] = self._coefficients(base, Gc, GB, CG, H0)
                d, nm = dets[base]
                w = s ** -power if power else 1.0
                keys[key] = len(fns)
                fns.append((d * w, nm * w))
            pick.append(keys[key])
        m = len(fns)
        den = np.array([f[0] for f in fns]).reshape(m, nf)
        num = np.array([f[1] for f in fns]).reshape(m, ny, nu, nf)
        #: ``(n_monomials, m)`` 0/1: which coefficient function every monomial multiplies
        #: (``None``: one each)
        self.P = None
        if m < self.n_monomials:
            self.P = np.zeros((self.n_monomials, m))
            self.P[np.arange(self.n_monomials), pick] = 1.0
        # (an output that is a frequency-only combination of others, like a_z = (u0/g)(s alpha
        # - q), could skip its numerator; measured: near that output's zeros the combination
        # cancels to 4e-11 relative against 4e-12 for its own numerator, so every output keeps one)
        G = np.concatenate([den[:, None], num.reshape(m, -1, nf)], axis=1)
        #: ``F.T``: rows ``(function, re|im, frequency)``, for the product ``F.T @ V.T`` whose
        #: every real or imaginary part is one contiguous ``(nf, b)`` block
        self.FT = np.ascontiguousarray(np.stack([G.real, G.imag], axis=2).reshape(m, -1).T)
        #: ``|den|`` coefficients frequency-first, ``(nf, m)``, for the check in :meth:`response`
        self.den_abs_T = np.ascontiguousarray(np.abs(den).T)
        self.dims = (nf, ny, nu)
        # flat positions of every varying entry in A (then B), and their base values
        self._takeA = np.concatenate(self.flatA) if q else np.zeros(0, int)
        self._takeB = np.concatenate(self.flatB) if q else np.zeros(0, int)
        self._base = np.r_[np.concatenate(self.baseA) if q else [], np.concatenate(self.baseB) if q else []]
        # monomial i is the product over rows k of [1, offsets][:, pick[k, i]]: the offsets of
        # row k sit in [A entries | B entries] at cols_k, shifted by one for the leading 1
        offA = np.cumsum([0] + [f.size for f in self.flatA])
        offB = offA[-1] + np.cumsum([0] + [f.size for f in self.flatB])
        row_cols = [np.r_[np.arange(offA[k], offA[k + 1]), np.arange(offB[k], offB[k + 1])]
                    for k in range(q)]
        grids = np.meshgrid(*[np.r_[0, 1 + c] for c in row_cols], indexing="ij")
        self._pick = [g.reshape(-1) for g in grids]             # row 0 slowest

    def _coefficients(self, choice, Gc, GB, CG, H0) -> tuple[np.ndarray, np.ndarray]:
        """Denominator ``(nf,)`` and numerator ``(ny, nu, nf)`` coefficient of the monomial
        picking, in row ``k``, entry ``choice[k]`` (an index into ``cols[k]``; ``-1``: none)."""
        nf, n, _ = Gc.shape
        ny, nu = H0.shape[1:]
        picked = [(k, int(self.cols[k][j])) for k, j in enumerate(choice) if j >= 0]
        t = len(picked)
        if not t:
            return np.ones(nf, complex), np.moveaxis(H0, 0, -1).astype(complex)
        ks = [k for k, _ in picked]
        # the bordered matrix for every (y, u) at once: (nf, ny, nu, t + 1, t + 1)
        Z = np.zeros((nf, ny, nu, t + 1, t + 1), complex)
        for a, (_, c) in enumerate(picked):
            if c < n:                                          # an entry of A: -row c of G E_R
                Z[:, :, :, a, :t] = -Gc[:, c, ks][:, None, None, :]
                Z[:, :, :, a, t] = -GB[:, c][:, None, :]
            else:                                              # an entry of B: -e_u on input u
                Z[:, :, c - n, a, t] = -1.0
        Z[:, :, :, t, :t] = CG[:, :, ks][:, :, None, :]
        Z[:, :, :, t, t] = H0
        num = np.moveaxis(np.linalg.det(Z), 0, -1)
        den = (np.linalg.det(Z[:, 0, 0, :t, :t]) if all(c < n for _, c in picked)
               else np.zeros(nf, complex))
        return den, num

    def covers(self, mask: np.ndarray) -> bool:
        """Whether this plan's varying entries include every entry ``mask`` marks."""
        return bool(not np.any(mask & ~self.mask))

    def monomials(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``V (b, m)``: every product of one factor per varying row (``1`` or one offset of the
        batch's entry from the base), row 0 slowest."""
        b = A.shape[0]
        d = np.empty((b, 1 + self._base.size))
        d[:, 0] = 1.0
        na = self._takeA.size
        np.take(A.reshape(b, -1), self._takeA, axis=1, out=d[:, 1:1 + na])
        np.take(B.reshape(b, -1), self._takeB, axis=1, out=d[:, 1 + na:])
        d[:, 1:] -= self._base
        if not self._pick:
            return d[:, :1].copy()           # (the one monomial, 1)
        V = d[:, self._pick[0]]
        for pick in self._pick[1:]:
            V *= d[:, pick]
        return V if self.P is None else V @ self.P

    def response(self, V: np.ndarray, matmul, scratch, max_condition: float = np.inf
                 ) -> np.ndarray | None:
        """``H (b, nf, ny, nu)`` (a view of an ``(nf, ny, nu, b)`` array) for monomials ``V``;
        ``None`` when a denominator's rounding amplification ``sum_m |V_m d_m| / |d|`` exceeds
        ``max_condition`` somewhere (a set far from the base, right at a lightly damped pole).

        ``matmul(X, Y, out)`` is the product to use, ``scratch(name, shape)`` hands out reusable
        float arrays. All arithmetic is real, on contiguous ``(nf, b)`` blocks.
        """
        nf, ny, nu = self.dims
        b = V.shape[0]
        VT = np.ascontiguousarray(V.T)
        R = matmul(self.FT, VT, scratch("ma_R", (self.FT.shape[0], b)))
        R = R.reshape(1 + ny * nu, 2, nf, b)
        dr, di = R[0, 0], R[0, 1]
        g = scratch("ma_g", (nf, b))
        t = scratch("ma_t", (nf, b))
        np.multiply(dr, dr, out=g)
        g += np.multiply(di, di, out=t)
        if np.isfinite(max_condition):
            mag = matmul(self.den_abs_T, np.abs(VT, out=VT), t)      # sum_m |V_m| |d_m|
            mag *= mag
            if not np.all(mag <= (max_condition * max_condition) * g):
                return None
        np.divide(1.0, g, out=g)                                  # 1 / |d|^2
        np.multiply(dr, g, out=dr)                                # conj(d) / |d|^2
        np.multiply(di, g, out=di)
        out = np.empty((nf, ny, nu, b), complex)
        # real and imaginary parts in contiguous scratch (strided writes into the complex result
        # cost ~3x), copied into it once
        hr, hi = scratch("ma_hr", (nf, b)), scratch("ma_hi", (nf, b))
        for y in range(ny):
            for u in range(nu):
                nr, ni = R[1 + y * nu + u]
                np.multiply(nr, dr, out=hr)
                hr += np.multiply(ni, di, out=t)
                np.multiply(ni, dr, out=hi)
                hi -= np.multiply(nr, di, out=t)
                out[:, y, u].real = hr
                out[:, y, u].imag = hi
        return out.transpose(3, 0, 1, 2)

    def condition(self, V: np.ndarray) -> np.ndarray:
        """``sum_m |V_m F_m| / |sum_m V_m F_m|`` per set, denominator and numerators
        ``(b, 1 + ny nu, nf)``: the factor by which rounding in the sums is amplified."""
        nf = self.dims[0]
        b = V.shape[0]
        parts = self.FT.reshape(-1, 2, nf, self.FT.shape[1])           # (function, re|im, f, m)
        Fabs = np.hypot(parts[:, 0], parts[:, 1]).reshape(-1, self.FT.shape[1])
        mag = (np.abs(V) @ Fabs.T).reshape(b, -1, nf)
        R = (V @ self.FT.T).reshape(b, -1, 2, nf)
        val = np.hypot(R[:, :, 0], R[:, :, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            return mag / val



def _integral_of(A0, B0, rows, c: int, cols: np.ndarray) -> tuple[int, int]:
    r"""``(j, p)``: entry ``c`` of a varying row stands for entry ``cols[j]`` times :math:`s^{-p}`.

    When the state ``c`` is the integral of the state ``c2`` (row ``c`` of ``A_0`` is
    :math:`e_{c_2}^T`, ``B_0`` zero there, the row fixed: :math:`\dot x_c = x_{c_2}`, a modal
    displacement and its rate), :math:`G_{c,R} = G_{c_2,R}/s` and :math:`(GB_0)_c = (GB_0)_{c_2}/s`,
    so a monomial picking ``c`` in a row has the coefficients of the one picking ``c2`` over ``s``:
    with both varying (``omega_i`` and ``zeta_i`` in the row of :math:`\ddot\eta_i`) the monomials
    collapse to products of :math:`\Delta_{c_2} + \Delta_c/s`, expanded in powers of
    :math:`1/s` (48 coefficient functions instead of 81 for four modes).
    """
    n = A0.shape[0]
    where = {int(x): i for i, x in enumerate(cols)}
    power, cur = 0, int(c)
    for _ in range(n):
        if cur >= n or cur in set(rows.tolist()) or np.any(B0[cur]):
            break
        nz = np.flatnonzero(A0[cur])
        if nz.size != 1 or A0[cur, nz[0]] != 1.0 or int(nz[0]) not in where or nz[0] == cur:
            break
        cur, power = int(nz[0]), power + 1
    return where[cur], power
