"""Soak with churn: a scenario on the swarm in real time for hours, with agents killed, restarted and paused and links
failing at random, judged window by window, with every process's memory and CPU over time.

    voltswarm soak SCENARIO.toml --hours H [--window S] [--kill-every S] [--down MIN,MAX] [--pause-every S]
                   [--pause-for MIN,MAX] [--link-every S] [--link-down MIN,MAX] [--grace S] [--warmup S]
                   [--rss-tol PCT] [--rejoin-within S] [--rejoin-tol PCT] [--sample-every S] [--trace-period S]
                   [--seed N] [--set KEY=VALUE ...] [--out DIR] [--timeout S] [--secure [--certs DIR]] [-q]

The soak is the scenario made H hours long, run on the swarm with --clock realtime, its churn drawn from the
seed and added to it as ordinary [[faults]] (SIGKILL and restart, SIGSTOP and SIGCONT of agents) and
[[network.events]] (link_down) rows, after the scenario's own story is over (its duration_s): DIR/scenario.toml
is that scenario, and `voltswarm run DIR/scenario.toml --clock realtime` runs the same soak without its windows.
The leaders (the agents that regulate the pilot voltage) are never killed or paused, and one disturbance happens
at a time (voltswarm.soak.churn). The run is cut into windows of simulated time, each judged by the scenario's own
kinds of expectations (the pilot in its band, equal sharing among the live agents in the consensus, a ratio),
except within the grace time after each disturbance (voltswarm.soak.windows); a progress line per window. A thread
samples VmRSS and CPU time of the launcher and of every process it started, restarted ones included, from /proc
(voltswarm.soak.procwatch).

DIR (default runs/soak-<scenario>) gets summary.json and trace.csv as `voltswarm run` writes them, scenario.toml,
soak.json (every window, every process's samples and memory verdict, each kill's rejoin, message counts and
deadline misses; rewritten at every window), soak.md (the report) and soak.png (RSS and CPU per process, and
the windows' figures). The verdict holds when every window held, every process's resident memory stayed within
--rss-tol of its range after its warm-up, every restarted agent rejoined within --rejoin-within s of its
restarted controller's first step, and the scenario's own bounds on a whole run (band, rho_bounded, diverged)
held (summary.json; its other expectations, about the end or the last disturbance, are the windows' to judge).
Exit 0 when it held, 1 when something failed, 2 on bad input (the option is named), 3 when the run could not
complete, 130 when stopped by Ctrl-C or SIGTERM (what was recorded is written, and no process is left).
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from voltswarm import provenance
from voltswarm.errors import InputError, RunError
from voltswarm.results.summary import markdown_table
from voltswarm.runtime.timeouts import STARTUP_S
from voltswarm.scenario.limits import MAX_STEPS
from voltswarm.soak import churn
from voltswarm.soak.procwatch import Life, ProcessWatch

if TYPE_CHECKING:  # voltswarm.soak.windows (scipy.sparse, the plan) is imported when a soak runs, not by every command line
    from voltswarm.engines import RunControl
    from voltswarm.scenario.plan import RunPlan
    from voltswarm.soak.windows import Judging, Rejoin, Window, WindowJudge

DEFAULTS: dict[str, Any] = {
    "window": 60.0, "kill_every": 60.0, "down": (1.0, 5.0), "pause_every": 0.0, "pause_for": (1.5, 3.0),
    "link_every": 30.0, "link_down": (1.0, 5.0), "grace": 2.0, "rss_tol": 10.0, "rejoin_within": 1.0,
    "rejoin_tol": 1.0, "sample_every": 5.0}
RESTART_ROOM_S = 3.0  # a kill is over this long after its restart: room for its new process to come up (one standing
# by from the kill is up well within it; docs/concepts/swarm.md, Soak with churn); the churn also ends this long before
# the run, plus the grace time
MAX_SAMPLES = 2000  # per process: --sample-every grows with the run beyond this
# the kinds of the scenario's own expectations that bound a whole run, whatever the churn; the others (spread and ratio
# at the end, settling and other metrics since the last disturbance, rejoin of the last kill) are the windows' to judge
WHOLE_RUN = ("band", "rho_bounded", "diverged")


def _pair(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{text!r}: give MIN,MAX in seconds, e.g. 1,5")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give MIN,MAX in seconds, e.g. 1,5") from None
    return lo, hi


def build_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    d = DEFAULTS
    p.add_argument("scenario", metavar="SCENARIO.toml", type=Path, help="the scenario to soak (grid or double "
                   "integrator; it needs a band, spread, ratio or settling expectation to judge the windows by)")
    p.add_argument("--hours", type=float, required=True, metavar="H", help="how long the soak runs, simulated = wall "
                   "clock (it runs in real time); fractions are fine (0.1 = 6 minutes)")
    p.add_argument("--window", type=float, default=d["window"], metavar="S",
                   help=f"length of the windows the run is judged in (default {d['window']:g} s)")
    p.add_argument("--kill-every", type=float, default=d["kill_every"], metavar="S",
                   help=f"mean interval between agent kills (SIGKILL, then restart; default {d['kill_every']:g} s; "
                   "0: none)")
    p.add_argument("--down", type=_pair, default=d["down"], metavar="MIN,MAX",
                   help="how long a killed agent stays dead before its restart, drawn uniformly (default "
                   f"{d['down'][0]:g},{d['down'][1]:g} s)")
    p.add_argument("--pause-every", type=float, default=d["pause_every"], metavar="S",
                   help="mean interval between agent pauses (SIGSTOP, then SIGCONT: a hung process; default 0: none)")
    p.add_argument("--pause-for", type=_pair, default=d["pause_for"], metavar="MIN,MAX",
                   help=f"how long a pause lasts (default {d['pause_for'][0]:g},{d['pause_for'][1]:g} s)")
    p.add_argument("--link-every", type=float, default=d["link_every"], metavar="S",
                   help=f"mean interval between link outages (default {d['link_every']:g} s; 0: none)")
    p.add_argument("--link-down", type=_pair, default=d["link_down"], metavar="MIN,MAX",
                   help=f"how long a link stays down (default {d['link_down'][0]:g},{d['link_down'][1]:g} s)")
    p.add_argument("--grace", type=float, default=d["grace"], metavar="S",
                   help=f"samples this long after a disturbance are not judged (default {d['grace']:g} s)")
    p.add_argument("--warmup", type=float, default=None, metavar="S",
                   help="the warm-up: the churn starts and the windows are judged after the first S s of the run, and "
                   "each process's memory is held to --rss-tol after the first S s of its life (default: one window, "
                   "at least the scenario's own duration_s)")
    p.add_argument("--rss-tol", type=float, default=d["rss_tol"], metavar="PCT",
                   help="each process's resident memory after its warm-up must stay within this %% of its smallest "
                   f"value ((max − min)/min; default {d['rss_tol']:g} %%)")
    p.add_argument("--rejoin-within", type=float, default=d["rejoin_within"], metavar="S",
                   help="a restarted agent must be within --rejoin-tol of the others this long after its restarted "
                   f"controller's first step (default {d['rejoin_within']:g} s)")
    p.add_argument("--rejoin-tol", type=float, default=d["rejoin_tol"], metavar="PCT",
                   help=f"the x1 spread that counts as rejoined (default {d['rejoin_tol']:g} %%)")
    p.add_argument("--sample-every", type=float, default=None, metavar="S",
                   help=f"how often each process's memory and CPU are read (default {d['sample_every']:g} s, longer "
                   f"for soaks beyond {MAX_SAMPLES} samples)")
    p.add_argument("--trace-period", type=float, default=None, metavar="S",
                   help="trace.csv rows every S s instead of the scenario's trace_period_s (to keep hours of trace "
                   "smaller; the windows judge the same rows)")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="seed of the churn and of the scenario (default: the scenario's seed)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, as for voltswarm run (repeatable; not scenario.duration_s: --hours)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="where the files go (default "
                   "runs/soak-<scenario name>)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="how long the processes may take to come up (default 60 s)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines, only the verdict")
    from voltswarm.commands.run import rt_priority_argument
    from voltswarm.runtime.security import secure_arguments

    rt_priority_argument(p)
    secure_arguments(p, "with --secure: the run's certificates (`voltswarm certs DIR --agents ...`); default: a "
                     "throwaway set made for the soak and deleted after it")
    return p


# -- the soak's set-up --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Setup:
    """Everything decided before the run: the options, checked, and the churn."""

    source: Path
    name: str
    duration_s: float
    warmup_s: float  # the soak's warm-up: the scenario's own story and its settling; churn and judging from here,
    # and each process's first warmup_s are not held to the memory bound
    window_s: float
    grace_s: float
    rss_tol_pct: float
    sample_every_s: float
    seed: int
    streams: tuple[churn.Stream, ...]
    events: tuple[churn.Event, ...]
    churned: tuple[str, ...]  # agents that may be killed or paused
    leaders: tuple[str, ...]


def _positive(args: argparse.Namespace) -> None:
    """Options that must be numbers > 0 (or ≥ 0), ranges MIN ≤ MAX."""
    for opt, v in (("--hours", args.hours), ("--window", args.window), ("--rejoin-within", args.rejoin_within),
                   ("--rejoin-tol", args.rejoin_tol), ("--rss-tol", args.rss_tol)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(opt, f"{v:g}: must be > 0")
    for opt, v in (("--kill-every", args.kill_every), ("--pause-every", args.pause_every),
                   ("--link-every", args.link_every), ("--grace", args.grace)):
        if not (math.isfinite(v) and v >= 0):
            raise InputError(opt, f"{v:g}: must be ≥ 0 s (0: none)")
    for opt, v in (("--warmup", args.warmup), ("--sample-every", args.sample_every),
                   ("--trace-period", args.trace_period)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(opt, f"{v:g}: must be > 0 s")
    if args.timeout is not None:
        from voltswarm.components.shell import check_timeout

        check_timeout(args.timeout)
    for opt, (lo, hi) in (("--down", args.down), ("--pause-for", args.pause_for), ("--link-down", args.link_down)):
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise InputError(opt, f"{lo:g},{hi:g}: give 0 < MIN ≤ MAX seconds")
    if args.seed is not None and args.seed < 0:
        raise InputError("--seed", "must be an integer ≥ 0")
    if args.certs is not None and not args.secure:
        raise InputError("--certs", "is for a secure soak: add --secure")


def _overrides(args: argparse.Namespace) -> list[str]:
    out = list(args.overrides)
    for o in out:
        if o.partition("=")[0].strip() == "scenario.duration_s":
            raise InputError("--set", f"{o}: the soak's duration is --hours")
    if args.seed is not None:
        out.append(f"scenario.seed={args.seed}")
    if args.trace_period is not None:
        out.append(f"scenario.trace_period_s={args.trace_period!r}")
    return out


def _read(path: Path, overrides: list[str]) -> dict[str, Any]:
    """The scenario file as data, with the overrides applied (once it has been validated as it is, by load_plan)."""
    from voltswarm.scenario.file import apply_overrides

    data = tomllib.loads(path.read_text(encoding="utf-8"))
    apply_overrides(data, overrides)
    return data


def setup(args: argparse.Namespace) -> tuple[Setup, dict[str, Any], Any]:
    """The options checked, the base plan, the churn drawn: (setup, the soak scenario as data, the base plan)."""
    from voltswarm.scenario.plan import load_plan

    _positive(args)
    overrides = _overrides(args)
    base = load_plan(args.scenario, overrides)  # the scenario as it is, every problem named in its own file
    data = _read(args.scenario, overrides)
    duration = args.hours * 3600.0
    story = base.planned_s
    warmup = args.warmup if args.warmup is not None else max(args.window, story)
    if warmup < story:
        raise InputError("--warmup", f"{warmup:g} s is shorter than the scenario's own story (duration_s = {story:g} s), "
                         "which the warm-up holds")
    if duration <= warmup:
        raise InputError("--hours", f"{args.hours:g} h ({duration:g} s) leaves nothing after the warm-up of {warmup:g} s "
                         "(the scenario's story, then at least one window): give a longer soak")
    if duration / base.dt > MAX_STEPS:
        raise InputError("--hours", f"{args.hours:g} h is {duration / base.dt:.3g} control steps of {base.dt:g} s; "
                         f"one run holds at most {MAX_STEPS}")
    if args.window > duration:
        raise InputError("--window", f"{args.window:g} s is longer than the soak ({duration:g} s)")
    grace = args.grace
    streams = (churn.Stream(churn.KILL, args.kill_every, args.down[0], args.down[1], after_s=RESTART_ROOM_S),
               churn.Stream(churn.PAUSE, args.pause_every, args.pause_for[0], args.pause_for[1]),
               churn.Stream(churn.LINK, args.link_every, args.link_down[0], args.link_down[1]))
    opts = {churn.KILL: ("--kill-every", "--down"), churn.PAUSE: ("--pause-every", "--pause-for"),
            churn.LINK: ("--link-every", "--link-down")}
    for s in streams:
        lo_opt, range_opt = opts[s.kind]
        if s.active and s.every_s < churn.min_every_s(s, grace):
            raise InputError(lo_opt, f"{s.every_s:g} s is too short: the shortest interval (half the mean) must leave "
                             f"room for the longest outage ({range_opt} {s.down_max_s:g} s"
                             + (f", then {s.after_s:g} s for the restarted process to come up" if s.after_s else "")
                             + f") and the grace time after it (--grace {grace:g} s); give at least "
                             f"{churn.min_every_s(s, grace):g} s, or 0 for none")
        if s.active and s.down_min_s < 2 * base.dt:
            raise InputError(range_opt, f"{s.down_min_s:g} s is shorter than two control periods ({base.dt:g} s)")
    leaders = tuple(base.ids[i] for i in base.leaders)
    churned = tuple(a for a in base.ids if a not in leaders)
    if not churned and (args.kill_every or args.pause_every):
        raise InputError("--kill-every" if args.kill_every else "--pause-every",
                         f"every agent of {base.scenario} is a leader (pinned), and leaders are never killed or paused "
                         "(on the grid they regulate the pilot voltage); give 0")
    ids = base.ids
    links = tuple((ids[i], ids[j]) for i, j in base.schedule.base.edge_array.tolist())
    if args.link_every and not links:
        raise InputError("--link-every", f"{base.scenario}'s communication graph has no link; give 0")
    if any(f.target == "plant" for f in base.faults):
        raise InputError(str(args.scenario), "kills the plant server, which ends the run: a soak cannot go on past it")
    events = churn.plan_churn(streams, agents=churned, links=links, start_s=warmup, end_s=duration - RESTART_ROOM_S,
                              grace_s=grace, dt=base.dt, seed=base.seed)
    missing = [s for s in streams if s.active and not any(e.kind == s.kind for e in events)]
    if missing:  # a soak that never kills (or pauses, or drops a link) cannot say that the swarm survives it
        need = warmup + RESTART_ROOM_S + sum(1.5 * s.every_s + s.down_max_s + s.after_s + grace for s in streams
                                             if s.active)
        raise InputError("--hours", f"{args.hours:g} h leaves no room for a {missing[0].kind} after the {warmup:g} s "
                         f"warm-up (one every {missing[0].every_s:g} s on average, seed {base.seed}): a soak judges "
                         f"each active kind of disturbance at least once; give at least --hours {need / 3600:.3g} "
                         f"({need:.0f} s), or 0 for its interval ({opts[missing[0].kind][0]} 0)")
    every = args.sample_every if args.sample_every is not None else max(DEFAULTS["sample_every"],
                                                                        duration / MAX_SAMPLES)
    su = Setup(args.scenario, base.scenario, duration, warmup, args.window, grace, args.rss_tol, every, base.seed,
               streams, events, churned, leaders)
    return su, soak_scenario(data, su, args.scenario), base


def soak_scenario(data: dict[str, Any], su: Setup, source: Path) -> dict[str, Any]:
    """The scenario, su.duration_s long, with the churn added as [[faults]] and [[network.events]] rows."""
    from voltswarm.scenario.checks import resolve_case_path

    out = copy.deepcopy(data)
    meta = out.setdefault("scenario", {})
    meta["duration_s"] = su.duration_s
    meta["description"] = (f"{meta.get('description', '')} Soak: {su.duration_s / 3600:g} h with churn "
                           f"(voltswarm soak, seed {su.seed}).").strip()
    plant = out.get("plant", {})
    if isinstance(plant.get("case"), str) and plant["case"]:
        plant["case"] = str(Path(resolve_case_path(plant["case"], source.parent)).resolve()) \
            if plant["case"].endswith(".toml") or "/" in plant["case"] else plant["case"]
    faults = list(out.get("faults", []))
    faults += [e.fault_row() for e in su.events if e.kind != churn.LINK]
    if faults:
        out["faults"] = faults
    net = out.setdefault("network", {})
    events = list(net.get("events", []))
    events += [e.link_row() for e in su.events if e.kind == churn.LINK]
    if events:
        net["events"] = events
    return out


def write_scenario(data: dict[str, Any], path: Path, su: Setup) -> None:
    import tomli_w

    head = (f"# Generated by voltswarm soak from {su.source} (seed {su.seed}): the scenario {su.duration_s / 3600:g} h "
            f"long with its churn as [[faults]] and [[network.events]] rows.\n# `voltswarm run {path} --clock "
            "realtime` runs the same soak without its windows.\n")
    path.write_text(head + tomli_w.dumps(data), encoding="utf-8")


# -- memory and CPU ----------------------------------------------------------------------------------


def memory_verdict(life: Life, warmup_s: float, tol_pct: float) -> dict[str, Any]:
    """One process life's RSS after its warm-up (the first warmup_s of its life): smallest, largest, their spread
    (max − min)/min in % and whether it is within tol_pct, the trend (least squares, MiB per hour), and its CPU."""
    w = np.array(life.wall_s, dtype=np.float64)  # copies: `life` is a snapshot, these arrays are its own
    r = np.array(life.rss_kib, dtype=np.float64) / 1024.0
    c = np.array(life.cpu_s, dtype=np.float64)
    out: dict[str, Any] = {"samples": int(w.size), "lived_s": float(w[-1] - w[0]) if w.size else 0.0,
                           "rss_first_mib": float(r[0]) if r.size else None,
                           "rss_peak_mib": float(r.max()) if r.size else None,
                           "cpu_s": float(c[-1] - c[0]) if c.size else None,
                           "cpu_share": float((c[-1] - c[0]) / (w[-1] - w[0])) if w.size > 1 and w[-1] > w[0] else None}
    after = w >= (w[0] + warmup_s if w.size else 0.0)
    if after.sum() < 2:
        out.update(status="not judged", why=f"lived {out['lived_s']:.0f} s: not past its {warmup_s:g} s warm-up "
                   "with two samples")
        return out
    lo, hi = float(r[after].min()), float(r[after].max())
    drift = (hi - lo) / lo * 100.0
    span = float(w[after][-1] - w[after][0])
    slope = float(np.polyfit(w[after], r[after], 1)[0]) * 3600.0 if span > 0 else 0.0
    rise = np.diff(r[after])
    j = int(np.argmax(rise)) if rise.size else 0
    sim = np.array(life.sim_s, dtype=np.float64)[after]
    out.update(status="passed" if drift <= tol_pct else "failed", rss_min_mib=lo, rss_max_mib=hi, drift_pct=drift,
               trend_mib_per_h=slope, judged_s=span, rss_step_max_mib=float(rise[j]) if rise.size else 0.0,
               rss_step_at_sim_s=float(sim[j + 1]) if rise.size else None)
    return out


def _samples(life: Life) -> dict[str, list[float]]:
    return {"wall_s": [round(v, 3) for v in life.wall_s], "sim_s": [round(v, 3) for v in life.sim_s],
            "rss_mib": [round(v / 1024.0, 3) for v in life.rss_kib], "cpu_s": [round(v, 3) for v in life.cpu_s]}


# -- the report --------------------------------------------------------------------------------------


@dataclass
class Outcome:
    """What soak.json and soak.md say."""

    su: Setup
    judging: Judging
    judge: WindowJudge
    watch: ProcessWatch
    summary: Any  # Summary | None (None: no summary, the run did not start)
    stop: str  # running, end, diverged, interrupted, error
    error: str | None
    command: str
    stamp: str  # when, at which commit, on which machine, by which command (voltswarm.provenance)

    def processes(self) -> list[dict[str, Any]]:
        return [{"name": x.name, "life": x.life, "pid": x.pid, "memory": memory_verdict(x, self.su.warmup_s,
                                                                                       self.su.rss_tol_pct),
                 "samples": _samples(x)} for x in self.watch.snapshot()]

    def rejoins(self) -> list[Rejoin]:
        t = self.judge.sim_s
        return [r for r in self.judge.rejoins if r.restart_s <= t + 1e-9]

    def criteria(self, procs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        from voltswarm.soak.windows import rejoin_summary

        su, j = self.su, self.judging
        ws = self.judge.windows
        failed = [w for w in ws if w.status == "fail"]
        judged = [w for w in ws if w.status != "not judged"]
        out = [{"name": "windows", "passed": not failed and bool(judged),
                "text": f"{len(judged) - len(failed)} of {len(judged)} judged windows held"
                + (f" (failed: {', '.join(str(w.index) for w in failed[:20])})" if failed else "")
                + (f"; {len(ws) - len(judged)} not judged" if len(ws) > len(judged) else "")}]
        mem = [p for p in procs if p["memory"]["status"] != "not judged"]
        bad = [p for p in mem if p["memory"]["status"] == "failed"]
        worst = max(mem, key=lambda p: p["memory"]["drift_pct"], default=None)
        text = f"{len(mem) - len(bad)} of {len(mem)} process lives within {su.rss_tol_pct:g} % after a {su.warmup_s:g} s " \
            "warm-up"
        if worst is not None:
            text += f" (largest: {_label(worst)} {worst['memory']['drift_pct']:.2g} %)"
        if len(procs) > len(mem):
            text += f"; {len(procs) - len(mem)} too short to judge"
        if self.watch.failure:
            text += f"; the sampler failed: {self.watch.failure}"
        out.append({"name": "memory", "passed": bool(mem) and not bad and not self.watch.failure, "text": text})
        rj = self.rejoins()
        late = [r for r in rj if r.ok is False]
        rs = rejoin_summary(rj)
        text = f"{sum(1 for r in rj if r.ok)} of {len(rj)} restarted agents within {j.rejoin_tol_pct:g} % of the " \
            f"others within {j.rejoin_max_s:g} s of their restarted controller's first step"
        if rs["rejoin_max_s"] is not None:
            text += f" (largest {rs['rejoin_max_s']:.3g} s)"
        if late:
            text += "; " + "; ".join(f"agent {r.agent} at {r.restart_s:g} s: {r.why}" for r in late[:5])
        unjudged = [r for r in rj if r.ok is None]
        if unjudged:
            text += f"; {len(unjudged)} not judged ({unjudged[0].why or 'not decided'})"
        out.append({"name": "rejoin", "passed": not late, "text": text})
        s = self.summary
        if s is not None:
            whole = [e for e in s.expect if e.kind in WHOLE_RUN]
            bad_ex = [e for e in whole if e.status == "failed"]
            other = [e for e in s.expect if e.kind not in WHOLE_RUN]
            out.append({"name": "scenario expectations", "passed": s.completed and not bad_ex,
                        "text": f"{len(whole) - len(bad_ex)} of {len(whole)} of the scenario's own bounds over the "
                        f"whole run held ({', '.join(WHOLE_RUN)}; summary.json)"
                        + ("" if s.completed else ", not all judged: the run did not complete")
                        + "".join(f"; {e.name}: {e.text}" for e in bad_ex)
                        + (f"; its {len(other)} others ({', '.join(sorted({e.kind for e in other}))}) are about the end "
                           "or the last disturbance, which the churn makes its own: in summary.json, not judged here"
                           if other else "")})
        out.append({"name": "completed", "passed": self.stop in ("end",),
                    "text": {"end": "ran to the end", "diverged": "a state diverged", "interrupted": "interrupted",
                             "running": "running"}.get(self.stop, f"could not complete: {self.error}")})
        return out

    def verdict(self, crit: list[dict[str, Any]]) -> str:
        if self.stop == "running":
            return "running"
        if self.stop == "interrupted":
            return "interrupted"
        if self.stop == "error":
            return "error"
        return "pass" if all(c["passed"] for c in crit) else "fail"

    def to_json(self) -> dict[str, Any]:
        from voltswarm.soak.windows import rejoin_summary

        su = self.su
        procs = self.processes()
        crit = self.criteria(procs)
        s = self.summary.to_json() if self.summary is not None else None
        churn_doc = {"start_s": su.warmup_s, "grace_s": su.grace_s, "churned_agents": list(su.churned),
                     "leaders": list(su.leaders),
                     "streams": [{"kind": st.kind, "every_s": st.every_s, "down_s": [st.down_min_s, st.down_max_s]}
                                 for st in su.streams],
                     "counts": {k: sum(1 for e in su.events if e.kind == k) for k in churn.KINDS},
                     "events": [{"kind": e.kind, "target": e.target, "t_s": e.t_s, "until_s": e.until_s}
                                for e in su.events]}
        timing = s["timing"] if s is not None else None
        return {
            "command": self.command, "stamp": self.stamp, "scenario": su.name, "source": str(su.source), "seed": su.seed,
            "hours": su.duration_s / 3600.0, "duration_s": su.duration_s, "window_s": su.window_s,
            "judge_from_s": self.judging.judge_from_s, "grace_s": su.grace_s, "warmup_s": su.warmup_s,
            "rss_tol_pct": su.rss_tol_pct, "sample_every_s": su.sample_every_s,
            "samples_t0_monotonic_s": self.watch.t0, "sampler_failure": self.watch.failure,
            "checks": self.judging.checks,
            "limits": {"band_pct": self.judging.band_pct, "settle_pct": self.judging.settle_pct,
                       "spread_max_pct": self.judging.spread_max_pct},
            "verdict": self.verdict(crit), "stop": self.stop, "error": self.error,
            "sim_s": self.judge.sim_s, "criteria": crit, "churn": churn_doc,
            "windows": [w.to_json() for w in self.judge.windows],
            "rejoins": [r.to_json() for r in self.rejoins()], "rejoin": rejoin_summary(self.rejoins()),
            "faults": s["faults"] if s is not None else None,
            "comm": s["comm"] if s is not None else None,
            "messages": _messages(timing) if timing is not None else None,
            "deadline_misses": ({"total": timing["deadline_misses"], "pct": timing["deadline_miss_pct"],
                                 "by_agent": timing["misses_by_agent"]} if timing is not None else None),
            "processes": procs}


def _label(p: dict[str, Any]) -> str:
    return p["name"] if p["life"] == 1 else f"{p['name']} (life {p['life']})"


def _messages(timing: dict[str, Any]) -> dict[str, int]:
    """Messages timed on arrival per topic (summary.json timing.latency_us.*.n): measurements plant → agents, set
    points agent → plant, states agent → agent."""
    return {t: int(v["n"]) for t, v in timing["latency_us"].items()}


def _f(v: float | None, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}g}"


def markdown(doc: dict[str, Any]) -> str:
    """soak.md: the verdict, the criteria, the churn, the windows, the processes, the rejoins."""
    lines = [f"# Soak of {doc['scenario']}: {doc['verdict'].upper()}", "",
             doc["stamp"], "",
             f"{doc['hours']:g} h ({doc['duration_s']:g} s) on the swarm in real time, seed {doc['seed']}; reached "
             f"{doc['sim_s']:.1f} s ({doc['stop']}). Windows of {doc['window_s']:g} s, judged from "
             f"{doc['judge_from_s']:g} s (after the warm-up: the scenario's own story and its settling), not within "
             f"{doc['grace_s']:g} s after "
             "a disturbance. Each window checks:", ""]
    lines += [f"- {c}" for c in doc["checks"]]
    lines += ["", "## Criteria", ""]
    lines += markdown_table(["criterion", "held", "what"], [[c["name"], "yes" if c["passed"] else "**no**", c["text"]]
                                                           for c in doc["criteria"]])
    ch = doc["churn"]
    lines += ["", "## Churn", "",
              f"From {ch['start_s']:g} s, one disturbance at a time; leaders never killed or paused "
              f"({', '.join(ch['leaders']) or 'none'}); agents churned: {', '.join(ch['churned_agents']) or 'none'}.", ""]
    rows = [[st["kind"], f"{st['every_s']:g} s" if st["every_s"] else "off",
             f"{st['down_s'][0]:g}–{st['down_s'][1]:g} s", str(ch["counts"][st["kind"]])] for st in ch["streams"]]
    lines += markdown_table(["kind", "mean interval", "out for", "planned"], rows)
    lines += ["", "## Windows", ""]
    rows = []
    for w in doc["windows"]:
        rows.append([str(w["index"]), f"{w['t0_s']:g}–{w['t1_s']:g}", w["status"] + (" (partial)" if w["partial"] else ""),
                     f"{w['judged']}/{w['samples']}", _f(w["pilot_dev_max_pct"]), _f(w["settle_err_max_pct"]),
                     _f(w["spread_max_pct"]), str(len(w["disturbances"])),
                     _f(w["deadline_miss_pct"]) + (" (overloaded)" if w["overloaded"] else ""),
                     "; ".join(w["failures"])[:300]])
    lines += markdown_table(["window", "t (s)", "status", "judged samples", "pilot dev max (%)", "settle err max (%)",
                             "spread max (%)", "disturbances", "deadline misses (%)", "why"], rows)
    lines += ["", "## Processes", "",
              f"Resident memory (VmRSS) and CPU time (utime + stime) from /proc every {doc['sample_every_s']:g} s; "
              f"after a warm-up of {doc['warmup_s']:g} s of each process's life, (max − min)/min must stay within "
              f"{doc['rss_tol_pct']:g} %.", ""]
    rows = []
    for p in doc["processes"]:
        m = p["memory"]
        step = (f"+{m['rss_step_max_mib']:.3g} at {m['rss_step_at_sim_s']:.0f} s"
                if m.get("rss_step_at_sim_s") is not None and m["rss_step_max_mib"] > 0 else "–")
        rows.append([_label(p), str(p["pid"]), f"{m['lived_s']:.0f}", _f(m["rss_first_mib"], 4),
                     _f(m.get("rss_min_mib"), 4), _f(m.get("rss_max_mib"), 4), _f(m.get("drift_pct"), 2), step,
                     _f(m.get("trend_mib_per_h"), 2), _f(m["cpu_share"], 2), m["status"]])
    lines += markdown_table(["process", "pid", "lived (s)", "RSS first (MiB)", "min after warm-up", "max after warm-up",
                             "drift (%)", "largest rise between samples (MiB, at)", "trend (MiB/h)", "CPU (cores)",
                             "memory"], rows)
    rj = doc["rejoin"]
    lines += ["", "## Restarted agents", "",
              f"{rj['back_in_time']} of {rj['kills']} back in time; first step of the restarted controller "
              f"{_f(rj['first_step_after_restart_median_s'])} s after its restart (median; largest "
              f"{_f(rj['first_step_after_restart_max_s'])} s: the new process's start), then within the tolerance of "
              f"the others after {_f(rj['rejoin_median_s'])} s (median; largest {_f(rj['rejoin_max_s'])} s).", ""]
    rows = [[r["agent"], f"{r['killed_s']:g}", f"{r['restart_s']:g}", _f(r["first_step_after_restart_s"]),
             _f(r["rejoin_s"]), {True: "yes", False: "**no**", None: "–"}[r["ok"]], r["why"]] for r in doc["rejoins"]]
    lines += markdown_table(["agent", "killed (s)", "restarted (s)", "first step after (s)", "rejoined after (s)",
                             "in time", "why"], rows)
    if doc["faults"]:
        ups = [f["up_s"] for f in doc["faults"] if f["up_s"] is not None]
        if ups:
            lines += ["", f"A restarted process took {min(ups):.2f}–{max(ups):.2f} s from its start to its liveliness "
                      "token (summary.json `faults`: interpreter, imports, session, configuration)."]
    if doc["comm"] is not None:
        c, m, dm = doc["comm"], doc["messages"], doc["deadline_misses"]
        lines += ["", "## Messages and deadlines", "",
                  f"Neighbour states over the links (agents alive at the end; a killed process's counters die with it): "
                  f"{c['sent']} sent, {c['delivered']} delivered, {c['dropped']} dropped, {c['rejected']} rejected "
                  f"{c['rejected_by'] or ''}. Timed on arrival: {m['meas']} measurements, {m['sp']} set points, "
                  f"{m['state']} states. Deadline misses: {dm['total']} ({dm['pct']:.3g} % of agent-steps)."]
    return "\n".join(lines) + "\n"


def figure(doc: dict[str, Any], path: Path) -> None:
    """soak.png: RSS and CPU share per process over simulated time, and each window's figures against its limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    cmap = plt.get_cmap("tab10")
    names = list(dict.fromkeys(p["name"] for p in doc["processes"]))
    for p in doc["processes"]:
        s = p["samples"]
        color = cmap(names.index(p["name"]) % 10)
        t = np.array(s["sim_s"])
        axes[0].plot(t, s["rss_mib"], color=color, linewidth=1.0, label=p["name"] if p["life"] == 1 else None)
        wall, cpu = np.array(s["wall_s"]), np.array(s["cpu_s"])
        if wall.size > 1:
            share = np.diff(cpu) / np.maximum(np.diff(wall), 1e-9)
            axes[1].step(t[1:], share, where="pre", color=color, linewidth=0.8)
    axes[0].set_ylabel("resident memory (MiB)")
    axes[0].legend(fontsize=7, ncol=4, loc="upper left")
    axes[1].set_ylabel("CPU (cores)")
    axes[0].set_title("the churn at the top: kills red, link outages grey", fontsize=8, loc="right")
    for e in doc["churn"]["events"]:  # the churn as a rug at the top of the memory panel: kills red, links grey
        axes[0].axvline(e["t_s"], ymin=0.97, ymax=1.0, color="red" if e["kind"] == churn.KILL else "grey",
                        linewidth=0.8)
    ws = doc["windows"]
    mid = [(w["t0_s"] + w["t1_s"]) / 2 for w in ws]
    ax = axes[2]
    floor = 1e-14  # a window's figure of exactly 0 is drawn at the floor of the log scale

    def series(key: str) -> list[float]:
        return [max(w[key], floor) if w[key] is not None else np.nan for w in ws]

    ax.plot(mid, series("pilot_dev_max_pct"), "o-", markersize=3, color="C0", label="largest pilot deviation (%)")
    ax.plot(mid, series("spread_max_pct"), "s-", markersize=3, color="C1", label="largest ΔQ/α spread (%)")
    ax.plot(mid, series("settle_err_max_pct"), "^-", markersize=3, color="C2", label="largest error to the step (%)")
    for key, tint in (("band_pct", "C0"), ("spread_max_pct", "C1"), ("settle_pct", "C2")):
        if doc["limits"].get(key) is not None:
            ax.axhline(doc["limits"][key], color=tint, linestyle="--", linewidth=0.8)
    ax.set_yscale("log")
    ax.set_ylabel("per window (dashed: limits)")
    misses = ax.twinx()
    pct = [w["deadline_miss_pct"] if w["deadline_miss_pct"] is not None else np.nan for w in ws]
    misses.step([w["t0_s"] for w in ws] + [ws[-1]["t1_s"]] if ws else [], pct + pct[-1:], where="post", color="grey",
                linewidth=0.8)
    misses.set_ylabel("deadline misses (%, grey)")
    misses.set_ylim(0, 100)
    for w in ws:
        if w["status"] == "fail":
            for a in axes:
                a.axvspan(w["t0_s"], w["t1_s"], color="red", alpha=0.12)
    ax.set_xlabel("simulated time (s) (real time: the wall clock after the start)")
    ax.legend(fontsize=7, loc="upper left")
    for a in axes:
        a.grid(True, alpha=0.3)
    fig.suptitle(f"soak of {doc['scenario']}: {doc['verdict']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# -- the command -------------------------------------------------------------------------------------


def _line(w: Window, n: int, judging: Judging, watch: ProcessWatch) -> str:
    """The progress line of a window that closed."""
    parts = [f"window {w.index + 1}/{n} [{w.t0_s:g}, {w.t1_s:g}) s: {w.status.upper()}"]
    if w.pilot_dev_max_pct is not None:
        parts.append(f"pilot ≤ {w.pilot_dev_max_pct:.2g} % (±{judging.band_pct:g})")
    if w.settle_err_max_pct is not None:
        parts.append(f"error ≤ {w.settle_err_max_pct:.2g} % ({judging.settle_pct:g})")
    if w.spread_max_pct is not None:
        parts.append(f"spread ≤ {w.spread_max_pct:.2g} % ({judging.spread_max_pct:g})")
    parts.append(f"{len(w.disturbances)} disturbances")
    if w.miss_pct is not None:
        parts.append(f"misses {w.miss_pct:.0f} %" + (" (overloaded: not real time)" if w.overloaded else ""))
    rss = watch.latest()
    if rss:
        parts.append("RSS " + " ".join(f"{k} {v:.0f}" for k, v in rss.items()) + " MiB")
    text = "; ".join(parts)
    return text + "".join(f"\n    {f}" for f in w.failures)


def main(args: argparse.Namespace) -> int:
    from voltswarm.commands.run import stop_on_signals
    from voltswarm.engines import RunControl

    control = RunControl()
    stop_on_signals(control)
    try:
        return _main(args, control)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _prepare(args: argparse.Namespace) -> tuple[Setup, RunPlan, Judging, Path]:
    """Everything checked and written before the run: the setup, the soak's plan, its judging, the output folder."""
    from voltswarm.commands.run import check_fits
    from voltswarm.scenario.plan import load_plan
    from voltswarm.soak.windows import Judging

    su, data, _ = setup(args)
    out = args.out if args.out is not None else Path("runs") / f"soak-{su.name}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("--out", f"cannot create {out}: {exc.strerror}") from None
    write_scenario(data, out / "scenario.toml", su)
    plan = load_plan(out / "scenario.toml")
    check_fits(plan)
    judging = Judging.of(plan, window_s=su.window_s, judge_from_s=su.warmup_s, grace_s=su.grace_s,
                         rejoin_tol_pct=args.rejoin_tol, rejoin_max_s=args.rejoin_within)
    if not judging.judges_anything:
        raise InputError(str(args.scenario), "has no expectation a soak can judge its windows by: give it a band or "
                         "spread expectation (grid), a ratio, or a settling_s/final_error_pct metric (double "
                         "integrator); see docs/concepts/swarm.md, Soak")
    return su, plan, judging, out


def _announce(su: Setup, out: Path, n_win: int) -> None:
    counts = {k: sum(1 for e in su.events if e.kind == k) for k in churn.KINDS}
    print(f"soak of {su.name} for {su.duration_s / 3600:g} h ({su.duration_s:g} s) in real time, seed {su.seed}: "
          f"{counts['kill']} kills, {counts['pause']} pauses (agents {', '.join(su.churned) or 'none'}; leaders "
          f"{', '.join(su.leaders) or 'none'} never), {counts['link']} link outages, after a warm-up of "
          f"{su.warmup_s:g} s; {n_win} windows of {su.window_s:g} s, grace {su.grace_s:g} s; writing {out}/",
          file=sys.stderr)


def _write(outcome: Outcome, out: Path, figure_too: bool = False) -> dict[str, Any]:
    """soak.json and soak.md of what is recorded so far (and soak.png at the end)."""
    from voltswarm.results.sinks import write_json

    doc = outcome.to_json()
    write_json(out / "soak.json", doc)
    (out / "soak.md").write_text(markdown(doc), encoding="utf-8")
    if figure_too:
        try:
            figure(doc, out / "soak.png")
        except Exception as exc:  # the figure is a convenience: its failure must not hide the verdict
            print(f"warning: soak.png was not drawn: {type(exc).__name__}: {exc}", file=sys.stderr)
    return doc


def _main(args: argparse.Namespace, control: RunControl) -> int:
    from voltswarm.commands.run import scheduling_of
    from voltswarm.engines import swarm
    from voltswarm.results.sinks import RunRecorder
    from voltswarm.soak.windows import WindowJudge, n_windows

    scheduling = scheduling_of(args, realtime=True)
    su, plan, judging, out = _prepare(args)
    if control.stop is not None:
        print(f"interrupted ({control.stop}) before the soak started; nothing was run", file=sys.stderr)
        return 130
    command = getattr(args, "command_line", "voltswarm soak")
    n_win = n_windows(su.duration_s, su.window_s)
    if not args.quiet:
        _announce(su, out, n_win)
    watch = ProcessWatch(su.sample_every_s)
    box: list[Outcome] = []

    def on_window(w: Window) -> None:
        if not args.quiet:
            print(_line(w, n_win, judging, watch), file=sys.stderr, flush=True)
        if box:
            _write(box[0], out)

    judge = WindowJudge(plan, judging, on_window)
    watch.sim_s = lambda: judge.sim_s
    outcome = Outcome(su, judging, judge, watch, None, "running", None, command, provenance.stamp(command))
    box.append(outcome)
    t0 = time.monotonic()
    watch.start()
    try:
        summary = swarm.run(plan, [RunRecorder(out), judge], control, "realtime",
                            startup_timeout_s=args.timeout if args.timeout is not None else STARTUP_S,
                            secure=args.secure, certs=args.certs, scheduling=scheduling)
        outcome.summary, outcome.stop = summary, summary.stop
    except RunError as exc:  # the engine ended the sinks first: the judge has the summary of what was recorded
        outcome.stop, outcome.error, outcome.summary = "error", str(exc), judge.summary
    finally:
        watch.stop()
    if control.stop is not None and outcome.stop != "error":
        outcome.stop = "interrupted"
    doc = _write(outcome, out, figure_too=True)
    return _verdict(doc, out, su, time.monotonic() - t0)


def _verdict(doc: dict[str, Any], out: Path, su: Setup, wall: float) -> int:
    """Print the criteria and the verdict; the exit status."""
    for c in doc["criteria"]:
        print(f"  [{'pass' if c['passed'] else 'FAIL'}] {c['name']}: {c['text']}")
    files = f"{out}/soak.json, soak.md, soak.png, summary.json, trace.csv and scenario.toml"
    if doc["verdict"] == "interrupted":
        print(f"INTERRUPTED at {doc['sim_s']:.1f} of {su.duration_s:g} s ({wall:.0f} s wall): wrote what was recorded "
              f"to {files}")
        return 130
    if doc["verdict"] == "error":
        print(f"ERROR: the soak could not complete: {doc['error']}; wrote what was recorded to {files}")
        return 3
    print(f"{doc['verdict'].upper()}: soak of {su.name}, {su.duration_s:g} s in {wall:.0f} s; wrote {files}")
    return 0 if doc["verdict"] == "pass" else 1
