"""Layer ``aero``: the aeroelastic aircraft.

Aircraft files (:mod:`~aeframe.aero.aircraft`), the note's equations in coefficient-matrix form —
Γ, the state-space assembly, Eq. (3)-(4) residualization and the flexibility index F
(:mod:`~aeframe.aero.equations`) — and :class:`~aeframe.aero.modal.ModalModel`, of which the
built-in full, truncated, residualized and rigid models are mode partitions. Quasi-static modes
solved point by point in a nonlinear model (Eq. 3 at the local dynamic pressure), with the
sensor rows they feed, are :mod:`~aeframe.aero.quasi_static`.

The aircraft's record vocabulary (rates, airspeed-scheduled inputs) that the core containers
use through :mod:`aeframe.core.extensions` is :mod:`~aeframe.aero.channels`; control effectors
of aircraft files are :mod:`~aeframe.aero.controls`.

May import: :mod:`aeframe.core`, :mod:`aeframe.lti`, :mod:`aeframe.signals`.
"""

from . import channels as _channels  # noqa: F401  (registers the core containers' vocabulary)
