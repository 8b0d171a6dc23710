"""Sphinx configuration: Markdown pages (MyST), the notebooks rendered with their outputs
(myst-nb reads the jupytext scripts through ``docs/notebooks``, a link to ``notebooks/``,
and executes them), the API from the docstrings (autodoc with Google-style sections), and
the CLI, spec-key and schema references generated from the code (reference_blocks.py).
Build: ``sphinx-build -W -b html docs docs/_build/html``; ``-D nb_execution_mode=off``
renders the notebooks without running them (seconds instead of minutes)."""

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

import jaxdrift  # noqa: E402

project = "jaxdrift"
author = "the jaxdrift developers"
release = jaxdrift.__version__
extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "reference_blocks",
    "measured",
]
# the paired .ipynb Jupyter writes beside each script (git ignores them) would be a second
# copy of the same page
exclude_patterns = [
    "_build",
    "conf.py",
    "reference_blocks.py",
    "measured.py",
    "browser_check.py",
    "__pycache__",
    "notebooks/*.ipynb",
    "notebooks/.ipynb_checkpoints",
]
nb_custom_formats = {".py": ["jupytext.reads", {"fmt": "py:percent"}]}
# the notebooks' progress bars as text: a rendered page holds no widget state
os.environ.setdefault("JAXDRIFT_PROGRESS", "text")
nb_execution_mode = "auto"  # run the notebooks that have no outputs: all of them
nb_execution_timeout = 900
nb_execution_raise_on_error = True  # a notebook that fails is a failed build
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3  # [text](page.md#a-heading) links, as the pages use
napoleon_google_docstring = True
napoleon_numpy_docstring = False
autodoc_member_order = "bysource"
autodoc_typehints = "description"
html_theme = "furo"
html_title = f"jaxdrift {release}"
