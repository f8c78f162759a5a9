"""One agent of a voltswarm run, written against docs/reference/wire.md alone: zenoh and msgpack, no import of voltswarm.

It follows a double-integrator run in lockstep as one of its agents, with the paper's law (eq. 29: v = BᵀPζ̄,
u = −ρ·v, ρ̇ = v², the double integrator stepped exactly with u held), on a channel of per-link delays, a
communication period and samples that expire (no loss, no weight noise: those take voltswarm's counter-based
draws, which this example does not carry). It refuses, naming why, a run it cannot follow: a grid, real time,
faults, a leader (this agent is a follower), another law.

    voltswarm record scenarios/di-ring-paper.toml --run-id R --listen tcp/127.0.0.1:7447 --out runs/foreign &
    voltswarm plant --run-id R --connect tcp/127.0.0.1:7447 &
    voltswarm topology --run-id R --connect tcp/127.0.0.1:7447 &
    for i in 1 2 3; do voltswarm agent --id $i --run-id R --connect tcp/127.0.0.1:7447 & done
    python examples/foreign-agent/agent.py --id 4 --run-id R --connect tcp/127.0.0.1:7447

Its arithmetic is voltswarm's, operation for operation and in the same order (the neighbour sums in increasing
sender index), so its trace rows are the in-process engine's bit for bit.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import resource
import sys
import time

import msgpack
import zenoh

VERSION = 6  # docs/reference/wire.md: the schema version
DIVERGED = 1e6


def encode(kind: str, *fields: object) -> bytes:
    return msgpack.packb([VERSION, kind, *fields], use_bin_type=True)


def decode(raw: bytes) -> tuple[str, list]:
    """(type, fields) of a message of this schema version; ("", []) for anything else."""
    try:
        items = msgpack.unpackb(raw, raw=False)
    except Exception:
        return "", []
    if not isinstance(items, list) or len(items) < 2 or items[0] != VERSION:
        return "", []
    return items[1], items[2:]


class Refused(Exception):
    """A run this example cannot follow, or a coordinator that refused it."""


class Agent:
    def __init__(self, run_id: str, agent: str, connect: str, timeout_s: float) -> None:
        self.root, self.id, self.name = f"voltswarm/{run_id}", agent, f"agent-{agent}"
        conf = zenoh.Config()
        for key, value in (("mode", "peer"), ("connect/endpoints", [connect]), ("listen/endpoints", ["tcp/127.0.0.1:0"]),
                           ("scouting/multicast/enabled", False), ("transport/link/tx/lease", 30000)):
            conf.insert_json5(key, json.dumps(value))
        self.session = zenoh.open(conf)
        self.inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self.cfg = self._config(timeout_s)
        self._plan(self.cfg)
        for prefix in (f"{self.root}/meas", f"{self.root}/to/{self.name}"):
            self.session.declare_subscriber(f"{prefix}/**", self._put)
        qos = {"congestion_control": zenoh.CongestionControl.BLOCK, "reliability": zenoh.Reliability.RELIABLE,
               "express": True}
        self.sp = self.session.declare_publisher(f"{self.root}/to/plant/sp/{agent}", **qos)
        self.out = [self.session.declare_publisher(f"{self.root}/to/agent-{r}/state/{agent}", **qos)
                    for r in self.cfg["receivers"]]
        self.tel = self.session.declare_publisher(f"{self.root}/to/recorder/agent/{agent}", **qos)
        self.proc = self.session.declare_publisher(f"{self.root}/to/recorder/process/{self.name}", **qos)
        deadline = time.monotonic() + timeout_s
        while not all(p.matching_status.matching for p in (self.sp, *self.out, self.tel, self.proc)):
            if time.monotonic() > deadline:
                raise Refused(f"nobody subscribed within {timeout_s:g} s: are the plant and the other agents up?")
            time.sleep(0.01)
        self.token = self.session.liveliness().declare_token(f"{self.root}/alive/{self.name}")

    def _put(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        self.inbox.put((key[len(self.root) + 1:], sample.payload.to_bytes()))

    def _config(self, timeout_s: float) -> dict:
        """Ask the coordinator for this agent's configuration (docs/reference/wire.md, Joining: step 2)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for reply in self.session.get(f"{self.root}/config/{self.name}", timeout=1.0):
                if reply.ok is not None:
                    kind, fields = decode(reply.ok.payload.to_bytes())
                    if kind == "cfg" and fields[0] == self.name:
                        return fields[1]
                elif reply.err is not None:
                    raise Refused(reply.err.payload.to_bytes().decode(errors="replace"))
            time.sleep(0.05)
        raise Refused(f"no configuration within {timeout_s:g} s: is the coordinator of this run up?")

    def _plan(self, cfg: dict) -> None:
        """What this example follows of the configuration; Refused for what it does not carry."""
        ctrl, ch = cfg["controller"], cfg["channel"]
        law = ctrl["law"]
        for bad, why in ((cfg["grid"], "a grid run (this agent has no tracker)"),
                         (cfg["clock"] != "lockstep", "a real-time run (this example follows lockstep)"),
                         (bool(cfg["faults"]) or cfg["start_k"], "scripted faults"),
                         (ctrl["pinned"], "the leader's part (run it as a follower)"),
                         (law["name"] != "paper", f"law {law['name']!r} (this example implements the paper's)"),
                         (ch["loss_probability"] > 0.0 or ch["noise"] > 0.0, "packet loss or weight noise")):
            if bad:
                raise Refused(f"{self.name}: this example cannot follow {why}")
        p = law["params"]
        self.k1, self.k2 = p["gain"]
        self.rho0, self.dt, self.k_act = float(p["rho0"]), float(ctrl["dt"]), int(ctrl["k_activation"])
        sub = float(p["substep_s"])
        self.nsub = 1 if sub <= 0.0 or self.dt <= sub else math.ceil(self.dt / sub - 1e-9)
        ids, edges = ch["ids"], ch["edges"]
        sender = [e[0] for e in edges] + [e[1] for e in edges]  # directed links: i → j, then j → i (docs/reference/wire.md)
        receiver = [e[1] for e in edges] + [e[0] for e in edges]
        me = ids.index(self.id)
        self.links = [lk for lk in range(len(sender)) if receiver[lk] == me]  # increasing link = sender index
        self.pos = {ids[sender[lk]]: p for p, lk in enumerate(self.links)}
        self.delay = [ch["delay_steps"][lk] for lk in self.links]
        self.c, self.hold = int(ch["comm_period"]), ch["hold_steps"]
        self.channel = ch
        m = len(self.links)
        self.pending: list[dict[int, list[float]]] = [{} for _ in range(m)]
        self.x = [[0.0, 0.0] for _ in range(m)]
        self.sent_step, self.arrived = [-1] * m, [-1] * m
        self.up = [True] * m
        self.count = {"sent": 0, "delivered": 0, "dropped_loss": 0, "dropped_down": 0, "late": 0}
        self.horizon, self.changes, self.link_plan = 0, [], False

    # -- messages ------------------------------------------------------------------------------------------

    def _file(self, key: str, raw: bytes) -> tuple[str, list] | None:
        """Take one message; the plant's of this step (Tick or Stop) is returned, everything else is filed here."""
        kind, f = decode(raw)
        if key.startswith("meas"):
            if kind == "hello":
                self.sp.put(encode("ready", self.id))
            elif kind in ("tick", "stop"):
                return kind, f
        elif key.endswith("/links"):
            if kind == "lp":
                if f[0] != self.channel:
                    raise Refused("the topology controller's link plan is not this run's channel")
                self.link_plan = True
            elif kind == "lk":
                horizon, changes = f
                self.changes += [tuple(c) for c in changes if c[1] in self.links]
                self.changes.sort(key=lambda c: c[0])
                self.horizon = horizon
        elif "/state/" in key and kind == "st":
            agent, k, x1, x2, _ = f
            if agent in self.pos and k not in self.pending[self.pos[agent]]:
                self.pending[self.pos[agent]][k] = [float(x1), float(x2)]
        return None

    def _next(self, timeout_s: float = 60.0) -> tuple[str, list] | None:
        key, raw = self.inbox.get(timeout=timeout_s)
        return self._file(key, raw)

    def _awaited(self, k: int) -> bool:
        """Whether a neighbour's state due at k (sent at s = k − delay, a communication step) is not in yet."""
        return any(k - d >= 0 and (k - d) % self.c == 0 and (k - d) not in self.pending[p]
                   for p, d in enumerate(self.delay)) or self.horizon <= k

    # -- the channel and the law, as voltswarm's (topology/channel.py Receiver, agents/laws.py PaperLaw) ------

    def _receive(self, k: int) -> tuple[list[list[float]], list[float]]:
        while self.changes and self.changes[0][0] <= k:
            _, link, up = self.changes.pop(0)
            self.up[self.links.index(link)] = bool(up)
        for p, pend in enumerate(self.pending):
            for s in sorted(s for s in pend if s <= k - self.delay[p]):
                xs = pend.pop(s)
                self.count["sent"] += 1
                if s + self.delay[p] < k:
                    self.count["late"] += 1
                if not self.up[p]:
                    self.count["dropped_down"] += 1
                    continue
                self.count["delivered"] += 1
                if s > self.sent_step[p]:
                    self.x[p], self.sent_step[p], self.arrived[p] = xs, s, k
        w = [1.0 if u and a >= 0 and (self.hold is None or k - a <= self.hold) else 0.0
             for u, a in zip(self.up, self.arrived, strict=True)]
        return self.x, w

    def _law(self, st: tuple[float, float, float, float], k: int, samples: list[list[float]], weights: list[float]
             ) -> tuple[float, float, float, float]:
        x1, x2, rho, u = st
        if k < self.k_act:
            return st
        n1 = n2 = s = 0.0
        for w, (y1, y2) in zip(weights, samples, strict=True):
            n1 += w * (x1 - y1)
            n2 += w * (x2 - y2)
            s += w
        p1, p2, k1, k2 = 0.0 * (x1 - 0.0), 0.0 * (x2 - 0.0), self.k1, self.k2  # a follower: ι = 0, x_r = 0
        n = self.nsub
        if n == 1:
            dt = self.dt
            v = (n1 + p1) * k1 + (n2 + p2) * k2
            u = -rho * v
            return x1 + dt * x2 + 0.5 * dt * dt * u, x2 + dt * u, rho + dt * v * v, u
        h, z1, z2, a1, a2, u_sum = self.dt / n, n1 + p1, n2 + p2, x1, x2, 0.0
        for _ in range(n):
            v = (z1 + s * (x1 - a1) + 0.0) * k1 + (z2 + s * (x2 - a2) + 0.0) * k2
            u = -rho * v
            x1, x2, rho = x1 + h * x2 + 0.5 * h * h * u, x2 + h * u, rho + h * v * v
            u_sum = u_sum + u
        return x1, x2, rho, u_sum / n

    # -- the run --------------------------------------------------------------------------------------------

    def run(self) -> None:
        cfg, k, st = self.cfg, 0, None
        every, batch = cfg["trace_every"], cfg["trace_batch"]
        self.rows: list[tuple[float, ...]] = []
        self.t0 = (time.process_time(), time.monotonic())
        while True:
            got = self._next()
            if got is None:
                continue
            kind, f = got
            if kind == "stop":
                return self._finish(f[0], st)
            if f[0] != k:
                continue  # another step's (this example does not follow pauses)
            if st is None:
                st = (0.0, 0.0, self.rho0, 0.0)
                if k % self.c == 0:
                    self._send(k, st)
            while self._awaited(k) or not self.link_plan:
                self._next()
            samples, weights = self._receive(k)
            new = self._law(st, k, samples, weights)
            bad = not (-DIVERGED <= new[0] <= DIVERGED and -DIVERGED <= new[1] <= DIVERGED)
            self.sp.put(encode("sp", self.id, k, 0.0, bad, time.time_ns()))
            if (k + 1) % self.c == 0:
                self._send(k + 1, new)
            if k % every == 0:
                self.rows.append((k, *st, 0.0, 0.0))  # (k, x1, x2, ρ, u, V_n, x1_ref) at the start of step k
                if len(self.rows) >= batch:
                    self._flush(False)
            st, k = new, k + 1

    def _flush(self, final: bool) -> None:
        """The trace rows so far, as one `AgentTelemetry` (no latency figures: empty lists)."""
        if self.rows:
            cols = [list(c) for c in zip(*self.rows, strict=True)]
            self.tel.put(encode("at", self.id, cols[0], *cols[1:], final, [], []))
            self.rows = []

    def _finish(self, k_done: int, st: tuple[float, float, float, float] | None) -> None:
        """The plant's stop at k_done: its ProcessReport, its last row (final), its AgentReport; then the bye."""
        cpu0, wall0 = self.t0
        rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        self.proc.put(encode("pr", self.name, time.process_time() - cpu0, time.monotonic() - wall0, rss_mib, {},
                             {self.id: 0}, {}, {}))
        if st is not None:
            self.rows.append((k_done, *st, 0.0, 0.0))
        self._flush(True)
        c = self.count
        self.tel.put(encode("ar", self.id, c["sent"], c["delivered"], c["dropped_loss"], c["dropped_down"], c["late"],
                            {}))
        self._linger()

    def _send(self, k: int, st: tuple[float, float, float, float]) -> None:
        data = encode("st", self.id, k, st[0], st[1], time.time_ns())
        for p in self.out:
            p.put(data)

    def _linger(self) -> None:
        """Wait (at most 10 s) for the coordinator's bye, so that the last reports are not lost with the session."""
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                key, raw = self.inbox.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                return
            if key.endswith("/ctl") and decode(raw)[0] == "bye":
                return


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--id", required=True, help="the agent's id in the scenario")
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", required=True, metavar="tcp/HOST:PORT", help="the coordinator's endpoint")
    p.add_argument("--timeout", type=float, default=60.0, metavar="S")
    args = p.parse_args()
    try:
        agent = Agent(args.run_id, args.id, args.connect, args.timeout)
        try:
            agent.run()
        finally:
            agent.session.close()
    except Refused as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
