"""Experiment design before the flight: the predicted uncertainty *and bias* of every estimation
model on a planned manoeuvre, and inputs optimized for them (``aeframe design``).

The prediction is made by the estimators themselves, on the planned record without noise:

1. the planned input is flown through the *truth* model (the full aircraft, every elastic mode) by
   the ``simulated-time`` data source, noise-free, and the record is given the planned sensor noise
   as its known ``noise_std``;
2. each estimation model is fitted to that record by the estimator that will be used after the
   flight (``td-mle``, ``fd-mle``), with ``noise="known"`` and white (Cramér–Rao) bounds.

A model that contains the truth returns the true values and its Cramér–Rao std: the std a
repeated flight would show (Fisher information of this very record). A simplified model returns
its *asymptotic best fit* :math:`\\theta^*` (the limit of its estimates as noise averages out):
``bias = theta* - truth`` and its std at :math:`\\theta^*` -- White's sandwich about the best fit
whenever the model misses the noise-free record (:mod:`aeframe.studies.design_sandwich`; the
bound the estimator will report is kept as ``std_reported``). Whether the record would reveal the
simplification is predicted from the noise-free misfit: with known sensor noise the simplified
model's weighted residual sum of squares is non-central :math:`\\chi^2(\\nu, \\lambda)` with
:math:`\\lambda = \\sum e^2/\\sigma^2` of the noise-free fit, so the goodness-of-fit test at 5 %
detects it with probability ``detection_power`` (:func:`detection_power`).

What the prediction does not cover: turbulence (process noise) makes the white bound optimistic on
a real record, which the post-flight coloured bounds correct; it is not modelled here, and
:func:`predict` refuses a turbulent plan rather than print numbers that would not hold.

The optimization (:func:`optimize_multisine`) distributes a multisine's power over its harmonics
for an A- or D-optimal design of chosen parameters, using the exact frequency-response
sensitivities of the model (the information of a periodic record is a sum over harmonics of
``N a_k^2 / (2 sigma^2) Re(S_k^H S_k)``, linear in the harmonic powers), by the multiplicative
algorithm of Silvey, Titterington and Torsney (monotone for D-optimality).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..aero.equations import equivalent_derivatives
from ..core.data import TimeSeriesData
from ..core.errors import DataWarning, InputError
from ..core.io import atomic_write, atomic_write_json, atomic_write_text
from ..core.registry import available, get_datasource, get_estimator, get_model
from ..core.separability import check_input_separability
from .design_sandwich import misspecified_covariance
from .experiment import TYPICAL_NOISE_STD, Experiment, default_band, default_models

#: the estimators a prediction runs by default (the first is the design.json ``models`` table)
DEFAULT_ESTIMATORS = ("td-mle", "fd-mle")


@dataclass
class ModelPrediction:
    """What one estimator will report for one estimation model on the planned record."""

    model: str
    options: dict[str, Any]
    estimator: str
    names: list[str]
    estimate: dict[str, float]
    std: dict[str, float]
    truth: dict[str, float]
    equivalent: dict[str, float]
    noncentrality: float
    dof: int
    converged: bool
    notes: list[str] = field(default_factory=list)
    #: the white Cramer-Rao bound the estimator will *report* after the flight (``std`` is the
    #: spread a repeated flight would show: the same when the model fits the record, White's
    #: sandwich about the best fit when it does not; :mod:`aeframe.studies.design_sandwich`)
    std_reported: dict[str, float] = field(default_factory=dict)

    @property
    def bias(self) -> dict[str, float]:
        """``theta* - truth`` per parameter with a truth (NaN otherwise)."""
        return {p: self.estimate[p] - self.truth.get(p, math.nan) for p in self.names}

    @property
    def bias_over_std(self) -> dict[str, float]:
        return {p: (b / self.std[p] if self.std[p] > 0 else math.inf)
                for p, b in self.bias.items()}

    @property
    def detection_power(self) -> float:
        return detection_power(self.noncentrality, self.dof)

    @property
    def moved(self) -> list[str]:
        """Parameters the simplification moves by more than 2 std (a flight would show it)."""
        return [p for p, r in self.bias_over_std.items() if abs(r) > 2]

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "options": self.options, "estimator": self.estimator,
                "estimate": self.estimate, "std": self.std, "truth": self.truth,
                "bias": self.bias, "bias_over_std": self.bias_over_std,
                "equivalent": self.equivalent, "noncentrality": self.noncentrality,
                "dof": self.dof, "detection_power": self.detection_power, "moved": self.moved,
                "converged": self.converged, "notes": self.notes,
                "std_reported": self.std_reported}


def detection_power(noncentrality: float, dof: int, level: float = 0.05) -> float:
    r"""Probability that the goodness-of-fit test at ``level`` rejects a model whose noise-free
    misfit is :math:`\lambda = \sum e^2/\sigma^2` on ``dof`` residual degrees of freedom:
    :math:`P(\chi'^2(\nu, \lambda) > \chi^2_{1-\alpha}(\nu))` (``level`` when the model fits)."""
    from scipy import stats
    if dof < 1:
        return math.nan
    crit = stats.chi2.ppf(1 - level, dof)
    lam = max(float(noncentrality), 0.0)
    if lam < 1e-12 * dof:
        return level
    return float(stats.ncx2.sf(crit, dof, lam))


def _record(exp: Experiment, u: np.ndarray, truth: str,
            truth_options: Mapping[str, Any] | None) -> TimeSeriesData:
    """The planned record, noise-free, with the planned sensor noise as its known noise."""
    data = get_datasource("simulated-time", aircraft=exp.aircraft, model=truth,
                          model_options=dict(truth_options or {}), input=u,
                          sample_rate=float(exp.sample_rate)).load()
    exp.check_noise_channels(data.output_names)
    missing = [c for c in data.output_names if exp.noise_for(c) is None]
    if missing:
        raise InputError(f"no sensor noise for output channel(s) {missing}",
                         field="design.noise_std", fix=f"give noise_std for {missing}")
    return dataclasses.replace(data, noise_std=np.array([exp.noise_for(c)
                                                         for c in data.output_names]))


def _settings(estimator: str) -> dict[str, Any]:
    return {"noise": "known", "covariance": "white"} if estimator in ("td-mle", "fd-mle") \
        else {"noise": "known"}


def _misfit(result: Any) -> tuple[float, int]:
    """Non-centrality ``lambda`` of a noise-free fit's weighted residual sum of squares and its
    degrees of freedom. With known noise the estimators' cost is ``sum W |e|^2`` (``W = 1 /
    variance``): a real residual's ``lambda`` is the cost on ``n - k`` dof; a complex one (Fourier
    transforms, ``E|n|^2 = variance``) counts twice on ``2 n - k`` (real and imaginary parts)."""
    e = result.residuals
    if e is None or np.size(e) == 0 or not math.isfinite(result.cost):
        return math.nan, 0
    factor = 2 if np.iscomplexobj(e) else 1
    return factor * float(result.cost), int(factor * np.size(e) - len(result.parameter_names))


def predict(experiment: Experiment, models: Mapping[str, Mapping[str, Any]] | Sequence[str] | None
            = None, *, estimators: Sequence[str] = DEFAULT_ESTIMATORS, free: Sequence[str] | None
            = None, truth: str = "full", truth_options: Mapping[str, Any] | None = None,
            input_samples: np.ndarray | None = None,
            progress: Callable[[str], None] | None = None) -> DesignPrediction:
    """Predict every estimation model's estimates, std and bias on a planned manoeuvre.

    Parameters
    ----------
    experiment
        The planned manoeuvre.
    models
        ``{name: options}`` or names of registered models (default :func:`default_models`).
    estimators
        Estimators whose reports are predicted (default ``td-mle`` and ``fd-mle``).
    free
        Free parameters of every model (default: the model's own, the six rigid derivatives).
    truth, truth_options
        The model that flies the manoeuvre (default the full aircraft).
    input_samples
        The input, rad (default ``experiment.input_samples()``).

    Returns
    -------
    DesignPrediction
    """
    ac = experiment.aircraft
    if models is None:
        spec = default_models(ac)
    elif isinstance(models, Mapping):
        spec = {str(k): dict(v or {}) for k, v in models.items()}
    else:
        spec = {str(m): (default_models(ac).get(str(m), {})) for m in models}
    known_models, known_estimators = set(available("model")), set(available("estimator"))
    for name in spec:
        base = name.split("@")[0]
        if base not in known_models:
            raise InputError(f"unknown model {name!r}", field="design.models",
                             fix=f"choose from {sorted(known_models)}")
    for est in estimators:
        if est not in known_estimators:
            raise InputError(f"unknown estimator {est!r}", field="design.estimators",
                             fix=f"choose from {sorted(known_estimators)}")
    u = experiment.input_samples() if input_samples is None else np.asarray(input_samples, float)
    data = _record(experiment, u, truth, truth_options)
    # a planned input that cannot separate the effectors it moves: said once, on the prediction
    input_notes = check_input_separability(data, list(experiment.effectors or []))
    for note in input_notes:
        warnings.warn(f"planned input: {note}", DataWarning, stacklevel=2)
    truth_values = dict(data.metadata["true_values"])
    eq = {k: float(v) for k, v in equivalent_derivatives(ac).items()}
    out: dict[str, dict[str, ModelPrediction]] = {}
    for est in estimators:
        out[est] = {}
        for label, opts in spec.items():
            if progress:
                progress(f"{est}: {label}")
            model = get_model(label.split("@")[0], ac, **opts)
            if free is not None:
                model = model.free(list(free))
            estimator = get_estimator(est, **_settings(est))
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                res = estimator.fit(model, data)
            lam, dof = _misfit(res)
            names = list(res.parameter_names)
            std = {p: float(res.std[p]) for p in names}
            reported = dict(std)
            if math.isfinite(lam) and lam > 1e-9 * max(dof, 1):
                # the model misses the noise-free record: its spread is the sandwich about the
                # best fit, not the reported Cramer-Rao bound (design_sandwich)
                sand = misspecified_covariance(estimator, model, data,
                                               np.array([res.estimates[p] for p in names]))
                if sand is not None:
                    with np.errstate(invalid="ignore"):     # a negative variance: keep the bound
                        d = np.sqrt(np.diag(sand[0]))
                    std.update({p: float(v) for p, v in zip(names, d, strict=True)
                                if math.isfinite(v)})
            notes = sorted({str(w.message).split(":")[0] for w in caught
                            if "adequacy" not in str(w.message)})
            out[est][label] = ModelPrediction(
                model=label, options=dict(opts), estimator=est, names=names,
                estimate={p: float(res.estimates[p]) for p in names},
                std=std, std_reported=reported,
                truth={p: float(truth_values[p]) for p in names if p in truth_values},
                equivalent={p: eq[p] for p in names if p in eq},
                noncentrality=lam, dof=dof, converged=bool(res.converged), notes=notes)
    return DesignPrediction(experiment, u, out, data.output_names, input_notes)


@dataclass
class DesignPrediction:
    """:func:`predict`'s answer: per estimator and model, a :class:`ModelPrediction`."""

    experiment: Experiment
    input: np.ndarray
    by_estimator: dict[str, dict[str, ModelPrediction]]
    output_names: list[str]
    #: what the planned input cannot do (effectors it moves together, or not at all)
    input_notes: list[str] = field(default_factory=list)

    def _per_effector(self, stat: Callable[[np.ndarray], Any]) -> dict[str, float]:
        U = np.asarray(self.input, dtype=float).reshape(len(self.input), -1)
        names = self.experiment.controls[:U.shape[1]]
        return {e: float(np.rad2deg(stat(U[:, j]))) for j, e in enumerate(names)}

    @property
    def primary(self) -> str:
        return next(iter(self.by_estimator))

    def to_dict(self, input_file: str | None = None) -> dict[str, Any]:
        """The ``design.json`` document (schema in docs/design.md)."""
        prim = self.by_estimator[self.primary]
        return {
            "schema": "aeframe.design/1",
            **self.experiment.to_dict(),
            "input_file": input_file,
            "input_rms_deg": self._per_effector(lambda u: np.sqrt(np.mean(u**2))),
            "input_peak_deg": self._per_effector(lambda u: np.max(np.abs(u))),
            "noise_std": {c: self.experiment.noise_for(c) for c in self.output_names},
            "input_notes": list(self.input_notes),
            "estimator": self.primary,
            "models": {k: {"std": v.std, "bias": v.bias, **{kk: vv for kk, vv in v.to_dict().items()
                                                          if kk not in ("std", "bias")}}
                       for k, v in prim.items()},
            "by_estimator": {e: {k: v.to_dict() for k, v in d.items()}
                             for e, d in self.by_estimator.items()},
        }

    def table(self) -> str:
        """The table a flight-test engineer signs: per estimator, model and parameter the
        predicted estimate, std, bias and bias/std, and whether the record reveals the model."""
        peak, rms = (self._per_effector(lambda u: np.max(np.abs(u))),
                     self._per_effector(lambda u: np.sqrt(np.mean(u**2))))
        lines = [f"Planned record: {self.experiment.aircraft.name}, {self.experiment.duration:g} s "
                 f"at {self.experiment.sample_rate:g} Hz; input peak / rms (deg) "
                 + ", ".join(f"{e} {peak[e]:.3g} / {rms[e]:.3g}" for e in peak)
                 + "; sensor noise "
                 + ", ".join(f"{c} {self.experiment.noise_for(c):.3g}" for c in self.output_names)]
        lines += [f"NOTE planned input: {n}" for n in self.input_notes]
        for est, models in self.by_estimator.items():
            lines.append("")
            lines.append(f"{est}: predicted estimate, std, bias = estimate - truth, bias/std")
            lines.append(f"  {'model':<14}{'parameter':<12}{'truth':>10}{'estimate':>11}"
                         f"{'std':>10}{'bias':>10}{'bias/std':>9}")
            for label, mp in models.items():
                for p in mp.names:
                    tr = mp.truth.get(p, math.nan)
                    r = mp.bias_over_std[p]
                    lines.append(f"  {label:<14}{p:<12}{tr:>10.4g}{mp.estimate[p]:>11.4g}"
                                 f"{mp.std[p]:>10.3g}{mp.bias[p]:>10.3g}{r:>9.2f}"
                                 + ("  <- moved" if abs(r) > 2 else ""))
                if label == "full" and mp.moved:
                    lines.append(f"  {label:<14}NOTE the model that flew the record misses the truth "
                                 f"by > 2 std in {', '.join(mp.moved)}: {est} is biased on this "
                                 "record itself (fly the multisine one period longer and fit the "
                                 "last period(s), or fit td-mle)")
                lines.append(f"  {label:<14}misfit lambda {mp.noncentrality:.3g} on {mp.dof} dof: "
                             f"goodness-of-fit test detects the model error with probability "
                             f"{mp.detection_power:.2f}"
                             + ("" if mp.converged else "  (fit did NOT converge)"))
        return "\n".join(lines)


def required_duration(experiment: Experiment, target_std: Mapping[str, float], model: str = "full",
                      estimator: str = "td-mle") -> dict[str, float]:
    """The record length at which every ``target_std`` is met, per parameter: the information of
    a repeated (periodic) manoeuvre grows with its length, so ``std ~ T^{-1/2}`` and
    ``T = T_0 (std_0 / target)^2``; the answer is checked by a prediction at the longest length."""
    pred = predict(experiment, {model: default_models(experiment.aircraft).get(model, {})},
                   estimators=[estimator])
    mp = pred.by_estimator[estimator][model]
    bad = [p for p in target_std if p not in mp.std]
    if bad:
        raise InputError(f"no parameter(s) {bad} in model {model!r}", field="design.target_std",
                         fix=f"choose from {mp.names}")
    return {p: float(experiment.duration) * (mp.std[p] / float(s)) ** 2
            for p, s in target_std.items()}


# ---------------------------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------------------------
def write_input_csv(path: str | Path, t: np.ndarray, u: np.ndarray, names: Sequence[str]) -> Path:
    """The input file for the flight computer: ``time`` and one column per effector, rad."""
    U = np.asarray(u, dtype=float).reshape(len(t), -1)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["time", *[f"{n}" for n in names]])
    for ti, row in zip(t, U, strict=True):
        w.writerow([f"{ti:.6f}", *[f"{v:.9e}" for v in row]])
    return atomic_write(path, lambda p: p.write_text(buf.getvalue(), encoding="utf-8"))


def write_design(prediction: DesignPrediction, out: str | Path, *, plots: bool = True) -> dict[str, Path]:
    """Write ``design.json``, ``input.csv``, ``design.txt`` and the plots into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    exp = prediction.experiment
    t = np.arange(len(prediction.input)) * exp.dt
    files = {"input": write_input_csv(out / "input.csv", t, prediction.input,
                                      exp.controls if np.ndim(prediction.input) == 2
                                      else exp.controls[:1])}
    doc = prediction.to_dict(input_file="input.csv")
    files["json"] = atomic_write_json(out / "design.json", json.loads(json.dumps(doc, default=float)))
    files["text"] = atomic_write_text(out / "design.txt", prediction.table() + "\n")
    if plots:
        from .design_plots import plot_design
        files.update(plot_design(prediction, out))
    return files


# the optimization lives in its own module; its names are part of this one's API
from .input_design import (  # noqa: E402  (the optimization's names are this module's too)
    CRITERIA,
    OptimizedDesign,
    criterion_value,
    harmonic_information,
    multisine_from_powers,
    optimize_multisine,
    optimize_powers,
)

__all__ = ["CRITERIA", "DEFAULT_ESTIMATORS", "TYPICAL_NOISE_STD", "DesignPrediction", "Experiment",
           "ModelPrediction", "OptimizedDesign", "criterion_value", "default_band",
           "default_models", "detection_power", "harmonic_information", "multisine_from_powers",
           "optimize_multisine", "optimize_powers", "predict", "required_duration",
           "write_design", "write_input_csv"]
