"""README's config tables, made from the schema's field metadata (a key added, renamed or
re-defaulted changes the table; ``tests/test_config.py`` checks README against it)."""

from __future__ import annotations

from dataclasses import MISSING, fields
from typing import Any

from companion.config.schema import SECTIONS, Generator, Uav


def _shown(d: Any) -> str:
    """A default as the README writes it (TOML spelling)."""
    if d is None:
        return "unset"
    if isinstance(d, bool):
        return "true" if d else "false"
    if isinstance(d, str):
        return f'`"{d}"`'
    if isinstance(d, tuple):
        return f"`{list(d)}`"
    return f"{d:g}"


def _bound(f: Any) -> str:
    """A key's lower bound as README shows it (``> 0``, ``>= 0``; blank: none)."""
    low = f.metadata.get("low")
    if low is None or f.type in ("bool", bool):
        return ""
    return f"{'>' if f.metadata.get('strict') else '>='} {low:g}"


def knob_table(cls: type, section: str) -> list[str]:
    """The README rows of a section's keys, from their definitions (``| key | default | bound | meaning |``)."""
    rows = []
    own = cls.__dict__.get("__annotations__", {})  # the section's own fields first, then inherited
    for i, f in enumerate(sorted(fields(cls), key=lambda f: f.name not in own)):
        key = f"`[{section}] {f.name}`" if i == 0 else f"`{f.name}`"
        rows.append(f"| {key} | {_shown(f.default)} | {_bound(f)} | {f.metadata.get('doc', '')} |")
    return rows


def config_table() -> list[str]:
    """README's whole mission-config table: every section's keys from their definitions, then
    the ``[[uav]]`` tables (required fields, no defaults)."""
    rows = ["| key | default | bound | meaning |", "|---|---|---|---|"]
    for name, cls in (*SECTIONS, ("generator", Generator)):
        rows += knob_table(cls, name)
    required = [f for f in fields(Uav) if f.default is MISSING]
    rows.append(f"| `[[uav]] {', '.join(f.name for f in required)}` | required | | one table per UAV |")
    optional = [f for f in fields(Uav) if f not in required]
    rows += [f"| `{f.name}` | {_shown(f.default)} | | {f.metadata.get('doc', '')} |" for f in optional]
    return rows
