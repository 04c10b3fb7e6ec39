"""Layer ``aero``: the aeroelastic aircraft.

Aircraft files (:mod:`~aeframe.aero.aircraft`), the note's equations in coefficient-matrix form —
Γ, the state-space assembly, Eq. (3)-(4) residualization and the flexibility index F
(:mod:`~aeframe.aero.equations`) — and :class:`~aeframe.aero.modal.ModalModel`, of which the
built-in full, truncated, residualized and rigid models are mode partitions.

May import: :mod:`aeframe.core`, :mod:`aeframe.lti`, :mod:`aeframe.signals`.
"""
