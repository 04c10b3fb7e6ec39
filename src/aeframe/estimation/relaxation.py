r"""Per-derivative adequacy: which estimates a model simplification moves, in standard deviations.

A simplified aircraft model (``rigid``, ``residualized``, ``truncated``) is flagged per *fit* by the
adequacy checks; this module says per *derivative* whether the simplification matters, so an
engineer keeps the pairs that are fine. The simplification is relaxed: the *richer* model (by
default the ``full`` model, every elastic mode dynamic, with the aircraft's modal data; or one
step up the lattice, :func:`richer_model`) is fitted to the **same data** and the two estimates
are compared.

Statistic
---------
Both fits are ``fd-mle`` fits (relaxed noise; time records are Fourier-transformed), linearized
at their estimates: :math:`\delta\hat\theta_m = \mathrm{Re}\,G_m^H n` with
:math:`G_m = W_m S_m F_m^{-1}`, :math:`F_m = \mathrm{Re}\,S_m^H W_m S_m` (the Gauss-Newton
normal equations each fit solved, :math:`S_m` its exact sensitivities, :math:`W_m` its noise
weights) and :math:`n` the complex circular measurement noise. The shift
:math:`\Delta = \hat\theta_{rich} - \hat\theta_{simple}` therefore has

.. math::

    \mathrm{Var}\,\Delta = \tfrac12\,\mathrm{Re}\,(G_r - G_s)^H\,\Sigma\,(G_r - G_s),

with :math:`\Sigma` the noise variance the *richer* fit estimates (the simplified fit's relaxed
noise also holds its misfit). This accounts for the two estimates sharing the data: they are
strongly correlated (the same noise moves both), and :math:`\sigma_\Delta` is usually much
smaller than either fit's own :math:`\sigma`. When the simplified model is nested in the richer
one by fixing free parameters (and the simplified estimator is efficient) the formula reduces to
Hausman's :math:`\sigma_\Delta^2 = \sigma_{rich}^2 - \sigma_{simple}^2`; the built-in model family
is *not* nested in that sense (both models estimate the same derivatives, the modes enter
through fixed modal data), so Hausman's shortcut would be wrong there (it can even be negative)
and the general form above is used.

A derivative is **moved** when the simplification demonstrably costs its interval coverage.
The simplified interval :math:`\hat\theta_s \pm c\,\sigma_s` (``level``, e.g. 90 %: ``c`` = 1.645,
:math:`\sigma_s` the simplified fit's reported std) covers the truth with probability

.. math::

    P(b) = \Phi\!\left(\frac{c\sigma_s - b}{s}\right) - \Phi\!\left(\frac{-c\sigma_s - b}{s}\right)

for a bias :math:`b` of the simplified estimate and its actual spread :math:`s` (the sandwich
:math:`\tfrac12\mathrm{Re}\,G_s^H\Sigma G_s` under the richer fit's noise; the reported
:math:`\sigma_s` is usually larger, its relaxed noise holding the misfit). The bias is estimated
by the shift; its lower confidence bound :math:`b_{lo} = \max(|\Delta| - z\sigma_\Delta, 0)`
(``threshold`` ``z``, default 1.645: one-sided 95 %) is used, and the derivative is marked
when :math:`P(b_{lo})` < ``level - tolerance`` (default 0.02: an interval that keeps its
coverage within two points is honest enough). A mark therefore needs a significant shift,
:math:`|\Delta|/\sigma_\Delta > z`, *and* one large enough to matter for the interval:
:math:`\sigma_\Delta` is usually small, and a shift of a tenth of :math:`\sigma_s` is often
significant yet leaves the simplified interval honest. Measured on the Table 1 Monte-Carlo
(``docs/uncertainty.md``).

Why a refit rather than a predicted bias
-----------------------------------------
The alternative, predicting the simplified model's bias by fitting it to the full model's
noise-free response at the estimates (the experiment-design approach), needs the same modal data
the refit needs and gives the *expected* shift of a repeated flight; the refit gives the shift
of *this* record's estimates with an exact test statistic (the data's own noise in
:math:`\sigma_\Delta`), and costs one more fit. Both need a richer model to believe; when
that model is itself wrong (modal data off), the marks measure the distance between two models,
not to the truth (the report says which model relaxed the simplification).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from statistics import NormalDist
from typing import Any

import numpy as np

from ..core.errors import InputError
from ..core.model import Model
from ..core.result import EstimationResult
from .frequency import FrequencyProblem, as_frequency_data, frequency_view

__all__ = ["DEFAULT_LEVEL", "DEFAULT_THRESHOLD", "DEFAULT_TOLERANCE", "INFO_KEY", "attach",
           "per_derivative_adequacy", "richer_model", "shift_statistics"]

#: significance of a shift, in sigma_Delta (one-sided 95 %)
DEFAULT_THRESHOLD = 1.6448536269514722
#: the interval whose coverage a mark says is lost
DEFAULT_LEVEL = 0.9
#: coverage loss tolerated before a mark
DEFAULT_TOLERANCE = 0.02
#: where :func:`attach` puts the report in ``result.info``
INFO_KEY = "per_derivative"

_FIT_SETTINGS = {"noise": "estimate", "covariance": "white", "adequacy": False}


def _partition(model: Any) -> tuple[list[int], list[int], list[int]] | None:
    """(dynamic, residualized, dropped) 0-based modes of a modal model, ``None`` otherwise."""
    dyn = getattr(model, "dynamic_modes", None)
    res = getattr(model, "residualized_modes", None)
    ac = getattr(model, "aircraft", None)
    if dyn is None or res is None or ac is None:
        return None
    dropped = [k for k in range(ac.n_modes) if k not in dyn and k not in res]
    return list(dyn), list(res), dropped


def richer_model(model: Model, step: str = "full") -> tuple[Model, str] | None:
    """The model that relaxes ``model``'s simplification, and its label; ``None`` if none does.

    Parameters
    ----------
    model
        A modal model (:class:`~aeframe.aero.modal.ModalModel` partition: ``rigid``,
        ``truncated``, ``residualized``, ``full`` or a custom partition).
    step
        ``"full"`` (default): every mode dynamic. ``"next"``: one step up the lattice of
        simplifications, dropped modes first: a model that drops modes gets them residualized
        (``rigid`` -> ``residualized``, ``truncated[1]`` -> ``residualized[keep=1]``); one
        whose modes are all retained gets its lowest residualized mode dynamic
        (``residualized`` -> ``residualized[keep=1]`` -> ... -> ``full``).

    The richer model has the same free parameters, structure options (rigid-body option,
    measured inputs, offsets, biases, delays, dynamic pressure), values and bounds as ``model``;
    what it adds (modal frequencies, dampings, couplings) is held at the aircraft's values.
    """
    from ..core.registry import get_model
    if step not in ("full", "next"):
        raise InputError(f"unknown step {step!r}", field="step", fix='use "full" or "next"')
    part = _partition(model)
    if part is None:
        return None
    dyn, res, dropped = part
    if not res and not dropped:
        return None
    if step == "full" or (not dropped and len(res) == 1):
        name, opts = "full", {}
    elif dropped:
        name, opts = "residualized", {"keep": [k + 1 for k in dyn]}
    else:
        name, opts = "residualized", {"keep": sorted(k + 1 for k in dyn + [min(res)])}
    m: Any = model
    delays = [p[len("delay_"):] for p in m.parameters.names if p.startswith("delay_")]
    biases = list(m.offsets) + list(m.bias_outputs)
    rich = get_model(name, m.aircraft, **opts, rigid_body=m.rigid_body,
                     measured_inputs=list(m.measured_inputs), biases=biases or False,
                     delays=delays or False, dynamic_pressure=m.dynamic_pressure)
    for p in m.parameters:
        if p.name in rich.parameters.names:
            q = rich.parameters[p.name]
            q.lower, q.upper, q.value = p.lower, p.upper, p.value
    rich.parameters.set_free(rich.parameters.names, False)
    rich.parameters.set_free(list(model.free_names), True)
    label = name + (f"[{','.join(str(k) for k in opts['keep'])}]" if opts.get("keep") else "")
    return rich, label


def _linear_map(model: Model, data: Any, theta: np.ndarray, noise: str, floor: float,
                transient: str) -> tuple[np.ndarray, FrequencyProblem]:
    """``G = W S F^{-1}`` of a fit at its estimate (``delta theta = Re G^H n``) and its problem.
    ``transient`` is the fit's: with the record's transient term estimated the sensitivities
    are the projected ones and the weights those of the fit's residuals net of the transient
    (without it, on a record that does not end at trim, the leakage inflates the noise and
    sigma_shift 3-6x: measured on C2 OMS records from trim)."""
    problem = FrequencyProblem(model, data, noise, floor, transient=transient)
    pt = problem.start(theta)            # weights from the residuals at the estimate: the
    W = problem.W                        # converged relaxation's
    F = np.real(np.einsum("fyuk,fyul->kl", np.conj(W[..., None] * pt.dH), pt.dH))
    G = (W[..., None] * pt.dH) @ np.linalg.pinv(F, hermitian=True)
    return G, problem


def shift_statistics(G_simple: np.ndarray, G_rich: np.ndarray, noise_variance: np.ndarray
                     ) -> np.ndarray:
    r"""Covariance of the shift :math:`\hat\theta_{rich} - \hat\theta_{simple}` of two linearized
    fits to the same complex-noise data (module docstring): :math:`\tfrac12\mathrm{Re}\,D^H
    \Sigma D`, :math:`D = G_{rich} - G_{simple}` (last axis: parameters, in the same order)."""
    D = (G_rich - G_simple).reshape(-1, G_rich.shape[-1])
    s = np.asarray(noise_variance, float).reshape(-1)
    return 0.5 * np.real(np.conj(D).T @ (s[:, None] * D))


def per_derivative_adequacy(model: Model, data: Any, *, richer: Model | None = None,
                            step: str = "full", threshold: float = DEFAULT_THRESHOLD,
                            level: float = DEFAULT_LEVEL,
                            tolerance: float = DEFAULT_TOLERANCE,
                            settings: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """Which free parameters of ``model`` move when its simplification is relaxed, in sigma.

    Parameters
    ----------
    model
        The simplified model (its free parameters are the ones judged).
    data
        The data ``model`` was fitted to (frequency responses, or a record ``fd-mle`` can
        transform).
    richer
        The model that relaxes the simplification (default :func:`richer_model` ``(model, step)``);
        it must have ``model``'s free parameters.
    step
        ``"full"`` or ``"next"`` (:func:`richer_model`).
    threshold
        ``z`` of the marking rule (module docstring).
    level
        Nominal level of the simplified interval (the one whose coverage a mark says is lost).
    tolerance
        Coverage loss tolerated: a mark needs a predicted coverage below ``level - tolerance``.
    settings
        ``fd-mle`` settings of both fits (default: noise estimated, white bounds).

    Returns
    -------
    dict or None
        ``None`` when no model relaxes ``model`` (it is the full model, or not a modal model).
        Else plain data: ``simple``/``richer`` (labels), ``threshold``, ``level``, ``tolerance``,
        ``method``,
        ``moved`` (names), ``converged`` (both fits), and ``parameters``: per free parameter
        ``simple``, ``richer`` (estimates), ``shift``, ``sigma_shift``, ``z`` (shift over
        ``sigma_shift``), ``sigma_simple`` (the simplified fit's Cramér-Rao std),
        ``spread_simple`` (its actual spread under the richer fit's noise), ``coverage`` (the
        simplified interval's predicted coverage at the shift's lower bound) and ``moved``.
    """
    from ..core.registry import get_estimator
    if isinstance(threshold, bool) or not isinstance(threshold, int | float) or not (
            math.isfinite(threshold) and threshold >= 0):
        raise InputError(f"threshold must be a non-negative number, got {threshold!r}",
                         field="threshold", fix="e.g. threshold=1.645")
    for name, v in (("level", level), ("tolerance", tolerance)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v < 1 or (
                name == "level" and v == 0):
            raise InputError(f"{name} must be a number in (0, 1), got {v!r}", field=name,
                             fix="e.g. level=0.9, tolerance=0.02")
    label = None
    if richer is None:
        got = richer_model(model, step)
        if got is None:
            return None
        richer, label = got
    names = list(model.free_names)
    missing = [n for n in names if n not in richer.free_names]
    if missing:
        raise InputError(f"the richer model does not estimate {missing}", field="richer",
                         fix="free the same parameters in both models")
    opts = {**_FIT_SETTINGS, **dict(settings or {})}
    est = get_estimator("fd-mle", **opts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the simplified fit's own warnings are its result's
        fits = [est.fit(m, data) for m in (model, richer)]
    maps, problems = [], []
    for m, fit in zip((model, richer), fits, strict=True):
        fdata = as_frequency_data(data, m, opts.get("outputs"))
        view, _ = frequency_view(m, fdata)
        G, prob = _linear_map(view, fdata, fit.theta, fit.info.get("noise_mode", "estimate"),
                              float(opts.get("floor", 1e-12)), str(opts.get("transient", "auto")))
        keep = [list(view.free_names).index(n) for n in names]
        maps.append(G[..., keep])
        problems.append(prob)
    if maps[0].shape != maps[1].shape:
        raise InputError("the two models see different data points", field="richer",
                         fix="give models with the same outputs and inputs")
    noise = 1.0 / problems[1].W
    cov = shift_statistics(maps[0], maps[1], noise)
    sd_shift = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    # the simplified estimate's own spread under the richer fit's noise (its relaxed noise
    # holds the misfit too, so its reported sigma is usually larger than its actual spread)
    sd_spread = np.sqrt(np.clip(np.diag(shift_statistics(0 * maps[0], maps[0], noise)), 0, None))
    simple, rich = fits[0].estimates, fits[1].estimates
    sd_simple = fits[0].std
    half = NormalDist().inv_cdf(0.5 + level / 2)
    params: dict[str, dict[str, Any]] = {}
    for i, n in enumerate(names):
        d = rich[n] - simple[n]
        z = d / sd_shift[i] if sd_shift[i] > 0 else (math.inf if d else 0.0)
        b_lo = max(abs(d) - threshold * sd_shift[i], 0.0)
        cover = _coverage(b_lo, float(sd_spread[i]), half * sd_simple[n])
        moved = bool(cover < level - tolerance)
        params[n] = {"simple": simple[n], "richer": rich[n], "shift": d,
                     "sigma_shift": float(sd_shift[i]), "z": float(z),
                     "sigma_simple": sd_simple[n], "spread_simple": float(sd_spread[i]),
                     "coverage": float(cover), "moved": moved}
    return {"method": "refit", "estimator": "fd-mle",
            "simple": _label(model), "richer": label or _label(richer),
            "threshold": float(threshold), "level": float(level),
            "tolerance": float(tolerance),
            "converged": bool(fits[0].converged and fits[1].converged),
            "moved": [n for n in names if params[n]["moved"]], "parameters": params}


def _coverage(bias: float, spread: float, half_width: float) -> float:
    """P(|bias + N(0, spread^2)| <= half_width): the coverage of an interval of that half width
    around an estimate with that bias and spread."""
    if spread <= 0:
        return float(bias <= half_width)
    nd = NormalDist(bias, spread)
    return nd.cdf(half_width) - nd.cdf(-half_width)


def _label(model: Any) -> str:
    keep = getattr(model, "keep", None)
    name = str(getattr(model, "name", "") or type(model).__name__)
    return name + (f"[{','.join(str(k) for k in keep)}]" if keep else "")


def attach(result: EstimationResult, report: Mapping[str, Any] | None) -> EstimationResult:
    """Put ``report`` (:func:`per_derivative_adequacy`) into ``result.info["per_derivative"]``,
    where :meth:`~aeframe.core.result.EstimationResult.summary` prints it and ``to_dict`` keeps
    it; a moved derivative is also one of the result's warnings. Returns ``result``."""
    if report is None:
        return result
    result.info[INFO_KEY] = dict(report)
    moved = list(report.get("moved", []))
    if moved:
        z = {n: report["parameters"][n]["z"] for n in moved}
        msg = (f"per-derivative adequacy: relaxing {report['simple']} to {report['richer']} moves "
               + ", ".join(f"{n} ({v:+.1f} sigma_shift)" for n, v in z.items())
               + "; keep the other derivatives")
        if msg not in result.warnings:
            result.warnings.append(msg)
    return result
