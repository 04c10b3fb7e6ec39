r"""The :class:`NonlinearModel` interface: a model written as its state and observation functions

.. math::

    \dot x = f(x, u, \theta, t), \qquad y = h(x, u, \theta, t),

with named states, inputs, outputs and parameters (a
:class:`~aeframe.core.parameters.ParameterSet`: units, bounds, priors, free/fixed, exactly as a
linear :class:`~aeframe.core.model.Model`). ``f`` and ``h`` are written with numpy and work on a
*batch*: ``x`` is ``(B, n)``, ``u`` ``(B, m)``, the parameters a :class:`ParameterBatch` whose
columns are ``(B,)``; a simulator evaluates many parameter sets (a Gauss-Newton Jacobian, MCMC
walkers, sigma points) in one call. Written with plain arithmetic (no ``abs``, ``float()``,
``np.real``) they carry complex parameter values through, and output sensitivities come by
complex step, exact to rounding.

The simulator (fixed-step Runge-Kutta at the sample rate) is
:class:`aeframe.signals.nonlinear.NonlinearSimulator`; the model itself knows nothing about
integration, so the same ``f`` and ``h`` serve output error, filters and samplers.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from .data import TimeSeriesData
from .errors import ModelError, ParameterError
from .options import apply_parameter_options
from .parameters import ParameterSet

#: complex-step size of the default Jacobians (exact to rounding for analytic f, h)
_CS_STEP = 1e-30


class ParameterBatch(dict):
    """Full parameter vectors of a batch, read by name.

    ``p["CD0"]`` is that parameter's column, shape ``(B,)`` (free parameters vary over the batch,
    fixed ones repeat their value); ``p.array`` is the whole ``(B, n_params)`` matrix in
    declaration order. Values may be complex (complex-step sensitivities). A plain ``dict`` of
    contiguous columns underneath: ``f`` and ``h`` look parameters up several times per integration
    step, and a dict lookup is the cheapest there is.
    """

    def __init__(self, names: Sequence[str], array: np.ndarray) -> None:
        arr = np.atleast_2d(array)
        # contiguous columns (a copy of the transpose): f and h do their arithmetic on them many
        # times, and strided views of a wide batch are several times slower
        cols = np.ascontiguousarray(arr.T)
        super().__init__((n, cols[i]) for i, n in enumerate(names))
        self.names = list(names)
        self.array = arr

    def __missing__(self, name: str) -> np.ndarray:
        raise ParameterError("unknown parameter", field=name,
                             fix=f"use one of: {', '.join(self.names)}")

    @property
    def batch(self) -> int:
        """Number of parameter sets ``B``."""
        return int(self.array.shape[0])


class NonlinearModel(ABC):
    r"""Abstract nonlinear state-space model :math:`\dot x = f(x,u,\theta,t)`,
    :math:`y = h(x,u,\theta,t)`.

    Subclasses set, in ``__init__``, ``self.parameters`` (a
    :class:`~aeframe.core.parameters.ParameterSet`) and the name lists ``state_names``,
    ``input_names``, ``output_names`` (with ``*_units``), and implement :meth:`f` and :meth:`h`.
    Everything else (parameter handling, checked evaluation, numerical Jacobians, initial states
    from a record) is derived.

    Inputs are read from the record by name through the channel map (``delta``, ``thrust``, any
    recorded output used as a measured input): the model's ``input_names`` are the channels it
    needs. Records are used in absolute values: a trim the data source removed is added back
    (:func:`absolute_record`), since nonlinear equations are not invariant to an offset.

    Notes
    -----
    Register a subclass like any model (an entry point in group ``aeframe.models`` or
    ``@aeframe.register("model", name)``) and check it with
    :func:`aeframe.testing.check_model`.
    """

    #: registry name, set when the class is registered
    name: ClassVar[str] = ""
    #: whether :meth:`f` and :meth:`h` carry complex parameter values and states through (plain
    #: numpy arithmetic: sensitivities by complex step); ``False``: central differences
    complex_step: ClassVar[bool] = True
    #: whether :meth:`f` and :meth:`h` take ``t`` as an array ``(B,)`` of times as well (a
    #: simulator then evaluates every sample's integration step in one call, e.g. for the
    #: variational sensitivities); ``False`` for a model that needs a scalar ``t``
    time_vectorized: ClassVar[bool] = True

    parameters: ParameterSet
    state_names: list[str]
    input_names: list[str]
    output_names: list[str]
    state_units: list[str]
    input_units: list[str]
    output_units: list[str]

    # -- the model ------------------------------------------------------------------------------
    @abstractmethod
    def f(self, x: np.ndarray, u: np.ndarray, p: ParameterBatch, t: Any) -> np.ndarray:
        """State derivatives ``(B, n)`` at states ``x`` ``(B, n)``, inputs ``u`` ``(B, m)``,
        parameters ``p`` (columns ``(B,)``) and time ``t`` (s: a number, or an array ``(B,)``
        when the simulator evaluates many samples at once, see :attr:`time_vectorized`)."""

    @abstractmethod
    def h(self, x: np.ndarray, u: np.ndarray, p: ParameterBatch, t: Any) -> np.ndarray:
        """Outputs ``(B, n_out)`` in the order of ``output_names`` (arguments as :meth:`f`; the
        simulator evaluates ``h`` for every sample of a record in one call, so ``t`` may be an
        array ``(B,)`` of times)."""

    def state_bounds(self) -> dict[str, tuple[float, float]]:
        """Plausible range of each state (a simulation leaving it is diverging, a named error);
        default: none beyond finiteness and a growth check."""
        return {}

    @property
    def constant_inputs(self) -> list[str]:
        """Input channels that are identically 1 (none by default; as :class:`Model`)."""
        return []

    # -- parameters (the same conventions as Model) ---------------------------------------------
    @property
    def free_names(self) -> list[str]:
        return self.parameters.free_names

    @property
    def theta0(self) -> np.ndarray:
        """Current values of the free parameters."""
        return self.parameters.theta

    def free(self, names: Iterable[str]) -> NonlinearModel:
        """Free the named parameters (estimate them). Returns ``self`` for chaining."""
        self.parameters.set_free(list(names), True)
        return self

    def fix(self, names: Iterable[str]) -> NonlinearModel:
        """Fix the named parameters at their current values. Returns ``self``."""
        self.parameters.set_free(list(names), False)
        return self

    def configure(self, *, free: Any = None, fixed: Any = None,
                  values: Mapping[str, float] | None = None,
                  bounds: Mapping[str, Any] | None = None,
                  priors: Mapping[str, Any] | None = None) -> NonlinearModel:
        """Apply the model options every model takes (as :class:`~aeframe.aero.modal.ModalModel`):
        ``free`` (only these estimated), ``fixed`` (held), ``bounds`` ``{name: (lo, hi)}``,
        ``values`` (start values, after the bounds) and ``priors`` ``{name: Prior}``
        (:func:`aeframe.core.options.apply_parameter_options`: named errors for unknown names,
        bad forms, a start value outside its bounds). Returns ``self``."""
        apply_parameter_options(self.parameters, free=free, fixed=fixed, values=values,
                                bounds=bounds, priors=priors)
        return self

    def describe(self) -> str:
        return f"{type(self).__name__} '{self.name}'\n{self.parameters.table()}"

    def context(self) -> dict[str, Any]:
        """Facts about the model worth recording beside a result. Default: none."""
        return {}

    def full_vectors(self, theta: Any = None, dtype: Any = float) -> np.ndarray:
        """Full parameter vectors ``(B, n_params)`` for free-parameter values ``theta``
        (``(n_free,)`` or ``(B, n_free)``; default: the current values, ``B = 1``)."""
        base = self.parameters.full_vector()
        idx = self.parameters.free_index
        if theta is None:
            return base[None].astype(dtype)
        th = np.asarray(theta)
        th2 = np.atleast_2d(th)
        if th2.ndim != 2 or th2.shape[1] != idx.size:
            raise ParameterError(
                f"theta has shape {th.shape}; expected ({idx.size},) or (batch, {idx.size}) for the "
                f"free parameters {self.free_names}", field="theta",
                fix="pass one value per free parameter, in model.free_names order")
        full = np.repeat(base[None].astype(dtype), th2.shape[0], axis=0)
        full[:, idx] = th2
        return full

    def values(self, theta: Any = None) -> ParameterBatch:
        """The :class:`ParameterBatch` that :meth:`f` and :meth:`h` see for ``theta``."""
        th = None if theta is None else np.asarray(theta)
        dtype = complex if th is not None and np.iscomplexobj(th) else float
        return ParameterBatch(self.parameters.names, self.full_vectors(th, dtype))

    # -- checked evaluation ---------------------------------------------------------------------
    def evaluate(self, which: str, x: np.ndarray, u: np.ndarray, p: ParameterBatch,
                 t: Any) -> np.ndarray:
        """``f`` or ``h`` (``which``) with its result checked: the shape ``(B, n)`` /
        ``(B, n_out)`` and finite values at finite arguments, else a :class:`ModelError` naming
        the model, the function, the shape or the sample, and the fix."""
        fn = self.f if which == "f" else self.h
        want = (x.shape[0], len(self.state_names) if which == "f" else len(self.output_names))
        out = fn(x, u, p, t)
        shape = np.shape(out)
        if shape != want:
            what = "state derivatives" if which == "f" else "outputs"
            names = self.state_names if which == "f" else self.output_names
            raise ModelError(
                f"{which}(x, u, p, t) returned shape {shape}{_at(t, 0)}; expected {want} "
                f"(batch of {want[0]}, one column per {what[:-1]}: {names})",
                source=self._who(), field=which,
                fix=f"return np.stack([...], axis=-1) with one (B,) column per "
                    f"{'state' if which == 'f' else 'output'}, computed from the (B,) columns of "
                    "x.T, u.T and p[...]")
        out = np.asarray(out)
        if not np.all(np.isfinite(out)):
            bad = np.argwhere(~np.isfinite(out))[0]
            names = self.state_names if which == "f" else self.output_names
            raise ModelError(
                f"{which}(x, u, p, t) returned a non-finite value for '{names[bad[1]]}'"
                f"{_at(t, bad[0])} (batch row {bad[0]}), at finite state "
                f"{self._state_text(np.real(x[bad[0]]))} and inputs "
                f"{dict(zip(self.input_names, np.real(u[bad[0]]).round(6).tolist(), strict=True))}",
                source=self._who(), field=which,
                fix="guard divisions and logarithms in the model (e.g. V in a denominator), "
                    "bound the parameters, or check the recorded inputs' units")
        return out

    def _who(self) -> str:
        return f"model {type(self).__name__}" + (f" '{self.name}'" if self.name else "")

    def _state_text(self, x: np.ndarray) -> str:
        return "{" + ", ".join(f"{n}={v:.6g}" for n, v in zip(self.state_names, x, strict=True)) + "}"

    # -- Jacobians (override with analytic ones where available) ---------------------------------
    def jacobian(self, which: str, x: np.ndarray, u: np.ndarray, p: ParameterBatch,
                 t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Derivatives of ``f`` or ``h`` (``which``) with respect to the state and to *every*
        parameter (declaration order): ``((B, k, n), (B, k, n_params))`` with ``k`` the number of
        states (``f``) or outputs (``h``).

        The default differentiates numerically in one batched call: by complex step when
        :attr:`complex_step` (exact to rounding), else by central differences with a relative
        step. Override with analytic Jacobians where they are cheaper (``check_model`` compares
        an override with this default).
        """
        x = np.asarray(x)
        b, n = x.shape
        P = p.array.shape[1]
        k = n + P
        tk = np.repeat(np.asarray(t), k) if np.ndim(t) else t     # an array of times per row
        xs = np.repeat(x[:, None, :], k, axis=1).astype(complex if self.complex_step else float)
        ps = np.repeat(p.array[:, None, :], k, axis=1).astype(xs.dtype)
        us = np.repeat(np.asarray(u)[:, None, :], k, axis=1).reshape(b * k, -1)
        if self.complex_step:
            ar = np.arange(n)
            xs[:, ar, ar] += 1j * _CS_STEP
            ap = np.arange(P)
            ps[:, n + ap, ap] += 1j * _CS_STEP
            out = self.evaluate(which, xs.reshape(b * k, n), us,
                                ParameterBatch(p.names, ps.reshape(b * k, P)), tk)
            d = np.imag(out).reshape(b, k, -1) / _CS_STEP
        else:
            hx = 1e-6 * np.maximum(np.abs(x), 1.0)
            hp = 1e-6 * np.maximum(np.abs(p.array), 1.0)
            steps = np.concatenate([hx, hp], axis=1)                  # (b, k)
            xp, xm, pp, pm = xs.copy(), xs.copy(), ps.copy(), ps.copy()
            ar, ap = np.arange(n), np.arange(P)
            xp[:, ar, ar] += hx
            xm[:, ar, ar] -= hx
            pp[:, n + ap, ap] += hp
            pm[:, n + ap, ap] -= hp
            both = self.evaluate(which, np.concatenate([xp, xm]).reshape(2 * b * k, n),
                                 np.concatenate([us, us]),
                                 ParameterBatch(p.names, np.concatenate([pp, pm]).reshape(2 * b * k, P)),
                                 np.concatenate([tk, tk]) if np.ndim(t) else t
                                 ).reshape(2, b, k, -1)
            d = (both[0] - both[1]) / (2 * steps[..., None])
        d = np.swapaxes(d, 1, 2)                                      # (b, out, k)
        return d[:, :, :n], d[:, :, n:]

    def check_complex_step(self, x: np.ndarray, u: np.ndarray, p: ParameterBatch,
                           t: float = 0.0) -> None:
        """A :class:`ModelError` if :attr:`complex_step` is set but ``f`` or ``h`` drops the
        imaginary part (``abs``, ``np.real``, ``float()``, ``astype(float)``, comparisons): the
        complex-step derivatives with respect to the states and free parameters are then zero
        or wrong, and the sensitivities, estimates and their std with them -- silently. Compared
        with central differences at one point (``x`` ``(n,)``, ``u`` ``(m,)``, the first row of
        ``p``); the simulator checks once, at the start of its first sensitivities."""
        if not self.complex_step:
            return
        import warnings
        x1 = np.asarray(np.real(x), dtype=float).reshape(1, -1)
        u1 = np.asarray(np.real(u), dtype=float).reshape(1, -1)
        p1 = ParameterBatch(p.names, np.real(p.array[:1]).astype(float))
        n, free = x1.shape[1], self.parameters.free_index
        cols = np.r_[np.arange(n), n + free]
        base = np.concatenate([x1, p1.array], axis=1)[0]
        h = 1e-6 * np.maximum(np.abs(base[cols]), 1.0)
        z = np.repeat(base[None], 2 * cols.size, axis=0)
        z[2 * np.arange(cols.size), cols] += h
        z[2 * np.arange(cols.size) + 1, cols] -= h
        zu = np.repeat(u1, z.shape[0], axis=0)
        for which in ("f", "h"):
            with warnings.catch_warnings():     # numpy's ComplexWarning: the fault itself
                warnings.simplefilter("ignore")
                jx, jp = NonlinearModel.jacobian(self, which, x1, u1, p1, t)
            cs = np.concatenate([jx[0], jp[0][:, free]], axis=1)
            out = self.evaluate(which, z[:, :n], zu, ParameterBatch(p.names, z[:, n:]), t)
            cd = (out[0::2] - out[1::2]).T / (2 * h)
            level = np.abs(self.evaluate(which, x1, u1, p1, t)).max() + 1.0
            bad = np.abs(cs - cd) > 1e-4 * np.abs(cd) + 1e-9 * level / h
            if bad.any():
                i, j = np.argwhere(bad)[0]
                rows = self.state_names if which == "f" else self.output_names
                wrt = (self.state_names + [self.parameters.names[k] for k in free])[j]
                raise ModelError(
                    f"{which}'s complex-step derivative d {rows[i]} / d {wrt} is {cs[i, j]:.6g}, "
                    f"central differences give {cd[i, j]:.6g}: {which}(x, u, p, t) drops the "
                    "imaginary part of its arguments (abs, np.real, float(), astype(float), "
                    "np.maximum, comparisons), so every sensitivity through it would be wrong",
                    source=self._who(), field="complex_step",
                    fix="write f and h with plain arithmetic (e.g. x * np.sign(x.real) for |x|),"
                        " or set complex_step = False on the class (central differences)")

    # -- records ----------------------------------------------------------------------------------
    def initial_state(self, data: TimeSeriesData | None = None) -> np.ndarray:
        """Start of the simulation, ``(n,)``: each state recorded as an output channel of the
        same name takes the record's first sample (absolute, :func:`absolute_record`); the
        others :meth:`default_state`. Estimators may estimate it (``estimate_x0``)."""
        x0 = np.asarray(self.default_state(), dtype=float).copy()
        if data is None:
            return x0
        rec = absolute_record(data)
        for i, s in enumerate(self.state_names):
            if s in rec.output_names:
                x0[i] = rec.outputs[0, rec.output_names.index(s)]
        return x0

    def default_state(self) -> np.ndarray:
        """Initial state where the record does not give one. Default: zeros."""
        return np.zeros(len(self.state_names))

    def record_inputs(self, data: TimeSeriesData) -> np.ndarray:
        """The model's inputs ``(N, m)`` from a record, absolute, in ``input_names`` order (a
        named error naming the missing channel)."""
        rec = absolute_record(data).with_model_inputs(self.input_names, self.constant_inputs)
        return rec.inputs


def _at(t: Any, row: int) -> str:
    """`` at t = ... s`` for a scalar time or row ``row`` of an array of times."""
    tt = np.asarray(t)
    if tt.ndim == 0:
        return f" at t = {float(tt):g} s"
    return f" at t = {float(tt.ravel()[min(row, tt.size - 1)]):g} s"


def absolute_record(data: TimeSeriesData) -> TimeSeriesData:
    """The record with the trim a data source removed (``metadata["trim"]``) added back: the
    absolute signals a nonlinear model needs (a rate whose trim was kept, ``trim_zero``, is
    already absolute)."""
    trim = data.metadata.get("trim") or {}
    if not trim:
        return data
    ui = np.array([trim.get(n, 0.0) for n in data.input_names])
    yo = np.array([trim.get(n, 0.0) for n in data.output_names])
    meta = {k: v for k, v in data.metadata.items() if k != "trim"}
    meta["trim_restored"] = dict(trim)
    return TimeSeriesData(data.t, data.inputs + ui, data.outputs + yo, data.input_names,
                          data.output_names, data.input_units, data.output_units,
                          data.noise_std, meta)


def is_nonlinear(model: Any) -> bool:
    """Whether ``model`` is a :class:`NonlinearModel` (estimators branch on this once)."""
    return isinstance(model, NonlinearModel)
