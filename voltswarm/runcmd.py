"""`voltswarm run`: load and validate a scenario, run it on an engine, write summary.json and trace.csv."""

from __future__ import annotations

import argparse
import signal
import sys
import traceback
from pathlib import Path

from voltswarm.errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (see scenarios/ and docs/scenario-reference.md)")
    p.add_argument("--engine", choices=["inprocess"], default="inprocess",
                   help="inprocess: plant, agents and channel in one process (the deterministic reference)")
    p.add_argument("--clock", choices=["lockstep"], default="lockstep",
                   help="lockstep: simulated time, as fast as the computer allows")
    p.add_argument("--seed", type=int, default=None, metavar="N", help="override scenario.seed")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="directory for summary.json and trace.csv (default runs/<scenario name>)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario key by dotted path, validated like the file "
                   "(e.g. --set controller.law=paper --set network.delay_s=0.05); repeatable")
    p.add_argument("--viz", choices=["none"], default="none", help="no dashboard (the Rerun dashboard comes later)")
    p.add_argument("-q", "--quiet", action="store_true", help="print only the verdict")


def _progress(t: float, total: float) -> None:
    width = 30
    done = int(width * t / total) if total else width
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {t:7.2f} / {total:.2f} s simulated")
    sys.stderr.flush()


def _terminate(signum: int, _frame: object) -> None:
    """SIGTERM ends the run like Ctrl-C: what was recorded is written, exit status 3."""
    raise KeyboardInterrupt(f"signal {signum}")


def main(args: argparse.Namespace) -> int:
    from voltswarm import inprocess, record
    from voltswarm.scenario import load_scenario

    overrides = list(args.overrides)
    if args.seed is not None:
        if args.seed < 0:
            raise InputError("--seed", "must be an integer ≥ 0")
        overrides.append(f"scenario.seed={args.seed}")
    sc = load_scenario(args.scenario, overrides)
    out = args.out if args.out is not None else Path("runs") / sc.name
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("--out", f"cannot create {out}: {exc.strerror}") from None
    tty = sys.stderr.isatty() and not args.quiet
    signal.signal(signal.SIGTERM, _terminate)
    try:
        res = inprocess.run(sc, base_dir=Path(args.scenario).resolve().parent, progress=_progress if tty else None)
    except InputError:
        raise
    except Exception as exc:  # a component failed: say which, keep the traceback for a bug report
        tb = traceback.extract_tb(exc.__traceback__)
        where = next((f"{Path(f.filename).parent.name}/{Path(f.filename).name}:{f.lineno}" for f in reversed(tb)
                      if "voltswarm" in f.filename or "/work/" in f.filename), "?")
        print(f"error: the run could not complete: {type(exc).__name__} in {where}: {exc}", file=sys.stderr)
        return 3
    if tty:
        sys.stderr.write("\n")
    tr = res.trace
    record.write_trace(out / "trace.csv", tr["ids"], tr["links"], tr["t"], tr["v_pilot"], tr["dq_ref"], tr["x1"],
                       tr["x2"], tr["rho"], tr["dq"], tr["vn"], tr["link_up"])
    record.write_summary(out / "summary.json", res.summary)
    if not args.quiet:
        s = res.summary
        m = s["metrics"]
        print(f"{s['scenario']}: {s['sim_s']:.3f} s simulated in {s['wall_s']:.2f} s ({s['engine']}, seed {s['seed']})")
        for key in ("v_pilot_error_pct", "settling_s", "sharing_spread_pct", "rho_max", "overshoot_pct",
                    "final_error_pct"):
            if m.get(key) is not None:
                print(f"  {key:<20} {m[key]:.4g}")
        if m.get("diverged"):
            print("  the run DIVERGED")
        for w in s["warnings"]:
            print(f"  warning: {w}")
        for r in s["expect"]:
            print(f"  [{'pass' if r['passed'] else 'FAIL'}] {r['name']}: {r['value']} (limit {r['limit']})")
    print(f"{'PASS' if res.passed else 'FAIL'}: wrote {out / 'summary.json'} and {out / 'trace.csv'}")
    if not res.summary["completed"]:
        return 3
    return 0 if res.passed else 1
