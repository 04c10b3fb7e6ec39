r"""A frequency-domain likelihood with a model discrepancy: a Gaussian process per output over
log-frequency (Kennedy & O'Hagan), for simplified models whose residuals are not white."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.data import FrequencyResponseData
from ..core.errors import InputError
from .likelihood import FrequencyLikelihood, _abs2


class DiscrepancyLikelihood(FrequencyLikelihood):
    r"""Frequency-domain likelihood with a Gaussian-process model discrepancy per output.

    A simplified model misfits the data *smoothly* across frequency (its residuals fail the
    whiteness test), and the white likelihood then treats every frequency as independent
    evidence for the wrong parameters. Here the residual of output *j* is (Kennedy & O'Hagan)

    .. math::

        e_j = z_j - H_j(\theta) = \delta_j + n_j, \qquad
        \delta_j \sim \mathcal{CN}\big(0,\, s_j^2 K_\ell\big), \qquad
        n_j \sim \mathcal{CN}(0,\, \sigma_j^2 P_j),

    a circular complex Gaussian process over :math:`x = \ln\omega` with the squared-exponential
    kernel :math:`K_\ell(x, x') = \exp(-(x - x')^2 / 2\ell^2)`, independent between outputs and
    inputs, plus the usual noise (``P`` its known per-point profile). Nuisance parameters per
    output: ``log_delta_<out>`` (:math:`\ln s_j`) and, unless the noise is known,
    ``log_sigma_<out>``. The length scale is marginalized exactly over a discrete uniform prior on
    a log-spaced grid (``length_scales``), per output, so the sampler never has to move it:

    .. math::

        \log L_j = \log \tfrac{1}{G}\sum_{g} \mathcal{CN}\big(\tilde e_j;\,0,\,
        s_j^2 \tilde K_{\ell_g} + \sigma_j^2 I\big),

    with :math:`\tilde e = P^{-1/2} e` and :math:`\tilde K = P^{-1/2} K P^{-1/2}`. Each
    :math:`\tilde K_{\ell_g}` is eigendecomposed once (eigenvalues below ``1e-10`` of the largest
    dropped: those directions are pure noise), so a batch of walkers costs one projection of the
    residuals per output, whatever their :math:`(s, \sigma)`.

    Why a GP rather than an unknown smooth noise spectrum: the latter widens the noise where the
    model misfits but still treats the frequencies as independent, so the intervals keep
    shrinking as :math:`1/\sqrt{N}` around the biased estimate; a correlated discrepancy makes
    the misfit one smooth function, worth a few independent observations, and lets the
    parameters trade off against it.

    Parameters
    ----------
    model, data, noise
        As :class:`FrequencyLikelihood`; ``"auto"`` is ``"known"`` with an absolute
        ``noise_std``, else ``"sampled"`` (``"marginal"`` is sampled here too).
    length_scales
        Grid of :math:`\ell` in natural-log frequency units; default 8 values log-spaced from
        twice the grid spacing to the grid's span.
    amplitude
        ``(low, high)``: the range of the uniform prior on :math:`\ln s_j`, relative to the
        output's RMS; default ``(1e-4, 1)`` (learned from the data). A ``low`` of a few percent
        states that the model is known to miss by at least that much (the size of the elastic
        effects it lacks): without it the amplitude is learned, and a broadband misfit that a
        parameter shift explains is explained by the shift (Occam), not by the discrepancy.
    """

    def __init__(self, model: Any, data: FrequencyResponseData, noise: str = "auto",
                 length_scales: np.ndarray | None = None,
                 amplitude: tuple[float, float] = (1e-4, 1.0)) -> None:
        super().__init__(model, data, noise)
        pair = (list(amplitude) if not isinstance(amplitude, str | bytes)
                and hasattr(amplitude, "__iter__") else None)
        if (pair is None or len(pair) != 2
                or not all(isinstance(a, int | float) and not isinstance(a, bool) for a in pair)):
            raise InputError(f"amplitude must be (low, high) relative to the output RMS, got "
                             f"{amplitude!r}", field="discrepancy.amplitude",
                             fix="e.g. amplitude = [0.05, 1.0]")
        lo_a, hi_a = float(pair[0]), float(pair[1])
        if not 0.0 < lo_a < hi_a < np.inf:
            raise InputError(f"amplitude must satisfy 0 < low < high, got {amplitude!r}",
                             field="discrepancy.amplitude", fix="e.g. amplitude = [0.05, 1.0]")
        self.amplitude = (lo_a, hi_a)
        if self.noise == "marginal":
            # the variance is not integrated out in closed form under a GP: sample it
            super().__init__(model, data, "sampled")
        x = np.log(self.omega)
        if length_scales is None:
            dx = float(np.median(np.diff(np.sort(x)))) if x.size > 1 else 1.0
            span = float(np.ptp(x)) or 1.0
            length_scales = np.geomspace(2.0 * dx, span, 8)
        ls = np.asarray(length_scales, dtype=float).ravel()
        if ls.size == 0 or not np.all(np.isfinite(ls) & (ls > 0)):
            raise InputError("length_scales must be positive numbers", field="discrepancy.length_scales",
                             fix="e.g. [0.05, 0.2, 1.0] (natural-log frequency units)")
        self.length_scales = ls
        nf, ny, nu = self.z.shape
        d2 = (x[:, None] - x[None, :]) ** 2
        # whitening per point: e * sqrt(w) has unit (known) or sigma^2 (sampled) noise variance
        self._sw = np.sqrt(np.broadcast_to(self._w, self.z.shape))
        self._basis, self._lam, self._seg = [], [], []
        for j in range(ny):
            Q_all, lam_all, seg = [], [], [0]
            for ell in ls:
                K = np.exp(-0.5 * d2 / ell**2)
                dw = self._sw[:, j, 0]         # inputs share the whitening (checked below)
                Kt = dw[:, None] * K * dw[None, :]
                lam, Q = np.linalg.eigh(Kt)
                keep = lam > 1e-10 * lam.max()
                Q_all.append(Q[:, keep])
                lam_all.append(lam[keep])
                seg.append(seg[-1] + int(keep.sum()))
            self._basis.append(np.concatenate(Q_all, axis=1))      # (nf, sum r)
            self._lam.append(np.concatenate(lam_all))
            self._seg.append(np.array(seg))
        if nu > 1 and not np.allclose(self._sw, self._sw[:, :, :1]):
            raise InputError("the discrepancy likelihood needs the same noise profile for every "
                             "input", field="discrepancy", fix="fit one input at a time")

    @property
    def nuisance_names(self) -> list[str]:
        outs = self.output_names
        sig = [f"log_sigma_{o}" for o in outs] if self.noise == "sampled" else []
        return sig + [f"log_delta_{o}" for o in outs]

    def nuisance_priors(self) -> list[Any]:
        """Default priors: ``log_sigma`` uniform over 1e-6..10 times the output's RMS (as the
        sampled mode), ``log_delta`` uniform over ``amplitude`` (default 1e-4..1) times the
        output's RMS."""
        from ..core.priors import Uniform
        rms = self.output_rms()
        sig = [Uniform(math.log(1e-6 * r), math.log(10.0 * r)) for r in rms] \
            if self.noise == "sampled" else []
        lo, hi = self.amplitude
        return sig + [Uniform(math.log(lo * r), math.log(hi * r)) for r in rms]

    def initial_nuisance(self, noise_variance: np.ndarray) -> np.ndarray:
        """A starting point: the noise at half of fd-mle's residual std, the discrepancy at it."""
        r = np.asarray(noise_variance, dtype=float)
        lo, hi = self.amplitude
        rms = np.asarray(self.output_rms(), dtype=float)
        half = 0.5 * np.log(r)
        # the discrepancy inside its prior's support, however small the residual (a margin
        # that fits a narrow range too); the noise from the residual itself, in its own support
        margin = min(0.1, 0.25 * math.log(hi / lo))
        ls = np.clip(half, np.log(lo * rms) + margin, np.log(hi * rms) - margin)
        sig = (np.clip(half - math.log(2.0), np.log(1e-6 * rms) + 0.1, np.log(10.0 * rms) - 0.1)
               if self.noise == "sampled" else np.empty(0))
        return np.concatenate([sig, ls])

    def _split(self, nuisance: np.ndarray | None, batch: int) -> tuple[np.ndarray, np.ndarray]:
        ny = self.n_outputs
        if nuisance is None:
            raise InputError("the discrepancy likelihood needs its nuisance parameters",
                             field="nuisance", fix=f"pass {self.nuisance_names}")
        nz = np.atleast_2d(np.asarray(nuisance, dtype=float))
        if self.noise == "sampled":
            var_n = np.exp(2.0 * nz[:, :ny])
            log_s = nz[:, ny:]
        else:
            var_n = np.ones((batch, ny))
            log_s = nz
        return var_n, np.exp(2.0 * log_s)

    def from_residuals(self, e: np.ndarray, nuisance: np.ndarray | None = None, *,
                       per_output: bool = False) -> np.ndarray:
        from scipy.special import logsumexp
        e = np.asarray(e)
        squeeze = e.ndim == 3
        e = np.atleast_1d(e)[None] if squeeze else e
        b = e.shape[0]
        var_n, var_d = self._split(nuisance, b)
        et = e * self._sw                                          # (b, nf, ny, nu)
        nf, ny, nu = self.z.shape
        out = np.empty((b, ny))
        G = self.length_scales.size
        for j in range(ny):
            Q, lam, seg = self._basis[j], self._lam[j], self._seg[j]
            ej = et[:, :, j, :]                                    # (b, nf, nu)
            tot = np.sum(_abs2(ej), axis=(1, 2))                   # (b,)
            p2 = self._proj2(ej, Q)                                # (b, sum r)
            c = var_d[:, j, None] * lam[None, :] + var_n[:, j, None]      # (b, sum r)
            quad_in = np.add.reduceat(p2 / c, seg[:-1], axis=1)            # (b, G)
            logdet_in = np.add.reduceat(np.log(c), seg[:-1], axis=1)
            p2_in = np.add.reduceat(p2, seg[:-1], axis=1)
            r = np.diff(seg)[None, :]
            rest = (tot[:, None] - p2_in) / var_n[:, j, None]      # directions with lambda ~ 0
            # inputs share the eigenbasis: quadratic forms summed over them, log-det once each
            ll = (-(quad_in + rest) - nu * (logdet_in + (nf - r) * np.log(var_n[:, j, None]))
                  - nf * nu * math.log(math.pi))
            out[:, j] = logsumexp(ll, axis=1) - math.log(G)
        out = out + (self._const[None, :] if self.noise == "known" else -self._logp[None, :])
        if self.noise == "known":
            # _const holds -sum log(pi var); the whitened density already has -log(pi) per point
            out = out + nf * nu * math.log(math.pi)
        res = out if per_output else out.sum(axis=-1)
        return res[0] if squeeze else res

    @staticmethod
    def _proj2(ej: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """``sum_u |Q^T e_u|^2`` for ``ej (b, nf, nu)``, as two real matrix products (BLAS)."""
        b, nf, nu = ej.shape
        E = np.ascontiguousarray(np.moveaxis(ej, 2, 1)).reshape(b * nu, nf)
        pr, pi = E.real @ Q, E.imag @ Q
        return (pr * pr + pi * pi).reshape(b, nu, -1).sum(axis=1)

    def __call__(self, theta: np.ndarray, nuisance: np.ndarray | None = None, *,
                 per_output: bool = False) -> np.ndarray:
        th = np.atleast_2d(np.asarray(theta, dtype=float))
        return self.from_residuals(self.residuals(th), nuisance, per_output=per_output)

    def length_scale_weights(self, theta: np.ndarray, nuisance: np.ndarray) -> np.ndarray:
        """Posterior weights of the length-scale grid per output at one parameter set,
        ``(n_out, n_grid)`` (what the data say about the discrepancy's smoothness)."""
        from scipy.special import softmax
        e = self.residuals(np.atleast_2d(theta))
        var_n, var_d = self._split(np.atleast_2d(nuisance), 1)
        et = e * self._sw
        nf, ny, nu = self.z.shape
        W = []
        for j in range(ny):
            Q, lam, seg = self._basis[j], self._lam[j], self._seg[j]
            ej = et[:, :, j, :]
            tot = np.sum(_abs2(ej), axis=(1, 2))
            p2 = self._proj2(ej, Q)
            c = var_d[:, j, None] * lam[None, :] + var_n[:, j, None]
            p2_in = np.add.reduceat(p2, seg[:-1], axis=1)
            r = np.diff(seg)[None, :]
            ll = -(np.add.reduceat(p2 / c, seg[:-1], axis=1) + (tot[:, None] - p2_in)
                   / var_n[:, j, None]) - nu * (np.add.reduceat(np.log(c), seg[:-1], axis=1)
                                               + (nf - r) * np.log(var_n[:, j, None]))
            W.append(softmax(ll[0]))
        return np.array(W)

    def predictive(self, theta, rng, nuisance=None, chunk: int = 256):
        raise InputError("the discrepancy likelihood has no pointwise log-likelihood (its points "
                         "are correlated)", field="mcmc.predictive",
                         fix="use predictive=false with discrepancy")

    def draw_variance(self, e, rng, log_sigma=None):
        raise InputError("no per-point noise draws under a discrepancy model",
                         field="mcmc.discrepancy", fix="use adequacy=false or no discrepancy")

