"""`voltswarm compare`: each cell is the verdict `voltswarm run` gives for the same scenario and overrides."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
S100 = ROOT / "scenarios/paper-s2-delay-100.toml"
OLD = ("controller.leader.ki=0.5", "controller.tracker.ki=5")  # with kp 0.2: the design before the delay work


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "voltswarm.cli", *args], capture_output=True, text=True, timeout=600)


def test_cells_agree_with_voltswarm_run(tmp_path: Path):
    sets = [s for o in OLD for s in ("--set", o)]
    out = _cli("compare", str(S100), *sets, "--vary", "controller.leader.kp=3,0.2", "--json")
    assert out.returncode == 0, out.stderr
    cells = json.loads(out.stdout)
    assert [c["overrides"] for c in cells] == [[*OLD, "controller.leader.kp=3"], [*OLD, "controller.leader.kp=0.2"]]
    for c in cells:
        d = tmp_path / c["overrides"][-1]
        run = _cli("run", str(S100), "--engine", "inprocess", "--out", str(d), "-q",
                   *[s for o in c["overrides"] for s in ("--set", o)])
        summary = json.loads((d / "summary.json").read_text())
        assert run.returncode == (0 if c["passed"] else 1), (c, run.stdout)
        failed = [e["name"] for e in summary["expect"] if not e["passed"]]
        assert c["failed"] == (failed[0] if failed else None)
        assert c["settling_s"] == summary["metrics"]["settling_s"]
    assert cells[0]["passed"] and not cells[1]["passed"]  # the old leader limit-cycles at 100 ms


def test_a_scenario_with_process_faults_is_refused():
    out = _cli("compare", str(ROOT / "scenarios/paper-s2.toml"), str(ROOT / "scenarios/faults.toml"))
    assert out.returncode == 2 and "[[faults]]" in out.stderr, out.stderr
