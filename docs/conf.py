"""Sphinx configuration of the hctrl-sumo site: MyST Markdown pages, references generated from the code.

Build: ``pip install -e ".[docs]"`` then ``sphinx-build -W -n -b html docs build/docs``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "_ext"))

import hctrl_sumo  # noqa: E402  (after the path: the installed package documents itself)

project = "hctrl-sumo"
author = "hctrl-sumo contributors"
copyright = "hctrl-sumo contributors"  # noqa: A001  (Sphinx's name for it)
release = hctrl_sumo.__version__
version = release

extensions = ["myst_parser", "sphinx.ext.autodoc", "hctrl_reference"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
# results.md is the source of the Results pages (docs/results/, remade at each build); the figures' README is
# their recipe, shown in Getting started
exclude_patterns = ["_build", "results.md", "figures/README.md"]

myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"undoc-members": True}
# a docstring inherited from gymnasium or SB3 is theirs, in their markup: each member here says what it adds
autodoc_inherit_docstrings = False
# numpy, torch, gymnasium, stable-baselines3, rich and the standard library are not documented on this site (the
# build reaches no other site): their names in signatures are left as text
nitpick_ignore_regex = [
    ("py:.*", r"(numpy|np|torch|gymnasium|gym|stable_baselines3|sb3_contrib|highway_env|rich|ray|pandas|matplotlib|"
              r"PIL|lanelet2|libsumo|traci|sumolib|casadi|numba|argparse|collections|typing|pathlib|os|io|"
              r"concurrent|multiprocessing|dataclasses|enum|types|abc|contextlib|threading|queue|logging)"
              r"(\..*)?"),
    ("py:.*", r"(Any|Callable|Iterable|Iterator|Mapping|Sequence|Path|T|Self|ndarray|NDArray|Generator|"
              r"SupportsFloat|ObsType|ActType|Literal|Protocol|TextIO|BinaryIO)"),
]

html_theme = "furo"
html_title = f"hctrl-sumo {release}"
html_static_path = ["_static"]
html_css_files = ["hctrl.css"]
