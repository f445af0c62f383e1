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


def _module_imports(*packages: tuple[Path, str]) -> dict[str, set[str]]:
    """Each module of the ``(folder, package)`` pairs -> the project modules it imports at module
    level (what runs at import time: a function's own import is deferred and cannot cycle)."""
    import ast

    names = {}
    for root, package in packages:
        for p in root.rglob("*.py"):
            parts = list(p.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            names[".".join([package, *parts])] = p
    out: dict[str, set[str]] = {}
    for mod, p in names.items():
        is_pkg = p.name == "__init__.py"
        deps = set()
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join([*anchor, base]) if base else ".".join(anchor)
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in names and t != mod}
        out[mod] = deps
    return out


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle, or None (depth-first search with colours)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return stack[stack.index(d) :] + [d]
            if d not in state and (found := visit(d)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_no_module_imports_itself_round_a_cycle() -> None:
    """The product and the harness import each other's modules in one direction only (a cycle, as
    ``fake_px4 <-> fake_control <-> mocap`` was, breaks as soon as the import order changes)."""
    graph = _module_imports((ROOT / "companion", "companion"), (ROOT / "sitl", "sitl"))
    assert _cycle(graph) is None, _cycle(graph)
    assert len(graph) > 50  # the walk found the modules, and sees their edges:
    assert "companion.config.schema" in graph["companion.config.parse"]  # absolute
    assert "sitl.fake_px4.link" in graph["sitl.fake_px4.fake"]  # relative
    assert not [m for m, deps in graph.items() if m.startswith("companion") and any(d.startswith("sitl") for d in deps)]


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
