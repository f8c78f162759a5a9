"""The controller core is pure: it imports numpy, scipy and the standard library's typing helpers only."""

import ast
from pathlib import Path

import pytest

AGENTS = Path(__file__).resolve().parents[2] / "agents"
PURE = ["riccati.py", "consensus.py", "laws.py", "leader.py", "realization.py"]
ALLOWED = {"__future__", "dataclasses", "typing", "numpy", "scipy"}


@pytest.mark.parametrize("name", PURE)
def test_pure_module_imports_nothing_else(name):
    tree = ast.parse((AGENTS / name).read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots = {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            roots = set() if node.level > 0 else {(node.module or "").split(".")[0]}
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "open":
            raise AssertionError(f"{name}:{node.lineno} calls open(): the core does no file I/O")
        else:
            continue
        assert roots <= ALLOWED, f"{name}:{node.lineno} imports {sorted(roots - ALLOWED)}"
