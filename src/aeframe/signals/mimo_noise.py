r"""Noise statistics of MIMO response estimates: averages of Welch segments, and the shrinkage of
the response errors' cross-output covariance.

:func:`aeframe.signals.mimo.mimo_response` reports, for every frequency and input column, the
complex covariance :math:`C = E[(\hat H_{\cdot j} - H_{\cdot j})(\hat H_{\cdot j} -
H_{\cdot j})^H]` of the errors of all outputs at once (turbulence drives every output: the
errors are correlated). It is a sample covariance of ``dof`` complex noise vectors (the
unexcited harmonics nearby, or the Welch averages): with few of them its off-diagonal part is
noisy and, with fewer than ``n_out``, singular. :func:`shrink_to_diagonal` pulls it toward its
own diagonal (Schäfer & Strimmer 2005, target "D"; a Ledoit-Wolf-type shrinkage of the
correlations), keeping the diagonal -- each point's variance -- unchanged.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import DataError, InputError

__all__ = ["NoNoiseBinsError", "equivalent_averages", "shrink_to_diagonal"]


class NoNoiseBinsError(DataError):
    """An orthogonal-multisine record without noise-only frequencies near its band: its
    responses are exact but their uncertainty cannot be measured (``mimo_response("auto")``
    says so and falls back to conditioned spectra)."""


def _interp(w_src: np.ndarray, w_dst: np.ndarray, vals: np.ndarray, var: np.ndarray,
            coh: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation along axis 0 of ``vals`` (complex) and ``coh``; variances combined
    as of independent points (covariances ``(n, p, p)`` alike)."""
    i = np.clip(np.searchsorted(w_src, w_dst, side="right") - 1, 0, w_src.size - 2)
    a = ((w_dst - w_src[i]) / (w_src[i + 1] - w_src[i]))[:, None]
    av = a.reshape((-1,) + (1,) * (np.ndim(var) - 1))
    return ((1 - a) * vals[i] + a * vals[i + 1], (1 - av) ** 2 * var[i] + av**2 * var[i + 1],
            (1 - a) * coh[i] + a * coh[i + 1])


def equivalent_averages(window: np.ndarray, n_segments: int, step: int) -> float:
    r"""Equivalent number of independent averages of ``n_segments`` windowed segments ``step``
    samples apart (Welch 1967): :math:`n_d / [1 + 2\sum_{l \ge 1}(1 - l/n_d)\rho(l)]`,
    :math:`\rho(l) = (\sum_t w_t w_{t+lS})^2/(\sum_t w_t^2)^2`."""
    w = np.asarray(window, dtype=float)
    L = w.size
    lags = np.arange(1, n_segments)
    lags = lags[lags * step < L]
    rho = np.array([np.dot(w[: L - lg * step], w[lg * step:]) ** 2 for lg in lags]) / \
        np.dot(w, w) ** 2 if lags.size else np.zeros(0)
    return float(n_segments / (1 + 2 * np.sum((1 - lags / n_segments) * rho)))


def shrink_to_diagonal(cov: np.ndarray, dof: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Shrink sample covariances toward their diagonals (every block at once).

    .. math::

        C_s = (1 - \lambda)\,C + \lambda\,\mathrm{diag}(C),\qquad
        \lambda = \min\Bigl(1, \frac{\sum_{i \ne j} (1 - |r_{ij}|^2)^2 / n}
                                     {\sum_{i \ne j} |r_{ij}|^2}\Bigr),

    with :math:`r` the sample correlations and :math:`n` = ``dof`` the complex samples behind
    each block: the numerator estimates the sampling variance of the correlations (large-sample
    variance of a complex Gaussian sample correlation), the denominator their size (Schäfer &
    Strimmer, *Stat. Appl. Genet. Mol. Biol.* 4, 2005, target D). Correlations that are mostly
    sampling noise are shrunk away (:math:`\lambda \to 1`: the independent-points weighting);
    strong ones are kept. The shrunk correlation matrix has eigenvalues :math:`\ge \lambda`, so a
    block estimated from fewer samples than outputs (rank :math:`\le n`) becomes invertible.
    Zero-variance outputs are left uncorrelated.

    Parameters
    ----------
    cov
        ``(..., p, p)`` Hermitian sample covariances.
    dof
        Complex samples per estimate (noise bins, or equivalent Welch averages less inputs).

    Returns
    -------
    shrunk, lam
        The shrunk covariances (same shape, same diagonal) and :math:`\lambda` per block
        (``cov.shape[:-2]``).
    """
    c = np.asarray(cov)
    if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
        raise InputError(f"covariances must be (..., p, p), got shape {c.shape}", field="cov",
                         fix="pass one square matrix per block")
    if not (np.isfinite(dof) and dof > 0):
        raise InputError(f"dof must be > 0, got {dof!r}", field="dof",
                         fix="give the number of complex samples behind each covariance")
    d = np.real(np.diagonal(c, axis1=-2, axis2=-1))
    s = np.sqrt(np.maximum(d, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = c / (s[..., :, None] * s[..., None, :])
    off = ~np.eye(c.shape[-1], dtype=bool)
    r2 = np.where(off & np.isfinite(r), np.abs(r) ** 2, 0.0)
    r2 = np.minimum(r2, 1.0)
    num = np.sum(np.where(off, (1.0 - r2) ** 2, 0.0), axis=(-2, -1)) / float(dof)
    den = np.sum(r2, axis=(-2, -1))
    lam = np.where(den > 0, np.minimum(1.0, num / np.where(den > 0, den, 1.0)), 1.0)
    shrunk = np.where(off, (1.0 - lam[..., None, None]) * c, c)
    return shrunk, lam
