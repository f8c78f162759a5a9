"""`voltswarm margin`: the delay margin it reports is where a plain `voltswarm run` with the same delay and the
same criteria stops holding, and on paper-s2 the leader's proportional gain buys margin (docs/concepts/controllers.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from support import cli as _cli

from voltswarm.analysis.margin import Criteria, combinations, criteria_overrides, split_values

ROOT = Path(__file__).resolve().parents[2]
S2 = ROOT / "scenarios/paper-s2.toml"


def test_values_split_at_top_level_commas_only():
    assert split_values("0.2, 1") == ["0.2", "1"]
    assert split_values('[6.0,4.0],[60.0,12.0],"a,b"') == ["[6.0,4.0]", "[60.0,12.0]", '"a,b"']
    assert combinations(["a=1,2", "b=x"]) == [("a=1", "b=x"), ("a=2", "b=x")]


@pytest.mark.slow
def test_the_margin_is_where_a_run_with_that_delay_stops_holding(tmp_path: Path):
    crit = Criteria(duration_s=8.0, tail_s=2.0, band_pct=0.2, spread_pct=2.0)
    # the design before the delay work (leader kp 0.2, ki 0.5, tracker ki 5), whose margin lies within 0.2 s
    out = _cli("margin", str(S2), "--set", "controller.tracker.ki=5", "--set", "controller.leader.ki=0.5",
               "--vary", "controller.leader.kp=0.2,1",
               "--max-delay", "0.2", "--resolution", "0.02", "--duration", "8", "--json")
    assert out.returncode == 0, out.stderr
    low, high = json.loads(out.stdout)
    old = ["controller.tracker.ki=5", "controller.leader.ki=0.5"]
    assert low["overrides"] == [*old, "controller.leader.kp=0.2"] and high["overrides"] == [*old, "controller.leader.kp=1"]
    assert low["margin_s"] is not None and low["first_fail_s"] is not None
    assert low["first_fail_s"] - low["margin_s"] <= 0.02 + 1e-9
    # the documented finding: the proportional gain buys delay margin (and speed)
    assert high["margin_s"] > low["margin_s"] and high["settling_s"] < low["settling_s"]
    # an independent check through `voltswarm run`: the same criteria hold at the margin and fail just beyond it
    for delay, code in ((low["margin_s"], 0), (low["first_fail_s"], 1)):
        sets = [s for o in (*old, "controller.leader.kp=0.2", *criteria_overrides(delay, crit, True)) for s in ("--set", o)]
        run = _cli("run", str(S2), "--engine", "inprocess", "--out", str(tmp_path / f"{delay:g}"), "-q", *sets)
        assert run.returncode == code, (delay, run.stdout, run.stderr)


@pytest.mark.parametrize("args, says", [
    (["--vary", "nokey"], "KEY=V1,V2"),
    (["--vary", "controller.leader.kq=1,2"], "controller.leader.kq"),
    (["--resolution", "0"], "--resolution > 0"),
    (["--tail", "30", "--duration", "20"], "--tail < --duration"),
])
def test_bad_options_exit_2_naming_them(args: list[str], says: str):
    out = _cli("margin", str(S2), *args)
    assert out.returncode == 2 and says in out.stderr, out.stderr


def test_a_scenario_with_process_faults_is_refused():
    out = _cli("margin", str(ROOT / "scenarios/faults.toml"))
    assert out.returncode == 2 and "[[faults]]" in out.stderr, out.stderr
