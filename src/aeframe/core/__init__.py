"""Layer ``core``: the framework's vocabulary.

Errors, units, named parameters and priors, data containers, the :class:`~aeframe.core.model.Model`,
:class:`~aeframe.core.estimator.Estimator` and :class:`~aeframe.core.estimator.DataSource`
interfaces, the plugin registry, results and atomic I/O.

May import: :mod:`aeframe.lti` (a model's state space and its batched frequency response).
Higher layers provide the containers' conveniences through :mod:`aeframe.core.extensions`.
"""
