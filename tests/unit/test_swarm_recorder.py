"""The swarm recorder's ordering rules: reports from different publishers arrive in any order (Zenoh orders
messages per publisher only), and the rows that go to the sinks must not depend on that order."""

from __future__ import annotations

import itertools
import math
import os
import re
from dataclasses import replace
from pathlib import Path

import pytest

from voltswarm.commands.run import report
from voltswarm.engines import outcome
from voltswarm.engines.swarm.recorder import Recorder
from voltswarm.results.metrics import Sample
from voltswarm.results.sinks import LatencyBatch, Timing, TimingBatch
from voltswarm.results.summary import MISSED_AT_MAX
from voltswarm.runtime import latency, machine, wire
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]


class Rows:
    """A sink that keeps the step index of every sample."""

    def __init__(self) -> None:
        self.ks: list[int] = []
        self.rho: list[list[float]] = []
        self.timing: list[Timing] = []

    def on_start(self, *_: object) -> None: ...

    def on_sample(self, s: Sample) -> None:
        self.ks.append(s.k)
        self.rho.append(s.rho.tolist())

    def on_timing(self, b: Timing) -> None:
        self.timing.append(b)

    def on_end(self, *_: object) -> None: ...


GRID_VN = 630.0  # V: inside paper-s2's agents' V_n limits (567-693 V); 0 on the double integrator


def _tel(agent: str, ks: list[int], final: bool, meas: list[float] | None = None,
         state: list[float] | None = None, vn: float = 0.0) -> bytes:
    n = len(ks)
    return wire.encode(wire.AgentTelemetry(agent, ks, [0.0] * n, [0.0] * n, [1.0] * n, [0.0] * n, [vn] * n,
                                           [0.0] * n, final, meas or [], state or []))


def _report(agent: str) -> bytes:
    return wire.encode(wire.AgentReport(agent, 0, 0, 0, 0, 0, {}))


def _proc(component: str, latency: dict[str, list[int]] | None = None, misses: dict[str, int] | None = None,
          late: dict[str, int] | None = None, cpu_s: float = 1.0, wall_s: float = 4.0) -> bytes:
    return wire.encode(wire.ProcessReport(component, cpu_s, wall_s, 60.0, latency or {}, misses or {}, late or {}, {}))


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
                            rec.plant_report(wire.encode(
                                wire.PlantTelemetry([], [], [], [], [], 0, 0, 0, [], True, {}, []))),
                            rec.topology_report(wire.encode(wire.TopologyReport({}))),
                            [rec.process_report(c, _proc(c)) for c in rec.components]),
    }
    for part in order:
        parts[part]()
    assert rec.rejected == {}
    assert rows.ks == [0, every, 2 * every, 3 * every, k_stop]
    assert rec.complete and rec.reason == "interrupted"


def test_a_final_row_of_an_emitted_step_is_stale_and_a_second_one_a_duplicate():
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    rec = Recorder(plan, [Rows()])
    for a in plan.ids:
        rec.agent(a, _tel(a, [0, plan.trace_every], False))
    rec.stop(wire.encode(wire.Stop(plan.trace_every, "interrupted")))
    rec.agent(plan.ids[0], _tel(plan.ids[0], [plan.trace_every], True))
    assert rec.rejected == {wire.STALE: 1}
    other = Recorder(plan, [Rows()])
    other.agent(plan.ids[0], _tel(plan.ids[0], [0, 3], True))
    other.agent(plan.ids[0], _tel(plan.ids[0], [3], True))
    assert other.rejected == {wire.DUPLICATE: 1}


def test_timing_adds_up_what_the_components_report():
    """Deadline misses from the plant, skipped steps from each agent, latency histograms merged bin by bin,
    CPU shares as CPU time over wall time."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    rec = Recorder(plan, [Rows()])
    ids = plan.ids
    rec.stop(wire.encode(wire.Stop(1000, "interrupted")))
    one_ms = [0] * latency.N_BINS
    one_ms[latency.bin_of(1_000_000)] = 3  # three messages of 1 ms
    rec.process_report("plant", _proc("plant", {"sp": one_ms}, {ids[0]: 10, ids[1]: 0}, {ids[0]: 4}, 2.0, 4.0))
    ten_us = [0] * latency.N_BINS
    ten_us[latency.bin_of(10_000)] = 1
    for a in ids:
        rec.process_report(f"agent-{a}", _proc(f"agent-{a}", {"meas": ten_us, "sp": one_ms}, {a: 2}))
    t = rec.timing()
    assert t.steps == 1000 and t.deadline_misses == 10 and t.late_setpoints == 4
    assert t.deadline_miss_pct == pytest.approx(100 * 10 / (1000 * len(ids)))
    assert t.skipped_steps == dict.fromkeys(ids, 2)
    assert t.latency_us["sp"].n == 3 * (1 + len(ids))
    assert t.latency_us["sp"].median_us == pytest.approx(1000, rel=0.06)  # the bin's accuracy
    assert t.latency_us["meas"].p99_us == pytest.approx(10, rel=0.06)
    assert t.latency_us["state"].n == 0 and t.latency_us["state"].median_us is None
    assert t.cpu_share["plant"] == pytest.approx(0.5) and t.cpu_share[f"agent-{ids[0]}"] == pytest.approx(0.25)
    assert t.memory_mib["plant"] == 60.0


@pytest.mark.parametrize("missed", [0, 1999, 2001])
def test_a_real_time_run_that_missed_more_than_half_its_deadlines_says_so(missed, tmp_path):
    """summary.json's warnings and the report after the run name an overloaded run (> 50 % of the deadlines
    missed: the machine did not run it in real time), and only such a run; the report's line gives the misses."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    ids = plan.ids
    rec = Recorder(plan, [Rows()])
    rec.stop(wire.encode(wire.Stop(1000, "interrupted")))
    per = [missed // len(ids) + (1 if i < missed % len(ids) else 0) for i in range(len(ids))]
    rec.process_report("plant", _proc("plant", misses=dict(zip(ids, per, strict=True))))
    assert len(ids) == 4  # 4000 agent-steps: half of them is 2000
    start = outcome.head(plan, "swarm", "realtime")
    s = rec.summary(start, "end", None, 5.0)
    assert plan.warnings == ()
    if missed > 2000:
        assert len(s.warnings) == 1 and s.warnings[0].startswith(f"{100 * missed / 4000:.0f} % of the deadlines were "
                                                                 "missed: this machine did not run the swarm in real time")
    else:
        assert s.warnings == ()
    assert s.timing is not None and s.timing.deadline_misses == missed
    text = report(s, tmp_path)
    assert f"deadline misses      {100 * missed / 4000:.2f} % ({missed} of 4000 agent-steps at dt 1 ms)" in text
    assert re.search(rf"; machine load \d+\.\d \(1-minute average\) on {os.cpu_count()} cores", text), text
    assert ("warning: " in text) == (missed > 2000)
    assert "deadline misses" not in report(replace(s, clock="lockstep"), tmp_path)


@pytest.mark.parametrize("bad", [
    ("plant", lambda: _proc("agent-1")),  # a report under another component's key
    ("plant", lambda: _proc("plant", {"sp": [1, 2, 3]})),  # not a histogram
    ("plant", lambda: _proc("plant", {"nonsense": [0] * latency.N_BINS})),  # no such topic
    ("plant", lambda: _proc("plant", misses={"nobody": 1})),  # no such agent
    ("plant", lambda: _proc("plant", misses={"1": -1})),
    ("recorder", lambda: _proc("recorder")),  # not a component of the run
])
def test_a_bad_process_report_is_rejected(bad):
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    rec = Recorder(plan, [Rows()])
    name, make = bad
    rec.process_report(name, make())
    assert sum(rec.rejected.values()) == 1 and rec.procs == {}


def test_rows_an_agent_sent_but_that_never_came_are_written_empty_and_counted_not_waited_for():
    """An agent's rows come in order: when its row 4·every comes and rows every..3·every did not (a transport closed
    with them queued), those are lost: the sinks get every step, that agent's values empty (nan), and the
    summary counts them; the other agents' rows are untouched."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    every, rows = plan.trace_every, Rows()
    rec = Recorder(plan, [rows])
    hit, *others = plan.ids
    for a in others:
        rec.agent(a, _tel(a, [j * every for j in range(5)], False))
    rec.agent(hit, _tel(hit, [0], False))
    assert rows.ks == [0]  # rows 1..3 wait for the hit agent's
    rec.agent(hit, _tel(hit, [4 * every], False))
    assert rows.ks == [j * every for j in range(5)]
    i = plan.ids.index(hit)
    assert [r[i] == 1.0 for r in rows.rho] == [True, False, False, False, True]  # lost: nan
    assert all(v == 1.0 for r in rows.rho for j, v in enumerate(r) if j != i)
    assert rec.lost == {hit: 3} and rec.rejected == {}
    assert rec.timing().lost_rows == {hit: 3}


def _plant(k_from: int, k_to: int, misses: int, lat: list[float], ks: list[int] | None = None, c: int = 4,
           vt: list[float] | None = None) -> bytes:
    ks = ks or []
    n = len(ks)
    return wire.encode(wire.PlantTelemetry(ks, [1e5] * n * c, vt if vt is not None else [20e3] * n * c, [1.0] * n,
                                           [True] * n * c, k_from, k_to, misses, lat, False, {},
                                           [1e5] * c if n else []))


def test_the_rows_go_out_even_when_the_plants_first_batch_was_lost():
    """Every plant batch carries the IIDGs' Q at step 0 (what turns the rows into ΔQ columns), so a lost first batch
    costs its own rows (written empty, counted) and not the run: before, the recorder could emit no row at all and
    the run stalled for 60 s with a header-only trace."""
    plan = load_plan(ROOT / "scenarios/paper-s2.toml")
    assert plan.grid is not None
    every, c = plan.trace_every, len(plan.grid.case.iidgs)
    rows = Rows()
    rec = Recorder(plan, [rows])
    ks = [j * every for j in range(6)]
    for a in plan.ids:
        rec.agent(a, _tel(a, ks, False, vn=GRID_VN))
    rec.plant_report(_plant(0, ks[-1], 0, [], ks=ks[3:], c=c))  # the batch of rows 0-2 never came
    assert rows.ks == ks and rec.lost == {"plant": 3} and rec.refs is not None
    assert rec.refs.q0.tolist() == [1e5] * len(plan.ids)


def test_plant_rows_that_never_came_are_written_empty_counted_and_not_judged():
    """The plant's rows come in order as an agent's do: when its row (k + 4)·every comes and rows (k + 1)·every ..
    (k + 3)·every did not (a transport to the launcher closed with them queued; in a soak the recorder then waited
    for them for good and the run failed after 60 s), those rows go to the sinks with the plant's values empty
    (nan), the summary counts them as the plant's, and the pilot voltage's settling does not count them as outside
    its band."""
    plan = load_plan(ROOT / "scenarios/paper-s2.toml")
    assert plan.grid is not None
    every, c = plan.trace_every, len(plan.grid.case.iidgs)
    pilots: list[float] = []

    class Pilot(Rows):
        def on_sample(self, s: Sample) -> None:
            super().on_sample(s)
            pilots.append(s.v_pilot_pu)

    rows = Pilot()
    rec = Recorder(plan, [rows])
    first_after = -(-plan.metrics.k_disturbance // every)  # the first trace row after the disturbance
    k = first_after + 2
    ks = [j * every for j in range(k + 5)]
    for a in plan.ids:
        rec.agent(a, _tel(a, ks, False, vn=GRID_VN))
    rec.plant_report(_plant(0, 0, 0, [], ks=ks[:k + 1], c=c))
    assert rows.ks == ks[:k + 1]
    rec.plant_report(_plant(0, ks[k + 4], 0, [], ks=ks[k + 4:], c=c))
    assert rows.ks == ks
    assert [math.isnan(p) for p in pilots[k:]] == [False, True, True, True, False]
    assert rec.lost == {"plant": 3} and rec.rejected == {}
    assert rec.timing().lost_rows == {"plant": 3}
    assert rec.acc.settle.since[0] == pytest.approx(first_after * every * plan.dt)  # inside since, throughout


def test_the_plants_timing_batches_go_to_the_sinks_in_order_and_bad_ones_are_counted():
    """Each batch's misses and latencies reach on_timing with its agent-steps and its end in simulated time; a batch
    overlapping the previous one (stale), past the run (future), with more misses than agent-steps or a median
    above its largest latency (out of range), or latency figures that are not [median, largest] (malformed) is
    counted and not passed on; a batch of no steps is not passed on either."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    n, rows = len(plan.ids), Rows()
    rec = Recorder(plan, [rows])
    rec.plant_report(_plant(0, 0, 0, []))  # no step yet
    rec.plant_report(_plant(0, 100, 7, [200.0, 900.0]))
    rec.plant_report(_plant(100, 200, 0, []))  # no set point timed
    rec.plant_report(_plant(150, 250, 0, [1.0, 2.0]))  # overlaps
    rec.plant_report(_plant(200, plan.n_steps + 1, 0, [1.0, 2.0]))
    rec.plant_report(_plant(200, 300, 100 * n + 1, [1.0, 2.0]))
    rec.plant_report(_plant(200, 300, 0, [3.0, 2.0]))
    rec.plant_report(_plant(200, 300, 0, [3.0]))
    rec.plant_report(_plant(250, 300, 5, [300.0, 300.0]))  # after a gap: taken
    assert rec.rejected == {wire.STALE: 1, wire.FUTURE: 1, wire.OUT_OF_RANGE: 2, wire.MALFORMED: 1}
    assert rows.timing == [TimingBatch(0, 100, 100 * plan.dt, 100 * n, 7, 200.0, 900.0),
                           TimingBatch(100, 200, 200 * plan.dt, 100 * n, 0, None, None),
                           TimingBatch(250, 300, 300 * plan.dt, 50 * n, 5, 300.0, 300.0)]
    assert rows.timing[0].miss_pct == pytest.approx(100 * 7 / (100 * n))


def test_the_summary_says_when_the_deadlines_were_missed_and_keeps_the_worst_batches_in_time_order(tmp_path):
    """timing.missed_at lists each accepted batch with a miss as [from s, to s, misses] in time order, never a
    rejected one; past MISSED_AT_MAX batches it keeps those with the most misses; the report names the worst."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    rec = Recorder(plan, [Rows()])
    dt = plan.dt
    rec.plant_report(_plant(0, 100, 0, []))
    rec.plant_report(_plant(100, 200, 3, [1.0, 2.0]))
    rec.plant_report(_plant(200, 300, 4 * 100 + 1, [1.0, 2.0]))  # more misses than agent-steps: rejected
    rec.plant_report(_plant(200, 300, 9, [1.0, 2.0]))
    assert [w[:3] for w in rec.timing().missed_at] == [(100 * dt, 200 * dt, 3), (200 * dt, 300 * dt, 9)]
    for j in range(MISSED_AT_MAX):  # as many again, one miss each: the two above are the ones kept first
        rec.plant_report(_plant(300 + 10 * j, 310 + 10 * j, 1, [1.0, 2.0]))
    kept = rec.timing().missed_at
    assert len(kept) == MISSED_AT_MAX and [w[:3] for w in kept[:2]] == [(100 * dt, 200 * dt, 3), (200 * dt, 300 * dt, 9)]
    assert [w[0] for w in kept] == sorted(w[0] for w in kept) and kept[-1][0] == pytest.approx((300 + 10 * 47) * dt)
    rec.stop(wire.encode(wire.Stop(800, "interrupted")))
    rec.process_report("plant", _proc("plant", misses=dict.fromkeys(plan.ids, 1)))
    text = report(rec.summary(outcome.head(plan, "swarm", "realtime"), "end", None, 5.0), tmp_path)
    assert f"the most in t = {200 * dt:.2f}–{300 * dt:.2f} s (9; summary.json: timing.missed_at)" in text, text


def test_the_plants_terminal_voltages_must_have_a_row_of_every_iidg():
    plan = load_plan(ROOT / "scenarios/paper-s2.toml")
    assert plan.grid is not None
    c = len(plan.grid.case.iidgs)
    rec = Recorder(plan, [Rows()])
    rec.plant_report(_plant(0, 0, 0, [], ks=[0], c=c, vt=[20e3] * (c - 1)))
    assert rec.rejected == {wire.MALFORMED: 1} and rec.plant == {}
    rec.plant_report(_plant(0, 0, 0, [], ks=[0], c=c))
    assert rec.rejected == {wire.MALFORMED: 1} and rec.plant[0].v_term_v == [20e3] * c


def test_the_agents_latencies_go_to_the_sinks_pooled_by_the_row_their_batches_end_at():
    """Every agent's batch ending at a row is pooled: the median of their medians and the largest of all, passed on
    when that row goes out (not before: an agent's batch may still come); a topic no agent received is None; a
    median above its largest latency (out of range, the rows still taken), figures that are not [median, largest]
    (malformed, the whole batch dropped) or figures of a row already passed on (stale) are counted."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    e, rows = plan.trace_every, Rows()
    rec = Recorder(plan, [rows])
    ids = plan.ids
    first = [0, e, 2 * e]
    for j, a in enumerate(ids):
        if j < len(ids) - 1:
            rec.agent(a, _tel(a, first, False, [100.0 * (j + 1), 500.0 + j], [50.0, 60.0 + j]))
    assert [b for b in rows.timing if isinstance(b, LatencyBatch)] == []  # the last agent's batch is not in yet
    last = ids[-1]
    rec.agent(last, _tel(last, first, False, [10.0, 20.0], []))
    assert rows.ks == first
    n = len(ids)
    meas = sorted([100.0 * (j + 1) for j in range(n - 1)] + [10.0])
    med = meas[n // 2] if n % 2 else (meas[n // 2 - 1] + meas[n // 2]) / 2
    assert rows.timing == [LatencyBatch(2 * e, 2 * e * plan.dt, n, pytest.approx(med), 500.0 + n - 2, 50.0,
                                        60.0 + n - 2)]
    rec.agent(ids[0], _tel(ids[0], [3 * e], False, [5.0, 4.0], [1.0, 2.0]))  # median > max: rows kept, figures not
    assert rec.rejected == {wire.OUT_OF_RANGE: 1} and ids[0] in rec.agents[3 * e]
    rec.agent(ids[1], _tel(ids[1], [3 * e], False, [5.0], []))
    assert rec.rejected == {wire.OUT_OF_RANGE: 1, wire.MALFORMED: 1} and ids[1] not in rec.agents[3 * e]
    rec.agent(ids[1], _tel(ids[1], [2 * e], False, [5.0, 6.0], []))  # its row, and its row's figures, are out: one
    assert rec.rejected == {wire.OUT_OF_RANGE: 1, wire.MALFORMED: 1, wire.STALE: 1}  # message, counted once
    for a in ids[1:]:
        rec.agent(a, _tel(a, [3 * e], False, [], []))  # nothing received: no figures, no batch
    assert rows.ks == [*first, 3 * e] and len(rows.timing) == 1


def test_rows_a_killed_agent_sent_that_come_after_its_kill_are_stale_so_its_outage_is_one_run_of_empty_rows():
    """Real time: the launcher kills an agent while some of its rows are still on their way. The recorder takes it out
    from its first row not in; a row of the dead process that comes later is counted stale and not written (before,
    one such row showed up alone in the middle of the outage, seen in a soak); the restarted process's rows count."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    every, rows = plan.trace_every, Rows()
    rec = Recorder(plan, [rows])
    hit, *others = plan.ids
    for a in others:
        rec.agent(a, _tel(a, [j * every for j in range(4)], False))
    rec.agent(hit, _tel(hit, [0, every], False))
    rec.killed(f"agent-{hit}")  # rows 2·every.. of the hit agent are out (empty) from now on
    assert rows.ks == [j * every for j in range(4)]
    rec.agent(hit, _tel(hit, [2 * every, 3 * every, 4 * every], False))  # on their way when the process was killed
    assert rec.rejected == {wire.STALE: 1}  # one message
    rec.restarted(f"agent-{hit}", 9 * every)
    for a in others:
        rec.agent(a, _tel(a, [j * every for j in range(4, 11)], False))
    rec.agent(hit, _tel(hit, [9 * every, 10 * every], False))  # the restarted process
    assert rows.ks == [j * every for j in range(11)]
    i = plan.ids.index(hit)
    assert [r[i] == 1.0 for r in rows.rho] == [True, True] + [False] * 7 + [True, True]
    assert rec.rejected == {wire.STALE: 1} and rec.lost == {}


def test_an_agent_restarted_too_late_to_run_a_step_is_not_awaited_once_the_run_is_over():
    """A restarted process that comes up after the plant's stop never sends a row: once the launcher gives up on it
    (abandon_restarts), its rows from its restart on are empty, the run completes, and the agents that ran count."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    every, rows = plan.trace_every, Rows()
    rec = Recorder(plan, [rows])
    hit, *others = plan.ids
    k_stop = 3 * every
    rec.agent(hit, _tel(hit, [0], False))
    rec.killed(f"agent-{hit}")
    rec.restarted(f"agent-{hit}", every)
    for a in others:
        rec.agent(a, _tel(a, [0, every, 2 * every], False))
        rec.agent(a, _tel(a, [k_stop], True))
        rec.agent(a, _report(a))
    rec.stop(wire.encode(wire.Stop(k_stop, "interrupted")))
    rec.plant_report(wire.encode(wire.PlantTelemetry([], [], [], [], [], 0, 0, 0, [], True, {}, [])))
    rec.topology_report(wire.encode(wire.TopologyReport({})))
    for c in rec.components:
        if c != f"agent-{hit}":
            rec.process_report(c, _proc(c))
    assert not rec.complete and f"agent-{hit}" in rec.waiting_for()
    assert rec.abandon_restarts() == [f"agent-{hit}"] and rec.abandon_restarts() == []
    assert rec.complete, rec.waiting_for()
    assert rows.ks == [0, every, 2 * every, k_stop]
    i = plan.ids.index(hit)
    assert [r[i] == 1.0 for r in rows.rho] == [True, False, False, False]


@pytest.mark.parametrize(("stolen", "shown"), [(0, False), (4, False), (230, True)])
def test_a_run_whose_host_took_the_cpu_says_how_much(stolen, shown, tmp_path, monkeypatch):
    """timing.steal_pct is the hypervisor's share of the CPU ticks from the go to the end (Δsteal / Δtotal); the
    report names it from 1 % on, and an overloaded run's warning from 5 % on (a busy host, not the swarm)."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    ids = plan.ids
    rec = Recorder(plan, [Rows()])
    rec.ticks_at_go = machine.CpuTicks(steal=500, total=10_000)
    monkeypatch.setattr(machine, "cpu_ticks", lambda: machine.CpuTicks(steal=500 + stolen, total=11_000))
    rec.stop(wire.encode(wire.Stop(1000, "interrupted")))
    rec.process_report("plant", _proc("plant", misses=dict.fromkeys(ids, 600)))  # 60 %: overloaded
    s = rec.summary(outcome.head(plan, "swarm", "realtime"), "end", None, 5.0)
    assert s.timing is not None and s.timing.steal_pct == pytest.approx(stolen / 10)  # of 1000 ticks
    text = report(s, tmp_path)
    assert (f", {stolen / 10:.0f} % of the CPU time taken by the hypervisor (steal)" in text) == shown, text
    assert (f"the hypervisor took {stolen / 10:.0f} % of the CPU time meanwhile" in s.warnings[0]) == shown


def test_the_steal_share_is_read_from_proc_stat(tmp_path):
    """machine.cpu_ticks reads the `cpu` line of /proc/stat (the eighth number is steal); anything else is None,
    never a guess."""
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 5 50 800 10 0 5 30 0 0\ncpu0 50 2 25 400 5 0 2 15 0 0\n")
    assert machine.cpu_ticks(stat) == machine.CpuTicks(steal=30, total=1000)
    assert machine.steal_pct(machine.CpuTicks(30, 1000), machine.CpuTicks(90, 1300)) == pytest.approx(20.0)
    assert machine.steal_pct(machine.CpuTicks(30, 1000), machine.CpuTicks(30, 1000)) is None  # no time passed
    assert machine.steal_pct(None, machine.CpuTicks(30, 1000)) is None
    for bad in ("intr 1 2 3\n", "cpu 1 2 x 4 5 6 7 8\n", "cpu 1 2 3\n", ""):
        stat.write_text(bad)
        assert machine.cpu_ticks(stat) is None, bad
    assert machine.cpu_ticks(tmp_path / "absent") is None
    if Path("/proc/stat").exists():  # this machine's own: its total grows
        a = machine.cpu_ticks()
        assert a is not None and 0 <= a.steal <= a.total


def test_a_missed_batch_says_how_much_of_the_cpu_the_host_took_meanwhile(tmp_path, monkeypatch):
    """Each missed_at batch carries the host's steal between its arrival and the previous batch's (the first: since
    the go), and the report's worst batch names it from 1 % on."""
    plan = load_plan(ROOT / "scenarios/di-ring.toml")
    rec = Recorder(plan, [Rows()])
    dt = plan.dt
    readings = iter([machine.CpuTicks(10, 1000), machine.CpuTicks(10, 1200), machine.CpuTicks(70, 1400),
                     machine.CpuTicks(70, 1500)])  # the batches' three, then the run's end (timing())
    monkeypatch.setattr(machine, "cpu_ticks", lambda: next(readings))
    rec.ticks_at_go = machine.CpuTicks(0, 800)
    rec.plant_report(_plant(0, 100, 2, [1.0, 2.0]))  # 10 of 200 ticks since the go: 5 %
    rec.plant_report(_plant(100, 200, 0, []))  # none missed: listed nowhere, its reading still the next one's start
    rec.plant_report(_plant(200, 300, 9, [1.0, 2.0]))  # 60 of 200: 30 %
    assert rec.timing().missed_at == ((0.0, 100 * dt, 2, 5.0), (200 * dt, 300 * dt, 9, 30.0))
    rec.stop(wire.encode(wire.Stop(300, "interrupted")))
    rec.process_report("plant", _proc("plant", misses=dict.fromkeys(plan.ids, 1)))
    monkeypatch.setattr(machine, "cpu_ticks", lambda: None)  # the run's own share: not known here
    text = report(rec.summary(outcome.head(plan, "swarm", "realtime"), "end", None, 5.0), tmp_path)
    assert (f"the most in t = {200 * dt:.2f}–{300 * dt:.2f} s (9, the hypervisor taking 30 % of the CPU time; "
            "summary.json: timing.missed_at)") in text, text
