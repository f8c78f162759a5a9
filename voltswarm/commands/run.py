"""`voltswarm run`: load, validate and plan a scenario, run it on an engine, stream trace.csv and summary.json.

Ctrl-C or SIGTERM asks the engine to stop at its next step; what was recorded is written, summary.json
says `completed: false`, and the exit status is 3 (130 if the run had not started). A second Ctrl-C
stops at once (the files are still closed with what they hold).
"""

from __future__ import annotations

import argparse
import os
import secrets
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from voltswarm.engines import CLOCKS, ENGINES, RunControl
from voltswarm.errors import InputError, RunError
from voltswarm.results.sinks import RECORDING
from voltswarm.results.summary import Metrics, Summary, TimingSummary, number
from voltswarm.runtime import rtsched
from voltswarm.runtime.clock import REALTIME
from voltswarm.runtime.security import secure_arguments
from voltswarm.runtime.timeouts import RECORD_STARTUP_S, STARTUP_S

if TYPE_CHECKING:
    from voltswarm.results.sinks import Sink
    from voltswarm.scenario.plan import RunPlan

EXAMPLE = "--set controller.law=fixed --set network.loss=0.1"
RECORD_LISTEN = "tcp/127.0.0.1:7447"
VIZ = ("none", "save", "serve", "spawn")
PROCESSES_PER_CORE = 4  # more agent processes per core than this: the run says how slow that is
LABELS = {"v_pilot_error_pct": "pilot voltage error", "settling_s": "settling time", "sharing_spread_pct":
          "ΔQ/α spread", "rho_max": "largest ρ", "overshoot_pct": "overshoot", "final_error_pct": "final error"}


def _scenario_arguments(p: argparse.ArgumentParser) -> None:
    """What `run` and `record` both take: the scenario, its overrides, where the results go, -q."""
    p.add_argument("scenario", metavar="SCENARIO", help="a scenario file (docs/reference/scenario.md), or a shipped "
                   "scenario's name (`voltswarm scenarios` lists them)")
    p.add_argument("--seed", type=int, default=None, metavar="N", help="override scenario.seed")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="directory for summary.json and trace.csv (default runs/<scenario name>)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help=f"override one scenario key by dotted path, validated like the file (e.g. {EXAMPLE} on "
                   "paper-s2, which still passes); repeatable")
    p.add_argument("-q", "--quiet", action="store_true", help="print only the verdict")
    p.add_argument("--clock", choices=CLOCKS, default="lockstep",
                   help="lockstep: simulated time, as fast as the computer allows, deterministic; realtime (swarm): "
                   "paced to the wall clock, each set point due before the next control step begins")


def add_arguments(p: argparse.ArgumentParser) -> None:
    _scenario_arguments(p)
    p.add_argument("--engine", choices=sorted(ENGINES), default="swarm",
                   help="; ".join(f"{e.name}: {e.help}" for e in ENGINES.values()))
    p.add_argument("--viz", choices=VIZ, default="none",
                   help="the Rerun dashboard: serve: the web viewer on 127.0.0.1 (its URL is printed), live, and "
                   "kept open after the run until Ctrl-C; spawn: the native viewer (needs a display); save: no "
                   "viewer; every one of them also saves the whole run as recording.rrd next to summary.json "
                   "(voltswarm view DIR reopens it); none (default): no dashboard")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help=f"swarm: how long the processes may take to come up (default {STARTUP_S:g} s)")
    p.add_argument("--on-crash", choices=("continue", "stop"), default=None,
                   help="swarm in real time: when an agent or the topology controller dies without the scenario's "
                   "faults saying so, continue (default): the others go on to the planned end as after a scripted "
                   "kill, summary.json lists it under crashes, and the run exits 3 naming it; stop: the run ends at "
                   "once, exit 3. The plant server's death, and any in lockstep, end the run at once")
    rt_priority_argument(p, "swarm: ")
    secure_arguments(p, "swarm: the run's certificates (`voltswarm certs DIR --agents ...`), with every "
                     "component's key; default: a throwaway set made for this run in memory, never written to disk",
                     default_on=True)
    p.add_argument("--insecure", action="store_true",
                   help="swarm: plain TCP and no access control, instead of the default mutual TLS; any local process "
                   "can then put on the run's keys, though never make it do what its plan does not have "
                   "(docs/concepts/security.md)")


def rt_priority_argument(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """--rt-priority auto|off|N, for run, soak and the benches (`voltswarm.runtime.rtsched`)."""
    p.add_argument("--rt-priority", default=rtsched.AUTO, metavar="auto|off|N",
                   help=f"{prefix}run the plant server (at N + 1), the topology controller and the agents (at N) under "
                   f"Linux's real-time scheduling (SCHED_FIFO), the launcher at N too; auto (default): in real time at "
                   f"{rtsched.DEFAULT} where this user may, else at normal priority with a note saying how to allow it, "
                   "and normal priority in lockstep; off: normal priority "
                   "(docs/concepts/swarm.md, Real-time scheduling)")


def scheduling_of(args: argparse.Namespace, realtime: bool) -> rtsched.Scheduling:
    """The swarm's scheduling from --rt-priority (InputError for a priority this user may not have), printing the
    note of an auto that is not permitted in real time (a run misses more deadlines without it)."""
    scheduling, note = rtsched.resolve(rtsched.parse(args.rt_priority), realtime)
    if note is not None and not getattr(args, "quiet", False):
        print(f"note: {note}", file=sys.stderr)
    return scheduling




def add_record_arguments(p: argparse.ArgumentParser) -> None:
    _scenario_arguments(p)
    p.add_argument("--run-id", required=True, help="the run's id, which every component is given too (1–64 letters, "
                   "digits, '_', '.', '-')")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"where the components connect (default {RECORD_LISTEN}; repeatable; an address other than "
                   "127.0.0.1 lets other hosts join)")
    p.add_argument("--timeout", type=float, default=RECORD_STARTUP_S, metavar="S",
                   help=f"how long to wait for every component to come up (default {RECORD_STARTUP_S:g} s)")
    secure_arguments(p, "with --secure: the run's certificates: ca.pem, every component's <name>.pem and "
                     "coordinator.key (`voltswarm certs DIR --agents ...`)")


def _progress(t: float, total: float) -> None:
    width = 30
    done = int(width * t / total) if total else width
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {t:7.2f} / {total:.2f} s simulated")
    sys.stderr.flush()


def stop_on_signals(control: RunControl) -> None:
    """SIGINT and SIGTERM ask the run to stop; a second one raises KeyboardInterrupt at once."""

    def handler(signum: int, _frame: FrameType | None) -> None:
        if control.stop is not None:
            raise KeyboardInterrupt
        control.stop = signal.Signals(signum).name

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def main(args: argparse.Namespace) -> int:
    """`voltswarm run`."""
    no_faults = None if args.engine == "swarm" else (
        "swarm only: the in-process engine has no processes to kill or pause; run it with --engine swarm")
    return _main(args, _engine_of(args), no_faults)


def record_main(args: argparse.Namespace) -> int:
    """`voltswarm record`: the coordinator and recorder of a swarm run whose components start elsewhere."""
    from voltswarm.runtime import wire
    if not wire.NAME.match(args.run_id):
        raise InputError("--run-id", f"{args.run_id!r}: use 1–64 letters, digits, '_', '.' or '-'")
    from voltswarm.components.shell import check_endpoints, check_secure_options, check_timeout

    check_timeout(args.timeout)

    check_secure_options(args.secure, args.certs, certs_required=True)  # the components elsewhere need the same CA
    listen = list(args.listen) or [RECORD_LISTEN.replace("tcp/", "tls/") if args.secure else RECORD_LISTEN]
    check_endpoints(args.secure, listen=listen)

    def engine(plan: RunPlan, sinks: list[Sink], control: RunControl) -> Summary:
        from voltswarm.engines import swarm

        if not args.quiet:
            print(f"recording run {args.run_id} of {plan.scenario}: waiting up to {args.timeout:g} s for the plant, "
                  f"the topology controller and agents {', '.join(plan.ids)} to connect to {', '.join(listen)}",
                  file=sys.stderr)
        return swarm.record(plan, sinks, control, run_id=args.run_id, listen=listen, startup_timeout_s=args.timeout,
                            clock=args.clock, certs=args.certs)

    return _main(args, engine, "need the launcher, which starts the processes: run the scenario with voltswarm run "
                 "(voltswarm record only records processes started elsewhere)")


Engine = Callable[["RunPlan", "list[Sink]", RunControl], Summary]
AGENT_PROCESS_MIB = 180  # MiB: the peak resident memory of one agent process, the top of README's Measured range


def check_fits(plan: RunPlan) -> None:
    """A swarm whose agent processes would not fit in this machine's memory is refused before anything starts."""
    need, have = len(plan.ids) * AGENT_PROCESS_MIB, _available_mib()
    if have is not None and need > have:
        raise InputError("--engine", f"swarm: {len(plan.ids)} agent processes need about {need / 1024:.0f} GiB "
                         f"({AGENT_PROCESS_MIB} MiB each, measured), and this machine has {have / 1024:.0f} GiB "
                         "available; run the same plan in one process with --engine inprocess")


def _available_mib() -> float | None:
    """Memory available to new processes (MiB), from /proc/meminfo; None where it cannot be read."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def _engine_of(args: argparse.Namespace) -> Engine:
    from voltswarm.components.shell import check_secure_options, check_timeout

    timeout = STARTUP_S if args.timeout is None else args.timeout
    if args.timeout is not None and args.engine != "swarm":
        raise InputError("--timeout", "is for the swarm engine (--engine swarm)")
    check_timeout(timeout)
    if (args.secure or args.certs is not None) and args.engine != "swarm":
        raise InputError("--secure" if args.secure else "--certs", "is for the swarm engine (--engine swarm): the "
                         "in-process engine has no links to secure")

    if args.insecure and (args.secure or args.certs is not None):
        raise InputError("--insecure", "and --secure or --certs contradict each other: give one")
    secure = args.engine == "swarm" and not args.insecure  # a swarm run is secure unless the user says otherwise
    check_secure_options(secure, args.certs, certs_required=False)  # without --certs: a throwaway set
    priority = rtsched.parse(args.rt_priority)
    if isinstance(priority, int) and args.engine != "swarm":
        raise InputError("--rt-priority", "is for the swarm engine (--engine swarm): the in-process engine is this "
                         "one process (run it under chrt to give it a real-time priority)")
    scheduling = scheduling_of(args, realtime=args.clock == "realtime") if args.engine == "swarm" else rtsched.NORMAL
    if args.on_crash is not None and (args.engine != "swarm" or args.clock != "realtime"):
        raise InputError("--on-crash", "is for the swarm engine in real time (--clock realtime): in lockstep every "
                         "step waits for every component, so any death ends the run")
    if args.clock not in ENGINES[args.engine].clocks:
        raise InputError("--clock", f"{args.clock}: the {args.engine} engine has only "
                         f"{', '.join(ENGINES[args.engine].clocks)}; the swarm engine (--engine swarm) runs in real time")

    def engine(plan: RunPlan, sinks: list[Sink], control: RunControl) -> Summary:
        if args.engine == "swarm":
            from voltswarm.engines import swarm

            cores = os.cpu_count() or 1
            if len(plan.ids) > PROCESSES_PER_CORE * cores and not args.quiet:
                print(f"note: {len(plan.ids)} agent processes on {cores} cores run far slower than real time "
                      "(docs/concepts/swarm.md, Speed); --engine inprocess runs the same plan in one process, with the "
                      "same trace", file=sys.stderr)
            return swarm.run(plan, sinks, control, args.clock, startup_timeout_s=timeout, secure=secure,
                             certs=args.certs, scheduling=scheduling, on_crash=args.on_crash or "continue")
        return ENGINES[args.engine].run(plan, sinks, control, args.clock)

    return engine


def _main(args: argparse.Namespace, engine: Engine, no_faults: str | None) -> int:
    """Run the scenario on `engine`; no_faults: why this engine refuses a scenario's [[faults]] (None: it runs them)."""
    control = RunControl()
    stop_on_signals(control)  # first, so that a Ctrl-C while the plan loads is a clean stop too
    try:
        return _run(args, control, engine, no_faults)
    except KeyboardInterrupt:  # a second Ctrl-C before the engine started
        print("interrupted before the run started; nothing was written", file=sys.stderr)
        return 130


def _run(args: argparse.Namespace, control: RunControl, engine: Engine, no_faults: str | None) -> int:
    from voltswarm.results.sinks import RunRecorder
    from voltswarm.scenario.plan import load_plan

    overrides = list(args.overrides)
    if args.seed is not None:
        if args.seed < 0:
            raise InputError("--seed", "must be an integer ≥ 0")
        overrides.append(f"scenario.seed={args.seed}")
    plan = load_plan(args.scenario, overrides)
    if plan.faults and no_faults is not None:
        raise InputError(f"{args.scenario}: [[faults]]", f"{len(plan.faults)} process fault(s) {no_faults}")
    if getattr(args, "engine", None) == "swarm":
        check_fits(plan)
    if args.certs is not None:  # before anything is written: every certificate there, and here every key
        from voltswarm.engines import swarm

        swarm.check_certs(plan, args.certs, local=hasattr(args, "engine"))
    out = args.out if args.out is not None else Path("runs") / plan.scenario
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("--out", f"cannot create {out}: {exc.strerror}") from None
    if control.stop is not None:
        print(f"interrupted ({control.stop}) before the run started; nothing was written", file=sys.stderr)
        return 130
    tty = sys.stderr.isatty() and not args.quiet
    control.progress = _progress if tty else None
    sinks: list[Sink] = [RunRecorder(out)]
    viz = getattr(args, "viz", "none")
    viewer = None
    if viz == "none":
        (out / RECORDING).unlink(missing_ok=True)  # a recording of an earlier run here would not match this trace
    else:
        from voltswarm.viz import dashboard
        from voltswarm.viz import viewer as vw

        if viz in ("serve", "spawn"):
            try:
                viewer = vw.start(web=viz == "serve")
            except vw.ViewerError as exc:
                raise InputError("--viz", f"{viz}: {exc}") from None
            print(f"dashboard: {viewer.web_url or 'the native viewer'} (live; saved to {out / RECORDING})",
                  file=sys.stderr)
        sinks.append(dashboard.make(plan, out, f"{plan.scenario}-{secrets.token_hex(4)}",
                                    viewer.grpc_url if viewer is not None else None, wall=args.clock == "realtime"))
    try:
        return _run_and_report(args, control, engine, plan, sinks, out, tty)
    finally:
        if viewer is not None:
            _keep_open(viewer, control)


def _keep_open(viewer: Any, control: RunControl) -> None:
    """After the run: the viewer stays until the user closes it or presses Ctrl-C (or SIGTERM), then it is stopped."""
    try:
        if viewer.alive() and control.stop is None:
            what = viewer.web_url or "the viewer window"
            print(f"the dashboard stays open at {what}: press Ctrl-C to close it", file=sys.stderr)
            while viewer.alive() and control.stop is None:
                time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()


def _run_and_report(args: argparse.Namespace, control: RunControl, engine: Engine, plan: RunPlan, sinks: list[Sink],
                    out: Path, tty: bool) -> int:
    try:
        summary = engine(plan, sinks, control)
    except RunError as exc:
        print(f"\nerror: the run could not complete: {exc}; what was recorded is in {out}", file=sys.stderr)
        return 3
    finally:
        if tty:
            sys.stderr.write("\n")
    print(report(summary, out, verbose=not args.quiet))
    if not summary.completed:
        return 3
    return 0 if summary.passed else 1


STEAL_SHOWN_PCT = 1.0  # a run's report names the hypervisor's share of the CPU time from this much on (%)


def deadlines(t: TimingSummary, dt: float) -> str:
    """A real-time run's deadline misses at its control period dt (s), its set-point latency and the machine's load,
    as a person reads them (the plant server counts the misses of every agent of the run: none counted means its
    report never came)."""
    if not t.misses_by_agent:
        return "not known: the plant server's report did not come"
    text = (f"{t.deadline_miss_pct:.2f} % ({t.deadline_misses} of {t.steps * len(t.misses_by_agent)} agent-steps at "
            f"dt {dt * 1e3:g} ms)")
    sp = t.latency_us.get("sp")
    if sp is not None and sp.median_us is not None and sp.p99_us is not None:
        text += f", set points in {sp.median_us:.0f} µs median, {sp.p99_us:.0f} µs p99"
    if t.missed_at:
        a, b, n, steal = max(t.missed_at, key=lambda w: w[2])
        host = (f", the hypervisor taking {steal:.0f} % of the CPU time"
                if steal is not None and steal >= STEAL_SHOWN_PCT else "")
        text += f"; the most in t = {a:.2f}–{b:.2f} s ({n}{host}; summary.json: timing.missed_at)"
    if t.load_avg:
        text += f"; machine load {t.load_avg[0]:.1f} (1-minute average) on {t.cpus} cores"
    if t.steal_pct is not None and t.steal_pct >= STEAL_SHOWN_PCT:
        text += f", {t.steal_pct:.0f} % of the CPU time taken by the hypervisor (steal)"
    return text


def report(s: Summary, out: Path, verbose: bool = True) -> str:
    """What a person reads after a run: metrics, expectations and the verdict, with units."""
    files = f"{out / 'summary.json'} and {out / 'trace.csv'}"
    if (out / RECORDING).exists():
        files = f"{out / 'summary.json'}, {out / 'trace.csv'} and {out / RECORDING}"
    lines = []
    if verbose:
        lines.append(f"{s.scenario}: {s.sim_s:.3f} s simulated in {s.wall_s:.2f} s ({s.engine}, {s.clock}, dt "
                     f"{s.control_period_s * 1e3:g} ms, seed {s.seed}, law {s.law})")
        for key, label in LABELS.items():
            v = getattr(s.metrics, key)
            if v is not None:
                lines.append(f"  {label:<20} {number(v, Metrics.unit(key))}")
        if s.metrics.diverged:
            lines.append("  the run DIVERGED")
        if s.timing is not None and s.clock == REALTIME:
            lines.append(f"  {'deadline misses':<20} {deadlines(s.timing, s.control_period_s)}")
        if s.security is not None:
            lines.append(f"  {'links':<20} {s.security}")
        lines += [f"  warning: {w}" for w in s.warnings]
        tag = {"passed": "pass", "failed": "FAIL", "not judged": "not judged"}
        lines += [f"  [{tag[r.status]}] {r.name}: {r.text}" for r in s.expect]
    failed = sum(1 for r in s.expect if r.status == "failed")
    if s.stop == "interrupted":
        lines.append(f"INTERRUPTED at t = {s.sim_s:.3f} of {s.planned_s:.3f} s: wrote what was recorded to {files}")
    elif s.stop == "error":
        lines.append(f"ERROR: {s.error}; wrote what was recorded to {files}")
    elif s.passed:
        held = f"{len(s.expect)} of {len(s.expect)} expectations held" if s.expect else "no expectations to check"
        lines.append(f"PASS: {held}; wrote {files}")
    else:
        lines.append(f"FAIL: {failed} of {len(s.expect)} expectations failed; wrote {files}")
    return "\n".join(lines)
