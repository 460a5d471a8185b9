"""Sphinx configuration of finstab's manual: Markdown pages (MyST) and an API reference from
the docstrings. Built by the test command with warnings as errors:
``python -m sphinx -W --keep-going -b html docs build/docs``."""

from __future__ import annotations

from typing import Any

# The API reference documents the installed package (the test command installs the wheel it
# built from this checkout into the venv that builds the manual; `pip install -e ".[docs]"`
# does the same by hand). The source tree itself holds no compiled core to import.

project = "finstab"
author = "finstab developers"
# Math: MyST's `dollarmath` turns $...$ and $$...$$ into math nodes, which Sphinx's MathJax
# renderer (sphinx.ext.mathjax, the html default) typesets in the browser. Sphinx would load
# MathJax from a CDN; sphinx-mathjax-offline (the `docs` extra) instead copies MathJax 3.2.2
# into the build (_static/mathjax) and points `mathjax_path` at it, so the manual's equations
# render from a checkout without a network.
extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",
]
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build", "paper/*.csv", "paper/*.json"]
# Furo: a sidebar of the pages, a table of contents of each page, light and dark modes (following
# the reader's system setting, with a toggle), as the manuals of Gymnasium and SB3 have.
html_theme = "furo"
html_title = "finstab"
autodoc_typehints = "none"
autodoc_member_order = "bysource"
# Every public member, documented or not (an undocumented one is then a warning, below).
autodoc_default_options = {"members": True, "undoc-members": True}


def _require_docstrings(app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    """A public name documented without a docstring is a build warning (an error with -W)."""
    short = name.rsplit(".", 1)[-1]
    if not lines and not short.startswith("_"):
        from sphinx.util import logging

        logging.getLogger(__name__).warning(f"{what} {name} has no docstring")


def setup(app: Any) -> None:
    app.connect("autodoc-process-docstring", _require_docstrings)
