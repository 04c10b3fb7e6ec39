"""The :class:`Model` interface: named parameters in, a state-space system and its frequency
response out.

A model only says how its parameters become ``A, B, C, D`` (:meth:`Model.assemble`); the base
class derives everything estimators need from that: batched state-space matrices, frequency
responses for a batch of parameter sets, and their exact sensitivities. Estimators never know
which model they fit.
"""

from __future__ import annotations

import contextlib
import hashlib
import pickle
from abc import ABC, abstractmethod
from collections import OrderedDict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..lti.engine import SchurFrequencyResponse
from ..lti.statespace import StateSpace, _check_omega
from .arguments import omega_values, theta_values
from .errors import ParameterError
from .parameters import ParameterSet
from .sampling import sampled_response

_CS_STEP = 1e-30

# A, B, C, D (or their derivatives, or batches of them)
_Matrices = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _four(mats: Iterable[np.ndarray]) -> _Matrices:
    """The four arrays of an ``A, B, C, D``-ordered iterable as a typed 4-tuple."""
    a, b, c, d = mats
    return a, b, c, d


#: linearizations shared between equal model instances (see Model.share_linearization), newest last
_SHARED_LINEARIZATIONS: OrderedDict = OrderedDict()
_SHARED_MAX = 32


@dataclass
class _Linearization:
    """Derivatives of A, B, C, D with respect to the free parameters at the current values."""

    ss0: StateSpace
    dA: np.ndarray      # (k, n, n)
    dB: np.ndarray
    dC: np.ndarray
    dD: np.ndarray
    affine: bool        # A(theta) = A0 + sum_k dA_k (theta_k - theta0_k) exactly
    p_index: np.ndarray  # states whose rows/columns vary with the free parameters
    theta0: np.ndarray      # free-parameter values at the linearization point
    p_rows: np.ndarray      # states whose rows of A or B vary (row-partition engine)
    # frequency-response engines of this linearization, by frequency grid (see Model._engine)
    engines: dict = field(default_factory=dict, repr=False)


class Model(ABC):
    """Abstract estimation model.

    Subclasses set ``self.parameters`` (a :class:`~aeframe.core.parameters.ParameterSet`) in
    ``__init__`` and implement :meth:`assemble`. Everything else is derived.

    Notes
    -----
    :meth:`assemble` should be written with plain numpy arithmetic so that complex parameter
    values pass through (complex-step differentiation gives exact sensitivities); a model that
    casts to float still works, with central finite differences instead.
    """

    #: registry name, set when the class is registered
    name: ClassVar[str] = ""

    parameters: ParameterSet

    @abstractmethod
    def assemble(self, values: Mapping[str, complex]) -> StateSpace:
        """State-space system for the given values of *all* parameters (free and fixed)."""

    def assemble_batch(self, values: Mapping[str, np.ndarray]) -> StateSpace:
        """State-space matrices for a batch: ``values[name]`` is an array ``(batch,)`` (or a scalar
        shared by the whole batch); returns a :class:`StateSpace` with arrays ``(batch, ...)``.

        The default assembles one parameter set at a time; models whose :meth:`assemble` is
        written with batch-aware array operations override this with one call (values may be
        complex: complex-step derivatives of a whole batch come from one call too).
        """
        lead = np.broadcast_shapes(*(np.shape(x) for x in values.values()))
        b = int(np.prod(lead))
        cols = {n: np.broadcast_to(np.asarray(x), lead).reshape(b) for n, x in values.items()}
        sss = [self.assemble({n: c[i] for n, c in cols.items()}) for i in range(b)]
        mats = [np.stack([np.asarray(getattr(s, m)) for s in sss]) for m in "ABCD"]
        ss = sss[0]
        A, B, C, D = (x.reshape(lead + x.shape[1:]) for x in mats)
        return StateSpace(A, B, C, D, state_names=ss.state_names, input_names=ss.input_names,
                          output_names=ss.output_names, output_units=ss.output_units,
                          input_units=ss.input_units)

    # -- descriptive ------------------------------------------------------------------------------
    @property
    def free_names(self) -> list[str]:
        return self.parameters.free_names

    @property
    def theta0(self) -> np.ndarray:
        """Current values of the free parameters."""
        return self.parameters.theta

    @property
    def output_names(self) -> list[str]:
        # channel names do not depend on parameter values: reuse the cached linearization's system
        return list(self._linearization().ss0.output_names)

    @property
    def input_names(self) -> list[str]:
        return list(self._linearization().ss0.input_names)

    @property
    def constant_inputs(self) -> list[str]:
        """Input channels that are identically 1 (offsets and biases act through them); data
        sources and estimators supply them, they are not recorded. Default: none."""
        return []

    def delay_parameters(self) -> dict[str, str]:
        """``{input name: parameter name}`` for every parameter named ``delay_<input>``."""
        names = set(self.parameters.names)
        return {u: f"delay_{u}" for u in self.input_names if f"delay_{u}" in names}

    def input_delays(self, theta=None) -> np.ndarray:
        r"""Time delay (s) of every input at ``theta``: ``(n_in,)`` or ``(batch, n_in)``.

        A delay :math:`\tau_u` (parameter ``delay_<u>``) multiplies input column *u* of the
        frequency response by :math:`e^{-j\omega\tau_u}`; the state space itself carries no
        delay, so time-domain simulators and estimators apply it to the input signal
        (:func:`aeframe.signals.simulation.simulate_delayed`).
        """
        full, batched = self._full_vectors(theta)
        names = self.parameters.names
        tau = np.zeros((full.shape[0], len(self.input_names)))
        for j, u in enumerate(self.input_names):
            p = f"delay_{u}"
            if p in self.parameters:
                tau[:, j] = full[:, names.index(p)]
        return tau if batched else tau[0]

    def _delay_factor(self, w: np.ndarray, theta) -> np.ndarray | None:
        """``e^{-j omega tau}`` as ``(batch, n_freq, 1, n_in)``, or None without delays."""
        if not self.delay_parameters():
            return None
        tau = np.atleast_2d(self.input_delays(theta))
        return np.exp(-1j * np.asarray(w, dtype=float)[None, :, None, None] * tau[:, None, None, :])

    def _apply_delays(self, w, theta, H, dH=None):
        F = self._delay_factor(w, theta)
        if F is None:
            return H, dH
        batched = H.ndim == 4
        Fb = F if batched else F[0]
        H = H * Fb
        if dH is not None:
            dH = dH * Fb[..., None]
            free = self.free_names
            wj = -1j * np.asarray(w, dtype=float)[:, None]
            for j, u in enumerate(self.input_names):
                p = f"delay_{u}"
                if p in free:
                    k = free.index(p)
                    dH[..., j, k] = dH[..., j, k] + wj * H[..., j]
        return H, dH

    def _sampled_response(self, w, theta, sample_time: float, input_hold: str,
                          measured_inputs, jacobian: bool
                          ) -> tuple[np.ndarray, np.ndarray | None]:
        """The sampled response (:func:`aeframe.core.sampling.sampled_response`)."""
        return sampled_response(self, w, theta, sample_time, input_hold, measured_inputs,
                                jacobian)

    def describe(self) -> str:
        return f"{type(self).__name__} '{self.name}'\n{self.parameters.table()}"

    def context(self) -> dict[str, Any]:
        """Facts about the model worth recording beside a result (``aircraft`` name, an
        ``eq4_prediction`` of the rigid derivatives, ...). Default: none."""
        return {}

    def free(self, names: Iterable[str]) -> Model:
        """Free the named parameters (estimate them). Returns ``self`` for chaining."""
        self.parameters.set_free(list(names), True)
        return self

    def fix(self, names: Iterable[str]) -> Model:
        """Fix the named parameters at their current values. Returns ``self``."""
        self.parameters.set_free(list(names), False)
        return self

    # -- parameter vectors -------------------------------------------------------------------------
    def _theta(self, theta) -> np.ndarray | None:
        """``theta`` as floats, ``None`` kept (:func:`aeframe.core.arguments.theta_values`)."""
        if theta is None or (isinstance(theta, np.ndarray) and theta.dtype.kind in "fiu"):
            return theta            # the estimators' hot path: nothing to check
        return theta_values(theta, self.free_names, self.theta0, self.parameters.names)

    def _full_vectors(self, theta) -> tuple[np.ndarray, bool]:
        base = self.parameters.full_vector()
        idx = self.parameters.free_index
        if theta is None:
            return base[None], False
        th = np.asarray(self._theta(theta), dtype=float)
        batched = th.ndim == 2
        th2 = np.atleast_2d(th)
        if th2.ndim != 2 or th2.shape[1] != idx.size:
            raise ParameterError(
                f"theta has shape {th.shape}; expected ({idx.size},) or (batch, {idx.size}) for the "
                f"free parameters {self.free_names}", field="theta",
                fix="pass one value per free parameter, in model.free_names order")
        full = np.repeat(base[None], th2.shape[0], axis=0)
        full[:, idx] = th2
        return full, batched

    def _values(self, vec) -> dict[str, complex]:
        return dict(zip(self.parameters.names, vec, strict=True))

    # -- state space --------------------------------------------------------------------------------
    def statespace(self, theta=None) -> StateSpace:
        """State-space system at ``theta`` (free-parameter values; default: current values)."""
        full, batched = self._full_vectors(theta)
        if batched:
            raise ParameterError("statespace() takes one parameter set", field="theta",
                                 fix="use statespace_batch() for a batch")
        return self.assemble(self._values(full[0]))

    def to_control(self, theta=None) -> Any:
        """The state-space system at ``theta`` as a python-control ``StateSpace``.

        python-control is an optional dependency (``pip install control``); state, input and
        output names become the system's labels. Units are not carried.

        Parameters
        ----------
        theta
            Free-parameter values, shape ``(n_free,)``; default: the current values.
        """
        from .optional import require
        ct = require("control", "Model.to_control()")
        ss = self.statespace(theta)
        A, B, C, D = (np.asarray(getattr(ss, m), dtype=float) for m in "ABCD")
        labels = {k: list(v) for k, v in (("states", ss.state_names), ("inputs", ss.input_names),
                                          ("outputs", ss.output_names)) if v}
        return ct.ss(A, B, C, D, **labels)

    def statespace_batch(self, theta) -> _Matrices:
        """Batched ``A, B, C, D`` for ``theta`` of shape ``(batch, n_free)``."""
        lin = self._linearization()
        if lin.affine:
            d, _ = self._offsets(lin, np.atleast_2d(theta))
            ss = lin.ss0
            k = d.shape[1]
            return _four(m0 + (d @ dm.reshape(k, m0.size)).reshape((d.shape[0],) + m0.shape)
                         for m0, dm in ((ss.A, lin.dA), (ss.B, lin.dB), (ss.C, lin.dC),
                                        (ss.D, lin.dD)))
        full, _ = self._full_vectors(np.atleast_2d(theta))
        ss = self.assemble_batch(self._batch_values(full))
        return _four(np.asarray(getattr(ss, m), dtype=float) for m in "ABCD")

    def _batch_values(self, full: np.ndarray) -> dict[str, np.ndarray]:
        """``{name: column}`` of full parameter vectors ``(..., n_params)`` for
        :meth:`assemble_batch`: free parameters as arrays, fixed ones as scalars (the same for
        every set, so a batch-aware assembly broadcasts them)."""
        names = self.parameters.names
        # fixed values as Python scalars from the first set (the same in all), free ones as arrays
        out = dict(zip(names, full.reshape(-1, full.shape[-1])[0].tolist(), strict=True))
        for i in self.parameters.free_index.tolist():
            out[names[i]] = full[..., i]
        return out

    def _batch_value_and_jacobian(self, full: np.ndarray) -> tuple[np.ndarray, ...]:
        """``A, B, C, D`` ``(b, ...)`` and their derivatives ``(b, k, ...)`` at full vectors
        ``(b, n_params)`` from one complex-step :meth:`assemble_batch` call over ``k x b`` sets
        (falls back to one set at a time for models that drop imaginary parts)."""
        idx = self.parameters.free_index
        k = idx.size
        if k:
            z = np.repeat(full[None].astype(complex), k, axis=0)        # (k, b, n_params)
            z[np.arange(k), :, idx] += 1j * _CS_STEP
            ss = self.assemble_batch(self._batch_values(z))
            mats = [np.asarray(getattr(ss, m)) for m in "ABCD"]
            if np.iscomplexobj(mats[0]):
                # values from a real assembly: complex arithmetic rounds differently in the last
                # bit, and the engine compares the rows it holds fixed exactly
                real = self.assemble_batch(self._batch_values(full))
                vals = [np.asarray(getattr(real, m), dtype=float) for m in "ABCD"]
                ders = [np.moveaxis(np.imag(m) / _CS_STEP, 0, 1) for m in mats]
                return (*vals, *ders)
        per_set = [self._value_and_jacobian_at(v) for v in full]
        return tuple(np.stack([s[m] for s in per_set]) for m in range(8))

    def _offsets(self, lin: _Linearization, theta) -> tuple[np.ndarray, bool]:
        """``theta - theta0`` as ``(batch, n_free)`` and whether ``theta`` was batched; the same
        shape rules and error as :meth:`_full_vectors`."""
        k = lin.theta0.size
        if theta is None:
            return np.zeros((1, k)), False
        th = np.asarray(self._theta(theta), dtype=float)
        th2 = np.atleast_2d(th)
        if th2.ndim != 2 or th2.shape[1] != k:
            raise ParameterError(
                f"theta has shape {th.shape}; expected ({k},) or (batch, {k}) for the "
                f"free parameters {self.free_names}", field="theta",
                fix="pass one value per free parameter, in model.free_names order")
        return th2 - lin.theta0, th.ndim == 2

    def _value_and_jacobian_at(self, vec: np.ndarray) -> tuple[np.ndarray, ...]:
        """``A, B, C, D`` and their derivatives at one full vector with ``n_free`` assemblies
        (not ``n_free + 1``): the real part of a complex-step assembly is the value, to
        ``O(step^2)``. Falls back to :meth:`_jacobian_at` for models that drop imaginary parts."""
        idx = self.parameters.free_index
        if idx.size:
            vals: list[np.ndarray] = []
            ders: list[list[np.ndarray]] = []
            for i in idx:
                v = vec.astype(complex)
                v[i] += 1j * _CS_STEP
                ss = self.assemble(self._values(v))
                mats = [np.asarray(getattr(ss, m)) for m in "ABCD"]
                if not np.iscomplexobj(mats[0]):
                    break
                if not vals:
                    vals = [np.real(m) for m in mats]
                ders.append([np.imag(m) / _CS_STEP for m in mats])
            else:
                return (*vals, *(np.stack([d[j] for d in ders]) for j in range(4)))
        ss = self.assemble(self._values(vec))
        return (*(np.asarray(getattr(ss, m), dtype=float) for m in "ABCD"),
                *(np.real(j) for j in self._jacobian_at(vec)))

    def _jacobian_at(self, vec: np.ndarray) -> _Matrices:
        """d(A,B,C,D)/d theta at one full vector, by complex step (exact) or central differences."""
        idx = self.parameters.free_index
        if idx.size and type(self).assemble_batch is not Model.assemble_batch:
            # a batch-aware model: all complex steps in one call (the same numbers as one
            # assembly per step, in a fraction of the time)
            z = np.repeat(vec[None].astype(complex), idx.size, axis=0)
            z[np.arange(idx.size), idx] += 1j * _CS_STEP
            ss = self.assemble_batch(self._batch_values(z))
            if np.iscomplexobj(ss.A):
                return _four(np.imag(np.asarray(getattr(ss, m))) / _CS_STEP for m in "ABCD")
        out = []
        for i in idx:
            v = vec.astype(complex)
            v[i] += 1j * _CS_STEP
            ss = self.assemble(self._values(v))
            if np.iscomplexobj(ss.A):
                out.append([np.imag(getattr(ss, m)) / _CS_STEP for m in "ABCD"])
            else:   # assemble() dropped the imaginary part: fall back to central differences
                h = 1e-6 * max(abs(vec[i]), 1.0)
                vp, vm = vec.copy(), vec.copy()
                vp[i] += h
                vm[i] -= h
                sp, sm = self.assemble(self._values(vp)), self.assemble(self._values(vm))
                out.append([(np.asarray(getattr(sp, m)) - np.asarray(getattr(sm, m))) / (2 * h)
                            for m in "ABCD"])
        if not out:
            ss = self.assemble(self._values(vec))
            return _four(np.zeros((0,) + np.shape(getattr(ss, m))) for m in "ABCD")
        return _four(np.stack([o[k] for o in out]) for k in range(4))

    def _linearization(self) -> _Linearization:
        # O(1) check first: the same ParameterSet at the same version (bumped by every edit of a
        # member Parameter and every add), so the key below -- free names and values -- is
        # unchanged too. The version is read before the key is built: an edit in between only
        # makes the memo stale.
        ps = self.parameters
        stamp = ps.version
        memo = self.__dict__.get("_lin_memo")
        if memo is not None and memo[0] is ps and memo[1] == stamp:
            return memo[2]
        key = (tuple(self.free_names), ps.full_vector().tobytes())
        cache = self.__dict__.setdefault("_lin_cache", {})
        if key in cache:
            self._lin_memo = (ps, stamp, cache[key])
            return cache[key]
        shared_key = self._share_key(key)
        lin = _SHARED_LINEARIZATIONS.get(shared_key) if shared_key is not None else None
        if lin is not None:       # another instance of the same model: reuse it and its engines
            with contextlib.suppress(KeyError):     # (another thread may have evicted it)
                _SHARED_LINEARIZATIONS.move_to_end(shared_key)
            cache[key] = lin
            self._lin_memo = (ps, stamp, lin)
            return lin
        vec = self.parameters.full_vector()
        ss0 = self.assemble(self._values(vec))
        A0, B0, C0, D0 = (np.asarray(getattr(ss0, m), dtype=float) for m in "ABCD")
        ss0 = StateSpace(A0, B0, C0, D0, state_names=ss0.state_names, input_names=ss0.input_names,
                         output_names=ss0.output_names, output_units=ss0.output_units,
                         input_units=ss0.input_units)
        jac0 = self._jacobian_at(vec)
        # Affine test: the Jacobian at a perturbed point equals the one at theta0 to rounding.
        idx = self.parameters.free_index
        affine = True
        pattern = [np.abs(j) > 0 for j in jac0]
        if idx.size:
            rng = np.random.default_rng(12345)
            v1 = vec.copy()
            lo, hi = self.parameters.bounds
            step = 1e-2 * (np.abs(vec[idx]) + 1.0) * rng.choice([-1.0, 1.0], idx.size)
            v1[idx] = np.clip(vec[idx] + step, lo, hi)
            jac1 = self._jacobian_at(v1)
            for j0, j1, pat in zip(jac0, jac1, pattern, strict=True):
                scale = max(np.max(np.abs(j0), initial=0.0), 1e-300)
                if np.max(np.abs(j1 - j0), initial=0.0) > 1e-9 * scale:
                    affine = False
                pat |= np.abs(j1) > 0
        dA, dB, dC, _ = pattern
        ns = ss0.A.shape[0]
        varying = np.zeros(ns, bool)
        if dA.size:
            varying |= dA.any(axis=(0, 2)) | dA.any(axis=(0, 1))
            varying |= dB.any(axis=(0, 2))
            varying |= dC.any(axis=(0, 1))
        rows = np.zeros(ns, bool)
        if dA.size:
            rows |= dA.any(axis=(0, 2)) | dB.any(axis=(0, 2))
        lin = _Linearization(ss0, *jac0, affine=affine, p_index=np.flatnonzero(varying),
                             theta0=vec[idx], p_rows=np.flatnonzero(rows))
        if len(cache) > 8:
            cache.clear()
        cache[key] = lin
        self._lin_memo = (ps, stamp, lin)
        if shared_key is not None:
            _SHARED_LINEARIZATIONS[shared_key] = lin
            while len(_SHARED_LINEARIZATIONS) > _SHARED_MAX:
                _SHARED_LINEARIZATIONS.popitem(last=False)
        return lin

    #: whether instances that are equal in every attribute (see :meth:`_share_key`) share one
    #: linearization and its frequency-response engines (a study fits the same model hundreds of
    #: times, each fit on a new instance); opt-in, for models whose :meth:`assemble` depends on
    #: nothing but their attributes and parameter values
    share_linearization: ClassVar[bool] = False

    def _share_key(self, key) -> bytes | None:
        """Fingerprint of everything :meth:`assemble` may depend on: the class, every attribute
        but the parameters and the caches (pickled, so an option added later is covered without
        being listed), and the parameter names, values, bounds and free set; ``None`` when not
        shared or not picklable."""
        if not self.share_linearization:
            return None
        state = {k: v for k, v in vars(self).items() if k != "parameters" and not k.startswith("_lin")}
        ps = self.parameters
        lo, hi = ps.bounds
        try:
            blob = pickle.dumps((type(self).__module__, type(self).__qualname__, state, ps.names,
                                 key, lo.tobytes(), hi.tobytes()), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:      # an unpicklable attribute: no sharing, nothing else changes
            return None
        return hashlib.sha256(blob).digest()

    # -- frequency responses ---------------------------------------------------------------------
    def _engine(self, omega: np.ndarray) -> tuple[_Linearization, SchurFrequencyResponse]:
        lin = self._linearization()
        w = np.asarray(omega, dtype=float)
        # engines live on their linearization, keyed by the grid's bytes (a 1-D key fixes the
        # length); a grid found there was checked when its engine was built
        key = w.tobytes() if w.ndim == 1 else None
        eng = lin.engines.get(key)
        if eng is None:
            w = _check_omega(w)
            ss = lin.ss0
            if lin.affine or not lin.p_rows.size:
                p = lin.p_index if lin.p_index.size else np.arange(min(2, ss.A.shape[0]))
                eng = SchurFrequencyResponse(ss.A, ss.B, ss.C, ss.D, p, w)
                if lin.affine:   # False when derivatives leak outside the p blocks: general route
                    eng.set_linear(lin.dA, lin.dB, lin.dC, lin.dD)
            else:   # non-affine: Schur complement on the rows that vary (A_pe may vary per set)
                eng = SchurFrequencyResponse(ss.A, ss.B, ss.C, ss.D, lin.p_rows, w,
                                             row_partition=True)
            if len(lin.engines) > 8:
                lin.engines.clear()
            lin.engines[key] = eng
        return lin, eng

    def frequency_response(self, omega, theta=None, *, sample_time: float | None = None,
                           input_hold: str = "zoh-mid",
                           measured_inputs: Iterable[str] | None = None) -> np.ndarray:
        """Complex frequency response at ``omega`` (rad/s).

        Parameters
        ----------
        omega
            Frequencies, 1-D, rad/s.
        theta
            Free-parameter values, shape ``(n_free,)`` or ``(batch, n_free)``, or a mapping
        ``{free name: value}`` (the others at their current values); default current.
        sample_time
            For data transformed from a record sampled every ``sample_time`` s with held
            inputs (outputs by the rectangle rule, the input by its hold's exact transform,
            :func:`aeframe.signals.fourier.time_to_frequency`): the response those transforms
            see, exactly -- the sampled-data transfer function over the hold's factor
            (:mod:`aeframe.lti.held`) -- in the held inputs' columns. Frequencies must lie
            at or below the Nyquist frequency ``pi/sample_time`` (else a named ``InputError``).
            Default: the continuous response.
        input_hold
            The record's hold with ``sample_time``: ``"zoh-mid"`` (the command changes halfway
            between samples, aeframe's simulations) or ``"zoh"`` (at the samples).
        measured_inputs
            With ``sample_time``: the inputs that are measured, continuous signals (transformed
            by the cubic rule, ``time_to_frequency(measured=...)``), whose columns are the
            continuous response; ``[]`` for every input held. Default: the model's own
            ``measured_inputs`` (``V``, ``theta`` of a model that takes them as known inputs).
            :func:`aeframe.core.sampling.sampled_response_options` reads it from the data.

        Returns
        -------
        numpy.ndarray
            Shape ``(n_freq, n_out, n_in)``, or ``(batch, n_freq, n_out, n_in)`` for batched theta.

        Bad ``omega`` (a scalar is ``[w]``) or ``theta``: a named ``InputError``/``ParameterError``.
        """
        omega = omega_values(omega)
        theta = self._theta(theta)
        if sample_time is not None:
            H, _ = self._sampled_response(omega, theta, sample_time, input_hold, measured_inputs,
                                          False)
            return H if theta is not None and np.ndim(theta) == 2 else H[0]
        H, _, batched = self._continuous_response(omega, theta, False)
        return H if batched else H[0]

    def sensitivities(self, omega, theta=None, *, sample_time: float | None = None,
                      input_hold: str = "zoh-mid", measured_inputs: Iterable[str] | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Frequency response and its exact derivatives with respect to the free parameters
        (``sample_time``, ``input_hold``, ``measured_inputs`` as in :meth:`frequency_response`).

        Returns
        -------
        H : numpy.ndarray
            As :meth:`frequency_response`.
        dH : numpy.ndarray
            ``dH[..., k] = dH/dtheta_k``, shape ``H.shape + (n_free,)``.
        """
        omega = omega_values(omega)
        theta = self._theta(theta)
        if sample_time is not None:
            H, dH = self._sampled_response(omega, theta, sample_time, input_hold, measured_inputs,
                                           True)
            assert dH is not None
            return (H, dH) if theta is not None and np.ndim(theta) == 2 else (H[0], dH[0])
        H, dH, batched = self._continuous_response(omega, theta, True)
        assert dH is not None
        return (H, dH) if batched else (H[0], dH[0])

    def _continuous_response(self, omega, theta, jacobian: bool
                             ) -> tuple[np.ndarray, np.ndarray | None, bool]:
        """``(H, dH or None, batched)`` of the continuous response, ``H`` batched, delays
        included (:meth:`frequency_response`, :meth:`sensitivities`; ``omega`` and ``theta``
        already checked)."""
        lin, eng = self._engine(omega)
        if not jacobian:
            if eng.linear:
                delta, batched = self._offsets(lin, theta)
                H = eng.evaluate_linear(delta)
            else:
                batched = theta is not None and np.ndim(theta) == 2
                A, B, C, D = self.statespace_batch(self.theta0 if theta is None else theta)
                if eng.row_partition:
                    H = eng.evaluate_varying(A, B, C, D)
                else:
                    App, Bp, Cp = eng.blocks(A, B, C)
                    H = eng.evaluate(App, Bp, Cp, D)
            H, _ = self._apply_delays(omega, theta, H)
            return H, None, batched
        if eng.linear:
            delta, batched = self._offsets(lin, theta)
            H, dH = eng.evaluate_linear_with_jacobian(delta)
            H, dH = self._apply_delays(omega, theta, H, dH)
            return H, dH, batched
        batched = theta is not None and np.ndim(theta) == 2
        th = np.atleast_2d(self.theta0 if theta is None else theta)
        if lin.affine:
            A, B, C, D = self.statespace_batch(th)
            dA, dB, dC, dD = lin.dA, lin.dB, lin.dC, lin.dD
        else:
            full, _ = self._full_vectors(th)
            A, B, C, D, dA, dB, dC, dD = self._batch_value_and_jacobian(full)
            if eng.row_partition:
                H, dH = eng.evaluate_varying_with_jacobian(A, B, C, D, dA, dB, dC, dD)
                H, dH = self._apply_delays(omega, theta, H, dH)
                return H, dH, batched
        App, Bp, Cp = eng.blocks(A, B, C)
        dApp, dBp, dCp = eng.blocks(dA, dB, dC)
        H, dH = eng.evaluate_with_jacobian(App, Bp, Cp, D, dApp, dBp, dCp, dD)
        H, dH = self._apply_delays(omega, theta, H, dH)
        return H, dH, batched

    # -- state-space derivatives (time-domain estimators) -----------------------------------------
    def statespace_jacobian(self, theta=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact derivatives of ``A, B, C, D`` with respect to the free parameters at ``theta``.

        Parameters
        ----------
        theta
            Free-parameter values, shape ``(n_free,)``; default: current values.

        Returns
        -------
        dA, dB, dC, dD : numpy.ndarray
            Stacked over the free parameters: ``dA[k] = dA/dtheta_k`` of shape ``(n_free, n, n)``,
            and likewise ``(n_free, n, n_in)``, ``(n_free, n_out, n)``, ``(n_free, n_out, n_in)``.
            For models affine in their free parameters (every rigid derivative) these are constant
            and come from the cached linearization.
        """
        lin = self._linearization()
        if lin.affine:
            return lin.dA, lin.dB, lin.dC, lin.dD
        full, batched = self._full_vectors(self.theta0 if theta is None else theta)
        if batched:
            raise ParameterError("statespace_jacobian() takes one parameter set", field="theta",
                                 fix="call it once per parameter set")
        return _four(np.asarray(np.real(j), dtype=float) for j in self._jacobian_at(full[0]))
