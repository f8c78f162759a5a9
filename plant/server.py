"""The plant server: the grid model on the bus, and the lockstep clock of the swarm.

    voltswarm plant --run-id RUN --connect tcp/127.0.0.1:7447

A thin shell around `plant.simulator.Plant`. Once the coordinator says go, step k is: publish each
agent's local measurement of step k (its IIDG's filtered Q, terminal voltage and held V_n, and the
pilot voltage, in one message to every agent; without a plant, a `Tick`), take every agent's set point
of step k, hold them for one control period (zero-order hold) and integrate, and report the plant to
the recorder at the trace period. Grid events are part of the plant model and happen at their times.

The clock (`voltswarm.clock`) decides when a step begins and how long set points are awaited: in
lockstep, step k begins when every set point of step k − 1 is in; in real time, at t0 + k·dt, and the
set points are taken until the step's deadline. An agent whose set point is not in by then misses the
deadline (counted per agent): its IIDG keeps the V_n it had; a set point that comes later is late
(counted, not used).
The run ends after the last step, when an agent reports a diverged state (after that step), or at the
next step after the coordinator's `Halt`: then every agent and the recorder get `Stop`.

Set points are validated (`voltswarm.wire`); besides their shape, one must come from the agent its
key names, be for the current step (else stale or future), be the first for that step (else
duplicate), and lie within the agent's V_n limits. Rejections are counted and reported at the end,
with the deadline misses, the latencies of the set points and the process's CPU time (`ProcessReport`).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

import numpy as np

from voltswarm import component_config as cc
from voltswarm import shell, wire
from voltswarm.bus import Bus, BusClosed, BusError, Topic
from voltswarm.clock import REALTIME, DeadlineTimer, Pacer, precise_sleeps
from voltswarm.latency import Histogram
from voltswarm.plant import model as mdl
from voltswarm.plant.simulator import Measurements, Plant


class _Quit(Exception):
    pass


class Server:
    """The plant server of one run (see the module docstring)."""

    def __init__(self, cfg: cc.PlantServerConfig, bus: Bus, keys: wire.Keys, stopper: shell.Stopper,
                 timeout_s: float) -> None:
        self.cfg = cfg
        self.plant = Plant(cfg.case, events=cfg.events) if cfg.case is not None else None
        self.ids = [a.id for a in cfg.agents]
        self.realtime = cfg.clock == REALTIME
        self.box = bus.mailbox(keys.to("plant"))  # set points, the coordinator's go / halt / bye, deadlines
        stopper.boxes.append(self.box)
        topic = Topic.REALTIME if self.realtime else Topic.LOCKSTEP
        self.meas = bus.publisher(keys.meas, topic)
        self.stop = bus.publisher(f"{keys.meas}/stop")  # never dropped, whatever the clock
        self.tel = bus.publisher(keys.to("recorder", "plant"), Topic.TELEMETRY)
        self.proc = bus.publisher(keys.to("recorder", "process", "plant"), Topic.TELEMETRY)
        self.clock = bus.publisher(keys.to("topology", "clock"))
        self.ends = [bus.publisher(keys.to(c, "end")) for c in ("recorder", "topology")]
        unmatched = bus.wait_matched([self.meas, self.stop, self.tel, self.proc, self.clock, *self.ends], timeout_s)
        if unmatched:
            raise BusError(f"nobody subscribed within {timeout_s:g} s to {', '.join(unmatched)}: are the agents, "
                           "the topology controller and the recorder up?")
        self.stopper = stopper
        self.cols = np.array([a.column for a in cfg.agents], dtype=np.int64)
        # where each agent's filtered Q and terminal voltage lie in `Measurements.iidg`, and its V_n in
        # `Plant.u`, flattened: one gather per step (fancy indexing cost three times more, and the start of a
        # step runs on a cold cache)
        self.meas_flat = np.concatenate([self.cols * mdl.NMEAS + mdl.M_Q, self.cols * mdl.NMEAS + mdl.M_VT])
        self.vn_flat = self.cols * 2
        self.limits = {a.id: (a.vn_min, a.vn_max) for a in cfg.agents}
        self.rejected: dict[str, int] = {}
        self.go = False
        self.halt: str | None = None
        self.k = 0
        self.vn: dict[str, float] = {}
        self.rows: list[tuple[int, list[float], float, list[bool]]] = []  # trace rows not sent yet
        self.flagged = False
        self.latency = Histogram()  # of the set points
        self.meter = shell.Meter()
        self.misses = dict.fromkeys(self.ids, 0)  # deadline misses per agent (real time)
        self.late = dict.fromkeys(self.ids, 0)  # set points that came after their step was over (real time)
        self.pacer: Pacer | None = None  # real time: when steps begin and end
        self.collecting = -1  # real time: the step whose set points are awaited, -1 between
        self.passed = False  # the deadline of that step has passed
        self._handshake(timeout_s)

    def _handshake(self, timeout_s: float) -> None:
        """Say Hello on the measurement key until every agent has answered Ready: a publisher counts as matched
        once any subscriber is known, so only this proves that each agent hears the plant (with many peers
        one may be known later, or not at all if no transport joins the two)."""
        deadline = time.monotonic() + timeout_s
        hello, ready = wire.encode(wire.Hello()), set[str]()
        while len(ready) < len(self.ids):
            if self.stopper.why is not None:
                raise BusClosed("stopped while starting")
            if time.monotonic() > deadline:
                missing = ", ".join(f"agent-{a}" for a in self.ids if a not in ready)
                raise BusError(f"{missing} did not answer the plant server within {timeout_s:g} s: the plant cannot "
                               "reach them (no transport between the two sessions); see docs/swarm.md")
            self.meas.put(hello)
            until = time.monotonic() + 0.02
            while (got := self.box.poll(max(0.0, until - time.monotonic()))) is not None:
                kind, _, agent = got[0].partition("/")
                if kind == shell.QUIT:
                    raise BusClosed("stopped while starting")
                if kind == "sp" and agent in self.limits and wire.decode(got[1], wire.Ready, sender=agent)[0]:
                    ready.add(agent)
                else:  # anything else is counted as always (a set point now is for a step that has not begun)
                    self._file(*got)

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _take(self) -> None:
        self._file(*self.box.recv())

    def _file(self, suffix: str, raw: bytes) -> None:
        kind, _, agent = suffix.partition("/")
        if kind == shell.QUIT:
            raise _Quit(raw.decode(errors="replace"))
        if kind == "deadline":
            if raw.isdigit() and int(raw) >= self.k:
                self.passed = True
        elif kind == "ctl":
            m, why = wire.decode(raw, (wire.Go, wire.Halt))
            if m is None:
                self._reject(why or wire.MALFORMED)
            elif isinstance(m, wire.Go):
                self.go = True
            elif isinstance(m, wire.Halt):
                self.halt = m.reason
        elif kind == "sp" and agent in self.limits:
            self._setpoint(raw, agent)
        else:
            self._reject(wire.UNKNOWN_SENDER)

    def _setpoint(self, raw: bytes, agent: str) -> None:
        sp, why = wire.decode(raw, wire.SetPoint, sender=agent)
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
                self.latency.add(time.time_ns() - sp.t_ns)

    def _publish_meas(self, k: int, m: Measurements | None) -> None:
        if m is None or self.plant is None:
            self.meas.put(wire.encode(wire.Tick(k, time.time_ns())))
            return
        n = len(self.ids)
        q_vt = m.iidg.take(self.meas_flat).tolist()
        vn = self.plant.u.take(self.vn_flat).tolist()
        self.meas.put(wire.encode(wire.Meas(k, q_vt[:n], q_vt[n:], vn, m.v_pilot_pu, time.time_ns())))

    def _telemetry(self, k: int, m: Measurements | None, final: bool) -> None:
        """Add trace row k (none without a plant) and send the rows when a batch is full or at the end."""
        if m is not None:
            self.rows.append((k, m.q_var.tolist(), m.v_pilot_pu, m.alive.tolist()))
        if final or len(self.rows) >= self.cfg.trace_batch:
            self._flush(final)

    def _flush(self, final: bool) -> None:
        rows, self.rows = self.rows, []
        if rows or final:
            self.tel.put(wire.encode(wire.PlantTelemetry(
                [r[0] for r in rows], [q for r in rows for q in r[1]], [r[2] for r in rows],
                [a for r in rows for a in r[3]], final, dict(self.rejected) if final else {})))

    def run(self) -> int:
        try:
            while not self.go and self.halt is None:
                self._take()
            m = self.plant.measure() if self.plant is not None else None
            if m is not None:
                self._telemetry(0, m, final=False)
            self._loop(m)
            shell.linger(self.box)
        except _Quit as why:
            with contextlib.suppress(BusError):  # the rows so far still reach the recorder if it is there
                self._flush(final=False)
                self._report()
            print(f"plant: stopped at step {self.k} ({why})", file=sys.stderr)
        return 0

    def _report(self) -> None:
        self.proc.put(self.meter.report("plant", {"sp": self.latency}, self.misses, self.late))

    def _collect(self, k: int) -> None:
        """Take the set points of step k: in lockstep all of them, in real time those in by its deadline."""
        n = len(self.ids)
        if not self.realtime:
            while len(self.vn) < n:
                self._take()
            return
        assert self.pacer is not None
        self.passed = False
        self.collecting = k  # first: the deadline timer fires from now on (see clock.DeadlineTimer)
        if time.monotonic() >= self.pacer.deadline(k):  # this step began too late to wait for anything
            self.passed = True
        while len(self.vn) < n and not self.passed and self.halt is None:
            self._take()
        self.collecting = -1
        while len(self.vn) < n and (got := self.box.try_recv()) is not None:  # what came with the deadline
            self._file(*got)
        for a in self.ids:
            if a not in self.vn:
                self.misses[a] += 1

    def _loop(self, m: Measurements | None) -> str:
        self.meter.start()
        timer = None
        if self.realtime:
            precise_sleeps()
            self.pacer = Pacer(self.cfg.dt)
            timer = DeadlineTimer(self.pacer, lambda: self.k, lambda k: self.collecting == k, self._deadline)
        try:
            return self._steps(m)
        finally:
            if timer is not None:
                timer.stop()

    def _deadline(self, k: int) -> None:
        with contextlib.suppress(BusClosed):  # closing: the loop ends by itself
            self.box.wake("deadline", str(k).encode())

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
            self._publish_meas(k, m)  # the agents wait for this: everything else comes after it
            if m is not None and k % cfg.trace_every == 0 and k > 0:
                self._telemetry(k, m, final=False)
            if k % cfg.clock_every == 0:
                self.clock.put(wire.encode(wire.Clock(k)))
            self._collect(k)
            if self.plant is not None:
                v = self.plant.u[:, 0].copy()  # an agent that missed the deadline: its V_n is held
                for a, col in zip(self.ids, self.cols.tolist(), strict=True):
                    if a in self.vn:
                        v[col] = self.vn[a]
                m = self.plant.advance(cfg.dt, v_n=v)
            self.vn.clear()
            self.k = k + 1
            if self.flagged:
                reason = "diverged"
                break
        data = wire.encode(wire.Stop(self.k, reason))
        for p in (self.stop, *self.ends):
            p.put(data)
        self._report()
        self._telemetry(self.k, m, final=True)
        return reason


def main(args: argparse.Namespace) -> int:
    return shell.start(shell.shell_args(args), "plant", cc.plant_from_data, Server)
