r"""Bounds, fit metrics and result assembly, once for every estimator.

* :func:`invert_information`: the Cramér-Rao bound :math:`M^{-1}` (diagonally scaled;
  pseudo-inverse and a flag when :math:`M` is numerically singular);
* :func:`identifiability_notes`, :func:`parameter_notes`: the warnings a flight-test engineer
  needs next to the numbers (a singular information matrix and the weak combinations, strongly
  correlated pairs, estimates on a bound);
* :func:`frequency_covariance`: fd-mle's coloured (smoothed residual spectrum) and sandwich
  forms; :func:`time_covariances`: the time-domain white, Morelli-Klein coloured and Newey-West
  sandwich forms with the truncation lag of :func:`choose_lag` (the same forms for a Kalman
  filter's estimate: :func:`aeframe.estimation.filter_bounds.innovation_covariances`);
* :func:`time_whiteness` (the residual whiteness check of a time-domain fit),
  :func:`time_fit_metrics` (RMS, fit %, Theil per output);
* :func:`point_result`: an :class:`~aeframe.core.result.EstimationResult` with the model's names
  and units filled in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..core.model import Model
from ..core.nonlinear import NonlinearModel
from ..core.result import EstimationResult
from ..inference import covariance as robust
from ..inference.diagnostics import whiteness

__all__ = ["choose_lag", "frequency_covariance", "identifiability_notes", "invert_information",
           "parameter_notes", "per_channel", "point_result", "psd_projection", "std_of", "symmetric",
           "time_covariances", "time_fit_metrics", "time_whiteness"]


def symmetric(X: np.ndarray) -> np.ndarray:
    """``(X + X^T) / 2``: rounding asymmetry removed (of every matrix of a stack ``(..., n, n)``)."""
    return 0.5 * (X + np.swapaxes(X, -1, -2))


def std_of(cov: np.ndarray) -> np.ndarray:
    """Standard deviations: square roots of the covariance's diagonal (negative rounding to 0)."""
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def invert_information(M: np.ndarray) -> tuple[np.ndarray, bool]:
    """Inverse of a symmetric positive semi-definite information matrix after diagonal scaling;
    the pseudo-inverse (and ``True``) when it is numerically singular."""
    if M.size == 0:
        return M.copy(), False
    d = np.sqrt(np.maximum(np.diag(M), 1e-300))
    Mn = M / np.outer(d, d)
    ev = np.linalg.eigvalsh(Mn)
    singular = bool(ev.min() <= 1e-12 * ev.max())
    inv = np.linalg.pinv(Mn, hermitian=True) if singular else np.linalg.inv(Mn)
    return symmetric(inv / np.outer(d, d)), singular


def identifiability_notes(M: np.ndarray, names: list[str], singular: bool, *,
                          nuisance: bool = False) -> list[str]:
    """A singular-information warning (when ``singular``) and the weakly determined parameter
    combinations (:func:`aeframe.inference.covariance.weak_directions`)."""
    notes = []
    if singular:
        notes.append("the information matrix is (near) singular: some parameters "
                     + ("(or initial states/biases) " if nuisance else "")
                     + "are not identifiable from these data; their bounds are meaningless")
    return notes + robust.weak_directions(M, names)


def parameter_notes(cov: np.ndarray, names: Sequence[str], theta: np.ndarray,
                    lower: np.ndarray, upper: np.ndarray, correlation_limit: float) -> list[str]:
    """Warnings on strongly correlated pairs (``|r| > correlation_limit``) and on estimates that
    ended on a bound (whose Cramér-Rao bound then does not apply)."""
    k = len(names)
    notes: list[str] = []
    if not k:
        return notes
    s = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    with np.errstate(invalid="ignore"):     # inf std (unidentifiable): NaN, never reported
        corr = cov / np.outer(s, s)
    iu = np.triu_indices(k, 1)
    bad = np.abs(corr[iu]) > correlation_limit
    for a, b in zip(iu[0][bad].tolist(), iu[1][bad].tolist(), strict=True):
        notes.append(f"parameters {names[a]} and {names[b]} are strongly correlated "
                     f"(r = {corr[a, b]:+.3f}); their individual estimates are poorly determined")
    span = np.maximum(np.abs(theta), 1.0) * 1e-9
    for i in np.flatnonzero((theta <= lower + span) | (theta >= upper - span)).tolist():
        notes.append(f"{names[i]} ended on its bound {theta[i]:g}; its Cramér-Rao bound does not "
                     "apply")
    return notes


def frequency_covariance(mode: str, fisher: np.ndarray, W: np.ndarray, dH: np.ndarray,
                         e: np.ndarray, z: np.ndarray, half_width: int,
                         inverse: np.ndarray | None = None
                         ) -> tuple[np.ndarray | None, str, dict[str, Any]]:
    """The non-white covariance of a frequency-domain fit (``"coloured"``: residual spectrum
    smoothed over ``half_width`` neighbouring bins; ``"sandwich"``: White's), or ``None`` with
    ``"white"`` when the residuals are rounding (an exact fit: no spectrum to estimate).
    ``inverse``: the bread's inverse to use instead of ``fisher``'s (the restricted inverse of
    :func:`aeframe.estimation.identifiability.restricted_inverse` when some parameters are not
    identifiable)."""
    info: dict[str, Any] = {}
    exact = np.sqrt(np.mean(np.abs(e) ** 2, axis=(0, 2))) <= 1e-8 * np.sqrt(
        np.mean(np.abs(z) ** 2, axis=(0, 2)))
    if exact.all():
        info["covariance_note"] = "exact fit: white bound reported"
        return None, "white", info
    if mode == "coloured":
        sw = np.sqrt(W)
        meat = robust.smoothed_frequency_meat(sw[..., None] * dH, sw * e, half_width)
    else:
        meat = robust.score_covariance(robust.frequency_scores(W[..., None] * dH, e), 0)
    if inverse is not None:
        return symmetric(inverse @ meat @ inverse), mode, info
    return robust.sandwich(fisher, meat), mode, info


def choose_lag(rho: np.ndarray, n_total: int, z: float = 3.0, min_window: int = 10
               ) -> tuple[int, bool]:
    r"""Truncation lag of the coloured-residual sum: where the residual autocorrelation has
    decayed into the white-noise band.

    The smallest lag :math:`K \ge 1` from which every output's autocorrelation stays inside
    :math:`\pm z/\sqrt N` over the window :math:`[K, K + \max(w, K)]` (as long again as the lag
    itself, at least ``min_window`` lags); the largest lag available when it never does.

    Why this rule (measured by Monte Carlo, ``docs/time_domain.md``):

    * white residuals stop at lag 1 with high probability (``z = 3``: p = 0.0027 per lag), so
      the correction leaves the bounds of a well-fitting model alone (< 1 % change measured);
    * for coloured residuals the sampling noise of the long-lag sample autocorrelation,
      :math:`\sqrt{(1 + 2\sum_j\rho_j^2)/N}` (Bartlett), is far above the white band, so the sum
      runs over most of the record. That costs nothing in the mean: lags past the correlation
      time contribute zero-mean noise, damped by the :math:`1 - k/N` of the biased
      autocovariance (a built-in Bartlett taper), and truncations from a few correlation times
      up to the whole record gave the same mean corrected std within 5 %, whereas truncating
      inside the correlated part (Bartlett's band as the stopping criterion) made it 30-50 %
      too small.

    Parameters
    ----------
    rho
        ``(K_max + 1, p)`` normalized autocorrelations (``rho[0] = 1``).
    n_total
        Samples behind the estimate (for the band).
    z, min_window
        Band half-width in white-noise standard errors and the shortest window.

    Returns
    -------
    lag : int
    decayed : bool
        Whether the autocorrelation entered the band before the largest lag.
    """
    band = z / math.sqrt(max(n_total, 1))
    a = np.max(np.abs(rho[1:]), axis=1)
    Kmax = a.size
    if Kmax == 0:
        return 1, True
    inside = a < band
    # a window [K, K + max(w, K)] is clean when no lag in it is outside: check with a running
    # count of the lags outside the band
    out_cum = np.r_[0, np.cumsum(~inside)]
    for K in range(1, Kmax + 1):
        hi = min(Kmax, K + max(min_window, K))
        if out_cum[hi] - out_cum[K - 1] == 0:
            return K, True
    return Kmax, False


def psd_projection(mid: np.ndarray) -> tuple[np.ndarray, bool]:
    """Nearest positive semi-definite matrix of a symmetric middle matrix, on its diagonally
    scaled form (so the clipping does not depend on the parameters' units), and whether any
    eigenvalue was negative. Negative eigenvalues are raised to ``1e-6`` of the largest, not to
    zero: an exactly singular middle turns slightly indefinite again in rounding, and the
    estimator's own check would then report the white bound."""
    m = symmetric(mid)
    if not np.all(np.isfinite(m)):
        return m, False             # the caller's checks name what is not finite
    dg = np.diag(m)
    # a parameter the data do not inform has a zero row: unscaled (dividing by ~0 overflows)
    d = np.where(dg > 1e-300 * max(float(np.max(np.abs(dg), initial=0.0)), 1e-300),
                 np.sqrt(np.abs(dg)), 1.0)
    ev, V = np.linalg.eigh(m / np.outer(d, d))
    if ev.min(initial=0.0) >= 0:
        return m, False
    floor = 1e-6 * max(float(ev.max()), 1e-300)
    # only the negative ones: an exact zero (a parameter the data do not inform) stays zero
    return symmetric((V * np.where(ev < 0, floor, ev)) @ V.T * np.outer(d, d)), True


def per_channel(Gs: list[np.ndarray], chan: list[np.ndarray], ny: int) -> list[np.ndarray]:
    """Weighted sensitivities of each record on the pooled output channels (zero where absent)."""
    out = []
    for G, c in zip(Gs, chan, strict=True):
        if G.shape[1] == ny and np.array_equal(c, np.arange(ny)):
            out.append(G)
            continue
        Gf = np.zeros((G.shape[0], ny, G.shape[2]))
        Gf[:, c] = G
        out.append(Gf)
    return out


def time_covariances(Minv: np.ndarray, Gs: list[np.ndarray], resid: list[np.ndarray],
                     pooled: list[np.ndarray], chan: list[np.ndarray], *, kind: str,
                     max_lag: Any, at_floor: bool, sandwich: bool,
                     sensitivities: list[np.ndarray] | None = None
                     ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    r"""White, Morelli-Klein coloured and (with ``sandwich``) Newey-West covariances of a
    time-domain output-error estimate.

    Parameters
    ----------
    Minv
        The white bound :math:`M^{-1}` (every estimated parameter, nuisance included).
    Gs, resid, pooled, chan
        Per record: weighted sensitivities :math:`R^{-1}S_n` ``(N, n_y, P)``, residuals
        ``(N, n_y)``, residuals on the pooled channels and the record's channel indices.
    kind
        The covariance asked for (``"white"``, ``"coloured"``, ``"sandwich"``).
    max_lag
        ``"auto"`` (:func:`choose_lag`) or an integer.
    at_floor
        The residuals are at the noise floor (exact fit): only the white bound.
    sandwich
        Also compute the sandwich form.
    sensitivities
        Per record, the residuals' plain sensitivities ``(N, n_y, P)``: the autocovariance of
        the coloured form is then corrected for what the fit removed from the residuals
        (:func:`aeframe.inference.covariance.fitted_autocovariance_bias`, iterated to its fixed
        point), which matters when the record holds few correlation times of the residuals.

    Returns
    -------
    covs : dict
        ``{"white": ..., "coloured": ..., "sandwich": ...}`` (those computed).
    lag_info : dict
        The lag used and the rule that chose it.
    """
    covs: dict[str, np.ndarray] = {"white": Minv}
    if at_floor:
        return covs, {"max_lag": 0, "lag_rule": "exact fit (residuals at the noise floor)"}
    n_min = min(e.shape[0] for e in resid)
    n_total = sum(e.shape[0] for e in resid)
    Kmax = n_min - 1
    Cfull = robust.autocovariance(pooled, max(1, Kmax))
    var = np.maximum(np.diagonal(Cfull[0]), 1e-300)
    rho = np.diagonal(Cfull, axis1=1, axis2=2) / var
    lag_info: dict[str, Any]
    if max_lag == "auto":
        K, decayed = choose_lag(rho, n_total)
        lag_info = {"max_lag": int(K), "lag_decayed": decayed,
                    "lag_rule": "auto: autocorrelation inside +-3/sqrt(N) from K to 2K"}
    else:
        K = int(min(max_lag, Kmax))
        lag_info = {"max_lag": K, "lag_rule": "setting"}
    ny = pooled[0].shape[1]
    Gp = per_channel(Gs, chan, ny)
    C = Cfull[:K + 1]
    if sensitivities is not None:
        Sp, C0 = per_channel(sensitivities, chan, ny), C
        for _ in range(20):          # C = C0 + B(C): a contraction (B is a leverage fraction)
            C_new = C0 + robust.fitted_autocovariance_bias(Gp, Sp, Minv, C)
            done = np.max(np.abs(C_new[0] - C[0])) <= 1e-4 * np.max(np.abs(C_new[0]))
            C = C_new
            if done:
                break
        raw = np.diag(Minv @ sum(robust.coloured_middle(G, C0) for G in Gp) @ Minv)
    mid = sum(robust.coloured_middle(G, C) for G in Gp)
    if sensitivities is not None:
        # A flat truncation at a long lag is not positive semi-definite by construction, and the
        # correction can push a nearly singular (strongly correlated) middle just below zero:
        # it is projected onto the PSD cone (negative eigenvalues of the scaled middle set to 0;
        # the nearest PSD matrix, cf. Politis 2011). Falling back to the uncorrected middle
        # instead -- half of the C2 76-s turbulent fits -- threw the correction away exactly
        # where it was needed (Cm_alpha coverage 0.900 instead of 0.915, 200 replicates).
        mid, clipped = psd_projection(np.asarray(mid))
        with np.errstate(invalid="ignore", divide="ignore"):
            lag_info["fit_correction"] = float(np.nanmedian(np.sqrt(
                np.diag(Minv @ mid @ Minv) / raw)))
        if clipped:
            lag_info["fit_correction_psd"] = "negative eigenvalues of the middle set to zero"
    covs["coloured"] = symmetric(Minv @ mid @ Minv)
    if kind == "sandwich" or sandwich:
        # Newey-West needs K small against N (the scores sum to zero at the optimum): the
        # automatic lag is capped at N/20
        Kh = K if max_lag != "auto" else max(1, min(K, n_min // 20))
        lag_info["sandwich_lag"] = int(Kh)
        g = [np.einsum("nap,na->np", G, e) for G, e in zip(Gs, resid, strict=True)]
        B = sum(robust.hac_middle(gi, Kh) for gi in g)
        covs["sandwich"] = symmetric(Minv @ B @ Minv)
    return covs, lag_info


def time_whiteness(pooled: list[np.ndarray], names: list[str], lags: int | None,
                   covs: dict[str, np.ndarray], std_white: np.ndarray, k: int, kind_used: str
                   ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The residual whiteness check of a time-domain fit (records pooled): its statistics for
    ``info["whiteness"]`` and the adequacy checks (a failure's message names the outputs, the
    Ljung-Box p-values and the coloured/white std ratio)."""
    n_min = min(e.shape[0] for e in pooled)
    L = lags or max(1, min(20, n_min // 5))
    w = whiteness(pooled, L)
    bad = [j for j in range(len(names))
           if w["p_ljung_box"][j] < 0.01 or w["outside"][j] > w["allowed"]]
    info = {"tested": True, "lags": int(L), "band_95": float(w["band"]),
            "allowed_outside": w["allowed"],
            "outputs": {o: {"ljung_box_q": float(w["ljung_box"][j]),
                            "p_value": float(w["p_ljung_box"][j]),
                            "lags_outside": int(w["outside"][j]), "rho": w["rho"][:, j].tolist()}
                        for j, o in enumerate(names)},
            "white": not bad}
    message = ""
    if bad:
        desc = ", ".join(f"{names[j]} (Ljung-Box p = {w['p_ljung_box'][j]:.2g}, "
                         f"{int(w['outside'][j])} of {L} lags outside the 95 % band)" for j in bad)
        ratio = ""
        if "coloured" in covs and k:
            sc = np.sqrt(np.clip(np.diag(covs["coloured"])[:k], 0, None))
            with np.errstate(invalid="ignore"):     # inf/inf of unidentifiable parameters
                fac = np.nanmedian(sc / np.maximum(std_white[:k], 1e-300))
            ratio = f" (coloured/white std: {fac:.2g}x in the median)"
        tail = ("the reported std is colour-corrected" if kind_used != "white"
                else "use covariance='coloured' for honest bounds")
        message = (f"residuals are not white: {desc}. Unmodelled dynamics, turbulence or sensor "
                   f"dynamics: the white-residual Cramér-Rao bounds are too small{ratio}; {tail}")
    checks = [{"name": "whiteness:ljung_box", "channel": o,
               "statistic": float(w["ljung_box"][j]), "p_value": float(w["p_ljung_box"][j]),
               "threshold": 0.01, "failed": j in bad, "lags": int(L),
               "message": message if j in bad else ""} for j, o in enumerate(names)]
    return info, checks


def time_fit_metrics(y: list[np.ndarray], yhat: list[np.ndarray], chan: list[np.ndarray],
                     names: list[str]) -> dict[str, dict[str, float]]:
    """Per output: residual RMS, fit % (``1 - |e| / |y - mean(y)|``) and Theil's inequality
    coefficient, pooled over the records (``y``, ``yhat`` per record, ``chan`` their pooled
    channel indices)."""
    ny = len(names)
    e2, d2, y2, h2, n = (np.zeros(ny) for _ in range(5))
    for yr, yh, c in zip(y, yhat, chan, strict=True):
        e = yr - yh
        np.add.at(e2, c, np.sum(e**2, axis=0))
        np.add.at(d2, c, np.sum((yr - yr.mean(axis=0)) ** 2, axis=0))
        np.add.at(y2, c, np.sum(yr**2, axis=0))
        np.add.at(h2, c, np.sum(yh**2, axis=0))
        np.add.at(n, c, yr.shape[0])
    out = {}
    for j, o in enumerate(names):
        rms = math.sqrt(e2[j] / n[j])
        out[o] = {"rms": rms,
                  "fit_percent": 100.0 * (1.0 - math.sqrt(e2[j] / d2[j])) if d2[j] > 0
                  else float("nan"),
                  "theil": rms / (math.sqrt(y2[j] / n[j]) + math.sqrt(h2[j] / n[j]))
                  if y2[j] + h2[j] > 0 else float("nan")}
    return out


def point_result(model: Model | NonlinearModel, estimator: str, theta: np.ndarray, covariance: np.ndarray,
                 **fields: Any) -> EstimationResult:
    """An :class:`~aeframe.core.result.EstimationResult` of ``model``'s free parameters: model
    name, parameter names and units filled in; ``fields`` are the result's other fields. A white
    Cramér-Rao bound an estimator computed on the way (mcmc's start,
    :func:`aeframe.estimation.posterior.estimate_start`) and left as
    ``info["covariance_crb"]`` becomes the result's ``covariance_crb`` (issue 20: every result
    carries the white bound where one was computed)."""
    names = list(model.free_names)
    info = fields.get("info")
    if isinstance(info, dict) and "covariance_crb" in info:
        crb = np.array(info.pop("covariance_crb"), dtype=float)
        if fields.get("covariance_crb") is None and crb.shape == (len(names),) * 2:
            fields["covariance_crb"] = crb
    units = model.parameters.units
    return EstimationResult(model_name=model.name or type(model).__name__,
                            estimator_name=estimator, parameter_names=names, theta=theta,
                            covariance=covariance, units={n: units[n] for n in names}, **fields)
