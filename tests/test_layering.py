"""The package layering, read from the imports themselves (ast, nothing is imported).

renderer/ is the algorithm, sim/ the machine model that replays its traces, experiments/ the
studies and the CLI on top.  Imports may only point down that stack: renderer imports neither
sim nor experiments, and sim does not import experiments.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"renderer": ("sim", "experiments"), "sim": ("experiments",)}


def imported_packages(path: Path) -> set[str]:
    """Top-level names of every absolute import in ``path``, at any depth (lazy ones too)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_imported_packages_sees_lazy_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\ndef g():\n    from sim.cache import x\n    import experiments.cli\n")
    assert imported_packages(f) == {"os", "sim", "experiments"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_upward_imports(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        hits = imported_packages(path) & set(FORBIDDEN[package])
        bad += [f"{path.relative_to(ROOT)} imports {h}" for h in sorted(hits)]
    assert not bad, "; ".join(bad)
