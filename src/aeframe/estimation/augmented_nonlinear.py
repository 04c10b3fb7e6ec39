r"""The parameter-augmented system of a :class:`~aeframe.core.nonlinear.NonlinearModel` for the
Kalman filters: the same methods as :class:`~aeframe.estimation.augmented.AugmentedModel` (the
filters of :mod:`aeframe.estimation.filters` cannot tell them apart), with the model's ``f`` and
``h`` in place of ``A, B, C, D``.

The augmented state is :math:`z = [x;\ \theta;\ b]` with

.. math::

    x_{n+1} = \Psi_n(x_n, \theta),\quad \theta_{n+1} = \theta_n + w_\theta,\quad b_{n+1} = b_n,
    \qquad y_n = h(x_n, u_n, \theta, t_n)_{\text{measured}} + b + v_n,

:math:`\Psi_n` one step of the model's RK4 simulator at the sample interval with the record's
input hold (:meth:`aeframe.signals.nonlinear.NonlinearSimulator.step`: the same integrator,
stage inputs and named errors as output error's simulation; no second integrator here).

* The extended filter's transition Jacobian :math:`\partial\Psi_n/\partial(x, \theta)` is the
  exact Jacobian of that discrete step, chained through its four stages from the model's own
  Jacobians of ``f`` (analytic where the model provides them, else its complex-step or central
  differences, each one batched call); the observation Jacobian is the model's Jacobian of ``h``.
* The unscented filter's sigma points go through ``f`` and ``h`` as one batch per step: each
  point's parameters are a row of a :class:`~aeframe.core.nonlinear.ParameterBatch`, its state a
  row of the state batch, so one RK4 step (four calls of ``f``) propagates all of them.

Records are absolute (:func:`~aeframe.core.nonlinear.absolute_record`, applied by
:func:`~aeframe.estimation.augmented.as_time_data`); ``f`` of the wrong shape or non-finite, or a
diverging step, is the simulator's :class:`~aeframe.core.errors.ModelError` /
:class:`~aeframe.core.errors.DivergenceError`, raised through the filter.
"""

from __future__ import annotations

import numpy as np

from ..core.data import TimeSeriesData
from ..core.nonlinear import NonlinearModel, ParameterBatch
from ..signals.nonlinear import NonlinearSimulator

__all__ = ["NonlinearAugmentedModel", "NONLINEAR_HOLDS"]

#: the filters' input holds and the RK4 simulator's counterparts (td-mle's mapping, too)
NONLINEAR_HOLDS = {"zoh": "zoh", "zoh-mid": "average"}


class NonlinearAugmentedModel:
    """The parameter-augmented system of a nonlinear model on one record.

    Parameters
    ----------
    model
        The :class:`~aeframe.core.nonlinear.NonlinearModel`; its free parameters are appended to
        the state.
    data
        The record (absolute, inputs in ``model.input_names`` order, outputs the measured ones).
    out_idx
        Model output of each measured channel.
    hold
        ``"zoh"`` or ``"zoh-mid"`` (the simulator's ``"average"``: FVSysID's input averaging).
    n_bias
        Number of output-bias states (0 or the number of outputs).
    """

    #: never affine in the parameters (``info["affine_model"]``)
    affine = False
    propagation = "rk4"

    def __init__(self, model: NonlinearModel, data: TimeSeriesData, out_idx: list[int],
                 hold: str, n_bias: int) -> None:
        self.model = model
        self.theta0 = np.asarray(model.theta0, dtype=float)
        self.state_names = list(model.state_names)
        self.out_idx = np.asarray(out_idx, dtype=int)
        self.ns = len(self.state_names)
        self.nu = len(model.input_names)
        self.ny = self.out_idx.size
        self.k = self.theta0.size
        self.nb = n_bias
        self.L = self.ns + self.k + self.nb
        self.dt = float(data.dt)
        self.hold = hold
        self.t = np.asarray(data.t, dtype=float)
        self.sim = NonlinearSimulator(model, data.inputs, self.dt, t0=float(self.t[0]),
                                      hold=NONLINEAR_HOLDS[hold])
        self._names = list(model.parameters.names)
        self._base = model.parameters.full_vector().astype(float)
        self._idx = np.asarray(model.parameters.free_index, dtype=int)
        self._H0 = np.zeros((self.ny, self.L))
        if self.nb:
            self._H0[:, self.L - self.nb:] = np.eye(self.nb)
        self._IL = np.eye(self.L)
        #: step Jacobians evaluated (one per extended-filter prediction)
        self.n_jacobian_updates = 0

    # -- pieces of z -----------------------------------------------------------------------------
    def split(self, z: np.ndarray):
        """``(x, theta, b)`` views of ``z`` (last axis)."""
        return z[..., :self.ns], z[..., self.ns:self.ns + self.k], z[..., self.ns + self.k:]

    def values(self, theta: np.ndarray) -> ParameterBatch:
        """The parameter batch of the rows of ``theta`` (``(B, k)``): the fixed parameters at
        their values, the free ones each row's."""
        full = np.repeat(self._base[None], theta.shape[0], axis=0)
        full[:, self._idx] = theta
        return ParameterBatch(self._names, full)

    def _time(self, n: int) -> float:
        return float(self.t[n]) if 0 <= n < self.t.size else float(self.t[0] + n * self.dt)

    # -- measurement -------------------------------------------------------------------------
    def h_batch(self, Z: np.ndarray, u: np.ndarray, n: int = 0) -> np.ndarray:
        """Predicted measurements of every row of ``Z`` (sigma points) at sample ``n``: one
        call of ``h`` for the batch, each row with its own parameters."""
        Z = np.atleast_2d(Z)
        X, TH, Bs = self.split(Z)
        uu = np.broadcast_to(np.asarray(u, dtype=float), (Z.shape[0], self.nu))
        y = self.model.evaluate("h", np.ascontiguousarray(X), uu, self.values(TH),
                                self._time(n))[:, self.out_idx]
        return y + Bs if self.nb else y

    def h(self, z: np.ndarray, u: np.ndarray, n: int = 0) -> np.ndarray:
        """Predicted measurement of one augmented state."""
        return self.h_batch(z.reshape(1, -1), u, n)[0]

    def measure(self, z: np.ndarray, u: np.ndarray, n: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The measurement Jacobian ``[h_x, h_theta, I]`` (the model's Jacobian of ``h``) and
        the prediction (a column ``(n_y, 1)``)."""
        z = z.reshape(1, -1)
        X, TH, Bs = self.split(z)
        p = self.values(TH)
        uu = np.asarray(u, dtype=float).reshape(1, self.nu)
        x = np.ascontiguousarray(X)
        t = self._time(n)
        y = self.model.evaluate("h", x, uu, p, t)[0, self.out_idx]
        hx, hp = self.model.jacobian("h", x, uu, p, t)
        out = self._H0.copy()
        out[:, :self.ns] = hx[0, self.out_idx]
        out[:, self.ns:self.ns + self.k] = hp[0][np.ix_(self.out_idx, self._idx)]
        if self.nb:
            y = y + Bs[0]
        return out, y[:, None]

    def H(self, z: np.ndarray, u: np.ndarray, n: int = 0) -> np.ndarray:
        """Measurement Jacobian (see :meth:`measure`)."""
        return self.measure(z, u, n)[0]

    # -- propagation ---------------------------------------------------------------------------
    def propagate(self, z: np.ndarray, u0: np.ndarray, u1: np.ndarray,
                  F_out: np.ndarray | None = None, n: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of the record's hold from sample ``n`` (the simulator's inputs of that
        step; ``u0``, ``u1`` are the same samples, for the linear system's signature) and the
        transition Jacobian ``F`` (``(L, L)``; ``F_out`` a buffer, identity outside the model-
        state rows, reused)."""
        z = z.reshape(-1)
        ns, k = self.ns, self.k
        X, TH, _ = self.split(z[None])
        xn, Fx, Fp = self.sim.step(X, self.values(TH), n, jacobian=True)
        assert Fx is not None and Fp is not None
        self.n_jacobian_updates += 1
        F = self._IL.copy() if F_out is None else F_out
        F[:ns, :ns] = Fx[0]
        if k:
            F[:ns, ns:ns + k] = Fp[0][:, self._idx]
        zn = z.copy()
        zn[:ns] = xn[0]
        return zn, F

    def propagate_states(self, z: np.ndarray, u0: np.ndarray, u1: np.ndarray,
                         F_out: np.ndarray | None = None, n: int = 0
                         ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`propagate` with the model states of ``z_next`` only (``(n_s,)``)."""
        zn, F = self.propagate(z, u0, u1, F_out, n)
        return zn[:self.ns], F

    def propagate_batch(self, Z: np.ndarray, u0: np.ndarray, u1: np.ndarray,
                        n: int = 0) -> np.ndarray:
        """Every row of ``Z`` (sigma points) one RK4 step on from sample ``n``, each with its
        own parameters: one batched step (four calls of ``f``)."""
        Z = np.atleast_2d(Z)
        X, TH, _ = self.split(Z)
        xn, _, _ = self.sim.step(np.ascontiguousarray(X), self.values(TH), n)
        Zn = Z.copy()
        Zn[:, :self.ns] = xn
        return Zn

    def initial_state(self, data: TimeSeriesData, how: str) -> np.ndarray:
        """The start of the states: ``"measured"`` the record's first sample of every recorded
        state and the model's default for the others
        (:meth:`~aeframe.core.nonlinear.NonlinearModel.initial_state`); ``"zero"`` (a linear
        model's trim) the model's :meth:`~aeframe.core.nonlinear.NonlinearModel.default_state`."""
        if how == "measured":
            return np.asarray(self.model.initial_state(data), dtype=float)
        return np.asarray(self.model.default_state(), dtype=float)
