"""The wheel installs the harness as ``companion.sitl`` (no top-level ``sitl``), and the product finds it."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_no_top_level_sitl_package_is_installed() -> None:
    """``sitl`` is another PyPI project's name: the repository's folder goes in as companion.sitl."""
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = tool["packages"]
    assert not [p for p in packages if p == "sitl" or p.startswith("sitl.")], packages
    assert tool["package-dir"]["companion.sitl"] == "sitl"
    # every package of the folder is installed under the product's name
    folder = sorted(str(p.parent.relative_to(ROOT)).replace("/", ".") for p in (ROOT / "sitl").rglob("__init__.py"))
    assert sorted(p.removeprefix("companion.") for p in packages if p.startswith("companion.sitl")) == folder


def test_the_harness_is_one_set_of_modules_in_a_checkout() -> None:
    """In the repository the product reaches the same modules the tests import (no second copy)."""
    import sitl.fake_px4.entry
    import sitl.kinematic
    from companion.harness import harness

    assert harness("kinematic") is sitl.kinematic
    assert harness("fake_px4.entry") is sitl.fake_px4.entry


def test_the_harness_imports_itself_relatively() -> None:
    """Installed as companion.sitl, an absolute ``from sitl...`` inside it would fail."""
    offenders = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "sitl").rglob("*.py")
        if any(line.lstrip().startswith(("from sitl", "import sitl")) for line in p.read_text().splitlines())
    ]
    assert not offenders
