"""The in-process engine: plant, agents and the channel model stepped in one process, deterministically.

It runs the same pure cores the processes of the swarm run and is the reference the swarm must
reproduce in lockstep. Control step k (t = k·dt), in this order:

1. the link schedule gives the links up at k; every agent publishes its state x(k) (at the
   communication period) and the channel delivers what arrives at k on links that are up;
2. every agent's controller steps from its neighbours' samples (`agents.controller`): activation,
   the leader's reference (on the grid from the pilot voltage measured at the end of step k − 1), the
   law, the realization x1 → V_n;
3. grid: the plant holds every V_n for dt and returns the next measurements.

Three paths through the same arithmetic: on the grid the vectorized one (one `ControllerGroup` and one
`NetworkChannel` for all agents), on the double integrator the compiled one (`compiled`: one numba
kernel for the schedule, the channel and the law), and on request the per-agent one (an
`AgentController` and a `channel.Receiver` per agent, messages passed one by one, as the swarm's agent
processes do). Tests check that the default paths give the per-agent trace on every shipped scenario.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from voltswarm import lawplugins
from voltswarm.agents.consensus import diverged
from voltswarm.agents.controller import AgentController, ControllerGroup, ControllerState, Measurement
from voltswarm.agents.laws import LawFailure
from voltswarm.engines import RunControl, outcome
from voltswarm.engines.inprocess.compiled import Compiled, compiled_law
from voltswarm.engines.outcome import GridRefs
from voltswarm.errors import RunError
from voltswarm.plant.simulator import Plant
from voltswarm.results.metrics import MetricsAccumulator, Sample
from voltswarm.results.sinks import Sink, TraceLayout
from voltswarm.results.summary import CommSummary, Summary
from voltswarm.scenario.plan import RunPlan
from voltswarm.topology.channel import CommCounters, NetworkChannel, Receiver

F64 = NDArray[np.float64]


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
                    self.rx[i].receive(ids[j], k, (st.x1, st.x2))
        for i, c in enumerate(self.ctrl):
            samples, weights = self.rx[i].take(k, up)
            try:
                self.states[i] = c.step(self.states[i], k, samples, weights, meas[i] if meas is not None else None)
            except LawFailure as exc:
                exc.agent = i
                raise

    def arrays(self) -> tuple[F64, F64, F64, F64]:
        s = self.states
        return (np.array([[st.x1, st.x2] for st in s]), np.array([st.rho for st in s]),
                np.array([st.vn for st in s]), np.array([st.x1_ref for st in s]))

    def counters(self) -> CommCounters:
        total = CommCounters()
        for rx in self.rx:
            total = total + rx.counters
        return total


class Simulation:
    """The plant, the link schedule and the agents (one of the two paths), advanced step by step."""

    def __init__(self, plan: RunPlan, per_agent: bool = False) -> None:
        self.plan = plan
        self.k = 0  # steps done
        self.cursor = plan.schedule.cursor()
        self.up = self.cursor.advance(0)
        g = plan.grid
        self.plant = Plant(g.case, events=g.events) if g is not None else None
        meas = None
        self.refs: GridRefs | None = None
        if self.plant is not None:
            self.m = self.plant.measure()
            self.refs = GridRefs.of(plan, self.m.q_var)
            meas = self._meas()
        self.agents: _PerAgent | _Vectorized | Compiled
        if per_agent:
            self.agents = _PerAgent(plan, meas)
        elif self.plant is None and compiled_law(plan.law):
            self.agents = Compiled(plan)
        else:
            self.agents = _Vectorized(plan, meas)

    def _meas(self) -> list[Measurement] | None:
        if self.plant is None or self.refs is None:
            return None
        m, cols = self.m, self.refs.cols
        q, vt, vn = m.q_var[cols].tolist(), m.v_term[cols].tolist(), self.plant.u[cols, 0].tolist()
        vp = m.v_pilot_pu
        return [Measurement(q[i], vt[i], vn[i], vp) for i in range(len(q))]

    def advance(self, m: int) -> None:
        """Up to m control steps; stops after a step whose states diverged."""
        if isinstance(self.agents, Compiled):
            self.agents.advance(m)
            self.k = self.agents.k
            return
        for _ in range(m):
            self.step()
            if diverged(self.agents.arrays()[0]):
                return

    def step(self) -> None:
        """Control step k = self.k (see the module docstring)."""
        assert not isinstance(self.agents, Compiled), "the compiled path steps with advance()"
        k = self.k
        self.up = self.cursor.advance(k)
        self.agents.step(k, self.up, self._meas())
        if self.plant is not None and self.refs is not None:
            v = self.plant.u[:, 0].copy()
            v[self.refs.cols] = self.agents.arrays()[2]
            self.m = self.plant.advance(self.plan.dt, v_n=v)
        self.k = k + 1

    @property
    def v_pilot_pu(self) -> float:
        """The pilot voltage (pu) measured at the end of the last step (grid)."""
        return float(self.m.v_pilot_pu)

    def group(self) -> ControllerGroup:
        """The agents' controllers on the vectorized path."""
        assert isinstance(self.agents, _Vectorized), "the per-agent path has no ControllerGroup"
        return self.agents.group

    @property
    def links_up(self) -> NDArray[np.bool_]:
        """The state of every directed link (2E,) at the last step done."""
        return self.agents.up if isinstance(self.agents, Compiled) else self.up

    def sample(self, k: int) -> Sample:
        x, rho, vn, x1_ref = self.agents.arrays()
        if self.plant is None:
            return outcome.sample(self.plan, k, x, rho, vn, x1_ref, self.links_up)
        return outcome.sample(self.plan, k, x, rho, vn, x1_ref, self.up, self.refs, self.m.q_var, self.m.v_pilot_pu,
                              self.m.v_term)

    def alive(self) -> NDArray[np.bool_]:
        if self.plant is None or self.refs is None:
            return np.ones(len(self.plan.ids), dtype=bool)
        out: NDArray[np.bool_] = self.m.alive[self.refs.cols].copy()
        return out


def run(plan: RunPlan, sinks: Sequence[Sink], control: RunControl, clock: str = "lockstep", *,
        per_agent: bool = False) -> Summary:
    """Run a plan in this process (see the module docstring); every sink is ended, also on failure."""
    wall0 = time.perf_counter()
    start = outcome.head(plan, "inprocess", clock)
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

    sim: Simulation | None = None
    stop, error = "end", None
    failure: Exception | None = None
    startup = 0.0
    try:
        sim = Simulation(plan, per_agent)
        startup = time.perf_counter() - wall0
        emit(sim.sample(0))
        stop = _loop(plan, sim, control, emit, wall0)
    except KeyboardInterrupt:
        stop = "interrupted"
    except LawFailure as exc:  # the law's bug, not the engine's: named, the rows so far kept
        stop, failure = "error", law_failure(plan, exc, sim.k if sim is not None else 0)
        error = str(failure)
    except Exception as exc:  # recorded in the summary, then raised again below with its traceback
        stop, error, failure = "error", f"{type(exc).__name__}: {exc}", exc
    if sim is not None and stop in ("interrupted", "diverged") and last is not None and last.k != sim.k:
        emit(sim.sample(sim.k))
    summary = replace(_finish(plan, start, sim, acc, last, stop, error, time.perf_counter() - wall0), startup_s=startup)
    for s in sinks:
        s.on_end(summary)
    if failure is not None:
        raise failure
    return summary


def law_failure(plan: RunPlan, exc: LawFailure, k: int) -> RunError:
    """The RunError (exit 3) of a law that failed at step k: the law by its scenario name, the agent, the method."""
    who = f"agent {plan.ids[exc.agent]}" if exc.agent is not None else "an agent"
    return RunError(f"law {lawplugins.name_of(type(plan.law))!r}", f"{who}: its {exc} at t = {k * plan.dt:g} s; the run "
                    "stopped there (the trace holds the rows before): fix the law (docs/concepts/your-own-law.md)")


def _loop(plan: RunPlan, sim: Simulation, control: RunControl, emit: Callable[[Sample], None], wall0: float) -> str:
    """Step until the end, a divergence or a stop request; the reason it stopped."""
    every, shown = plan.trace_every, wall0
    while sim.k < plan.n_steps:
        if control.stop is not None:
            return "interrupted"
        sim.advance(min(every - sim.k % every, plan.n_steps - sim.k))  # up to the next trace row
        if sim.k % every == 0:
            emit(sim.sample(sim.k))
        if diverged(sim.agents.arrays()[0]):
            return "diverged"
        if control.progress is not None and time.perf_counter() - shown > 0.5:
            shown = time.perf_counter()
            control.progress(sim.k * plan.dt, plan.planned_s)
    return "end"


def _finish(plan: RunPlan, start: Summary, sim: Simulation | None, acc: MetricsAccumulator, last: Sample | None,
            stop: str, error: str | None, wall_s: float) -> Summary:
    n = len(plan.ids)
    if sim is None:
        return outcome.finish(plan, start, acc, last, stop, error, 0, wall_s, None, np.zeros(n, dtype=bool),
                              np.ones(n, dtype=bool), CommSummary(0, 0, 0, 0, {}))
    x, rho, _, _ = sim.agents.arrays()
    c = sim.agents.counters()
    in_cons = outcome.in_consensus(plan, plan.schedule.up_at(sim.k))
    return outcome.finish(plan, start, acc, last, stop, error, sim.k, wall_s, (x, rho), in_cons, sim.alive(),
                          CommSummary(c.sent, c.delivered, c.dropped, c.rejected, {}), sim.refs)
