"""Where a lockstep step's CPU goes, thread by thread: the swarm next to the bare exchange, in the same call.

    voltswarm bench threads [--scenario scenarios/paper-s2.toml] [--period default] [--window 5] [--json]

Runs the grid scenario on the lockstep swarm (`voltswarm run … --engine swarm`, long enough to be sampled in
its steady steps), then the bare exchange of the same shape (`bench.bare`: as many agents, the same message
period), and over a window of each reads every thread of the run's processes from /proc (Linux only): its CPU
time (user and system) and its voluntary context switches (its waits that slept). They are given per control
step, by process (the plant server, each agent on average, the topology controller, the launcher with the
recorder) and by kind of thread: the interpreter's (the loop and whatever Python runs) and Zenoh's (its
receiving and sending threads). The steps per second of each run (the swarm's from its summary, after its
start; the bare exchange's from its own count) turn rates into per-step figures. What the swarm's interpreter
threads spend beyond the bare exchange's is voltswarm's Python on the step's path (validation, the link layer,
the controller, telemetry); what its Zenoh threads spend beyond theirs is the same messages on caches that the
Python has just used (docs/results/realtime.md).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from voltswarm.bench.swarm import REPO_SCENARIOS

SETTLE_S = 8.0  # s after the swarm's launch when its window begins: its start (processes, sessions) is over
BARE_SETTLE_S = 4.0
# Zenoh's runtime threads' names (docs/notes/implementation.md, The bus)
ZENOH_THREADS = ("rx-", "tx-", "app-", "acc-", "net-")
ROLES = ("plant", "agent", "topology", "launcher")


def _children(root: int) -> set[int]:
    """root and every process descended from it."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            parent[int(d)] = int(stat[stat.rindex(")") + 2:].split()[1])
    out, todo = {root}, [root]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p and c not in out]
        out.update(kids)
        todo.extend(kids)
    return out


def role_of(cmdline: str) -> str:
    """plant, agent, topology or launcher, from a process's command line (the bare exchange's too)."""
    words = cmdline.split()
    for r in ("plant", "agent", "topology"):
        if r in words:
            return r
    return "launcher"


def snapshot(pids: Iterable[int]) -> dict[tuple[int, int], tuple[str, bool, float, int]]:
    """Every thread of these processes: (pid, tid) → (role, is a Zenoh thread, CPU s, voluntary switches)."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for pid in pids:
        try:
            role = role_of(Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
                status = Path(f"/proc/{pid}/task/{tid}/status").read_text()
            except OSError:
                continue
            comm = stat[stat.index("(") + 1:stat.rindex(")")]
            f = stat[stat.rindex(")") + 2:].split()
            vcsw = int(status.split("\nvoluntary_ctxt_switches:")[1].split()[0])
            out[(pid, int(tid))] = (role, comm.startswith(ZENOH_THREADS), (int(f[11]) + int(f[12])) / tick, vcsw)
    return out


def per_step(a: dict[tuple[int, int], tuple[str, bool, float, int]],
             b: dict[tuple[int, int], tuple[str, bool, float, int]], steps: float) -> dict[str, dict[str, float]]:
    """CPU (µs) and voluntary switches per step between two snapshots, by role (agents: per agent) and thread kind."""
    sums: dict[str, dict[str, float]] = {}
    procs: dict[str, set[int]] = {}
    for key, (role, zenoh, cpu, vcsw) in b.items():
        if key not in a:
            continue
        d = sums.setdefault(role, {"python_us": 0.0, "zenoh_us": 0.0, "python_waits": 0.0, "zenoh_waits": 0.0})
        kind = "zenoh" if zenoh else "python"
        d[f"{kind}_us"] += (cpu - a[key][2]) * 1e6 / steps
        d[f"{kind}_waits"] += (vcsw - a[key][3]) / steps
        procs.setdefault(role, set()).add(key[0])
    return {r: {k: v / len(procs[r]) for k, v in d.items()} | {"processes": len(procs[r])} for r, d in sums.items()}


def _reap(proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> bytes:
    """Wait for a run started in its own session; SIGKILL its whole group if it has not ended within timeout_s (or
    is still there after an error), so that no process of it outlives the bench. Its stderr, if piped."""
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except (subprocess.TimeoutExpired, ValueError):
        err = b""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # its children too, should any be left
    proc.wait()
    return err or b""


def _window(root: int, window_s: float) -> tuple[dict[Any, Any], dict[Any, Any]]:
    a = snapshot(_children(root))
    time.sleep(window_s)
    return a, snapshot(_children(root))


def swarm(scenario: Path, sets: list[str], window_s: float) -> dict[str, Any]:
    """The lockstep swarm's figures per step over a window of its steady steps (`sets`: its --set options)."""
    with tempfile.TemporaryDirectory(prefix="voltswarm-bench-threads-") as tmp:
        seconds = 600.0  # ended by SIGINT after the window: long enough for any machine to reach it
        cmd = [sys.executable, "-m", "voltswarm", "run", str(scenario), "--engine", "swarm", "--clock", "lockstep",
               "--out", tmp, "--set", f"scenario.duration_s={seconds}", "--set", "expect=[]",
               *(a for kv in sets for a in ("--set", kv))]
        launched = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        try:
            time.sleep(SETTLE_S)
            t0 = time.monotonic()
            a, b = _window(proc.pid, window_s)
            wall = time.monotonic() - t0
        finally:
            stopped = time.monotonic()
            os.killpg(proc.pid, signal.SIGINT)  # an interrupted run still writes its summary
            err = _reap(proc)
        try:
            s = json.loads((Path(tmp) / "summary.json").read_text())
        except (OSError, ValueError):
            s = {}
    stepping = stopped - launched - float(s.get("startup_s") or SETTLE_S)  # s of steps until the interrupt
    if not s.get("sim_s") or stepping < window_s:
        raise RuntimeError(f"bench threads: the swarm run did not step through the window ({err.decode()[-400:]})")
    dt = float(s["control_period_s"])
    steps_per_s = s["sim_s"] / dt / stepping
    return {"dt_s": dt, "steps_per_s": steps_per_s, "by_role": per_step(a, b, steps_per_s * wall), "window_s": wall}


def bare(n: int, comm_every: int, steps_per_s_guess: float, window_s: float) -> dict[str, Any]:
    """The bare exchange's figures per step over a window of its steps."""
    from voltswarm.engines.swarm import free_port

    steps = int(steps_per_s_guess * (BARE_SETTLE_S + window_s) * 3)
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm.bench.bare", "plant", "--agents", str(n), "--steps",
                             str(steps), "--comm-every", str(comm_every), "--port", str(free_port())],
                            stdout=subprocess.PIPE, start_new_session=True)
    try:
        time.sleep(BARE_SETTLE_S)
        t0 = time.monotonic()
        a, b = _window(proc.pid, window_s)
        wall = time.monotonic() - t0
        out, _ = proc.communicate(timeout=600)
    finally:
        _reap(proc)
    r = json.loads(out.decode().strip().splitlines()[-1])
    if r["steps"] / r["steps_per_s"] < BARE_SETTLE_S + window_s:
        raise RuntimeError(f"bench threads: the bare exchange ran at {r['steps_per_s']:.0f} steps/s and ended before "
                           f"its window did: this bench sizes its run for at most {3 * steps_per_s_guess:.0f}")
    return {"steps_per_s": r["steps_per_s"], "by_role": per_step(a, b, r["steps_per_s"] * wall), "window_s": wall}


def run(scenario: Path, period: float | None, window_s: float) -> dict[str, Any]:
    from voltswarm.scenario.plan import load_plan

    sets = [f"controller.control_period_s={period!r}"] if period is not None else []
    plan = load_plan(scenario, sets)
    sw = swarm(scenario, sets, window_s)
    guess = 3000.0 if plan.channel.comm_period == 1 else 4000.0  # steps/s, generous: the window must end first
    return {"scenario": str(scenario), "agents": len(plan.ids), "comm_every": plan.channel.comm_period,
            "swarm": sw, "bare": bare(len(plan.ids), plan.channel.comm_period, guess, window_s)}


def text(res: dict[str, Any]) -> str:
    sw, bw = res["swarm"], res["bare"]
    lines = [f"{Path(res['scenario']).name}: {res['agents']} agents, dt {sw['dt_s'] * 1e3:g} ms, states every "
             f"{res['comm_every']} steps; lockstep swarm {sw['steps_per_s']:.0f} steps/s, bare exchange "
             f"{bw['steps_per_s']:.0f} steps/s (windows of {sw['window_s']:.1f} s)",
             "  per step, per process      interpreter threads       Zenoh threads",
             "                             CPU µs   waits            CPU µs   waits"]
    for role in ROLES:
        for name, d in (("swarm", sw["by_role"].get(role)), ("bare", bw["by_role"].get(role))):
            if d is None:
                continue
            who = f"{role}{' (each)' if role == 'agent' else ''}"
            lines.append(f"  {name:5} {who:20} {d['python_us']:7.0f} {d['python_waits']:7.1f}          "
                         f"{d['zenoh_us']:7.0f} {d['zenoh_waits']:7.1f}")
    return "\n".join(lines)


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench threads", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", type=Path, default=REPO_SCENARIOS / "paper-s2.toml",
                   help="the grid scenario: a .toml file or a shipped scenario's name (default paper-s2)")
    p.add_argument("--period", default="default", help="control period in s, or default: the scenario's own")
    p.add_argument("--window", type=float, default=5.0, help="seconds each run is sampled (default 5)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    from voltswarm.errors import InputError

    a = args or build_parser().parse_args(argv)
    if not sys.platform.startswith("linux"):
        raise InputError("bench threads", "reads /proc: Linux only")
    if not a.scenario.is_file():
        raise InputError("--scenario", f"{a.scenario}: no such file")
    try:
        period = None if a.period == "default" else float(a.period)
    except ValueError:
        raise InputError("--period", f"{a.period!r}: give seconds (e.g. 0.001) or default") from None
    if period is not None and not 0 < period <= 1:
        raise InputError("--period", f"{a.period!r}: give a period in (0, 1] s")
    if not 1.0 <= a.window <= 120.0:
        raise InputError("--window", f"{a.window!r}: give 1 to 120 s")
    res = run(a.scenario, period, a.window)
    print(json.dumps(res, indent=2) if a.json else text(res))
    return 0
