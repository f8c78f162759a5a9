"""Runs interrupted at random moments leave no process behind, and what they recorded stays readable.

Each round starts `voltswarm run` on the swarm (paper-s2, lockstep: launcher, plant server, topology
controller, four agents) and, at a random moment between its start and the end of its run, does one of:
SIGINT or SIGTERM to the launcher, or SIGKILL to one of its components chosen at random. The launcher must
then exit within 20 s with a status that says what happened (or, signalled before the interpreter had
loaded voltswarm, die of the signal with nothing started or written), and no process started with the
round's tag may outlive it. The slow tier runs 10 rounds, the soak tier 100.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from conftest import Tagged

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios/paper-s2.toml"
ACTIONS = ("SIGINT launcher", "SIGTERM launcher", "SIGKILL component")
EXIT = {"SIGINT launcher": {0, 3, 130}, "SIGTERM launcher": {0, 3, 130}, "SIGKILL component": {0, 3}}


def _interrupt(p: subprocess.Popen[str], action: str, rng: random.Random,
               children_of: Callable[[int], dict[int, str]]) -> str:
    """Do `action` to the run now; what was done."""
    if action != "SIGKILL component":
        p.send_signal(signal.SIGINT if action.startswith("SIGINT") else signal.SIGTERM)
        return ""
    t0 = time.monotonic()
    kids = sorted(children_of(p.pid))
    while not kids and p.poll() is None and time.monotonic() - t0 < 60:  # none started yet: wait for one
        time.sleep(0.02)
        kids = sorted(children_of(p.pid))
    if not kids:
        return " (the run ended first)"
    victim = rng.choice(kids)
    with contextlib.suppress(ProcessLookupError):
        os.kill(victim, signal.SIGKILL)
    return f" (pid {victim})"


def _check_files(out: Path, what: str) -> None:
    """summary.json and trace.csv, where written, parse, and the trace ends where the summary says."""
    if not (out / "summary.json").exists():
        return
    s = json.loads((out / "summary.json").read_text())
    assert s["stop"] in ("end", "interrupted", "error"), (what, s["stop"])
    with (out / "trace.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows and all(len(r) == len(rows[0]) for r in rows), what
    if rows[1:]:
        assert float(rows[-1][0]) == pytest.approx(s["sim_s"], abs=1e-9), what


def _round(rng: random.Random, out: Path, tagged: Tagged,
           children_of: Callable[[int], dict[int, str]]) -> str:
    action, delay = rng.choice(ACTIONS), rng.uniform(0.0, 6.0)
    tag = uuid.uuid4().hex
    p = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(SCENARIO), "--engine", "swarm",
                          "--out", str(out), "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "VOLTSWARM_TEST_TAG": tag})
    what = f"{action} at {delay:.2f} s"
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < delay and p.poll() is None:
            time.sleep(0.02)
        if p.poll() is None:
            what += _interrupt(p, action, rng, children_of)
        _, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    tagged.assert_gone(tag, f"{what}: the launcher", within_s=3.0)
    if p.returncode in (-signal.SIGINT, -signal.SIGTERM):  # the signal came before Python had voltswarm loaded:
        assert not out.exists(), what  # the default action, with nothing started or written yet
    else:
        assert p.returncode in EXIT[action], (what, p.returncode, err[-2000:])
    _check_files(out, what)
    return what


@pytest.mark.parametrize("rounds", [pytest.param(10, marks=pytest.mark.slow),
                                    pytest.param(100, marks=[pytest.mark.soak, pytest.mark.timeout(2400)])])
def test_interrupted_runs_leave_no_process_behind(rounds: int, tmp_path: Path, tagged, children_of):
    rng = random.Random(rounds)
    for i in range(rounds):  # every check is in the round
        _round(rng, tmp_path / f"r{i}", tagged, children_of)
