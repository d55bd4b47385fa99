"""pyproject.toml lists every package (the src/stages/presets mapping defeats discovery), so a
package moved or added by a change ships in the wheel."""

from __future__ import annotations

from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")

REPO = Path(__file__).resolve().parents[1]


def test_every_package_is_listed():
    doc = tomllib.loads((REPO / "pyproject.toml").read_text())
    listed = set(doc["tool"]["setuptools"]["packages"])
    roots = doc["tool"]["setuptools"]["package-dir"]  # name -> folder ("" is src)
    found = set()
    for name, folder in (("aydiv_cli", "src/aydiv_cli"), *((n, f) for n, f in roots.items() if n)):
        for init in (REPO / folder).rglob("__init__.py"):
            found.add(".".join([name, *init.parent.relative_to(REPO / folder).parts]))
    assert len(found) > 20
    assert sorted(found - listed) == [] and sorted(listed - found) == []
