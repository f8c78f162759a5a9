"""The module structure: each package's docstring says what it may import, and the code keeps to it.

A package's `__init__.py` docstring has a line `Imports: voltswarm.x, voltswarm.y.z, ...` naming the packages or
modules its modules may import beyond their own package and the leaves (the modules directly in voltswarm/, which
import nothing of the project). A process shell inside a pure core says its own `Imports (a process shell): ...`
in its module docstring. Modules are found by walking the source folders, so a new module is checked without
being listed, and a new package must declare its rule.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {name: ROOT / folder for name, folder in
            tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"].items()}
CORES = ("voltswarm.agents", "voltswarm.plant", "voltswarm.topology")
IO_FREE = ("voltswarm.agents", "voltswarm.topology")  # no file I/O at all (plant reads case files)
RULE = re.compile(r"^Imports(?P<shell> \(a process shell\))?:(?P<names>.*?)(?:\n\n|\Z)", re.M | re.S)


def _modules() -> dict[str, Path]:
    out = {}
    mapped = {p.resolve() for n, p in PACKAGES.items() if n != "voltswarm"}
    for pkg, base in PACKAGES.items():
        for path in sorted(base.rglob("*.py")):
            if pkg == "voltswarm" and any(path.is_relative_to(m) for m in mapped):
                continue
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([pkg, *parts])] = path
    return out


MODULES = _modules()
PACKAGE_NAMES = {m for m, p in MODULES.items() if p.name == "__init__.py"}
LEAVES = {m for m, p in MODULES.items() if m.count(".") == 1 and m not in PACKAGE_NAMES and p.parent == ROOT / "voltswarm"
          and m != "voltswarm.__main__"}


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


def _rule(doc: str | None) -> tuple[bool, set[str]] | None:
    """(is a process shell, the names it may import) from a docstring's `Imports:` line, or None without one."""
    m = RULE.search(doc or "")
    if m is None:
        return None
    names = set(re.findall(r"voltswarm(?:\.\w+)+", m.group("names")))
    unknown = names - set(MODULES)
    assert not unknown, f"an Imports: line names what does not exist: {sorted(unknown)}"
    return bool(m.group("shell")), names


def _doc(module: str) -> str | None:
    return ast.get_docstring(ast.parse(MODULES[module].read_text(encoding="utf-8")))


SHELLS = {m for m in MODULES if (r := _rule(_doc(m))) is not None and r[0]}


def _package_of(module: str) -> str:
    """The subpackage whose rule governs `module`: its own top-level subpackage of voltswarm."""
    parts = module.split(".")
    return ".".join(parts[:2])


def _allowed(module: str) -> set[str]:
    own = _rule(_doc(module))
    if own is not None:
        return own[1]
    rule = _rule(_doc(_package_of(module)))
    assert rule is not None, f"{_package_of(module)}'s docstring has no `Imports:` line saying what it may import"
    return rule[1]


def _within(dep: str, names: set[str]) -> bool:
    return any(dep == n or dep.startswith(n + ".") for n in names)


def test_the_walk_finds_the_modules():
    assert {"voltswarm.scenario.plan", "voltswarm.agents.controller", "voltswarm.engines.inprocess",
            "voltswarm.topology.channel", "voltswarm.plant.simulator", "voltswarm.runtime.wire"} <= set(MODULES)
    assert {"voltswarm.agents.node", "voltswarm.plant.server", "voltswarm.topology.controller"} == SHELLS
    assert {"voltswarm.errors", "voltswarm.lawplugins", "voltswarm.provenance", "voltswarm.schema",
            "voltswarm.timebase"} == LEAVES


def test_every_subpackage_says_what_it_may_import():
    subpackages = {_package_of(m) for m in MODULES if m.count(".") >= 1 and m not in LEAVES}
    missing = sorted(p for p in subpackages if _rule(_doc(p)) is None)
    assert not missing, f"no `Imports:` line in the docstring of {missing}"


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


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m not in LEAVES and m != "voltswarm"))
def test_each_module_imports_only_what_its_package_allows(module: str):
    own = _package_of(module)
    allowed = _allowed(module)
    bad = {d for d in GRAPH[module] if d not in LEAVES | {"voltswarm"} and d != own and not d.startswith(own + ".")
           and not _within(d, allowed)}
    assert not bad, f"{module} imports {sorted(bad)}, which {own}'s Imports: line does not allow"


def test_engines_import_no_other_engine():
    """An engine is a subpackage of voltswarm.engines; the modules directly in it (the registry, `outcome`) are
    what every engine shares."""
    engines = {m for m in PACKAGE_NAMES if m.count(".") == 2 and m.startswith("voltswarm.engines.")}
    assert {"voltswarm.engines.inprocess", "voltswarm.engines.swarm"} <= engines
    for e in (m for m in MODULES if m.startswith(tuple(f"{x}." for x in engines)) or m in engines):
        own = next(x for x in engines if e == x or e.startswith(x + "."))
        bad = {m for m in GRAPH[e] if any(m == x or m.startswith(x + ".") for x in engines - {own})}
        assert not bad, f"{e} imports {sorted(bad)}"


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
