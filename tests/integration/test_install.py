"""Installing: the clone's root is safe with a non-editable install, and an old Python is told so at once."""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROBE = (
    "import sys; sys.path[1:1] = [{target!r}, {site!r}]\n"  # after '' (the working directory), no .pth files
    "import voltswarm.plant, voltswarm.agents, voltswarm.topology\n"
    "from voltswarm.plant import load_case\n"
    "assert load_case('cigre-mv').name == 'cigre-mv'\n"
    "print(voltswarm.__file__, voltswarm.plant.__file__)\n"
)


@pytest.mark.slow
def test_a_non_editable_install_imports_from_the_clone_root_and_elsewhere(tmp_path: Path):
    """`pip install .` (here into a target folder), then Python started in the clone's root: the clone's own
    voltswarm/ comes first on sys.path and must still find voltswarm.plant (mapped from plant/). Python
    runs with -S so that the test environment's editable install (a .pth finder) cannot help."""
    target = tmp_path / "site"
    res = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(ROOT)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    probe = PROBE.format(target=str(target), site=sysconfig.get_paths()["purelib"])
    in_clone = subprocess.run([sys.executable, "-S", "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert in_clone.returncode == 0, in_clone.stderr
    assert in_clone.stdout.split() == [str(ROOT / "voltswarm/__init__.py"), str(ROOT / "plant/__init__.py")]
    elsewhere = subprocess.run([sys.executable, "-S", "-c", probe], cwd=tmp_path, capture_output=True, text=True,
                               timeout=120)
    assert elsewhere.returncode == 0, elsewhere.stderr
    assert elsewhere.stdout.split() == [str(target / "voltswarm/__init__.py"), str(target / "voltswarm/plant/__init__.py")]


def _python_310() -> str | None:
    """A working Python 3.10 interpreter, if this machine has one (on PATH or under pyenv)."""
    candidates = [shutil.which("python3.10"), *map(str, Path.home().glob(".pyenv/versions/3.10*/bin/python3.10"))]
    for c in candidates:
        if c and subprocess.run([c, "-c", "import sys; assert sys.version_info[:2] == (3, 10)"],
                                capture_output=True, timeout=30).returncode == 0:
            return c
    return None


def test_an_old_python_is_told_which_python_is_needed():
    """pip on Python 3.10 would report an unrelated dependency it cannot find; setup.py stops first."""
    old = _python_310()
    if old is None:
        pytest.skip("no Python 3.10 on this machine to try the install with")
    res = subprocess.run([old, "setup.py", "--version"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode != 0
    assert "voltswarm needs Python >= 3.11" in res.stderr and "3.10" in res.stderr
