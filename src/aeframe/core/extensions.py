"""Conveniences on core containers that higher layers implement (dependency inversion).

``FrequencyResponseData.plot``, ``TimeSeriesData.to_frequency_data`` and
``EstimationResult.to_inference_data`` are methods users expect on the containers, but plotting,
Fourier transforms and arviz live in higher layers, and a lower layer never imports a higher
one. So the containers call :func:`call` with a name, and the module that implements it
registers itself with :func:`provides` when imported (``import aeframe`` imports them all,
and every ``aeframe.*`` import runs ``aeframe/__init__`` first).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .errors import AeframeError

_IMPLEMENTATIONS: dict[str, Callable[..., Any]] = {}


def provides(name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register the decorated function as the implementation of extension ``name``."""
    def deco(fn: Callable[..., Any]) -> Callable[..., Any]:
        _IMPLEMENTATIONS[name] = fn
        return fn
    return deco


def call(name: str, *args: Any, **kwargs: Any) -> Any:
    """Call the implementation of extension ``name``."""
    try:
        fn = _IMPLEMENTATIONS[name]
    except KeyError:
        raise AeframeError(f"'{name}' is implemented by a part of aeframe that is not loaded; "
                           "import aeframe (the package) before using it") from None
    return fn(*args, **kwargs)
