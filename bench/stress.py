"""Whether lockstep survives a slow and stuttering machine: whole scenarios beside CPU hogs, with processes paused.

    voltswarm bench stress [--scenarios di-switching,stress-16] [--runs 5] [--hogs 4] [--pause 3]
                           [--repeat 50] [--repeat-scenario paper-s2] [--repeat-hogs 2] [--seconds S] [--json]

1. Every scenario of --scenarios, --runs times, in lockstep as a user starts it (`voltswarm run FILE`, secure by
   default), with --hogs CPU-bound processes at normal priority beside it; once a quarter of its trace rows are
   written, one agent's process group (its second agent) is SIGSTOPped for --pause s, and once half are, the
   launcher (which holds the coordinator and the recorder) likewise. Each run must complete, and its
   trace.csv must be the in-process engine's byte for byte (the reference, run once per scenario).
2. --repeat lockstep runs of --repeat-scenario in a row, with --repeat-hogs hogs beside them: each must complete
   with the in-process trace.

Reported for every run: its exit status (0 or 1: it completed and judged its expectations), whether its trace is
the reference, and its wall time; and the failures. --seconds cuts every scenario to that duration (its
expectations dropped). A run that outlasts RUN_TIMEOUT_S is interrupted and counted as failed. Exit 0 when every
run completed with the reference trace, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from voltswarm.bench.holds import _end, _hogs, finish, scenario_path
from voltswarm.bench.swarm import REPO_SCENARIOS

RUN_TIMEOUT_S = 1800.0


def _overrides(seconds: float | None) -> list[str]:
    return [] if seconds is None else ["--set", f"scenario.duration_s={seconds}", "--set", "expect=[]"]


def _rows(out: Path) -> int:
    try:
        return (out / "trace.csv").read_bytes().count(b"\n") - 1
    except OSError:
        return 0


def _agent_pgid(launcher: int, agent: str) -> int | None:
    """The process (group) of agent `agent` among the launcher's children."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            status = (d / "status").read_text()
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("PPid:")), -1)
        if ppid == launcher and b"agent" in argv[3:4] and b"--id" in argv and argv[argv.index(b"--id") + 1] == \
                agent.encode():
            return int(d.name)
    return None


def _pause(pid: int, seconds: float, group: bool) -> bool:
    """SIGSTOP, then SIGCONT after `seconds`; whether the process was still there to be let go."""
    kill = os.killpg if group else os.kill
    try:
        kill(pid, signal.SIGSTOP)
        time.sleep(seconds)
        kill(pid, signal.SIGCONT)
    except ProcessLookupError:
        return False
    return True


def _run(path: Path, out: Path, seconds: float | None, planned_rows: int, pause_s: float, agent: str | None
         ) -> dict[str, Any]:
    """One lockstep run (with the pauses if pause_s > 0): its exit status and wall time."""
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(path), "--out", str(out), "-q",
                          *_overrides(seconds)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    paused: list[str] = []
    stages = [(planned_rows // 4, f"agent-{agent}"), (planned_rows // 2, "launcher")] if pause_s > 0 else []
    while stages and p.poll() is None and time.monotonic() - t0 < RUN_TIMEOUT_S:
        if _rows(out) >= stages[0][0]:
            _, who = stages.pop(0)
            pid = p.pid if who == "launcher" else _agent_pgid(p.pid, who.removeprefix("agent-"))
            if pid is not None and _pause(pid, pause_s, group=who != "launcher"):
                paused.append(who)
        time.sleep(0.02)
    err = finish(p, max(1.0, RUN_TIMEOUT_S - (time.monotonic() - t0)))
    return {"exit": p.returncode, "wall_s": round(time.monotonic() - t0, 1), "paused": paused,
            "stderr": err.strip()[-400:] if p.returncode not in (0, 1) else ""}


def _reference(path: Path, seconds: float | None, out: Path) -> tuple[bytes, int]:
    """The in-process engine's trace.csv of the same scenario, and its number of rows."""
    subprocess.run([sys.executable, "-m", "voltswarm", "run", str(path), "--engine", "inprocess", "--out", str(out),
                    "-q", *_overrides(seconds)], check=False, capture_output=True)
    data = (out / "trace.csv").read_bytes()
    return data, data.count(b"\n") - 1


def _series(path: Path, runs: int, hogs: int, pause_s: float, seconds: float | None, tmp: Path) -> list[dict[str, Any]]:
    from voltswarm.scenario.plan import load_plan

    ref, rows = _reference(path, seconds, tmp / f"{path.stem}-ref")
    ids = load_plan(path, []).ids
    agent = ids[1] if len(ids) > 1 else ids[0]
    out: list[dict[str, Any]] = []
    for r in range(runs):
        beside = _hogs(hogs)
        try:
            d = tmp / f"{path.stem}-{r}-{len(out)}"
            res = _run(path, d, seconds, rows, pause_s, agent)
        finally:
            _end(beside)
        try:
            res["identical"] = (d / "trace.csv").read_bytes() == ref
        except OSError:
            res["identical"] = False
        out.append(res)
    return out


def run(scenarios: list[Path], runs: int, hogs: int, pause_s: float, repeat: int, repeat_path: Path,
        repeat_hogs: int, seconds: float | None) -> dict[str, Any]:
    res: dict[str, Any] = {"runs": runs, "hogs": hogs, "pause_s": pause_s, "seconds": seconds, "scenarios": {},
                           "repeat": {"scenario": repeat_path.stem, "runs": repeat, "hogs": repeat_hogs}}
    with tempfile.TemporaryDirectory(prefix="voltswarm-bench-stress-") as tmp:
        for p in scenarios:
            res["scenarios"][p.stem] = _series(p, runs, hogs, pause_s, seconds, Path(tmp))
        res["repeat"]["results"] = _series(repeat_path, repeat, repeat_hogs, 0.0, seconds, Path(tmp)) if repeat else []
    return res


def _failed(x: dict[str, Any]) -> bool:
    return x["exit"] not in (0, 1) or not x["identical"]


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench stress", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default="di-switching,stress-16",
                   help="shipped scenarios by name, or scenario files (default di-switching,stress-16)")
    p.add_argument("--runs", type=int, default=5, help="runs of each (default 5)")
    p.add_argument("--hogs", type=int, default=4, help="CPU-bound processes beside them (default 4)")
    p.add_argument("--pause", type=float, default=3.0, metavar="S",
                   help="how long an agent, then the launcher, is SIGSTOPped in each run (default 3 s; 0: never)")
    p.add_argument("--repeat", type=int, default=50, help="runs in a row of --repeat-scenario (default 50; 0: none)")
    p.add_argument("--repeat-scenario", default="paper-s2", help="the scenario run in a row (default paper-s2)")
    p.add_argument("--repeat-hogs", type=int, default=2, help="CPU-bound processes beside those (default 2)")
    p.add_argument("--seconds", type=float, default=None, metavar="S",
                   help="cut every scenario to S simulated seconds, its expectations dropped (default: whole)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    if args.runs < 0 or args.hogs < 0 or args.repeat < 0 or args.repeat_hogs < 0 or not args.pause >= 0:
        print("error: --runs, --hogs, --repeat, --repeat-hogs and --pause take numbers ≥ 0", file=sys.stderr)
        return 2
    if args.seconds is not None and not args.seconds > 0:
        print("error: --seconds takes a number of seconds > 0", file=sys.stderr)
        return 2
    paths = [scenario_path(s.strip()) for s in args.scenarios.split(",") if s.strip()]
    repeat_path = scenario_path(args.repeat_scenario)
    missing = [str(p) for p in (*paths, repeat_path) if not p.is_file()]
    if missing:
        print(f"error: no such scenario: {', '.join(missing)} (give shipped scenario names, as in {REPO_SCENARIOS}, "
              "or .toml files)", file=sys.stderr)
        return 2
    res = run(paths, args.runs, args.hogs, args.pause, args.repeat, repeat_path, args.repeat_hogs, args.seconds)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"lockstep beside {res['hogs']} CPU-bound processes, an agent then the launcher SIGSTOPped "
              f"{res['pause_s']:g} s mid-run; 'same': trace.csv byte for byte the in-process engine's")
        series = [(name, rows) for name, rows in res["scenarios"].items()]
        rep = res["repeat"]
        if rep["results"]:
            series.append((f"{rep['scenario']} ×{rep['runs']}, {rep['hogs']} hogs, no pause", rep["results"]))
        for name, rows in series:
            bad = [i for i, x in enumerate(rows, 1) if _failed(x)]
            print(f"  {name}: {len(rows) - len(bad)} of {len(rows)} completed with the same trace; exits "
                  f"{','.join(str(x['exit']) for x in rows)}; wall {min(x['wall_s'] for x in rows):g}-"
                  f"{max(x['wall_s'] for x in rows):g} s")
            for i in bad:
                x = rows[i - 1]
                print(f"    run {i}: exit {x['exit']}, {'same' if x['identical'] else 'another'} trace; {x['stderr']}")
    everything = [x for rows in res["scenarios"].values() for x in rows] + res["repeat"]["results"]
    return 1 if any(_failed(x) for x in everything) else 0


if __name__ == "__main__":
    sys.exit(main())
