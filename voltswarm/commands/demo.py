"""`voltswarm demo`: the paper's scenario 2 set-up as one live story, on the swarm in real time, with the dashboard.

    voltswarm demo [--viz spawn|serve|save] [--clock realtime|lockstep] [--out DIR]

A 5 MVA load connects on the islanded CIGRE MV feeder and the pilot voltage drops; the secondary control
restores it; a link fails and comes back; an inverter's controller process is killed, the others keep the
voltage and share among themselves, and the restarted controller rejoins the consensus (scenarios/demo.toml).
It prints what happens when and in which panel to look, then runs the swarm (a plant server, a topology
controller and one process per agent) with the dashboard: the native viewer where a display exists, else
the web viewer on 127.0.0.1 (its URL is printed), or with CI set, none (--viz save). Either way the whole
run is saved as DIR/recording.rrd (`voltswarm view DIR` reopens it). At the end it prints the metrics and
the expectations, and a live viewer stays open until Ctrl-C. Exit status as for `voltswarm run`: 0 when
every expectation held.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from voltswarm import scenarios as shipped_scenarios
from voltswarm.commands import run as runcmd
from voltswarm.engines import CLOCKS
from voltswarm.results.sinks import RECORDING

SCENARIO = shipped_scenarios.DIR / "demo.toml"
PANELS = {  # where to look, by the event's first words
    "load": "the pilot-bus voltage drops (panel 'pilot-bus voltage'); the IIDGs' ΔQ jump under droop",
    "secondary": "x1 follows the leader's reference and the pilot voltage returns to V_ref",
    "link": "its edge leaves the communication graph; the rest of the ring keeps the consensus",
    "fault": "its node turns grey in the graph and its series stop; the others share among themselves",
    "agent": "",
}


def default_viz() -> str:
    from voltswarm.viz import viewer

    if os.environ.get("CI"):
        return "save"
    return "spawn" if viewer.has_display() else "serve"


def build_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--viz", choices=("spawn", "serve", "save"), default=None,
                   help="spawn: the native viewer; serve: the web viewer on 127.0.0.1; save: no viewer (default: "
                   "spawn with a display, serve without, save when CI is set); the recording is saved in every case")
    p.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help="realtime (default): paced to the wall clock; lockstep: as fast as the machine allows")
    p.add_argument("--out", type=Path, default=Path("runs") / "demo", metavar="DIR",
                   help="where summary.json, trace.csv and recording.rrd go (default runs/demo)")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE",
                   help="override one key of the demo's scenario, as `voltswarm run --set` does (e.g. --set "
                   "scenario.duration_s=6 ends it 1.5 s after agent 3's restart); repeatable")


def story(path: Path, overrides: list[str] | None = None) -> list[str]:
    """What the demo shows, line by line, from the scenario's own events (with `--set` overrides applied)."""
    from voltswarm.scenario.plan import load_plan
    from voltswarm.scenario.timeline import timeline

    lines = []
    for ev in timeline(load_plan(path, overrides or [])):
        hint = next((h for k, h in PANELS.items() if ev.text.startswith(k) and h), "")
        if ev.text.startswith("link") and ev.text.endswith(" up"):
            hint = "its edge is back in the graph"
        if ev.text.startswith("fault") and "restarted" in ev.text:
            hint = ("its new process, loaded since the kill, joins, starts from its IIDG's measurement and rejoins "
                    "the consensus")
        lines.append(f"  t = {ev.t_s:5.2f} s  {ev.text}" + (f": {hint}" if hint else ""))
    return lines


def main(args: argparse.Namespace) -> int:
    if not SCENARIO.is_file():  # package data: missing only from a broken install
        print(f"error: the demo's scenario {SCENARIO} is missing: voltswarm is not whole; install it again",
              file=sys.stderr)
        return 2
    viz = args.viz or default_viz()
    print("voltswarm demo: secondary voltage control of the islanded CIGRE MV feeder by four inverter controllers, "
          "each its own process, talking over Zenoh", file=sys.stderr)
    print("\n".join(story(SCENARIO, args.overrides)), file=sys.stderr)
    parser = argparse.ArgumentParser()
    runcmd.add_arguments(parser)  # `voltswarm run`'s options with their defaults, so that none is missing
    run = parser.parse_args([str(SCENARIO), "--out", str(args.out), "--clock", args.clock, "--engine", "swarm",
                             "--viz", viz, *(a for o in args.overrides for a in ("--set", o))])
    code = runcmd.main(run)
    what = "the whole run" if code in (0, 1) else "what was recorded"
    print(f"{what} is in {args.out / RECORDING}: voltswarm view {args.out} shows it again", file=sys.stderr)
    return code
