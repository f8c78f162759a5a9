"""Whether real time holds, run after run: whole scenarios on the real-time swarm, with the bare exchange beside each.

    voltswarm bench holds [--scenarios paper-s2,paper-s3,paper-s4,faults,demo] [--runs 5]
                          [--conditions default,hogs,off] [--hogs 2] [--json]

Each round runs every scenario under every condition, interleaved, as a user runs it (`voltswarm run FILE --clock
realtime`, the whole scenario at its own control period, its expectations judged; `demo` as `voltswarm demo` runs
it, with the dashboard saved), and right after each run the bare exchange of its shape (`bench.bare --period-s`:
as many agents, the same period and message period, as long) under the same condition. The conditions:

- default: the run's default scheduling (SCHED_FIFO where permitted, `--rt-priority auto`);
- hogs: the same, with --hogs CPU-bound processes at normal priority running beside both (the machine busy with
  other work);
- off: `--rt-priority off`, both at the normal policy.

Reported for every run: the swarm's deadline misses (% of agent-steps, a set point not at the plant before the next
step begins), its exit status (0: every expectation held), the machine's 1-minute load at its end and, for a run
that missed more than 0.1 %, when (the three worst batches of its summary's timing.missed_at), and the bare
exchange's misses: a run that misses where its bare exchange also missed met the machine, not the swarm. Below
each row, the share of the machine's CPU time the hypervisor took during each run and during its bare exchange (%,
steal: `voltswarm.runtime.machine`), the other sign of a busy host. The figures are the runs' own; nothing is judged
here.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from voltswarm.bench.realtime import bare
from voltswarm.bench.swarm import REPO_SCENARIOS
from voltswarm.runtime import rtsched

CONDITIONS = ("default", "hogs", "off")
VIEWED = {"demo"}  # run as `voltswarm demo` runs them: with the dashboard saved
RUN_TIMEOUT_S = 600.0
SHOWN_PCT = 0.1  # a run that missed more: when (its summary's timing.missed_at, the three worst batches)


def scenario_path(name: str) -> Path:
    """A shipped scenario by name (paper-s2), or a scenario file by path."""
    p = Path(name)
    return p if p.suffix == ".toml" else REPO_SCENARIOS / f"{name}.toml"


def _hogs(n: int) -> list[subprocess.Popen[bytes]]:
    """n CPU-bound processes at the normal policy (they never inherit a real-time priority: this process has none)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass", f"voltswarm-bench-hog-{os.getpid()}"])
            for _ in range(n)]


def _end(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def finish(p: subprocess.Popen[str], timeout_s: float) -> str:
    """Wait for a `voltswarm run` to end, its stderr; one that outlasts timeout_s is interrupted (its launcher ends
    its components), and killed if that does not end it within a minute."""
    try:
        return p.communicate(timeout=timeout_s)[1]
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGINT)
        try:
            return p.communicate(timeout=60)[1]
        except subprocess.TimeoutExpired:
            p.kill()
            return p.communicate()[1]


def _swarm_run(path: Path, condition: str, out: Path) -> dict[str, Any]:
    """One real-time run of the scenario at `path` as a user starts it; its misses from its summary.json."""
    cmd = [sys.executable, "-m", "voltswarm", "run", str(path), "--clock", "realtime", "--out", str(out), "-q",
           *(["--viz", "save"] if path.stem in VIEWED else []), *(["--rt-priority", "off"] if condition == "off" else [])]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err = finish(p, RUN_TIMEOUT_S)
    try:
        s = json.loads((out / "summary.json").read_text())
        t = s["timing"]
        return {"exit": p.returncode, "miss_pct": float(t["deadline_miss_pct"]), "misses": int(t["deadline_misses"]),
                "load": float(t["load_avg"][0]) if t.get("load_avg") else None, "scheduling": t.get("scheduling"),
                "steal_pct": t.get("steal_pct"),
                "missed_at": t.get("missed_at", [])}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return {"exit": p.returncode, "miss_pct": None, "error": f"no timing in its summary ({exc}); "
                f"stderr: {err.strip()[-300:]}"}


def _shape(path: Path) -> tuple[int, float, int, float]:
    """(agents, control period in s, message period in steps, duration in s) of a scenario."""
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(path, [])
    return len(plan.ids), plan.dt, plan.channel.comm_period, plan.planned_s


def run(scenarios: list[Path], runs: int = 5, conditions: tuple[str, ...] = CONDITIONS, hogs: int = 2
        ) -> dict[str, Any]:
    auto, _ = rtsched.resolve(rtsched.AUTO, realtime=True)
    schedules = {"default": auto, "hogs": auto, "off": rtsched.Scheduling(None, "--rt-priority off")}
    res: dict[str, Any] = {"runs": runs, "hogs": hogs, "conditions": {c: schedules[c].describe() for c in conditions},
                           "scenarios": {}}
    shapes = {p: _shape(p) for p in scenarios}
    for p in scenarios:
        res["scenarios"][p.stem] = {c: [] for c in conditions}
    with tempfile.TemporaryDirectory(prefix="voltswarm-bench-holds-") as tmp:
        for r in range(runs):
            for c in conditions:
                beside = _hogs(hogs) if c == "hogs" else []
                try:
                    for p in scenarios:
                        n, dt, comm, seconds = shapes[p]
                        sw = _swarm_run(p, c, Path(tmp) / f"{r}-{c}-{p.stem}")
                        b = bare(n, seconds, dt, comm, schedules[c])
                        res["scenarios"][p.stem][c].append({"swarm": sw, "bare_miss_pct": b["miss_pct"],
                                                            "bare_steal_pct": b.get("steal_pct")})
                finally:
                    _end(beside)
    return res


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench holds", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default="paper-s2,paper-s3,paper-s4,faults,demo",
                   help="shipped scenarios by name, or scenario files (default paper-s2,paper-s3,paper-s4,faults,demo)")
    p.add_argument("--runs", type=int, default=5, help="rounds (default 5)")
    p.add_argument("--conditions", default=",".join(CONDITIONS),
                   help="of default, hogs, off (default all three; see above)")
    p.add_argument("--hogs", type=int, default=2, help="CPU-bound processes beside the runs of `hogs` (default 2)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def _stolen(w: list[float | None]) -> str:
    """A missed batch's steal (%), as its summary's missed_at gives it (absent in a summary from before it did)."""
    return f", steal {w[0]:.0f} %" if w and w[0] is not None else ""


def _steal(x: float | None) -> str:
    return "  ?" if x is None else f"{x:3.0f}"


def _pct(x: float | None) -> str:
    return "  —  " if x is None else f"{x:5.2f}"


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad or not conditions:
        print(f"error: --conditions {args.conditions!r}: give some of {', '.join(CONDITIONS)}, comma-separated",
              file=sys.stderr)
        return 2
    if args.runs < 1 or args.hogs < 0:
        print("error: --runs takes a number ≥ 1 and --hogs one ≥ 0", file=sys.stderr)
        return 2
    paths = [scenario_path(s.strip()) for s in args.scenarios.split(",") if s.strip()]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing or not paths:
        print(f"error: --scenarios: no such scenario: {', '.join(missing) or '(none given)'} (give shipped scenario "
              f"names, as in {REPO_SCENARIOS}, or .toml files)", file=sys.stderr)
        return 2
    res = run(paths, args.runs, conditions, args.hogs)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"real time, whole scenarios, {res['runs']} round(s), interleaved; deadline misses in % of agent-steps, the "
          "swarm's run and then its bare exchange (same shape, same condition); exit 0: every expectation held")
    for c in conditions:
        extra = f", {res['hogs']} CPU-bound processes beside" if c == "hogs" else ""
        print(f"{c}: {res['conditions'][c]}{extra}")
        for name, by in res["scenarios"].items():
            rows = by[c]
            swarm = " ".join(_pct(x["swarm"]["miss_pct"]) for x in rows)
            bares = " ".join(_pct(x["bare_miss_pct"]) for x in rows)
            exits = ",".join(str(x["swarm"]["exit"]) for x in rows)
            print(f"  {name:<16} swarm {swarm}   bare {bares}   exit {exits}")
            steal = " ".join(_steal(x["swarm"].get("steal_pct")) for x in rows)
            steal_bare = " ".join(_steal(x["bare_steal_pct"]) for x in rows)
            print(f"  {'':<16} steal {steal}   bare {steal_bare}")
            for r, x in enumerate(rows, 1):
                if "error" in x["swarm"]:
                    print(f"    run {r}: {x['swarm']['error']}")
                elif x["swarm"]["miss_pct"] > SHOWN_PCT and x["swarm"]["missed_at"]:
                    worst = sorted(x["swarm"]["missed_at"], key=lambda w: -w[2])[:3]
                    print(f"    run {r}: most in " + ", ".join(f"t = {a:.2f}–{b:.2f} s ({n}{_stolen(w)})"
                                                           for a, b, n, *w in worst))
    return 0


if __name__ == "__main__":
    sys.exit(main())
