r"""``eq-error``: equation-error (least-squares regression) estimation, SIDPAC ``lesq``-style.

The standard method for start values and quick looks: no simulation, one linear solve. The
model's own equations, read from its public state space and Jacobian,

.. math::

    \dot x = A(\theta)\,x + B(\theta)\,u, \qquad y_o = C_o(\theta)\,x + D_o(\theta)\,u,

are regressed on the record: the states :math:`x` from the output channels that measure them,
:math:`\dot x` by smoothed differentiation, the other outputs :math:`y_o` (``a_z``, ``q_dot``) as
algebraic rows. For the short-period models the ``alpha`` row identifies the Cz derivatives, the
``q`` row the Cm derivatives, the ``a_z`` row the Cz derivatives again (no differentiation).
Parameters that enter several rows are fitted jointly, each row weighted by its residual variance
(re-estimated until it settles; Gauss-Newton for models not affine in their parameters).

Differentiation (:func:`filter_taps`): a Savitzky-Golay derivative filter on the states, and on
every regressor the smoother that makes that derivative *exact* for the sampled equations, so the
smoothing removes noise from the regressors without a residual of its own at the input's steps.

Bounds (:func:`coloured_meat`): the ordinary least-squares bound :math:`A^{-1}`,
:math:`A = \sum_i J_i^T W J_i` (``info["std_crb"]``), and the bound corrected for coloured
residuals (Morelli & Klein, SIDPAC's ``r_colores``), the one reported. Smoothing colours the
residuals by construction, so the white bound is wrong in both directions (2.6x too small for
the Cz derivatives, 4x too large for Cm_alpha on the C2 test record).

Known bias: noise in the regressors (errors in variables) biases the derivatives multiplying
them towards zero by about the ratio of the regressor's in-band noise variance to its variance
(on C2: 1.6x that ratio; others through correlation); ``info["regressor_noise_ratio"]`` gives it
per channel and the result is flagged above ``eiv_limit``. Output error (td-mle) has no such bias.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import lsq_linear
from scipy.signal import savgol_coeffs

from aeframe.core.data import TimeSeriesData
from aeframe.core.errors import InputError
from aeframe.core.estimator import Estimator, require_free, require_model
from aeframe.core.model import Model
from aeframe.core.result import EstimationResult
from aeframe.inference.covariance import smoothed_frequency_meat
from aeframe.inference.diagnostics import adequacy


class StatesNotMeasuredError(InputError):
    """The model has a state that no recorded output measures: equation error needs them all."""


def _setting(name: str) -> str:
    return f"estimators.eq-error.settings.{name}"


class EquationError(Estimator):
    """Equation-error (least-squares regression) estimator for models whose states are measured.

    Parameters
    ----------
    window
        Savitzky-Golay window in samples (odd, > ``polyorder + 1``), or ``"auto"``: the smoother's
        -3 dB frequency (Schafer's rule) at twice the top of the excited band, at most 40 % of
        Nyquist.
    polyorder
        Degree of the local polynomial.
    outputs
        Also regress the algebraic output equations (outputs that are not a state, e.g. ``a_z``).
    covariance
        ``"coloured"`` (the Morelli-Klein colour-corrected bound) or ``"white"`` (the ordinary
        least-squares bound, which ignores the smoother's colouring).
    half_width
        Frequency bins averaged on each side when the residual spectrum of the colour
        correction is estimated (see :func:`coloured_meat`).
    max_iter, tol
        Gauss-Newton iterations (one suffices for a model affine in its parameters; the equation
        weights are re-estimated until they settle) and relative step tolerance.
    eiv_limit
        Flag the result when a regressor's in-band noise variance exceeds this fraction of its
        variance (the estimates are then biased towards zero by about that fraction).
    """

    accepts = ("TimeSeriesData",)

    def __init__(self, window: Any = "auto", polyorder: int = 3, outputs: bool = True,
                 covariance: str = "coloured", half_width: int = 5, max_iter: int = 20,
                 tol: float = 1e-10, eiv_limit: float = 0.02) -> None:
        self.window = window
        self.polyorder = polyorder
        self.outputs = outputs
        self.covariance = covariance
        self.half_width = half_width
        self.max_iter = max_iter
        self.tol = tol
        self.eiv_limit = eiv_limit

    def check_settings(self) -> None:
        def integer(v: Any, low: int) -> bool:
            return bool(isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= low)

        if not integer(self.polyorder, 1):
            raise InputError(f"polyorder must be an integer >= 1, got {self.polyorder!r}",
                             field=_setting("polyorder"), fix="e.g. polyorder=3")
        if self.window != "auto" and not (integer(self.window, self.polyorder + 2)
                                          and self.window % 2 == 1):
            raise InputError(f"window must be 'auto' or an odd number of samples > polyorder + 1, "
                             f"got {self.window!r}", field=_setting("window"), fix="e.g. window=11")
        if self.covariance not in ("coloured", "white"):
            raise InputError(f"unknown covariance {self.covariance!r}",
                             field=_setting("covariance"), fix="use 'coloured' or 'white'")
        if not integer(self.half_width, 1):
            raise InputError(f"half_width must be an integer >= 1, got {self.half_width!r}",
                             field=_setting("half_width"), fix="e.g. half_width=5")
        if not isinstance(self.outputs, bool):
            raise InputError(f"outputs must be true or false, got {self.outputs!r}",
                             field=_setting("outputs"), fix="outputs=True")
        if not integer(self.max_iter, 1):
            raise InputError(f"max_iter must be an integer >= 1, got {self.max_iter!r}",
                             field=_setting("max_iter"), fix="e.g. max_iter=20")
        for name in ("tol", "eiv_limit"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v < np.inf:
                raise InputError(f"{name} must be a positive number, got {v!r}",
                                 field=_setting(name), fix=f"e.g. {name}=1e-10")

    def start_values(self, model: Model, data: TimeSeriesData) -> dict[str, float]:
        """Equation-error estimates as ``{free parameter: value}``: start values for output
        error (``td-mle``) in the model's free-parameter order."""
        return self.fit(model, data).estimates

    def fit(self, model: Model, data: Any) -> EstimationResult:
        self.check_settings()
        model = require_free(require_model(model, "eq-error"), "eq-error")
        problem = regression_problem(model, data, self.window, self.polyorder, self.outputs)
        lo, hi = model.parameters.bounds
        theta, W, it, converged = _solve(problem, model.theta0, (lo, hi), self.max_iter, self.tol)
        e, J = problem.residual(theta)
        Jw = J * W[None, :, None]
        A = np.einsum("npk,npl->kl", J, Jw)
        Ainv = np.linalg.pinv(0.5 * (A + A.T), rcond=1e-12, hermitian=True)
        coloured = Ainv @ coloured_meat(Jw, e, int(self.half_width)) @ Ainv    # symmetric
        cov = coloured if self.covariance == "coloured" else Ainv
        names = model.free_names
        ratio = problem.noise_ratio
        checks = [{"name": "errors_in_variables", "channel": ch, "statistic": r, "p_value": np.nan,
                   "threshold": self.eiv_limit, "failed": bool(r > self.eiv_limit),
                   "message": "" if r <= self.eiv_limit else
                   f"regressor {ch} carries in-band noise {r:.1%} of its variance: errors in "
                   f"variables bias the estimates (its own derivatives towards zero by about "
                   f"that fraction or more, the others through correlation); use td-mle"}
                  for ch, r in ratio.items()]
        std_white = np.sqrt(np.clip(np.diag(Ainv), 0, None))
        notes = [f"{names[i]} ended on its bound {theta[i]:g}; its std is then not a bound (fix "
                 "it, widen its bounds, or use a richer record)"
                 for i in np.flatnonzero(np.isclose(theta, lo) | np.isclose(theta, hi))]
        info = {"equations": problem.equations, "window": problem.window,
                "polyorder": int(self.polyorder), "cutoff_hz": problem.cutoff_hz,
                "n_samples": int(e.shape[0]), "half_width": int(self.half_width),
                "noise_variance": dict(zip(problem.equations, (1.0 / W).tolist(), strict=True)),
                "covariance_kind": "coloured" if self.covariance == "coloured" else "white",
                "std_crb": dict(zip(names, std_white.tolist(), strict=True)),
                "regressor_noise_ratio": ratio, "method": "equation error (Savitzky-Golay)"}
        result = EstimationResult(
            model_name=model.name or type(model).__name__, estimator_name=self.name or "eq-error",
            parameter_names=list(names), theta=theta.copy(), covariance=cov,
            units={n: model.parameters.units[n] for n in names},
            cost=float(0.5 * np.sum(e * e * W)), residuals=e, converged=converged,
            n_iterations=it, message="converged" if converged else "max_iter reached",
            warnings=notes, info=info, covariance_crb=Ainv if self.covariance == "coloured" else None,
            covariance_kind="coloured" if self.covariance == "coloured" else "crb")
        # smoothed-equation residuals are coloured by construction: no whiteness test on them
        adequacy(result, estimator_checks=checks, test_residuals=False, stacklevel=3)
        return result


class RegressionProblem:
    """The stacked equations of one record: ``z_i = F(theta) w_i + e_i`` per sample ``i``.

    ``z`` (N, p) holds the differentiated states and the smoothed algebraic outputs, ``w`` (N,
    n + m) the smoothed states and inputs (``w_state`` for the state rows, ``w_out`` for the
    output rows: they differ in how the inputs are integrated); ``F = [[A, B], [C_o, D_o]]`` is
    read from the model's public state space (and its Jacobian) at any ``theta``.
    """

    def __init__(self, model: Model, z: np.ndarray, w_state: np.ndarray, w_out: np.ndarray,
                 out_rows: list[int], equations: list[str], window: int, cutoff_hz: float,
                 noise: dict[str, tuple[float, float]]) -> None:
        self.model, self.z, self.out_rows = model, z, out_rows
        self.w_state, self.w_out, self.n_states = w_state, w_out, model.statespace().A.shape[0]
        self.equations, self.window, self.cutoff_hz = equations, window, cutoff_hz
        #: in-band noise variance / variance of each smoothed regressor (errors in variables)
        self.noise_ratio = {ch: float(v / s) if s > 0 else 0.0 for ch, (v, s) in noise.items()}

    def matrices(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``F`` (p, n + m) and ``dF/dtheta`` (k, p, n + m) at ``theta``."""
        ss = self.model.statespace(theta)
        dA, dB, dC, dD = self.model.statespace_jacobian(theta)
        r = self.out_rows
        F = np.block([[np.real(ss.A), np.real(ss.B)], [np.real(ss.C)[r], np.real(ss.D)[r]]])
        dF = np.concatenate([np.concatenate([dA, dB], axis=2),
                             np.concatenate([dC[:, r], dD[:, r]], axis=2)], axis=1)
        return F.astype(float), dF.astype(float)

    def residual(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals ``e`` (N, p) and their Jacobian ``J`` (N, p, k)."""
        F, dF = self.matrices(theta)
        ns = self.n_states
        pred = np.column_stack([self.w_state @ F[:ns].T, self.w_out @ F[ns:].T])
        J = np.concatenate([np.einsum("kpq,nq->npk", dF[:, :ns], self.w_state),
                            np.einsum("kpq,nq->npk", dF[:, ns:], self.w_out)], axis=1)
        return self.z - pred, -J


def regression_problem(model: Model, data: Any, window: Any = "auto", polyorder: int = 3,
                       outputs: bool = True) -> RegressionProblem:
    """The equation-error regression of ``model`` on the record ``data``.

    Raises
    ------
    StatesNotMeasuredError
        A state no recorded output measures (a channel whose output equation is exactly that
        state, independent of the free parameters).
    InputError
        Not a time record, input delays, or free parameters that enter no equation.
    """
    if not isinstance(data, TimeSeriesData):
        raise InputError(f"eq-error fits one time record (TimeSeriesData), got "
                         f"{type(data).__name__}", field="data",
                         fix="load a simulated-time or flight-file record")
    src = str(data.metadata.get("source", "time-series data"))
    if np.any(np.asarray(model.input_delays()) != 0) or \
            set(model.delay_parameters().values()) & set(model.free_names):
        raise InputError("eq-error regresses on the recorded inputs and takes no input delay",
                         source=src, field="model", fix="fix the delays at 0, or use td-mle")
    ss = model.statespace()
    dA, dB, dC, dD = model.statespace_jacobian()
    C, D = np.real(ss.C), np.real(ss.D)
    state_out: list[int] = []
    for i, s in enumerate(ss.state_names):
        rows = [o for o, name in enumerate(ss.output_names)
                if name in data.output_names and np.allclose(C[o], np.eye(C.shape[1])[i])
                and not np.any(D[o]) and not np.any(dC[:, o]) and not np.any(dD[:, o])]
        if not rows:
            raise StatesNotMeasuredError(
                f"state '{s}' of model '{model.name}' is measured by no recorded output (the "
                f"record has {data.output_names}; equation error regresses on measured states)",
                source=src, field="model",
                fix="use a model whose states are all recorded (e.g. rigid), or td-mle")
        state_out.append(rows[0])
    out_rows = [o for o, name in enumerate(ss.output_names) if outputs and
                name in data.output_names and o not in state_out]
    rec = data.with_model_inputs(ss.input_names, model.constant_inputs)
    y = {n: rec.outputs[:, j] for j, n in enumerate(rec.output_names)}
    X = np.column_stack([y[ss.output_names[o]] for o in state_out])
    Yo = np.column_stack([y[ss.output_names[o]] for o in out_rows]) if out_rows else \
        np.zeros((X.shape[0], 0))
    n = X.shape[0]
    win, cutoff = _window(window, polyorder, rec.dt, data.metadata.get("band"), n)
    taps = filter_taps(win, polyorder, rec.dt)
    hold = {"zoh-mid": "held", "zoh": "zoh"}.get(str(data.metadata.get("input_hold")), "state")

    def conv(a: np.ndarray, kind: str) -> np.ndarray:
        return np.stack([np.convolve(c, taps[kind], mode="valid") for c in a.T], axis=1) \
            if a.shape[1] else np.zeros((n - win - 1, 0))

    Xr, Ur = conv(X, "state"), conv(rec.inputs, "state")
    z = np.column_stack([conv(X, "d"), conv(Yo, "state")])
    w_state = np.column_stack([Xr, conv(rec.inputs, hold)])     # inputs integrated as held
    w_out = np.column_stack([Xr, Ur])
    equations = [f"d({s})/dt" for s in ss.state_names] + [ss.output_names[o] for o in out_rows]
    noise = _regressor_noise(data, [ss.output_names[o] for o in state_out], X, taps["state"], Xr)
    problem = RegressionProblem(model, z, w_state, w_out, out_rows, equations, win, cutoff,
                                noise)
    _, dF = problem.matrices(model.theta0)
    unused = [p for p, d in zip(model.free_names, dF, strict=True) if not np.any(d)]
    if unused:
        raise InputError(f"free parameter(s) {unused} enter none of the regressed equations "
                         f"{equations}", source=src, field="model.free",
                         fix="fix them (model option fixed=[...]) or estimate them with td-mle")
    return problem


def _window(window: Any, polyorder: int, dt: float, band: Any, n: int) -> tuple[int, float]:
    """The smoother's window (odd samples) and its -3 dB frequency in Hz (Schafer 2011:
    ``f_c / f_Nyquist ~ (p + 1) / (3.2 M - 4.6)`` for half-width ``M``)."""
    nyq = 0.5 / dt
    if window == "auto":
        target = 0.4 * nyq
        if band is not None:
            target = min(target, 2.0 * float(band[1]) / (2 * np.pi))
        M = int(np.ceil(((polyorder + 1) / (target / nyq) + 4.6) / 3.2))
        window = 2 * max(M, (polyorder + 2) // 2) + 1
    window = int(window)
    if window >= n // 4:
        raise InputError(f"the smoothing window ({window} samples) is too long for a record of "
                         f"{n} samples", field=_setting("window"),
                         fix="give a shorter window= or a longer record")
    M = window // 2
    cutoff = min(1.0, (polyorder + 1) / max(3.2 * M - 4.6, 1e-9)) * nyq
    return window, float(cutoff)


def filter_taps(window: int, polyorder: int, dt: float) -> dict[str, np.ndarray]:
    r"""The differentiator and the smoothers that make it exact, as convolution taps (all of
    length ``window + 2``, centred).

    ``"d"`` is the Savitzky-Golay derivative filter. Because its taps sum to zero,
    :math:`\sum_i d_i\,x(t - i\Delta t) = \int \Phi(s)\,\dot x(t - s)\,ds` *exactly*, with
    :math:`\Phi` piecewise constant (:math:`\Phi_j = -\sum_{i>j} d_i` between lags *j* and
    *j + 1*), so ``d * x = A (Phi * x) + B (Phi * u)`` holds for the record as the ODE does
    (another smoother would leave a residual at each kink of the states, each input step).
    The smoothers apply :math:`\Phi` to sampled signals:

    ``"state"``
        The four-point (cubic) rule :math:`\frac{\Delta t}{24}(-x_{j-1} + 13x_j + 13x_{j+1} -
        x_{j+2})`: fourth order (the trapezoid's error is 1 % of Cm_q at 10 Hz).
    ``"held"``
        The trapezoid rule: exact for an input held constant between sample midpoints
        (``input_hold = "zoh-mid"``, the simulated records).
    ``"zoh"``
        For inputs that change at the samples (``input_hold = "zoh"``).

    The output rows use ``"state"`` on every signal (a pointwise identity stays one).
    """
    d = savgol_coeffs(window, polyorder, deriv=1, delta=dt, use="conv")
    phi = -np.cumsum(d[::-1])[::-1][1:]                         # Phi_j, j = 0 .. window - 2
    taps = {k: np.zeros(window + 2) for k in ("d", "state", "held", "zoh")}
    taps["d"][1:-1] = d
    for j, f in enumerate(phi):                                  # lag i has index i + 1
        taps["held"][j + 1:j + 3] += 0.5 * dt * f
        taps["zoh"][j + 2] += dt * f
        taps["state"][j:j + 4] += dt / 24.0 * f * np.array([-1.0, 13.0, 13.0, -1.0])
    return taps


def _regressor_noise(data: TimeSeriesData, names: list[str], X: np.ndarray, r: np.ndarray,
                     Xr: np.ndarray) -> dict[str, tuple[float, float]]:
    """``{channel: (in-band noise variance, smoothed variance)}``: the white-noise level from the
    record's ``noise_std`` or, unknown, from the out-of-band part ``x - r * x`` (signal assumed
    inside the smoother's band)."""
    win = r.size
    gain_in = float(np.sum(r**2))
    gain_out = float(np.sum((np.eye(win)[win // 2] - r) ** 2))
    known = None if data.noise_std is None else np.broadcast_to(
        np.asarray(data.noise_std, dtype=float), (len(data.output_names),))
    h = win // 2
    out = {}
    for j, ch in enumerate(names):
        if known is not None and known[data.output_names.index(ch)] > 0:
            s2 = float(known[data.output_names.index(ch)]) ** 2
        else:
            hp = X[h:X.shape[0] - h, j] - Xr[:, j]
            s2 = float(np.mean(hp**2)) / gain_out
        out[ch] = (s2 * gain_in, float(np.var(Xr[:, j])))
    return out


def _solve(problem: RegressionProblem, theta0: np.ndarray, bounds: tuple[np.ndarray, np.ndarray],
           max_iter: int, tol: float) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Bounded Gauss-Newton (each step a bounded-variable least-squares solve, the model's
    parameter bounds) with the equation weights re-estimated (``W_j = 1/var(e_j)``) each step."""
    lo, hi = bounds
    theta = np.clip(np.asarray(theta0, dtype=float), lo, hi)
    W = 1.0 / np.maximum(np.var(problem.z, axis=0), 1e-300)
    floor = 1e-24 * np.maximum(np.sum(problem.z**2, axis=0), 1e-300)   # exact fits settle too
    for it in range(1, max_iter + 1):
        e, J = problem.residual(theta)
        sw = np.sqrt(W)[None, :]
        step = lsq_linear((J * sw[..., None]).reshape(-1, J.shape[2]), -(e * sw).ravel(),
                          bounds=(lo - theta, hi - theta)).x
        theta = np.clip(theta + step, lo, hi)
        e, J = problem.residual(theta)
        k_eq = np.count_nonzero(np.any(J != 0, axis=0), axis=1)        # parameters per row
        W_new = (e.shape[0] - k_eq) / np.maximum(np.sum(e * e, axis=0), floor)
        settled = np.max(np.abs(W_new / W - 1.0)) < 1e-6
        W = W_new
        if np.all(np.abs(step) <= tol * np.maximum(np.abs(theta), 1e-12)) and settled:
            return theta, W, it, True
    return theta, W, max_iter, False


def coloured_meat(Jw: np.ndarray, e: np.ndarray, half_width: int) -> np.ndarray:
    r"""Morelli & Klein's middle matrix :math:`\sum_{i,j} G_i^T \hat C(i-j) G_j`, ``G = W J``,
    evaluated in the frequency domain: :math:`\frac{1}{N^2}\sum_f \hat G_f^H \hat S_f \hat G_f`
    with the residual cross-spectrum :math:`\hat S_f` smoothed over ``half_width`` bins on each
    side (:func:`aeframe.inference.covariance.smoothed_frequency_meat`). Positive
    semi-definite with no lag to choose: the lag-domain sum with a truncated sample
    autocovariance goes negative here, because differentiated noise is strongly negatively
    correlated from lag to lag. ``Jw`` (N, p, k), ``e`` (N, p).
    """
    n = e.shape[0]
    G = np.fft.rfft(Jw, axis=0) / n
    G[0] /= np.sqrt(2.0)                  # DC (and Nyquist) appear once in the two-sided sum
    if n % 2 == 0:
        G[-1] /= np.sqrt(2.0)
    E = np.fft.rfft(e, axis=0)
    return smoothed_frequency_meat(G[:, :, None, :], E[:, :, None], half_width)

