"""A name or a list of names from a user's option, or the named error that says how to give it."""

from __future__ import annotations

from typing import Any

from .errors import InputError


def name_list(spec: Any, field: str, fix: str, *, what: str = "a list of names",
              error: type[InputError] = InputError) -> list[str]:
    """``spec`` as a list of names: one name (a string) or an iterable of strings.

    Parameters
    ----------
    spec
        The option's value.
    field, fix
        Field and fix of the error.
    what
        What the option must be, for the message (``"{field} must be {what}, got ..."``).
    error
        The error class (an :class:`~aeframe.core.errors.InputError`).

    Raises
    ------
    InputError
        (or ``error``) for anything else: a number, a list holding non-strings.
    """
    if isinstance(spec, str):
        return [spec]
    try:
        names = list(spec)
    except TypeError:
        names = None
    if names is None or not all(isinstance(n, str) for n in names):
        raise error(f"{field} must be {what}, got {spec!r}", field=field, fix=fix)
    return names
