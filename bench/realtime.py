"""Real-time swarm: deadline misses, latencies and CPU next to raw zenoh-python processes doing the same exchange.

    voltswarm bench realtime [--scenario FILE] [--periods default,0.001] [--rings 16,24,32,48,64]
                             [--ring-periods 0.01,0.02] [--seconds 4] [--runs 1] [--secure]
                             [--agent-loop thread|asyncio|asyncio-queue] [--json]

1. A grid scenario (default paper-s2: the CIGRE MV feeder, four IIDG agents) at each control period of --periods
   (`default`: the scenario's own, 10 ms on the grid), on the swarm in real time (a plant server, a topology
   controller and one process per agent on this host).
2. Double integrators on rings of growing size (--rings), states every step, at each period of --ring-periods:
   the sizes are run in order until the swarm misses more than 1 % of its deadlines; reported: the largest ring
   held at ≤ 1 %, and the first one that was not.

Next to each, in the same round, the bare exchange in real time (`bench.bare --period-s`): a plant and N
agent processes on raw zenoh-python with the same transport settings, the plant publishing one
measurement message per period on the wall clock and counting the answers that are not in before the
next period begins (the swarm's deadline), the agents answering at once and sending their states to
their two ring neighbours at the communication period, without waiting for them. No controller, no
plant model, no validation, no telemetry. Reported: deadline misses (% of agent-steps), the set point
latency agent → plant (median and p99, µs), and the CPU of every process of the run over its steps (the
swarm's launcher, which holds the coordinator and the recorder, included), with the ratio swarm / bare; for
the swarm also the largest peak memory of one process, and for both the share of the machine's CPU time the
hypervisor gave to others meanwhile (steal, where known: `voltswarm.runtime.machine`). Each line is the median
of --runs rounds. --secure: the grid scenario also with `--secure` (mutual TLS and access control, a throwaway
set of certificates), in the same rounds. --agent-loop: how the bare exchange's agents wait for their messages
(`bench.bare`).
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
from voltswarm.bench.swarm import REPO_SCENARIOS, bare_priority, di_scenario, periods_of, ring_sizes
from voltswarm.commands.run import rt_priority_argument, scheduling_of
from voltswarm.runtime import machine
from voltswarm.runtime.rtsched import NORMAL, Scheduling

HELD_PCT = 1.0  # a ring is held when the swarm missed at most this share of its deadlines (%)


def _swarm(path: Path, seconds: float, scheduling: Scheduling, secure: bool = False, dt: float | None = None
           ) -> dict[str, Any]:
    from voltswarm.engines import RunControl, swarm
    from voltswarm.errors import RunError
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(path, [f"scenario.duration_s={seconds}", "expect=[]",
                            *([f"controller.control_period_s={dt!r}"] if dt is not None else [])])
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
            "start_s": s.startup_s, "failed": 0.0, **({"steal_pct": t.steal_pct} if t.steal_pct is not None else {})}


def bare(n: int, seconds: float, dt: float, comm_every: int, scheduling: Scheduling, agent_loop: str = "thread"
         ) -> dict[str, float]:
    """The bare exchange of n agents at period dt for `seconds` in real time: its deadline misses (%), set-point
    latencies (µs) and agents' CPU per step, as `bench.bare` reports them (its numbers only)."""
    from voltswarm.engines.swarm import free_port

    t0 = machine.cpu_ticks()
    out = subprocess.run([sys.executable, "-m", "voltswarm.bench.bare", "plant", "--agents", str(n), "--steps",
                          str(round(seconds / dt)), "--comm-every", str(comm_every), "--port", str(free_port()),
                          "--period-s", repr(dt), "--agent-loop", agent_loop, *bare_priority(scheduling)],
                         capture_output=True, text=True, timeout=900, check=True)
    r: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    steal = machine.steal_pct(t0, machine.cpu_ticks())
    return {**{k: float(v) for k, v in r.items() if isinstance(v, int | float)},
            **({"steal_pct": steal} if steal is not None else {})}


def _plan_shape(path: Path, dt: float | None) -> tuple[int, float, int]:
    """(agents, control period in s, communication period in steps) of a scenario at period dt (None: its own)."""
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(path, [f"controller.control_period_s={dt!r}"] if dt is not None else [])
    return len(plan.ids), plan.dt, plan.channel.comm_period


def run(scenario: Path, periods: tuple[float | None, ...] = (None, 1e-3), seconds: float = 4.0,
        rings: tuple[int, ...] = (16, 24, 32, 48, 64), ring_periods: tuple[float, ...] = (0.01, 0.02), runs: int = 1,
        secure: bool = False, scheduling: Scheduling = NORMAL, agent_loop: str = "thread") -> dict[str, Any]:
    res: dict[str, Any] = {"scenario": str(scenario), "seconds": seconds, "runs": runs,
                           "scheduling": scheduling.describe(), "bare_agent_loop": agent_loop, "grid": [], "rings": []}
    for dt in periods:
        n, step, comm = _plan_shape(scenario, dt)
        g: dict[str, list[Any]] = {"swarm": [], "bare": [], **({"secure": []} if secure else {})}
        for _ in range(runs):
            g["swarm"].append(_swarm(scenario, seconds, scheduling, dt=dt))
            if secure:
                g["secure"].append(_swarm(scenario, seconds, scheduling, secure=True, dt=dt))
            g["bare"].append(bare(n, seconds, step, comm, scheduling, agent_loop))
        res["grid"].append({"agents": n, "dt_s": step, "comm_every": comm, "rounds": g, "swarm": _median(g["swarm"]),
                            "bare": _median_bare(g["bare"]), **({"secure": _median(g["secure"])} if secure else {})})
    with tempfile.TemporaryDirectory(prefix="voltswarm-bench-") as tmp:
        for dt in ring_periods:
            sizes: list[dict[str, Any]] = []
            for a in rings:
                path = di_scenario(a, seconds, Path(tmp), dt, 1)
                r: dict[str, list[Any]] = {"swarm": [], "bare": []}
                for _ in range(runs):
                    r["swarm"].append(_swarm(path, seconds, scheduling))
                    r["bare"].append(bare(a, seconds, dt, 1, scheduling, agent_loop))
                row: dict[str, Any] = {"agents": a, "swarm": _median(r["swarm"]), "bare": _median_bare(r["bare"]),
                                       "rounds": r}
                sizes.append(row)
                if _held(row["swarm"]) is False:
                    break
            held = [x for x in sizes if _held(x["swarm"])]
            res["rings"].append({"dt_s": dt, "sizes": sizes, "largest_held": held[-1]["agents"] if held else None})
    return res


def _held(sw: dict[str, Any]) -> bool:
    return not sw["failed"] and sw["miss_pct"] <= HELD_PCT


def _median_bare(rounds: list[dict[str, float]]) -> dict[str, float]:
    return {k: statistics.median(x[k] for x in rounds) for k in rounds[0]}


def _median(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [x for x in rounds if not x["failed"]]
    return {k: statistics.median(x[k] for x in ok) for k in ok[0]} if ok else {"failed": 1.0}


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench realtime", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", type=Path, default=REPO_SCENARIOS / "paper-s2.toml",
                   help="the grid scenario: a .toml file or a shipped scenario's name (default paper-s2)")
    p.add_argument("--periods", default="default,0.001",
                   help="control periods (s) of the grid scenario's runs; default: the scenario's own (default,0.001)")
    p.add_argument("--rings", default="16,24,32,48,64",
                   help="ring sizes of the double-integrator runs, tried in order (default 16,24,32,48,64)")
    p.add_argument("--ring-periods", default="0.01,0.02", help="control periods (s) of the rings (default 0.01,0.02)")
    p.add_argument("--seconds", type=float, default=4.0, help="wall-clock seconds per run (default 4)")
    p.add_argument("--runs", type=int, default=1, help="rounds; the median is reported (default 1)")
    p.add_argument("--secure", action="store_true", help="the grid scenario also with --secure, in the same rounds")
    p.add_argument("--agent-loop", choices=AGENT_LOOPS, default="thread",
                   help="how the bare exchange's agents wait for their messages (default thread; bench.bare)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    rt_priority_argument(p, "the swarm and the bare exchange alike: ")
    return p


def _steal(x: dict[str, Any]) -> str:
    """The hypervisor's share of the CPU time during the run(s), where known (`voltswarm.runtime.machine`)."""
    return f"   steal {x['steal_pct']:.0f} %" if "steal_pct" in x else ""


def _ms(dt: float) -> str:
    return f"dt {dt * 1e3:g} ms"


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    rings = ring_sizes(args.rings)
    try:
        periods, ring_periods = periods_of(args.periods), periods_of(args.ring_periods)
    except ValueError as exc:
        print(f"error: --periods and --ring-periods take periods in seconds like default,0.001 or 0.01,0.02; got "
              f"{exc}", file=sys.stderr)
        return 2
    if not rings or min(rings) < 3 or args.runs < 1 or not args.seconds > 0 or None in ring_periods:
        print("error: --rings takes ring sizes ≥ 3 like 16,32,64; --ring-periods numbers; --runs ≥ 1; --seconds > 0",
              file=sys.stderr)
        return 2
    if not args.scenario.is_file():
        print(f"error: --scenario {args.scenario}: no such file or shipped scenario (give a grid scenario file, or a "
              "name `voltswarm scenarios` lists)", file=sys.stderr)
        return 2
    res = run(args.scenario, periods, args.seconds, rings, tuple(p for p in ring_periods if p is not None), args.runs,
              args.secure, scheduling_of(args, realtime=True), args.agent_loop)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"real time on this host, {res['seconds']:g} s per run, medians of {res['runs']} round(s); a deadline miss "
          "is a set point not at the plant before the next step begins; CPU: every process of the run over its "
          "steps;\nscheduling: " + res["scheduling"] + f"; the bare agents' loop: {res['bare_agent_loop']}")
    for r in res["grid"]:
        print(f"{Path(res['scenario']).stem}, {r['agents']} grid agents, {_ms(r['dt_s'])}, states every "
              f"{r['comm_every']} steps:")
        b = r["bare"]
        for label, key in (("swarm ", "swarm"), ("secure", "secure")):
            sw = r.get(key)
            if sw is None:
                continue
            if sw["failed"]:
                errors = "; ".join(str(x.get("error")) for x in r["rounds"][key])
                print(f"  {label} did not complete: {errors[:300]}")
            else:
                print(f"  {label} misses {sw['miss_pct']:6.2f} %   set point p50 {sw['sp_p50_us']:7.0f} µs  p99 "
                      f"{sw['sp_p99_us']:7.0f} µs   CPU {sw['cpu_cores']:.2f} cores ({sw['cpu_cores'] / b['cpu_cores']:.2f}"
                      f" × bare)   largest process {sw['rss_mib_max']:.0f} MiB   (start {sw['start_s']:.1f} s)"
                      + _steal(sw))
        print(f"  bare   misses {b['miss_pct']:6.2f} %   set point p50 {b['sp_p50_us']:7.0f} µs  p99 "
              f"{b['sp_p99_us']:7.0f} µs   CPU {b['cpu_cores']:.2f} cores   agent CPU {b['agent_cpu_us_per_step']:.0f} "
              "µs/step" + _steal(b))
    for ring in res["rings"]:
        held = ring["largest_held"]
        print(f"double integrators on a ring, {_ms(ring['dt_s'])}, states every step: largest ring held at "
              f"≤ {HELD_PCT:g} % misses: {held if held is not None else 'none of those tried'}")
        for x in ring["sizes"]:
            sw, b = x["swarm"], x["bare"]
            what = ("did not complete" if sw["failed"] else f"misses {sw['miss_pct']:6.2f} %   CPU {sw['cpu_cores']:.2f} "
                    f"cores   (start {sw['start_s']:.1f} s)")
            print(f"  ring of {x['agents']:>3}: swarm {what}   bare misses {b['miss_pct']:6.2f} %   CPU "
                  f"{b['cpu_cores']:.2f} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
