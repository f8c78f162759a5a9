"""The module structure: pure cores, leaf modules, engines that read only the plan, and no import cycle.

Modules are found by walking the source folders, so a new module is checked without being listed.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {"voltswarm": "voltswarm", "voltswarm.agents": "agents", "voltswarm.plant": "plant",
            "voltswarm.topology": "topology", "voltswarm.viz": "viz", "voltswarm.bench": "bench"}
CORES = ("voltswarm.agents", "voltswarm.plant", "voltswarm.topology")
SHELLS = {"voltswarm.agents.node", "voltswarm.plant.server", "voltswarm.topology.controller"}  # process shells
LEAVES = {"voltswarm.errors", "voltswarm.schema", "voltswarm.timebase", "voltswarm.limits"}
IO_FREE = ("voltswarm.agents", "voltswarm.topology")  # no file I/O at all (plant reads case files)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in PACKAGES.items():
        base = ROOT / folder
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            if pkg == "voltswarm" and parts and parts[0] in {f for f in PACKAGES.values() if f != "voltswarm"}:
                continue
            out[".".join([pkg, *parts])] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Every project module `name` imports, anywhere in the file (also inside functions and TYPE_CHECKING)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if is_pkg else name.split(".")[:-1]
                here = here[: len(here) - (node.level - 1)]
                base = ".".join([*here, base] if base else here)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        out |= {t for t in targets if t in MODULES and t != name}
    return out


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def test_the_walk_finds_the_modules():
    assert {"voltswarm.plan", "voltswarm.agents.controller", "voltswarm.engines.inprocess",
            "voltswarm.topology.channel", "voltswarm.plant.simulator"} <= set(MODULES)


def test_no_import_cycle():
    """Tarjan's strongly connected components: every component must be a single module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize("leaf", sorted(LEAVES))
def test_leaf_modules_import_nothing_of_the_project(leaf: str):
    assert GRAPH[leaf] == set()


def test_engines_read_the_plan_never_the_scenario_or_each_other():
    engines = [m for m in MODULES if m.startswith("voltswarm.engines.")]
    assert engines
    for e in engines:
        own = ".".join(e.split(".")[:3])  # an engine may be a package of its own modules
        bad = {m for m in GRAPH[e] if m.startswith(("voltswarm.scenario", "voltswarm.engines."))
               and m != own and not m.startswith(own + ".")}
        assert not bad, f"{e} imports {sorted(bad)}"


def test_cores_import_only_their_own_package_and_the_leaves():
    for m, deps in GRAPH.items():
        if m.startswith(CORES) and m not in SHELLS:
            own = ".".join(m.split(".")[:2])
            bad = {d for d in deps if not (d == own or d.startswith(own + ".") or d in LEAVES)}
            assert not bad, f"{m} imports {sorted(bad)}"


def test_pure_cores_do_no_file_io():
    for m, path in MODULES.items():
        if not m.startswith(IO_FREE) or m in SHELLS:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call):
                f = node.func
                called = f.id if isinstance(f, ast.Name) else (f.attr if isinstance(f, ast.Attribute) else "")
                assert called not in {"open", "read_text", "write_text", "read_bytes", "write_bytes"}, \
                    f"{m}:{node.lineno} does file I/O ({called})"


def test_cores_load_no_io_framework():
    """Import every core module in turn in a fresh interpreter: none brings in zenoh, rerun or asyncio."""
    cores = [m for m in MODULES if m.startswith(CORES) and m not in SHELLS]
    code = (
        "import importlib, sys\n"
        f"for m in {cores!r}:\n"
        "    importlib.import_module(m)\n"
        "    bad = [b for b in ('zenoh', 'rerun', 'asyncio') if b in sys.modules]\n"
        "    if bad:\n"
        "        print(m, bad)\n"
        "        break\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "", f"a core module loads an I/O framework: {out.stdout.strip()}"
