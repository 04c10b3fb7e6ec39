"""Sampler diagnostics and model comparison.

Convergence (R-hat, bulk/tail ESS, MCSE) and PSIS-LOO come from arviz through
:mod:`aeframe.inference` (this module never imports arviz); emcee's integrated autocorrelation
time and the acceptance fraction are computed here from the raw chain.

Thresholds follow Vehtari et al. (2021), "Rank-normalization, folding, and localization: an improved
R-hat": R-hat below 1.01 and a bulk and tail ESS of at least 400 (100 per chain for four chains)
before posterior summaries are trusted.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.errors import DataError, EstimationWarning, InputError
from . import adapter as inference

RHAT_MAX = 1.01
ESS_MIN = 400.0


# -- raw-chain diagnostics (emcee) ----------------------------------------------------------------
def autocorrelation_time(chain: np.ndarray, c: float = 5.0) -> np.ndarray:
    """emcee's integrated autocorrelation time per parameter.

    Parameters
    ----------
    chain
        ``(n_steps, n_walkers, n_dim)`` (emcee's ``get_chain()`` layout).
    c
        Window constant of Sokal's automatic windowing (emcee's default 5).

    Returns
    -------
    numpy.ndarray
        ``tau`` in steps, ``(n_dim,)``. Reliable once the chain is much longer than ``tau``
        (emcee's rule: 50 tau); no error is raised for short chains.
    """
    from emcee.autocorr import integrated_time
    x = np.asarray(chain, dtype=float)
    if x.ndim != 3 or x.shape[0] < 2:
        raise InputError(f"chain has shape {x.shape}; need (n_steps >= 2, n_walkers, n_dim)",
                         field="chain", fix="pass sampler.get_chain()")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(integrated_time(x, c=c, tol=0, quiet=True), dtype=float)


def moved(chain: np.ndarray) -> np.ndarray:
    """Per step and walker, whether the proposal was accepted (``(n_steps - 1, n_walkers)``):
    with continuous proposals a walker's position changes exactly when its move is accepted."""
    x = np.asarray(chain)
    return np.any(x[1:] != x[:-1], axis=-1)


def acceptance_fraction(chain: np.ndarray) -> np.ndarray:
    """Fraction of accepted moves per walker, from the chain."""
    return moved(chain).mean(axis=0)


# -- convergence of InferenceData ----------------------------------------------------------------
@dataclass
class ConvergenceReport:
    """R-hat, ESS and MCSE per parameter, and the problems found."""

    table: dict[str, dict[str, float]]
    issues: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.issues

    def __str__(self) -> str:
        head = f"{'parameter':<14} {'r_hat':>7} {'ess_bulk':>9} {'ess_tail':>9} {'mcse_mean':>10}"
        rows = [head] + [f"{n:<14} {r['r_hat']:7.4f} {r['ess_bulk']:9.0f} {r['ess_tail']:9.0f} "
                         f"{r['mcse_mean']:10.3g}" for n, r in self.table.items()]
        return "\n".join(rows + [f"issue: {i}" for i in self.issues])


def convergence_report(obj: Any, var_names: Sequence[str] | None = None, *,
                       rhat_max: float = RHAT_MAX, ess_min: float = ESS_MIN) -> ConvergenceReport:
    """Convergence diagnostics of an InferenceData (or result, or .nc path).

    Gaussian (Laplace) approximations are independent draws: they are reported but never flagged.
    """
    idata = inference.as_inference_data(obj)
    names = list(var_names) if var_names is not None else inference.parameter_names(idata)
    s = inference.summary(idata, names)
    issues: list[str] = []
    if inference.get_attrs(idata).get("posterior_kind", "mcmc") == "mcmc":
        for n, r in s.items():
            if not np.isfinite(r["r_hat"]) or r["r_hat"] > rhat_max:
                issues.append(f"{n}: R-hat {r['r_hat']:.4f} > {rhat_max} (chains disagree; run "
                              "longer or check for multimodality)")
            for kind in ("bulk", "tail"):
                if not np.isfinite(r[f"ess_{kind}"]) or r[f"ess_{kind}"] < ess_min:
                    issues.append(f"{n}: {kind} ESS {r[f'ess_{kind}']:.0f} < {ess_min:.0f} (too few "
                                  "effective samples for reliable summaries; run longer)")
    return ConvergenceReport(s, issues)


def check_convergence(obj: Any, var_names: Sequence[str] | None = None, *,
                      rhat_max: float = RHAT_MAX, ess_min: float = ESS_MIN, warn: bool = True,
                      stacklevel: int = 2) -> list[str]:
    """Convergence problems as messages, each also issued as an :class:`EstimationWarning`."""
    rep = convergence_report(obj, var_names, rhat_max=rhat_max, ess_min=ess_min)
    if warn:
        for msg in rep.issues:
            warnings.warn(msg, EstimationWarning, stacklevel=stacklevel + 1)
    return rep.issues


# -- model comparison ---------------------------------------------------------------------------
@dataclass
class ModelComparison:
    """PSIS-LOO comparison of several fits to the same data.

    Attributes
    ----------
    table
        arviz's comparison table (pandas DataFrame) ranked by expected log predictive density.
    loo
        :class:`aeframe.inference.adapter.LooResult` per candidate.
    warnings
        arviz's warnings (e.g. Pareto k above its threshold), prefixed by the candidate.
    """

    table: Any
    loo: dict[str, inference.LooResult]
    warnings: list[str]

    @property
    def best(self) -> str:
        return str(self.table.index[0])

    @property
    def ranking(self) -> list[str]:
        return [str(i) for i in self.table.index]

    def __str__(self) -> str:
        cols = [c for c in ("rank", "elpd_loo", "p_loo", "elpd_diff", "dse", "weight", "warning")
                if c in self.table.columns]
        text = self.table[cols].to_string()
        return text + "".join(f"\nwarning: {w}" for w in self.warnings)


def _same_observations(ids: Mapping[str, Any]) -> None:
    ref_name, ref = None, None
    for name, idata in ids.items():
        obs = inference.observed_data(idata)
        if obs is None:
            raise DataError(f"{name!r} carries no observed data", field="observed_data",
                            fix="build its InferenceData with the fitted data")
        if ref is None:
            ref_name, ref = name, obs
            continue
        if (obs.response.shape != ref.response.shape or not np.allclose(obs.omega, ref.omega)
                or not np.allclose(obs.response, ref.response, rtol=1e-12, atol=0.0)):
            raise DataError(f"{name!r} and {ref_name!r} were fitted to different data; PSIS-LOO "
                            "compares models only on the same observations", field="observed_data",
                            fix="fit every model to the same data set")


def compare_models(candidates: Mapping[str, Any], *, warn: bool = True) -> ModelComparison:
    """Compare estimation models (and estimators) by PSIS-LOO, with arviz's warnings surfaced.

    Parameters
    ----------
    candidates
        ``{label: InferenceData | EstimationResult | .nc path}``, all fitted to the same data; each
        needs a pointwise log-likelihood (``mcmc`` provides one; convert point estimators with
        ``result.to_inference_data(model=..., data=...)``).
    warn
        Re-issue arviz's warnings as :class:`EstimationWarning`.
    """
    if len(candidates) < 2:
        raise InputError("need at least two candidates to compare", field="candidates",
                         fix="pass {label: result, ...} for two or more fits")
    ids = {str(k): inference.as_inference_data(v) for k, v in candidates.items()}
    _same_observations(ids)
    msgs: list[str] = []
    loos = {}
    for name, idata in ids.items():
        res = inference.loo(idata, label=name)
        loos[name] = res
        msgs += [f"{name}: {m}" for m in res.warnings]
        if res.n_bad:
            msgs.append(f"{name}: {res.n_bad} of {res.pareto_k.size} points have Pareto k > "
                        f"{res.good_k:.2f}; PSIS-LOO is unreliable for them (the model misfits "
                        "those frequencies, or the posterior is too narrow for importance sampling)")
    table, cmsgs = inference.compare(ids)
    msgs += [f"compare: {m}" for m in cmsgs]
    msgs = list(dict.fromkeys(msgs))
    if warn:
        for m in msgs:
            warnings.warn(m, EstimationWarning, stacklevel=2)
    return ModelComparison(table, loos, msgs)
