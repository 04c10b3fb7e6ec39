"""aeframe: parameter estimation for flexible (aeroelastic) aircraft.

Estimate short-period stability and control derivatives from flight data whose dynamics
contain elastic modes, with estimation models of decreasing fidelity (full, truncated,
residualized, rigid) and estimators that report uncertainty (frequency-domain maximum
likelihood with Cramér-Rao bounds, emcee posteriors, Kalman filters).
"""

from __future__ import annotations

from .aeroelastic import ModalModel, equivalent_derivatives, modal_system
from .aircraft import Aircraft, Mode, load_aircraft, parse_aircraft
from .data import FrequencyResponseData, TimeSeriesData
from .errors import (
    AeframeError,
    AircraftError,
    DataError,
    EstimationWarning,
    InputError,
    ParameterError,
    PluginError,
)
from .estimator import DataSource, Estimator
from .model import Model
from .parameters import RIGID_DERIVATIVES, Parameter, ParameterSet
from .priors import LogNormal, Normal, Prior, Uniform
from .registry import available, get_datasource, get_estimator, get_model, register
from .result import EstimationResult
from .statespace import StateSpace

__version__ = "0.1.0"

__all__ = [
    "Aircraft", "Mode", "load_aircraft", "parse_aircraft",
    "Model", "ModalModel", "modal_system", "equivalent_derivatives",
    "Estimator", "DataSource", "EstimationResult",
    "FrequencyResponseData", "TimeSeriesData", "StateSpace",
    "Parameter", "ParameterSet", "RIGID_DERIVATIVES",
    "Prior", "Uniform", "Normal", "LogNormal",
    "available", "register", "get_model", "get_estimator", "get_datasource",
    "AeframeError", "AircraftError", "DataError", "InputError", "ParameterError", "PluginError",
    "EstimationWarning", "__version__",
]
