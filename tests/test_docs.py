"""The documentation builds with warnings as errors (broken references fail), and the gallery
renders every example with the figures it writes."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import FLIGHT

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_sphinx_build_is_clean_and_the_gallery_complete(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("sphinx_gallery")
    pytest.importorskip("numpydoc")
    pytest.importorskip("myst_parser")
    env = dict(os.environ)
    if FLIGHT.is_dir():
        env["AEFRAME_FLIGHT_DATA"] = str(FLIGHT)
    out = tmp_path / "html"
    res = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                          "-d", str(tmp_path / "doctrees"), str(ROOT / "docs"), str(out)],
                         capture_output=True, text=True, timeout=1800, env=env)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    # an example that exits the interpreter would end the build early with status 0: check pages
    examples = sorted(p.stem for p in (ROOT / "examples").glob("*.py"))
    assert len(examples) >= 6
    for name in examples:
        page = out / "gallery" / f"{name}.html"
        assert page.is_file(), name
        html = page.read_text(encoding="utf-8")
        if name == "quickstart":
            continue            # prints tables, writes no figure
        if name in ("recorded_flight", "hfb320_longitudinal") and not FLIGHT.is_dir():
            continue            # the recording is not on this machine
        assert re.search(rf"sphx_glr_{name}_\d+\.png", html), f"{name}: no figure on its page"
    for page in ("index", "api", "architecture", "interop", "bayesian", "changelog",
                 "generated/aeframe.core.model", "generated/aeframe_plugins.mcmc"):
        assert (out / f"{page}.html").is_file(), page
    api = (out / "generated" / "aeframe.core.model.html").read_text(encoding="utf-8")
    assert "to_control" in api and "statespace_batch" in api
