"""`voltswarm loop`: the linearized leader loop predicts what the nonlinear runs do (docs/concepts/controllers.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from support import cli as _cli

ROOT = Path(__file__).resolve().parents[2]
S2 = ROOT / "scenarios/paper-s2.toml"


@pytest.mark.slow
def test_the_linear_loop_predicts_the_limit_cycle_of_the_old_leader_and_the_margin_of_the_new(tmp_path: Path):
    # the design before the delay work: leader kp 0.2 (judged here) and tracker ki 5
    out = _cli("loop", str(S2), "--set", "controller.tracker.ki=5", "--kp", "0.2,3", "--ki", "0.5", "--delays",
               "0.02,0.1", "--settle", "10", "--window", "12", "--json")
    assert out.returncode == 0, out.stderr
    rows = {(r["delay_s"], r["kp"]): r for r in json.loads(out.stdout)}
    for r in rows.values():  # consensus, trackers and island are stable with the leader's loop open
        assert r["settled"] and 30 < r["dc_gain"] < 40, r  # the pilot's sensitivity to x1, pu/pu
    assert rows[0.02, 0.2]["phase_margin_deg"] > 5 and rows[0.02, 0.2]["verdict"] != "oscillates"
    assert rows[0.1, 0.2]["phase_margin_deg"] < 0 and rows[0.1, 0.2]["verdict"] == "oscillates"
    assert rows[0.1, 3.0]["phase_margin_deg"] > 10 and rows[0.1, 3.0]["verdict"] == "holds"
    # the nonlinear runs agree: at 100 ms the old leader (kp 0.2) falls into its limit cycle, kp 3 holds
    s100 = str(ROOT / "scenarios/paper-s2-delay-100.toml")
    old = _cli("run", s100, "--engine", "inprocess", "--out", str(tmp_path / "old"), "-q",
               "--set", "controller.leader.kp=0.2", "--set", "controller.leader.ki=0.5", "--set", "controller.tracker.ki=5")
    assert old.returncode == 1, old.stdout + old.stderr
    summary = json.loads((tmp_path / "old" / "summary.json").read_text())
    tail = next(e for e in summary["expect"] if e["name"].startswith("no limit cycle"))
    assert not tail["passed"] and tail["value"] > 1.0  # % off V_ref over the last 2 s
    new = _cli("run", s100, "--engine", "inprocess", "--out", str(tmp_path / "new"), "-q",
               "--set", "controller.leader.ki=0.5", "--set", "controller.tracker.ki=5")
    assert new.returncode == 0, new.stdout + new.stderr


def test_bad_input_is_named():
    out = _cli("loop", str(S2), "--delays", "0,soon")
    assert out.returncode == 2 and "--delays" in out.stderr and "soon" in out.stderr
    out = _cli("loop", str(ROOT / "scenarios/di-ring.toml"), "--delays", "0")
    assert out.returncode == 2 and "grid scenario" in out.stderr
    out = _cli("loop", str(S2), "--window", "1")
    assert out.returncode == 2 and "--window" in out.stderr
