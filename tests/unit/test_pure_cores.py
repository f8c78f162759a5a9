"""The numerical cores import no zenoh, rerun or asyncio: they are wrapped unchanged by process shells."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import pytest

import voltswarm.agents
import voltswarm.plant
import voltswarm.topology

# modules that talk to pandapower (which itself imports asyncio) load it lazily inside functions
CORES = ["voltswarm.plant", "voltswarm.agents", "voltswarm.topology"]
SHELLS = {"server", "process", "shell", "node"}  # process shells may import the bus


def _core_modules() -> list[str]:
    out = []
    for pkg in (voltswarm.plant, voltswarm.agents, voltswarm.topology):
        for info in pkgutil.iter_modules(pkg.__path__):
            if info.name not in SHELLS:
                out.append(f"{pkg.__name__}.{info.name}")
    return out


@pytest.mark.parametrize("module", _core_modules())
def test_core_module_imports_no_io_framework(module: str):
    code = (
        f"import sys, {module}\n"
        "bad = [m for m in ('zenoh', 'rerun', 'asyncio') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "", f"{module} imports {out.stdout.strip()}"


def test_there_are_core_modules():
    assert len(_core_modules()) >= 6
