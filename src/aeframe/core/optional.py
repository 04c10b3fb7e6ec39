"""Optional dependencies: imported on first use, with an error that says how to install them."""

from __future__ import annotations

import importlib
from types import ModuleType

from .errors import AeframeError

#: import name -> (pip requirement, what aeframe uses it for)
OPTIONAL: dict[str, tuple[str, str]] = {
    "control": ("control>=0.10", "python-control StateSpace / FrequencyResponseData conversion"),
    "pandas": ("pandas>=2", "DataFrame conversion of results and study tables"),
}


class MissingDependencyError(AeframeError, ImportError):
    """An optional package that a conversion needs is not installed."""


def require(module: str, feature: str | None = None) -> ModuleType:
    """Import the optional ``module`` or raise :class:`MissingDependencyError` naming the fix.

    Parameters
    ----------
    module
        Import name (a key of :data:`OPTIONAL`, or any importable name).
    feature
        What the caller wanted, for the message (default: the :data:`OPTIONAL` description).
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        req, what = OPTIONAL.get(module, (module, module))
        raise MissingDependencyError(
            f"{feature or what} needs the optional package '{module}', which is not installed. "
            f"Fix: pip install '{req}' (or pip install 'aeframe[interop]')") from None


__all__ = ["OPTIONAL", "MissingDependencyError", "require"]
