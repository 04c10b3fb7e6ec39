"""Built-in estimation models: the same aeroelastic equations with modes kept, dropped or
residualized (see :class:`aeframe.aero.modal.ModalModel`)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from aeframe.aero.aircraft import Aircraft, load_aircraft
from aeframe.aero.modal import ModalModel
from aeframe.core.errors import ParameterError


class FullModel(ModalModel):
    """Rigid short period plus every elastic mode with its dynamics (Eqs. 1-2)."""

    def __init__(self, aircraft: Aircraft | str, **options: Any) -> None:
        ac = load_aircraft(aircraft)
        super().__init__(ac, dynamic=range(1, ac.n_modes + 1), **options)


class TruncatedModel(ModalModel):
    """Modes in ``keep`` (1-based) with their dynamics; the others dropped (truncation).

    ``keep=[1, 2]`` is the note's case 2, ``keep=[1]`` its case 3.
    """

    def __init__(self, aircraft: Aircraft | str, keep: Iterable[int] = (), **options: Any) -> None:
        self.keep = _keep_list(keep)
        super().__init__(aircraft, dynamic=self.keep, **options)


class ResidualizedModel(ModalModel):
    """Modes in ``keep`` (1-based) dynamic; every other mode quasi-static (Eq. 3), folded into
    the remaining equations. Default ``keep=()``: all modes quasi-static, which makes the model's
    rigid part carry the equivalent derivatives of Eq. (4)."""

    def __init__(self, aircraft: Aircraft | str, keep: Iterable[int] = (), **options: Any) -> None:
        ac = load_aircraft(aircraft)
        self.keep = _keep_list(keep)
        super().__init__(ac, dynamic=self.keep,
                         residualized=[k for k in range(1, ac.n_modes + 1)
                                       if k not in _as_ints(self.keep)], **options)


class RigidModel(ModalModel):
    """Rigid short period only: every elastic mode dropped (the note's case 4)."""

    def __init__(self, aircraft: Aircraft | str, **options: Any) -> None:
        super().__init__(aircraft, **options)


def _keep_list(keep: Any) -> list[Any]:
    """``keep`` as a list (one mode number may be given bare); ModalModel checks the entries."""
    if isinstance(keep, int | str) and not isinstance(keep, bool):
        return [keep]
    try:
        return list(keep)
    except TypeError:
        raise ParameterError(f"keep must be a list of 1-based mode numbers, got {keep!r}",
                             field="keep", fix="e.g. keep=[1, 2]") from None


def _as_ints(modes: Iterable[Any]) -> set[int]:
    out = set()
    for m in modes:
        try:
            out.add(int(m))
        except (TypeError, ValueError):
            pass   # ModalModel reports the bad entry with its own named error
    return out
