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
from ..core.sampling import sampled_response_options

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

    def __init__(self, model: Any, data: Any, noise: str = "auto") -> None:
        # the signature :func:`likelihood_for` builds every registered likelihood with
        self.model, self.data, self.noise = model, data, noise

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

    @property
    def n_observations(self) -> int:
        """Number of independent observations per output channel (complex points for frequency
        data); sets the scale of a sampled noise parameter's starting ball."""
        raise NotImplementedError(f"{type(self).__name__} does not define n_observations")

    @abstractmethod
    def output_rms(self) -> np.ndarray:
        """RMS of the observed data per output (scale for default noise priors)."""

    @abstractmethod
    def fingerprint(self) -> bytes:
        """Bytes identifying the data (a resumed chain must belong to the same data)."""

    def prediction(self, theta: np.ndarray, nuisance: np.ndarray | None = None
                   ) -> tuple[Any, np.ndarray, float] | None:
        """The model's prediction at one parameter set as a data object, its residuals and the
        log-likelihood there (for a result's fit); ``None`` if the likelihood has no such view."""
        return None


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
        An :class:`aeframe.core.model.Model`.
    data
        :class:`~aeframe.core.data.FrequencyResponseData` whose outputs are among the model's (in any
        order; use :func:`aeframe.estimation.frequency.as_frequency_data` to match them).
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
        # (input delays act outside the engine, in Model.frequency_response; the exact sampled
        # response of a held record's transforms does not go through the continuous engine)
        self._use_plan = (getattr(type(model), "frequency_response", None)
                          is Model.frequency_response and not model.delay_parameters()
                          and not sampled_response_options(model, data))
        self._plan: tuple[Any, Any] | None = None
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

    @property
    def n_observations(self) -> int:
        return int(self.n_points)

    def output_rms(self) -> np.ndarray:
        return np.sqrt(np.mean(np.abs(self.z) ** 2, axis=(0, 2)))

    def fingerprint(self) -> bytes:
        return (np.ascontiguousarray(self.z).tobytes()
                + np.ascontiguousarray(self.omega).tobytes())

    def prediction(self, theta: np.ndarray, nuisance: np.ndarray | None = None
                   ) -> tuple[FrequencyResponseData, np.ndarray, float]:
        d = self.data
        H = self.response(theta)[0]
        e = d.response - H
        pred = FrequencyResponseData(d.omega, H, d.output_names, d.input_names, d.output_units,
                                     d.input_units, metadata={"source": "model prediction"})
        return pred, e, float(self.from_residuals(e, nuisance))

    # -- responses --------------------------------------------------------------------------
    def response(self, theta: np.ndarray) -> np.ndarray:
        """Model response at the data's outputs, ``(batch, n_freq, n_out, n_in)``."""
        th = np.atleast_2d(np.asarray(theta, dtype=float))
        H = self.model.frequency_response(self.omega, th,
                                          **sampled_response_options(self.model, self.data))
        return H if self._out_idx is None else H[:, :, self._out_idx]

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        return self.z - self.response(theta)

    def _plan_sumsq(self, theta: np.ndarray) -> np.ndarray | None:
        """``_sumsq(residuals(theta))`` from the engine's residual plan
        (:meth:`~aeframe.lti.engine.SchurFrequencyResponse.residual_plan`), or ``None`` where it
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
            assert self.variance is not None   # set whenever noise == "known" (see __init__)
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

