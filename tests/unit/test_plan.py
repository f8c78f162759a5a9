"""The run plan: what an engine gets from a scenario, typed, with every time on the one time base."""

from __future__ import annotations

from pathlib import Path

import pytest

from voltswarm.agents.laws import LAWS, SafeguardedLaw
from voltswarm.errors import ScenarioError
from voltswarm.scenario.file import load_scenario
from voltswarm.scenario.plan import load_plan, make_law

ROOT = Path(__file__).resolve().parents[2]


def test_every_built_in_law_is_found_by_its_name_and_an_unknown_name_says_which_there_are():
    ctrl = dict(load_scenario(ROOT / "scenarios/paper-s2.toml").controller)
    for name, cls in LAWS.items():
        law = make_law({**ctrl, "law": name, "params": {}})
        assert type(law) is cls and law == cls()  # every parameter at its declared default
    with pytest.raises(ValueError, match="no law 'magic'; the laws are dapi, droop, fixed, paper, safeguarded"):
        make_law({**ctrl, "law": "magic"})


def test_paper_s3_plan():
    plan = load_plan(ROOT / "scenarios/paper-s3.toml")
    assert plan.dt == 0.01 and plan.n_steps == 400 and plan.planned_s == pytest.approx(4.0)  # the grid's default dt
    assert isinstance(plan.law, SafeguardedLaw) and plan.leaders == (0,)
    assert plan.ids == ("1", "2", "3", "4") and [a.column for a in plan.agents] == [0, 1, 2, 3]
    a4 = plan.agents[3]
    assert plan.grid is not None and plan.grid.case.iidgs[3].nq_v_per_var == pytest.approx(0.8 * 7e-6)
    assert a4.controller.tracker is not None and a4.controller.tracker.n_q == pytest.approx(0.8 * 7e-6)
    assert a4.controller.k_activation == 55 and a4.controller.leader is None and plan.agents[0].controller.leader
    assert plan.metrics.disturbance_s == pytest.approx(0.55) and plan.metrics.k_disturbance == 55
    assert plan.channel.noise == pytest.approx(0.1) and plan.channel.comm_period == 1 and plan.trace_every == 1
    assert [e.kind for e in plan.expect] == ["band", "ratio", "spread"]


@pytest.mark.parametrize(("path", "dt", "comm", "trace"), [
    ("paper-s2.toml", 0.01, 1, 1),  # the grid's default period; messages and rows every 10 ms
    ("di-ring.toml", 0.001, 10, 10),  # the double integrator's
])
def test_absent_periods_take_their_defaults(path: str, dt: float, comm: int, trace: int) -> None:
    plan = load_plan(ROOT / "scenarios" / path)
    assert (plan.dt, plan.channel.comm_period, plan.trace_every) == (dt, comm, trace)
    plan = load_plan(ROOT / "scenarios" / path, ["controller.control_period_s=0.02"])
    assert (plan.dt, plan.channel.comm_period, plan.trace_every) == (0.02, 1, 1)  # 10 ms is no multiple of 20 ms
    plan = load_plan(ROOT / "scenarios" / path, ["controller.control_period_s=0.003"])
    assert (plan.channel.comm_period, plan.trace_every) == (4, 4)  # 12 ms: the shortest multiple ≥ 10 ms


def test_a_control_period_must_be_whole_microseconds() -> None:
    with pytest.raises(ScenarioError, match=r"\(controller.control_period_s\): must be a whole number of "
                                            r"microseconds .*; got 0.0010005 s, use for example 0.00100"):
        load_plan(ROOT / "scenarios/paper-s2.toml", ["controller.control_period_s=0.0010005"])


def test_times_take_effect_at_the_first_step_at_or_after_them():
    plan = load_plan(ROOT / "scenarios/paper-s2.toml", ["grid_events.0.t_s=0.5004", "controller.activation_s=0.0501",
                                                        "expect.0.after_s=2.5503", "controller.control_period_s=0.001"])
    assert plan.grid is not None and plan.grid.events[0].t == pytest.approx(0.501)  # moved to step 501's start
    assert plan.agents[0].controller.k_activation == 51 and plan.expect[0].k_after == 2551
    plan = load_plan(ROOT / "scenarios/paper-s2.toml", ["grid_events.0.t_s=0.8", "controller.control_period_s=0.001"])
    assert plan.grid is not None and plan.grid.events[0].t == pytest.approx(0.8)  # 0.8 s is step 800, not 801


def test_a_core_that_refuses_what_the_checks_let_through_is_still_an_input_error(monkeypatch):
    import voltswarm.scenario.plan as planmod

    def refuse(*_args, **_kwargs):
        raise ValueError("no such channel")

    monkeypatch.setattr(planmod.ChannelPlan, "build", refuse)
    with pytest.raises(ScenarioError, match=r"network: no such channel"):
        load_plan(ROOT / "scenarios/paper-s2.toml")
