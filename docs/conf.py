"""Sphinx configuration: Markdown pages (MyST), the API from the docstrings (autodoc with
Google-style sections), and the CLI, spec-key and schema references generated from the code
(reference_blocks.py). Build: ``sphinx-build -W -b html docs docs/_build/html``."""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

import jaxdrift  # noqa: E402

project = "jaxdrift"
author = "the jaxdrift developers"
release = jaxdrift.__version__
extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "reference_blocks",
]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3  # [text](page.md#a-heading) links, as the pages use
napoleon_google_docstring = True
napoleon_numpy_docstring = False
autodoc_member_order = "bysource"
autodoc_typehints = "description"
html_theme = "furo"
html_title = f"jaxdrift {release}"
