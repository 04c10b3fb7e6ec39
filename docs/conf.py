"""Sphinx configuration of aeframe's documentation (``sphinx-build -W -b html docs docs/_build``).

No network access: intersphinx is off, so references to other projects stay plain text
(``nitpick_ignore_regex`` below); every reference *within* aeframe must resolve (``nitpicky``).
"""

from __future__ import annotations

import os
import shutil
import sys
from importlib.metadata import version as _dist_version
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))          # _gallery_scraper

project = "aeframe"
author = "the aeframe developers"
copyright = "2026, the aeframe developers"    # noqa: A001 - Sphinx's name
release = _dist_version("aeframe")            # one source: the installed package metadata
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "gallery/*.ipynb", "gallery/*.py", "gallery/*.zip", "**.codeobj.json",
                    "gallery/*.md5", "README.md"]
templates_path = ["_templates"]

# -- API reference ---------------------------------------------------------------------------
autosummary_generate = True
autosummary_imported_members = False
autosummary_ignore_module_all = True
autodoc_default_options = {"members": True, "undoc-members": True, "show-inheritance": True,
                           "ignore-module-all": True,
                           "member-order": "bysource"}
autodoc_typehints = "none"            # numpydoc's Parameters sections carry the types
autodoc_mock_imports: list[str] = []
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks: set[str] = set()

# -- MyST ------------------------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
suppress_warnings = ["myst.header"]

# -- references: within the project strict, to other projects plain text ---------------------
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(?!aeframe)(?!aeframe_plugins).*"),   # numpy, scipy, arviz, pandas, builtins ...
    (r"py:.*", r"aeframe(_plugins)?(\.\w+)*\._\w+.*"),   # private names are not documented
]

# -- gallery ---------------------------------------------------------------------------------
GALLERY_OUT = HERE / "gallery"
from _gallery_scraper import ExampleOutputScraper  # noqa: E402

_quick = os.environ.get("AEFRAME_DOCS_FULL", "") != "1"
sphinx_gallery_conf = {
    "examples_dirs": [str(ROOT / "examples")],
    "gallery_dirs": [str(GALLERY_OUT)],
    "filename_pattern": r".*\.py$",               # run every example
    "ignore_pattern": r"[\\/]_[^\\/]*\.py$",       # private helpers (none yet)
    "image_scrapers": (ExampleOutputScraper(),),   # the PNGs the examples write
    "reset_argv": ExampleOutputScraper.argv_for(quick=_quick),
    "download_all_examples": False,
    "remove_config_comments": True,
    "plot_gallery": "True",
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
    "within_subsection_order": "FileNameSortKey",
    "show_memory": False,
    "capture_repr": (),
}

html_theme = "alabaster"
html_static_path: list[str] = []
html_title = f"aeframe {release}"


def _clean_gallery(app, config) -> None:
    """Start every build from an empty gallery so removed examples leave nothing behind."""
    if GALLERY_OUT.exists() and os.environ.get("AEFRAME_DOCS_KEEP_GALLERY") != "1":
        shutil.rmtree(GALLERY_OUT)


def setup(app):
    app.connect("config-inited", _clean_gallery, priority=100)
