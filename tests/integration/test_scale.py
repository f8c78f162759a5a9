"""Scale-free on the agent model: the scale family (scenarios/scale/), one controller for N = 4 ... 1000."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from support import cli

from voltswarm.engines import RunControl, inprocess
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]
FAMILY = sorted((ROOT / "scenarios/scale").glob("*.toml"), key=lambda p: (p.stem.split("-")[0], int(p.stem.split("-")[1])))
UP_TO_256 = [p for p in FAMILY if int(p.stem.split("-")[1]) <= 256]


def test_the_family_differs_only_in_size_leaders_and_trace_period():
    """The same gains, unchanged, for every N: every controller and network setting is the same."""
    plans = [load_plan(p) for p in FAMILY]
    assert {len(p.ids) for p in plans} == {4, 16, 64, 256, 1000}
    assert len({p.law for p in plans}) == 1
    assert len({(p.channel.delay_steps.max(), p.channel.loss_probability, p.channel.comm_period,
                 p.channel.hold_steps, p.dt) for p in plans}) == 1
    assert len({a.controller.iota for p in plans for a in p.agents if a.controller.pinned}) == 1


@pytest.mark.slow
@pytest.mark.parametrize("scenario", UP_TO_256, ids=[p.stem for p in UP_TO_256])
def test_every_agent_settles_into_the_2_percent_band_within_20_s(scenario: Path):
    """Random graphs redrawn every 0.2-1 s (2 % pinned) and rings whose links fail (one leader in 8), with
    20 ms delays and 1 % loss: no divergence and every agent's x1 within 2 % of the step for good before 20 s."""
    s = inprocess.run(load_plan(scenario), [], RunControl())
    assert s.completed and all(r.passed for r in s.expect), [(r.name, r.value) for r in s.expect if not r.passed]
    assert s.metrics.settling_s is not None and s.metrics.settling_s < 20.0


@pytest.mark.slow
def test_1000_agents_on_switching_random_graphs_settle_within_20_s():
    """The issue's case: 1000 agents, redraws every 0.2-1 s, 20 pinned, 20 ms delays, 1 % loss."""
    s = inprocess.run(load_plan(ROOT / "scenarios/scale/random-1000.toml"), [], RunControl())
    assert s.metrics.settling_s is not None and s.metrics.settling_s < 20.0
    assert s.metrics.final_error_pct is not None and s.metrics.final_error_pct < 0.5


def _bench(*args: str) -> subprocess.CompletedProcess[str]:
    return cli("bench", "scale", *args, cwd="/")


@pytest.mark.slow
def test_bench_scale_reports_the_compiled_path_next_to_the_per_agent_path():
    out = _bench("--agents", "16", "--runs", "1", "--seconds", "0.5", "--reference-seconds", "0.05", "--json")
    assert out.returncode == 0, out.stderr
    row = json.loads(out.stdout)["sizes"][0]
    assert row["n"] == 16 and row["rtf"] > 0 and row["reference_rtf"] > 0
    assert row["ratio"] == pytest.approx(row["rtf"] / row["reference_rtf"])


@pytest.mark.parametrize("args", [["--agents", "17"], ["--agents", "x"], ["--runs", "0"], ["--seconds", "-1"]])
def test_bench_scale_bad_options_exit_2_saying_what_to_give(args: list[str]):
    out = _bench(*args)
    assert out.returncode == 2 and "error:" in out.stderr and "Traceback" not in out.stderr


def test_a_swarm_too_large_for_the_memory_is_refused_before_anything_starts(monkeypatch, tmp_path: Path, capsys):
    """16 agent processes at 180 MiB each do not fit in 1 GiB: exit 2 saying to use --engine inprocess, no
    process started and no run directory made."""
    from voltswarm.commands import cli
    from voltswarm.commands import run as runcmd
    monkeypatch.setattr(runcmd, "_available_mib", lambda: 1024.0)
    out = tmp_path / "run"
    code = cli.main(["run", str(ROOT / "scenarios/scale/ring-16.toml"), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "16 agent processes" in err and "--engine inprocess" in err
    assert not out.exists()
