"""Old flat module paths (``aeframe.statespace``, ``aeframe.study``, ...) for one release.

Before 0.2 every module sat directly in ``aeframe/``. Importing an old path still works: a
meta-path finder returns a proxy module that emits one ``DeprecationWarning`` naming the new
module(s) and resolves attributes from them. Removed in 0.3.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from typing import Any

#: old module -> the new modules its names now live in (searched in order)
MOVED: dict[str, tuple[str, ...]] = {
    "errors": ("core.errors",), "units": ("core.units",), "io": ("core.io",),
    "parameters": ("core.parameters",), "priors": ("core.priors",), "data": ("core.data",),
    "model": ("core.model",), "estimator": ("core.estimator",), "registry": ("core.registry",),
    "result": ("core.result",), "aircraft": ("aero.aircraft",),
    "statespace": ("lti.statespace", "lti.engine", "aero.equations"),
    "aeroelastic": ("aero.modal", "aero.equations"),
    "fourier": ("signals.fourier",), "likelihood": ("inference.likelihood",),
    "diagnostics": ("inference.diagnostics",), "plotting": ("inference.plotting", "cli.plot"),
    "table1": ("studies.table1", "cli.table1"), "criterion": ("studies.criterion", "cli.criterion"),
    "study": ("studies.spec", "studies.jobs", "studies.runner", "studies.store", "cli.study"),
    "executors": ("studies.executors",), "report": ("studies.report", "studies.figures"),
    "cli_basic": ("cli.basic",),
}


#: (old module, old name) -> new name, for names made distinct in 0.2 (``aeframe.inference``'s
#: ``hdi``/``hdi_of``, now ``hdi_table``/``sample_hdi``, are handled by that package itself)
RENAMED: dict[tuple[str, str], str] = {
    ("statespace", "assemble"): "modal_statespace",    # vs Model.assemble
    ("report", "plot_forest"): "plot_study_forest",   # vs inference.plotting.plot_forest
}


class _Proxy(types.ModuleType):
    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        old = self.__name__.rpartition(".")[2]
        new = RENAMED.get((old, name))
        if new is not None:
            warnings.warn(f"{self.__name__}.{name} is now {new}", DeprecationWarning, stacklevel=2)
            name = new
        for target in self.__dict__["_targets"]:
            mod = importlib.import_module(target)
            if hasattr(mod, name):
                return getattr(mod, name)
        raise AttributeError(f"module {self.__name__!r} has no attribute {name!r} "
                             f"(it moved to {', '.join(self.__dict__['_targets'])})")


class _Loader(importlib.abc.Loader):
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        module = _Proxy(spec.name)
        module.__dict__["_targets"] = tuple(f"aeframe.{t}" for t in MOVED[spec.name[8:]])
        return module

    def exec_module(self, module: types.ModuleType) -> None:
        targets = module.__dict__["_targets"]
        warnings.warn(f"{module.__name__} is deprecated and will be removed in aeframe 0.3; "
                      f"import from {' / '.join(targets)} (or from aeframe itself)",
                      DeprecationWarning, stacklevel=3)


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: Any = None, target: Any = None
                  ) -> importlib.machinery.ModuleSpec | None:
        head, _, old = fullname.rpartition(".")
        if head != "aeframe" or old not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Loader())


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (``aeframe/data/`` is also a folder of package
    data, which the normal finders would otherwise return as a namespace package)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
