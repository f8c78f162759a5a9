"""Lockstep swarm speed next to the in-process engine and a bare exchange of the same shape, in the same call.

    voltswarm bench swarm [--scenario scenarios/paper-s2.toml] [--periods default,0.001] [--seconds 4]
                          [--agents 4,8,16] [--runs 3] [--secure] [--agent-loop thread|asyncio|asyncio-queue] [--json]

1. The grid scenario (default paper-s2: the CIGRE MV feeder with four IIDG agents) at each control period of
   --periods (`default`: the scenario's own, 10 ms on the grid): the swarm engine in lockstep (a plant server, a
   topology controller and one process per agent on this host), the in-process engine, and the bare exchange
   (`bench.bare`: the same messages per step on raw zenoh-python, no work) with as many agents and the same
   communication period.
2. Double integrators on a ring of N agents (one leader, a unit step, 1 ms control period, states
   every 10 ms), for each N of --agents: the swarm and the bare exchange of the same shape.

Speeds are real-time factors (simulated s / wall s) of the steps after the start; the swarm's start
(processes, sessions, handshake, the plant's settling) is reported separately. Each line is the median
of --runs rounds, and within a round the variants run one after the other, so that the machine's
drifts hit all alike. The ratio swarm / bare is what voltswarm's shells, controller, plant model,
validation and telemetry cost on top of the messages. --secure: the grid scenario also on the swarm with
`--secure` (mutual TLS, access control), in the same rounds; the ratio secure / swarm is what they cost.
Each run's agent CPU per step (µs, the mean over its agents; for the swarm from each agent's CPU share
over the run after the start) is reported next to its speed, and so is the share of the machine's CPU time the
hypervisor gave to others during it (steal, `voltswarm.runtime.machine`): a round that loses CPU so is slower for both.
--agent-loop: how the bare exchange's agents wait for their messages (`bench.bare`), to price a receive style on
the same exchange.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from voltswarm import scenarios as shipped_scenarios
from voltswarm.bench.bare import AGENT_LOOPS
from voltswarm.commands.run import rt_priority_argument, scheduling_of
from voltswarm.runtime import machine
from voltswarm.runtime.rtsched import NORMAL, Scheduling

DI_DT = 1e-3
DI_COMM_EVERY = 10
REPO_SCENARIOS = shipped_scenarios.DIR  # the shipped scenarios (package data)


def di_scenario(n: int, seconds: float, folder: Path, dt: float = DI_DT, comm_every: int = DI_COMM_EVERY) -> Path:
    """A scenario file of double integrators on a ring of n (agent 1 pinned, a unit step at 0.1 s)."""
    path = folder / f"bench-di-ring-{n}.toml"
    path.write_text(f"""[scenario]
name = "bench-di-ring-{n}"
description = "bench swarm: double integrators on a ring of {n}, agent 1 pinned, a unit step at 0.1 s"
duration_s = {seconds}

[plant]
model = "double-integrator"
n_agents = {n}
leaders = ["1"]

[plant.reference]
kind = "step"
t_s = 0.1
value = 1.0

[controller]
control_period_s = {dt}
comm_period_s = {dt * comm_every}

[network]
graph = "ring"
""")
    return path


def _engine_rtf(path: Path, seconds: float, engine: str, scheduling: Scheduling, secure: bool = False,
                dt: float | None = None) -> tuple[float, float, float, float]:
    """(rtf after the start, start in s, agent CPU per step in µs: 0 in process, the host's steal in %: NaN in
    process or where not known) of one run (secure: the swarm with --secure; dt: at this control period, None: the
    scenario's own)."""
    from voltswarm.engines import ENGINES, RunControl, swarm
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(path, [f"scenario.duration_s={seconds}", "expect=[]",  # speed only: any duration will do
                            *([f"controller.control_period_s={dt!r}"] if dt is not None else [])])
    s = (swarm.run(plan, [], RunControl(), "lockstep", secure=secure, scheduling=scheduling) if engine == "swarm"
         else ENGINES[engine].run(plan, [], RunControl(), "lockstep"))
    if s.stop != "end":
        raise RuntimeError(f"bench swarm: the {engine} run of {path.name} stopped early ({s.stop}: {s.error})")
    cpu, steal = 0.0, math.nan
    if s.timing is not None and s.timing.steal_pct is not None:
        steal = s.timing.steal_pct
    if s.timing is not None and s.timing.steps:
        shares = [v for c, v in s.timing.cpu_share.items() if c.startswith("agent")]
        cpu = statistics.fmean(shares) * (s.wall_s - s.startup_s) / s.timing.steps * 1e6 if shares else 0.0
    return s.sim_s / (s.wall_s - s.startup_s), s.startup_s, cpu, steal


def bare_priority(scheduling: Scheduling) -> list[str]:
    """The bare exchange's --rt-priority: its agents at the swarm's agents' priority, its plant one above."""
    return ["--rt-priority", str(scheduling.base)] if scheduling.base is not None else []


def _bare_rtf(n: int, steps: int, comm_every: int, dt: float, scheduling: Scheduling, agent_loop: str = "thread"
              ) -> tuple[float, float, float]:
    """(rtf, agent CPU per step in µs, the host's steal in %: NaN where not known) of one bare exchange."""
    from voltswarm.engines.swarm import free_port

    t0 = machine.cpu_ticks()
    out = subprocess.run([sys.executable, "-m", "voltswarm.bench.bare", "plant", "--agents", str(n), "--steps",
                          str(steps), "--comm-every", str(comm_every), "--port", str(free_port()),
                          "--agent-loop", agent_loop, *bare_priority(scheduling)],
                         capture_output=True, text=True, timeout=600, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    steal = machine.steal_pct(t0, machine.cpu_ticks())
    return float(r["steps_per_s"]) * dt, float(r["agent_cpu_us_per_step"]), math.nan if steal is None else steal


def run(scenario: Path, seconds: float = 4.0, agents: tuple[int, ...] = (4, 8, 16), runs: int = 3,
        di_seconds: float = 2.0, secure: bool = False, scheduling: Scheduling = NORMAL, agent_loop: str = "thread",
        periods: tuple[float | None, ...] = (None, 1e-3)) -> dict[str, Any]:
    from voltswarm.scenario.plan import load_plan

    shapes = []
    for dt in periods:
        plan = load_plan(scenario, [f"scenario.duration_s={seconds}", "expect=[]",
                                    *([f"controller.control_period_s={dt!r}"] if dt is not None else [])])
        shapes.append((dt, len(plan.ids), plan.dt, plan.channel.comm_period))
    grid_keys = ("swarm", "start", "inprocess", "bare", "swarm_cpu_us", "bare_cpu_us", "swarm_steal", "bare_steal",
                 *(("secure", "secure_start") if secure else ()))
    grids: list[dict[str, list[float]]] = [{k: [] for k in grid_keys} for _ in shapes]
    rows: dict[str, dict[str, list[float]]] = {}
    for a in agents:
        rows[f"di-{a}"] = {"swarm": [], "start": [], "bare": [], "swarm_cpu_us": [], "bare_cpu_us": [], "swarm_steal": [],
                           "bare_steal": []}
    with tempfile.TemporaryDirectory(prefix="voltswarm-bench-") as tmp:
        di = {a: di_scenario(a, di_seconds, Path(tmp)) for a in agents}
        for _ in range(runs):
            for (dt, n, step, comm), g in zip(shapes, grids, strict=True):
                rtf, start, cpu, steal = _engine_rtf(scenario, seconds, "swarm", scheduling, dt=dt)
                g["swarm"].append(rtf)
                g["start"].append(start)
                g["swarm_cpu_us"].append(cpu)
                g["swarm_steal"].append(steal)
                g["inprocess"].append(_engine_rtf(scenario, seconds, "inprocess", scheduling, dt=dt)[0])
                if secure:
                    rtf, start, _, _ = _engine_rtf(scenario, seconds, "swarm", scheduling, secure=True, dt=dt)
                    g["secure"].append(rtf)
                    g["secure_start"].append(start)
                rtf, cpu, steal = _bare_rtf(n, round(seconds / step), comm, step, scheduling, agent_loop)
                g["bare"].append(rtf)
                g["bare_cpu_us"].append(cpu)
                g["bare_steal"].append(steal)
            for a, path in di.items():
                r = rows[f"di-{a}"]
                rtf, start, cpu, steal = _engine_rtf(path, di_seconds, "swarm", scheduling)
                r["swarm"].append(rtf)
                r["start"].append(start)
                r["swarm_cpu_us"].append(cpu)
                r["swarm_steal"].append(steal)
                rtf, cpu, steal = _bare_rtf(a, round(di_seconds / DI_DT), DI_COMM_EVERY, DI_DT, scheduling, agent_loop)
                r["bare"].append(rtf)
                r["bare_cpu_us"].append(cpu)
                r["bare_steal"].append(steal)
    res: dict[str, Any] = {"scenario": str(scenario), "seconds": seconds, "runs": runs, "di_seconds": di_seconds,
                           "scheduling": scheduling.describe(), "bare_agent_loop": agent_loop, "grid": []}
    for (_, n, step, comm), g in zip(shapes, grids, strict=True):
        res["grid"].append({"agents": n, "dt_s": step, "comm_every": comm, **_medians(g)})
    for name, r in rows.items():
        res[name] = _medians(r)
    return res


def _medians(r: dict[str, list[float]]) -> dict[str, Any]:
    med: dict[str, Any] = {k: statistics.median(v) for k, v in r.items()}
    med["swarm_over_bare"] = med["swarm"] / med["bare"]
    if "secure" in med:
        med["secure_over_swarm"] = med["secure"] / med["swarm"]
    return {**med, "runs": r}


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench swarm", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", type=Path, default=REPO_SCENARIOS / "paper-s2.toml",
                   help="the grid scenario: a .toml file or a shipped scenario's name (default paper-s2)")
    p.add_argument("--periods", default="default,0.001",
                   help="control periods (s) of the grid scenario's runs; default: the scenario's own (default,0.001)")
    p.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per grid run (default 4)")
    p.add_argument("--agents", default="4,8,16", help="ring sizes of the double-integrator runs (default 4,8,16)")
    p.add_argument("--di-seconds", type=float, default=2.0, help="simulated seconds per double-integrator run (default 2)")
    p.add_argument("--runs", type=int, default=3, help="rounds; the median is reported (default 3)")
    p.add_argument("--secure", action="store_true", help="the grid scenario also with --secure, in the same rounds")
    p.add_argument("--agent-loop", choices=AGENT_LOOPS, default="thread",
                   help="how the bare exchange's agents wait for their messages (default thread; bench.bare)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    rt_priority_argument(p, "the swarm and the bare exchange alike: ")
    return p


def ring_sizes(text: str) -> tuple[int, ...]:
    """The ring sizes of an --agents option like 4,8,16 (empty if it is not a list of integers)."""
    try:
        return tuple(int(a) for a in text.split(",") if a.strip())
    except ValueError:
        return ()


def periods_of(text: str) -> tuple[float | None, ...]:
    """The periods of a --periods option like default,0.001 (None: the scenario's own); ValueError if one is not a
    positive number of seconds."""
    out: list[float | None] = []
    for part in (x.strip() for x in text.split(",") if x.strip()):
        if part == "default":
            out.append(None)
            continue
        v = float(part)
        if not 0 < v < 10:
            raise ValueError(part)
        out.append(v)
    if not out:
        raise ValueError(text)
    return tuple(out)


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    agents = ring_sizes(args.agents)
    if not agents or min(agents) < 2 or args.runs < 1 or not args.seconds > 0 or not args.di_seconds > 0:
        print("error: --agents takes ring sizes ≥ 2 like 4,8,16; --runs ≥ 1; --seconds and --di-seconds > 0",
              file=sys.stderr)
        return 2
    if not args.scenario.is_file():
        print(f"error: --scenario {args.scenario}: no such file or shipped scenario (give a grid scenario file, or a "
              "name `voltswarm scenarios` lists)", file=sys.stderr)
        return 2
    try:
        periods = periods_of(args.periods)
    except ValueError as exc:
        print(f"error: --periods takes periods in seconds like default,0.001; got {exc}", file=sys.stderr)
        return 2
    scheduling = scheduling_of(args, realtime=False)
    res = run(args.scenario, args.seconds, agents, args.runs, args.di_seconds, args.secure, scheduling, args.agent_loop,
              periods)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"lockstep swarm on this host, medians of {res['runs']} rounds; rtf = simulated s / wall s after the start;\n"
          f"scheduling: {res['scheduling']}; the bare agents' loop: {res['bare_agent_loop']}")
    for g in res["grid"]:
        print(f"{Path(res['scenario']).stem}: {g['agents']} agents, dt {g['dt_s'] * 1e3:g} ms, states every "
              f"{g['comm_every']} steps")
        print(f"  swarm       rtf {g['swarm']:6.2f}   agent CPU {g['swarm_cpu_us']:5.0f} µs/step   (start {g['start']:.1f} "
              f"s)   steal {_pct(g['swarm_steal'])}")
        if "secure" in g:
            print(f"  secure      rtf {g['secure']:6.2f}   (start {g['secure_start']:.1f} s)   secure / swarm "
                  f"{g['secure_over_swarm']:.2f}")
        print(f"  in-process  rtf {g['inprocess']:6.2f}")
        print(f"  bare        rtf {g['bare']:6.2f}   agent CPU {g['bare_cpu_us']:5.0f} µs/step   swarm / bare "
              f"{g['swarm_over_bare']:.2f}   steal {_pct(g['bare_steal'])}")
    for a in agents:
        r = res[f"di-{a}"]
        print(f"double integrators, ring of {a:>2}, dt 1 ms: swarm rtf {r['swarm']:6.2f} (start {r['start']:.1f} s, agent "
              f"CPU {r['swarm_cpu_us']:.0f} µs/step)   bare rtf {r['bare']:6.2f} (agent CPU {r['bare_cpu_us']:.0f} µs/step)"
              f"   swarm / bare {r['swarm_over_bare']:.2f}   steal {_pct(r['swarm_steal'])} / {_pct(r['bare_steal'])}")
    return 0


def _pct(steal: float) -> str:
    """The host's share of the CPU time (%, `voltswarm.runtime.machine`), '?' where it is not known."""
    return "?" if math.isnan(steal) else f"{steal:.0f} %"


if __name__ == "__main__":
    sys.exit(main())
