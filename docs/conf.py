"""Sphinx configuration of the sb3-tdmpc-pc2 documentation (``python -m sphinx -W -b html docs docs/_build/html``)."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the package of this checkout, installed or not
os.environ.setdefault("MUJOCO_GL", "egl")  # autodoc imports envs: headless rendering backend

project = "sb3-tdmpc-pc2"
author = "sb3-tdmpc-pc2 contributors"
copyright = "sb3-tdmpc-pc2 contributors"
release = "0.1.0"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["colon_fence"]
myst_heading_anchors = 3

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = False

html_theme = "furo"
html_title = "sb3-tdmpc-pc2"
autodoc_inherit_docstrings = False  # gymnasium.Env.step docstring is not valid reST
