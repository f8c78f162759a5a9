"""The example law against independent references: with a = 1 it is voltswarm's linear consensus (the fixed law,
k = 20 on K = [60, 12]) to rounding; with a < 1 one pinned agent reaches its reference in finite time, where the
linear law only approaches it exponentially; and voltswarm finds it by its entry point."""

from __future__ import annotations

from pathlib import Path

import pytest
from voltswarm_finite_time import FiniteTime

from voltswarm import lawplugins
from voltswarm.agents.laws import FixedGainLaw, Terms
from voltswarm.scenario.plan import load_plan


def test_voltswarm_finds_it_by_its_entry_point_with_its_parameters():
    found = lawplugins.find("finite-time")
    assert found.cls is FiniteTime and "voltswarm-finite-time" in found.origin
    assert [p.name for p in FiniteTime.PARAMS] == ["k1", "k2", "a", "substep_s"]


def test_with_a_1_it_is_the_linear_consensus_to_rounding():
    ours, linear = FiniteTime(a=1.0), FixedGainLaw(k=20.0)
    for t in (Terms(0.3, -0.1, 0.05, 0.0, 3.0), Terms(-1e-3, 2e-3, 0.0, 0.0, 2.0), Terms(0.0, 0.0, 0.2, 0.1, 1.0)):
        a = ours.step_one(0.1, -0.2, 0.0, t, 0.01)
        b = linear.step_one(0.1, -0.2, 20.0, t, 0.01)
        assert a[0] == pytest.approx(b[0], rel=1e-12, abs=1e-15) and a[1] == pytest.approx(b[1], rel=1e-12, abs=1e-15)
        assert a[3] == pytest.approx(b[3], rel=1e-12, abs=1e-12)


def _pinned(law: FiniteTime, seconds: float, dt: float = 0.01) -> float:
    """One agent pinned (ι = 1) to x_r = 1 from rest, no neighbours: |x1 − 1| after `seconds`."""
    x1 = x2 = 0.0
    for _ in range(round(seconds / dt)):
        x1, x2, _, _ = law.step_one(x1, x2, 0.0, Terms(0.0, 0.0, x1 - 1.0, x2, 1.0), dt)
    return abs(x1 - 1.0)


def test_below_a_1_a_pinned_agent_reaches_its_reference_in_finite_time():
    finite, linear = FiniteTime(k1=60.0, k2=12.0, a=0.8), FiniteTime(k1=60.0, k2=12.0, a=1.0)
    assert _pinned(finite, 2.0) < 1e-12  # there, to rounding (measured: 1.8e-15) ...
    assert _pinned(linear, 2.0) > 1e-6  # ... where the linear law, exponentially, is not (8.2e-6)


def test_it_runs_paper_s2_and_passes_its_expectations_in_process(tmp_path: Path):
    from voltswarm.engines import RunControl, inprocess
    from voltswarm.results.sinks import RunRecorder

    scenario = Path(__file__).resolve().parents[3] / "scenarios/paper-s2.toml"
    summary = inprocess.run(load_plan(scenario, ["controller.law=finite-time"]), [RunRecorder(tmp_path)], RunControl())
    assert summary.completed and all(e.passed for e in summary.expect), summary.expect
