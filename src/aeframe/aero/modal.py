"""The aeroelastic estimation model family: one class, a partition of the modes.

Every mode of the aircraft is either *dynamic* (kept with its two states), *residualized*
(quasi-static, folded into the other equations by Eq. 4) or *dropped* (truncated). The four
built-in models ``full``, ``truncated``, ``residualized`` and ``rigid`` are this class with
different partitions; the state-space assembly is :func:`aeframe.aero.equations.modal_statespace`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from ..core.errors import ParameterError
from ..core.model import Model
from ..core.names import name_list
from ..core.options import apply_parameter_options
from ..core.parameters import Parameter, ParameterSet
from ..core.priors import Prior
from ..lti.statespace import StateSpace
from .aircraft import Aircraft, load_aircraft
from .equations import (
    CONSTANT_INPUT,
    LONGITUDINAL_STATES,
    OFFSETS,
    RIGID_BODY_OPTIONS,
    ModalSystem,
    _rigid_derivatives,
    equivalent_derivatives,
    longitudinal_derivatives,
    modal_system,
    structure_for,
)


def _parse_modes(spec: Iterable[int] | None, n: int, option: str) -> list[int]:
    if spec is None:
        return []
    if isinstance(spec, int | str):
        spec = [spec]
    out = []
    for m in spec:
        try:
            k = int(m)
        except (TypeError, ValueError):
            raise ParameterError(f"mode number {m!r} is not an integer", field=option,
                                 fix=f"give 1-based mode numbers between 1 and {n}") from None
        if not 1 <= k <= n or isinstance(m, bool):
            raise ParameterError(f"mode {m!r} does not exist (the aircraft has {n} modes)",
                                 field=option, fix=f"give 1-based mode numbers between 1 and {n}")
        if k - 1 in out:
            raise ParameterError(f"mode {k} listed twice", field=option, fix="list each mode once")
        out.append(k - 1)
    return out


_OUTPUT_UNIT = {"alpha": "rad", "q": "rad/s", "a_z": "g", "V": "m/s", "theta": "rad", "a_x": "g",
                "q_dot": "rad/s^2"}


def _option(given: Any, defaults: Mapping[str, Any], key: str, default: Any) -> Any:
    """A model option: the keyword if given, else the aircraft file's [model] value, else default."""
    return given if given is not None else defaults.get(key, default)


def _names(spec: Any, option: str) -> list[str]:
    """A list of state/input/output names (``measured_inputs``, ``biases``, ``delays``)."""
    return name_list(spec, option, f'e.g. {option}=["V", "theta"]', error=ParameterError)


class ModalModel(Model):
    """Short period plus elastic modes, each mode dynamic, residualized or dropped.

    Parameters
    ----------
    aircraft
        :class:`~aeframe.aero.aircraft.Aircraft`, a built-in name or a TOML path.
    dynamic
        1-based numbers of the modes kept with their dynamics.
    residualized
        1-based numbers of the modes treated as quasi-static (Eq. 3). Modes in neither list are
        dropped.
    free
        Parameter names to estimate (default: the rigid derivatives, ``Cz_alpha, Cz_q, Cz_<u>,
        Cm_alpha, Cm_q, Cm_<u>`` for every control effector ``u`` -- the six of the note for the
        one elevator ``delta``). Any aircraft quantity of a
        retained mode (``omega_1``, ``zeta_2``, ``Cz_eta_1``, ``Ceta_1_alpha``, ...) may be named.
    fixed
        Parameter names to hold fixed (applied after ``free``).
    values
        Override parameter values by name (e.g. a starting guess).
    priors
        ``{name: Prior}`` for Bayesian estimators.
    bounds
        ``{name: (lower, upper)}``. Defaults: each rigid derivative its value
        ``± 10·max(|value|, 1)``; ``omega_i`` ``[0.1, 10]`` times its value (physical: an
        unexcited mode's frequency stops at a bound, reported as such); ``zeta_i`` ``[0, 1]``;
        modal masses ``>= 0``.
    rigid_body
        ``"short-period"`` (constant speed, Eqs. 1-2; the default) or ``"longitudinal"``
        (adds the states ``V`` and ``theta``, gravity at the trim attitude, the X force and the
        speed derivatives ``Cx_alpha, Cx_<u>, Cx_V, Cz_V, Cm_V``, free by default; see
        :func:`aeframe.aero.equations.assemble_structure`).
    measured_inputs
        Longitudinal variables (``"V"``, ``"theta"``) that enter as known, recorded inputs
        instead of states (SIDPAC's practice on short records); needs ``"longitudinal"``.
    biases
        ``True`` (every force/moment offset ``Cz_0, Cm_0`` (``Cx_0``) and one measurement bias
        ``bias_<output>`` per output but ``q_dot``, which a record derives from the gyro) or a
        list of offset and output names. They act through the
        constant input ``const`` and are free by default. The frequency domain cannot see them
        (zero frequency is excluded): ``fd-mle`` holds them at their values and says so.
    delays
        ``True`` (every recorded input) or a list of input names: a time delay
        ``delay_<input>`` (s, free, bounds ``[-1, 1]``) on that input, ``e^{-j omega tau}`` in
        the frequency response (:meth:`~aeframe.core.model.Model.input_delays`).
    dynamic_pressure
        ``"constant"`` (default: the aerodynamic terms at the trim's dynamic pressure, the
        linearization) or ``"measured"``: every aerodynamic force and moment term of the
        recorded variables scales with the record's dynamic pressure, as in the aircraft
        (SIDPAC/FVSysID fit nonlinear models for this). The model stays linear: the
        linearization's neglected products :math:`(\bar q(t)/\bar q_0 - 1) x(t)` of the
        recorded ``alpha``, ``q`` and elevator enter as known inputs
        (:data:`~aeframe.aero.equations.SCHEDULED_INPUTS`, computed from the recorded ``V`` by
        :meth:`~aeframe.core.data.TimeSeriesData.with_model_inputs`), with the coefficients of
        those variables; the record needs ``V``. Use it when the airspeed changes by more than
        a few per cent over the manoeuvre (docs/aircraft_file.md: 4 % on the Cm derivatives of
        the HFB-320 record, whose speed varies 105-113 m/s).

    Options the aircraft file's ``[model]`` table gives are the defaults of these five.
    """

    share_linearization = True     # assemble() depends on the attributes and parameters only

    def __init__(self, aircraft: Aircraft | str, *, dynamic: Iterable[int] | None = None,
                 residualized: Iterable[int] | None = None, free: Iterable[str] | None = None,
                 fixed: Iterable[str] | None = None, values: Mapping[str, float] | None = None,
                 priors: Mapping[str, Prior] | None = None,
                 bounds: Mapping[str, tuple[float, float]] | None = None,
                 rigid_body: str | None = None, measured_inputs: Iterable[str] | None = None,
                 biases: bool | Iterable[str] | None = None,
                 delays: bool | Iterable[str] | None = None,
                 dynamic_pressure: str | None = None) -> None:
        self.aircraft = load_aircraft(aircraft)
        n = self.aircraft.n_modes
        defaults = self.aircraft.model_options
        self.rigid_body = _option(rigid_body, defaults, "rigid_body", "short-period")
        if self.rigid_body not in RIGID_BODY_OPTIONS:
            raise ParameterError(f"unknown rigid_body {self.rigid_body!r}", field="rigid_body",
                                 fix=f"use one of {list(RIGID_BODY_OPTIONS)}")
        measured = _names(_option(measured_inputs, defaults, "measured_inputs", []),
                          "measured_inputs")
        bad = [m for m in measured if m not in LONGITUDINAL_STATES]
        if bad:
            raise ParameterError(f"cannot measure {bad}", field="measured_inputs",
                                 fix=f"measured inputs are among {list(LONGITUDINAL_STATES)}")
        if measured and self.rigid_body != "longitudinal":
            raise ParameterError("measured inputs enter the longitudinal equations",
                                 field="measured_inputs", fix='add rigid_body="longitudinal"')
        self.measured_inputs = [m for m in LONGITUDINAL_STATES if m in measured]
        self.dynamic_pressure = _option(dynamic_pressure, defaults, "dynamic_pressure", "constant")
        if self.dynamic_pressure not in ("constant", "measured"):
            raise ParameterError(f"unknown dynamic_pressure {self.dynamic_pressure!r}",
                                 field="dynamic_pressure", fix='use "constant" or "measured"')
        self.dynamic_modes = sorted(_parse_modes(dynamic, n, "dynamic"))
        self.residualized_modes = sorted(_parse_modes(residualized, n, "residualized"))
        both = set(self.dynamic_modes) & set(self.residualized_modes)
        if both:
            raise ParameterError(f"mode(s) {sorted(k + 1 for k in both)} both dynamic and "
                                 "residualized", field="residualized", fix="put each mode in one list")
        self.parameters = self._build_parameters()
        self._add_structure_parameters(_option(biases, defaults, "biases", None),
                                       _option(delays, defaults, "delays", None))
        self.parameters.set_free(self.aircraft.rigid_derivative_names(), True)
        self.parameters.set_free(self._default_free_extra, True)
        apply_parameter_options(self.parameters, free=free, fixed=fixed, values=values,
                                bounds=bounds, priors=priors)

    # Which aircraft quantities a partition can see: dropped modes vanish entirely; residualized
    # modes lose their damping and every eta-dot coefficient that multiplies their own rate.
    def _relevant(self, name: str) -> bool:
        retained = set(self.dynamic_modes) | set(self.residualized_modes)
        parts = name.split("_")
        modes = [int(x) - 1 for x in parts if x.isdigit()]
        if any(m not in retained for m in modes):
            return False
        res = set(self.residualized_modes)
        if parts[0] == "zeta" and modes[0] in res:
            return False
        if "etadot" in parts:
            rate_mode = modes[-1]      # Cz_etadot_i, Cm_etadot_i, Ceta_i_etadot_j: the rate's mode
            if rate_mode in res:
                return False
        return True

    def _build_parameters(self) -> ParameterSet:
        ps = ParameterSet()
        rigid = set(self.aircraft.rigid_derivative_names())
        for name, (value, unit, desc) in self.aircraft.quantities().items():
            if not self._relevant(name):
                continue
            lo, hi = -math.inf, math.inf
            if name in rigid:
                span = 10.0 * max(abs(value), 1.0)
                lo, hi = value - span, value + span
            elif name.startswith("omega_") and value > 0:
                # physical range: a structural mode an order of magnitude off its ground-test
                # frequency is not that mode; an unexcited mode's frequency stops here (and is
                # reported at its bound) instead of running off to 1e76
                lo, hi = 0.1 * value, 10.0 * value
            elif name.split("_")[0] in ("omega", "M"):
                lo = 0.0
            elif name.startswith("zeta_"):
                lo, hi = 0.0, 1.0
            ps.add(Parameter(name, value, unit=unit, lower=lo, upper=hi, description=desc))
        return ps

    def _add_structure_parameters(self, biases, delays) -> None:
        """Parameters of the rigid-body option, offsets, biases and delays (see the class doc)."""
        ac, ps = self.aircraft, self.parameters
        lon = self.rigid_body == "longitudinal"
        extra: list[str] = []
        if lon:
            for d in longitudinal_derivatives(ac.control_names):
                v = ac.derivatives.get(d, 0.0)
                span = 10.0 * max(abs(v), 1.0)
                ps.add(Parameter(d, v, unit="1" if d.endswith("_V") else "1/rad",
                                 lower=v - span, upper=v + span,
                                 description=f"longitudinal derivative {d}"
                                 + (" (per unit V/V0)" if d.endswith("_V") else "")))
                extra.append(d)
        # outputs without biases: what the structure gives (biases do not change the outputs)
        self.offsets, self.bias_outputs = [], []
        outs = list(modal_system(ac, None, structure_for(
            ac, {}, rigid_body=self.rigid_body, measured=self.measured_inputs)).statespace()
            .output_names) if (lon or ac.sensors) else ["alpha", "q", "a_z"]
        offsets = [o for o in OFFSETS if lon or o != "Cx_0"]
        if biases is True:      # q_dot is derived from the gyro in most records: by name only
            chosen = offsets + [o for o in outs if o != "q_dot"]
        elif biases in (None, False):
            chosen = []
        else:
            chosen = _names(biases, "biases")
        for b in chosen:
            if b in offsets:
                self.offsets.append(b)
                v = ac.derivatives.get(b, 0.0)
                ps.add(Parameter(b, v, unit="1", lower=v - 1.0, upper=v + 1.0,
                                 description=f"force/moment offset {b}"))
            elif b in outs:
                self.bias_outputs.append(b)
                ps.add(Parameter(f"bias_{b}", 0.0, unit=_OUTPUT_UNIT.get(b.split("@")[0], "1"),
                                 description=f"measurement bias of {b}"))
            else:
                raise ParameterError(f"no offset or output named {b!r}", field="biases",
                                     fix=f"choose from {offsets + outs} or give biases=True")
            extra.append(b if b in offsets else f"bias_{b}")
        recorded = [*ac.control_names, *self.measured_inputs]
        if delays is True:
            delayed = recorded
        elif delays in (None, False):
            delayed = []
        else:
            delayed = _names(delays, "delays")
        for d in delayed:
            if d not in recorded:
                raise ParameterError(f"no input named {d!r}", field="delays",
                                     fix=f"delays apply to the inputs {recorded}")
            ps.add(Parameter(f"delay_{d}", 0.0, unit="s", lower=-1.0, upper=1.0,
                             description=f"time delay of input {d} (positive: the response lags)"))
            extra.append(f"delay_{d}")
        self._default_free_extra = extra

    @property
    def constant_inputs(self) -> list[str]:
        return [CONSTANT_INPUT] if (self.offsets or self.bias_outputs) else []

    @property
    def bias_parameters(self) -> list[str]:
        """Names of the offsets and measurement biases (invisible to the frequency domain)."""
        return list(self.offsets) + [f"bias_{o}" for o in self.bias_outputs]

    def system(self, values: Mapping[str, complex | np.ndarray] | None = None) -> ModalSystem:
        """The reduced :class:`~aeframe.aero.equations.ModalSystem` this model assembles."""
        st = structure_for(self.aircraft, values or {}, rigid_body=self.rigid_body,
                           measured=self.measured_inputs, offsets=self.offsets,
                           biases=self.bias_outputs,
                           scheduled=self.dynamic_pressure == "measured")
        sys = modal_system(self.aircraft, values, st)
        retained = sorted(self.dynamic_modes + self.residualized_modes)
        # (every mode kept: the subset is the system itself, without copying its arrays)
        sub = sys if retained == list(range(sys.n_modes)) else sys.subset(retained)
        local_res = [retained.index(i) for i in self.residualized_modes]
        return sub.residualize(local_res)

    def assemble(self, values: Mapping[str, complex]) -> StateSpace:
        return self.system(values).statespace()

    def assemble_batch(self, values: Mapping[str, np.ndarray]) -> StateSpace:
        """One batched assembly (array values, see :func:`~aeframe.aero.equations.modal_system`):
        the short-period equations are written batch-aware, so this is :meth:`assemble` itself.
        A model with a structure (longitudinal option, sensors, offsets, biases, measured
        inputs: :func:`~aeframe.aero.equations.assemble_structure`, single systems only) is
        assembled set by set."""
        if self.structured:
            return super().assemble_batch(values)
        return self.system(values).statespace()

    @property
    def structured(self) -> bool:
        """Whether this model needs more than the plain short period (Eqs. 1, 2 and 5)."""
        return bool(self.rigid_body != "short-period" or self.measured_inputs or self.offsets
                    or self.bias_outputs or self.aircraft.sensors
                    or self.dynamic_pressure == "measured")

    def flexibility_index(self) -> np.ndarray:
        """F of every aircraft mode (Eq. 4) at the current parameter values."""
        return modal_system(self.aircraft, self._values(self.parameters.full_vector())
                            ).flexibility_index()

    def equivalent_derivatives(self) -> dict[str, float]:
        """Rigid derivatives with this model's residualized modes folded in (Eq. 4), for every
        control effector (``Cz_<u>``, ``Cm_<u>``)."""
        sys = self.system(self._values(self.parameters.full_vector()))
        return _rigid_derivatives(sys.gamma, sys.controls)

    def context(self) -> dict[str, Any]:
        """The aircraft's name and the Eq. (4) prediction of the rigid derivatives (all modes
        folded in), recorded beside results."""
        return {"aircraft": self.aircraft.name,
                "eq4_prediction": equivalent_derivatives(self.aircraft)}

    def describe(self) -> str:
        extra = [f"rigid body: {self.rigid_body}"]
        if self.measured_inputs:
            extra.append(f"measured inputs: {self.measured_inputs}")
        if self.dynamic_pressure == "measured":
            extra.append("dynamic pressure: measured")
        return super().describe() + "\n" + "; ".join(extra)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(aircraft={self.aircraft.name!r}, dynamic="
                f"{[i + 1 for i in self.dynamic_modes]}, residualized="
                f"{[i + 1 for i in self.residualized_modes]}, free={self.free_names})")


