"""DESIGN.md's dependency rules, checked on the import statements of the library."""

from __future__ import annotations

import ast

import pytest
from conftest import REPO

LIB = REPO / "sphere_track"


def imports_of(folder: str) -> dict[str, set[str]]:
    out = {}
    for path in (LIB / folder).rglob("*.py") if folder else LIB.rglob("*.py"):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
        out[str(path.relative_to(REPO))] = names
    return out


@pytest.mark.parametrize("folder,forbidden", [
    ("", ("sphere_track.cli",)),                                   # the library never imports cli/
    ("planners", ("sphere_track.plant", "sphere_track.terrain", "sphere_track.backends")),
    ("control", ("sphere_track.terrain",)),
    ("report", ("sphere_track.planners", "sphere_track.backends")),
    ("model", ("sphere_track.planners",)),
    ("log", ("sphere_track.planners",)),
])
def test_dependency_rules(folder, forbidden):
    bad = {f: sorted(n for n in names if n.startswith(forbidden)) for f, names in imports_of(folder).items()}
    assert not {f: n for f, n in bad.items() if n}
