"""What the dashboard costs: CPU of the whole swarm with and without streaming to Rerun, in the same call.

    voltswarm bench viz [--scenario scenarios/paper-s2.toml] [--seconds 4] [--runs 3] [--json]

The scenario (default paper-s2: four grid agents at its 10 ms control period) runs on the swarm in real time
as `voltswarm run`, once with `--viz save` (the dashboard streaming every sample to recording.rrd: the
same sink work as a live viewer, without a viewer process) and once with `--viz none`, alternately, --runs
times each. CPU is the user + system time of the launcher and every process it started (their rusage,
collected when each is reaped), over the simulated seconds; extra = with / without − 1. Real-time runs pace
the work to the wall clock, so the two do the same simulation in the same time and only the streaming
differs. The median of each is reported.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from voltswarm.bench.swarm import REPO_SCENARIOS


def _cpu_s(scenario: Path, seconds: float, viz: str) -> dict[str, Any]:
    """One real-time swarm run; CPU seconds of it and all its processes, and its deadline misses."""
    with tempfile.TemporaryDirectory(prefix="voltswarm-bench-viz-") as tmp:
        out, log = Path(tmp) / "run", Path(tmp) / "stderr.log"
        with log.open("wb") as fh:
            proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(scenario), "--clock",
                                     "realtime", "--viz", viz, "--out", str(out), "-q", "--set",
                                     f"scenario.duration_s={seconds}", "--set", "expect=[]"],
                                    stdout=subprocess.DEVNULL, stderr=fh)
            _, status, usage = os.wait4(proc.pid, 0)  # its rusage includes every process it reaped
            proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            tail = log.read_text(errors="replace")[-500:]
            raise RuntimeError(f"the --viz {viz} run failed (status {proc.returncode}): {tail}")
        s = json.loads((out / "summary.json").read_text())
    return {"cpu_s": usage.ru_utime + usage.ru_stime, "miss_pct": s["timing"]["deadline_miss_pct"],
            "sim_s": s["sim_s"]}


def run(scenario: Path, seconds: float = 4.0, runs: int = 3) -> dict[str, Any]:
    on: list[dict[str, Any]] = []
    off: list[dict[str, Any]] = []
    for _ in range(runs):  # interleaved: the machine's drifts hit both alike
        off.append(_cpu_s(scenario, seconds, "none"))
        on.append(_cpu_s(scenario, seconds, "save"))
    c_on = statistics.median(r["cpu_s"] / r["sim_s"] for r in on)
    c_off = statistics.median(r["cpu_s"] / r["sim_s"] for r in off)
    return {"scenario": str(scenario), "seconds": seconds, "runs": runs, "cpu_per_sim_s_with": c_on,
            "cpu_per_sim_s_without": c_off, "extra_pct": 100.0 * (c_on / c_off - 1.0),
            "miss_pct_with": statistics.median(r["miss_pct"] for r in on),
            "miss_pct_without": statistics.median(r["miss_pct"] for r in off), "with": on, "without": off}


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench viz", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", type=Path, default=REPO_SCENARIOS / "paper-s2.toml",
                   help="the scenario: a .toml file or a shipped scenario's name (default paper-s2)")
    p.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per run (default 4)")
    p.add_argument("--runs", type=int, default=3, help="runs with and without; the median is reported (default 3)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    if args.runs < 1 or not args.seconds > 0:
        print("error: --runs must be ≥ 1 and --seconds > 0", file=sys.stderr)
        return 2
    if not args.scenario.is_file():
        print(f"error: --scenario {args.scenario}: no such file or shipped scenario", file=sys.stderr)
        return 2
    res = run(args.scenario, args.seconds, args.runs)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"{args.scenario.name} on the swarm in real time, {args.seconds:g} s, median of {args.runs} runs each")
    print(f"  CPU per simulated second without the dashboard  {res['cpu_per_sim_s_without']:.2f} s "
          f"(deadline misses {res['miss_pct_without']:.1f} %)")
    print(f"  with --viz save (every sample streamed)         {res['cpu_per_sim_s_with']:.2f} s "
          f"(deadline misses {res['miss_pct_with']:.1f} %)")
    print(f"  extra {res['extra_pct']:+.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
