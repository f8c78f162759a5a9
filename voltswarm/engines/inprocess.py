"""The in-process engine: plant, agents and the channel model stepped in one process, deterministically.

It runs the same pure cores the processes of the swarm run and is the reference the swarm must
reproduce in lockstep. Control step k (t = k·dt), in this order:

1. the link schedule gives the links up at k; every agent publishes its state x(k) (at the
   communication period) and the channel delivers what arrives at k on links that are up;
2. every agent's controller steps from its neighbours' samples (`agents.controller`): activation,
   the leader's reference (on the grid from the pilot voltage measured at the end of step k − 1), the
   law, the realization x1 → V_n;
3. grid: the plant holds every V_n for dt and returns the next measurements.

Two paths through the same arithmetic: the vectorized one (one `ControllerGroup` and one
`NetworkChannel` for all agents, the default) and the per-agent one (an `AgentController` and a
`channel.Receiver` per agent, messages passed one by one, as the swarm's agent processes do). A test
checks that both give the same trace on every shipped scenario.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from voltswarm.agents.controller import AgentController, ControllerGroup, ControllerState, Measurement
from voltswarm.engines import RunControl
from voltswarm.metrics import MetricsAccumulator, Sample
from voltswarm.plan import RunPlan
from voltswarm.plant.simulator import Plant
from voltswarm.sinks import Sink, TraceLayout
from voltswarm.summary import AgentSummary, CommSummary, Metrics, Summary
from voltswarm.timebase import VAR_PER_MVAR
from voltswarm.topology.channel import CommCounters, NetworkChannel, Receiver
from voltswarm.topology.graphs import Graph

F64 = NDArray[np.float64]
DIVERGED = 1e6  # |x| beyond this (pu) counts as divergence


class _Vectorized:
    """All agents at once: one ControllerGroup, one NetworkChannel."""

    def __init__(self, plan: RunPlan, meas: list[Measurement] | None) -> None:
        self.group = ControllerGroup([a.controller for a in plan.agents], meas)
        self.channel = NetworkChannel(plan.channel)

    def step(self, k: int, up: NDArray[np.bool_], meas: list[Measurement] | None) -> None:
        view = self.channel.advance(k, self.group.state.x, up)
        self.group.step(k, view.receiver, view.samples, view.weights, meas)

    def arrays(self) -> tuple[F64, F64, F64, F64]:
        """x (N, 2), ρ (N,), V_n (N,) and x1_ref (N,)."""
        g = self.group
        return g.state.x, g.state.rho, g.vn, g.x1_ref

    def counters(self) -> CommCounters:
        return self.channel.counters()


class _PerAgent:
    """One AgentController and one Receiver per agent; states pass as messages, one at a time."""

    def __init__(self, plan: RunPlan, meas: list[Measurement] | None) -> None:
        links = plan.links
        self.plan = plan
        self.ctrl = [AgentController(a.controller) for a in plan.agents]
        self.states: list[ControllerState] = [
            c.start(meas[i] if meas is not None else None) for i, c in enumerate(self.ctrl)]
        self.rx = [Receiver(plan.channel, a) for a in plan.ids]
        self.out = [[int(links.receiver[lk]) for lk in links.outgoing(i)] for i in range(len(plan.ids))]

    def step(self, k: int, up: NDArray[np.bool_], meas: list[Measurement] | None) -> None:
        ids = self.plan.ids
        if self.plan.channel.publishes(k):
            for j, st in enumerate(self.states):
                for i in self.out[j]:
                    self.rx[i].receive(ids[j], k, st.agent.x)
        for i, c in enumerate(self.ctrl):
            rv = self.rx[i].advance(k, up)
            self.states[i] = c.step(self.states[i], k, rv.samples, rv.weights, meas[i] if meas is not None else None)

    def arrays(self) -> tuple[F64, F64, F64, F64]:
        s = self.states
        return (np.array([st.agent.x for st in s]), np.array([st.agent.rho for st in s]),
                np.array([st.vn for st in s]), np.array([st.x1_ref for st in s]))

    def counters(self) -> CommCounters:
        total = CommCounters()
        for rx in self.rx:
            total = total + rx.counters
        return total


class _Sim:
    """The plant, the link schedule and the agents (one of the two paths), advanced step by step."""

    def __init__(self, plan: RunPlan, per_agent: bool) -> None:
        self.plan = plan
        self.k = 0  # steps done
        self.cursor = plan.schedule.cursor()
        self.up = self.cursor.advance(0)
        self.e = plan.links.n_edges
        g = plan.grid
        self.plant = Plant(g.case, events=g.events) if g is not None else None
        self.cols = np.array([a.column for a in plan.agents], dtype=np.int64) if g is not None else None
        self.lead = plan.leaders[0] if plan.leaders else None
        meas = None
        if self.plant is not None:
            self.m = self.plant.measure()
            assert self.cols is not None
            self.q0 = self.m.q_var[self.cols].copy()
            self.alpha = np.array([a.controller.tracker.alpha for a in plan.agents if a.controller.tracker])
            self.vn_nom = np.array([a.controller.tracker.v_nom for a in plan.agents if a.controller.tracker])
            meas = self._meas()
        self.agents = _PerAgent(plan, meas) if per_agent else _Vectorized(plan, meas)

    def _meas(self) -> list[Measurement] | None:
        if self.plant is None:
            return None
        m, cols = self.m, self.cols
        assert cols is not None
        q, vt, vn = m.q_var[cols].tolist(), m.v_term[cols].tolist(), self.plant.u[cols, 0].tolist()
        vp = m.v_pilot_pu
        return [Measurement(q[i], vt[i], vn[i], vp) for i in range(len(q))]

    def step(self) -> None:
        """Control step k = self.k (see the module docstring)."""
        k = self.k
        self.up = self.cursor.advance(k)
        self.agents.step(k, self.up, self._meas())
        if self.plant is not None:
            assert self.cols is not None
            v = self.plant.u[:, 0].copy()
            v[self.cols] = self.agents.arrays()[2]
            self.m = self.plant.advance(self.plan.dt, v_n=v)
        self.k = k + 1

    def sample(self, k: int) -> Sample:
        x, rho, vn, x1_ref = self.agents.arrays()
        n = x.shape[0]
        nan = np.full(n, np.nan)
        dq_ref = float(x1_ref[self.lead]) if self.lead is not None else 0.0
        links_up = self.up[: self.e] & self.up[self.e :]
        if self.plant is None:
            return Sample(k, k * self.plan.dt, np.nan, dq_ref, x[:, 0].copy(), x[:, 1].copy(), rho.copy(), nan, nan,
                          x[:, 0].copy(), links_up)
        assert self.cols is not None
        dq = self.m.q_var[self.cols] - self.q0
        return Sample(k, k * self.plan.dt, self.m.v_pilot_pu, dq_ref, x[:, 0].copy(), x[:, 1].copy(), rho.copy(),
                      dq / VAR_PER_MVAR, vn / self.vn_nom, dq / self.alpha, links_up)

    def diverged(self) -> bool:
        x = self.agents.arrays()[0]
        return not bool(np.all(np.isfinite(x))) or float(np.max(np.abs(x))) > DIVERGED

    def in_consensus(self) -> NDArray[np.bool_]:
        """Agents connected to a leader through links up in both directions at the step the run reached."""
        links, ids = self.plan.links, self.plan.ids
        up = self.cursor.advance(max(self.k, self.cursor.step))
        g = Graph(ids, tuple((int(i), int(j)) for i, j in links.edges[up[: self.e] & up[self.e :]]))
        lead = {ids[i] for i in self.plan.leaders}
        members = {a for comp in g.components() if lead & set(comp) for a in comp}
        return np.array([a in members for a in ids], dtype=bool)

    def alive(self) -> NDArray[np.bool_]:
        if self.plant is None:
            return np.ones(len(self.plan.ids), dtype=bool)
        assert self.cols is not None
        out: NDArray[np.bool_] = self.m.alive[self.cols].copy()
        return out


def head(plan: RunPlan, engine: str, clock: str) -> Summary:
    """The summary before the first step: what is planned, nothing measured yet."""
    empty = Metrics(plan.metrics.v_ref_pu, None, None, None, None, None, None, None, False)
    return Summary(scenario=plan.scenario, source=plan.source, engine=engine, clock=clock, seed=plan.seed,
                   law=plan.law.name, sim_s=0.0, planned_s=plan.planned_s, wall_s=0.0, completed=False, stop="running",
                   error=None, metrics=empty, agents={}, expect=(), comm=CommSummary(0, 0, 0, 0),
                   warnings=plan.warnings)


def run(plan: RunPlan, sinks: Sequence[Sink], control: RunControl, clock: str = "lockstep", *,
        per_agent: bool = False) -> Summary:
    """Run a plan in this process (see the module docstring); every sink is ended, also on failure."""
    wall0 = time.perf_counter()
    start = head(plan, "inprocess", clock)
    for s in sinks:
        s.on_start(TraceLayout(plan.ids, plan.links.edge_ids(), plan.grid is not None), start)
    acc = MetricsAccumulator(plan.metrics, plan.expect)
    last: Sample | None = None

    def emit(sample: Sample) -> None:
        nonlocal last
        last = sample
        acc.on_sample(sample)
        for s in sinks:
            s.on_sample(sample)

    sim: _Sim | None = None
    stop, error, failure = "end", None, None
    try:
        sim = _Sim(plan, per_agent)
        emit(sim.sample(0))
        stop = _loop(plan, sim, control, emit, wall0)
    except KeyboardInterrupt:
        stop = "interrupted"
    except Exception as exc:  # recorded in the summary, then raised again below with its traceback
        stop, error, failure = "error", f"{type(exc).__name__}: {exc}", exc
    if sim is not None and stop in ("interrupted", "diverged") and last is not None and last.k != sim.k:
        emit(sim.sample(sim.k))
    summary = _finish(plan, start, sim, acc, last, stop, error, time.perf_counter() - wall0)
    for s in sinks:
        s.on_end(summary)
    if failure is not None:
        raise failure
    return summary


def _loop(plan: RunPlan, sim: _Sim, control: RunControl, emit: Callable[[Sample], None], wall0: float) -> str:
    """Step until the end, a divergence or a stop request; the reason it stopped."""
    every, shown = plan.trace_every, wall0
    while sim.k < plan.n_steps:
        if control.stop is not None:
            return "interrupted"
        sim.step()
        if sim.k % every == 0:
            emit(sim.sample(sim.k))
        if sim.diverged():
            return "diverged"
        if control.progress is not None and time.perf_counter() - shown > 0.5:
            shown = time.perf_counter()
            control.progress(sim.k * plan.dt, plan.planned_s)
    return "end"


def _finish(plan: RunPlan, start: Summary, sim: _Sim | None, acc: MetricsAccumulator, last: Sample | None,
            stop: str, error: str | None, wall_s: float) -> Summary:
    completed = stop in ("end", "diverged")
    n = len(plan.ids)
    k_done = sim.k if sim is not None else 0
    in_cons = sim.in_consensus() if sim is not None else np.zeros(n, dtype=bool)
    alive = sim.alive() if sim is not None else np.ones(n, dtype=bool)
    metrics = acc.metrics(in_cons & alive, stop == "diverged")
    agents = {}
    comm = CommSummary(0, 0, 0, 0)
    if sim is not None and last is not None:
        x, rho, _, _ = sim.agents.arrays()
        agents = {a: AgentSummary(float(rho[i]), float(x[i, 0]),
                                  float(last.dq_mvar[i]) if plan.grid is not None else None, bool(alive[i]),
                                  bool(in_cons[i])) for i, a in enumerate(plan.ids)}
        c = sim.agents.counters()
        comm = CommSummary(c.sent, c.delivered, c.dropped, c.rejected)
    return replace(start, sim_s=k_done * plan.dt, wall_s=wall_s, completed=completed, stop=stop, error=error,
                   metrics=metrics, agents=agents, expect=acc.judge(metrics, in_cons, alive, completed), comm=comm)
