r"""The time-domain residual problem of a :class:`~aeframe.core.nonlinear.NonlinearModel`: the
same records, nuisance parameters (initial state and output biases per record), noise
relaxation, bounds and result as a linear model's
(:class:`~aeframe.estimation.time_domain.TimeProblem`), with the simulation and its exact output
sensitivities from :class:`~aeframe.signals.nonlinear.NonlinearSimulator` (RK4 at the sample
rate; td-mle's mid-interval hold ``"zoh-mid"`` is the simulator's input averaging
``"average"``).

A nonlinear model sees absolute signals: the trim a data source removed is added back
(:func:`~aeframe.core.nonlinear.absolute_record`) and the initial state starts from the record's
first samples (:meth:`~aeframe.core.nonlinear.NonlinearModel.initial_state`). A trial point whose
simulation diverges costs ``inf`` (the optimizer rejects the step); at the start it is the named
:class:`~aeframe.core.errors.DivergenceError`.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from ..core.errors import DataError, DivergenceError, ParameterError
from ..core.nonlinear import NonlinearModel, absolute_record
from ..signals.nonlinear import NonlinearSimulator
from .time_domain import DELAY_PREFIX, TimePoint, TimeProblem, TimeRecord, time_records

__all__ = ["NonlinearTimeProblem", "nonlinear_records"]


def nonlinear_records(model: NonlinearModel, data: Any, *, hold: str = "auto",
                      estimate_x0: Any = "auto", estimate_bias: Any = "auto",
                      prefix: str = "td-mle") -> list[TimeRecord]:
    """:func:`~aeframe.estimation.time_domain.time_records` of the absolute records, each
    initial state started from the record (or the vector it declares)."""
    items = list(data) if isinstance(data, list | tuple) else [data]
    absolute = [absolute_record(d) if hasattr(d, "metadata") else d for d in items]
    recs = time_records(cast(Any, model), absolute if isinstance(data, list | tuple) else absolute[0],
                        list(model.state_names), hold=hold, estimate_x0=estimate_x0,
                        estimate_bias=estimate_bias, prefix=prefix)
    for r in recs:
        declared = r.data.metadata.get("initial_state")
        if declared is not None and not isinstance(declared, str) \
                and np.size(declared) != len(model.state_names):
            # (a record of another model, e.g. the full one's for a residualized variant: its
            # x0 would otherwise be ignored silently and the simulation start at zero)
            raise DataError(f"the record declares an initial state of {np.size(declared)} "
                            f"values; the model has {len(model.state_names)} states "
                            f"{list(model.state_names)}", field="metadata.initial_state",
                            fix="declare the model's own initial state (or none: the record's "
                                "first samples and the model's default_state())")
        if declared is None or isinstance(declared, str):
            # "trim" (a linear model's zero perturbation) is the record's first sample here
            r.x0_value = model.initial_state(r.data)
    return recs


class NonlinearTimeProblem(TimeProblem):
    """:class:`~aeframe.estimation.time_domain.TimeProblem` for a nonlinear model (the same
    constructor: the model, :func:`nonlinear_records`, the noise mode and floor)."""

    model: NonlinearModel  # type: ignore[assignment]

    def __init__(self, model: NonlinearModel, records: list[TimeRecord], noise: str = "estimate",
                 floor: float = 1e-12, prefix: str = "td-mle") -> None:
        super().__init__(cast(Any, model), records, noise, floor, prefix)

    def _delays(self, theta0: np.ndarray) -> None:
        delays = [p for p in self.model.parameters.names if p.startswith(DELAY_PREFIX)]
        if delays:
            raise ParameterError(f"input delays {delays} are not applied to nonlinear models",
                                 field=delays[0],
                                 fix="delay the input inside the model's f, or drop the "
                                     "parameter")
        self.delay_free: dict[int, int] = {}
        self.delay_fixed = np.zeros(len(self.model.input_names))
        self.any_delay = False

    def _simulators(self) -> list[NonlinearSimulator]:
        sims = self.__dict__.get("_sims")
        if sims is None:
            sims = self._sims = [
                NonlinearSimulator(self.model, r.u, r.dt, t0=float(r.data.t[0]),
                                   hold="average" if r.hold == "zoh-mid" else "zoh",
                                   outputs=r.out_idx) for r in self.recs]
        return sims

    def nuisance_names(self) -> list[str]:
        out: list[str] = []
        for i_r, r in enumerate(self.recs):
            tag = f"[{i_r}]" if len(self.recs) > 1 else ""
            out += [f"x0[{s}]{tag}" for s, f in zip(self.model.state_names, r.x0_free,
                                                    strict=True) if f]
            out += [f"bias[{self.model.output_names[i]}]{tag}"
                    for i, f in zip(r.out_idx, r.bias_free, strict=True) if f]
        return out

    def simulate(self, phi: np.ndarray, sens: bool = True) -> TimePoint:
        k, P = self.k, self.P
        theta = phi[:k]
        out: list[Any] = []
        for i, (r, sim) in enumerate(zip(self.recs, self._simulators(), strict=True)):
            o = self.offsets[i]
            x0, nx = self._x0(phi, i)
            bias = phi[o + nx:o + r.n_nuisance]
            if not sens:
                yhat = sim.simulate(theta, x0)
                yhat[:, r.bias_free] += bias
                out.append((yhat, None))
                continue
            s = sim.sensitivities(theta, x0, x0_free=r.x0_free)
            yhat = s.y.copy()
            yhat[:, r.bias_free] += bias
            N, ny = yhat.shape
            J = np.zeros((N, ny, P))
            J[:, :, :k] = s.dy_dtheta
            J[:, :, o:o + nx] = s.dy_dx0
            for c_, jb in enumerate(np.flatnonzero(r.bias_free)):
                J[:, jb, o + nx + c_] = 1.0
            out.append((yhat, J))
        return TimePoint(out)

    def simulate_batch(self, phi: np.ndarray) -> list[np.ndarray]:
        phi = np.atleast_2d(np.asarray(phi, dtype=float))
        theta = phi[:, :self.k]
        out = []
        for i, (r, sim) in enumerate(zip(self.recs, self._simulators(), strict=True)):
            o = self.offsets[i]
            x0, nx = self._x0(phi, i)
            try:
                y = sim.simulate(theta, x0)
            except DivergenceError:
                # a sampler's walker in a diverging region: infinite residuals for it alone
                y = np.stack([self._one_or_inf(sim, th, x, r) for th, x in
                              zip(theta, np.broadcast_to(x0, (theta.shape[0], x0.shape[-1])),
                                  strict=True)])
            y[:, :, r.bias_free] += phi[:, None, o + nx:o + r.n_nuisance]
            out.append(y)
        return out

    @staticmethod
    def _one_or_inf(sim: NonlinearSimulator, theta: np.ndarray, x0: np.ndarray,
                    r: TimeRecord) -> np.ndarray:
        try:
            return sim.simulate(theta, x0)
        except DivergenceError:
            return np.full(r.y.shape, np.inf)

    def evaluate(self, phi: np.ndarray) -> TimePoint:
        """The point at a trial ``phi``: its outputs now, its Jacobian when the optimizer asks
        for it (an accepted step; a rejected trial costs one simulation); a diverging
        simulation is a point of infinite cost (rejected), not an error."""
        try:
            return _LazyPoint(self, phi, [y for y, _ in self.simulate(phi, False).sims])
        except DivergenceError:
            return TimePoint([(np.full_like(r.y, np.inf), np.zeros(r.y.shape + (self.P,)))
                              for r in self.recs])

    def cost(self, pt: TimePoint) -> float:
        if not isinstance(pt, _LazyPoint):
            return super().cost(pt)
        tot = sum(float(np.sum((r.y - yh) ** 2 / self.R[c]))
                  for r, c, yh in zip(self.recs, self.chan, pt.outputs, strict=True))
        return tot if np.isfinite(tot) else np.inf


class _LazyPoint(TimePoint):
    """A trial point whose Jacobian is simulated on first use (``sims``)."""

    def __init__(self, problem: NonlinearTimeProblem, phi: np.ndarray,
                 outputs: list[np.ndarray]) -> None:
        self._problem, self._phi, self.outputs = problem, np.array(phi, dtype=float), outputs
        self._sims: list[tuple[np.ndarray, np.ndarray | None]] | None = None

    @property
    def sims(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        if self._sims is None:
            self._sims = self._problem.simulate(self._phi, True).sims
        return self._sims

    @sims.setter
    def sims(self, value: list[tuple[np.ndarray, np.ndarray | None]]) -> None:
        self._sims = value
