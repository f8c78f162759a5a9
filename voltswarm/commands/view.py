"""`voltswarm view RUN_DIR`: reopen a run's saved dashboard (RUN_DIR/recording.rrd, from `voltswarm run --viz ...`).

The native viewer where a display exists, else (or with --web) the web viewer served on 127.0.0.1, whose
URL is printed. It stays open until the window is closed or Ctrl-C; exit 0 then, 2 on bad input.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from types import FrameType

from voltswarm.results.sinks import RECORDING


def build_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a run directory holding recording.rrd")
    p.add_argument("--web", action="store_true", help="the web viewer on 127.0.0.1 even where a display exists")


def main(args: argparse.Namespace) -> int:
    from voltswarm.viz import viewer as vw

    rrd = args.run_dir / RECORDING
    if not rrd.is_file():
        hint = ("it holds a run recorded without a dashboard: run it again with --viz save"
                if (args.run_dir / "summary.json").is_file() else "give the directory of a run (its --out)")
        print(f"error: input RUN_DIR: {rrd} does not exist; {hint}", file=sys.stderr)
        return 2
    web = args.web or not vw.has_display()
    try:
        viewer = vw.start(web=web, files=(rrd,))
    except vw.ViewerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stop: list[int] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"showing {rrd} at {viewer.web_url or 'the native viewer'}: press Ctrl-C to close it", file=sys.stderr)
        while viewer.alive() and not stop:
            time.sleep(0.2)
    finally:
        viewer.stop()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
