"""The topology controller: plays the scenario's communication network by commanding each agent's link layer.

    voltswarm topology --run-id RUN --connect tcp/127.0.0.1:7447

A thin shell around the topology core: it compiles the run's link schedule (`topology.schedule`: link
toggling, outages, an agent's radio failing, random link and graph switching) and hands each agent's
receive path its channel model (`LinkPlan`: per-link delay, loss, multiplicative noise on a_ij) and the
states of its incoming links as windows of changes (`LinkChanges`) with a horizon: no change happens
before the horizon other than those sent, so in lockstep an agent knows when it knows enough. It sends
the next window when the plant's clock comes within half a window of the horizon, and its rejections to
the recorder at the end. The agents' controllers see only delivered samples and weights: they cannot
tell this emulation from a real network.

Imports (a process shell): voltswarm.runtime, voltswarm.components.
"""

from __future__ import annotations

import argparse

import numpy as np

from voltswarm.components import config as cc
from voltswarm.components import shell
from voltswarm.runtime import wire
from voltswarm.runtime.bus import FORGED, Bus, Topic
from voltswarm.topology.graphs import Graph
from voltswarm.topology.schedule import compile_schedule


class Controller(shell.Component):
    """The topology controller of one run (see the module docstring)."""

    def __init__(self, cfg: cc.TopologyConfig, bus: Bus, keys: wire.Keys, stopper: shell.Stopper,
                 timeout_s: float) -> None:
        super().__init__("topology", bus, keys, stopper, keys.to("topology"))  # the plant's clock and stop, the bye
        self.cfg = cfg
        graph = Graph(cfg.ids, cfg.edges)
        self.schedule = compile_schedule(graph, list(cfg.events), dt=cfg.dt, n_steps=cfg.n_steps, seed=cfg.seed)
        links = self.schedule.links
        self.receiver = links.receiver
        self.pubs = [bus.publisher(keys.to(wire.component_name("agent", a), "links")) for a in cfg.ids]
        self.final = bus.publisher(keys.to("recorder", "topology"), Topic.TELEMETRY)
        self.wait_subscribed(bus, [*self.pubs, self.final, self.proc], timeout_s, "the agents")
        self.horizon = 0
        self.index = {a: i for i, a in enumerate(cfg.ids)}
        self.plan = wire.encode(wire.LinkPlan(cc.channel_data(cfg.channel)))
        self.k = -1  # the plant's last clock; -1: none yet (a restarted controller syncs every agent at the first)

    def _send(self, k0: int) -> None:
        changes, horizon = self.schedule.window(k0, self.cfg.window)
        per = [[] for _ in self.cfg.ids]  # type: list[list[list[int | bool]]]
        for ch in changes:
            per[int(self.receiver[ch[1]])].append(ch)
        for p, mine in zip(self.pubs, per, strict=True):
            p.put(wire.encode(wire.LinkChanges(horizon, mine)))
        self.horizon = horizon

    def _sync(self, k: int, agents: list[int]) -> None:
        """Send agents their link states from step k on (a restarted agent; every agent after this controller
        restarted or resumed, when `self.horizon` is set anew)."""
        if k >= self.horizon:
            _, self.horizon = self.schedule.window(k + 1, self.cfg.window)
        up = self.schedule.cursor().advance(k)
        changes, _ = self.schedule.window(k + 1, max(0, self.horizon - k - 1))
        for i in agents:  # each agent gets the states and changes of its incoming links
            down = [int(link) for link in np.flatnonzero((self.receiver == i) & ~up)]
            mine = [c for c in changes if int(self.receiver[c[1]]) == i]
            self.pubs[i].put(self.plan)
            self.pubs[i].put(wire.encode(wire.LinkSync(k, down, self.horizon, mine)))

    def _handle(self, kind: str, raw: bytes) -> bool:
        """One message; whether it was the plant's Stop."""
        if kind == shell.QUIT:
            raise shell.Quit(raw.decode(errors="replace"))
        if kind == "ctl":
            return False
        if kind == FORGED:
            self._reject(wire.ROLE)
            return False
        if kind.startswith("join/"):  # a restarted agent asks for its link states
            self._join(kind.removeprefix("join/"), raw)
            return False
        if kind == "end":
            return self._stop(raw)
        if kind not in ("clock", "sync"):
            self._reject(wire.UNKNOWN_SENDER)
            return False
        m, why = wire.decode(raw, wire.Clock)
        if m is None:
            self._reject(why or wire.MALFORMED)
        elif kind == "sync" or self.k < 0:  # after this controller's outage: every agent's links from this step
            self.k = self.horizon = m.k
            self._sync(m.k, list(range(len(self.pubs))))
        else:
            self.k = max(self.k, m.k)
            if self.horizon < self.schedule.n_steps and m.k >= self.horizon - self.cfg.window // 2:
                self._send(self.horizon)
        return False

    def _join(self, sender: str, raw: bytes) -> None:
        agent = self.index.get(sender)
        if agent is None or wire.decode(raw, wire.Ready, sender=sender)[0] is None:
            self._reject(wire.UNKNOWN_SENDER if agent is None else wire.MALFORMED)
        elif self.k >= 0:
            self._sync(self.k, [agent])

    def _stop(self, raw: bytes) -> bool:
        """Whether the plant's Stop came: one that ends the run anywhere but at the plan's end is not its."""
        stop, why = wire.decode(raw, wire.Stop)
        if stop is None:
            self._reject(why or wire.MALFORMED)
            return False
        if not wire.stop_fits(stop, self.cfg.n_steps - 1):  # the schedule has the stop's row too (`scenario.plan`)
            self._reject(wire.UNPLANNED)
            return False
        return True

    def steps(self) -> None:
        self.meter.start()
        for p in self.pubs:
            p.put(self.plan)
        if not self.cfg.start_k:  # a restarted controller waits for the plant's clock and syncs every agent then
            self.k = 0
            self._send(0)
        while not self._handle(*self.box.recv()):
            pass
        self.report()
        self.final.put(wire.encode(wire.TopologyReport(dict(self.rejected))))


def main(args: argparse.Namespace) -> int:
    return shell.start(shell.shell_args(args, "topology"), "topology", cc.topology_from_data, Controller)
