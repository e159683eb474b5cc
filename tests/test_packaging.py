"""Packaging habits: one version (pyproject's, read from the metadata) and the typing marker ships."""
import tomllib
from importlib.metadata import version
from pathlib import Path

import hybridmpc

ROOT = Path(__file__).resolve().parent.parent


def test_version_is_the_metadata_version():
    assert hybridmpc.__version__ == version("hybridmpc")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["version"] == hybridmpc.__version__


def test_py_typed_ships():
    assert (Path(hybridmpc.__file__).parent / "py.typed").is_file()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "py.typed" in project["tool"]["setuptools"]["package-data"]["hybridmpc"]
