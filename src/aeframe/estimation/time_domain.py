r"""The time-domain output-error residual problem: records, simulation, exact sensitivities, noise.

What ``td-mle`` minimizes and the time-domain likelihood (:mod:`aeframe.estimation.likelihood`)
evaluates, once. A model's continuous state space is sampled exactly for each record's input
hold (:mod:`aeframe.lti.discrete`) and simulated:

.. math::

    x_{n+1} = \Phi(\theta) x_n + \Gamma_0(\theta) u_{n-k} + \Gamma_1(\theta) u_{n-k-1},\qquad
    \hat y_n = C(\theta) x_n + D(\theta) u_n + b,\qquad x_0 = x_{0,r},

with one initial state :math:`x_{0,r}` and output bias :math:`b_r` per record *r* (nuisance
parameters, appended to :math:`\theta` in the vector :math:`\varphi`), residual
:math:`v_n = y_n - \hat y_n` and a diagonal noise covariance :math:`R` common to the records
(per output channel), floored at ``floor`` times the channel's mean square.

* :func:`time_records` turns records into :class:`TimeRecord` (channels matched to the model,
  inputs in the model's order, which initial states and biases are free);
* :class:`TimeProblem` simulates (:meth:`~TimeProblem.simulate`, one set with the exact
  Jacobian :math:`\partial\hat y/\partial\varphi`; :meth:`~TimeProblem.simulate_batch`, many sets
  without), forms the normal equations and re-estimates :math:`R` (relaxation): a
  :class:`~aeframe.estimation.optimizer.ResidualProblem`.

Delays: a model parameter named ``delay_<input>`` (seconds) delays that input exactly
(fractional-sample split of the ZOH interval); free, it is estimated with its exact sensitivity.
A model whose own ``A, B, C, D`` depend on such a parameter implements the delay itself and is
left alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.data import TimeSeriesData, check_channels_used, check_excited
from ..core.errors import DataError, InputError, ParameterError
from ..core.model import Model
from ..lti import discrete
from .results import symmetric

__all__ = ["DELAY_PREFIX", "TimePoint", "TimeProblem", "TimeRecord", "is_simulated",
           "known_trim_start", "selection", "time_records"]

#: a delay parameter of input ``u`` is named ``delay_u`` (seconds; positive: the input acts later)
DELAY_PREFIX = "delay_"


@dataclass
class TimeRecord:
    """One record as a residual problem sees it."""

    data: TimeSeriesData
    y: np.ndarray              # (N, ny) measured outputs
    u: np.ndarray              # (N, m) inputs in the model's order
    out_idx: np.ndarray        # model output of each data column
    dt: float
    hold: str                  # "zoh" | "zoh-mid"
    x0_free: np.ndarray        # (n,) bool
    bias_free: np.ndarray      # (ny,) bool
    x0_value: np.ndarray       # (n,) initial state (start value, or fixed value)
    simulated: bool
    source: str

    @property
    def n_nuisance(self) -> int:
        return int(self.x0_free.sum() + self.bias_free.sum())


def is_simulated(data: TimeSeriesData) -> bool:
    """A record made by a simulation (it knows it carries no sensor bias) rather than recorded."""
    meta = data.metadata
    return str(meta.get("source", "")).startswith("simulated") or "true_values" in meta


def known_trim_start(data: TimeSeriesData, n: int) -> np.ndarray | None:
    """The initial state a record declares (``metadata["initial_state"]``: ``"trim"`` or a
    vector), or, for simulated records, a trim start seen in their ``true_states``; else None."""
    meta = data.metadata
    x0 = meta.get("initial_state")
    if isinstance(x0, str):
        return np.zeros(n) if x0 == "trim" else None
    if x0 is not None:
        arr = np.asarray(x0, dtype=float).ravel()
        return arr if arr.size == n else None
    if is_simulated(data) and meta.get("true_states") is not None:
        xs = np.asarray(meta["true_states"], dtype=float)
        if xs.ndim == 2 and xs.shape[1] == n and np.all(xs[0] == 0.0):
            return np.zeros(n)
    return None


def selection(spec: Any, names: list[str], auto: bool, field: str) -> np.ndarray:
    """A bool mask over ``names`` from ``True``/``False``/``"auto"``/a list of names."""
    what = field.rpartition(".")[2]
    if isinstance(spec, str) and spec == "auto":
        return np.full(len(names), auto)
    if isinstance(spec, bool | np.bool_):
        return np.full(len(names), bool(spec))
    if isinstance(spec, str) or not isinstance(spec, Sequence):
        raise InputError(f"{what} must be 'auto', True, False or a list of names, got {spec!r}",
                         field=field, fix=f"e.g. {what}=True or {what}={names[:2]}")
    bad = [s for s in spec if s not in names]
    if bad:
        raise InputError(f"{what} names unknown {bad}", field=field, fix=f"choose from {names}")
    return np.array([n in spec for n in names])


def time_records(model: Model, data: Any, state_names: list[str], *, hold: str = "auto",
                 estimate_x0: Any = "auto", estimate_bias: Any = "auto", prefix: str = "td-mle"
                 ) -> list[TimeRecord]:
    """The records of ``data`` (one :class:`~aeframe.core.data.TimeSeriesData` or a list) matched
    to ``model``.

    The model's constant inputs (offsets, biases: columns of ones), measured-variable inputs
    recorded as output channels (V, theta) and dynamic-pressure products come from the record as
    the other estimators take them (a named error when missing); a recorded channel the model
    does not know is an error, never dropped silently. ``hold="auto"`` reads the record's
    ``metadata["input_hold"]`` (``"zoh"`` as recorded, else the mid-interval hold). Initial
    states are free unless the record declares them (``"auto"``), biases free on recorded data
    only. ``prefix`` names the settings in errors (``td-mle.estimate_x0``).
    """
    items = list(data) if isinstance(data, list | tuple) else [data]
    if not items:
        raise DataError("no records given", field="data", fix="pass a TimeSeriesData or a list")
    n = len(state_names)
    recs = []
    for i, d in enumerate(items):
        where = f"data[{i}]" if len(items) > 1 else "data"
        if not isinstance(d, TimeSeriesData):
            raise DataError(f"{where} is {type(d).__name__}; {prefix} needs time histories",
                            field="data", fix="load data with simulated-time or flight-file")
        src = str(d.metadata.get("source", where))
        check_excited(d)            # a record in which nothing varies: refused, as fd-mle
        constant = list(getattr(model, "constant_inputs", []) or [])
        d = d.with_model_inputs(model.input_names, constant)
        outs = [o for o in d.output_names if o in model.output_names]
        if not outs:
            raise DataError(f"the record's outputs {d.output_names} share none with the model's "
                            f"{model.output_names}", source=src, field="output_names",
                            fix="name the channels as the model does")
        check_channels_used(d.output_names, model.output_names, model.input_names, src,
                            fix="rename them to the model's names, map only the channels to fit, "
                                "or select them on purpose with data.select_outputs([...])")
        yi = [d.output_names.index(o) for o in outs]
        ui = [d.input_names.index(u) for u in model.input_names]
        h = hold if hold != "auto" else ("zoh" if d.metadata.get("input_hold") == "zoh"
                                         else "zoh-mid")
        sim = is_simulated(d)
        known = known_trim_start(d, n)
        x0_free = selection(estimate_x0, state_names, known is None, f"{prefix}.estimate_x0")
        bias_free = selection(estimate_bias, outs, not sim, f"{prefix}.estimate_bias")
        recs.append(TimeRecord(d, d.outputs[:, yi], d.inputs[:, ui],
                               np.array([model.output_names.index(o) for o in outs]), d.dt, h,
                               x0_free, bias_free, np.zeros(n) if known is None else known.copy(),
                               sim, src))
    return recs


@dataclass
class TimePoint:
    """Per record: the simulated outputs ``(N, ny)`` and (or ``None``) their Jacobian
    ``(N, ny, P)`` at one parameter vector :math:`\\varphi`."""

    sims: list[tuple[np.ndarray, np.ndarray | None]]

    def jacobians(self) -> list[np.ndarray]:
        """The Jacobian of every record (the point must have been simulated with them)."""
        out = [J for _, J in self.sims]
        if any(J is None for J in out):
            raise ValueError("this point was simulated without sensitivities")
        return [J for J in out if J is not None]


class TimeProblem:
    r"""Weighted least squares of time records with initial states, biases and delays.

    Parameters
    ----------
    model
        Any :class:`~aeframe.core.model.Model`.
    records
        From :func:`time_records`.
    noise
        ``"estimate"`` (relaxation) or ``"known"`` (the records' ``noise_std``).
    floor
        Relative floor on each channel's residual variance.
    prefix
        The estimator's name for errors.

    Attributes
    ----------
    names, k
        The model's free parameters (the first ``k`` entries of :math:`\varphi`).
    P, offsets
        Length of :math:`\varphi`; where each record's nuisance parameters start.
    phi0, lower, upper
        Start (model values, records' initial states) and bounds (nuisance unbounded).
    channels, chan
        The pooled output channels; each record's channel indices into them.
    R
        The current noise variance per channel.
    """

    def __init__(self, model: Model, records: list[TimeRecord], noise: str = "estimate",
                 floor: float = 1e-12, prefix: str = "td-mle") -> None:
        self.model, self.recs, self.noise = model, records, noise
        self.names = list(model.free_names)
        k = self.k = len(self.names)
        m = len(model.input_names)
        lo, hi = model.parameters.bounds
        theta0 = np.clip(np.asarray(model.theta0, dtype=float), lo, hi)
        self._delays(theta0)
        recs = records
        self.channels = sorted({model.output_names[i] for r in recs for i in r.out_idx},
                               key=model.output_names.index)
        self.chan = [np.array([self.channels.index(model.output_names[i]) for i in r.out_idx])
                     for r in recs]
        ny = len(self.channels)
        msq, self.cnt = np.zeros(ny), np.zeros(ny)
        for r, c in zip(recs, self.chan, strict=True):
            np.add.at(msq, c, np.sum(r.y**2, axis=0))
            np.add.at(self.cnt, c, r.y.shape[0])
        self.r_floor = np.maximum(floor * msq / self.cnt, 1e-300)
        self.known_r = self._known_noise(prefix) if noise == "known" else None
        self.offsets, pos = [], k
        for r in recs:
            self.offsets.append(pos)
            pos += r.n_nuisance
        P = self.P = pos
        if P == 0:      # else the normal equations fail on an empty Jacobian, deep inside numpy
            raise ParameterError(f"{prefix}: nothing to estimate: the model has no free parameters"
                                 " and no initial state or output bias is estimated",
                                 source=model.name or type(model).__name__, field="free",
                                 fix="free some parameters (e.g. -o \"free=['Cm_alpha']\"), or "
                                     "compare fixed values with a record by aeframe validate")
        self.phi0 = np.zeros(P)
        self.phi0[:k] = theta0
        for r, o in zip(recs, self.offsets, strict=True):
            self.phi0[o:o + r.x0_free.sum()] = r.x0_value[r.x0_free]
        self.lower, self.upper = np.full(P, -np.inf), np.full(P, np.inf)
        self.lower[:k], self.upper[:k] = lo, hi
        self.groups: dict[tuple[float, str], list[int]] = {}
        for i, r in enumerate(recs):
            self.groups.setdefault((round(r.dt, 12), r.hold), []).append(i)
        self._held: list[dict] = [{} for _ in recs]
        self.R = np.ones(ny) if self.known_r is None else self.known_r
        self.noise_history: list[list[float]] = []
        self._m = m

    # -- set-up ----------------------------------------------------------------------------
    def _delays(self, theta0: np.ndarray) -> None:
        """Which inputs are delayed by a free (``delay_free``: input -> parameter index) or a
        fixed parameter (``delay_fixed``), unless the model's matrices use the parameter."""
        model, names = self.model, self.names
        jac0 = model.statespace_jacobian(theta0) if self.k else None
        self.delay_free: dict[int, int] = {}
        self.delay_fixed = np.zeros(len(model.input_names))
        for j, inp in enumerate(model.input_names):
            pname = DELAY_PREFIX + inp
            if pname not in model.parameters:
                continue
            if pname in names:
                i = names.index(pname)
                assert jac0 is not None           # a free parameter: k > 0
                if any(np.any(d[i] != 0) for d in jac0):
                    continue                      # the model implements this delay itself
                self.delay_free[j] = i
            else:
                self.delay_fixed[j] = float(model.parameters[pname].value)
        self.any_delay = bool(self.delay_free) or bool(np.any(self.delay_fixed != 0))

    def _known_noise(self, prefix: str) -> np.ndarray:
        known = np.zeros(len(self.channels))
        for r, c in zip(self.recs, self.chan, strict=True):
            if r.data.noise_std is None:
                raise InputError("noise='known' but a record carries no noise_std",
                                 source=r.source, field=f"{prefix}.noise",
                                 fix="use noise='estimate' or give noise_std with the data")
            std = np.broadcast_to(np.asarray(r.data.noise_std, dtype=float),
                                  (len(r.data.output_names),))
            known[c] = [std[r.data.output_names.index(self.model.output_names[i])] ** 2
                        for i in r.out_idx]
        return np.maximum(known, self.r_floor)

    def nuisance_names(self) -> list[str]:
        """Names of the entries of :math:`\\varphi` after the model's (``x0[alpha]``,
        ``bias[q]``; with ``[i]`` per record when there are several)."""
        ss = self.model.statespace()
        states = list(ss.state_names) or [f"x{i}" for i in range(ss.A.shape[0])]
        out: list[str] = []
        for i_r, r in enumerate(self.recs):
            tag = f"[{i_r}]" if len(self.recs) > 1 else ""
            out += [f"x0[{s}]{tag}" for s, f in zip(states, r.x0_free, strict=True) if f]
            out += [f"bias[{self.model.output_names[i]}]{tag}"
                    for i, f in zip(r.out_idx, r.bias_free, strict=True) if f]
        return out

    # -- simulation --------------------------------------------------------------------------
    def tau(self, theta: np.ndarray, hold: str, dt: float) -> np.ndarray:
        """Total input delays ``(..., m)`` (the mid-interval hold's ``-dt/2`` included)."""
        theta = np.asarray(theta)
        tau = np.broadcast_to(self.delay_fixed, theta.shape[:-1] + (self._m,)).copy()
        for j, i in self.delay_free.items():
            tau[..., j] = theta[..., i]
        return tau - (0.5 * dt if hold == "zoh-mid" else 0.0)

    def _held_inputs(self, i: int, s: discrete.SampledSystem) -> discrete.HeldInputs:
        """The record's shifted inputs for ``s``'s delays (cached: they change only with them)."""
        key = (s.shift.shape, s.shift.tobytes(), (s.frac > 0).tobytes())
        held = self._held[i].get(key)
        if held is None:
            if len(self._held[i]) > 16:
                self._held[i].clear()
            held = self._held[i][key] = discrete.held_inputs(self.recs[i].u, s.shift, s.frac)
        return held

    def _x0(self, phi: np.ndarray, i: int) -> tuple[np.ndarray, int]:
        r, o = self.recs[i], self.offsets[i]
        nx = int(r.x0_free.sum())
        x0 = np.broadcast_to(r.x0_value, phi.shape[:-1] + r.x0_value.shape).copy()
        x0[..., r.x0_free] = phi[..., o:o + nx]
        return x0, nx

    def simulate(self, phi: np.ndarray, sens: bool = True) -> TimePoint:
        """Model outputs per record at one :math:`\\varphi` and (``sens``) their Jacobian."""
        k, P = self.k, self.P
        theta = phi[:k]
        A, B, C, D = self.model.statespace_batch(theta[None])
        if sens:
            dA, dB, dC, dD = self.model.statespace_jacobian(theta) if k else (
                np.zeros((0,) + A.shape[1:]), np.zeros((0,) + B.shape[1:]),
                np.zeros((0,) + C.shape[1:]), np.zeros((0,) + D.shape[1:]))
        out: list[Any] = [None] * len(self.recs)
        for (_, hold), idx in self.groups.items():
            tau = self.tau(theta, hold, self.recs[idx[0]].dt)
            if sens:
                sysd = discrete.sample(A, B, C, D, self.recs[idx[0]].dt, tau, dA=dA[None],
                                       dB=dB[None], dC=dC[None], dD=dD[None],
                                       delay_sensitivity=bool(self.delay_free))
            else:
                sysd = discrete.sample(A, B, C, D, self.recs[idx[0]].dt, tau)
            for i in idx:
                r, o = self.recs[i], self.offsets[i]
                x0, nx = self._x0(phi, i)
                s = sysd.select_outputs(r.out_idx)
                held = self._held_inputs(i, s)
                if not sens:
                    yhat = discrete.simulate(s, held, x0).y[0].copy()
                    yhat[:, r.bias_free] += phi[o + nx:o + r.n_nuisance]
                    out[i] = (yhat, None)
                    continue
                sim = discrete.simulate_sensitivities(s, held, x0, x0_sensitivity=bool(nx),
                                                      delay_sensitivity=bool(self.delay_free))
                yhat = sim.y[0].copy()
                yhat[:, r.bias_free] += phi[o + nx:o + r.n_nuisance]
                N, ny = yhat.shape
                J = np.zeros((N, ny, P))
                if k:
                    assert sim.dy_dtheta is not None     # filled by simulate_sensitivities
                    J[:, :, :k] = sim.dy_dtheta[0]
                    if self.delay_free:
                        assert sim.dy_ddelay is not None  # delay_sensitivity=True above
                        for j, ip in self.delay_free.items():
                            J[:, :, ip] += sim.dy_ddelay[0, :, :, j]
                if nx:
                    assert sim.dy_dx0 is not None        # x0_sensitivity=True above
                    J[:, :, o:o + nx] = sim.dy_dx0[0][:, :, r.x0_free]
                for c_, jb in enumerate(np.flatnonzero(r.bias_free)):
                    J[:, jb, o + nx + c_] = 1.0
                out[i] = (yhat, J)
        return TimePoint(out)

    def simulate_batch(self, phi: np.ndarray) -> list[np.ndarray]:
        """Model outputs ``(b, N, ny)`` per record for a batch ``phi (b, P)`` (no Jacobian)."""
        phi = np.atleast_2d(np.asarray(phi, dtype=float))
        theta = phi[:, :self.k]
        A, B, C, D = self.model.statespace_batch(theta)
        out: list[Any] = [None] * len(self.recs)
        for (_, hold), idx in self.groups.items():
            sysd = discrete.sample(A, B, C, D, self.recs[idx[0]].dt,
                                   self.tau(theta, hold, self.recs[idx[0]].dt))
            for i in idx:
                r, o = self.recs[i], self.offsets[i]
                x0, nx = self._x0(phi, i)
                s = sysd.select_outputs(r.out_idx)
                y = discrete.simulate(s, self._held_inputs(i, s), x0).y
                y[:, :, r.bias_free] += phi[:, None, o + nx:o + r.n_nuisance]
                out[i] = y
        return out

    # -- the residual problem ------------------------------------------------------------------
    def evaluate(self, phi: np.ndarray) -> TimePoint:
        return self.simulate(phi, True)

    def residuals(self, pt: TimePoint) -> list[np.ndarray]:
        return [r.y - yh for r, (yh, _) in zip(self.recs, pt.sims, strict=True)]

    def noise_from(self, pt: TimePoint) -> np.ndarray:
        """Per-channel residual variance at ``pt``, floored."""
        ss = np.zeros(len(self.channels))
        for r, c, (yhat, _) in zip(self.recs, self.chan, pt.sims, strict=True):
            np.add.at(ss, c, np.sum((r.y - yhat) ** 2, axis=0))
        return np.maximum(ss / self.cnt, self.r_floor)

    def cost(self, pt: TimePoint) -> float:
        tot = 0.0
        for r, c, (yhat, _) in zip(self.recs, self.chan, pt.sims, strict=True):
            tot += float(np.sum((r.y - yhat) ** 2 / self.R[c]))
        return tot if math.isfinite(tot) else math.inf

    def normal_equations(self, pt: TimePoint) -> tuple[float, np.ndarray, np.ndarray]:
        """Weighted cost, gradient ``J^T W e`` and information ``J^T W J``."""
        P = self.P
        cost, g, H = 0.0, np.zeros(P), np.zeros((P, P))
        for r, c, (yhat, J) in zip(self.recs, self.chan, pt.sims, strict=True):
            assert J is not None
            e = r.y - yhat
            w = 1.0 / self.R[c]
            cost += float(np.sum(e * e * w))
            J2 = J.reshape(-1, P)
            JW = (J * w[None, :, None]).reshape(-1, P)
            g += (e * w).ravel() @ J2
            H += JW.T @ J2
        return cost, g, symmetric(H)

    def relax(self, pt: TimePoint) -> float | None:
        if self.noise == "known":
            return None
        R = self.noise_from(pt)
        change = float(np.max(np.abs(R / self.R - 1.0)))
        self.R = R
        self.noise_history.append(R.tolist())
        return change

    def start(self, source: str = "theta0") -> TimePoint:
        """The point at :attr:`phi0` after one linear solve for the nuisance parameters (they
        enter linearly), with the noise estimated there; :attr:`phi0` is updated."""
        first = self.simulate(self.phi0, True)
        if not all(np.all(np.isfinite(yh)) and np.all(np.isfinite(J))
                   for (yh, _), J in zip(first.sims, first.jacobians(), strict=True)):
            raise DataError("the model's simulated response at its start values is not finite on "
                            "this record (unstable start, or a record far too long for it)",
                            source=self.recs[0].source, field=source,
                            fix="start from other parameter values or bound them")
        nuis = np.arange(self.k, self.P)
        if nuis.size:
            Jn = np.concatenate([J[:, :, nuis].reshape(-1, nuis.size) for J in first.jacobians()])
            en = np.concatenate([e.ravel() for e in self.residuals(first)])
            sol, *_ = np.linalg.lstsq(Jn, en, rcond=None)
            self.phi0 = self.phi0.copy()
            self.phi0[nuis] += sol
            first = self.simulate(self.phi0, True)
        self.R = self.known_r if self.known_r is not None else self.noise_from(first)
        self.noise_history = [self.R.tolist()]
        return first

    def information(self, pt: TimePoint) -> tuple[np.ndarray, list[np.ndarray]]:
        """:math:`M = \\sum_n S_n^T R^{-1} S_n` and the weighted sensitivities
        :math:`R^{-1}S_n` per record."""
        Js = pt.jacobians()
        Gs = [J * (1.0 / self.R[c])[None, :, None] for J, c in zip(Js, self.chan, strict=True)]
        M = np.zeros((self.P, self.P))
        for J, G in zip(Js, Gs, strict=True):
            M += np.einsum("nap,naq->pq", J, G)
        return symmetric(M), Gs

    def pooled(self, resid: list[np.ndarray]) -> list[np.ndarray]:
        """Residuals of each record on the pooled channels (zero where a record has none)."""
        out = []
        for e, c in zip(resid, self.chan, strict=True):
            v = np.zeros((e.shape[0], len(self.channels)))
            v[:, c] = e
            out.append(v)
        return out

    def log_likelihood(self, resid: list[np.ndarray]) -> tuple[float, float]:
        """Weighted cost and Gaussian log-likelihood of residuals with the current :attr:`R`."""
        loglik = cost = 0.0
        for e, c in zip(resid, self.chan, strict=True):
            cost += float(np.sum(e**2 / self.R[c]))
            loglik += -0.5 * float(np.sum(e**2 / self.R[c])
                                   + e.shape[0] * np.sum(np.log(2 * np.pi * self.R[c])))
        return cost, loglik
