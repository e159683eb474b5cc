"""Sphinx configuration of the hybridmpc documentation.

Build: ``pip install -e ".[docs]" && sphinx-build -W --keep-going -b html docs docs/_build/html``.

At the start of a build this file writes two generated inputs (both ignored by git):

* ``docs/notebooks/``: copies of the notebooks in ``notebooks/`` (myst-nb renders them with their
  committed outputs; they are not executed here, the test suite runs them through nbmake);
* ``docs/api/``: one page per public module of ``hybridmpc`` (every name of its ``__all__``
  through autosummary, which writes one page per name), found by walking the package.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(ROOT))

import apipages  # noqa: E402

import hybridmpc  # noqa: E402

project = "hybridmpc"
author = "hybridmpc developers"
copyright = "hybridmpc developers"
release = hybridmpc.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.intersphinx",
    "numpydoc",
    "myst_nb",
    "pyresolve",
]

# ---------------------------------------------------------------- the notebooks, copied in
# every numbered notebook of notebooks/ (notebooks.md lists them by a glob)
NOTEBOOKS = sorted(p.stem for p in (ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
_nb_out = DOCS / "notebooks"
_nb_out.mkdir(exist_ok=True)
for _stale in _nb_out.glob("*.ipynb"):
    if _stale.stem not in NOTEBOOKS:
        _stale.unlink()
for _name in NOTEBOOKS:
    _src = ROOT / "notebooks" / f"{_name}.ipynb"
    _dst = _nb_out / _src.name
    if not _dst.exists() or _dst.read_bytes() != _src.read_bytes():
        shutil.copyfile(_src, _dst)

# ---------------------------------------------------------------- the API pages, generated
API_MODULES = apipages.write_pages(DOCS / "api")

# ---------------------------------------------------------------- sources
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "_templates", "_ext", "**.ipynb_checkpoints", "README.md"]
templates_path = ["_templates"]
root_doc = "index"

# ---------------------------------------------------------------- myst / myst-nb
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
# the notebooks keep their committed outputs; only the pages written for this site with
# code cells (performance.md: tables and plots from the committed CSVs) are executed
nb_execution_mode = "force"
nb_execution_excludepatterns = ["notebooks/*"]
nb_execution_timeout = 120
nb_execution_raise_on_error = True
nb_merge_streams = True
nb_render_markdown_format = "myst"  # markdown outputs (the glossary tables) as MyST, tables included

# ---------------------------------------------------------------- autodoc / autosummary / numpydoc
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_typehints = "none"
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks: set[str] = set()
add_module_names = False

# every cross-reference must resolve: a broken one fails the build (-W)
nitpicky = True
nitpick_ignore: list[tuple[str, str]] = []
nitpick_ignore_regex: list[tuple[str, str]] = []

intersphinx_mapping = {
    "python": ("https://docs.python.org/3", None),
}
# offline builds: no inventory is fetched (CI has no internet); references into other projects are
# written as plain text in the docstrings
intersphinx_mapping = {}

# ---------------------------------------------------------------- HTML
html_theme = "pydata_sphinx_theme"
html_title = f"hybridmpc {release}"
html_static_path: list[str] = []
html_theme_options = {
    "navigation_depth": 3,
    "show_toc_level": 2,
    "navbar_align": "left",
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_sidebars = {"changelog": [], "index": []}
html_show_sourcelink = False
