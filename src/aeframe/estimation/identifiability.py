r"""Identifiability as an answer: which parameters the data do not determine, once for every
point estimator.

A parameter is *not identifiable* from a data set when the Fisher information ``M`` (of every
estimated parameter, initial states and biases included) does not bound it:

1. **null space**: ``M`` scaled to unit diagonal (:math:`M_n = D^{-1} M D^{-1}`,
   :math:`D = \sqrt{\mathrm{diag}\,M}`; each parameter's information alone is 1) has an
   eigenvalue :math:`\lambda < \tau\,\lambda_{max}` with :data:`NULL_TOL` :math:`\tau = 10^{-10}`.
   Along its eigenvector the standard errors are :math:`\ge 1/\sqrt{\lambda} \approx 10^5` times
   what each parameter would have with the others known: the direction carries information at
   the level of the rounding and sensitivity errors of ``M`` (a double-precision
   :math:`J^T W J` resolves eigenvalues down to :math:`\sim 10^{-16}\lambda_{max}`; finite-
   difference and ODE-integrated sensitivities are good to :math:`\sim 10^{-8}` relative, whose
   cross terms reach :math:`10^{-10}`). A parameter whose sensitivity is exactly zero (a mode
   that no input or rigid-body coupling excites, an elevator that never moves) is the extreme
   case. From each null eigenvector the parameter with the largest weight is declared
   unidentifiable (the combination is named, in the scaled coordinates, so the coefficients do
   not depend on the units), it is removed and the rest is tested again.
2. **not determined within its physical range**: a parameter with finite bounds whose
   standard error, with the remaining parameters free, exceeds :data:`RANGE_FACTOR` = 0.1 times
   the standard deviation of a uniform distribution over its bounds, :math:`(u - l)/\sqrt{12}`.
   The bounds are physical (``omega_i`` within ``[0.1, 10]`` times its ground-test value, a
   rigid derivative within ``± 10·max(|value|, 1)``, ``zeta_i`` in ``[0, 1]``), so this is a
   std of more than ~30 % of a modal frequency or ~60 % of a rigid derivative: an interval the
   linearized (Gaussian) bound cannot describe — the model is strongly nonlinear in the
   parameter over it (a mode's response moves by its half-power bandwidth, ``2 zeta omega``,
   long before), and where in it the estimate stops is the optimizer's choice, not the
   data's. It catches the nearly unforced mode (forcing × 1e-4 … 1e-7: ω ± 11 rad/s on C2,
   ± 2e8 at 1e-7), whose information is tiny but not singular, while a weakly forced mode that
   is determined (× 1e-3: ω 22.5 ± 0.66, 3 %) keeps its bound.

The unidentifiable parameters get ``std = inf`` (their covariance rows and columns zero off
the diagonal, their correlations NaN) and the others the covariance **of the fit with the
unidentifiable ones held fixed** (at their estimates): the information restricted to the
identifiable parameters is inverted. This is what a flight-test engineer does with an
unidentifiable parameter — fix it and refit — and it keeps the other derivatives' error bars
comparable with the fit that never freed it. The alternative, the Moore-Penrose pseudo-inverse,
projects the null direction out instead: it gives the covariance of the minimum-norm estimate,
which mixes the unidentifiable parameter's share of the null vector into its partners (for a
0.71/0.70 combination their std would be inflated by the projected weight) and depends on the
units through the scaling; it is not a fit anyone could reproduce.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.errors import EstimationWarning

__all__ = ["NULL_TOL", "RANGE_FACTOR", "Identifiability", "analyse", "at_bounds", "finish",
           "identifiability_checks", "information_bound", "information_covariance",
           "nuisance_notes", "restricted_inverse", "with_unidentified"]

#: relative eigenvalue of the scaled information below which a direction is a null direction
NULL_TOL = 1e-10
#: unidentifiable when the std exceeds this multiple of a uniform distribution's std over the
#: parameter's (physical) bounds, (upper - lower) / sqrt(12)
RANGE_FACTOR = 0.1


@dataclass
class Identifiability:
    """What :func:`analyse` found.

    Attributes
    ----------
    identifiable
        ``(P,)`` booleans, in the order of the information matrix.
    combinations
        One entry per unidentifiable parameter: ``{"parameter", "combination", "reason",
        "fix"}`` (``combination`` e.g. ``"0.71·omega_4 − 0.70·zeta_4"``).
    """

    identifiable: np.ndarray
    combinations: list[dict[str, str]] = field(default_factory=list)

    @property
    def all(self) -> bool:
        return bool(self.identifiable.all())


def _scale(M: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(np.diag(M), 1e-300))


def restricted_inverse(M: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The inverse of ``M`` restricted to ``keep`` (diagonally scaled), zero elsewhere: the
    covariance of the fit with the other parameters held fixed."""
    P = M.shape[0]
    out = np.zeros((P, P))
    idx = np.flatnonzero(keep)
    if idx.size:
        Mr = M[np.ix_(idx, idx)]
        d = _scale(Mr)
        Mn = Mr / np.outer(d, d)
        # pinv only as a guard: analyse() leaves a well-conditioned block
        inv = np.linalg.pinv(Mn, hermitian=True) if not np.all(np.isfinite(Mn)) else \
            np.linalg.inv(Mn)
        out[np.ix_(idx, idx)] = 0.5 * (inv + inv.T) / np.outer(d, d)
    return out


def _mode_of(name: str) -> str | None:
    """The elastic mode a parameter belongs to (``omega_4``, ``Ceta_4_alpha``, ``Cz_eta_4``)."""
    m = re.match(r"(?:omega|zeta|M|Ceta)_(\d+)(?:_|$)", name) or \
        re.match(r"C[zm]_eta(?:dot)?_(\d+)$", name)
    return m.group(1) if m else None


def _fix_text(name: str) -> str:
    mode = _mode_of(name)
    if mode is not None:
        return f"fix {name} or excite mode {mode}"
    return (f"fix {name}, or use data that excite it (an input that moves, a longer or richer "
            "manoeuvre)")


def _combination(vec: np.ndarray, names: Sequence[str], share: float = 0.05) -> str:
    order = np.argsort(-np.abs(vec))
    take = [int(j) for j in order if vec[j] ** 2 >= share] or [int(order[0])]
    sign = 1.0 if vec[take[0]] >= 0 else -1.0
    parts = []
    for q, j in enumerate(take):
        c = sign * float(vec[j])
        op = ("−" if c < 0 else "") if q == 0 else (" − " if c < 0 else " + ")
        parts.append(f"{op}{abs(c):.2f}·{names[j]}")
    return "".join(parts)


def analyse(M: np.ndarray, names: Sequence[str], lower: np.ndarray | None = None,
            upper: np.ndarray | None = None) -> Identifiability:
    """Which parameters of the information ``M`` are identifiable (module docstring).

    Parameters
    ----------
    M
        ``(P, P)`` Fisher information.
    names
        The ``P`` parameter names.
    lower, upper
        Bounds (``-inf``/``inf`` for none) for the range criterion; omitted: none.

    Returns
    -------
    Identifiability
    """
    M = np.asarray(M, dtype=float)
    P = M.shape[0]
    ok = np.ones(P, dtype=bool)
    combos: list[dict[str, str]] = []
    if P == 0:
        return Identifiability(ok, combos)
    diag = np.diag(M)
    for i in np.flatnonzero(~(diag > 1e-300) | ~np.isfinite(diag)).tolist():
        ok[i] = False
        combos.append({"parameter": names[i], "combination": names[i],
                       "reason": "the information matrix is singular: the data carry no "
                                 "information on it (zero sensitivity)",
                       "fix": _fix_text(names[i])})
    while ok.sum() > 1:
        idx = np.flatnonzero(ok).tolist()
        Mr = M[np.ix_(idx, idx)]
        d = _scale(Mr)
        ev, vec = np.linalg.eigh(Mr / np.outer(d, d))
        if ev[0] >= NULL_TOL * max(ev[-1], 1e-300):
            break
        v = vec[:, 0]
        j = int(np.argmax(np.abs(v)))
        ok[idx[j]] = False
        combos.append({"parameter": names[idx[j]],
                       "combination": _combination(v, [names[i] for i in idx]),
                       "reason": f"the information matrix is singular along this combination "
                                 f"(relative eigenvalue {max(ev[0], 0.0) / ev[-1]:.1e} < "
                                 f"{NULL_TOL:g})",
                       "fix": _fix_text(names[idx[j]])})
    if lower is not None and upper is not None:
        rng = (np.asarray(upper, float) - np.asarray(lower, float)) / math.sqrt(12.0)
        while ok.any():
            std = np.sqrt(np.clip(np.diag(restricted_inverse(M, ok)), 0.0, None))
            excess = np.where(ok & np.isfinite(rng), std / np.where(rng > 0, rng, np.inf), 0.0)
            j = int(np.argmax(excess))
            if excess[j] <= RANGE_FACTOR:
                break
            ok[j] = False
            combos.append({"parameter": names[j], "combination": names[j],
                           "reason": f"its standard error {std[j]:.3g} exceeds {RANGE_FACTOR:g} "
                                     f"of what its bounds [{lower[j]:g}, {upper[j]:g}] alone "
                                     f"say ((upper - lower)/sqrt(12) = {rng[j]:.3g})",
                           "fix": _fix_text(names[j])})
    return Identifiability(ok, combos)


def with_unidentified(cov: np.ndarray, ident: Identifiability) -> np.ndarray:
    """``cov`` with ``inf`` on the diagonal of the unidentifiable parameters (rows and columns
    zero off the diagonal)."""
    out = np.array(cov, dtype=float, copy=True)
    bad = np.flatnonzero(~ident.identifiable)
    out[bad, :] = 0.0
    out[:, bad] = 0.0
    out[bad, bad] = np.inf
    return out


def at_bounds(theta: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Booleans: the estimate sits on (within 1e-9 relative of) a finite bound."""
    span = np.maximum(np.abs(theta), 1.0) * 1e-9
    return (np.isfinite(lower) & (theta <= lower + span)) | \
        (np.isfinite(upper) & (theta >= upper - span))


def identifiability_checks(ident: Identifiability, k: int, names: Sequence[str],
                           at_bound: np.ndarray, theta: np.ndarray) -> list[dict[str, Any]]:
    """Failed checks (flagging the result) for the unidentifiable parameters among the first
    ``k`` (the model's; nuisance parameters are reported in the notes only) and for estimates on
    a bound."""
    checks: list[dict[str, Any]] = []
    own = set(names[:k])
    for c in ident.combinations:
        if c["parameter"] not in own:
            continue
        checks.append({"name": "identifiability", "channel": c["parameter"], "failed": True,
                       "statistic": float("nan"), "p_value": float("nan"), "threshold": NULL_TOL,
                       "combination": c["combination"], "fix": c["fix"],
                       "message": f"{c['parameter']} is not identifiable from these data: "
                                  f"{c['combination']} — {c['reason']}; its std is reported as "
                                  f"inf (the other std are those of the fit with it fixed); "
                                  f"{c['fix']}"})
    for i in np.flatnonzero(at_bound[:k]).tolist():
        checks.append({"name": "at_bound", "channel": names[i], "failed": True,
                       "statistic": float("nan"), "p_value": float("nan"),
                       "threshold": float("nan"),
                       # parameter_notes' words: the warning is not repeated
                       "message": f"{names[i]} ended on its bound {theta[i]:g}; its Cramér-Rao "
                                  "bound does not apply"})
    return checks


def information_covariance(M: np.ndarray, ident: Identifiability) -> np.ndarray:
    """The white Cramér-Rao bound of :func:`analyse`'s answer: :math:`M^{-1}` when every
    parameter is identifiable (the scaled inverse of
    :func:`~aeframe.estimation.results.invert_information`), else the inverse restricted to the
    identifiable parameters with ``inf`` for the others (:func:`with_unidentified`)."""
    from .results import invert_information
    if ident.all:
        return invert_information(M)[0]
    return with_unidentified(restricted_inverse(M, ident.identifiable), ident)


def information_bound(M: np.ndarray, names: Sequence[str], lower: np.ndarray | None = None,
                      upper: np.ndarray | None = None, *, nuisance: bool = False
                      ) -> tuple[Identifiability, np.ndarray, list[str]]:
    """Every point estimator's step after its fit: :func:`analyse` the information ``M`` of
    ``names``, its white bound (:func:`information_covariance`) and the notes on the weakly
    determined combinations of the identifiable parameters
    (:func:`~aeframe.estimation.results.identifiability_notes`; ``nuisance``: ``names`` include
    initial states and biases).

    Returns
    -------
    (Identifiability, covariance, notes)
    """
    from .results import identifiability_notes
    ident = analyse(M, names, lower, upper)
    ok = ident.identifiable
    notes = identifiability_notes(M[np.ix_(ok, ok)], [n for n, o in zip(names, ok, strict=True)
                                                      if o], False, nuisance=nuisance) \
        if len(names) else []
    return ident, information_covariance(M, ident), notes


def finish(result: Any, ident: Identifiability, at_bound: np.ndarray,
           names: Sequence[str], stacklevel: int = 3) -> None:
    """Record the identifiability answer on an
    :class:`~aeframe.core.result.EstimationResult` of the first ``len(result.parameter_names)``
    of ``names`` (the others: nuisance parameters): ``identifiable``, ``at_bound``,
    ``info["identifiability"]``, a message that does not say plainly "converged" when estimates
    sit on bounds, and the failed checks that flag it (call it after the adequacy checks, which
    replace ``result.adequacy``)."""
    k = len(result.parameter_names)
    result.identifiable = {n: bool(v) for n, v in zip(names[:k], ident.identifiable[:k],
                                                         strict=True)}
    result.at_bound = {n: bool(v) for n, v in zip(names[:k], at_bound[:k], strict=True)}
    result.info["identifiability"] = {
        "null_tol": NULL_TOL, "range_factor": RANGE_FACTOR,
        "unidentifiable": [dict(c) for c in ident.combinations],
        "rule": "relative eigenvalue of the unit-diagonal information < null_tol, or std > "
                "range_factor * (upper - lower)/sqrt(12); std of the others: fit with the "
                "unidentifiable parameters fixed"}
    bounded = [n for n, b in result.at_bound.items() if b]
    if bounded and result.converged:
        result.message = (f"converged with parameters at bounds: {', '.join(bounded)}"
                          + (f" ({result.message})" if result.message else ""))
    checks = identifiability_checks(ident, k, names, at_bound, np.asarray(result.theta))
    said = set(result.warnings)
    result.add_checks(checks)
    for c in checks:
        if c["message"] not in said:
            warnings.warn(c["message"], EstimationWarning, stacklevel=stacklevel)


def nuisance_notes(ident: Identifiability, k: int, names: Sequence[str]) -> list[str]:
    """Warnings for the unidentifiable nuisance parameters (initial states, biases: after the
    first ``k``), which do not flag the result."""
    own = set(names[:k])
    return [f"{c['parameter']} (initial state or bias) is not identifiable from these data: "
            f"{c['combination']} — {c['reason']}; it is held at its estimate for the bounds"
            for c in ident.combinations if c["parameter"] not in own]
