"""The swarm recorder's ordering rules: reports from different publishers arrive in any order (Zenoh orders
messages per publisher only), and the rows that go to the sinks must not depend on that order."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from voltswarm import wire
from voltswarm.engines.swarm.recorder import Recorder
from voltswarm.metrics import Sample
from voltswarm.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]


class Rows:
    """A sink that keeps the step index of every sample."""

    def __init__(self) -> None:
        self.ks: list[int] = []

    def on_start(self, *_: object) -> None: ...

    def on_sample(self, s: Sample) -> None:
        self.ks.append(s.k)

    def on_end(self, *_: object) -> None: ...


def _tel(agent: str, ks: list[int], final: bool) -> bytes:
    n = len(ks)
    return wire.encode(wire.AgentTelemetry(agent, ks, [0.0] * n, [0.0] * n, [1.0] * n, [0.0] * n, [0.0] * n,
                                           [0.0] * n, final))


def _report(agent: str) -> bytes:
    return wire.encode(wire.AgentReport(agent, 0, 0, 0, 0, 0, {}))


@pytest.mark.parametrize("order", list(itertools.permutations(["stop", "final-rows", "reports"])))
def test_an_interrupted_run_keeps_its_last_row_whatever_order_the_reports_come_in(order):
    """Halted at a step between two trace steps: the agents' final rows, the plant's Stop and the final reports
    may come in any order; the recorder emits every trace row, then the stop's row, and rejects nothing."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    assert plan.grid is None and plan.trace_every > 1
    every, rows = plan.trace_every, Rows()
    rec = Recorder(plan, [rows])
    k_stop = 3 * every + 1
    for a in plan.ids:
        rec.agent(a, _tel(a, [0, every, 2 * every, 3 * every], False))
    parts = {
        "stop": lambda: rec.stop(wire.encode(wire.Stop(k_stop, "interrupted"))),
        "final-rows": lambda: [rec.agent(a, _tel(a, [k_stop], True)) for a in plan.ids],
        "reports": lambda: ([rec.agent(a, _report(a)) for a in plan.ids],
                            rec.plant_report(wire.encode(wire.PlantTelemetry([], [], [], [], True, {}))),
                            rec.topology_report(wire.encode(wire.TopologyReport({})))),
    }
    for part in order:
        parts[part]()
    assert rec.rejected == {}
    assert rows.ks == [0, every, 2 * every, 3 * every, k_stop]
    assert rec.complete and rec.reason == "interrupted"


def test_a_second_final_row_of_an_emitted_step_is_stale():
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    rec = Recorder(plan, [Rows()])
    for a in plan.ids:
        rec.agent(a, _tel(a, [0, plan.trace_every], False))
    rec.agent(plan.ids[0], _tel(plan.ids[0], [plan.trace_every], True))
    assert rec.rejected == {wire.STALE: 1}
