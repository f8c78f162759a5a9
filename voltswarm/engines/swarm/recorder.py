"""The swarm's recorder: trace rows assembled from what the components report on the bus, fed to the sinks.

Row k (every trace period, and the step the run stopped at) is complete when every agent's
row of k (`AgentTelemetry`, which carries rows in batches) and, on the grid, the plant's row of k
(`PlantTelemetry`) are in; rows go to the sinks
in order, through `voltswarm.engines.outcome`, so they are the in-process engine's rows bit for bit. The link
columns and the consensus at the end come from the run plan's link schedule, which the topology
controller plays. The run is over when the plant's `Stop` has come, every row up to it is out, and
every agent's `AgentReport`, the plant's final report and the topology controller's are in, and every
component's `ProcessReport` (its CPU time, the latencies it saw, the plant's deadline misses: the
summary's `timing`). The plant's telemetry also carries, batch by batch, the deadline misses and set-point
latencies of its steps; they go to the sinks' `on_timing` as they come. Each agent's telemetry carries the
latencies of the measurements and states it received since its previous batch ([median, largest]); the
batches that end at the same trace row are pooled (`LatencyBatch`: the median of the agents' medians and the
largest of all) and go to `on_timing` when that row goes out: every agent's batch ending there is in by then.
Everything is validated; what is not a report this recorder expects is dropped and counted by reason, once per
message. A row is taken only if it is one a running controller reports (finite, |x| within the divergence bound,
ρ ≥ 0, V_n within the agent's limits); only an agent's final row, the row of the stop, may hold a diverged state,
and only in a run that stopped because it diverged: final rows wait for the plant's `Stop`, which ends a run at
the plan's end or, cut short, before it (`wire.stop_fits`). A step's row that is in already is never replaced.
"""

from __future__ import annotations

import heapq
import math
import os
from collections.abc import Sequence
from dataclasses import replace
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from voltswarm.agents.consensus import DIVERGED
from voltswarm.engines import outcome
from voltswarm.engines.outcome import GridRefs
from voltswarm.results.metrics import MetricsAccumulator, Sample
from voltswarm.results.sinks import LatencyBatch, Sink, TimingBatch
from voltswarm.results.summary import MISSED_AT_MAX, CommSummary, LatencySummary, Summary, TimingSummary
from voltswarm.runtime import latency, machine, wire
from voltswarm.scenario import faults
from voltswarm.scenario.plan import RunPlan


class Row(NamedTuple):
    """One agent's trace row."""

    x1: float
    x2: float
    rho: float
    vn_v: float
    x1_ref: float


NOT_RUNNING = Row(*[float("nan")] * 5)  # the row of an agent whose process was killed


class PlantRow(NamedTuple):
    """The plant's trace row: each IIDG's filtered Q (var) and terminal voltage (V), the pilot voltage (pu),
    each IIDG in service."""

    q_var: list[float]
    v_term_v: list[float]
    v_pilot_pu: float
    alive: list[bool]


class Recorder:
    """Assembles the rows of one run (see the module docstring)."""

    def __init__(self, plan: RunPlan, sinks: Sequence[Sink]) -> None:
        self.plan, self.sinks = plan, list(sinks)
        self.acc = MetricsAccumulator(plan.metrics, plan.expect)
        self.grid = plan.grid is not None
        self.n_iidg = len(plan.grid.case.iidgs) if plan.grid is not None else 0
        self.agents: dict[int, dict[str, Row]] = {}
        self.plant: dict[int, PlantRow] = {}
        self.reports: dict[str, wire.AgentReport] = {}
        self.plant_final: wire.PlantTelemetry | None = None
        self.plant_last: PlantRow | None = None  # the plant's final row
        self.topology: dict[str, int] | None = None  # the topology controller's rejections, at its end
        self.refs: GridRefs | None = None
        self.cursor = plan.schedule.cursor()
        self.next_row = 0
        self.k_done: int | None = None
        self.reason = "end"
        self.last: Sample | None = None
        self.final: dict[str, Row] = {}
        self.final_in: dict[str, tuple[int, Row, float]] = {}  # final rows that came before the plant's Stop
        self.vn_limits = {a.id: a.controller.tracker.vn_limits if a.controller.tracker is not None else (0.0, 0.0)
                          for a in plan.agents}
        self.rejected: dict[str, int] = {}
        self.components = ("plant", "topology", *(wire.component_name("agent", a) for a in plan.ids))
        self.procs: dict[str, wire.ProcessReport] = {}
        # agents whose process was killed: [first trace step with no row, first step of the restarted process's
        # rows (None: not known yet), the step of its restart (None: never restarted)]
        self.out: dict[str, list[int | None]] = {}
        self.gone_for_good: set[str] = set()  # components killed and not restarted: no final reports from them
        self.unreported: list[str] = []  # components whose final reports did not come in time (`give_up_reports`)
        self.seen: dict[str, int] = {}  # each agent's latest trace step in
        self.lost: dict[str, int] = {}  # each agent's (and the plant's) trace rows lost on the way (see _lost_before)
        self.plant_seen = -plan.trace_every  # the plant's latest trace step in
        self.timing_to = 0  # the end of the steps of the plant's timing batches so far
        # the MISSED_AT_MAX batches with the most misses so far, a min-heap of (misses, −arrival, from s, to s): bounded,
        # so that hours of a soak keep no more; of batches with as many misses the earlier stay
        self.missed_in: list[tuple[int, int, float, float, float | None]] = []
        # the agents' latency figures by the last trace row of their batch: [[meas], [state]] per agent's batch
        self.lat_pool: dict[int, list[tuple[list[float], list[float]]]] = {}
        self.lat_to = -1  # the row of the last LatencyBatch out
        self.ticks_at_go: machine.CpuTicks | None = None  # the machine's CPU ticks when the run was started
        self.ticks_at_batch: machine.CpuTicks | None = None  # ... when the plant's last timing batch came

    # -- process faults ------------------------------------------------------------------------------

    def has_rows(self, agent: str, k: int) -> bool:
        """Whether every trace row of `agent` before step k is in (or already out to the sinks)."""
        return all(agent in self.agents.get(j, {}) for j in range(self.next_row, k, self.plan.trace_every))

    def killed(self, name: str) -> None:
        """A component's process was killed: an agent's rows from the first missing one on are nan (its controller
        is not running) until its restarted process sends rows; until a restart, no final report is awaited."""
        self.gone_for_good.add(name)
        agent = faults.agent_of(name)
        if agent is None:
            return
        j = self.next_row
        while agent in self.agents.get(j, {}):
            j += self.plan.trace_every
        self.out[agent] = [j, self.plan.n_steps + 1, None]
        self._emit_ready()

    def restarted(self, name: str, k: int) -> None:
        """A killed component was started again at step k: its reports are awaited; an agent's outage ends at its
        first row from step k on."""
        self.gone_for_good.discard(name)
        agent = faults.agent_of(name)
        if agent in self.out:
            self.out[agent][1:] = [None, k]

    def abandon_restarts(self) -> list[str]:
        """The run is over (the plant's final report is in): an agent restarted whose new process has sent no row
        never ran a step of it (it came up after the plant's stop, or not at all: a restart late in a run on an
        overloaded machine; docs/concepts/swarm.md, Soak with churn). Its rows from its restart on are written empty and no
        final report is awaited from it, so that the run still completes. Their names."""
        names = []
        for agent, o in self.out.items():
            if o[1] is None and o[2] is not None:
                o[1] = self.plan.n_steps + 1
                names.append(wire.component_name("agent", agent))
        self.gone_for_good.update(names)
        if names:
            self._emit_ready()
        return names

    @property
    def rows_done(self) -> bool:
        """Whether every trace row up to the stop has gone to the sinks."""
        return self.k_done is not None and self.next_row > self.k_done

    def missing_reports(self) -> list[str]:
        """The components whose final reports are still awaited (their names, each once)."""
        gone = self.gone_for_good | set(self.unreported)
        out = [wire.component_name("agent", a) for a in self.plan.ids
               if a not in self.reports and wire.component_name("agent", a) not in gone]
        if self.plant_final is None:
            out.append("plant")
        if self.topology is None and "topology" not in gone:
            out.append("topology")
        out += [c for c in self.components if c not in self.procs and c not in gone]
        return list(dict.fromkeys(out))

    def give_up_reports(self) -> list[str]:
        """Stop waiting for the final reports still missing (the rows are all in): the run completes without them,
        and its summary says whose are missing. Their names."""
        names = self.missing_reports()
        self.unreported += names
        return names

    def _absent(self, agent: str, k: int) -> bool | None:
        """Whether agent has no row k because its process was not running (None: not known yet)."""
        o = self.out.get(agent)
        if o is None or k < (o[0] or 0):
            return False
        return None if o[1] is None else k < o[1]

    # -- taking reports ------------------------------------------------------------------------------

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    count_rejected = _reject  # for what the coordinator drops

    def _row_step(self, k: int, final: bool) -> str | None:
        """Why a report for step k cannot be one of this run's rows, or None if it can."""
        if k > self.plan.n_steps or (self.k_done is not None and k > self.k_done):
            return wire.FUTURE
        if final:  # the row of the stop, which may come before the plant's Stop does (another publisher)
            return wire.STALE if self.last is not None and k <= self.last.k else None
        if k < self.next_row:
            return wire.STALE
        if not final and k % self.plan.trace_every:
            return wire.OUT_OF_RANGE
        return None

    def _row_problem(self, agent: str, row: Row, u: float) -> str | None:
        """Why a row is none a running controller reports (None if it is one): its state past the divergence bound
        or not finite, ρ < 0, V_n outside the agent's limits."""
        lo, hi = self.vn_limits[agent]
        values = (row.x1, row.x2, row.rho, u, row.vn_v, row.x1_ref)
        if not all(math.isfinite(v) for v in values):
            return wire.NOT_FINITE
        if abs(row.x1) > DIVERGED or abs(row.x2) > DIVERGED or row.rho < 0.0 or not lo <= row.vn_v <= hi:
            return wire.OUT_OF_RANGE
        return None

    def agent(self, agent: str, raw: bytes) -> None:
        m, why = wire.decode(raw, (wire.AgentTelemetry, wire.AgentReport), sender=agent)
        if m is None:
            self._reject(why or wire.MALFORMED)
        elif isinstance(m, wire.AgentReport):
            if agent in self.reports:
                self._reject(wire.DUPLICATE)
            elif not isinstance(m.rejected, dict) or not all(isinstance(v, int) for v in m.rejected.values()):
                self._reject(wire.MALFORMED)
            else:
                self.reports[agent] = m
        elif isinstance(m, wire.AgentTelemetry):
            n = len(m.ks)
            lats = (m.meas_latency_us, m.state_latency_us)
            if (n == 0 or any(len(c) != n for c in (m.x1, m.x2, m.rho, m.u, m.vn_v, m.x1_ref))
                    or any(len(v) not in (0, 2) for v in lats)):
                self._reject(wire.MALFORMED)
                return
            rows = [Row(m.x1[i], m.x2[i], m.rho[i], m.vn_v[i], m.x1_ref[i]) for i in range(n)]
            last = n - 1 if m.final else n  # a final row is judged with the stop (it may hold a diverged state)
            if any(why := self._row_problem(agent, rows[i], m.u[i]) for i in range(last)):
                self._reject(why or wire.OUT_OF_RANGE)  # none of it is taken: no controller sent it
                return
            reasons = [why for i in range(n) if (why := self._agent_row(agent, m.ks[i], rows[i], m.u[i], i == last))]
            if any(v and v[0] > v[1] for v in lats):
                reasons.append(wire.OUT_OF_RANGE)  # the rows are good; the figures do not add up
            elif any(lats) and m.ks[-1] <= self.lat_to:
                reasons.append(wire.STALE)  # its row's figures went out already
            elif any(lats):
                self.lat_pool.setdefault(m.ks[-1], []).append(lats)
            if reasons:
                self._reject(reasons[0])
        self._emit_ready()

    def _agent_row(self, agent: str, k: int, row: Row, u: float, final: bool) -> str | None:
        """Take one row of an agent; why not, if it is not taken."""
        o = self.out.get(agent)
        if o is not None and o[1] is None and o[2] is not None and k >= o[2]:  # the first row of the restarted process
            o[1] = k
        if o is not None and k >= (o[0] or 0) and (o[2] is None or k < o[2]):
            # sent by the killed process before it died, come after the recorder took it out from row o[0] (real time:
            # the rows in between may be written empty already): its outage stays one run of empty rows
            return wire.STALE
        if final:
            if agent in self.final or agent in self.final_in:
                return wire.DUPLICATE
            if self.k_done is None:  # judged when the plant's Stop comes
                self.final_in[agent] = (k, row, u)
                return None
            return self._final_row(agent, k, row, u)
        if (why := self._row_step(k, False)) is not None:
            return why
        if agent in self.agents.get(k, {}):
            return wire.DUPLICATE
        self._lost_before(agent, k)
        self.agents.setdefault(k, {})[agent] = row
        return None

    def _final_row(self, agent: str, k: int, row: Row, u: float) -> str | None:
        """An agent's final row, once the stop is known: the row of the stop step, which may hold a diverged state
        only if the run stopped because it diverged; why not, if it is not taken."""
        assert self.k_done is not None
        if k != self.k_done:
            return wire.STALE if k < self.k_done else wire.FUTURE
        if (why := self._row_step(k, True)) is not None:
            return why
        if self.reason != "diverged" and (why := self._row_problem(agent, row, u)) is not None:
            return why
        self._lost_before(agent, k)
        self.agents.setdefault(k, {})[agent] = row
        self.final[agent] = row
        return None

    def _not_out_between(self, seen: int, k: int) -> range:
        """The trace steps after `seen` and before k that have not gone to the sinks yet."""
        every = self.plan.trace_every
        first = max(self.next_row, seen + every)
        return range(first + -first % every, k, every)

    def _lost_before(self, agent: str, k: int) -> None:
        """An agent's rows come in order (one publisher, and what a closed transport lost is recovered from its
        cache before later rows are handed on: `voltswarm.runtime.bus`), so the rows it has not sent before row
        k, while its process was running, are lost for good (the cache no longer held them). They are written
        empty and counted, not waited for."""
        for j in self._not_out_between(self.seen.get(agent, -self.plan.trace_every), k):
            if agent not in self.agents.get(j, {}) and self._absent(agent, j) is False:
                self.agents.setdefault(j, {})[agent] = NOT_RUNNING
                self.lost[agent] = self.lost.get(agent, 0) + 1
        self.seen[agent] = max(k, self.seen.get(agent, k))

    def plant_report(self, raw: bytes) -> None:
        m, why = wire.decode(raw, wire.PlantTelemetry)
        if m is None:
            self._reject(why or wire.MALFORMED)
            return
        n, c = len(m.ks), self.n_iidg
        rows_bad = len(m.v_pilot_pu) != n or any(len(v) != n * c for v in (m.q_var, m.v_term_v, m.alive))
        if (self.grid and (rows_bad or len(m.q0_var) not in (0, c))) or len(m.sp_latency_us) not in (0, 2):
            self._reject(wire.MALFORMED)
            return
        if m.final:
            if self.plant_final is not None or not isinstance(m.rejected, dict):
                self._reject(wire.DUPLICATE if self.plant_final is not None else wire.MALFORMED)
                return
            self.plant_final = m
        if self.refs is None and self.grid and m.q0_var:  # from any batch: the one of row 0 may have been lost
            self.refs = GridRefs.of(self.plan, np.array(m.q0_var))
        reasons = [why] if (why := self._timing(m)) else []
        for i, k in enumerate(m.ks if self.grid else ()):
            final = m.final and i == n - 1
            if not final and (why := self._row_step(k, False) or (wire.DUPLICATE if k in self.plant else None)):
                reasons.append(why)
                continue
            self._plant_lost_before(k)
            self.plant[k] = PlantRow(m.q_var[i * c:(i + 1) * c], m.v_term_v[i * c:(i + 1) * c], m.v_pilot_pu[i],
                                     m.alive[i * c:(i + 1) * c])
            if final:
                self.plant_last = self.plant[k]
        if reasons:
            self._reject(reasons[0])  # one message, counted once
        self._emit_ready()

    def _plant_lost_before(self, k: int) -> None:
        """The plant's rows come in order too (see _lost_before): the trace rows it has not sent before row k are
        lost for good, and waiting for them would stall the run. Written with the plant's values empty (nan), counted as the
        plant's lost rows; the windows and the expectations do not judge them."""
        for j in self._not_out_between(self.plant_seen, k):
            if j not in self.plant:
                self.plant[j] = PlantRow([math.nan] * self.n_iidg, [math.nan] * self.n_iidg, math.nan,
                                         [False] * self.n_iidg)
                self.lost["plant"] = self.lost.get("plant", 0) + 1
        self.plant_seen = max(k, self.plant_seen)

    def _timing(self, m: wire.PlantTelemetry) -> str | None:
        """A batch's deadline misses and set-point latencies to the sinks, if it follows the previous batch (its
        steps after the previous one's) and adds up (misses ≤ its agent-steps, median ≤ largest latency); why not,
        if they do not."""
        if m.k_to <= m.k_from:
            return None  # no step in it (the first rows, a run stopped before its first step)
        slots = (m.k_to - m.k_from) * len(self.plan.ids)
        if m.k_from < self.timing_to:
            return wire.STALE
        if m.k_to > self.plan.n_steps:
            return wire.FUTURE
        if m.misses > slots or (m.sp_latency_us and m.sp_latency_us[0] > m.sp_latency_us[1]):
            return wire.OUT_OF_RANGE
        self.timing_to = m.k_to
        ticks = machine.cpu_ticks()  # the host's steal since the last batch came: over about this batch's steps
        steal = machine.steal_pct(self.ticks_at_batch or self.ticks_at_go, ticks)
        self.ticks_at_batch = ticks
        if m.misses:
            entry = (m.misses, -m.k_from, m.k_from * self.plan.dt, m.k_to * self.plan.dt,
                     None if steal is None else round(steal, 1))
            if len(self.missed_in) < MISSED_AT_MAX:
                heapq.heappush(self.missed_in, entry)
            elif entry > self.missed_in[0]:
                heapq.heapreplace(self.missed_in, entry)
        lat = m.sp_latency_us
        batch = TimingBatch(m.k_from, m.k_to, m.k_to * self.plan.dt, slots, m.misses, lat[0] if lat else None,
                            lat[1] if lat else None)
        for sink in self.sinks:
            sink.on_timing(batch)
        return None

    def topology_report(self, raw: bytes) -> None:
        m, why = wire.decode(raw, wire.TopologyReport)
        if m is None:
            self._reject(why or wire.MALFORMED)
        elif self.topology is not None:
            self._reject(wire.DUPLICATE)
        elif not isinstance(m.rejected, dict) or not all(isinstance(v, int) for v in m.rejected.values()):
            self._reject(wire.MALFORMED)
        else:
            self.topology = m.rejected

    def process_report(self, name: str, raw: bytes) -> None:
        m, why = wire.decode(raw, wire.ProcessReport)
        if m is None:
            self._reject(why or wire.MALFORMED)
        elif m.component != name or name not in self.components:
            self._reject(wire.WRONG_SENDER)
        elif name in self.procs:
            self._reject(wire.DUPLICATE)
        elif not (_counts(m.misses, self.plan.ids) and _counts(m.late, self.plan.ids)
                  and _counts(m.absent, self.plan.ids) and isinstance(m.latency, dict)
                  and all(t in latency.TOPICS and latency.valid_counts(h) for t, h in m.latency.items())):
            self._reject(wire.MALFORMED)
        else:
            self.procs[name] = m

    def stop(self, raw: bytes) -> None:
        m, why = wire.decode(raw, wire.Stop)
        if m is None:
            self._reject(why or wire.MALFORMED)
        elif self.k_done is not None:
            self._reject(wire.DUPLICATE)
        elif not wire.stop_fits(m, self.plan.n_steps):
            self._reject(wire.UNPLANNED)  # an end before the plan's end, or after it
        else:
            self.k_done, self.reason = m.k, m.reason
            if self.last is not None and self.last.k >= m.k:  # the last row came before the stop did
                self.next_row = m.k + 1
            else:  # the last row may lie between two trace steps
                self.next_row = min(self.next_row, m.k)
            pending, self.final_in = self.final_in, {}
            for agent, (k, row, u) in pending.items():
                if (why := self._final_row(agent, k, row, u)) is not None:
                    self._reject(why)
        self._emit_ready()

    # -- rows ---------------------------------------------------------------------------------------

    def _row_ready(self, k: int) -> bool:
        have = self.agents.get(k, {})
        if len(have) < len(self.plan.ids) and not all(a in have or self._absent(a, k) for a in self.plan.ids):
            return False
        return not self.grid or (k in self.plant and self.refs is not None)

    def _emit_ready(self) -> None:
        try:
            self._emit_rows()
        finally:
            if self.lat_pool:
                self._latencies()

    def _latencies(self) -> None:
        """The agents' latency figures of the batches that end at rows already out (so every agent's is in, or lost),
        pooled by that row, to the sinks in row order."""
        for k in sorted(j for j in self.lat_pool if j < self.next_row):
            pool = self.lat_pool.pop(k)
            figs: list[float | None] = []
            for t in (0, 1):
                got = [p[t] for p in pool if p[t]]
                figs += [float(np.median([g[0] for g in got])), max(g[1] for g in got)] if got else [None, None]
            self.lat_to = k
            batch = LatencyBatch(k, k * self.plan.dt, len(pool), *figs)
            for sink in self.sinks:
                sink.on_timing(batch)

    def _emit_rows(self) -> None:
        every = self.plan.trace_every
        while True:
            k = self.next_row
            if self.k_done is not None and k > self.k_done:
                return
            if not self._row_ready(k):
                return
            self._emit(k)
            nxt = k + every
            self.next_row = min(nxt, self.k_done) if self.k_done is not None and nxt > self.k_done > k else nxt
            if self.k_done is not None and k == self.k_done:
                self.next_row = k + 1
                return

    def _emit(self, k: int) -> None:
        rows = self.agents.pop(k, {})
        tel = [rows.get(a, NOT_RUNNING) for a in self.plan.ids]
        x = np.array([[t.x1, t.x2] for t in tel])
        rho = np.array([t.rho for t in tel])
        vn = np.array([t.vn_v if self.grid else np.nan for t in tel])
        x1_ref = np.array([t.x1_ref for t in tel])
        up = self.cursor.advance(max(0, k - 1))
        if self.grid:
            p = self.plant.pop(k)
            s = outcome.sample(self.plan, k, x, rho, vn, x1_ref, up, self.refs, np.array(p.q_var), p.v_pilot_pu,
                               np.array(p.v_term_v))
        else:
            s = outcome.sample(self.plan, k, x, rho, vn, x1_ref, up)
        self.last = s
        self.acc.on_sample(s)
        for sink in self.sinks:
            sink.on_sample(s)

    # -- the end ------------------------------------------------------------------------------------

    def waiting_for(self) -> str:
        """What the recorder still waits for, in words."""
        if self.k_done is None or self.next_row <= self.k_done:
            k = self.next_row
            have = self.agents.get(k, {})
            missing = [f"agent-{a}" for a in self.plan.ids if a not in have and not self._absent(a, k)]
            if self.grid and k not in self.plant:
                missing.append("the plant")
            if self.k_done is None and not missing:
                missing.append("the plant's stop")
            return f"the reports of step {k} from {', '.join(missing)}"
        return f"the final reports of {', '.join(self.missing_reports())}"

    @property
    def complete(self) -> bool:
        return self.rows_done and not self.missing_reports()

    @property
    def reached(self) -> int:
        """The steps done: the plant's stop, or (a run cut short) the last row recorded."""
        return self.k_done if self.k_done is not None else (self.last.k if self.last is not None else 0)

    def timing(self) -> TimingSummary:
        """Deadlines, latencies and CPU as the components reported them (what came of it, if a run was cut short)."""
        steps = self.reached
        plant = self.procs.get("plant")
        misses = dict(plant.misses) if plant is not None else {}
        skipped = {a: int(p.misses.get(a, 0)) for a in self.plan.ids
                   if (p := self.procs.get(wire.component_name("agent", a))) is not None}
        hists: dict[str, list[list[int]]] = {t: [] for t in latency.TOPICS}
        for p in self.procs.values():
            for t, h in p.latency.items():
                hists[t].append(h)
        lat = {}
        for t, hs in hists.items():
            m = latency.merged(hs)
            lat[t] = LatencySummary(m.n, m.quantile_us(0.5), m.quantile_us(0.99), m.max_us())
        total = sum(misses.values())
        slots = steps * len(self.plan.ids)
        return TimingSummary(
            steps=steps, deadline_misses=total, deadline_miss_pct=100.0 * total / slots if slots else 0.0,
            misses_by_agent=misses, late_setpoints=sum(plant.late.values()) if plant is not None else 0,
            absent_steps=dict(plant.absent) if plant is not None else {},
            skipped_steps=skipped, lost_rows=dict(self.lost), late_states=sum(r.late for r in self.reports.values()),
            latency_us=lat,
            cpu_share={c: p.cpu_s / p.wall_s if p.wall_s > 0 else 0.0 for c, p in sorted(self.procs.items())},
            memory_mib={c: p.rss_mib for c, p in sorted(self.procs.items())},
            load_avg=tuple(round(v, 2) for v in os.getloadavg()), cpus=os.cpu_count() or 0,
            steal_pct=machine.steal_pct(self.ticks_at_go, machine.cpu_ticks()),
            missed_at=tuple(sorted((a, b, n, st) for n, _, a, b, st in self.missed_in)))

    def comm(self) -> CommSummary:
        by: dict[str, int] = dict(self.rejected)
        sources = [r.rejected for r in self.reports.values()]
        if self.plant_final is not None:
            sources.append(self.plant_final.rejected)
        if self.topology is not None:
            sources.append(self.topology)
        for src in sources:
            for reason, n in src.items():
                by[reason] = by.get(reason, 0) + int(n)
        r = list(self.reports.values())
        return CommSummary(sum(x.sent for x in r), sum(x.delivered for x in r),
                           sum(x.dropped_loss + x.dropped_down for x in r), sum(by.values()), by)

    def alive(self) -> NDArray[np.bool_]:
        """Each agent's IIDG in service at the end, and its controller running."""
        running = np.array([wire.component_name("agent", a) not in self.gone_for_good for a in self.plan.ids])
        if not self.grid or self.plant_last is None or self.refs is None:
            return running
        alive: NDArray[np.bool_] = np.array(self.plant_last.alive, dtype=bool)[self.refs.cols] & running
        return alive

    def summary(self, start: Summary, stop: str, error: str | None, wall_s: float) -> Summary:
        """The summary of what was recorded (stop: the run's stop reason as the engine saw it)."""
        plan = self.plan
        k_done = self.reached
        final = None
        for a in plan.ids:
            if wire.component_name("agent", a) in self.gone_for_good:
                self.final.setdefault(a, NOT_RUNNING)
        if len(self.final) == len(plan.ids):
            tel = [self.final[a] for a in plan.ids]
            final = (np.array([[t.x1, t.x2] for t in tel]), np.array([t.rho for t in tel]))
        in_cons = outcome.in_consensus(plan, self.cursor.advance(max(k_done, self.cursor.step)))
        out = outcome.finish(plan, start, self.acc, self.last, stop, error, k_done, wall_s, final, in_cons,
                             self.alive(), self.comm(), self.refs)
        timing = self.timing()
        overloaded = (timing.overload_warning(),) if timing.overloaded else ()
        rejected = (out.comm.rejected_warning(),) if out.comm is not None and out.comm.rejected else ()
        unreported = (f"no final report came from {', '.join(self.unreported)}: the run ended without it (a process "
                      "paused or cut off near the end); comm and timing lack its counts",) if self.unreported else ()
        return replace(out, timing=timing, warnings=out.warnings + overloaded + rejected + unreported)


def _counts(v: object, ids: Sequence[str]) -> bool:
    """Whether v is {agent id: count ≥ 0} over ids of this run."""
    return isinstance(v, dict) and all(k in ids and type(n) is int and n >= 0 for k, n in v.items())
