"""The architecture as a test: no upward imports; the algorithms never see the simulator."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "visnav"

# rank of each top-level module/package; a module may import only modules of lower or equal rank
RANK = {
    "errors": 0, "io": 0, "runs": 0, "geometry": 1, "trajectory": 2, "sensors": 2, "estimation": 3,
    "maps": 4, "vision": 4, "sim": 5, "datasets": 5, "eval": 6,
    "slam": 7, "localization": 7, "teaching": 7, "attention": 7,
    "pipelines": 8, "console": 8.5, "commands": 9, "cli": 9, "__main__": 10, "__init__": 0,
}
ALGORITHMS = {"estimation", "maps", "vision", "slam", "localization", "teaching", "attention"}


def _layer(path: Path) -> str:
    rel = path.relative_to(SRC)
    return rel.parts[0].removesuffix(".py")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("visnav."):
            found.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("visnav."):
                    found.add(alias.name.split(".")[1])
    return found


MODULES = sorted(SRC.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_upward_imports(path):
    layer = _layer(path)
    assert layer in RANK, f"new top-level module {layer}: give it a rank in tests/test_layers.py"
    for target in _imports(path):
        assert target in RANK, f"{path.name} imports unknown visnav.{target}"
        assert RANK[target] <= RANK[layer], f"{layer} (rank {RANK[layer]}) imports higher layer {target}"
        if layer in ALGORITHMS:
            assert target not in {"sim", "datasets", "eval"}, f"algorithm layer {layer} imports {target}"
