"""The coordinator of a swarm run: configurations, start, recording, stop.

It holds the run plan (nothing else in the swarm reads the scenario), serves every component its
configuration on the bus, watches their liveliness tokens, says go once all are up, feeds the
`Recorder` from the bus, and tells the plant to halt on request. It runs in `voltswarm run --engine swarm`
(which also starts the components as processes) and in `voltswarm record` (which waits for components
started elsewhere). Its own liveliness token tells the components it is there: when it goes, they stop.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from voltswarm.components import config as cc
from voltswarm.engines.swarm.configs import components
from voltswarm.engines.swarm.recorder import Recorder
from voltswarm.errors import RunError
from voltswarm.results.sinks import Sink
from voltswarm.runtime import machine, wire
from voltswarm.runtime.bus import Bus, BusConfig, Inbox
from voltswarm.runtime.clock import LOCKSTEP
from voltswarm.scenario import faults
from voltswarm.scenario.plan import RunPlan


class Coordinator:
    """One run's coordinator (see the module docstring). Close it (it is a context manager)."""

    def __init__(self, plan: RunPlan, sinks: Sequence[Sink], run_id: str, bus: BusConfig, clock: str = LOCKSTEP) -> None:
        self.plan, self.keys = plan, wire.Keys(run_id)
        self.typed = components(plan, clock)
        self.configs = {name: wire.encode(wire.Config(name, cc.to_data(cfg))) for name, cfg in self.typed.items()}
        self.expected = set(self.configs)
        self.requests: list[wire.FaultRequest] = []  # the plant's fault requests, for the launcher
        self.planned = {(op.k, op.target, op.op) for op in faults.operations(plan.faults)}  # the only ones it does
        self.go_at: float | None = None  # when the run was started (monotonic s)
        self.faulted: set[str] = set()  # components killed or paused by a fault: their tokens may go
        self.returning: dict[str, float] = {}  # resumed components: until when their token may be away (monotonic s)
        self.alive: set[str] = set()
        self.fetched: set[str] = set()  # components that asked for their configuration (so they started)
        self.gone: dict[str, float] = {}  # component -> when its token went away (monotonic s)
        self.heard: dict[str, tuple[float, str]] = {}  # component -> (when, what) of the last message it sent the recorder
        self.recorder = Recorder(plan, sinks)
        self.inbox: Inbox = Inbox()
        self.bus = Bus(bus)
        try:
            self._declare()
        except BaseException:
            self.bus.close()
            raise

    def _declare(self) -> None:
        keys, bus, inbox = self.keys, self.bus, self.inbox
        for a in self.plan.ids:
            bus.subscribe(keys.to("recorder", "agent", a), inbox, ("agent", a), recover=True)
        bus.subscribe(keys.to("recorder", "plant"), inbox, ("plant",), recover=True)
        bus.subscribe(keys.to("recorder", "end"), inbox, ("end",))
        bus.subscribe(keys.to("recorder", "topology"), inbox, ("topology",), recover=True)
        bus.subscribe(keys.to("launcher", "fault"), inbox, ("fault",))
        self.fault_done = bus.publisher(keys.to("plant", "fault"))
        for name in self.recorder.components:
            bus.subscribe(keys.to("recorder", "process", name), inbox, ("process", name), recover=True)
        self.ctl = bus.publisher(keys.to("plant", "ctl"))
        self.byes = [bus.publisher(keys.to(c, "ctl")) for c in sorted(self.expected - {"plant"})]
        prefix = keys.alive("")

        def changed(key: str, alive: bool) -> None:
            inbox.put((("alive", key[len(prefix):], alive), b""))

        bus.watch(keys.alive_all, changed)
        def answer(key: str) -> bytes | str:
            name = key.rsplit("/", 1)[-1]
            if name not in self.configs:
                return (f"run {self.keys.run_id} has no component {name!r}; its components are "
                        f"{', '.join(sorted(self.configs))} (agent ids as in the scenario: --id)")
            self.fetched.add(name)
            return self.configs[name]

        bus.serve(keys.config("**"), answer)
        bus.announce(keys.alive("coordinator"))

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> Coordinator:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def pump(self, timeout_s: float) -> None:
        """Take what the bus brought within timeout_s (at least one message if any comes)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                tag, raw = self.inbox.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return
            self._take(tag, raw)
            if self.inbox.empty() or time.monotonic() >= deadline:
                return

    def _take(self, tag: tuple[Any, ...], raw: bytes) -> None:
        kind, rec = tag[0], self.recorder
        if (said := _sender(tag)) is not None:
            self.heard[said[0]] = (time.monotonic(), said[1])
        if kind == "agent":
            rec.agent(tag[1], raw)
        elif kind == "plant":
            rec.plant_report(raw)
        elif kind == "end":
            rec.stop(raw)
        elif kind == "topology":
            rec.topology_report(raw)
        elif kind == "process":
            rec.process_report(tag[1], raw)
        elif kind == "fault":
            self._fault_request(raw)
        elif kind == "alive":
            self._presence(tag[1], tag[2])

    def _fault_request(self, raw: bytes) -> None:
        """A fault operation is done only if the plan has it (its step, target and operation), however often and by
        whomever it is asked for."""
        m, why = wire.decode(raw, wire.FaultRequest)
        if m is None:
            self.recorder.count_rejected(why or wire.MALFORMED)
        elif (m.k, m.target, m.op) not in self.planned:
            self.recorder.count_rejected(wire.UNPLANNED)
        else:
            self.requests.append(m)

    def _presence(self, name: str, up: bool) -> None:
        if up:
            self.alive.add(name)
            self.gone.pop(name, None)  # back (a restarted or resumed process)
            self.returning.pop(name, None)
        elif name in self.alive:
            self.alive.discard(name)
            self.gone[name] = time.monotonic()

    def last_heard(self) -> str:
        """When each component's last message to the recorder came, in words (for a stall)."""
        now = time.monotonic()
        parts = []
        for name in sorted(self.expected):
            when = self.heard.get(name)
            said = f"{now - when[0]:.1f} s ago ({when[1]})" if when is not None else "never"
            if name in self.gone:
                said += f", its token gone {now - self.gone[name]:.1f} s ago"
            parts.append(f"{name} {said}")
        return "; ".join(parts)

    def wait_ready(self, timeout_s: float, check: Callable[[], None]) -> None:
        """Until every component's token is up; `check()` may raise (a component that died). RunError at the
        timeout, naming who is missing."""
        deadline = time.monotonic() + timeout_s
        while not self.expected <= self.alive:
            if time.monotonic() > deadline:
                raise RunError("swarm", self._not_ready(timeout_s))
            check()
            self.pump(0.05)

    def _not_ready(self, timeout_s: float) -> str:
        """Who is missing: those that never asked for their configuration first (a component that did waits
        for its peers' subscribers, so one that never came up keeps its neighbours waiting too)."""
        missing = self.expected - self.alive
        never, waiting = sorted(missing - self.fetched), sorted(missing & self.fetched)
        if never:
            also = f" ({', '.join(waiting)} started but waited for their peers)" if waiting else ""
            return f"{', '.join(never)} did not come up within {timeout_s:g} s{also}"
        return (f"{', '.join(waiting)} started but were not ready within {timeout_s:g} s (each waits until its "
                "peers have subscribed)")

    def restart_config(self, name: str, k: int) -> None:
        """Serve a component restarted at step k its configuration: its restart step, and an agent's Q0 (the IIDG's
        Q at step 0, from the plant's first trace row)."""
        cfg = self.typed[name]
        if isinstance(cfg, cc.AgentNodeConfig):
            refs = self.recorder.refs
            q0 = float(refs.q0[cfg.index]) if refs is not None else None
            cfg = replace(cfg, start_k=k, q0_var=q0)
        elif isinstance(cfg, cc.TopologyConfig):
            cfg = replace(cfg, start_k=k)
        self.configs[name] = wire.encode(wire.Config(name, cc.to_data(cfg)))

    def answer_fault(self, m: wire.FaultRequest, error: str = "") -> None:
        self.fault_done.put(wire.encode(wire.FaultDone(m.k, m.target, m.op, error)))

    def go(self) -> None:
        if self.bus.wait_matched([self.ctl], 5.0):
            raise RunError("swarm", "the plant server does not listen for the start")
        self.ctl.put(wire.encode(wire.Go()))
        self.go_at = time.monotonic()
        self.recorder.ticks_at_go = machine.cpu_ticks()

    def bye(self) -> None:
        """Everything is recorded: the components may leave."""
        data = wire.encode(wire.Bye())
        for p in (self.ctl, *self.byes):
            p.put(data)

    def halt(self, reason: str) -> None:
        self.ctl.put(wire.encode(wire.Halt(reason)))


def _sender(tag: tuple[Any, ...]) -> tuple[str, str] | None:
    """(the component, what it sent) of a message to the recorder or the launcher, by its inbox tag."""
    kind = tag[0]
    if kind == "agent":
        return wire.component_name("agent", str(tag[1])), "trace rows or its report"
    if kind == "process":
        return str(tag[1]), "its process report"
    return _SENDERS.get(kind)


_SENDERS = {"plant": ("plant", "trace rows or its report"), "end": ("plant", "its stop"),
            "topology": ("topology", "its report"), "fault": ("plant", "a fault request")}
