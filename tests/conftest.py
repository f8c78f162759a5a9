"""The test tiers, and shared fixtures (plants are expensive to settle, so each built-in case is settled once).

Tiers, chosen by name: the default run (`python -m pytest`) is the fast tier; `--run-slow`, `--run-realtime` and
`--run-soak` add the tests marked `slow`, `realtime` and `soak` (trio's way: an option, not a `-m` in addopts that
a user's own `-m` would replace). A test belongs to at most one tier.
"""

from __future__ import annotations

import os
import re
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from voltswarm.plant.case import Case, load_case

TIERS = {"slow": "--run-slow", "realtime": "--run-realtime", "soak": "--run-soak"}


def pytest_addoption(parser: pytest.Parser) -> None:
    for tier, option in TIERS.items():
        parser.addoption(option, action="store_true", help=f"also run the {tier} tier (tests marked {tier})")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Deselect the tests of every tier not asked for."""
    keep, drop = [], []
    for item in items:
        tiers = [t for t in TIERS if item.get_closest_marker(t) is not None]
        if len(tiers) > 1:
            raise pytest.UsageError(f"{item.nodeid} is marked {' and '.join(tiers)}: a test belongs to one tier")
        (keep if all(config.getoption(TIERS[t]) for t in tiers) else drop).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


@pytest.fixture(scope="session", autouse=True)
def _own_tmpdir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Every temporary file of the tests and of the processes they start (the launcher's component logs, which a
    failed or SIGKILLed run keeps) under pytest's own base directory, which pytest prunes, not in /tmp."""
    d = tmp_path_factory.mktemp("tmp")
    old, tempfile.tempdir = tempfile.tempdir, str(d)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TMPDIR", str(d))
        yield
    tempfile.tempdir = old


@pytest.fixture(scope="session")
def cigre() -> Case:
    return load_case("cigre-mv")


@pytest.fixture(scope="session")
def pogaku() -> Case:
    return load_case("pogaku-4dg")


def _run_ids() -> set[str]:
    """The run ids (VOLTSWARM_RUN_ID) of every process on this machine that has one."""
    out = set()
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            out |= {e.split(b"=", 1)[1].decode() for e in env if e.startswith(b"VOLTSWARM_RUN_ID=")}
    return out


@pytest.fixture
def run_ids() -> Callable[[], set[str]]:
    """A function giving the run ids of the swarm processes alive now (to check that none survived)."""
    return _run_ids


def _children_of(pid: int) -> dict[int, str]:
    """{pid: run id} of the processes whose parent is pid and that belong to a swarm run."""
    out = {}
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            status = Path(f"/proc/{p}/status").read_text()
            env = Path(f"/proc/{p}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(re.search(r"^PPid:\s+(\d+)", status, re.M).group(1))  # type: ignore[union-attr]
        ids = [e.split(b"=", 1)[1].decode() for e in env if e.startswith(b"VOLTSWARM_RUN_ID=")]
        if ppid == pid and ids:
            out[int(p)] = ids[0]
    return out


@pytest.fixture
def children_of() -> Callable[[int], dict[int, str]]:
    """A function giving {pid: run id} of a launcher's swarm processes."""
    return _children_of


def _tagged(tag: str) -> set[int]:
    """Processes whose environment carries VOLTSWARM_TEST_TAG=tag (a launcher passes its environment on to
    every component it starts, whatever session or process group they are in)."""
    out = set()
    needle = f"VOLTSWARM_TEST_TAG={tag}".encode()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if needle in (d / "environ").read_bytes().split(b"\0"):
                    out.add(int(d.name))
            except OSError:
                pass
    return out


class Tagged:
    """tagged(tag): the pids of the processes started with VOLTSWARM_TEST_TAG=tag in their environment."""

    def __call__(self, tag: str) -> set[int]:
        return _tagged(tag)

    def assert_gone(self, tag: str, what: str, within_s: float = 5.0) -> None:
        """Assert that no such process is left within within_s (they may be exiting)."""
        deadline = time.monotonic() + within_s
        while _tagged(tag) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _tagged(tag), f"{what}: a process outlived it"


@pytest.fixture
def tagged() -> Tagged:
    return Tagged()
