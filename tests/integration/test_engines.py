"""The in-process engine's two paths through the shared cores, and what every engine must do with its sinks."""

from __future__ import annotations

from pathlib import Path

import pytest

from voltswarm.engines import ENGINES, RunControl, inprocess
from voltswarm.results.sinks import RunRecorder
from voltswarm.scenario.file import load_scenario
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = [p for p in sorted((ROOT / "scenarios").glob("*.toml")) if not load_scenario(p).faults]  # faults: swarm


def _duration(path: Path) -> float:
    """Grid scenarios of four IIDGs in full, larger ones for 11 s (past their last network event at 10 s);
    double-integrator ones long enough to pass their events (the per-agent path passes every message one by
    one and is slower)."""
    sc = load_scenario(path)
    full = float(sc.meta["duration_s"])
    if sc.grid:
        return full if len(sc.agents) <= 4 else min(full, 11.0)
    return min(full, 2.0 if len(sc.agents) <= 20 else 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_per_agent_path_gives_the_same_trace_as_the_vectorized_path(scenario: Path, tmp_path: Path):
    """One AgentController and one channel Receiver per agent, messages passed one at a time (as the swarm's
    agent processes do), against one ControllerGroup and one NetworkChannel for all: the same bytes."""
    sc, cut = load_scenario(scenario), _duration(scenario)
    # a grid run cut short drops its expectations (they may judge a later time); the traces must still agree
    short = sc.grid and cut < float(sc.meta["duration_s"])
    a, b = _both_paths(load_plan(scenario, [f"scenario.duration_s={cut}", *(["expect=[]"] if short else [])]), tmp_path)
    assert [r.passed for r in a.expect] == [r.passed for r in b.expect]


def _both_paths(plan, tmp_path: Path):  # type: ignore[no-untyped-def]
    """The plan on the engine's default path and on the per-agent path: the same trace bytes, metrics, packet
    counts and final agents; (default summary, per-agent summary)."""
    out = {}
    for per_agent in (False, True):
        d = tmp_path / str(per_agent)
        d.mkdir()
        out[per_agent] = inprocess.run(plan, [RunRecorder(d)], RunControl(), per_agent=per_agent)
    assert (tmp_path / "False/trace.csv").read_bytes() == (tmp_path / "True/trace.csv").read_bytes()
    a, b = out[False], out[True]
    assert repr(a.metrics) == repr(b.metrics) and a.comm == b.comm and repr(a.agents) == repr(b.agents)  # nan: a divergence
    return a, b


@pytest.mark.slow
@pytest.mark.parametrize("law", ["safeguarded", "paper", "fixed", "dapi", "droop"])
@pytest.mark.parametrize(("dt", "comm"), [(0.001, 0.003), (0.01, 0.02)])  # at 10 ms the laws take 10 steps a period
def test_the_compiled_path_gives_the_per_agent_trace_with_every_law_and_channel_effect(law: str, dt: float, comm: float,
                                                                                       tmp_path: Path):
    """The double integrator runs on the compiled path; here under random-graph switching with per-link
    delays of 2-30 ms, 20 % loss, ±10 % weight noise and samples expiring after two communication periods,
    against the per-agent path: the same trace, metrics and packet counts."""
    plan = load_plan(ROOT / "scenarios/scale/random-16.toml", [
        "scenario.duration_s=1.5", f"controller.law={law}", "network.delay_s=0.002", "network.delay_max_s=0.03",
        f"controller.control_period_s={dt}", f"controller.comm_period_s={comm}", "network.loss=0.2",
        "network.weight_noise_pct=10", f"controller.stale_after_s={2 * comm}", "controller.activation_s=0.05"])
    a, _ = _both_paths(plan, tmp_path)
    assert a.comm.dropped > 0 and a.comm.delivered > 0


class _Boom(RunRecorder):
    """A sink that fails on its 50th sample (a full disk, say)."""

    def __init__(self, out: Path) -> None:
        super().__init__(out)
        self.count = 0

    def on_sample(self, sample):  # type: ignore[no-untyped-def]
        self.count += 1
        if self.count == 50:
            raise OSError(28, "No space left on device")
        super().on_sample(sample)


def test_a_failing_run_still_ends_every_sink_and_raises_with_its_traceback(tmp_path: Path):
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    sink = _Boom(tmp_path)
    with pytest.raises(OSError, match="No space left"):
        inprocess.run(plan, [sink], RunControl())
    import json

    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop"] == "error" and "No space left" in summary["error"] and summary["completed"] is False
    rows = (tmp_path / "trace.csv").read_text().splitlines()
    assert len(rows) == 50  # the header and the 49 samples before the failure


class _StopAfter(RunRecorder):
    """A sink that asks the run to stop once it has 20 samples (as a signal handler would)."""

    def __init__(self, out: Path, control: RunControl) -> None:
        super().__init__(out)
        self.control, self.seen = control, 0

    def on_sample(self, sample):  # type: ignore[no-untyped-def]
        super().on_sample(sample)
        self.seen += 1
        if self.seen == 20:
            self.control.stop = "test"


def test_a_stop_request_ends_the_run_at_the_next_step(tmp_path: Path):
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    control = RunControl()
    summary = inprocess.run(plan, [_StopAfter(tmp_path, control)], control)
    assert summary.stop == "interrupted" and not summary.completed
    # the 20th sample is row 19, at step 190 (every 10 steps): the run stops before step 190 starts
    assert summary.sim_s == pytest.approx(190 * plan.dt)
    assert all(r.status == "not judged" for r in summary.expect if r.kind == "metric")


def test_the_engine_registry_is_what_the_cli_offers(capsys):
    from voltswarm.commands.cli import build_parser

    for name in ENGINES:
        assert build_parser().parse_args(["run", "s.toml", "--engine", name]).engine == name
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "s.toml", "--engine", "warp"])
    assert "invalid choice: 'warp'" in capsys.readouterr().err


def test_a_law_that_does_not_track_is_judged_against_the_scenarios_reference(tmp_path: Path):
    """Droop on the double integrator has no secondary control: the agents stay at 0 while the scenario's
    reference steps to 1 at 0.1 s. The trace's dq_ref is that reference, the run never settles and ends
    100 % off (judged against its own x1_ref, which stays 0, it would 'pass')."""
    s = ENGINES["inprocess"].run(load_plan(ROOT / "scenarios/di-ring.toml", ["controller.law=droop"]),
                                 [RunRecorder(tmp_path)], RunControl(), "lockstep")
    assert s.metrics.settling_s is None and s.metrics.final_error_pct == pytest.approx(100.0)
    assert not s.passed
    rows = [r.split(",") for r in (tmp_path / "trace.csv").read_text().splitlines()[1:]]
    assert {float(r[2]) for r in rows if float(r[0]) >= 0.11} == {1.0}
