"""In-process engine speed on the agent model against N: the compiled path next to the per-agent reference path.

    voltswarm bench scale [--agents 4,16,64,256,1000] [--graph random|ring] [--seconds 20] [--reference-seconds 0.1]
                          [--runs 3] [--json]

For each N, the scale family's scenario (scenarios/scale/<graph>-<N>.toml: 1 ms control period, 20 ms delays,
1 % loss, graph redraws or link failures, the trace at its period into a run directory) runs on the in-process
engine twice per round, in the same process: on the compiled path (every run of the double integrator) for
--seconds simulated, and on the per-agent path (one AgentController and one channel Receiver per agent,
messages passed one at a time, as the swarm's agent processes do) for --reference-seconds. The two give the
same trace (a test checks it). rtf = simulated s / wall s of the whole run (plan built beforehand, compilation
done by a warm-up run); each figure is the median of --runs rounds, the two paths alternating in every round.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from voltswarm.bench.swarm import REPO_SCENARIOS, ring_sizes


def _rtf(path: Path, seconds: float, per_agent: bool) -> float:
    from voltswarm.engines import RunControl, inprocess
    from voltswarm.results.sinks import RunRecorder
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(path, [f"scenario.duration_s={seconds}", "expect=[]"])
    with tempfile.TemporaryDirectory(prefix="voltswarm-bench-scale-") as tmp:
        start = time.perf_counter()
        inprocess.run(plan, [RunRecorder(Path(tmp))], RunControl(), per_agent=per_agent)
        wall = time.perf_counter() - start
    return plan.n_steps * plan.dt / wall


def run(sizes: tuple[int, ...], graph: str = "random", seconds: float = 20.0, reference_seconds: float = 0.1,
        runs: int = 3) -> dict[str, Any]:
    rows = []
    for n in sizes:
        path = REPO_SCENARIOS / "scale" / f"{graph}-{n}.toml"
        _rtf(path, 0.05, False)  # warm-up: the kernel compiles (or loads from its cache) once
        fast, ref = [], []
        for _ in range(runs):
            fast.append(_rtf(path, seconds, False))
            ref.append(_rtf(path, reference_seconds, True))
        f, r = statistics.median(fast), statistics.median(ref)
        rows.append({"n": n, "scenario": f"scale/{path.name}", "rtf": f, "reference_rtf": r, "ratio": f / r,
                     "rtf_runs": fast, "reference_runs": ref})
    return {"graph": graph, "dt_s": 1e-3, "seconds": seconds, "reference_seconds": reference_seconds, "runs": runs,
            "sizes": rows, "reference": "the per-agent path of the same engine (AgentController + Receiver per agent)"}


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench scale", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", default="4,16,64,256,1000", help="sizes N of the scale family (default 4,16,64,256,1000)")
    p.add_argument("--graph", default="random", choices=("random", "ring"), help="which half of the family (default random)")
    p.add_argument("--seconds", type=float, default=20.0,
                   help="simulated seconds per compiled run (default 20, the scenarios' duration)")
    p.add_argument("--reference-seconds", type=float, default=0.1,
                   help="simulated seconds per per-agent run (default 0.1: it is the slow one)")
    p.add_argument("--runs", type=int, default=3, help="rounds; the median is reported (default 3)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    sizes = ring_sizes(args.agents)
    family = sorted(int(p.stem.split("-")[1]) for p in (REPO_SCENARIOS / "scale").glob(f"{args.graph}-*.toml"))
    if not sizes or any(n not in family for n in sizes):
        print(f"error: --agents {args.agents!r}: give sizes of the scale family, a comma-separated list of "
              f"{', '.join(map(str, family)) or '(none found in ' + str(REPO_SCENARIOS / 'scale') + ')'}", file=sys.stderr)
        return 2
    if args.runs < 1 or not args.seconds > 0 or not args.reference_seconds > 0:
        print("error: --runs must be ≥ 1, --seconds and --reference-seconds > 0", file=sys.stderr)
        return 2
    res = run(sizes, args.graph, args.seconds, args.reference_seconds, args.runs)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"in-process engine, scale family ({args.graph}), 1 ms control period, median of {args.runs} rounds")
    print(f"{'N':>6} {'compiled rtf':>13} {'per-agent rtf':>14} {'ratio':>7}")
    for r in res["sizes"]:
        print(f"{r['n']:>6} {r['rtf']:>13.1f} {r['reference_rtf']:>14.3f} {r['ratio']:>6.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
