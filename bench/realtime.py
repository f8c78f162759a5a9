"""Real-time swarm: deadline misses and latencies next to raw zenoh-python processes doing the same exchange.

    voltswarm bench realtime [--seconds 4] [--agents 16,32,64] [--runs 1] [--secure]
                             [--agent-loop thread|asyncio|asyncio-queue] [--json]

1. The grid: paper-s2 (the CIGRE MV feeder, four IIDG agents) at its 1 ms control period, on the swarm
   in real time (a plant server, a topology controller and one process per agent on this host).
2. Double integrators on a ring of N agents at a 10 ms control period, states every step, for each N
   of --agents.

Next to each, in the same round, the bare exchange in real time (`bench.bare --period-s`): a plant and N
agent processes on raw zenoh-python with the same transport settings, the plant publishing one
measurement message per period on the wall clock and counting the answers that are not in before the
next period begins (the swarm's deadline), the agents answering at once and sending their states to
their two ring neighbours at the communication period, without waiting for them. No controller, no
plant model, no validation, no telemetry. Reported: deadline misses (% of agent-steps), the set point
latency agent → plant (median and p99, µs), and for the swarm the largest peak memory of one process
and the processes' total CPU. Each line is the median of --runs rounds. --secure: paper-s2 also with
`--secure` (mutual TLS and access control, a throwaway set of certificates), in the same rounds.
The bare exchange also reports its agents' CPU per step; --agent-loop: how its agents wait for their
messages (`bench.bare`), to price a receive style on the same exchange.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from voltswarm.bench.bare import AGENT_LOOPS
from voltswarm.bench.swarm import REPO_SCENARIOS, bare_priority, di_scenario, ring_sizes
from voltswarm.commands.run import rt_priority_argument, scheduling_of
from voltswarm.runtime.rtsched import NORMAL, Scheduling

DI_DT = 10e-3


def _swarm(path: Path, seconds: float, scheduling: Scheduling, secure: bool = False) -> dict[str, Any]:
    from voltswarm.engines import RunControl, swarm
    from voltswarm.errors import RunError
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(path, [f"scenario.duration_s={seconds}", "expect=[]"])
    try:
        s = swarm.run(plan, [], RunControl(), "realtime", secure=secure, scheduling=scheduling)
    except RunError as exc:  # reported: how far a swarm this size gets is what is asked
        return {"failed": 1.0, "error": str(exc)}
    if s.timing is None:
        return {"failed": 1.0, "error": f"stopped early ({s.stop}: {s.error})"}
    t = s.timing
    return {"miss_pct": t.deadline_miss_pct, "sp_p50_us": t.latency_us["sp"].median_us or 0.0,
            "sp_p99_us": t.latency_us["sp"].p99_us or 0.0, "meas_p99_us": t.latency_us["meas"].p99_us or 0.0,
            "rss_mib_max": max(t.memory_mib.values()), "cpu_cores": sum(t.cpu_share.values()),
            "start_s": s.startup_s, "failed": 0.0}


def bare(n: int, seconds: float, dt: float, comm_every: int, scheduling: Scheduling, agent_loop: str = "thread"
         ) -> dict[str, float]:
    """The bare exchange of n agents at period dt for `seconds` in real time: its deadline misses (%), set-point
    latencies (µs) and agents' CPU per step, as `bench.bare` reports them (its numbers only)."""
    from voltswarm.engines.swarm import free_port

    out = subprocess.run([sys.executable, "-m", "voltswarm.bench.bare", "plant", "--agents", str(n), "--steps",
                          str(round(seconds / dt)), "--comm-every", str(comm_every), "--port", str(free_port()),
                          "--period-s", repr(dt), "--agent-loop", agent_loop, *bare_priority(scheduling)],
                         capture_output=True, text=True, timeout=900, check=True)
    r: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return {k: float(v) for k, v in r.items() if isinstance(v, int | float)}


def run(seconds: float = 4.0, agents: tuple[int, ...] = (16, 32, 64), runs: int = 1, secure: bool = False,
        scheduling: Scheduling = NORMAL, agent_loop: str = "thread") -> dict[str, Any]:
    from voltswarm.scenario.plan import load_plan

    grid = REPO_SCENARIOS / "paper-s2.toml"
    plan = load_plan(grid)
    cases: dict[str, tuple[Path, int, float, int]] = {}
    rows: dict[str, dict[str, list[dict[str, Any]]]] = {}
    with tempfile.TemporaryDirectory(prefix="voltswarm-bench-") as tmp:
        cases["grid"] = (grid, len(plan.ids), plan.dt, plan.channel.comm_period)
        for a in agents:
            cases[f"di-{a}"] = (di_scenario(a, seconds, Path(tmp), DI_DT, 1), a, DI_DT, 1)
        for _ in range(runs):
            for name, (path, n, dt, comm) in cases.items():
                r = rows.setdefault(name, {"swarm": [], "bare": [], **({"secure": []} if secure else {})})
                r["swarm"].append(_swarm(path, seconds, scheduling))
                if secure and name == "grid":
                    r["secure"].append(_swarm(path, seconds, scheduling, secure=True))
                r["bare"].append(bare(n, seconds, dt, comm, scheduling, agent_loop))
    res: dict[str, Any] = {"seconds": seconds, "runs": runs, "scheduling": scheduling.describe(),
                           "bare_agent_loop": agent_loop}
    for name, r in rows.items():
        path, n, dt, comm = cases[name]
        res[name] = {"agents": n, "dt_s": dt, "comm_every": comm, "swarm": _median(r["swarm"]),
                     "bare": {k: statistics.median(x[k] for x in r["bare"]) for k in r["bare"][0]}, "rounds": r,
                     **({"secure": _median(r["secure"])} if r.get("secure") else {})}
    return res


def _median(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [x for x in rounds if not x["failed"]]
    return {k: statistics.median(x[k] for x in ok) for k in ok[0]} if ok else {"failed": 1.0}


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench realtime", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=4.0, help="wall-clock seconds per run (default 4)")
    p.add_argument("--agents", default="16,32,64", help="ring sizes of the double-integrator runs (default 16,32,64)")
    p.add_argument("--runs", type=int, default=1, help="rounds; the median is reported (default 1)")
    p.add_argument("--secure", action="store_true", help="paper-s2 also with --secure, in the same rounds")
    p.add_argument("--agent-loop", choices=AGENT_LOOPS, default="thread",
                   help="how the bare exchange's agents wait for their messages (default thread; bench.bare)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    rt_priority_argument(p, "the swarm and the bare exchange alike: ")
    return p


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    agents = ring_sizes(args.agents)
    if not agents or min(agents) < 3 or args.runs < 1 or not args.seconds > 0:
        print("error: --agents takes ring sizes ≥ 3 like 16,32,64; --runs ≥ 1; --seconds > 0", file=sys.stderr)
        return 2
    res = run(args.seconds, agents, args.runs, args.secure, scheduling_of(args, realtime=True), args.agent_loop)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"real time on this host, {res['seconds']:g} s per run, medians of {res['runs']} round(s); a deadline miss "
          "is a set point not at the plant before the next step begins;\nscheduling: " + res["scheduling"]
          + f"; the bare agents' loop: {res['bare_agent_loop']}")
    for name in ("grid", *(f"di-{a}" for a in agents)):
        r = res[name]
        what = "paper-s2, 4 grid agents" if name == "grid" else f"double integrators, ring of {r['agents']}"
        b = r["bare"]
        print(f"{what}, dt {r['dt_s'] * 1e3:g} ms:")
        for label, key in (("swarm ", "swarm"), ("secure", "secure")):
            sw = r.get(key)
            if sw is None:
                continue
            if sw["failed"]:
                errors = "; ".join(str(x.get("error")) for x in r["rounds"][key])
                print(f"  {label} did not complete: {errors[:300]}")
            else:
                print(f"  {label} misses {sw['miss_pct']:6.2f} %   set point p50 {sw['sp_p50_us']:7.0f} µs  p99 "
                      f"{sw['sp_p99_us']:7.0f} µs   CPU {sw['cpu_cores']:.2f} cores   largest process "
                      f"{sw['rss_mib_max']:.0f} MiB   (start {sw['start_s']:.1f} s)")
        print(f"  bare   misses {b['miss_pct']:6.2f} %   set point p50 {b['sp_p50_us']:7.0f} µs  p99 "
              f"{b['sp_p99_us']:7.0f} µs   agent CPU {b['agent_cpu_us_per_step']:.0f} µs/step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
