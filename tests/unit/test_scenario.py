"""Scenario loading: overrides, references, the reference profile."""

from __future__ import annotations

from pathlib import Path

import pytest

from voltswarm.agents.leader import ReferenceProfile
from voltswarm.errors import ScenarioError
from voltswarm.scenario.file import apply_overrides, load_scenario, parse_override

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("item", "path", "value"),
    [
        ("controller.rho0=2.5", ["controller", "rho0"], 2.5),
        ("network.loss=0", ["network", "loss"], 0),
        ("controller.law=paper", ["controller", "law"], "paper"),
        ("agents.3.leader=true", ["agents", "3", "leader"], True),
        ("network.edges=[[\"1\", \"2\"]]", ["network", "edges"], [["1", "2"]]),
        ("grid_events.0.bus=Bus 4", ["grid_events", "0", "bus"], "Bus 4"),
    ],
)
def test_parse_override(item, path, value):
    assert parse_override(item) == (path, value)


def test_override_into_array_of_tables():
    data = {"agents": [{"id": "1"}, {"id": "2"}]}
    assert apply_overrides(data, ["agents.1.leader=true"]) == {"agents[1].leader": "--set agents.1.leader=true"}
    assert data["agents"][1] == {"id": "2", "leader": True}
    with pytest.raises(ScenarioError, match="has 2 entries"):
        apply_overrides(data, ["agents.5.leader=true"])
    with pytest.raises(ScenarioError, match="KEY=VALUE"):
        apply_overrides(data, ["agents"])


def test_paper_scenarios_load_with_their_meaning():
    s3 = load_scenario(ROOT / "scenarios/paper-s3.toml")
    assert s3.grid and s3.agent_ids == ("1", "2", "3", "4") and [a.leader for a in s3.agents] == [True, False, False, False]
    assert s3.agents[3].droop_v_per_var == pytest.approx(0.8 * 7e-6)
    assert s3.network["weight_noise_pct"] == 10.0
    assert s3.link_events[0]["kind"] == "link_down" and s3.link_events[0]["t_s"] == 0.8
    s4 = load_scenario(ROOT / "scenarios/paper-s4.toml")
    assert s4.network["delay_s"] == 0.02 and s4.link_events[0]["agent"] == "3"


def test_double_integrator_rules():
    base = ROOT / "scenarios/di-ring.toml"
    with pytest.raises(ScenarioError, match=r"plant\.leaders\[0\]"):
        load_scenario(base, ["plant.leaders=[\"9\"]"])
    with pytest.raises(ScenarioError, match="band checks the pilot voltage"):
        load_scenario(base, ["expect.0.kind=band"])
    with pytest.raises(ScenarioError, match="no grid case"):
        load_scenario(base, ["plant.case=cigre-mv"])


def test_reference_profile():
    r = ReferenceProfile("profile", 0.0, 0.0, (0.5, 1.0, 2.0), (0.0, 1.0, 0.5))
    dt = 0.25
    assert [r.at_step(k, dt) for k in (0, 3, 4, 6, 12)] == pytest.approx([0.0, 0.5, 1.0, 0.75, 0.5])
    step = ReferenceProfile("step", 0.5, 2.0)
    assert (step.at_step(499, 1e-3), step.at_step(500, 1e-3)) == (0.0, 2.0)  # 0.5 s is step 500, not 501
