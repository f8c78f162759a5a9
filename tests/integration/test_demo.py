"""`voltswarm demo`, the main job: the live story on the swarm in real time, with its recording."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from support import SCENARIOS, calibrate, held, not_held

if TYPE_CHECKING:
    from conftest import Tagged

from voltswarm.results.summary import OVERLOADED_PCT
from voltswarm.scenario.plan import load_plan
from voltswarm.viz import dashboard


def _listening(pids: set[int]) -> list[str]:
    lines = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout.splitlines()
    return [ln.split()[3] for ln in lines if any(f"pid={p}," in ln for p in pids)]


def _demo(out: Path, cwd: Path, tagged: Tagged, clock: str) -> tuple[int, str, list[str]]:
    """One demo (CI set: no viewer, the recording saved), started elsewhere than the clone; its exit status,
    its stderr, and the addresses its processes listened on while the swarm ran."""
    tag = uuid.uuid4().hex
    short = ["--set", "scenario.duration_s=6"] if clock == "lockstep" else []  # 1.5 s after the restart
    p = subprocess.Popen([sys.executable, "-m", "voltswarm", "demo", "--out", str(out), "--clock", clock, *short], cwd=cwd,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         env={**os.environ, "CI": "true", "VOLTSWARM_TEST_TAG": tag})
    seen: set[str] = set()
    deadline = time.monotonic() + 240
    while p.poll() is None and time.monotonic() < deadline:
        seen.update(_listening(tagged(tag)))
        time.sleep(0.5)
    out_text, err = p.communicate(timeout=60)
    tagged.assert_gone(tag, "the demo")
    return p.returncode, out_text + err, sorted(seen)


@pytest.mark.parametrize("clock", ["lockstep", pytest.param("realtime", marks=pytest.mark.realtime)])
def test_the_demo_runs_its_story_saves_it_listens_on_loopback_and_leaves_nothing(clock: str, tmp_path: Path, tagged):
    """The demo headless (as CI runs it): its story, its recording with every panel, loopback only, no process
    left. Lockstep in the fast tier; in real time (its default) after a calibration, in the real-time tier."""
    if clock == "realtime":
        plan = load_plan(SCENARIOS / "demo.toml")
        floor = calibrate(len(plan.ids), plan.dt, plan.channel.comm_period)
        if not held(floor):
            pytest.skip(not_held(floor, "the demo in real time"))
    out = tmp_path / "demo"
    code, text, addresses = _demo(out, tmp_path, tagged, clock)
    s = json.loads((out / "summary.json").read_text())
    if clock == "realtime":
        assert s["timing"]["deadline_miss_pct"] <= OVERLOADED_PCT, (s["timing"]["deadline_miss_pct"], floor)
    assert code == 0, (text[-3000:], [e for e in s["expect"] if not e["passed"]])
    for needed in ("load 5 MVA", "link 2–3 down", "kill agent-3", "restarted", str(out / dashboard.RECORDING)):
        assert needed in text, needed
    assert s["clock"] == clock and s["engine"] == "swarm" and len(s["faults"]) == 1
    assert addresses and all(a.startswith("127.0.0.1:") for a in addresses), addresses
    rec = dashboard.read(out / dashboard.RECORDING)
    assert set(dashboard.entities(grid=True)) <= set(rec)
    # agent 3's node turned grey while its process was dead, and its colour came back after the restart
    grey = [tuple(dashboard.GREY) == tuple(int(c >> s & 255) for s in (24, 16, 8)) for c in
            (row[2] for row in rec["/graph"]["GraphNodes:colors"] if row is not None)]
    assert True in grey and grey[-1] is False
