"""Delay margin: the largest communication delay a scenario's controller still holds, found by search.

    voltswarm margin SCENARIO [--set KEY=VALUE ...] [--vary KEY=V1,V2,... ...] [--max-delay 1]
                     [--resolution 0.01] [--duration 20] [--tail 2] [--band 0.2] [--spread 2] [--json]

A delay τ holds when the scenario, run on the in-process engine for --duration s with every link
delayed by τ (`network.delay_s = τ`, `network.delay_max_s = 0`), completes without diverging and over
its last --tail s keeps the pilot voltage within ±--band % of V_ref (grid; on the double integrator its
final error within --band %), with the sharing spread at the end at most --spread %. The scenario's own
expectations are replaced by these. For each combination of the --vary values (their cartesian
product; values are TOML, split at top-level commas), the search checks τ = 0, doubles τ from
--resolution until a delay fails or --max-delay holds, then bisects down to --resolution. It assumes
that what holds at τ holds at every smaller delay, which a limit cycle that comes and goes with τ can
break: the table gives the first failing delay too. The combinations run in parallel, one process per
core.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from voltswarm import provenance
from voltswarm.analysis import workers
from voltswarm.errors import ScenarioError


@dataclass(frozen=True)
class Criteria:
    """What a run must do to hold (see the module docstring): seconds and percent."""

    duration_s: float = 20.0
    tail_s: float = 2.0
    band_pct: float = 0.2
    spread_pct: float = 2.0


@dataclass(frozen=True)
class Margin:
    """One combination's result: the largest delay found to hold (None: not even τ = 0), the smallest that
    failed (None: up to max_delay_s all held), the settling time at τ = 0 and the runs it took."""

    overrides: tuple[str, ...]
    margin_s: float | None
    first_fail_s: float | None
    settling_s: float | None
    runs: int


def criteria_overrides(delay_s: float, crit: Criteria, grid: bool) -> list[str]:
    """The overrides of a run at delay_s judged by crit: its duration, the delay and the expectations."""
    after = crit.duration_s - crit.tail_s
    hold = (f'{{name="band",kind="band",after_s={after!r},tol_pct={crit.band_pct!r}}}' if grid else
            f'{{name="error",kind="metric",metric="final_error_pct",max={crit.band_pct!r}}}')
    return [f"scenario.duration_s={crit.duration_s!r}", f"network.delay_s={delay_s!r}", "network.delay_max_s=0.0",
            f'expect=[{hold},{{name="spread",kind="spread",max={crit.spread_pct!r}}},'
            '{name="no divergence",kind="diverged",expected=false}]']


def holds(path: Path, overrides: tuple[str, ...], delay_s: float, crit: Criteria, grid: bool
          ) -> tuple[bool, float | None]:
    """Whether the scenario (a grid one or not) holds at delay_s (see the module docstring), and its settling time."""
    from voltswarm.engines import ENGINES, RunControl
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(path, [*overrides, *criteria_overrides(delay_s, crit, grid)])
    s = ENGINES["inprocess"].run(plan, [], RunControl(), "lockstep")
    return s.completed and all(e.passed for e in s.expect), s.metrics.settling_s


def search(path: Path, overrides: tuple[str, ...], crit: Criteria, grid: bool, max_delay_s: float,
           resolution_s: float) -> Margin:
    """The delay margin of one combination (see the module docstring)."""
    runs = 1
    ok, settling = holds(path, overrides, 0.0, crit, grid)
    if not ok:
        return Margin(overrides, None, 0.0, settling, runs)
    good, bad = 0.0, None
    tau = resolution_s
    while bad is None and good < max_delay_s:
        tau = min(tau, max_delay_s)
        runs += 1
        if holds(path, overrides, tau, crit, grid)[0]:
            good, tau = tau, tau * 2
        else:
            bad = tau
    while bad is not None and bad - good > resolution_s * (1 + 1e-9):
        mid = round((good + bad) / 2 / resolution_s) * resolution_s
        if not good < mid < bad:
            break
        runs += 1
        if holds(path, overrides, mid, crit, grid)[0]:
            good = mid
        else:
            bad = mid
    return Margin(overrides, good, bad, settling, runs)


def split_values(text: str) -> list[str]:
    """V1,V2,... split at the commas outside brackets, braces and quotes."""
    out, depth, quote, cur = [], 0, "", ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur)
            cur = ""
            continue
        cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def combinations(vary: list[str]) -> list[tuple[str, ...]]:
    """Every combination of the --vary options, each as KEY=VALUE overrides."""
    axes = []
    for v in vary:
        key, sep, values = v.partition("=")
        if not sep or not key.strip() or not values.strip():
            raise ScenarioError("--vary", f"{v!r}: write KEY=V1,V2,... (for example controller.leader.kp=0.2,1)")
        axes.append([f"{key.strip()}={x}" for x in split_values(values)])
    return [tuple(c) for c in itertools.product(*axes)] if axes else [()]




def build_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("scenario", metavar="SCENARIO", type=Path, help="a scenario .toml file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key for every run (repeatable)")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2",
                   help="search the margin for each of these values (repeatable: every combination)")
    p.add_argument("--max-delay", type=float, default=1.0, metavar="S", help="largest delay tried (default 1 s)")
    p.add_argument("--resolution", type=float, default=0.01, metavar="S",
                   help="smallest step of the search (default 0.01 s; delays round up to whole control periods)")
    p.add_argument("--duration", type=float, default=Criteria.duration_s, metavar="S",
                   help=f"simulated time of each run (default {Criteria.duration_s:g} s)")
    p.add_argument("--tail", type=float, default=Criteria.tail_s, metavar="S",
                   help=f"the last part of each run judged (default {Criteria.tail_s:g} s)")
    p.add_argument("--band", type=float, default=Criteria.band_pct, metavar="PCT",
                   help=f"pilot voltage (or final) error allowed over the tail (default {Criteria.band_pct:g} %%)")
    p.add_argument("--spread", type=float, default=Criteria.spread_pct, metavar="PCT",
                   help=f"sharing spread allowed at the end (default {Criteria.spread_pct:g} %%)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    return p


def main(args: argparse.Namespace) -> int:
    if not (args.resolution > 0 and args.max_delay >= args.resolution and args.band > 0 and args.spread > 0
            and 0 < args.tail < args.duration):
        print("error: margin needs --resolution > 0, --max-delay ≥ --resolution, --band > 0, --spread > 0 and "
              "0 < --tail < --duration", file=sys.stderr)
        return 2
    from voltswarm.scenario.plan import load_plan

    combos = combinations(args.vary)
    base = tuple(args.overrides)
    crit = Criteria(args.duration, args.tail, args.band, args.spread)
    jobs = []
    for c in combos:  # bad input is reported before any search starts
        plan = load_plan(args.scenario, [*base, *c])
        if plan.faults:
            raise ScenarioError(str(args.scenario), "margin runs on the in-process engine, which does not run "
                                "[[faults]]; remove them (--set faults=[])")
        grid = plan.grid is not None
        load_plan(args.scenario, [*base, *c, *criteria_overrides(0.0, crit, grid)])
        jobs.append((args.scenario, base + c, crit, grid, args.max_delay, args.resolution))
    results = workers.starmap(search, jobs)
    if args.json:
        print(json.dumps([asdict(r) for r in results], indent=2))
        return 0
    print(provenance.stamp(getattr(args, "command_line", "voltswarm margin")))
    held = (f"pilot within ±{crit.band_pct:g} % over the last {crit.tail_s:g} s" if grid else
            f"final error within {crit.band_pct:g} %")
    print(f"delay margin of {plan.scenario}: every link delayed by τ, {crit.duration_s:g} s runs, held = {held} and "
          f"spread ≤ {crit.spread_pct:g} % (search to {args.resolution * 1e3:g} ms, up to {args.max_delay:g} s)")
    for r in results:
        what = " ".join(r.overrides[len(base):]) or "(as the scenario is)"
        if r.margin_s is None:
            print(f"  {what}: fails without delay")
            continue
        fail = f"fails at {r.first_fail_s * 1e3:g} ms" if r.first_fail_s is not None else "held at every delay tried"
        settle = f"{r.settling_s:.2f} s" if r.settling_s is not None else "none"
        print(f"  {what}: holds up to {r.margin_s * 1e3:g} ms, {fail}; settling at τ = 0: {settle} ({r.runs} runs)")
    return 0
