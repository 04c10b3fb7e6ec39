r"""Simulation of a :class:`~aeframe.core.nonlinear.NonlinearModel` on a record's inputs:
fixed-step fourth-order Runge-Kutta at the sample rate, batched over parameter sets.

Why here: the integrator knows nothing about aircraft (it would sit in ``aero`` otherwise) and
nothing about estimation (``inference``); it is "what happens in time" on a sampled record, the
``signals`` layer's subject, and it needs the ``core`` model interface (names for the errors,
the parameter batch), which ``lti`` -- the layer of generic *linear* systems, beneath ``core`` --
may not import.

One step from :math:`t_k` to :math:`t_{k+1} = t_k + \Delta t`:

.. math::

    k_1 = f(x_k, u_a, t_k),\; k_2 = f(x_k + \tfrac{\Delta t}2 k_1, u_b, t_k + \tfrac{\Delta t}2),\;
    k_3 = f(x_k + \tfrac{\Delta t}2 k_2, u_b, \cdot),\; k_4 = f(x_k + \Delta t\,k_3, u_c, t_{k+1}),

    x_{k+1} = x_k + \tfrac{\Delta t}6 (k_1 + 2k_2 + 2k_3 + k_4),

with the input held (``hold="zoh"``: :math:`u_a = u_b = u_c = u_k`) or averaged as FVSysID's
``ruku4`` does (``hold="average"``: :math:`u_a = u_k`, :math:`u_b = (u_k + u_{k+1})/2`,
:math:`u_c = u_{k+1}`; the right hold for measured inputs sampled at their time stamps, and the
RK4 of td-mle's mid-interval hold ``"zoh-mid"``).

Every call integrates a whole batch of parameter sets (and initial states) at once, so output
sensitivities come from one call: complex step (the model's ``f`` and ``h`` carry complex values:
exact to rounding) or central differences with a relative step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.data import TimeSeriesData
from ..core.errors import DivergenceError, InputError, ModelError
from ..core.nonlinear import NonlinearModel, ParameterBatch
from ..lti.discrete import Simulation
from ..lti.recurrence import AffineScan, affine_recursion

HOLDS = ("zoh", "average")
#: complex-step size (exact for analytic f, h)
CS_STEP = 1e-30
#: relative step of central differences (about eps^(1/3), the optimum for a smooth simulation)
FD_STEP = 1e-5
#: a state growing beyond this factor of its start (plus one) is diverging
GROWTH_LIMIT = 1e6



def _array_valued(fn: Any) -> Any:
    """``fn`` returning an array: a model's ``f`` may return a list of rows (its shape is
    checked as given), which the RK4 stages' arithmetic would not take."""
    def call(*args: Any) -> np.ndarray:
        return np.asarray(fn(*args))
    return call


@dataclass
class Sensitivities:
    """Outputs of one parameter set and their derivatives along the record.

    ``y`` ``(N, n_out)``; ``dy_dtheta`` ``(N, n_out, n_free)``; ``dy_dx0`` ``(N, n_out, n_x0)``
    for the initial states asked for (``x0_free``); ``method`` ``"complex-step"`` or
    ``"central"``.
    """

    y: np.ndarray
    dy_dtheta: np.ndarray
    dy_dx0: np.ndarray
    method: str


class NonlinearSimulator:
    """Simulate a nonlinear model over a record's input samples, for a batch of parameter sets.

    Parameters
    ----------
    model
        The :class:`~aeframe.core.nonlinear.NonlinearModel`.
    inputs
        ``(N, m)`` input samples in ``model.input_names`` order (absolute values).
    dt
        Sample interval, s (the integration step).
    t0
        Time of the first sample, s (passed to ``f`` and ``h``).
    hold
        ``"zoh"`` (default) or ``"average"`` (FVSysID's half-step input averaging), see the
        module documentation.
    outputs
        Indices of the model outputs to return (default all, in ``output_names`` order).
    """

    def __init__(self, model: NonlinearModel, inputs: np.ndarray, dt: float, *, t0: float = 0.0,
                 hold: str = "zoh", outputs: np.ndarray | list[int] | None = None) -> None:
        if hold not in HOLDS:
            raise InputError(f"unknown hold {hold!r}", field="hold",
                             fix=f"use one of {', '.join(repr(h) for h in HOLDS)}")
        U = np.asarray(inputs, dtype=float)
        if U.ndim == 1:
            U = U[:, None]
        m = len(model.input_names)
        if U.ndim != 2 or U.shape[1] != m or U.shape[0] < 1:
            raise InputError(f"inputs have shape {np.shape(inputs)}; the model "
                             f"{model.name or type(model).__name__} needs (N, {m}) for its inputs "
                             f"{model.input_names}", field="inputs",
                             fix="pass one column per model input, in input_names order")
        if not np.all(np.isfinite(U)):
            raise InputError("inputs contain NaN/inf", field="inputs", fix="repair the record")
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            dt = float("nan")
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be a positive number of seconds, got {dt!r}", field="dt",
                             fix="pass the record's sample interval")
        self.model = model
        self.U = U
        self.dt = dt
        self._cs_checked = False        # model.check_complex_step, once, at the first sensitivities
        self.t0 = float(t0)
        self.hold = hold
        ny = len(model.output_names)
        self.outputs = np.arange(ny) if outputs is None else np.asarray(outputs, dtype=int)
        # the inputs of the three RK4 stages of every step, computed once
        if hold == "average":
            self._umid = 0.5 * (U[:-1] + U[1:])
            self._uend = U[1:]
        else:
            self._umid = U[:-1]
            self._uend = U[:-1]
        n = len(model.state_names)
        bounds = model.state_bounds()
        unknown = sorted(set(bounds) - set(model.state_names))
        if unknown:
            raise ModelError(f"state_bounds() names unknown states {unknown}",
                             source=model._who(), field="state_bounds",
                             fix=f"use the state names {model.state_names}")
        self._lo = np.array([bounds.get(s, (-np.inf, np.inf))[0] for s in model.state_names])
        self._hi = np.array([bounds.get(s, (-np.inf, np.inf))[1] for s in model.state_names])
        self._n = n

    @classmethod
    def from_record(cls, model: NonlinearModel, data: TimeSeriesData, *, hold: str = "zoh",
                    outputs: list[str] | None = None) -> NonlinearSimulator:
        """A simulator on a record's inputs (absolute, the trim a data source removed added
        back), optionally returning only the outputs ``outputs`` (names)."""
        U = model.record_inputs(data)
        idx = None if outputs is None else [model.output_names.index(o) for o in outputs]
        return cls(model, U, data.dt, t0=float(data.t[0]), hold=hold, outputs=idx)

    @property
    def n_samples(self) -> int:
        return int(self.U.shape[0])

    # -- the integration ----------------------------------------------------------------------------
    def run(self, p: ParameterBatch, x0: np.ndarray, *, states: bool = False
            ) -> tuple[np.ndarray, np.ndarray | None]:
        """Integrate a batch: ``p`` (``B`` parameter sets), ``x0`` ``(B, n)`` or ``(n,)``.

        Returns
        -------
        y : numpy.ndarray
            ``(B, N, n_out)`` outputs at the samples (complex when the arguments are).
        x : numpy.ndarray or None
            ``(B, N, n)`` states when ``states``.

        Raises
        ------
        ModelError
            ``f`` or ``h`` returned a wrong shape, or a non-finite value at a finite state.
        DivergenceError
            A state became non-finite, left :meth:`NonlinearModel.state_bounds` or grew past
            ``GROWTH_LIMIT`` times its start: the message names the sample time, the batch
            member and the state.
        """
        model = self.model
        B = p.batch
        dtype = np.result_type(p.array.dtype, np.asarray(x0).dtype, float)
        x = np.array(np.broadcast_to(np.asarray(x0, dtype=dtype), (B, self._n)))
        if not np.all(np.isfinite(x)):
            raise InputError("initial state is not finite", source=model._who(), field="x0",
                             fix="start from a finite state")
        N = self.n_samples
        dt, half = self.dt, 0.5 * self.dt
        want_f = (B, self._n)
        limit = GROWTH_LIMIT * (np.abs(np.real(x)) + 1.0)
        # one comparison per step covers the bounds, the growth limit and NaN (never inside)
        lo, hi = np.maximum(self._lo, -limit), np.minimum(self._hi, limit)
        X = np.empty((B, N, self._n), dtype=dtype)
        m = self.U.shape[1]
        # the stage inputs as (N-1, B, m) views: indexing one is cheap, broadcasting is not
        U, Um, Ue = (np.broadcast_to(a[:, None, :], (a.shape[0], B, m))
                     for a in (self.U, self._umid, self._uend))
        f = _array_valued(model.f)
        X[:, 0] = x
        t = self.t0
        for k in range(N - 1):
            uk, um = U[k], Um[k]
            k1 = f(x, uk, p, t)
            if k == 0 and np.shape(k1) != want_f:
                model.evaluate("f", x, uk, p, t)        # raises the named shape error
            k2 = f(x + half * k1, um, p, t + half)
            k3 = f(x + half * k2, um, p, t + half)
            k4 = f(x + dt * k3, Ue[k], p, t + dt)
            xn = x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
            xr = xn.real
            if not ((xr >= lo) & (xr <= hi)).all():
                self._diverged(x, xn, k, p, t, limit)
            x = xn
            X[:, k + 1] = x
            t = self.t0 + (k + 1) * dt
        # the observations do not feed back: one call of h for every sample of every set (its
        # t is then the (B N,) array of sample times)
        ts = np.tile(self.t0 + dt * np.arange(N), B)
        uall = np.broadcast_to(self.U[None], (B,) + self.U.shape).reshape(B * N, m)
        pall = ParameterBatch(p.names, np.repeat(p.array, N, axis=0))
        xall = X.reshape(B * N, self._n)
        yall = model.h(xall, uall, pall, ts)
        if np.shape(yall) != (B * N, len(model.output_names)) or not np.all(np.isfinite(yall)):
            model.evaluate("h", xall, uall, pall, ts)
        Y = np.asarray(yall).reshape(B, N, -1)[:, :, self.outputs]
        return Y, (X if states else None)

    def step(self, x: np.ndarray, p: ParameterBatch, k: int, *, jacobian: bool = False
             ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        r"""One checked RK4 step of a batch from sample ``k`` to ``k + 1`` (the stage inputs and
        times of :meth:`run`'s step ``k``), for a filter that restarts every sample.

        Parameters
        ----------
        x
            States ``(B, n)`` at sample ``k`` (real).
        p
            ``B`` parameter sets (each member its own, e.g. sigma points).
        k
            Sample index, ``0 <= k < N - 1``.
        jacobian
            Also return the step's derivatives with respect to the state and to every parameter,
            chained through the four stages from the model's own Jacobians
            (:meth:`~aeframe.core.nonlinear.NonlinearModel.jacobian`: analytic where the model
            overrides it, else its complex-step or central differences): the exact Jacobian of
            this discrete step.

        Returns
        -------
        (x_next, dx_dx, dx_dp)
            ``(B, n)``; ``(B, n, n)`` and ``(B, n, n_params)`` (declaration order) with
            ``jacobian``, else ``None``.

        Raises
        ------
        ModelError, DivergenceError
            As :meth:`run`: ``f`` of the wrong shape or non-finite at a finite state; the step
            leaving the plausible states.
        """
        model, dt, half = self.model, self.dt, 0.5 * self.dt
        x = np.asarray(x, dtype=float)
        B = x.shape[0]
        t = self.t0 + k * dt
        if jacobian and not self._cs_checked:
            model.check_complex_step(x[0], self.U[k], p, t)
            self._cs_checked = True
        u1, um, ue = (np.broadcast_to(a[k], (B, a.shape[1])) for a in (self.U, self._umid,
                                                                        self._uend))
        stages = ((0.0, 0.0, u1), (half, half, um), (half, half, um), (dt, dt, ue))
        xs_all: list[np.ndarray] = []
        ks: list[np.ndarray] = []
        for c, offset, u in stages:
            xs = x + c * ks[-1] if ks else x
            ki = np.asarray(model.f(xs, u, p, t + offset))
            if np.shape(ki) != x.shape:
                model.evaluate("f", xs, u, p, t + offset)      # raises the named shape error
            xs_all.append(xs)
            ks.append(ki)
        xn = x + (dt / 6.0) * (ks[0] + 2.0 * (ks[1] + ks[2]) + ks[3])
        limit = GROWTH_LIMIT * (np.abs(x) + 1.0)
        if not ((xn >= np.maximum(self._lo, -limit)) & (xn <= np.minimum(self._hi, limit))).all():
            self._diverged(x, xn, k, p, t, limit)
        if not jacobian:
            return xn, None, None
        n, eye = self._n, np.eye(self._n)
        if model.time_vectorized:
            # the stage states are known now: the four stages' Jacobians in one batched call
            pb = ParameterBatch(p.names, np.concatenate([p.array] * 4))
            fx4, fp4 = model.jacobian("f", np.concatenate(xs_all), np.concatenate(
                [u for _, _, u in stages]), pb, np.repeat(t + np.array([0.0, half, half, dt]), B))
            jac = list(zip(fx4.reshape(4, B, n, n), fp4.reshape(4, B, n, -1), strict=True))
        else:
            jac = [model.jacobian("f", xs, u, p, t + offset)
                   for (_, offset, u), xs in zip(stages, xs_all, strict=True)]
        Sx, Sp = np.zeros((B, n, n)), np.zeros((B, n, p.array.shape[1]))
        kx = kp = None
        for (c, _, _), (fx, fp), w in zip(stages, jac, (1.0, 2.0, 2.0, 1.0), strict=True):
            if kx is None or kp is None:            # the first stage: d x_s / d(x, p) = (I, 0)
                kx, kp = fx, fp
            else:                                   # x_s = x + c k_prev
                kx = fx @ (eye + c * kx)
                kp = fx @ (c * kp) + fp
            Sx += w * kx
            Sp += w * kp
        return xn, eye + (dt / 6.0) * Sx, (dt / 6.0) * Sp

    def _diverged(self, x: np.ndarray, xn: np.ndarray, k: int, p: ParameterBatch,
                  t: float, limit: np.ndarray) -> None:
        """Name why step ``k`` left the plausible states: ``f`` itself non-finite at a finite
        (stage) state -- a :class:`ModelError` -- or the state running away -- a
        :class:`DivergenceError`."""
        model = self.model
        B = x.shape[0]
        dt, half = self.dt, 0.5 * self.dt
        stages = ((0.0, self.U[k]), (half, self._umid[k]), (half, self._umid[k]),
                  (dt, self._uend[k]))
        xs, kprev = x, np.zeros_like(x)
        for i, (offset, u) in enumerate(stages):
            if i:
                xs = x + (half if i < 3 else dt) * kprev
            if not np.all(np.isfinite(xs)):
                break               # the stage state itself ran away: divergence, not f
            kprev = model.evaluate("f", xs, np.broadcast_to(u, (B, u.size)), p, t + offset)
        xr = np.real(xn)
        bad_rows = ~(np.isfinite(xn) & (np.abs(xr) <= limit) & (xr >= self._lo)
                     & (xr <= self._hi))
        b, j = (int(v) for v in np.argwhere(bad_rows)[0])
        state = model.state_names[j]
        lo, hi = self._lo[j], self._hi[j]
        why = ("is not finite" if not np.isfinite(xn[b, j]) else
               f"left its plausible range [{lo:g}, {hi:g}]" if not lo <= xr[b, j] <= hi else
               "grew without bound")
        free = model.free_names
        idx = model.parameters.free_index
        theta = dict(zip(free, np.real(p.array[b, idx]).round(6).tolist(), strict=True))
        raise DivergenceError(
            f"the simulation diverged at t = {t + self.dt:g} s: state '{state}' {why} "
            f"({np.real(xn[b, j]):.6g}; the step started at {model._state_text(np.real(x[b]))}), "
            f"batch member {b} with free parameters {theta}",
            source=model._who(), field=f"state {state}",
            fix="start from better parameter values or initial state (an unstable trial point), "
                "bound the parameters, or check the recorded inputs' units and the sample "
                "interval (a fixed-step RK4 needs dt well below the fastest time constant)")

    # -- convenience ----------------------------------------------------------------------------
    def simulate(self, theta: np.ndarray | None = None, x0: np.ndarray | None = None
                 ) -> np.ndarray:
        """Outputs for free-parameter values ``theta`` (``(n_free,)`` → ``(N, n_out)``; a batch
        ``(B, n_free)`` → ``(B, N, n_out)``) from ``x0`` (``(n,)`` or ``(B, n)``; default the
        model's :meth:`~aeframe.core.nonlinear.NonlinearModel.default_state`)."""
        batched = theta is not None and np.ndim(theta) == 2
        model = self.model
        p = model.values(theta)
        x = model.default_state() if x0 is None else np.asarray(x0, dtype=float)
        if np.ndim(x) == 2 and not batched and x.shape[0] > 1:
            p = ParameterBatch(p.names, np.repeat(p.array, x.shape[0], axis=0))
            batched = True
        if not batched and np.ndim(x) == 1 and model.complex_step and model.time_vectorized:
            # one set: the trajectory by Newton from the previous one (a few vectorized sweeps,
            # the sequential integration when there is none or it does not converge)
            X = self._trajectory(p.array[0].astype(float), x.astype(float))
            N = X.shape[0]
            t = self.t0 + self.dt * np.arange(N)
            y = model.evaluate("h", X, self.U,
                               ParameterBatch(p.names, np.repeat(p.array, N, axis=0)), t)
            return np.asarray(y)[:, self.outputs]
        Y, _ = self.run(p, x)
        return Y if batched else Y[0]

    def sensitivities(self, theta: np.ndarray | None = None, x0: np.ndarray | None = None, *,
                      x0_free: np.ndarray | None = None, method: str = "auto") -> Sensitivities:
        r"""Outputs and their derivatives with respect to the free parameters and the initial
        states ``x0_free`` (a bool mask, default none), from ONE batched integration.

        ``method``:

        * ``"variational"`` (``"auto"``'s choice when the model carries complex values and takes
          an array of times, :attr:`~aeframe.core.nonlinear.NonlinearModel.time_vectorized`): the
          trajectory is solved by Newton's method over all samples at once, started from the
          previous call's trajectory (the RK4 equations :math:`x_{k+1} = \Psi(x_k)` as one
          system; a few sweeps, each one vectorized RK4 step of every sample), and the
          sensitivities propagate by the variational recursion
          :math:`S_{k+1} = \Psi_x S_k + \Psi_\theta` with the step Jacobians by complex step
          -- the exact derivatives of the same discrete simulation, without integrating the
          sample loop once per parameter; falls back to the sequential integration when Newton
          does not converge (or there is no previous trajectory);
        * ``"complex-step"``: one sequential integration of a complex batch (a member per
          parameter; ``"auto"`` for models with complex values but scalar times);
        * ``"central"``: central differences with relative step ``FD_STEP`` (``"auto"`` for
          models that drop imaginary parts).
        """
        model = self.model
        th = model.theta0 if theta is None else np.asarray(theta, dtype=float)
        x = (model.default_state() if x0 is None else np.asarray(x0, dtype=float)).astype(float)
        n = self._n
        mask = np.zeros(n, bool) if x0_free is None else np.asarray(x0_free, dtype=bool)
        k, jx = th.size, np.flatnonzero(mask)
        q = k + jx.size
        if method == "auto":
            method = ("central" if not model.complex_step else
                      "variational" if model.time_vectorized else "complex-step")
        if method not in ("variational", "complex-step", "central"):
            raise InputError(f"unknown sensitivity method {method!r}", field="method",
                             fix="use 'auto', 'variational', 'complex-step' or 'central'")
        base = model.full_vectors(th)                               # (1, P)
        idx = model.parameters.free_index
        if method != "central" and not self._cs_checked:
            model.check_complex_step(x, self.U[0], model.values(th), self.t0)
            self._cs_checked = True
        if method == "variational":
            return self._variational(base[0], x, idx, jx)
        if method == "complex-step":
            B = max(q, 1)
            P = np.repeat(base.astype(complex), B, axis=0)
            X0 = np.repeat(x[None].astype(complex), B, axis=0)
            r = np.arange(k)
            P[r, idx[r]] += 1j * CS_STEP
            X0[k + np.arange(jx.size), jx] += 1j * CS_STEP
            Y, _ = self.run(ParameterBatch(model.parameters.names, P), X0)
            y = np.real(Y[0])
            d = np.imag(Y[:q]) / CS_STEP                             # (q, N, ny)
        else:
            h = FD_STEP * np.maximum(np.abs(np.r_[th, x[jx]]), 1e-3)
            B = 1 + 2 * q
            P = np.repeat(base, B, axis=0)
            X0 = np.repeat(x[None], B, axis=0)
            for i in range(q):
                for s, row in ((1.0, 1 + 2 * i), (-1.0, 2 + 2 * i)):
                    if i < k:
                        P[row, idx[i]] += s * h[i]
                    else:
                        X0[row, jx[i - k]] += s * h[i]
            Y, _ = self.run(ParameterBatch(model.parameters.names, P), X0)
            y = Y[0]
            d = (Y[1::2] - Y[2::2]) / h[:, None, None]
            d = d * 0.5
        d = np.moveaxis(d, 0, -1)                                    # (N, ny, q)
        return Sensitivities(y, d[..., :k], d[..., k:], method)

    # -- the trajectory as one system (method "variational") -----------------------------------
    def _step(self, x: np.ndarray, p: ParameterBatch, ks: np.ndarray) -> np.ndarray:
        """One RK4 step of members ``x`` ``(M, n)`` taken at the steps ``ks`` ``(M,)``: every
        sample's step in one vectorized call (``t`` an array of times)."""
        dt, half = self.dt, 0.5 * self.dt
        u1, um, ue = self.U[ks], self._umid[ks], self._uend[ks]
        t = self.t0 + ks * dt
        f = _array_valued(self.model.f)
        k1 = f(x, u1, p, t)
        if np.shape(k1) != x.shape:
            self.model.evaluate("f", x, u1, p, t)
        k2 = f(x + half * k1, um, p, t + half)
        k3 = f(x + half * k2, um, p, t + half)
        k4 = f(x + dt * k3, ue, p, t + dt)
        return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)

    def _step_jacobians(self, X: np.ndarray, full: np.ndarray, idx: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Psi(x_k)`` ``(N-1, n)`` and the step Jacobians ``dPsi/dx`` ``(N-1, n, n)`` and
        ``dPsi/dtheta`` ``(N-1, n, k)`` (the free parameters ``idx``) at every sample of the
        trajectory ``X``, by complex step in one call."""
        M, n, k = X.shape[0] - 1, self._n, idx.size
        c = n + k
        xs = np.repeat(X[:-1, None, :], c, axis=1).astype(complex)          # (M, c, n)
        ar = np.arange(n)
        xs[:, ar, ar] += 1j * CS_STEP
        ps = np.repeat(full[None, None, :].astype(complex), M, axis=0).repeat(c, axis=1)
        ps[:, n + np.arange(k), idx] += 1j * CS_STEP
        ks = np.repeat(np.arange(M), c)
        # column-major states: each state's (M c,) column contiguous for f's x.T
        out = self._step(xs.reshape(M * c, n),
                         ParameterBatch(self.model.parameters.names, ps.reshape(M * c, -1)),
                         ks).reshape(M, c, n)
        d = np.swapaxes(out.imag / CS_STEP, 1, 2)                           # (M, n, c)
        return out.real[:, 0], d[:, :, :n], d[:, :, n:]

    def _trajectory(self, full: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """The states ``(N, n)`` of one parameter set: Newton over the whole record from the
        previous trajectory, else (none, or no convergence in a few sweeps) the sequential
        integration, which also names a divergence."""
        N = self.n_samples
        # the previous trajectory, or (none yet) the initial state held: from there the first
        # sweep is the linearized response and Newton converges in a few more
        guess = getattr(self, "_last_trajectory", None)
        if guess is None:
            guess = np.repeat(np.asarray(x0, dtype=float)[None], N, axis=0)
        if N > 1:
            X = guess.copy()
            X[0] = x0
            scale = np.abs(X).max(axis=0) + 1.0
            with np.errstate(over="ignore", invalid="ignore"):   # a failing Newton falls back
                X = self._newton(X, full, scale)
            if X is not None:
                self._last_trajectory = X
                return X
        _, Xs = self.run(ParameterBatch(self.model.parameters.names, full[None]), x0,
                         states=True)
        assert Xs is not None
        X = np.real(Xs[0])
        self._last_trajectory = X
        return X

    def _newton(self, X: np.ndarray, full: np.ndarray, scale: np.ndarray) -> np.ndarray | None:
        """Newton sweeps on the trajectory ``X`` (its ``X[0]`` the initial state); ``None`` when
        they do not converge (to 1e-11 of each state's scale).

        First chord sweeps on the previous call's linearization (its step Jacobians, kept with
        their scan: each sweep is then one real RK4 step of every sample and the ``b`` part of
        the scan) while they contract fast; then full Newton sweeps (the step Jacobians at the
        current trajectory by complex step), at most 8."""
        n = self._n
        scan = getattr(self, "_last_scan", None)
        if scan is not None and scan.M == X.shape[0] - 1:
            M = scan.M
            p = ParameterBatch(self.model.parameters.names, np.repeat(full[None], M, axis=0))
            ks = np.arange(M)
            prev = np.inf
            for _ in range(30):
                psi = self._step(X[:-1], p, ks)
                d = scan((psi - X[1:])[:, :, None], np.zeros((n, 1)))[:, :, 0]
                X = X + d
                if not np.all(np.isfinite(X)) or np.any((X < self._lo) | (X > self._hi)):
                    return None
                size = float(np.max(np.abs(d) / scale))
                if size < 1e-11:
                    return X
                if size > 0.3 * prev:
                    break               # contracting too slowly: a new linearization
                prev = size
        for _ in range(8):
            psi, Phi, _ = self._step_jacobians(X, full, np.zeros(0, dtype=int))
            d = affine_recursion(Phi, (psi - X[1:])[:, :, None], np.zeros((n, 1)))[:, :, 0]
            X = X + d
            if not np.all(np.isfinite(X)) or np.any((X < self._lo) | (X > self._hi)):
                return None
            if np.max(np.abs(d) / scale) < 1e-11:
                return X
        return None

    def _variational(self, full: np.ndarray, x0: np.ndarray, idx: np.ndarray,
                     jx: np.ndarray) -> Sensitivities:
        model = self.model
        X = self._trajectory(full, x0)
        N, n, k = X.shape[0], self._n, idx.size
        q = k + jx.size
        S0 = np.zeros((n, q))
        S0[jx, k + np.arange(jx.size)] = 1.0
        S = S0[None]
        if N > 1:
            _, Phi, Gam = self._step_jacobians(X, full, idx)
            G = np.zeros((N - 1, n, q))
            G[:, :, :k] = Gam
            scan = self._last_scan = AffineScan(Phi)     # the next call's chord sweeps use it
            S = scan(G, S0)
        t = self.t0 + self.dt * np.arange(N)
        p = ParameterBatch(model.parameters.names, np.repeat(full[None], N, axis=0))
        y = model.evaluate("h", X, self.U, p, t)
        hx, hp = model.jacobian("h", X, self.U, p, t)                       # (N, ny, n), (N, ny, P)
        dy = np.einsum("kon,knq->koq", hx, S)
        dy[:, :, :k] += hp[:, :, idx]
        sel = self.outputs
        return Sensitivities(y[:, sel], dy[:, sel, :k], dy[:, sel, k:], "variational")


class NonlinearSeam:
    """A nonlinear model behind the estimators' simulator seam
    (:class:`aeframe.lti.simulator.Simulator`: parameter sets and a record's inputs in, outputs
    and exact output sensitivities out), as :class:`~aeframe.lti.simulator.LinearSimulator` is
    for a linear one: the same two methods, by :class:`NonlinearSimulator` (one per input
    record, kept).

    Parameters
    ----------
    model
        The :class:`~aeframe.core.nonlinear.NonlinearModel`.
    dt
        Sample interval, s.
    hold
        The seam's holds: ``"zoh"``, or ``"zoh-mid"`` (the RK4 counterpart: FVSysID's input
        averaging, ``"average"``).
    outputs
        Indices of the outputs to return (default all).
    t0
        Time of the first sample, s.
    """

    def __init__(self, model: NonlinearModel, dt: float, *, hold: str = "zoh",
                 outputs: np.ndarray | list[int] | None = None, t0: float = 0.0) -> None:
        if hold not in ("zoh", "zoh-mid"):
            raise InputError(f"unknown hold {hold!r}", field="hold", fix="use 'zoh' or 'zoh-mid'")
        self.model, self.dt, self.t0 = model, float(dt), float(t0)
        self.hold = "average" if hold == "zoh-mid" else "zoh"
        self.outputs = outputs
        self._sims: dict[bytes, NonlinearSimulator] = {}

    def _simulator(self, u: np.ndarray) -> NonlinearSimulator:
        U = np.asarray(u, dtype=float)
        key = U.tobytes() + bytes(str(U.shape), "ascii")
        sim = self._sims.get(key)
        if sim is None:
            if len(self._sims) > 8:
                self._sims.clear()
            sim = self._sims[key] = NonlinearSimulator(self.model, U, self.dt, t0=self.t0,
                                                       hold=self.hold, outputs=self.outputs)
        return sim

    def _x0(self, x0: np.ndarray | None) -> np.ndarray:
        return np.asarray(self.model.default_state() if x0 is None else x0, dtype=float)

    def simulate(self, theta: np.ndarray, u: np.ndarray,
                 x0: np.ndarray | None = None) -> np.ndarray:
        """Outputs ``(b, N, p)`` of the parameter sets ``theta`` (``(b, k)`` or ``(k,)``)."""
        th = np.atleast_2d(np.asarray(theta, dtype=float))
        x = self._x0(x0)
        if x.ndim == 1:
            x = np.broadcast_to(x, (th.shape[0], x.size))
        return self._simulator(u).simulate(th, x)

    def sensitivities(self, theta: np.ndarray, u: np.ndarray, x0: np.ndarray | None = None, *,
                      x0_sensitivity: bool = True, delay_sensitivity: bool = False
                      ) -> Simulation:
        """Outputs and exact output sensitivities at one parameter set, as
        :func:`aeframe.lti.discrete.simulate_sensitivities` returns them (``dy_dtheta``
        ``(1, N, p, k)``, ``dy_dx0`` ``(1, N, p, n)``); input delays are not a nonlinear
        model's (``delay_sensitivity`` is refused)."""
        if delay_sensitivity:
            raise InputError("input delays are not applied to nonlinear models",
                             field="delay_sensitivity", fix="delay the input inside f")
        th = np.asarray(theta, dtype=float)
        if th.ndim == 2:
            if th.shape[0] != 1:
                raise InputError("sensitivities are evaluated at one parameter set",
                                 field="theta", fix="pass one set (k,) or (1, k)")
            th = th[0]
        x = self._x0(x0)
        sim = self._simulator(u)
        s = sim.sensitivities(th, x, x0_free=np.full(x.size, bool(x0_sensitivity)))
        p = self.model.values(th)

        def states() -> np.ndarray:       # on first access, as the linear route's
            X = sim.run(p, x, states=True)[1]
            assert X is not None
            return np.real(X)

        return Simulation(s.y[None], states, s.dy_dtheta[None],
                          s.dy_dx0[None] if x0_sensitivity else None)
