r"""The frequency-domain residual problem: data adaptation, residuals, exact Jacobian, noise.

What ``fd-mle`` minimizes and ``mcmc`` samples in the frequency domain, once:

* :func:`as_frequency_data` matches a record's channels to a model (time records are
  Fourier-transformed on the way), :func:`frequency_view` the model's inputs to the data's;
* :class:`FrequencyProblem`: the residual :math:`e_k = z_k - H(j\omega_k;\theta)`, its exact
  Jacobian (the model's sensitivities), the weights :math:`W = 1/R` of a per-output noise variance
  :math:`R_j` floored at ``floor`` times the output's mean power, with the data's per-point
  ``noise_profile`` kept when the level is estimated, and the relaxation that re-estimates
  :math:`R_j = \overline{|e_{kj}|^2}`. It is a
  :class:`~aeframe.estimation.optimizer.ResidualProblem`. Optional ``point_weights`` multiply
  every point's inverse variance (``fre``: zero for the points interpolated between an input's
  own harmonics, a coherence weighting); the variance levels are then the means over the
  points of positive weight. ``transient`` (``"auto"``, ``"estimate"``, ``"none"``, the
  default here) adds the record's transient term :math:`C(j\omega I-A)^{-1}\Delta x/U` (for a
  held, sampled record its exact discrete counterpart :math:`\Delta t\,C(zI-\Phi)^{-1}z\Delta x/U`) as
  nuisance parameters (:mod:`aeframe.estimation.transient`): ``e = z - H - G\Delta x``, with
  :math:`\Delta x` solved at every :math:`\theta` and projected out of ``dH``. ``whitening``
  (``fre`` under turbulence: errors correlated across outputs) is generalized least squares per
  (frequency, input) block: residuals and sensitivities of every block multiplied by the inverse
  Cholesky factor :math:`L^{-1}` of its covariance :math:`C = LL^H` before they are squared,
  :math:`J = \sum e^H C^{-1} e`, and the Fisher information :math:`2\,\mathrm{Re}\,
  S^H C^{-1} S`; the weights ``W`` then act on the whitened residuals (ones, or the
  ``point_weights``).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.data import FrequencyResponseData, check_channels_used
from ..core.errors import DataError, EstimationWarning, InputError
from ..core.model import Model
from ..core.sampling import sampled_response_options
from .settings import output_selection
from .transient import Transient, transient_mode

__all__ = ["FrequencyPoint", "FrequencyProblem", "InputProjection", "as_frequency_data",
           "frequency_view"]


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
        if hasattr(data, "with_model_inputs"):   # measured-variable inputs from the record
            recorded = [u for u in model.input_names if u not in constant]
            data = data.with_model_inputs(recorded, constant)
            # measured variables (V, theta); every other recorded input is commanded
            known = getattr(model, "measured_inputs", None)
            measured = [u for u in recorded if u in (recorded[1:] if known is None else known)]
            data = data.to_frequency_data(measured=measured) if measured else \
                data.to_frequency_data()
        else:
            data = conv()
    src = str(data.metadata.get("source", "data"))
    if outputs is not None:
        outputs = output_selection(outputs, "outputs", model.output_names)
        assert outputs is not None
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
    return _in_model_order(data.select_outputs(outs), model)


def _in_model_order(data: FrequencyResponseData, model: Model) -> FrequencyResponseData:
    """``data`` with its input columns in the model's input order (noise, units and the
    metadata arrays of the response's shape, such as an H1 estimate's coherence, with them).

    A frequency file lists its inputs in its header's order; every frequency-domain caller
    (fd-mle, fre, mcmc's likelihood, relaxation, the design sandwich) then sees the columns
    where the model has them. One-column data (a record's transform, referred through
    ``input_ratios``) are unchanged.
    """
    names = list(data.input_names)
    order = sorted(range(len(names)), key=lambda j: list(model.input_names).index(names[j]))
    if order == list(range(len(names))):
        return data
    shape = data.response.shape
    meta = {k: (np.asarray(v)[:, :, order] if isinstance(v, np.ndarray) and v.shape == shape
                else v) for k, v in data.metadata.items()}
    units = data.input_units or [""] * len(names)
    return FrequencyResponseData(
        data.omega, data.response[:, :, order], list(data.output_names),
        [names[j] for j in order], data.output_units, [units[j] for j in order],
        noise_std=None if data.noise_std is None else np.asarray(data.noise_std)[:, :, order],
        metadata=meta)


class InputProjection(Model):
    """A model seen through frequency-response data whose input columns are not its inputs.

    Two legitimate cases (:func:`frequency_view`): data with *one* column and
    ``metadata["input_ratios"]`` (a record's transform with measured variables or several
    commanded inputs), whose transfer function is referred to that column's input, further
    inputs entering through ``U_k/U_1`` so the compared response is ``H_1 + sum_k H_k U_k/U_1``
    (with several commanded inputs every input is a ratio input); and data without columns for
    the model's constant inputs (offsets and biases), whose columns are the model's columns of
    the same names. Constant inputs have no content at the Fourier bins (zero frequency is
    excluded): their parameters cannot be identified there and are held at their values (a
    copy of the parameter set; the wrapped model is not modified).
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
        self._labels = list(data.input_names)
        ratios = list(data.metadata.get("ratio_inputs", []) or [])
        unknown = [u for u in self._labels + ratios if u not in names]
        if unknown or (ratios and len(self._labels) != 1):
            raise InputError(f"the data's inputs {self._labels} (ratio inputs {ratios}) are "
                             f"not a view of the model's {names}", field="input_names",
                             fix="match the data to the model with as_frequency_data")
        # several commanded inputs: the data are referred to a different input at each
        # frequency and every input enters through its ratio (signals.fourier.time_to_frequency)
        self._cols: list[int] | None = (None if ratios and self._labels[0] in ratios
                                        else [names.index(u) for u in self._labels])
        self._extra = [names.index(u) for u in ratios]
        self._ratios = (np.asarray(data.metadata["input_ratios"]) if ratios else None)

    def assemble(self, values):
        return self.base.assemble(values)

    def context(self):
        return self.base.context()

    @property
    def input_names(self) -> list[str]:
        return list(self._labels)

    def _project(self, H: np.ndarray, extra_axes: int) -> np.ndarray:
        ax = H.ndim - 1 - extra_axes            # the input axis
        take = (slice(None),) * ax
        out = (H[take + (self._cols,)] if self._cols is not None
               else np.zeros_like(H[take + (slice(0, 1),)]))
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
    """``model`` itself when its inputs are the data's columns, else an
    :class:`InputProjection` (one column plus input ratios, or no columns for the model's
    constant inputs); and the names of the free parameters the frequency domain cannot
    identify (held fixed). Pass data matched by :func:`as_frequency_data` (columns in the
    model's order); the projection selects columns by name either way."""
    ratio_inputs = list(data.metadata.get("ratio_inputs", []) or [])
    if list(model.input_names) == list(data.input_names) and not ratio_inputs:
        return model, []
    bias = list(getattr(model, "bias_parameters", []) or [])
    hold = [p for p in bias if p in model.free_names]
    return InputProjection(model, data, hold), hold


@dataclass
class FrequencyPoint:
    """Model response ``H``, its sensitivities ``dH`` (last axis: parameters) and the residual
    ``e = z - H`` at one parameter vector. With the transient estimated, ``e`` is also net of
    the term ``G dx``, ``dH`` is projected orthogonal to ``G`` (``dx`` estimated jointly), and
    ``transient`` holds the fit (:meth:`Transient.fit`); ``theta`` is kept to refresh it."""

    H: np.ndarray
    dH: np.ndarray
    e: np.ndarray
    theta: np.ndarray | None = None
    raw_dH: np.ndarray | None = None
    transient: dict[str, Any] | None = None


class FrequencyProblem:
    r"""Weighted least squares of frequency responses with per-output noise (see the module).

    Parameters
    ----------
    model
        The model (or its :func:`frequency_view`).
    data
        Frequency-response data whose outputs are the model's (:func:`as_frequency_data`).
    noise
        ``"estimate"`` (relaxation) or ``"known"`` (the data's ``noise_std``).
    floor
        Relative floor on each output's residual variance.
    point_weights
        Non-negative factors on every point's inverse variance (broadcastable to the response;
        default none: every point counts fully). Points of weight zero are left out of the
        fit, of the noise-level estimate and of the output powers.
    transient
        ``"none"`` (default), ``"estimate"`` or ``"auto"``: the record's transient term as
        nuisance parameters (:func:`aeframe.estimation.transient.transient_mode`: ``"auto"``
        estimates it for the Fourier transform of a record on its own bins).
    whitening
        ``(n_freq, n_in, n_out, n_out)`` inverse Cholesky factors of each (frequency, input)
        block's error covariance across the data's outputs (generalized least squares; see the
        module). Only with ``noise="known"`` and without the transient; ``point_weights`` must
        be equal across the outputs of a block.

    Attributes
    ----------
    W
        Weights ``1/R`` per point (the shape of the response).
    R
        Per-output variance (``None`` with known noise).
    """

    def __init__(self, model: Model, data: FrequencyResponseData, noise: str = "estimate",
                 floor: float = 1e-12, point_weights: np.ndarray | None = None,
                 transient: str = "none", whitening: np.ndarray | None = None) -> None:
        self.model, self.data, self.noise = model, data, noise
        if list(model.input_names) != list(data.input_names):
            # columns compared with the wrong inputs would be silent wrong numbers
            raise InputError(f"the model's inputs {list(model.input_names)} are not the data's "
                             f"input columns {list(data.input_names)}", field="input_names",
                             fix="match the data with as_frequency_data and pass the model's "
                                 "frequency_view(model, data)")
        self.whitening = self._check_whitening(whitening, noise, transient, data.response.shape)
        self.out_idx = [model.output_names.index(n) for n in data.output_names]
        self.z, self.omega = data.response, data.omega
        self.c = (None if point_weights is None else
                  np.broadcast_to(np.asarray(point_weights, dtype=float), self.z.shape))
        if self.whitening is not None and self.c is not None and np.any(np.ptp(self.c, axis=1)):
            # W multiplies the whitened residuals, which mix the block's outputs
            raise InputError("with whitening, point_weights must be equal across the outputs of "
                             "each (frequency, input) block", field="point_weights",
                             fix="give one weight per (frequency, input), shape (n_freq, 1, "
                                 "n_in)")
        # Data whose noise_std carries a per-point profile (Fourier transforms of time records,
        # metadata["noise_profile"]) keep that shape when the level is estimated: R_j scales it.
        std = data.noise_std
        self.profile = (std / np.sqrt(self._mean(std**2, keepdims=True))
                        if std is not None and data.metadata.get("noise_profile") else None)
        z = self.z if self.profile is None else self.z / self.profile
        power = self._mean(np.abs(z) ** 2)                                 # per output
        self.r_floor = np.maximum(floor * power, 1e-300)
        self._sampled = sampled_response_options(model, data)  # the response a held record sees
        self.W: np.ndarray = np.ones(self.z.shape)
        self.R: np.ndarray | None = None
        on, self.transient_status = transient_mode(transient, data)
        self.transient = Transient(model, data, self.out_idx) if on else None
        delays = [p for p in model.delay_parameters().values() if p in model.free_names]
        dt = data.metadata.get("sample_time")
        if delays and dt and not on and data.metadata.get("record_length"):
            # measured (docs/time_domain.md, C2's default manoeuvre, noise-free): without the
            # transient term a free delay absorbs the record's leakage as phase
            warnings.warn(f"{', '.join(delays)} estimated from the Fourier transform of a record "
                          f"sampled at {1.0 / float(dt):.3g} Hz without its transient term "
                          f"({self.transient_status}) absorbs the record's leakage as phase "
                          "(~1e-4 s at 25 Hz, ~4e-5 s at 100 Hz; 2e-6 s with it estimated): fit "
                          "on the record's own Fourier bins (transient='auto'), or use td-mle",
                          EstimationWarning, stacklevel=4)

    @staticmethod
    def _check_whitening(L: np.ndarray | None, noise: str, transient: str,
                         shape: tuple[int, ...]) -> np.ndarray | None:
        if L is None:
            return None
        f, p, m = shape
        if noise != "known" or transient != "none" or np.shape(L) != (f, m, p, p):
            raise InputError(f"whitening needs noise='known', no transient and factors of shape "
                             f"{(f, m, p, p)} (got noise={noise!r}, transient={transient!r}, "
                             f"{np.shape(L)})", field="whitening",
                             fix="one inverse Cholesky factor per (frequency, input) block")
        return np.asarray(L)

    def white(self, x: np.ndarray) -> np.ndarray:
        """Residuals ``(f, y, u)`` or sensitivities ``(f, y, u, k)`` whitened block by block
        (``x`` itself without ``whitening``)."""
        if self.whitening is None:
            return x
        return np.einsum("fuyz,fzu...->fyu...", self.whitening, x)

    def _mean(self, x: np.ndarray, keepdims: bool = False) -> np.ndarray:
        """Per-output mean over frequencies and inputs (over the points of positive weight)."""
        if self.c is None:
            return np.mean(x, axis=(0, 2), keepdims=keepdims)
        on = self.c > 0
        return (np.sum(np.where(on, x, 0.0), axis=(0, 2), keepdims=keepdims)
                / np.maximum(np.sum(on, axis=(0, 2), keepdims=keepdims), 1))

    def evaluate(self, theta: np.ndarray) -> FrequencyPoint:
        """Response, sensitivities and residual at ``theta``."""
        H, dH = self.model.sensitivities(self.omega, theta, **self._sampled)
        H, dH = H[:, self.out_idx], dH[:, self.out_idx]
        pt = FrequencyPoint(H, dH, self.z - H, np.array(theta, dtype=float), dH)
        return self._with_transient(pt)

    def _with_transient(self, pt: FrequencyPoint) -> FrequencyPoint:
        """Solve for the transient with the current weights and project it out (in place)."""
        if self.transient is None:
            return pt
        assert pt.theta is not None and pt.raw_dH is not None
        W = np.broadcast_to(self.W, self.z.shape)[:, :, 0]
        fit = self.transient.fit(pt.theta, (self.z - pt.H)[:, :, 0], pt.raw_dH[:, :, 0], W)
        pt.e, pt.dH, pt.transient = fit["e"][:, :, None], fit["dH"][:, :, None], fit
        return pt

    def transient_info(self, pt: FrequencyPoint) -> dict[str, Any]:
        """What ``result.info`` reports of the transient at ``pt``."""
        out: dict[str, Any] = {"transient": self.transient_status}
        if self.transient is not None and pt.transient is not None:
            out.update(self.transient.summary(pt.transient))
        return out

    def weights(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Weights and per-output variance from residuals ``e`` (the known ones when known)."""
        W, r = self._inverse_variance(e)
        return (W, r) if self.c is None else (W * self.c, r)

    def _inverse_variance(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if self.noise == "known" and self.whitening is not None:
            return np.ones(self.z.shape), None          # the whitened residuals' variance
        if self.noise == "known":
            assert self.data.noise_std is not None     # checked by the estimator
            return 1.0 / self.data.noise_std**2, None
        if self.profile is not None:
            r = np.maximum(self._mean(np.abs(e / self.profile) ** 2), self.r_floor)
            return 1.0 / (r[None, :, None] * self.profile**2), r
        r = np.maximum(self._mean(np.abs(e) ** 2), self.r_floor)
        return np.broadcast_to((1.0 / r)[None, :, None], self.z.shape), r

    def point_variance(self) -> np.ndarray:
        """The variance :math:`E|e|^2` the problem assumes at every point (its current noise
        level; without the ``point_weights``; with ``whitening`` the raw residuals' diagonal).
        """
        if self.noise == "known":
            assert self.data.noise_std is not None
            return np.asarray(self.data.noise_std) ** 2
        assert self.R is not None, "call start() first"
        shape = np.ones(self.z.shape) if self.profile is None else self.profile**2
        return self.R[None, :, None] * shape

    def start(self, theta: np.ndarray) -> FrequencyPoint:
        """The point at ``theta`` with the weights estimated from its residuals."""
        pt = self.evaluate(theta)
        self.W, self.R = self.weights(pt.e)
        return self._with_transient(pt)

    def cost(self, pt: FrequencyPoint) -> float:
        return float(np.sum(self.W * np.abs(self.white(pt.e)) ** 2))

    def normal_equations(self, pt: FrequencyPoint) -> tuple[float, np.ndarray, np.ndarray]:
        dH, e = self.white(pt.dH), self.white(pt.e)
        Wd = self.W[..., None] * dH
        info = np.real(np.einsum("fyuk,fyul->kl", np.conj(Wd), dH))      # Re S^H W S
        grad = np.real(np.einsum("fyuk,fyu->k", np.conj(Wd), e))         # Re S^H W e
        return float(np.sum(self.W * np.abs(e) ** 2)), grad, info

    def relax(self, pt: FrequencyPoint) -> float | None:
        if self.noise == "known":
            return None
        W, R = self.weights(pt.e)
        assert R is not None and self.R is not None
        change = float(np.max(np.abs(R - self.R) / self.R))
        self.W, self.R = W, R
        self._with_transient(pt)          # the transient's weighted solution at the new weights
        return change

    def fisher(self, pt: FrequencyPoint, weights: np.ndarray | None = None) -> np.ndarray:
        r"""Fisher information :math:`2\,\mathrm{Re}\sum_k S_k^H W S_k` (complex residuals);
        with ``weights`` (the shape of ``W``) the same form in other weights (a sandwich's meat,
        another weighting's information)."""
        dH = self.white(pt.dH)
        Wd = (self.W if weights is None else weights)[..., None] * dH
        return 2.0 * np.real(np.einsum("fyuk,fyul->kl", np.conj(Wd), dH))

    def variance(self) -> np.ndarray:
        """Per-output noise variance (the estimate, or the known one averaged over points)."""
        if self.R is not None:
            return self.R
        return self._mean(self.point_variance())
