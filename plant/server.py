"""The plant server: the grid model on the bus, and the lockstep clock of the swarm.

    voltswarm plant --run-id RUN --connect tcp/127.0.0.1:7447

A thin shell around `plant.simulator.Plant`. Once the coordinator says go, step k is: publish each
agent's local measurement of step k (its IIDG's filtered Q, terminal voltage and held V_n, and the
pilot voltage, in one message to every agent; without a plant, a `Tick`), wait for every agent's set point of step k,
hold them for one control period (zero-order hold) and integrate, and report the plant to the
recorder at the trace period. Grid events are part of the plant model and happen at their times.
The run ends after the last step, when an agent reports a diverged state (after that step), or at the
next step after the coordinator's `Halt`: then every agent and the recorder get `Stop`.

Set points are validated (`voltswarm.wire`); besides their shape, one must come from the agent its
key names, be for the current step (else stale or future), be the first for that step (else
duplicate), and lie within the agent's V_n limits. Rejections are counted and reported at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

import numpy as np

from voltswarm import component_config as cc
from voltswarm import shell, wire
from voltswarm.bus import Bus, BusError, Topic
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
        self.box = bus.mailbox(keys.to("plant"))  # set points, the coordinator's go / halt / bye
        stopper.boxes.append(self.box)
        self.meas = bus.publisher(keys.meas)
        self.tel = bus.publisher(keys.to("recorder", "plant"), Topic.TELEMETRY)
        self.clock = bus.publisher(keys.to("topology", "clock"))
        self.ends = [bus.publisher(keys.to(c, "end")) for c in ("recorder", "topology")]
        unmatched = bus.wait_matched([self.meas, self.tel, self.clock, *self.ends], timeout_s)
        if unmatched:
            raise BusError(f"nobody subscribed within {timeout_s:g} s to {', '.join(unmatched)}: are the agents, "
                           "the topology controller and the recorder up?")
        self.cols = np.array([a.column for a in cfg.agents], dtype=np.int64)
        self.meas_cols = [mdl.M_Q, mdl.M_VT]  # filtered Q and terminal voltage in `Measurements.iidg`
        self.limits = {a.id: (a.vn_min, a.vn_max) for a in cfg.agents}
        self.rejected: dict[str, int] = {}
        self.go = False
        self.halt: str | None = None
        self.k = 0
        self.vn: dict[str, float] = {}
        self.rows: list[tuple[int, list[float], float, list[bool]]] = []  # trace rows not sent yet
        self.flagged = False

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _take(self) -> None:
        suffix, raw = self.box.recv()
        kind, _, agent = suffix.partition("/")
        if kind == shell.QUIT:
            raise _Quit(raw.decode(errors="replace"))
        if kind == "ctl":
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
        elif sp.k != self.k:
            self._reject(wire.STALE if sp.k < self.k else wire.FUTURE)
        elif agent in self.vn:
            self._reject(wire.DUPLICATE)
        elif self.plant is not None and not self.limits[agent][0] <= sp.vn_v <= self.limits[agent][1]:
            self._reject(wire.OUT_OF_RANGE)
        else:
            self.vn[agent] = sp.vn_v
            self.flagged = self.flagged or sp.diverged

    def _publish_meas(self, k: int, m: Measurements | None) -> None:
        if m is None or self.plant is None:
            self.meas.put(wire.encode(wire.Tick(k)))
            return
        cols = self.cols
        q, vt = m.iidg[cols][:, self.meas_cols].T.tolist()
        self.meas.put(wire.encode(wire.Meas(k, q, vt, self.plant.u[cols, 0].tolist(), m.v_pilot_pu)))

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
            print(f"plant: stopped at step {self.k} ({why})", file=sys.stderr)
        return 0

    def _loop(self, m: Measurements | None) -> str:
        cfg = self.cfg
        reason = "end"
        while self.k < cfg.n_steps:
            if self.halt is not None:
                reason = "interrupted"
                break
            k = self.k
            self._publish_meas(k, m)  # the agents wait for this: everything else comes after it
            if m is not None and k % cfg.trace_every == 0 and k > 0:
                self._telemetry(k, m, final=False)
            if k % cfg.clock_every == 0:
                self.clock.put(wire.encode(wire.Clock(k)))
            while len(self.vn) < len(self.ids):
                self._take()
            if self.plant is not None:
                v = self.plant.u[:, 0].copy()
                v[self.cols] = [self.vn[a] for a in self.ids]
                m = self.plant.advance(cfg.dt, v_n=v)
            self.vn.clear()
            self.k = k + 1
            if self.flagged:
                reason = "diverged"
                break
        data = wire.encode(wire.Stop(self.k, reason))
        for p in (self.meas, *self.ends):
            p.put(data)
        self._telemetry(self.k, m, final=True)
        return reason


def main(args: argparse.Namespace) -> int:
    return shell.start(shell.shell_args(args), "plant", cc.plant_from_data, Server)
