"""The :class:`Estimator` and :class:`DataSource` interfaces."""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar, overload

from .model import Model
from .result import EstimationResult

if TYPE_CHECKING:
    from .nonlinear import NonlinearModel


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

    def check_settings(self) -> None:  # noqa: B027 - optional hook, settings-only estimators
        """Validate the settings without data or model (raise :class:`~aeframe.core.errors.InputError`).

        Called by study ``--check`` right after construction, so a bad setting fails before any
        job runs; :meth:`fit` validates again (with the data and model known)."""

    @classmethod
    def accepts_type(cls, data_type: type) -> bool:
        """Whether :meth:`fit` takes data of ``data_type`` (from :attr:`accepts`: a class name, or
        ``"objects with to_frequency_data()"``)."""
        names = {k.__name__ for k in data_type.__mro__}
        return any(a in names for a in cls.accepts) or (
            "objects with to_frequency_data()" in cls.accepts
            and callable(getattr(data_type, "to_frequency_data", None)))


@overload
def require_model(model: Any, estimator: str) -> Model: ...


@overload
def require_model(model: Any, estimator: str, *, nonlinear: bool) -> Model | NonlinearModel: ...


def require_model(model: Any, estimator: str, *, nonlinear: bool = False
                  ) -> Model | NonlinearModel:
    """``model`` itself if it is a :class:`Model` (or, with ``nonlinear``, a
    :class:`~aeframe.core.nonlinear.NonlinearModel`: an estimator that takes those); a named
    error otherwise (e.g. ``fit("full", data)`` with a plugin name instead of a model object,
    or a nonlinear model given to an estimator that needs ``A, B, C, D``)."""
    if isinstance(model, Model):
        return model
    from .errors import InputError
    from .nonlinear import NonlinearModel as _Nonlinear
    if isinstance(model, _Nonlinear):
        if nonlinear:
            return model
        raise InputError(f"{estimator} needs a linear model (A, B, C, D); "
                         f"{model.name or type(model).__name__} is a nonlinear model "
                         "(f and h)", field="model",
                         fix="fit it with an estimator that takes nonlinear models "
                             "(docs/nonlinear_models.md), or choose a linear model")
    hint = (f"build it first: aeframe.get_model({model!r}, 'c2')" if isinstance(model, str)
            else "pass an aeframe Model (aeframe.get_model(name, aircraft))")
    raise InputError(f"{estimator}.fit needs a model object, got {type(model).__name__} {model!r}",
                     field="model", fix=hint)


def require_free(model: Model, estimator: str) -> Model:
    """``model`` if it has free parameters; a :class:`~aeframe.core.errors.ParameterError`
    otherwise, for an estimator that estimates nothing else (rather than a shape error from an
    empty Jacobian deep inside numpy)."""
    if model.free_names:
        return model
    from .errors import ParameterError
    raise ParameterError(f"{estimator}: nothing to estimate: the model has no free parameters",
                         source=model.name or type(model).__name__, field="free",
                         fix="free some parameters (e.g. -o \"free=['Cm_alpha']\"), or compare "
                             "fixed values with a record by aeframe validate")


class DataSource(_Configurable, ABC):
    """Abstract data source: configured by keyword arguments, produces data via :meth:`load`."""

    @abstractmethod
    def load(self) -> Any:
        """Return a data object (:class:`~aeframe.core.data.FrequencyResponseData`,
        :class:`~aeframe.core.data.TimeSeriesData`, ...)."""
