"""The agent process: one IIDG's controller on the bus, in lockstep with the plant server.

    voltswarm agent --run-id RUN --id 3 --connect tcp/127.0.0.1:7447

A thin shell: the controller is `agents.controller.AgentController`, the receive path is the channel
model's `topology.channel.Receiver` configured and switched by the topology controller (`LinkPlan`,
`LinkChanges`), exactly as the in-process engine's per-agent path runs them. Step k, in lockstep:

1. wait for the plant's measurements of step k (`Meas`, one entry per agent, or `Tick` without a plant) or
   its `Stop`;
2. wait until every neighbour's message due at k is in (the link layer knows which, from the delays)
   and the link states of step k are known, then let the link layer deliver them;
3. step the controller and answer the plant with V_n (and whether the state diverged);
4. if k + 1 is a communication step, send x(k+1) to every neighbour now: it does not depend on the next
   measurement, so it travels while the plant integrates (x(0) goes out at step 0, after the first
   measurement); at a trace step, add x(k), ρ, V_n and x1_ref to the recorder's batch.

In real time (`voltswarm.runtime.clock`) nothing waits but for the measurement: step k runs when the plant's
measurement of k comes, on the neighbours' states and link states that are in by then (a state that
comes after its arrival step is delivered late and counted by the link layer). An agent that fell
behind (the CPU was busy elsewhere) takes the newest measurement and catches up: it steps its controller
through the steps it missed on that measurement (held) and what its link layer delivered in them, so that
its controller keeps the wall clock's time, sends no set point for them (their deadlines are over) and
counts them. Only a process that was stopped (no step for longer than the transport lease: a pause) skips
them with its controller frozen, as the hung process it was. x(k+1) goes out after the set point as in
lockstep.

Every message is validated (`voltswarm.runtime.wire`); what is malformed, from another version or sender, out of
range, stale, from the future or duplicated is dropped and counted, and the counts go to the recorder
with the link layer's counters at the end, with the latencies of the measurements and states and the
process's CPU time (`ProcessReport`).

Imports (a process shell): voltswarm.runtime, voltswarm.components, voltswarm.scenario.faults,
voltswarm.topology.channel.
"""

from __future__ import annotations

import argparse
import bisect
import copy
import functools
import math
import sys
import time
from collections import deque

import numpy as np

from voltswarm import lawplugins
from voltswarm.agents.consensus import DIVERGED
from voltswarm.agents.controller import AgentController, ControllerState, Measurement
from voltswarm.components import config as cc
from voltswarm.components import shell
from voltswarm.errors import InputError
from voltswarm.runtime import wire
from voltswarm.runtime.bus import FORGED, Bus, Topic
from voltswarm.runtime.clock import REALTIME
from voltswarm.runtime.latency import Histogram, batch_figures_us
from voltswarm.runtime.timeouts import LEASE_MS, REJOIN_ASK_S, REJOIN_DROP_S, REJOIN_S
from voltswarm.scenario import faults as flt
from voltswarm.topology.channel import FOREVER, ChannelPlan, Receiver

PAUSED_S = LEASE_MS / 1000  # real time: a loop that did not run for this long was paused; its peers dropped it
MEAS_RING = 64  # real time: the measurements kept unread (older ones are never run)


class LinkLayer:
    """The agent's receive path: the channel model, and the link states the topology controller commands. What it
    commands must be the plan's (`planned`: the changes of this agent's incoming links, in step order): a window
    or a sync that says otherwise is `unplanned` and changes nothing."""

    def __init__(self, plan: ChannelPlan, me: str, frozen: tuple[flt.Outage, ...] = (),
                 planned: tuple[tuple[int, int, bool], ...] = ()) -> None:
        self.plan = plan
        self.receiver = Receiver(plan, me)
        self.up = np.ones(plan.links.n_links, dtype=bool)
        self.horizon = 0
        self.changes: list[tuple[int, int, bool]] = []
        self.frozen = frozen  # lockstep: the topology controller's outages, through which the links hold their states
        self.synced = -1  # the step of the last LinkSync
        self.planned = planned
        self._planned_steps = [c[0] for c in planned]

    def _planned(self, lo: int, hi: int) -> list[tuple[int, int, bool]]:
        """The plan's changes of this agent's links with lo ≤ step < hi."""
        steps = self._planned_steps
        return sorted(self.planned[bisect.bisect_left(steps, lo):bisect.bisect_left(steps, hi)])

    def command(self, msg: wire.LinkChanges) -> str | None:
        """Take a window of link states; the reason if it is not valid."""
        n = self.plan.links.n_links
        rows = []
        for ch in msg.changes if isinstance(msg.changes, list) else [None]:
            if not (isinstance(ch, list) and len(ch) == 3 and all(isinstance(v, int) for v in ch[:2])
                    and isinstance(ch[2], bool)):
                return wire.MALFORMED
            k, link, up = ch
            if not (0 <= link < n and self.horizon <= k < msg.horizon):
                return wire.OUT_OF_RANGE
            rows.append((int(k), int(link), bool(up)))
        if msg.horizon < self.horizon:
            return wire.STALE
        if sorted(rows) != self._planned(self.horizon, msg.horizon):
            return wire.UNPLANNED
        self.changes.extend(rows)
        self.changes.sort(key=lambda c: c[0])
        self.horizon = msg.horizon
        return None

    def sync(self, msg: wire.LinkSync) -> str | None:
        """Take the link states from step msg.k on (a restarted agent, or a restarted topology controller); the
        reason if it is not valid."""
        mine = set(self.receiver.links.tolist())
        if not (isinstance(msg.down, list) and all(type(v) is int and v in mine for v in msg.down)):
            return wire.MALFORMED
        if msg.horizon <= msg.k:
            return wire.OUT_OF_RANGE
        state = dict.fromkeys(mine, True)
        for _, link, up in self._planned(0, msg.k + 1):
            state[link] = up
        if set(msg.down) != {link for link, up in state.items() if not up}:
            return wire.UNPLANNED
        old = self.changes, self.horizon
        keep = [c for c in self.changes if c[0] < msg.k]
        self.changes, self.horizon = [], msg.k + 1  # its changes come after k (the states at k are `down`)
        if why := self.command(wire.LinkChanges(msg.horizon, msg.changes)):
            self.changes, self.horizon = old
            return why
        down = set(msg.down)
        self.changes = keep + [(msg.k, link, link not in down) for link in sorted(mine)] + self.changes
        self.changes.sort(key=lambda c: c[0])
        self.synced = msg.k
        return None

    def at(self, k: int) -> np.ndarray:
        """The state of every directed link at step k (changes with step ≤ k applied, except those in an outage
        of the topology controller, lockstep)."""
        while self.changes and self.changes[0][0] <= k:
            step, link, up = self.changes.pop(0)
            if not any(o.covers(step) for o in self.frozen):
                self.up[link] = up
        return self.up


class FaultBook:
    """Lockstep: what this agent does about the plan's process faults, step-exact so that every run gives the same
    trace. A neighbour's states sent in its outage [a, b) are neither awaited nor used, and its held sample counts
    again only from one sent at b; a paused agent uses nothing sent in [a, b], skips the steps [a, b) with its
    controller frozen, and sends x(b) when it resumes; a restarted agent uses nothing sent up to its restart;
    through an outage of the topology controller the links hold their states, and at its end the agents wait for
    its link states. In real time only the restart's rule holds (`RealtimeNode` follows its neighbours' liveliness
    instead)."""

    def __init__(self, cfg: cc.AgentNodeConfig, me: str, lockstep: bool) -> None:
        self.k0 = cfg.start_k + 1 if cfg.start_k else 0  # a restarted agent uses nothing sent up to its restart
        self.peer_out = {a: o for a in cfg.senders if (o := flt.outages(cfg.faults, wire.component_name("agent", a)))
                         } if lockstep else {}
        mine = flt.outages(cfg.faults, me)
        self.pauses = tuple(o for o in mine if not o.restart) if lockstep else ()
        self.excuse = bool(self.peer_out or self.pauses)
        self.flush_at = {o.k - 1 for o in mine if o.restart} if lockstep else set()  # rows all sent before a kill
        self.topo_out = flt.outages(cfg.faults, flt.TOPOLOGY) if lockstep else ()

    def excused(self, sender: str, s: int) -> bool:
        """Whether a state sent at step s by a neighbour is not to be awaited nor used."""
        return any(o.covers(s) for o in self.peer_out.get(sender, ())) or any(
            o.k <= s <= (o.k_back or 0) for o in self.pauses)

    def paused_at(self, k: int) -> bool:
        return any(o.covers(k) for o in self.pauses)

    def resumes(self, k: int, k_back: int) -> bool:
        """Whether this agent, at step k, is paused until k_back (the plant's next measurement is of k_back)."""
        return any((o.k, o.k_back) == (k, k_back) for o in self.pauses)

    def links_known(self, link: LinkLayer, k: int) -> bool:
        """Whether the link states of step k are known (through an outage of the topology controller they hold; at
        its end, the restarted or resumed controller's LinkSync of that step is awaited)."""
        for o in self.topo_out:
            if o.covers(k):
                return True
            if o.k_back == k:
                return link.synced == k
        return link.horizon > k

    def ready(self, link: LinkLayer | None, k: int) -> bool:
        """Whether step k has every neighbour's message due at it that is to be awaited, and its link states."""
        if link is None or not self.links_known(link, k):
            return False
        return all(self.excused(a, s) for a, s in link.receiver.awaited(k, self.k0))


class Node(shell.Component):
    """One agent of the swarm (see the module docstring): receiving, validation, the loop and the telemetry. How a
    step gathers what it needs is its clock's: `LockstepNode` waits for it, `RealtimeNode` takes what is in."""

    RING = 0  # measurements kept unread (0: all, in order)
    TOPIC = Topic.LOCKSTEP
    RESENDS = True  # the plant asks again for a set point it did not get (lockstep)
    TAKES_NEWER = False  # a measurement of a later step than this agent's is run (it fell behind: real time)
    LATE_IS_STALE = True  # a neighbour's state that comes after its arrival step is rejected, not counted late
    PLANNED_FAULTS = True  # the plan's faults are followed step by step (`FaultBook`), not seen from liveliness

    def __init__(self, cfg: cc.AgentNodeConfig, bus: Bus, keys: wire.Keys, stopper: shell.Stopper,
                 timeout_s: float) -> None:
        me = wire.component_name("agent", cfg.id)
        # the plant's measurements of every step and its stop first: in real time only the newest are kept (the loop
        # takes the newest anyway, and a backlog would stay resident)
        self.clock = bus.mailbox(keys.meas, ring=self.RING)
        stopper.boxes.append(self.clock)
        super().__init__(me, bus, keys, stopper, keys.to(me))  # neighbours' states, link commands, the bye
        self.cfg, self.keys, self.bus = cfg, keys, bus
        self.ctrl = AgentController(cfg.controller)
        self.law_label = f"law {lawplugins.name_of(type(cfg.controller.law))!r}: "
        self.sp = bus.publisher(keys.to("plant", "sp", cfg.id), self.TOPIC)
        self.out = [bus.publisher(keys.to(wire.component_name("agent", r), "state", cfg.id), self.TOPIC)
                    for r in cfg.receivers]
        self.tel = bus.publisher(keys.to("recorder", "agent", cfg.id), Topic.TELEMETRY)
        self.join = bus.publisher(keys.to("topology", "join", cfg.id))  # asks for the link states (see _rejoin)
        # a restarted agent does not wait for its neighbours: one may be dead or hung (what it sends them meanwhile
        # is lost, as on a real network)
        self.wait_subscribed(bus, [self.sp, *([] if cfg.start_k else self.out), self.tel, self.proc], timeout_s,
                             "the plant server, the recorder and this agent's neighbours")
        self.senders = set(cfg.senders)
        self.kinds: tuple[type[wire.Meas | wire.Tick], type[wire.Stop], type[wire.Hello]] = (
            (wire.Meas if cfg.grid else wire.Tick), wire.Stop, wire.Hello)  # what the plant sends
        self.link: LinkLayer | None = None
        self.link_plan: object = None  # the LinkPlan's data, as it came
        self.last_sp = b""  # lockstep: the last set point, sent again when the plant asks again
        self.finished = False
        self.early: list[wire.State] = []  # states that came before the link layer was configured
        self.rows: list[tuple[int, float, float, float, float, float, float]] = []  # trace rows not sent yet
        self.k = cfg.start_k
        self.latency = {"meas": Histogram(), "state": Histogram()}
        self.batch_latency: dict[str, list[int]] = {"meas": [], "state": []}  # since the last telemetry batch (ns)
        self.skipped = 0  # steps this agent fell behind on (real time) or was paused in
        self.ahead = 1  # how far ahead of this agent a neighbour's state may be (x(k+1) is sent during step k)
        self.faults = FaultBook(cfg, me, lockstep=self.PLANNED_FAULTS)
        for other in (flt.PLANT, flt.TOPOLOGY):
            bus.watch(keys.alive(other), functools.partial(self._presence_of, other))

    def _presence_of(self, other: str, _key: str, alive: bool) -> None:
        """The plant server or the topology controller left during the run: say what this agent does (it holds)."""
        if not alive and not self.finished:
            what = ("the plant server is gone: holding (the IIDG keeps its last set point and its droop)"
                    if other == flt.PLANT else "the topology controller is gone: the links keep their last states")
            print(f"agent {self.cfg.id}: at step {self.k}, {what}", file=sys.stderr, flush=True)

    # -- receiving ----------------------------------------------------------------------------------

    def _measurement(self) -> wire.Meas | wire.Tick | wire.Stop:
        """The plant's message for step k (others are counted and dropped)."""
        m = self._plant_message(self.clock.recv())
        while m is None:
            m = self._plant_message(self.clock.recv())
        return m

    def _plant_message(self, got: tuple[str, bytes]) -> wire.Meas | wire.Tick | wire.Stop | None:
        suffix, raw = got
        if suffix == shell.QUIT:
            raise shell.Quit(raw.decode(errors="replace"))
        if suffix == FORGED:
            self._reject(wire.ROLE)
            return None
        m, why = wire.decode(raw, self.kinds)
        faults = self.faults
        if type(m) is self.kinds[0] and m.k == self.k and not faults.pauses and (  # most messages: this step's
                isinstance(m, wire.Tick) or len(m.q_var) == len(m.v_term_v) == len(m.vn_v) == self.cfg.n_agents):
            return self._timed(m)
        if isinstance(m, wire.Hello):  # the plant's start handshake
            self.sp.put(wire.encode(wire.Ready(self.cfg.id)))
        elif m is None or not isinstance(m, (wire.Meas, wire.Tick, wire.Stop)):
            self._reject(why or wire.MALFORMED)
        elif isinstance(m, wire.Stop) and not wire.stop_fits(m, self.cfg.n_steps):
            self._reject(wire.UNPLANNED)
        elif faults.pauses and not isinstance(m, wire.Stop) and faults.paused_at(m.k):
            return None  # lockstep: a measurement of this agent's pause (it hung), never to be run
        elif m.k == self.k - 1 and self.RESENDS and not isinstance(m, wire.Stop) and self.last_sp:
            self.sp.put(self.last_sp)  # lockstep: the plant asks again (a measurement or this set point was lost)
        elif m.k != self.k and not (self.TAKES_NEWER and m.k > self.k) and not faults.resumes(self.k, m.k):
            self._reject(wire.STALE if m.k < self.k else wire.FUTURE)
        elif isinstance(m, wire.Meas) and not len(m.q_var) == len(m.v_term_v) == len(m.vn_v) == self.cfg.n_agents:
            self._reject(wire.MALFORMED)
        else:
            return m if isinstance(m, wire.Stop) else self._timed(m)
        return None

    def _timed(self, m: wire.Meas | wire.Tick) -> wire.Meas | wire.Tick:
        """A measurement taken: its latency into the figures."""
        if m.t_ns:
            ns = time.time_ns() - m.t_ns
            self.latency["meas"].add(ns)
            self.batch_latency["meas"].append(ns)
        return m

    def _take(self) -> None:
        """One message from the mailbox, validated and filed."""
        self._file(*self.box.recv())

    def _file(self, suffix: str, raw: bytes) -> None:
        kind, _, sender = suffix.partition("/")
        if kind == shell.QUIT:
            raise shell.Quit(raw.decode(errors="replace"))
        if kind == "state" and sender in self.senders:
            st, why = wire.decode(raw, wire.State, sender=sender)
            self._state(st) if st is not None else self._reject(why or wire.MALFORMED)
        elif kind == "links":
            self._links(raw)
        elif kind == FORGED:
            self._reject(wire.ROLE)
        elif kind != "ctl":
            self._reject(wire.UNKNOWN_SENDER)

    def _state(self, st: wire.State) -> None:
        if st.t_ns:
            ns = time.time_ns() - st.t_ns
            self.latency["state"].add(ns)
            self.batch_latency["state"].append(ns)
        faults = self.faults
        if st.k < faults.k0 or (faults.excuse and faults.excused(st.agent, st.k)):
            return  # sent before this agent's restart, or in an outage (lockstep): never used, in every run
        if self.link is None:
            self.early.append(st)
            return
        d = self.link.receiver.delay_of(st.agent)
        if st.k + d < self.k and self.LATE_IS_STALE:  # else the link layer counts it late
            self._reject(wire.STALE)
        elif st.k > self.k + self.ahead:
            self._reject(wire.FUTURE)
        elif not self.link.receiver.receive(st.agent, st.k, (st.x1, st.x2)):
            self._reject(wire.DUPLICATE)

    def _links(self, raw: bytes) -> None:
        m, why = wire.decode(raw, (wire.LinkPlan, wire.LinkChanges, wire.LinkSync))
        if m is None:
            self._reject(why or wire.MALFORMED)
        elif isinstance(m, wire.LinkPlan):
            if self.link is not None:
                if m.plan != self.link_plan:  # a restarted topology controller sends the same plan again
                    self._reject(wire.DUPLICATE)
                return
            if self.cfg.channel is not None and m.plan != cc.channel_data(self.cfg.channel):
                self._reject(wire.UNPLANNED)  # not the channel of this run's plan
                return
            try:
                channel = self.cfg.channel if self.cfg.channel is not None else cc.channel_from_data(m.plan)
                self.link = LinkLayer(channel, self.cfg.id, self.faults.topo_out, self.cfg.links)
                self.link_plan = m.plan
            except (KeyError, TypeError, ValueError):
                self._reject(wire.MALFORMED)
                return
            early, self.early = self.early, []
            for st in early:
                self._state(st)
        elif self.link is None:
            self._reject(wire.FUTURE)
        elif isinstance(m, wire.LinkChanges | wire.LinkSync):
            why = self.link.command(m) if isinstance(m, wire.LinkChanges) else self.link.sync(m)
            if why:
                self._reject(why)

    # -- the loop -----------------------------------------------------------------------------------

    def steps(self) -> None:
        if self.cfg.start_k:  # restarted: ask the topology controller for the link states
            self.join.put(wire.encode(wire.Ready(self.cfg.id)))
        while self.link is None:  # the topology controller sends the link layer's plan first
            if not self.cfg.start_k:
                self._take()
            elif (got := self.box.poll(REJOIN_ASK_S)) is not None:
                self._file(*got)
            else:  # restarted: the answer went nowhere (the controller did not know this process's subscription
                # yet, or its transport was closing): ask again
                self.join.put(wire.encode(wire.Ready(self.cfg.id)))
        self._prepare(self.link)
        self._loop(self.link)

    def stopped(self, why: shell.Quit) -> str:
        return f"agent {self.cfg.id}: stopped at step {self.k} ({why}); rejected: {self.rejected or 'none'}"

    def _prepare(self, link: LinkLayer) -> None:
        """Before the first step (the link layer is configured)."""

    def _loop(self, link: LinkLayer) -> None:
        """Steps until the plant's stop. The per-step path of the swarm, written flat: the plant and the
        neighbours wait for what is sent here, so the trace row of step k comes after its set point."""
        cfg, ctrl, rx, encode = self.cfg, self.ctrl, link.receiver, wire.encode
        me, i, grid, every = cfg.id, cfg.index, cfg.grid, cfg.trace_every
        c = link.plan.comm_period
        due = {d % c for d in rx.delays}  # k % c of the steps at which a neighbour's message can be due
        flush_at = self.faults.flush_at
        sp = self.sp.put
        st: ControllerState | None = None
        meas: Measurement | None = None
        while True:
            k = self.k
            m = self._measurement()
            if isinstance(m, wire.Stop):
                if st is not None and m.k > k:  # real time: the plant ended steps this agent did not get to
                    k, st = self._skip(k, m.k, st, meas, catch_up=True)
                self._finish(k, st)
                return
            meas = Measurement(m.q_var[i], m.v_term_v[i], m.vn_v[i], m.v_pilot_pu) if isinstance(m, wire.Meas) else None
            if st is None:  # the first step: x(k) comes from the measurement; later ones were sent ahead
                self.meter.start()
                if cfg.start_k:  # restarted: from the first measurement that comes (the recorder has no rows before)
                    k = self.k = m.k
                st = ctrl.restart(m.k, meas, cfg.q0_var) if cfg.start_k else ctrl.start(meas)
                if m.k % c == 0:
                    self._send_state(m.k, st)
            k, st = self._gather(k, m.k, st, due, meas)
            samples, weights = rx.take(k, link.at(k))
            new = ctrl.step(st, k, samples, weights, meas)
            x1, x2 = new.x1, new.x2
            bad = not (-DIVERGED <= x1 <= DIVERGED and -DIVERGED <= x2 <= DIVERGED)  # nan fails too
            self.last_sp = encode(wire.SetPoint(me, k, new.vn if grid else 0.0, bad, time.time_ns()))
            sp(self.last_sp)
            if (k + 1) % c == 0:  # x(k+1) is known now: on its way while the plant integrates
                self._send_state(k + 1, new)
            if k % every == 0:
                self._telemetry(k, st, final=False)
            if k in flush_at:  # lockstep: this agent is killed at the next step; its rows are all sent first
                self.flush(final=False)
            st = new
            self.k = k + 1

    def _gather(self, k: int, k_meas: int, st: ControllerState, due: set[int],
                meas: Measurement | None) -> tuple[int, ControllerState]:
        """What step k needs besides the measurement (of step k_meas, `meas`); the step to run and the controller's
        state at it."""
        raise NotImplementedError

    def _rejoin(self) -> None:
        """This process was paused (SIGSTOP) long enough for its peers to drop it (the transport lease): wait until
        its session has seen them go (at most REJOIN_DROP_S: until then it still sends into the closed
        transports, and its trace rows were lost there) and has them back (what it sends before is lost), and
        ask the topology controller for the link states it sent meanwhile."""
        print(f"agent {self.cfg.id}: at step {self.k}, back from a pause", file=sys.stderr, flush=True)
        pubs = [self.sp, *self.out, self.tel, self.proc, self.join]
        self.bus.wait_unmatched(pubs, REJOIN_DROP_S)  # its session first learns that its peers dropped it
        unmatched = self.bus.wait_matched(pubs, REJOIN_S)
        if unmatched:
            print(f"agent {self.cfg.id}: not reached again within {REJOIN_S:g} s: {', '.join(unmatched)}",
                  file=sys.stderr, flush=True)
        self.join.put(wire.encode(wire.Ready(self.cfg.id)))

    def _skip(self, k: int, to: int, st: ControllerState, meas: Measurement | None,
              catch_up: bool) -> tuple[int, ControllerState]:
        """The steps k..to−1 this agent did not run on time; the step to run now (to) and the controller's state at
        it. The link layer goes through them. Caught up (real time, the agent fell behind): the controller steps
        through them on `meas` held, and the newest state due to the neighbours among them goes out; else (a
        paused process) it was frozen in them. Their trace rows hold the controller's state at each."""
        assert self.link is not None
        rx, link, ctrl, every = self.link.receiver, self.link, self.ctrl, self.cfg.trace_every
        c = link.plan.comm_period
        due: tuple[int, ControllerState] | None = None
        for j in range(k, to):
            samples, weights = rx.take(j, link.at(j))
            if j % every == 0:
                self._telemetry(j, st, final=False)
            if catch_up:
                st = ctrl.step(st, j, samples, weights, meas)
                if (j + 1) % c == 0:
                    due = (j + 1, st)
        if due is not None:  # only the newest of the states due in these steps: the others are older still
            self._send_state(*due)
        self.skipped += to - k
        self.k = to
        return to, st

    def _send_state(self, k: int, st: ControllerState) -> None:
        data = wire.encode(wire.State(self.cfg.id, k, st.x1, st.x2, time.time_ns()))
        for p in self.out:
            p.put(data)

    def _telemetry(self, k: int, st: ControllerState, final: bool) -> None:
        self.rows.append((k, st.x1, st.x2, st.rho, st.u, st.vn if self.cfg.grid else 0.0, st.x1_ref))
        if final or len(self.rows) >= self.cfg.trace_batch:
            self.flush(final)

    def flush(self, final: bool = False) -> None:
        """Send the trace rows gathered so far (one message), with the latencies of what came since the last batch."""
        if self.rows:
            ks, x1, x2, rho, u, vn, x1_ref = (list(c) for c in zip(*self.rows, strict=True))
            self.rows = []
            lat = self.batch_latency
            meas, state = (batch_figures_us(lat[t]) for t in ("meas", "state"))
            lat["meas"], lat["state"] = [], []
            self.tel.put(wire.encode(wire.AgentTelemetry(self.cfg.id, ks, x1, x2, rho, u, vn, x1_ref, final,
                                                         meas, state)))

    def report(self) -> None:
        self.proc.put(self.meter.report(self.name, self.latency, {self.cfg.id: self.skipped}, {}))

    def _finish(self, k_done: int, st: ControllerState | None) -> None:
        self.finished = True
        self.report()
        if st is not None:
            self._telemetry(k_done, st, final=True)
        c = self.link.receiver.counters if self.link is not None else None
        self.tel.put(wire.encode(wire.AgentReport(
            self.cfg.id, c.sent if c else 0, c.delivered if c else 0, c.dropped_loss if c else 0,
            c.dropped_down if c else 0, c.late if c else 0, dict(self.rejected))))


class LockstepNode(Node):
    """Lockstep: step k waits for every neighbour's message due at it and for its link states (`FaultBook` says
    which are excused), so that every run gives the same trace."""

    def _gather(self, k: int, k_meas: int, st: ControllerState, due: set[int],
                meas: Measurement | None) -> tuple[int, ControllerState]:
        link = self.link
        assert link is not None
        faults = self.faults
        c = link.plan.comm_period
        if k_meas > k:  # back from a pause: its steps are skipped (the controller was frozen), x(b) goes out
            self._rejoin()
            k, st = self._skip(k, k_meas, st, meas, catch_up=False)
            if k % c == 0:
                self._send_state(k, st)
        if (k % c in due and link.receiver.awaited(k, faults.k0)) or not faults.links_known(link, k):
            while (got := self.box.try_recv()) is not None:  # what is in already: most often all that is awaited
                self._file(*got)
            while not faults.ready(link, k):
                if faults.links_known(link, k) or not (self.cfg.start_k or self.skipped):
                    self._take()
                elif (got := self.box.poll(REJOIN_ASK_S)) is not None:  # restarted or resumed: the link states
                    self._file(*got)
                else:  # its request or the answer went with a transport that was closing: ask again
                    self.join.put(wire.encode(wire.Ready(self.cfg.id)))
        return k, st


class RealtimeNode(Node):
    """Real time: step k runs on the newest measurement and on what is in by then; an agent that fell behind catches
    up, one that was paused skips the steps frozen; a neighbour whose liveliness token goes away (its process died,
    or hangs past the transport lease) is out of ζ̄ until it is back and a state it sent since comes in."""

    RING = MEAS_RING
    TOPIC = Topic.REALTIME
    RESENDS = False
    TAKES_NEWER = True
    LATE_IS_STALE = False
    PLANNED_FAULTS = False

    def __init__(self, cfg: cc.AgentNodeConfig, bus: Bus, keys: wire.Keys, stopper: shell.Stopper,
                 timeout_s: float) -> None:
        super().__init__(cfg, bus, keys, stopper, timeout_s)
        self.ahead = max(2, math.ceil(1.0 / cfg.controller.dt))  # up to a second: this agent may be the one behind
        self.t_step = 0.0  # when the last step ran (monotonic s), to see that this process was paused
        self.presence: deque[tuple[str, bool]] = deque()  # neighbours' tokens that came or went
        self.gone: set[str] = set()  # neighbours seen gone and not back yet
        for a in cfg.senders:
            bus.watch(keys.alive(wire.component_name("agent", a)), functools.partial(self._neighbour_seen, a))

    def _neighbour_seen(self, agent: str, _key: str, alive: bool) -> None:
        self.presence.append((agent, alive))

    def _measurement(self) -> wire.Meas | wire.Tick | wire.Stop:
        """The newest measurement there is, for step k or later (this agent may be behind), or the plant's stop."""
        m = super()._measurement()
        while not isinstance(m, wire.Stop) and (got := self.clock.try_recv()) is not None:
            m = self._plant_message(got) or m  # a newer one came meanwhile: this agent is behind
        return m

    def _gather(self, k: int, k_meas: int, st: ControllerState, due: set[int],
                meas: Measurement | None) -> tuple[int, ControllerState]:
        """Take what is in, and if the measurement is of a later step (this agent fell behind), catch up to it (skip
        to it frozen if this process was paused)."""
        if self.presence:
            self._presence(k)
        now = time.monotonic()
        paused = bool(self.t_step) and now - self.t_step > PAUSED_S
        if paused:
            self._rejoin()
        self.t_step = now
        if paused and k_meas > k:  # what its neighbours sent meanwhile is of the steps it missed: taken once at k_meas
            k, st = self._skip(k, k_meas, st, meas, catch_up=False)
            k_meas = k
        while (got := self.box.try_recv()) is not None:
            self._file(*got)
        return self._skip(k, k_meas, st, meas, catch_up=True) if k_meas > k else (k, st)

    def _presence(self, k: int) -> None:
        """A neighbour whose token went away is dropped from ζ̄; when it is back, it counts again from the first state
        it sends from now on."""
        assert self.link is not None
        rx = self.link.receiver
        while self.presence:
            a, alive = self.presence.popleft()
            if not alive and a not in self.gone:
                self.gone.add(a)
                rx.forget(a, FOREVER)
                print(f"agent {self.cfg.id}: neighbour {a} is gone at step {k} (liveliness): out of ζ̄", file=sys.stderr)
            elif alive and a in self.gone:
                self.gone.discard(a)
                rx.forget(a, k)
                print(f"agent {self.cfg.id}: neighbour {a} is back at step {k}", file=sys.stderr)

    def _prepare(self, link: LinkLayer) -> None:
        """The per-step path once on made-up numbers before the first step: copies of the link layer's receiver and
        of what it delivers, the pure controller at step 0 and at its first active step, the messages encoded and
        decoded, so that the first steps and the activation do not pay for first calls (and miss their deadlines)."""
        cfg, ctrl, n = self.cfg, self.ctrl, self.cfg.n_agents
        rx = copy.deepcopy(link.receiver)
        for a in self.senders:
            rx.receive(a, 0, (0.0, 0.0))
        samples, weights = rx.take(0, link.up.copy())
        meas = None
        if cfg.grid and cfg.controller.tracker is not None:
            lo, hi = cfg.controller.tracker.vn_limits
            meas = Measurement(0.0, (lo + hi) / 2, (lo + hi) / 2, 1.0)
        st = ctrl.start(meas)
        for k in (0, cfg.controller.k_activation, cfg.controller.k_activation + 1):
            st = ctrl.step(st, k, samples or [[0.0, 0.0]], weights or [1.0], meas)
        m = wire.Meas(0, [0.0] * n, [1.0] * n, [1.0] * n, 1.0, time.time_ns()) if cfg.grid else wire.Tick(0, 1)
        wire.decode(wire.encode(m), self.kinds)
        wire.decode(wire.encode(wire.State(cfg.id, 0, st.x1, st.x2, time.time_ns())), wire.State, sender=cfg.id)
        wire.encode(wire.SetPoint(cfg.id, 0, st.vn if cfg.grid else 0.0, False, time.time_ns()))


def make_node(cfg: cc.AgentNodeConfig, bus: Bus, keys: wire.Keys, stopper: shell.Stopper, timeout_s: float) -> Node:
    """The agent of `cfg`'s clock."""
    kind = RealtimeNode if cfg.clock == REALTIME else LockstepNode
    return kind(cfg, bus, keys, stopper, timeout_s)


def main(args: argparse.Namespace) -> int:
    if not wire.NAME.match(args.agent):
        raise InputError("--id", f"{args.agent!r}: agent ids are 1–64 letters, digits, '_', '.' or '-'")
    name = wire.component_name("agent", args.agent)
    return shell.start(shell.shell_args(args, name), name, cc.agent_from_data, make_node, f"agent {args.agent}")
