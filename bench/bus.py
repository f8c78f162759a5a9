"""Round trip through voltswarm's bus next to raw zenoh-python, measured side by side in the same call.

    voltswarm bench bus [--rounds 5] [--trips 2000] [--json]

Two processes bounce one message back and forth: the bench publishes, the other process answers at
once, the bench waits for the answer. Ours: `voltswarm.runtime.bus` (a `Mailbox` receive, a publisher of the
lockstep topic) with the agents' state message encoded and validated by `voltswarm.runtime.wire` on both
ends. Raw: zenoh-python with the same session settings, a FIFO subscriber and msgpack (`bench.bare`).
Then each floods the other end with FLOOD messages one way (the other end decodes and counts them and
answers once at the end): messages per second. The rounds alternate between the two, so that the
machine's drifts hit both alike; reported are the median and 99th percentile round trip over all
trips and the ratio of the medians (ours / raw), and the median throughput of the rounds with its
ratio (ours / raw).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from typing import Any

from voltswarm.runtime import wire

ROOT = "voltswarm/bench-bus"
FLOOD = 20000  # messages per throughput round


def echo(port: int) -> None:
    """Answer every state on <ROOT>/to/echo with the same state on <ROOT>/to/pinger, until Stop."""
    from voltswarm.runtime.bus import Bus, BusConfig, Topic

    with Bus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",))) as bus:
        box = bus.mailbox(f"{ROOT}/to/echo")
        pong = bus.publisher(f"{ROOT}/to/pinger/state/echo", Topic.LOCKSTEP)
        if bus.wait_matched([pong], 60.0):
            raise SystemExit("bench bus: the pinger did not connect within 60 s")
        pong.put(wire.encode(wire.Bye()))
        counting, count = False, 0
        while True:
            _, raw = box.recv()
            m, _ = wire.decode(raw, (wire.State, wire.Go, wire.Bye, wire.Stop), sender="pinger")
            if isinstance(m, wire.State):
                if counting:
                    count += 1
                else:
                    pong.put(wire.encode(wire.State("echo", m.k, m.x1, m.x2)))
            elif isinstance(m, wire.Go):  # count the states that follow, without answering, until Bye
                counting, count = True, 0
            elif isinstance(m, wire.Bye):
                counting = False
                pong.put(wire.encode(wire.Stop(count, "end")))
            else:
                break


class Pinger:
    """The measuring end of a round trip through the bus (its echo runs in a child process). Close it."""

    def __init__(self, port: int) -> None:
        from voltswarm.runtime.bus import Bus, BusConfig, Topic  # zenoh loads when the bench runs, not with the CLI

        self.bus = Bus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",)))
        self.box = self.bus.mailbox(f"{ROOT}/to/pinger")
        self.ping = self.bus.publisher(f"{ROOT}/to/echo/state/pinger", Topic.LOCKSTEP)
        self.kid = subprocess.Popen([sys.executable, "-m", "voltswarm.bench.bus", "echo", "--port", str(port)])
        if self.bus.wait_matched([self.ping], 60.0):
            raise SystemExit("bench bus: the echo process did not connect within 60 s")
        self.box.recv()  # the echo's publisher is matched too

    def round_trips(self, n: int) -> list[float]:
        """n round trips, in µs each."""
        out = []
        for k in range(n):
            t = time.perf_counter()
            self.ping.put(wire.encode(wire.State("pinger", k, 0.1, 0.0)))
            _, raw = self.box.recv()
            st, why = wire.decode(raw, wire.State, sender="echo")
            out.append((time.perf_counter() - t) * 1e6)
            if st is None or st.k != k:
                raise RuntimeError(f"bench bus: round trip {k} came back wrong ({why or st})")
        return out

    def throughput(self, n: int) -> float:
        """States per second: n states one way (encoded here, decoded and validated there), until counted."""
        self.ping.put(wire.encode(wire.Go()))
        t = time.perf_counter()
        for k in range(n):
            self.ping.put(wire.encode(wire.State("pinger", k, 0.1, 0.0)))
        self.ping.put(wire.encode(wire.Bye()))
        _, raw = self.box.recv()
        rate = n / (time.perf_counter() - t)
        m, why = wire.decode(raw, wire.Stop)
        if m is None or m.k != n:
            raise RuntimeError(f"bench bus: {m.k if m else why} of {n} states arrived")
        return rate

    def close(self) -> None:
        self.ping.put(wire.encode(wire.Stop(0, "end")))
        try:
            self.kid.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.kid.kill()
            self.kid.wait()
        self.bus.close()


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def run(rounds: int = 5, trips: int = 2000) -> dict[str, Any]:
    from voltswarm.bench import bare
    from voltswarm.engines.swarm import free_port

    ours, raw = Pinger(free_port()), bare.Pinger(free_port())
    try:
        payload = wire.encode(wire.State("pinger", 0, 0.1, 0.0))
        ours.round_trips(200)  # warm-up
        raw.round_trips(payload, 200)
        a: list[float] = []
        b: list[float] = []
        ta: list[float] = []
        tb: list[float] = []
        for _ in range(rounds):
            a += ours.round_trips(trips)
            b += raw.round_trips(payload, trips)
            ta.append(ours.throughput(FLOOD))
            tb.append(raw.throughput(payload, FLOOD))
    finally:
        ours.close()
        raw.close()
    res: dict[str, Any] = {
        "rounds": rounds, "trips": trips, "ours_p50_us": statistics.median(a), "ours_p99_us": _pct(a, 0.99),
        "raw_p50_us": statistics.median(b), "raw_p99_us": _pct(b, 0.99), "flood": FLOOD,
        "ours_msgs_per_s": statistics.median(ta), "raw_msgs_per_s": statistics.median(tb)}
    res["ratio"] = res["ours_p50_us"] / res["raw_p50_us"]
    res["throughput_ratio"] = res["ours_msgs_per_s"] / res["raw_msgs_per_s"]
    return res


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench bus", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=5, help="alternating rounds of each (default 5)")
    p.add_argument("--trips", type=int, default=2000, help="round trips per round (default 2000)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    if args.rounds < 1 or args.trips < 1:
        print("error: --rounds and --trips must be ≥ 1", file=sys.stderr)
        return 2
    res = run(args.rounds, args.trips)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"bus round trip between two processes, {res['rounds']} × {res['trips']} trips each, alternating")
        print(f"  voltswarm bus + wire   p50 {res['ours_p50_us']:7.1f} µs   p99 {res['ours_p99_us']:7.1f} µs")
        print(f"  raw zenoh-python       p50 {res['raw_p50_us']:7.1f} µs   p99 {res['raw_p99_us']:7.1f} µs")
        print(f"  ratio {res['ratio']:.2f} (ours / raw, medians)")
        print(f"throughput one way, {res['flood']} messages per round (median of the rounds)")
        print(f"  voltswarm bus + wire   {res['ours_msgs_per_s']:9.0f} msg/s")
        print(f"  raw zenoh-python       {res['raw_msgs_per_s']:9.0f} msg/s")
        print(f"  ratio {res['throughput_ratio']:.2f} (ours / raw)")
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["echo"]:
        echo(int(sys.argv[sys.argv.index("--port") + 1]))
        sys.exit(0)
    sys.exit(main())
