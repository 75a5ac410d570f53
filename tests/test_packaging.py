"""Packaging metadata: every data file of the package is declared, the license is SPDX.

A file under ``src/agrivln`` that is not Python (a prompt, a viewer asset, a price table, a
model file added later) reaches the wheel only when ``[tool.setuptools.package-data]`` names
it; this test fails as soon as one is added without that. (``.ci/run`` also builds the wheel,
installs it into a fresh virtual environment and runs a small demo from it.)
"""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "agrivln"


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_every_data_file_is_declared_as_package_data() -> None:
    """Each non-Python file of src/agrivln matches a package-data pattern of pyproject.toml."""
    patterns = _pyproject()["tool"]["setuptools"]["package-data"]["agrivln"]
    declared = {path for pattern in patterns for path in PACKAGE.glob(pattern)}
    data_files = {
        path
        for path in PACKAGE.rglob("*")
        if path.is_file()
        and path.suffix not in {".py", ".pyc"}
        and "__pycache__" not in path.parts
        and not path.name.startswith(".")
    }
    assert data_files, "the package has no data files at all (prompts, assets, prices)"
    missing = sorted(str(p.relative_to(PACKAGE)) for p in data_files - declared)
    assert not missing, f"add these to [tool.setuptools.package-data] in pyproject.toml: {missing}"


def test_license_is_an_spdx_expression_with_its_file() -> None:
    """project.license is the SPDX string (a table is deprecated by setuptools) and LICENSE exists."""
    project = _pyproject()["project"]
    assert project["license"] == "Apache-2.0"
    assert "Apache License" in (ROOT / "LICENSE").read_text(encoding="utf-8")[:200]
    requires = _pyproject()["build-system"]["requires"]
    assert any(r.replace(" ", "").startswith("setuptools>=77") for r in requires), requires
