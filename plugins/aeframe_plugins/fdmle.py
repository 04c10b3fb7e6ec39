"""Frequency-domain maximum likelihood (output error) with Cramér-Rao bounds."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from aeframe.core.data import FrequencyResponseData, check_channels_used
from aeframe.core.errors import DataError, EstimationWarning, InputError
from aeframe.core.estimator import Estimator, require_model
from aeframe.core.model import Model, sampled_response_options
from aeframe.core.result import EstimationResult
from aeframe.inference import covariance as robust
from aeframe.inference.likelihood import complex_gaussian_loglik


def _is_name_list(v: Any) -> bool:
    """Whether ``v`` is a non-empty list/tuple of channel names."""
    return isinstance(v, list | tuple) and bool(v) and all(isinstance(o, str) for o in v)


def as_frequency_data(data: Any, model: Model, outputs: Sequence[str] | None = None
                      ) -> FrequencyResponseData:
    """Frequency-response data for ``model``: outputs matched by name, in the model's order.

    Objects that are not :class:`FrequencyResponseData` are converted through their
    ``to_frequency_data()`` method when they have one (time-domain records, for instance).

    Every data channel must be a model output: a channel whose name the model does not know
    (``az_re`` read as ``az``, ``n_z`` for ``a_z``) is an error rather than silently left out,
    because the dropped channel may be the one that sees the elastic modes. ``outputs`` names
    the channels to use explicitly (each in both the data and the model); the others are then
    left out on purpose. Model outputs the data lack are fine (a record without ``a_z``).
    """
    if not isinstance(data, FrequencyResponseData):
        conv = getattr(data, "to_frequency_data", None)
        if conv is None:
            raise DataError(f"got {type(data).__name__}; this estimator needs frequency-response "
                            "data", field="data", fix="load data with a frequency data source")
        constant = list(getattr(model, "constant_inputs", []) or [])
        free_delays = [p for p in model.delay_parameters().values() if p in model.free_names]
        t = getattr(data, "t", None)
        if free_delays and t is not None and len(t) > 1:
            # measured (docs/time_domain.md): a free delay absorbs the transform's O(dt^2) phase
            # error, -1.7e-4 s at 25 Hz, -5.5e-5 s at 50 Hz, -7e-6 s at 100 Hz on C2's default
            # manoeuvre (noise-free), about 0.4 / 0.1 / 0.02 CRB std at SNR 20
            warnings.warn(f"{', '.join(free_delays)} estimated from the Fourier transform of a "
                          f"record sampled at {1.0 / (t[1] - t[0]):.3g} Hz carries the "
                          "transform's O(dt^2) phase error (~1e-4 s at 25 Hz, ~1e-5 s at "
                          "100 Hz); td-mle fits delays exactly in the time domain",
                          EstimationWarning, stacklevel=3)
        if hasattr(data, "with_model_inputs"):   # measured-variable inputs from the record
            recorded = [u for u in model.input_names if u not in constant]
            data = data.with_model_inputs(recorded, constant)
            data = data.to_frequency_data(measured=recorded[1:]) if recorded[1:] else \
                data.to_frequency_data()
        else:
            data = conv()
    src = str(data.metadata.get("source", "data"))
    if outputs is not None:
        if not _is_name_list(outputs):
            raise InputError(f"outputs must be a non-empty list of channel names, got {outputs!r}",
                             field="outputs", fix=f"e.g. outputs={list(model.output_names)}")
        for o in outputs:
            where = [w for w, names in (("data", data.output_names),
                                        ("model", model.output_names)) if o not in names]
            if where:
                raise DataError(f"output '{o}' is not in the {' and the '.join(where)} (data: "
                                f"{data.output_names}, model: {model.output_names})", source=src,
                                field="outputs", fix="list channels both have")
        outs = [n for n in model.output_names if n in outputs]
    elif any(n in model.output_names for n in data.output_names):
        # a recorded channel the model takes as a measured input (V, theta) is used, not dropped
        check_channels_used(
            data.output_names, model.output_names, model.input_names, src,
            fix=f"rename the channel(s) to the model's names ({', '.join(model.output_names)}"
                f"), or pass outputs={[n for n in data.output_names if n in model.output_names]}"
                " to fit only the shared channels on purpose")
        outs = [n for n in model.output_names if n in data.output_names]
    else:
        outs = []
    if not outs:
        raise DataError(f"the data's outputs {data.output_names} share none with the model's "
                        f"{model.output_names}", source=src,
                        field="output_names", fix="name the channels alpha, q and/or a_z")
    ratio_inputs = list(data.metadata.get("ratio_inputs", []) or [])
    given = list(data.input_names) + ratio_inputs
    constant = list(getattr(model, "constant_inputs", []) or [])
    missing = [u for u in model.input_names if u not in given and u not in constant]
    unknown = [u for u in given if u not in model.input_names]
    if missing or unknown:
        raise DataError(f"data inputs {given} differ from model inputs {model.input_names}",
                        source=src, field="input_names",
                        fix="name the input channel(s) as the model does"
                            + (f"; record the measured input(s) {missing}" if missing else ""))
    return data.select_outputs(outs)


class _InputProjection(Model):
    """A model seen through frequency-response data with fewer input columns than it has inputs.

    The data's transfer function is with respect to their first input; further recorded inputs
    (measured variables) enter through the data's ``metadata["input_ratios"]`` ``U_k/U_1``, so
    the response compared with the data is ``H_1 + sum_k H_k U_k/U_1``. Constant inputs (offsets
    and biases) have no content at the Fourier bins (zero frequency is excluded): their
    parameters cannot be identified there and are held at their values (a copy of the
    parameter set; the wrapped model is not modified).
    """

    @property
    def name(self) -> str:
        """The wrapped model's registry name (what results record)."""
        return self.base.name

    @name.setter
    def name(self, value: str) -> None:
        # Model.name is writeable (a class variable); this view always shows the base's
        raise AttributeError("the projection's name is its base model's")

    def __init__(self, base: Model, data: FrequencyResponseData, hold: list[str]) -> None:
        self.base = base
        self.parameters = base.parameters.copy()
        if hold:
            self.parameters.set_free(hold, False)
        names = list(base.input_names)
        self._ref = names.index(data.input_names[0])
        ratios = data.metadata.get("ratio_inputs", []) or []
        self._extra = [names.index(u) for u in ratios]
        self._ratios = (np.asarray(data.metadata["input_ratios"]) if ratios else None)

    def assemble(self, values):
        return self.base.assemble(values)

    def context(self):
        return self.base.context()

    @property
    def input_names(self) -> list[str]:
        return [self.base.input_names[self._ref]]

    def _project(self, H: np.ndarray, extra_axes: int) -> np.ndarray:
        ax = H.ndim - 1 - extra_axes            # the input axis
        take = (slice(None),) * ax
        out = H[take + (slice(self._ref, self._ref + 1),)]
        if self._ratios is not None:
            for c, j in enumerate(self._extra):
                r = self._ratios[:, c].reshape((-1, 1, 1) + (1,) * extra_axes)
                out = out + H[take + (slice(j, j + 1),)] * r
        return out

    def frequency_response(self, omega, theta=None, **options):
        return self._project(super().frequency_response(omega, theta, **options), 0)

    def sensitivities(self, omega, theta=None, **options):
        H, dH = super().sensitivities(omega, theta, **options)
        return self._project(H, 0), self._project(dH, 1)


def frequency_view(model: Model, data: FrequencyResponseData) -> tuple[Model, list[str]]:
    """``model`` itself when its inputs are the data's, else an :class:`_InputProjection`; and
    the names of the free parameters the frequency domain cannot identify (held fixed)."""
    ratio_inputs = list(data.metadata.get("ratio_inputs", []) or [])
    if list(model.input_names) == list(data.input_names) + ratio_inputs and not ratio_inputs:
        return model, []
    bias = list(getattr(model, "bias_parameters", []) or [])
    hold = [p for p in bias if p in model.free_names]
    return _InputProjection(model, data, hold), hold


class FrequencyDomainMLE(Estimator):
    r"""Maximum likelihood in the frequency domain (output error), Gauss-Newton/Levenberg-Marquardt.

    The residual at each frequency :math:`e_k = z_k - H(j\omega_k;\theta)` is modelled as circular
    complex Gaussian noise, independent between outputs with variance :math:`R_j` for output
    *j*. The negative log-likelihood

    .. math::

        \mathcal{L}(\theta, R) = \sum_k \sum_j |e_{kj}|^2 / R_j + N \sum_j \log(\pi R_j)

    is minimized by relaxation: Levenberg-Marquardt in :math:`\theta` on the exact model
    sensitivities with :math:`R` fixed, then :math:`R_j = \overline{|e_{kj}|^2}`, repeated until
    both settle. :math:`R_j` is floored at ``floor`` times the output's mean power so an exactly
    matching model (noise-free data) does not divide by zero. The Cramér-Rao bound is the inverse
    Fisher information :math:`\left(2\,\mathrm{Re}\sum_k S_k^H R^{-1} S_k\right)^{-1}`,
    :math:`S = \partial H/\partial\theta`.

    Parameters
    ----------
    noise
        ``"estimate"`` (relaxation, the default and the usual flight-test practice), ``"known"``
        (use the data's ``noise_std``), or ``"auto"`` (known when the data carry it).
    max_iter
        Maximum Levenberg-Marquardt iterations in total.
    tol
        Convergence tolerance on the relative cost change and the relative step.
    floor
        Relative floor on the residual variance of each output.
    correlation_limit
        Warn when an estimated pair of parameters is more correlated than this.
    outputs
        Output channels to fit (default: every channel of the data, each of which must be a
        model output; see :func:`as_frequency_data`).
    covariance
        What ``result.covariance`` (and ``std``) is: ``"white"`` (the Cramér-Rao bound above),
        ``"coloured"`` (sandwich whose score covariance uses the residual spectrum smoothed over
        neighbouring frequencies, cross-output terms included: the frequency-domain counterpart
        of Morelli & Klein's correction, see
        :func:`aeframe.inference.covariance.smoothed_frequency_meat`), ``"sandwich"`` (White's
        misspecification-robust sandwich from each bin's score products) or ``"auto"``
        (default: ``"white"`` for simulated data with white noise, ``"coloured"`` for recorded
        data and simulated records with turbulence). Whenever it is not ``"white"`` the white
        bound is kept as ``result.covariance_crb`` / ``std_crb``. See
        :mod:`aeframe.inference.covariance` and ``docs/uncertainty.md``.
    half_width
        ``"coloured"``: neighbouring frequencies on each side over which the residual spectrum
        is smoothed.
    adequacy
        Run the model-adequacy checks (:func:`aeframe.inference.diagnostics.adequacy`: residual
        whiteness across frequency) and add a warning when one fails.
    """

    accepts = ("FrequencyResponseData", "objects with to_frequency_data()")

    def __init__(self, noise: str = "estimate", max_iter: int = 100, tol: float = 1e-10,
                 floor: float = 1e-12, correlation_limit: float = 0.98,
                 outputs: Sequence[str] | None = None, covariance: str = "auto",
                 half_width: int = 3, adequacy: bool = True) -> None:
        self.noise = noise
        self.max_iter = max_iter
        self.tol = tol
        self.floor = floor
        self.correlation_limit = correlation_limit
        self.outputs = outputs
        self.covariance = covariance
        self.half_width = half_width
        self.adequacy = adequacy

    def check_settings(self) -> None:
        if not isinstance(self.noise, str) or self.noise not in ("estimate", "known", "auto"):
            raise InputError(f"unknown noise mode {self.noise!r}", field="fd-mle.noise",
                             fix="use 'estimate', 'known' or 'auto'")
        if isinstance(self.max_iter, bool) or not (isinstance(self.max_iter, int)
                                                   and self.max_iter > 0):
            raise InputError(f"max_iter must be a positive integer, got {self.max_iter!r}",
                             field="fd-mle.max_iter", fix="e.g. max_iter=100")
        for name, lo, hi in (("tol", 0.0, np.inf), ("floor", 0.0, 1.0),
                             ("correlation_limit", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
                raise InputError(f"{name} must be a number in [{lo:g}, {hi:g}], got {v!r}",
                                 field=f"fd-mle.{name}", fix="use the default or a small "
                                 "positive number")
        if self.outputs is not None and not _is_name_list(self.outputs):
            raise InputError(f"outputs must be a non-empty list of channel names, got "
                             f"{self.outputs!r}", field="fd-mle.outputs",
                             fix="e.g. outputs=['alpha', 'q']")

    def _validate(self, data: FrequencyResponseData) -> str:
        self.check_settings()
        mode = self.noise
        relative = bool(data.metadata.get("noise_std_relative", False))
        if mode == "auto":
            mode = "known" if data.noise_std is not None and not relative else "estimate"
        if mode == "known" and data.noise_std is None:
            raise InputError("noise='known' but the data carry no noise_std",
                             field="fd-mle.noise", fix="use noise='estimate' or give noise_std")
        if mode == "known" and relative:
            raise InputError("noise='known' but the data's noise_std is only relative (the sensor "
                             "noise level of the record is unknown)", field="fd-mle.noise",
                             fix="use noise='estimate' or give the record's noise_std")
        if self.covariance not in ("auto", *robust.COVARIANCE_MODES):
            raise InputError(f"unknown covariance {self.covariance!r}", field="fd-mle.covariance",
                             fix="use 'auto', 'white', 'coloured' or 'sandwich'")
        if isinstance(self.half_width, bool) or not (isinstance(self.half_width, int)
                                                     and self.half_width >= 1):
            raise InputError(f"half_width must be an integer >= 1, got {self.half_width!r}",
                             field="fd-mle.half_width", fix="e.g. half_width=3")
        return mode

    def _covariance_mode(self, data: FrequencyResponseData) -> str:
        """``auto``: white only for simulated data whose noise is white by construction."""
        if self.covariance != "auto":
            return self.covariance
        meta = data.metadata
        simulated = "true_values" in meta
        return "white" if simulated and not meta.get("turbulence") else "coloured"

    def fit(self, model: Model, data: Any) -> EstimationResult:
        """Estimate ``model``'s free parameters from frequency responses ``data``."""
        model = require_model(model, "fd-mle")
        self.check_settings()
        data = as_frequency_data(data, model, self.outputs)
        model, held = frequency_view(model, data)
        if held:
            warnings.warn(f"fd-mle holds {held} at their values: offsets and measurement biases "
                          "act at zero frequency, which the frequency domain excludes (estimate "
                          "them in the time domain, or fix them)", EstimationWarning,
                          stacklevel=2)
        mode = self._validate(data)
        out_idx = [model.output_names.index(n) for n in data.output_names]
        z, w = data.response, data.omega
        names = model.free_names
        lo, hi = model.parameters.bounds
        theta = np.clip(model.theta0, lo, hi)
        k = theta.size
        # Data whose noise_std carries a per-point profile (Fourier transforms of time records,
        # metadata["noise_profile"]) keep that shape when the level is estimated: R_j scales it.
        profile = (data.noise_std / np.sqrt(np.mean(data.noise_std**2, axis=(0, 2), keepdims=True))
                   if data.noise_std is not None and data.metadata.get("noise_profile") else None)
        power = np.mean(np.abs(z if profile is None else z / profile) ** 2, axis=(0, 2))  # per output
        r_floor = np.maximum(self.floor * power, 1e-300)
        notes: list[str] = []

        sampled = sampled_response_options(model, data)    # delayed feed-through as sampled

        def evaluate(th):
            H, dH = model.sensitivities(w, th, **sampled)
            return H[:, out_idx], dH[:, out_idx]

        def weights_from(e):
            if mode == "known":
                return 1.0 / data.noise_std**2, None
            if profile is not None:
                r = np.maximum(np.mean(np.abs(e / profile) ** 2, axis=(0, 2)), r_floor)
                return 1.0 / (r[None, :, None] * profile**2), r
            r = np.maximum(np.mean(np.abs(e) ** 2, axis=(0, 2)), r_floor)
            return np.broadcast_to((1.0 / r)[None, :, None], z.shape), r

        H, dH = evaluate(theta)
        e = z - H
        W, R = weights_from(e)
        lam = 1e-3
        it = 0
        converged = False
        message = ""
        history = []
        cost = float(np.sum(W * np.abs(e) ** 2))
        while it < self.max_iter:
            it += 1
            if k == 0:
                converged, message = True, "no free parameters"
                break
            Wd = W[..., None] * dH
            info = np.real(np.einsum("fyuk,fyul->kl", np.conj(Wd), dH))   # Re S^H W S
            grad = np.real(np.einsum("fyuk,fyu->k", np.conj(Wd), e))     # Re S^H W e
            dscale = np.sqrt(np.maximum(np.diag(info), 1e-300))
            accepted = False
            for _ in range(30):
                Am = info / np.outer(dscale, dscale) + lam * np.eye(k)
                try:
                    step = np.linalg.solve(Am, grad / dscale) / dscale
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
                th_new = np.clip(theta + step, lo, hi)
                H_new, dH_new = evaluate(th_new)
                e_new = z - H_new
                cost_new = float(np.sum(W * np.abs(e_new) ** 2))
                if cost_new <= cost * (1 + 1e-14):
                    accepted = True
                    break
                lam *= 10.0
            if not accepted:
                message = "no descent step found (at a bound or a flat cost)"
                break
            # step relative to the parameter's size or, near zero, to its sensitivity scale
            rel_step = np.max(np.abs(th_new - theta) / np.maximum(np.abs(theta), 1.0 / dscale))
            rel_cost = (cost - cost_new) / max(cost, 1e-300)
            theta, H, dH, e, cost = th_new, H_new, dH_new, e_new, cost_new
            lam = max(lam / 10.0, 1e-12)
            history.append(cost)
            if rel_cost < self.tol and rel_step < 1e-8:
                # relaxation: re-estimate the residual covariance; stop when it no longer moves
                W_new, R_new = weights_from(e)
                if R is None or np.max(np.abs(R_new - R) / R) < 1e-6:
                    converged, message = True, "cost and residual covariance converged"
                    W, R = W_new, R_new
                    break
                W, R = W_new, R_new
                cost = float(np.sum(W * np.abs(e) ** 2))
            elif mode == "estimate" and rel_cost < 1e-4:
                W, R = weights_from(e)
                cost = float(np.sum(W * np.abs(e) ** 2))
        if not converged and not message:
            message = f"iteration limit ({self.max_iter}) reached"
        if not converged:
            notes.append(f"fd-mle did not converge: {message}")

        # Cramér-Rao bound from the Fisher information at the estimate
        Wd = W[..., None] * dH
        fisher = 2.0 * np.real(np.einsum("fyuk,fyul->kl", np.conj(Wd), dH))
        cov = np.full((k, k), np.nan)
        if k:
            d = np.sqrt(np.maximum(np.diag(fisher), 1e-300))
            fn = fisher / np.outer(d, d)
            evals = np.linalg.eigvalsh(fn)
            if evals.min() <= 1e-12 * evals.max():
                notes.append("Fisher information is (near) singular: some parameters are not "
                             "identifiable from these data; their bounds are meaningless")
                cov = np.linalg.pinv(fn) / np.outer(d, d)
            else:
                cov = np.linalg.inv(fn) / np.outer(d, d)
            notes.extend(robust.weak_directions(fisher, list(names)))
            s = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
            corr = cov / np.outer(s, s)
            iu = np.triu_indices(k, 1)
            bad = np.abs(corr[iu]) > self.correlation_limit
            for a, b in zip(iu[0][bad], iu[1][bad], strict=True):
                notes.append(f"parameters {names[a]} and {names[b]} are strongly correlated "
                             f"(r = {corr[a, b]:+.3f}); their individual estimates are poorly "
                             "determined")
            at_bound = (theta <= lo) | (theta >= hi)
            for i in np.flatnonzero(at_bound):
                notes.append(f"{names[i]} ended on its bound {theta[i]:g}; its Cramér-Rao bound "
                             "does not apply")
        crb = cov
        cov_mode = self._covariance_mode(data)
        cov_info: dict[str, Any] = {"covariance_mode": cov_mode}
        if k and cov_mode != "white":
            exact = np.sqrt(np.mean(np.abs(e) ** 2, axis=(0, 2))) <= 1e-8 * np.sqrt(
                np.mean(np.abs(z) ** 2, axis=(0, 2)))
            if exact.all():
                # residuals are rounding (noise-free data): nothing to estimate a spectrum from
                cov_mode = "white"
                cov_info["covariance_note"] = "exact fit: white bound reported"
            elif cov_mode == "coloured":
                sw = np.sqrt(W)
                meat = robust.smoothed_frequency_meat(sw[..., None] * dH, sw * e, self.half_width)
                cov = robust.sandwich(fisher, meat)
            else:
                cov = robust.sandwich(fisher, robust.score_covariance(
                    robust.frequency_scores(Wd, e), 0))
            cov_info["covariance_mode"] = cov_mode
        for n in notes:
            warnings.warn(n, EstimationWarning, stacklevel=2)

        var = 1.0 / W
        loglik = float(complex_gaussian_loglik(e, var))    # the likelihood mcmc samples
        predicted = FrequencyResponseData(
            w, H, data.output_names, data.input_names, data.output_units, data.input_units,
            metadata={"source": f"{model.name or type(model).__name__} at fd-mle estimate"})
        units = model.parameters.units
        result = EstimationResult(
            model_name=model.name or type(model).__name__, estimator_name=self.name or "fd-mle",
            parameter_names=names, theta=theta, covariance=cov,
            covariance_crb=None if cov_mode == "white" else crb,
            covariance_kind="crb" if cov_mode == "white" else cov_mode,
            units={n: units[n] for n in names}, cost=float(np.sum(W * np.abs(e) ** 2)),
            log_likelihood=loglik, residuals=e, predicted=predicted, converged=converged,
            n_iterations=it, message=message, warnings=notes,
            info={"noise_mode": mode,
                  "noise_variance": (R if R is not None else np.mean(var, axis=(0, 2))).tolist(),
                  "output_names": list(data.output_names), "fisher": fisher.tolist(),
                  "cost_history": history, "settings": self.get_params(),
                  "n_points": int(z.size), **cov_info},
        )
        if self.adequacy:
            from aeframe.inference.diagnostics import adequacy
            adequacy(result, weights=W, stacklevel=3)
        return result
