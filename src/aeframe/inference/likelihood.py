r"""Likelihoods: the :class:`Likelihood` interface and the frequency-domain one.

A sampler (``mcmc``) asks a :class:`Likelihood` for log-likelihoods of a batch of parameter
sets and knows nothing about frequency or time (as bilby separates likelihood from sampler).
:class:`FrequencyLikelihood` is the complex-Gaussian frequency-domain likelihood shared by
``fd-mle`` and ``mcmc``:

The residual at frequency :math:`\omega_k`, output *j*, input *u*,
:math:`e_{kju} = z_{kju} - H_{ju}(j\omega_k;\theta)`, is modelled as circular complex Gaussian
noise with variance :math:`R_{kju}` (``E|n|^2 = R``; real and imaginary parts each ``R/2``), independent
between points. The log-likelihood is

.. math::

    \log L(\theta, R) = -\sum_{k,j,u} \left( \frac{|e_{kju}|^2}{R_{kju}} + \log(\pi R_{kju}) \right).

Three ways to treat the noise, per output *j* (aeframe's noise modes):

``known``
    :math:`R` from the data's ``noise_std`` (any shape broadcastable to the response).
``sampled``
    :math:`R_j = \sigma_j^2` constant over frequency, with :math:`\log\sigma_j` as extra parameters.
``marginal``
    :math:`R_j` constant over frequency, integrated out under the Jeffreys prior
    :math:`p(R_j) \propto 1/R_j`. With :math:`S_j = \sum_{k,u} |e_{kju}|^2` and :math:`N_j` complex
    points for output *j*,

    .. math::

        \log L_j(\theta) = \log\Gamma(N_j) - N_j \log(\pi S_j),

    a Student-like term whose maximizer is the same as that of the profile likelihood fd-mle's
    relaxation maximizes (:math:`-N_j\log(S_j/N_j) - N_j`): with flat priors, fd-mle's optimum is the
    posterior mode. Given :math:`\theta`, the noise has the conditional posterior
    :math:`R_j \mid \theta, z \sim \mathrm{InvGamma}(N_j, S_j)`, which
    :meth:`FrequencyLikelihood.draw_variance` samples so that pointwise log-likelihoods (for
    PSIS-LOO) and posterior-predictive replicates come from exact joint posterior draws of
    :math:`(\theta, R)`.

Every function is vectorized over leading batch axes (a batch of parameter sets): arrays are
``(..., n_freq, n_out, n_in)``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np
from scipy.special import gammaln

from ..core.data import FrequencyResponseData
from ..core.errors import DataError, InputError
from ..core.model import Model

#: registered likelihood classes, most recent first (see :func:`register_likelihood`)
_LIKELIHOODS: list[type[Likelihood]] = []


class Likelihood(ABC):
    """A log-likelihood of a model's free parameters, vectorized over parameter sets.

    Implementations hold the model and the data they were built with. Besides the model's free
    parameters a likelihood may need *nuisance* parameters (``nuisance_names``, e.g. one log
    noise std per output when the noise is sampled); a sampler appends them to its state.

    Attributes
    ----------
    model
        The model whose free parameters are the first arguments.
    data
        The data the likelihood was built from.
    noise
        The noise treatment, one of :data:`NOISE_MODES` (``"known"``, ``"sampled"``,
        ``"marginal"``).
    data_types
        Class attribute: the data classes :func:`likelihood_for` builds this likelihood for.
    """

    model: Any
    data: Any
    noise: str
    data_types: tuple[type, ...] = ()

    @property
    @abstractmethod
    def output_names(self) -> list[str]:
        """Names of the observed channels."""

    @property
    def nuisance_names(self) -> list[str]:
        """Names of the nuisance parameters the likelihood needs beyond the model's."""
        return [f"log_sigma_{o}" for o in self.output_names] if self.noise == "sampled" else []

    @abstractmethod
    def __call__(self, theta: np.ndarray, nuisance: np.ndarray | None = None, *,
                 per_output: bool = False) -> np.ndarray:
        """Log-likelihood of ``theta (batch, n_free)`` (and ``nuisance (batch, n_nuisance)``),
        shape ``(batch,)`` (``(batch, n_out)`` with ``per_output``)."""

    @abstractmethod
    def predictive(self, theta: np.ndarray, rng: np.random.Generator,
                   nuisance: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Pointwise log-likelihood terms (``"log_likelihood"``), model predictions
        (``"model"``), replicated data (``"replicate"``) and the noise std per draw and output
        (``"sigma"``) at draws ``theta (n, n_free)``."""

    @abstractmethod
    def output_rms(self) -> np.ndarray:
        """RMS of the observed data per output (scale for default noise priors)."""

    @abstractmethod
    def fingerprint(self) -> bytes:
        """Bytes identifying the data (a resumed chain must belong to the same data)."""


def register_likelihood(cls: type[Likelihood]) -> type[Likelihood]:
    """Class decorator: let :func:`likelihood_for` build ``cls`` for its ``data_types``."""
    _LIKELIHOODS.insert(0, cls)
    return cls


def likelihood_class(data: Any) -> type[Likelihood] | None:
    """The registered likelihood class for ``data``'s type (most recent first), or ``None``."""
    return next((c for c in _LIKELIHOODS if isinstance(data, c.data_types)), None)


def likelihood_for(model: Any, data: Any, noise: str = "auto") -> Likelihood:
    """The registered likelihood for ``data``'s type, built for ``model``."""
    cls = likelihood_class(data)
    if cls is None:
        raise DataError(f"no likelihood is registered for {type(data).__name__}",
                        field="data", fix="convert the data (e.g. TimeSeriesData.to_frequency_data()) "
                        "or register a Likelihood for it with register_likelihood")
    return cls(model, data, noise)

NOISE_MODES = ("auto", "known", "sampled", "marginal")

_POINT_AXES = (-3, -1)          # frequency and input axes; the output axis is -2


def _abs2(e: np.ndarray) -> np.ndarray:
    e = np.asarray(e)
    if np.iscomplexobj(e):
        return e.real * e.real + e.imag * e.imag
    return e * e


def pointwise_loglik(residuals: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Log density of every complex residual under ``CN(0, variance)``.

    Parameters
    ----------
    residuals
        Complex residuals, shape ``(..., n_freq, n_out, n_in)``.
    variance
        ``E|n|^2`` per point, broadcastable to ``residuals``.

    Returns
    -------
    numpy.ndarray
        ``-|e|^2 / R - log(pi R)``, the shape of ``residuals`` (broadcast with ``variance``).
    """
    var = np.asarray(variance, dtype=float)
    return -_abs2(residuals) / var - np.log(np.pi * var)


def complex_gaussian_loglik(residuals: np.ndarray, variance: np.ndarray, *,
                            per_output: bool = False) -> np.ndarray:
    """Complex-Gaussian log-likelihood with known variance, summed over points.

    Parameters
    ----------
    residuals
        ``(..., n_freq, n_out, n_in)`` complex residuals.
    variance
        ``E|n|^2``, broadcastable to ``residuals``.
    per_output
        Return one value per output (``(..., n_out)``) instead of the total (``(...)``).
    """
    lp = pointwise_loglik(residuals, variance)
    lp = np.broadcast_to(lp, np.broadcast_shapes(np.shape(residuals), np.shape(variance)))
    out = lp.sum(axis=_POINT_AXES)
    return out if per_output else out.sum(axis=-1)


def marginal_loglik(residuals: np.ndarray, profile: np.ndarray | None = None, *,
                    per_output: bool = False) -> np.ndarray:
    r"""Log-likelihood with each output's noise level integrated out (Jeffreys prior).

    The variance of point *k* of output *j* is :math:`R_j p_{kj}` with a known relative profile
    :math:`p` (default 1) and unknown level :math:`R_j`; integrating :math:`R_j` out under
    :math:`p(R_j) \propto 1/R_j` gives
    :math:`\log\Gamma(N_j) - N_j \log(\pi S_j) - \sum_k \log p_{kj}`,
    :math:`S_j = \sum_k |e_{kj}|^2 / p_{kj}` over that output's :math:`N_j` points. Shapes as
    :func:`complex_gaussian_loglik`.
    """
    e = np.asarray(residuals)
    n = e.shape[-3] * e.shape[-1]
    a2 = _abs2(e)
    const = gammaln(n)
    if profile is not None:
        p = np.broadcast_to(np.asarray(profile, dtype=float), e.shape[-3:])
        a2 = a2 / p
        const = const - np.log(p).sum(axis=_POINT_AXES)
    s = a2.sum(axis=_POINT_AXES)
    with np.errstate(divide="ignore"):
        out = const - n * np.log(np.pi * s)
    return out if per_output else out.sum(axis=-1)


@register_likelihood
class FrequencyLikelihood(Likelihood):
    """Log-likelihood of a model's free parameters given frequency-response data.

    Parameters
    ----------
    model
        An :class:`aeframe.Model`.
    data
        :class:`~aeframe.data.FrequencyResponseData` whose outputs are among the model's (in any
        order; use :func:`aeframe_plugins.fdmle.as_frequency_data` to match them).
    noise
        ``"auto"`` (``"known"`` when the data carry an absolute ``noise_std``, else ``"marginal"``),
        ``"known"``, ``"sampled"`` or ``"marginal"`` (see the module docstring). Data flagged
        ``metadata["noise_std_relative"]`` or ``metadata["noise_profile"]`` (Fourier transforms of
        time records) keep their ``noise_std`` shape over frequency in the marginal and sampled
        modes; only the level per output is unknown.
    variance
        Override the known noise variance ``E|n|^2`` (broadcastable to the response), e.g. the
        residual variance an fd-mle fit estimated; implies ``noise="known"``.
    """

    data_types = (FrequencyResponseData,)

    def __init__(self, model: Any, data: FrequencyResponseData, noise: str = "auto",
                 variance: np.ndarray | None = None) -> None:
        if noise not in NOISE_MODES:
            raise InputError(f"unknown noise mode {noise!r}", field="noise",
                             fix=f"use one of {list(NOISE_MODES)}")
        src = str(data.metadata.get("source", "data"))
        missing = [n for n in data.output_names if n not in model.output_names]
        if missing:
            raise DataError(f"data outputs {missing} are not outputs of the model "
                            f"({model.output_names})", source=src, field="output_names",
                            fix="select the outputs the model has")
        self.model = model
        self.data = data
        self.omega = data.omega
        self.z = data.response
        idx = [model.output_names.index(n) for n in data.output_names]
        self._out_idx = None if idx == list(range(len(model.output_names))) else idx
        meta = data.metadata
        relative = bool(meta.get("noise_std_relative", False))
        profile = None
        if data.noise_std is not None and (relative or meta.get("noise_profile")):
            # the data's noise_std has a meaningful per-point shape (Fourier transforms of a time
            # record: std ~ 1/|U|) even when its level is unknown: keep the shape, R_j scales it
            std = np.asarray(data.noise_std, dtype=float)
            p = std**2
            profile = p / np.mean(p, axis=_POINT_AXES, keepdims=True)
        if variance is not None:
            noise = "known"
            var = np.broadcast_to(np.asarray(variance, dtype=float), self.z.shape)
            if not (np.all(np.isfinite(var)) and np.all(var > 0)):
                raise InputError("noise variance must be finite and > 0", field="variance",
                                 fix="give positive variances")
        elif noise == "known" and relative:
            raise InputError("noise='known' but the data's noise_std is only relative (the noise "
                             "level of the record is unknown)", source=src, field="noise",
                             fix="use noise='marginal' or 'sampled', or give the record's noise_std")
        elif noise in ("known", "auto") and data.noise_std is not None and not relative:
            noise = "known"
            var = np.asarray(data.noise_std, dtype=float) ** 2
        elif noise == "known":
            raise InputError("noise='known' but the data carry no noise_std", source=src,
                             field="noise", fix="use noise='marginal' or 'sampled', or give "
                             "noise_std with the data")
        else:
            noise = "marginal" if noise == "auto" else noise
            var = None
        self.noise = noise
        #: relative per-point variance profile (mean 1 per output) used by the marginal and
        #: sampled modes, or None (constant over frequency)
        self.profile = None if noise == "known" else profile
        self.variance = None if var is None else np.ascontiguousarray(var)
        # hot path: per-output weighted sums of |e|^2 as one matrix product (see _sumsq), with the
        # weights and normalizing constants computed once
        if var is not None:
            full = np.broadcast_to(var, self.z.shape)
            self._w = 1.0 / full
            self._const = -np.log(np.pi * full).sum(axis=_POINT_AXES)      # (n_out,)
        else:
            p = np.ones(self.z.shape) if self.profile is None else \
                np.broadcast_to(self.profile, self.z.shape)
            self._w = 1.0 / p
            self._logp = np.log(p).sum(axis=_POINT_AXES)                   # (n_out,)
        self._wmat = self._weight_matrix(self._w)
        # faster still for aeframe models on the affine p = 2 route: the sums of squares straight
        # from the model's frequency-response engine, without forming H (see _plan_sumsq)
        self._row_idx = idx
        self._use_plan = getattr(type(model), "frequency_response", None) is Model.frequency_response
        self._plan = None
        #: complex points per output (frequencies x inputs)
        self.n_points = self.z.shape[0] * self.z.shape[2]

    @property
    def output_names(self) -> list[str]:
        return list(self.data.output_names)

    def _weight_matrix(self, w: np.ndarray) -> np.ndarray:
        """``(n_freq * n_out * n_in * 2, n_out)``: row (k, j, u, re/im) holds ``w[k, j, u]`` in
        column *j*, so ``(e.view(float) ** 2) @ W`` is the weighted sum of ``|e|^2`` per output."""
        nf, ny, nu = self.z.shape
        W = np.zeros((nf, ny, nu, 2, ny))
        for j in range(ny):
            W[:, j, :, :, j] = np.asarray(w, dtype=float)[:, j, :, None]
        return W.reshape(-1, ny)

    def _sumsq(self, e: np.ndarray) -> np.ndarray:
        """Weighted ``sum |e|^2`` per output, ``(..., n_out)``, for ``e (..., n_freq, n_out, n_in)``."""
        e = np.ascontiguousarray(e, dtype=complex)
        lead = e.shape[:-3]
        ev = e.reshape(-1, self.z.size).view(np.float64)
        return ((ev * ev) @ self._wmat).reshape(lead + (self.z.shape[1],))

    @property
    def n_outputs(self) -> int:
        return self.z.shape[1]

    def output_rms(self) -> np.ndarray:
        return np.sqrt(np.mean(np.abs(self.z) ** 2, axis=(0, 2)))

    def fingerprint(self) -> bytes:
        return (np.ascontiguousarray(self.z).tobytes()
                + np.ascontiguousarray(self.omega).tobytes())

    # -- responses --------------------------------------------------------------------------
    def response(self, theta: np.ndarray) -> np.ndarray:
        """Model response at the data's outputs, ``(batch, n_freq, n_out, n_in)``."""
        th = np.atleast_2d(np.asarray(theta, dtype=float))
        H = self.model.frequency_response(self.omega, th)
        return H if self._out_idx is None else H[:, :, self._out_idx]

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        return self.z - self.response(theta)

    def _plan_sumsq(self, theta: np.ndarray) -> np.ndarray | None:
        """``_sumsq(residuals(theta))`` from the engine's residual plan
        (:meth:`~aeframe.statespace.SchurFrequencyResponse.residual_plan`), or ``None`` where it
        does not apply (another model, a non-affine or ``p != 2`` route, a non-finite result)."""
        if not self._use_plan:
            return None
        lin, eng = self.model._engine(self.omega)
        if self._plan is None or self._plan[0] is not eng:
            # An engine never changes once built, and the model builds a new one whenever its
            # linearization (parameter values, free set) or the grid changes; the plan depends
            # only on the engine and this likelihood's fixed data, so it is valid while the model
            # hands out the same engine (held here, so its identity cannot be reused).
            plan = eng.residual_plan(self.z, self._w, self._row_idx) if eng.linear else None
            self._plan = (eng, plan)
        plan = self._plan[1]
        if plan is None:
            return None
        delta, _ = self.model._offsets(lin, theta)
        s = plan.sumsq(delta)
        return s if np.isfinite(s).all() else None    # over/underflow: the general route decides

    # -- log-likelihood ---------------------------------------------------------------------
    def from_residuals(self, e: np.ndarray, log_sigma: np.ndarray | None = None, *,
                       per_output: bool = False) -> np.ndarray:
        """Log-likelihood of given residuals ``(..., n_freq, n_out, n_in)``.

        ``log_sigma`` (``(..., n_out)``, natural log of the noise std per output) is required in
        ``"sampled"`` mode and ignored otherwise.
        """
        return self._from_sumsq(self._sumsq(e), log_sigma, per_output)

    def _from_sumsq(self, s: np.ndarray, log_sigma, per_output: bool) -> np.ndarray:
        # equal to complex_gaussian_loglik / marginal_loglik (tested), from the weighted sums
        if self.noise == "known":
            out = self._const - s
        elif self.noise == "marginal":
            n = self.n_points
            with np.errstate(divide="ignore"):
                out = gammaln(n) - n * np.log(np.pi * s) - self._logp
        else:
            if log_sigma is None:
                raise InputError("noise='sampled' needs log_sigma", field="log_sigma",
                                 fix="pass one log noise std per output")
            r = np.exp(2.0 * np.asarray(log_sigma, dtype=float))
            out = -s / r - self.n_points * np.log(np.pi * r) - self._logp
        return out if per_output else out.sum(axis=-1)

    def __call__(self, theta: np.ndarray, log_sigma: np.ndarray | None = None, *,
                 per_output: bool = False) -> np.ndarray:
        """Log-likelihood for a batch ``theta (batch, n_free)``; returns ``(batch,)`` (or
        ``(batch, n_out)`` with ``per_output``)."""
        th = np.atleast_2d(np.asarray(theta, dtype=float))
        s = self._plan_sumsq(th)
        if s is None:
            s = self._sumsq(self.residuals(th))
        return self._from_sumsq(s, log_sigma, per_output)

    # -- noise draws and pointwise terms -----------------------------------------------------
    def draw_variance(self, e: np.ndarray, rng: np.random.Generator,
                      log_sigma: np.ndarray | None = None) -> np.ndarray:
        """Noise variance for each residual set, broadcastable to ``e``: the known variance, the
        sampled one, or a draw from the conditional posterior ``InvGamma(N_j, S_j)``."""
        p = 1.0 if self.profile is None else self.profile
        if self.noise == "known":
            return self.variance
        if self.noise == "sampled":
            return np.exp(2.0 * np.asarray(log_sigma, dtype=float))[..., None, :, None] * p
        s = (_abs2(e) / p).sum(axis=_POINT_AXES)                   # (..., n_out)
        r = s / rng.gamma(self.n_points, 1.0, size=s.shape)
        return r[..., None, :, None] * p

    def predictive(self, theta: np.ndarray, rng: np.random.Generator,
                   log_sigma: np.ndarray | None = None, chunk: int = 256) -> dict[str, np.ndarray]:
        """Pointwise log-likelihood and posterior-predictive quantities at posterior draws.

        Parameters
        ----------
        theta
            Draws ``(n, n_free)``.
        rng
            Generator for the noise draws (conditional variance, replicate noise).
        log_sigma
            ``(n, n_out)`` in ``"sampled"`` mode.

        Returns
        -------
        dict
            ``"log_likelihood"`` ``(n, n_freq, n_out, n_in)``; ``"model"`` (complex model response),
            ``"replicate"`` (model response plus a noise draw: replicated data), both the same shape;
            ``"sigma"`` ``(n, n_out)`` the noise std used for each draw (RMS over points when the
            known noise varies with frequency).
        """
        theta = np.atleast_2d(theta)
        n = theta.shape[0]
        shape = (n,) + self.z.shape
        ll = np.empty(shape)
        model = np.empty(shape, complex)
        rep = np.empty(shape, complex)
        sig = np.empty((n, self.n_outputs))
        for a in range(0, n, chunk):
            b = min(a + chunk, n)
            H = self.response(theta[a:b])
            e = self.z - H
            var = np.broadcast_to(self.draw_variance(
                e, rng, None if log_sigma is None else log_sigma[a:b]), e.shape)
            ll[a:b] = pointwise_loglik(e, var)
            model[a:b] = H
            std = np.sqrt(var)
            rep[a:b] = H + std * (rng.standard_normal(e.shape) + 1j * rng.standard_normal(e.shape)) \
                / math.sqrt(2.0)
            sig[a:b] = np.sqrt(np.mean(var, axis=_POINT_AXES))
        return {"log_likelihood": ll, "model": model, "replicate": rep, "sigma": sig}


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
    """

    def __init__(self, model: Any, data: FrequencyResponseData, noise: str = "auto",
                 length_scales: np.ndarray | None = None) -> None:
        super().__init__(model, data, noise)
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
        sampled mode), ``log_delta`` uniform over 1e-4..1 times the output's RMS."""
        from ..core.priors import Uniform
        rms = self.output_rms()
        sig = [Uniform(math.log(1e-6 * r), math.log(10.0 * r)) for r in rms] \
            if self.noise == "sampled" else []
        return sig + [Uniform(math.log(1e-4 * r), math.log(1.0 * r)) for r in rms]

    def initial_nuisance(self, noise_variance: np.ndarray) -> np.ndarray:
        """A starting point: the noise at half of fd-mle's residual std, the discrepancy at it."""
        r = np.asarray(noise_variance, dtype=float)
        ls = 0.5 * np.log(r)
        sig = ls - math.log(2.0) if self.noise == "sampled" else np.empty(0)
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
