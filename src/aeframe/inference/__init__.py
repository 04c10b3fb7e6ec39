"""Layer ``inference``: likelihoods, the arviz adapter, diagnostics and plots.

:mod:`~aeframe.inference.likelihood` (the :class:`~aeframe.inference.likelihood.Likelihood`
interface and the frequency-domain likelihood), :mod:`~aeframe.inference.adapter` (the one module
that imports arviz), :mod:`~aeframe.inference.diagnostics`, :mod:`~aeframe.inference.plotting`.

May import: :mod:`aeframe.core`, :mod:`aeframe.lti`, :mod:`aeframe.signals`. Never the aircraft
physics (:mod:`aeframe.aero`): what a model wants recorded comes from ``Model.context()``.

The adapter's public names are re-exported here (``aeframe.inference.result_to_inference_data``
as before the split); arviz itself is imported on first use.
"""

from .adapter import *  # noqa: F401,F403
from .adapter import (
    __all__,
    _az,  # noqa: F401  (used by the plotting module and tests)
)
from .results import model_context, result_to_inference_data, uncertainty_attrs  # noqa: F401,E402

__all__ = [*__all__, "model_context", "result_to_inference_data", "uncertainty_attrs"]


def __getattr__(name: str):
    """``hdi`` and ``hdi_of`` of 0.1, renamed ``hdi_table`` and ``sample_hdi`` (deprecated)."""
    new = {"hdi": "hdi_table", "hdi_of": "sample_hdi"}.get(name)
    if new is None:
        raise AttributeError(f"module 'aeframe.inference' has no attribute {name!r}")
    import warnings
    warnings.warn(f"aeframe.inference.{name} is now {new}", DeprecationWarning, stacklevel=2)
    return globals()[new]
