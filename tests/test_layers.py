"""The stages import only earlier stages (io -> synth -> ... -> cli), module by module,
including imports inside functions."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "broccoli_jax"
ORDER = ["io", "synth", "geometry", "segment", "describe", "classify", "detect", "cnn",
         "track", "evaluate", "plot", "cli"]
SHARED = {"types", "_version"}
MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.parent != PACKAGE)


def imported_stages(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for n in names:
            parts = n.split(".")
            if parts[0] == "broccoli_jax" and len(parts) > 1:
                out.add(parts[1])
    return out


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(PACKAGE)) for p in MODULES])
def test_stage_imports_only_earlier_stages(path):
    stage = path.relative_to(PACKAGE).parts[0]
    assert stage in ORDER, f"{stage} is not a known stage"
    for other in imported_stages(path) - SHARED - {stage}:
        assert other in ORDER, (path, other)
        assert ORDER.index(other) < ORDER.index(stage), f"{stage} imports the later {other}"
