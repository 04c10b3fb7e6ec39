"""Layer ``lti``: generic linear time-invariant systems, no aircraft knowledge.

:class:`~aeframe.lti.statespace.StateSpace` (validated shapes, generic default names) and the
batched Schur-complement frequency-response engine (:mod:`aeframe.lti.engine`).

May import: nothing from aeframe (numpy/scipy only). The lowest layer.
"""
