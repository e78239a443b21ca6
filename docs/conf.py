"""Sphinx configuration of the mpc-bridge documentation (``make docs`` builds it into ``docs/_build/html``).

Warnings are errors (``-W`` in the Makefile) and references are nitpicky: a reference to a name that exists
nowhere in the code fails the build (see ``nitpick_ignore`` below for how third-party names are handled).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE / "_ext"))
os.environ.setdefault("MPLBACKEND", "Agg")

project = "mpc-bridge"
author = "the mpc-bridge developers"
copyright = "2026, the mpc-bridge developers"
release = version = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_nb",
    "sphinx_copybutton",
    "generated_pages",
]

# notebooks are committed executed and `tests/test_notebooks.py` executes them: the build renders the stored outputs
nb_execution_mode = "off"
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}

exclude_patterns = ["_build", "**/.ipynb_checkpoints", "results/readings/*"]
templates_path = ["_templates"]

html_theme = "furo"
html_title = "mpc-bridge"
html_static_path: list[str] = []
html_copy_source = False  # the sources are in the repository (their copies were 3.2 MB of the 27 MB site)
html_show_sourcelink = False
# object descriptions stay out of the page tables of contents: with ~1200 documented objects they made every
# page's navigation tree (and the build) several times larger
toc_object_entries = False

autosummary_generate = True
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
autodoc_mock_imports: list[str] = []
numpydoc_show_class_members = False
numpydoc_xref_param_type = False
numpydoc_attributes_as_param_list = True

nitpicky = True
# No intersphinx: the build machines reach no documentation site. A reference Sphinx cannot resolve goes to
# `generated_pages.resolve_reference`: it links a project name written the way its own module sees it, and shows
# as plain text a name that exists in the code but has no page here (numpy, torch, gymnasium, casadi,
# python-control, the standard library; a module constant not in `__all__`). Every other reference fails the
# build. So no `nitpick_ignore` entry is needed.
nitpick_ignore: list[tuple[str, str]] = []
