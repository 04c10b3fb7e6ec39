"""The :class:`Estimator` and :class:`DataSource` interfaces."""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from typing import Any, ClassVar

from .model import Model
from .result import EstimationResult


class _Configurable:
    """scikit-learn habit: ``__init__`` stores its keyword arguments as attributes, so
    :meth:`get_params` round-trips a configuration."""

    name: ClassVar[str] = ""

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p.name for p in sig.parameters.values()
                if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]

    def get_params(self) -> dict[str, Any]:
        """The settings this object was configured with."""
        return {k: getattr(self, k) for k in self._param_names() if hasattr(self, k)}

    def set_params(self, **params: Any) -> _Configurable:
        valid = self._param_names()
        for k, v in params.items():
            if k not in valid:
                raise TypeError(f"{type(self).__name__} has no setting '{k}'; valid: {valid}")
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"


class Estimator(_Configurable, ABC):
    """Abstract estimator: configured by keyword arguments, applied by :meth:`fit`.

    An estimator works on any :class:`~aeframe.core.model.Model` through its public methods
    (``parameters``, ``frequency_response``, ``sensitivities``, ``statespace``); it never asks
    which model it fits.
    """

    #: data types this estimator accepts (documentation and early error messages)
    accepts: ClassVar[tuple[str, ...]] = ("FrequencyResponseData",)

    @abstractmethod
    def fit(self, model: Model, data: Any) -> EstimationResult:
        """Estimate the model's free parameters from ``data``."""


class DataSource(_Configurable, ABC):
    """Abstract data source: configured by keyword arguments, produces data via :meth:`load`."""

    @abstractmethod
    def load(self) -> Any:
        """Return a data object (:class:`~aeframe.core.data.FrequencyResponseData`,
        :class:`~aeframe.core.data.TimeSeriesData`, ...)."""
