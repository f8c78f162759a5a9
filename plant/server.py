"""The plant server: the grid model on the bus, and the lockstep clock of the swarm.

    voltswarm plant --run-id RUN --connect tcp/127.0.0.1:7447

A thin shell around `plant.simulator.Plant`. Once the coordinator says go, step k is: publish each
agent's local measurement of step k (its IIDG's filtered Q, terminal voltage and held V_n, and the
pilot voltage, in one message to every agent; without a plant, a `Tick`), take every agent's set point
of step k, hold them for one control period (zero-order hold) and integrate, and report the plant to
the recorder at the trace period (each IIDG's filtered Q, terminal voltage and state, the pilot
voltage). Grid events are part of the plant model and happen at their times.

The clock (`voltswarm.runtime.clock`) decides when a step begins and how long set points are awaited: in
lockstep, step k begins when every set point of step k − 1 is in; in real time, at t0 + k·dt, and the
set points are taken until the step's deadline. An agent whose set point is not in by then misses the
deadline (counted per agent): its IIDG keeps the V_n it had; a set point that comes later is late
(counted, not used). Every telemetry batch also carries the misses and the set-point latencies (median,
largest) of the steps since the previous one, for the dashboard.
The run ends after the last step, when an agent reports a diverged state (after that step), or at the
next step after the coordinator's `Halt`: then every agent and the recorder get `Stop`.

Set points are validated (`voltswarm.runtime.wire`); besides their shape, one must come from the agent its
key names, be for the current step (else stale or future), be the first for that step (else
duplicate), and lie within the agent's V_n limits. Rejections are counted and reported at the end,
with the deadline misses, the latencies of the set points and the process's CPU time (`ProcessReport`).

Imports (a process shell): voltswarm.runtime, voltswarm.components, voltswarm.scenario.faults.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import sys
import time
from collections import deque

import numpy as np

from voltswarm.components import config as cc
from voltswarm.components import shell
from voltswarm.plant import model as mdl
from voltswarm.plant.simulator import Measurements, Plant
from voltswarm.runtime import wire
from voltswarm.runtime.bus import FORGED, LOCAL, Bus, BusClosed, BusError, Topic
from voltswarm.runtime.clock import REALTIME, DeadlineTimer, Pacer, Watchdog, precise_sleeps
from voltswarm.runtime.latency import Histogram, batch_figures_us
from voltswarm.runtime.timeouts import RESEND_S, START_LEAD_S
from voltswarm.scenario import faults as flt

RESEND, DEADLINE = LOCAL + "resend", LOCAL + "deadline"  # the server's own timers' signals (session-local)


class Server(shell.Component):
    """The plant server of one run (see the module docstring)."""

    def __init__(self, cfg: cc.PlantServerConfig, bus: Bus, keys: wire.Keys, stopper: shell.Stopper,
                 timeout_s: float) -> None:
        super().__init__("plant", bus, keys, stopper, keys.to("plant"))  # set points, go / halt / bye, deadlines
        self.cfg = cfg
        self.plant = Plant(cfg.case, events=cfg.events) if cfg.case is not None else None
        self.ids = [a.id for a in cfg.agents]
        self.realtime = cfg.clock == REALTIME
        topic = Topic.REALTIME if self.realtime else Topic.LOCKSTEP
        self.meas = bus.publisher(keys.meas, topic)
        self.stop = bus.publisher(f"{keys.meas}/stop")  # never dropped, whatever the clock
        self.tel = bus.publisher(keys.to("recorder", "plant"), Topic.TELEMETRY)
        self.clock = bus.publisher(keys.to("topology", "clock"))
        self.ends = [bus.publisher(keys.to(c, "end")) for c in ("recorder", "topology")]
        self.ops: dict[int, list[flt.Operation]] = {}
        for op in flt.operations(cfg.faults):
            self.ops.setdefault(op.k, []).append(op)
        self.launcher = bus.publisher(keys.to("launcher", "fault")) if self.ops else None
        self.sync = bus.publisher(keys.to("topology", "sync")) if any(f.target == flt.TOPOLOGY for f in cfg.faults) else None
        pubs = [self.meas, self.stop, self.tel, self.proc, self.clock, *self.ends]
        self.wait_subscribed(bus, [*pubs, *(p for p in (self.launcher, self.sync) if p is not None)], timeout_s,
                             "the agents, the topology controller and the recorder")
        self.stopper = stopper
        cols = np.array([a.column for a in cfg.agents], dtype=np.int64)
        self.col_of = {a.id: a.column for a in cfg.agents}  # each agent's IIDG in the plant's arrays
        # where each agent's filtered Q and terminal voltage lie in `Measurements.iidg`, and its V_n in
        # `Plant.u`, flattened: one gather per step (fancy indexing cost three times more, and the start of a
        # step runs on a cold cache)
        self.meas_flat = np.concatenate([cols * mdl.NMEAS + mdl.M_Q, cols * mdl.NMEAS + mdl.M_VT])
        self.vn_flat = cols * 2
        self.limits = {a.id: (a.vn_min, a.vn_max) for a in cfg.agents}
        self.go = False
        self.halt: str | None = None
        self.k = 0
        self.vn: dict[str, float] = {}
        self.rows: list[tuple[int, list[float], list[float], float, list[bool]]] = []  # trace rows not sent yet
        self.batch_rows = 0  # trace steps since the previous telemetry batch
        self.batch_from = 0  # the first step of the next telemetry batch's timing figures
        self.batch_misses = 0  # deadline misses since then
        self.batch_latency: list[int] = []  # latencies of the set points timed since then (ns)
        self.flagged = False
        self.q0: list[float] = []  # every IIDG's Q at step 0 (var), once measured
        self.latency = Histogram()  # of the set points
        self.misses = dict.fromkeys(self.ids, 0)  # deadline misses per agent (real time)
        self.absent_steps = dict.fromkeys(self.ids, 0)  # steps an agent was dead or paused by a fault
        self.late = dict.fromkeys(self.ids, 0)  # set points that came after their step was over (real time)
        self.pacer: Pacer | None = None  # real time: when steps begin and end
        # real time: agents' liveliness tokens that came or went, and the agents out of the run without a planned
        # fault (their process died or hangs): their set points are not awaited, their steps count as absent
        self.presence: deque[tuple[str, bool]] = deque()
        self.unplanned_out: set[str] = set()
        if self.realtime:
            for a in self.ids:
                bus.watch(keys.alive(wire.component_name("agent", a)), functools.partial(self._agent_seen, a))
        self.collecting = -1  # real time: the step whose set points are awaited, -1 between
        self.passed = False  # the deadline of that step has passed
        self.absent: set[str] = set()  # agents killed or paused by a fault: their set points are not awaited
        self.returning: dict[str, int] = {}  # real time: agents restarted or resumed (at step k) that sent no set point
        # of a step from then on yet
        self.done: set[tuple[int, str, str]] = set()  # the launcher's answers to fault requests
        self.timeout_s = timeout_s
        self.last_meas = b""  # the last measurement message, sent again if the step stalls (lockstep)
        self.waiting_sp = False  # lockstep: collecting set points
        if self.plant is not None and self.realtime:  # no step of the run pays a code path's first call
            self.plant.rehearse(self.cfg.dt)
        self._handshake(timeout_s, set(self.ids))

    def _handshake(self, timeout_s: float, agents: set[str]) -> None:
        """Say Hello on the measurement key until every agent of `agents` has answered Ready: a publisher counts
        as matched once any subscriber is known, so only this proves that each agent hears the plant (with
        many peers one may be known later, or not at all if no transport joins the two). Also when an agent
        comes back after a fault."""
        deadline = time.monotonic() + timeout_s
        hello, ready = wire.encode(wire.Hello()), set[str]()
        while not agents <= ready:
            if self.stopper.why is not None:
                raise shell.Quit(self.stopper.why) if self.go else BusClosed("stopped while starting")
            if time.monotonic() > deadline:
                missing = ", ".join(f"agent-{a}" for a in self.ids if a in agents and a not in ready)
                raise BusError(f"{missing} did not answer the plant server within {timeout_s:g} s: the plant cannot "
                               "reach them (no transport between the two sessions); see docs/concepts/swarm.md")
            self.meas.put(hello)
            until = time.monotonic() + 0.02
            while (got := self.box.poll(max(0.0, until - time.monotonic()))) is not None:
                kind, _, agent = got[0].partition("/")
                if kind == shell.QUIT:
                    raise shell.Quit(got[1].decode(errors="replace")) if self.go else BusClosed("stopped while starting")
                if kind == "sp" and agent in self.limits and wire.decode(got[1], wire.Ready, sender=agent)[0]:
                    ready.add(agent)
                else:  # anything else is counted as always (a set point now is for a step that has not begun)
                    self._file(*got)

    def _take(self) -> None:
        self._file(*self.box.recv())

    def _file(self, suffix: str, raw: bytes) -> None:
        kind, _, agent = suffix.partition("/")
        if kind == "sp" and agent in self.limits:  # most messages: tested first
            self._setpoint(raw, agent)
        elif kind == shell.QUIT:
            raise shell.Quit(raw.decode(errors="replace"))
        elif kind == DEADLINE:
            if raw.isdigit() and int(raw) >= self.k:
                self.passed = True
        elif kind == RESEND:
            self._resend_now(raw)
        elif kind == "ctl":
            m, why = wire.decode(raw, (wire.Go, wire.Halt))
            if m is None:
                self._reject(why or wire.MALFORMED)
            elif isinstance(m, wire.Go):
                self.go = True
            elif isinstance(m, wire.Halt):
                self.halt = m.reason
        elif kind == "fault":
            self._fault_done(raw)
        elif kind == FORGED:
            self._reject(wire.ROLE)
        else:
            self._reject(wire.UNKNOWN_SENDER)

    def _resend_now(self, raw: bytes) -> None:
        """Lockstep: nothing came for RESEND_S; a measurement or a set point may be lost: send the measurement again
        (an agent that has answered sends its set point again)."""
        if raw.isdigit() and int(raw) == self.k and self.last_meas:
            self.meas.put(self.last_meas)
            waiting = ", ".join(a for a in self.ids if a not in self.vn and a not in self.absent)
            print(f"plant: step {self.k} waited {RESEND_S:g} s for the set points of {waiting}: its measurement "
                  "is sent again", file=sys.stderr, flush=True)

    def _fault_done(self, raw: bytes) -> None:
        m, why = wire.decode(raw, wire.FaultDone)
        if m is None:
            self._reject(why or wire.MALFORMED)
        elif not any((op.k, op.target, op.op) == (m.k, m.target, m.op) for op in self.ops.get(m.k, ())):
            self._reject(wire.UNPLANNED)  # an answer to nothing this server asks
        elif m.error:
            raise shell.Quit(f"the launcher could not {m.op} {m.target}: {m.error}")
        else:
            self.done.add((m.k, m.target, m.op))

    def _setpoint(self, raw: bytes, agent: str) -> None:
        sp, why = wire.decode(raw, wire.SetPoint, sender=agent)
        if why == wire.WRONG_TYPE and wire.decode(raw, wire.Ready, sender=agent)[0] is not None:
            return  # an answer to Hello: `_handshake` takes those it awaits
        if sp is not None and agent in self.returning and self.go and sp.k >= self.returning[agent]:
            # real time: back after a fault and stepping again, its set points are awaited from now on (the steps
            # until its first one were its fault's: a resumed process first rejoins its peers, `RealtimeNode._rejoin`)
            del self.returning[agent]
            self.absent.discard(agent)
        if sp is None:
            self._reject(why or wire.MALFORMED)
        elif not self.go:
            self._reject(wire.FUTURE)
        elif sp.k < self.k and self.realtime:  # came after its step was over
            self.late[agent] += 1
        elif sp.k != self.k:
            self._reject(wire.STALE if sp.k < self.k else wire.FUTURE)
        elif agent in self.vn:
            self._reject(wire.DUPLICATE)
        elif self.plant is not None and not self.limits[agent][0] <= sp.vn_v <= self.limits[agent][1]:
            self._reject(wire.OUT_OF_RANGE)
        else:
            self.vn[agent] = sp.vn_v
            self.flagged = self.flagged or sp.diverged
            if sp.t_ns:
                ns = time.time_ns() - sp.t_ns
                self.latency.add(ns)
                self.batch_latency.append(ns)

    def _publish_meas(self, k: int, m: Measurements | None) -> None:
        if m is None or self.plant is None:
            data = wire.encode(wire.Tick(k, time.time_ns()))
        else:
            n = len(self.ids)
            q_vt = m.iidg.take(self.meas_flat).tolist()
            vn = self.plant.u.take(self.vn_flat).tolist()
            data = wire.encode(wire.Meas(k, q_vt[:n], q_vt[n:], vn, m.v_pilot_pu, time.time_ns()))
        self.meas.put(data)
        self.last_meas = data

    def _telemetry(self, k: int, m: Measurements | None, final: bool) -> None:
        """Add trace row k (none without a plant) and send the rows when a batch is full or at the end (without a
        plant, the timing figures alone, as often)."""
        if m is not None:
            self.rows.append((k, m.q_var.tolist(), m.v_term.tolist(), m.v_pilot_pu, m.alive.tolist()))
            if k == 0:
                self.q0 = m.q_var.tolist()  # sent with every batch (`wire.PlantTelemetry`)
        self.batch_rows += 1
        if final or self.batch_rows >= self.cfg.trace_batch:
            self.flush(final)

    def flush(self, final: bool = False) -> None:
        """Send the rows not sent yet, with the timing of the steps done since the previous batch: the deadline
        misses, and the median and largest set-point latency (clamped to the wire's [0, 10 s])."""
        rows, self.rows = self.rows, []
        if rows or final or self.k > self.batch_from:
            figures = batch_figures_us(self.batch_latency)
            self.tel.put(wire.encode(wire.PlantTelemetry(
                [r[0] for r in rows], [q for r in rows for q in r[1]], [v for r in rows for v in r[2]],
                [r[3] for r in rows], [a for r in rows for a in r[4]], self.batch_from, self.k, self.batch_misses,
                figures, final, dict(self.rejected) if final else {}, self.q0)))
            self.batch_from, self.batch_misses, self.batch_latency, self.batch_rows = self.k, 0, [], 0

    def steps(self) -> None:
        while not self.go and self.halt is None:
            self._take()
        m = self.plant.measure() if self.plant is not None else None
        self._telemetry(0, m, final=False)
        self._loop(m)

    def stopped(self, why: shell.Quit) -> str:
        waiting = [a for a in self.ids if a not in self.vn and a not in self.absent]
        return (f"plant: stopped at step {self.k} ({why}); set points of this step not in: "
                f"{', '.join(waiting) or 'none'}; rejected: {self.rejected or 'none'}")

    def report(self) -> None:
        self.proc.put(self.meter.report("plant", {"sp": self.latency}, self.misses, self.late, self.absent_steps))

    def _agent_seen(self, agent: str, _key: str, alive: bool) -> None:  # Zenoh's thread: the loop takes it
        self.presence.append((agent, alive))

    def _presence(self, k: int) -> None:
        """Real time: an agent whose token went without a planned fault is out (absent) from step k; once its token
        is back, its first set point from then on makes it awaited again."""
        while self.presence:
            a, alive = self.presence.popleft()
            if not alive and a not in self.absent:
                self.absent.add(a)
                self.unplanned_out.add(a)
                print(f"plant: agent {a} is gone at step {k} (liveliness): its set points are not awaited",
                      file=sys.stderr, flush=True)
            elif alive and a in self.unplanned_out:
                self.unplanned_out.discard(a)
                self.returning[a] = k

    def _collect(self, k: int) -> None:
        """Take the set points of step k: in lockstep all of them, in real time those in by its deadline."""
        if self.presence:
            self._presence(k)
        if not self.realtime:
            n = len(self.ids) - len(self.absent)
            self.waiting_sp = True
            while len(self.vn) < n:
                self._take()
            self.waiting_sp = False
            for a in self.absent:
                self.absent_steps[a] += 1
            return
        assert self.pacer is not None
        self.passed = False
        self.collecting = k  # first: the deadline timer fires from now on (see clock.DeadlineTimer)
        if time.monotonic() >= self.pacer.deadline(k):  # this step began too late to wait for anything
            self.passed = True
        # a returning agent's first set point ends its absence (`_setpoint`): the count awaited can grow meanwhile
        while len(self.vn) < len(self.ids) - len(self.absent) and not self.passed and self.halt is None:
            self._take()
        self.collecting = -1
        while len(self.vn) < len(self.ids) - len(self.absent) and (got := self.box.try_recv()) is not None:
            self._file(*got)
        for a in self.ids:  # each agent's slot of this step: its set point is in, or it was absent, or it missed
            if a in self.vn:
                continue
            if a in self.absent:
                self.absent_steps[a] += 1
            else:
                self.misses[a] += 1
                self.batch_misses += 1

    def _loop(self, m: Measurements | None) -> str:
        self.meter.start()
        timer: DeadlineTimer | Watchdog | None = None
        if not self.realtime:  # a message lost by the transport would stall the swarm: ask again
            timer = Watchdog(RESEND_S, lambda: self.k, lambda k: self.waiting_sp, self._resend)
        else:
            precise_sleeps()
            self.pacer = Pacer(self.cfg.dt)
            self._rehearse(self.pacer)
            timer = DeadlineTimer(self.pacer, lambda: self.k, lambda k: self.collecting == k, self._deadline)
        try:
            return self._steps(m)
        finally:
            if timer is not None:
                timer.stop()

    def _rehearse(self, pacer: Pacer) -> None:
        """Real time, until step 0 begins: a Hello every control period, which every agent answers (Ready, not
        counted), so that the exchange runs at the run's pace before it counts: after an idle lead the first
        steps' hops are slower and miss their deadlines (docs/concepts/swarm.md, Real-time scheduling)."""
        hello = wire.encode(wire.Hello())
        k = -round(START_LEAD_S / self.cfg.dt)
        while k < -1:
            pacer.wait_start(k)
            self.meas.put(hello)
            while (got := self.box.try_recv()) is not None:
                self._file(*got)
            k += 1

    def _resend(self, k: int) -> None:
        with contextlib.suppress(BusClosed):
            self.box.wake(RESEND, str(k).encode())

    def _deadline(self, k: int) -> None:
        with contextlib.suppress(BusClosed):  # closing: the loop ends by itself
            self.box.wake(DEADLINE, str(k).encode())

    def _faults_at(self, k: int) -> None:
        """The fault operations due at the start of step k."""
        for op in self.ops.get(k, ()):
            self._fault(op)

    def _fault(self, op: flt.Operation) -> None:
        """Ask the launcher for a fault's operation at the start of its step. Lockstep: wait until it is done, and
        until an agent that comes back answers Hello, so every run gives the same trace; real time: go on, and
        await the agent's set points again from its first one for a step from now on (`_setpoint`)."""
        assert self.launcher is not None
        self.launcher.put(wire.encode(wire.FaultRequest(op.k, op.target, op.op)))
        agent = flt.agent_of(op.target)
        back = op.op in (flt.RESTART, flt.RESUME)
        if agent is not None and not back:
            self.absent.add(agent)
        if not self.realtime:
            deadline = time.monotonic() + self.timeout_s
            while (op.k, op.target, op.op) not in self.done:
                got = self.box.poll(min(RESEND_S, max(0.0, deadline - time.monotonic())))
                if got is not None:
                    self._file(*got)
                elif time.monotonic() > deadline:
                    raise shell.Quit(f"the launcher did not {op.op} {op.target} within {self.timeout_s:g} s")
                else:  # the request or its answer may be lost with a transport: ask again (the launcher does it once)
                    self.launcher.put(wire.encode(wire.FaultRequest(op.k, op.target, op.op)))
            if agent is not None and back:
                self._handshake(self.timeout_s, {agent})
                self.absent.discard(agent)
        elif agent is not None and back:
            self.returning[agent] = op.k
        if op.target == flt.TOPOLOGY and back and self.sync is not None:  # it sends every agent its links from here
            self.sync.put(wire.encode(wire.Clock(op.k)))

    def _steps(self, m: Measurements | None) -> str:
        cfg = self.cfg
        reason = "end"
        while self.k < cfg.n_steps:
            if self.halt is not None:
                reason = "interrupted"
                break
            k = self.k
            if self.pacer is not None:
                self.pacer.wait_start(k)
            self._faults_at(k)
            self._publish_meas(k, m)  # the agents wait for this: everything else comes after it
            if k % cfg.trace_every == 0 and k > 0:
                self._telemetry(k, m, final=False)
            if k % cfg.clock_every == 0:
                self.clock.put(wire.encode(wire.Clock(k)))
            self._collect(k)
            if self.plant is not None:  # an agent that missed the deadline: its V_n is held
                self.plant.set_vn([self.col_of[a] for a in self.vn], list(self.vn.values()))
                m = self.plant.advance(cfg.dt)
            self.vn.clear()
            self.k = k + 1
            if self.flagged:
                reason = "diverged"
                break
        data = wire.encode(wire.Stop(self.k, reason))
        for p in (self.stop, *self.ends):
            p.put(data)
        self.report()
        self._telemetry(self.k, m, final=True)
        return reason


def main(args: argparse.Namespace) -> int:
    return shell.start(shell.shell_args(args, "plant"), "plant", cc.plant_from_data, Server)
