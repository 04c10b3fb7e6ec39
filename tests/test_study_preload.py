"""Study workers fork after the heavy netCDF imports (issue 11): the runner imports them in the
parent and names them to a forkserver; nothing is imported for studies without netCDF."""

from __future__ import annotations

import sys
from types import SimpleNamespace

from aeframe.studies import runner
from aeframe.studies.executors import LocalExecutor


def test_netcdf_jobs_preload_their_modules_in_the_parent_and_name_them_to_a_forkserver():
    ex = LocalExecutor(workers=1)
    assert ex.preload == []
    runner._preload([SimpleNamespace(netcdf=False)], ex)
    assert ex.preload == []                          # no netCDF: nothing to preload
    runner._preload([SimpleNamespace(netcdf=False), SimpleNamespace(netcdf=True)], ex)
    assert ex.preload == list(runner._NETCDF_MODULES)
    assert all(name in sys.modules for name in runner._NETCDF_MODULES)
    ex.close()
