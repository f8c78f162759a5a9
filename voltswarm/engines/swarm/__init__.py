"""The swarm engine: every agent its own process, a plant server, a topology controller, over Zenoh, in lockstep.

`run` is what `voltswarm run --engine swarm` does: start the coordinator (configurations, recorder) on
a loopback port, start the plant server, the topology controller and one process per agent connected
to it, wait until every one has announced itself (exit 3 naming those that did not, or the one that
died, with its last lines), say go, record until the plant's stop, and stop every process whatever
happened. In lockstep the swarm is one deterministic discrete-time system: the same scenario and seed
give the in-process engine's trace.csv byte for byte, however the processes are scheduled.

A component that dies without the plan having it (`on_crash`): in real time an agent or the topology controller
that dies is an unplanned fault that the others survive, as after a scripted kill (its rows are empty from then
on, its neighbours and the plant server drop it when its liveliness token goes), the run goes on to its planned
end, summary.json lists it under `crashes`, and the launcher then exits 3 naming it; `stop` ends the run at once
instead. The plant server's death, and any death in lockstep (whose steps wait for every component), end the run
at once.
"""

from __future__ import annotations

import secrets
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from voltswarm.engines import RunControl, outcome
from voltswarm.engines.swarm import injector
from voltswarm.engines.swarm.coordinator import Coordinator
from voltswarm.engines.swarm.launcher import Child, Children
from voltswarm.engines.swarm.recorder import Recorder
from voltswarm.errors import InputError, RunError
from voltswarm.results.sinks import Sink, TraceLayout
from voltswarm.results.summary import Crash, Summary
from voltswarm.runtime import rtsched, security, wire
from voltswarm.runtime.bus import BusConfig, BusError
from voltswarm.runtime.clock import LOCKSTEP
from voltswarm.runtime.rtsched import NORMAL, Scheduling
from voltswarm.runtime.security import Identity
from voltswarm.runtime.timeouts import FINAL_REPORTS_S, GONE_GRACE_S, HALT_WAIT_S, LATE_RESTART_S, STALL_S, STARTUP_S
from voltswarm.scenario.plan import RunPlan

LAUNCHER = "launcher"  # timing.cpu_share's key of the coordinator's (and recorder's) own process
ON_CRASH = ("continue", "stop")  # what a run does when an agent or the topology controller dies unplanned (real time)


class _Interrupted(Exception):
    pass


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def new_run_id() -> str:
    return f"run-{secrets.token_hex(4)}"


def commands(plan: RunPlan, run_id: str, connect: str, certs: Path | None = None,
             scheduling: Scheduling = NORMAL, clock: str = LOCKSTEP) -> list[tuple[str, list[str]]]:
    """(name, voltswarm command line) of every component of the run (secure with the certificates in `certs`, or
    `-`: its identity on its standard input; at the real-time priorities of `scheduling`)."""
    common = ["--run-id", run_id, "--connect", connect, *(["--secure", "--certs", str(certs)] if certs else []),
              "--clock", clock]
    out = [("plant", ["plant"]), ("topology", ["topology"])]
    out += [(wire.component_name("agent", a), ["agent", "--id", a]) for a in plan.ids]
    for name, argv in out:
        priority = scheduling.priority(name)
        argv += [*common, *(["--rt-priority", str(priority)] if priority is not None else [])]
    return out


def check_certs(plan: RunPlan, certs: Path, local: bool) -> Identity:
    """The coordinator's identity in `certs`, after checking that every component of the plan has its certificate
    there and, if `local` (the launcher starts them all here), its key (InputError naming the first file that is
    missing or wrong)."""
    names = security.component_names(plan.ids)
    coordinator = security.identity(certs, security.COORDINATOR)
    absent = security.missing(coordinator, names)
    if absent:
        raise InputError(str(certs), f"has no certificate for {', '.join(absent)}: `voltswarm certs DIR --agents "
                         f"{','.join(plan.ids)}` makes a set for this run")
    for name in names if local else ():
        security.identity(certs, name)
    return coordinator


def run(plan: RunPlan, sinks: Sequence[Sink], control: RunControl, clock: str = "lockstep", *,
        startup_timeout_s: float = STARTUP_S, secure: bool = False, certs: Path | None = None,
        scheduling: Scheduling = NORMAL, on_crash: str = "continue") -> Summary:
    """Run a plan on the swarm, all processes on this host (see the module docstring). `secure`: mutual TLS and
    access control (`voltswarm.runtime.security`) with the certificates in `certs`, or a throwaway set made for the run
    in memory, handed to each component on its standard input (never on disk). `scheduling`: the components'
    real-time priorities (`voltswarm.runtime.rtsched`)."""
    port = free_port()
    run_id = new_run_id()
    handover: dict[str, bytes] = {}
    if secure and certs is None:
        cert_set = security.make_set(security.component_names(plan.ids))
        handover = {n: security.set_identity(cert_set, n).to_line() for n in security.component_names(plan.ids)}
        identity: Identity | None = security.set_identity(cert_set, security.COORDINATOR)
        del cert_set  # the CA's key with it: nobody signs anything more for this run
    else:
        identity = check_certs(plan, certs, local=True) if secure and certs is not None else None
    with rtsched.lifted(scheduling.priority("launcher")):
        return _coordinate(plan, sinks, control, clock, run_id, (f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}",),
                           startup_timeout_s, spawn=True, identity=identity, scheduling=scheduling, on_crash=on_crash,
                           certs=Path("-") if handover else certs, handover=handover)


def record(plan: RunPlan, sinks: Sequence[Sink], control: RunControl, *, run_id: str, listen: Sequence[str],
           startup_timeout_s: float, clock: str = "lockstep", certs: Path | None = None) -> Summary:
    """Coordinate and record a run whose components are started elsewhere (`voltswarm record`): they connect
    to one of the `listen` endpoints with the same run id; the run starts when all have announced themselves.
    `certs`: a secure run with these certificates."""
    identity = check_certs(plan, certs, local=False) if certs is not None else None
    return _coordinate(plan, sinks, control, clock, run_id, tuple(listen), startup_timeout_s, spawn=False,
                       identity=identity)


def _coordinate(plan: RunPlan, sinks: Sequence[Sink], control: RunControl, clock: str, run_id: str,
                listen: tuple[str, ...], startup_timeout_s: float, *, spawn: bool, identity: Identity | None = None,
                scheduling: Scheduling = NORMAL, on_crash: str = "continue", certs: Path | None = None,
                handover: dict[str, bytes] | None = None) -> Summary:
    wall0 = time.perf_counter()
    start = outcome.head(plan, "swarm", clock)
    for s in sinks:
        s.on_start(TraceLayout(plan.ids, plan.links.edge_ids(), plan.grid is not None), start)
    logs = Path(tempfile.mkdtemp(prefix=f"voltswarm-{run_id}-")) if spawn else None  # the components' logs
    children = Children(run_id, logs or Path(tempfile.gettempdir()))
    coord: Coordinator | None = None
    faults: injector.Injector | None = None
    stop, error = "end", None
    started = 0.0
    own: tuple[float, float] | None = None  # this process's CPU (s) and wall time (s) from the go to the stop
    failure: BaseException | None = None
    crashes: list[Crash] = []
    try:
        coord = Coordinator(plan, sinks, run_id, BusConfig(listen=listen, identity=identity, run_id=run_id,
                                                           lockstep=clock == LOCKSTEP), clock)
        faults = injector.Injector(plan, coord, children, clock, startup_timeout_s)
        for name, argv in commands(plan, run_id, listen[0], certs, scheduling, clock) if spawn else ():
            children.start(name, argv, stdin_line=(handover or {}).get(name, b""))

        def check() -> None:
            # the stop first: a Ctrl-C reaches the terminal's whole process group, and a component forked but not yet
            # in its own session dies of it (its handlers are the defaults until it runs): that is the interrupt too
            if control.stop is not None:
                raise _Interrupted
            children.check()

        coord.wait_ready(startup_timeout_s, check)
        coord.go()
        started = time.perf_counter() - wall0
        cpu0 = time.process_time()
        stop = _record(plan, coord, faults, children, control, on_crash == "continue" and clock != LOCKSTEP, crashes)
        own = (time.process_time() - cpu0, time.perf_counter() - wall0 - started)
    except (KeyboardInterrupt, _Interrupted):
        stop = "interrupted"
    except (RunError, BusError) as exc:
        stop, error = "error", str(exc)
        failure = exc if isinstance(exc, RunError) else RunError("bus", str(exc))
    except Exception as exc:  # recorded in the summary, then raised again below with its traceback
        stop, error, failure = "error", f"{type(exc).__name__}: {exc}", exc
    finally:
        children.stop_all(wait=coord.pump if coord is not None else time.sleep)  # what the processes still send is kept
    recorder = coord.recorder if coord is not None else Recorder(plan, [])
    summary = replace(recorder.summary(start, stop, error, time.perf_counter() - wall0), startup_s=started,
                      faults=faults.results() if faults is not None else (), crashes=tuple(crashes))
    summary, failure = _with_crashes(summary, crashes, failure)
    summary = replace(summary, security="plain TCP, no access control" if identity is None else
                      "mutual TLS and access control, a throwaway CA held in memory" if str(certs) == "-" else
                      f"mutual TLS and access control, the certificates of {identity.source}")
    summary = _with_scheduling(summary, scheduling.describe() if spawn else "set by each component (--rt-priority)")
    summary = _with_launcher_cpu(summary, own)
    if coord is not None:
        coord.close()
    for s in sinks:
        s.on_end(summary)
    failure = _logs_after(failure, logs)
    if failure is not None:
        raise failure
    return summary


def _logs_after(failure: BaseException | None, logs: Path | None) -> BaseException | None:
    """The components' logs of a run that went well are deleted; a failed run keeps them, and its error says where."""
    if logs is None:
        return failure
    if failure is None:
        shutil.rmtree(logs, ignore_errors=True)
    elif isinstance(failure, RunError):
        return RunError(failure.component, f"{failure.message}; the components' logs are in {logs}")
    return failure


def _with_crashes(summary: Summary, crashes: list[Crash], failure: BaseException | None
                  ) -> tuple[Summary, BaseException | None]:
    """The summary of a run that went on without components that died, and the error the launcher exits with (the
    run's own failure first): its harness still sees them."""
    if not crashes or failure is not None:
        return summary, failure
    names = ", ".join(f"{c.component} (at t = {c.t_s:g} s, status {c.status})" for c in crashes)
    failure = RunError(crashes[0].component, f"died during the run: {names}; the others went on to the end without "
                       "it (its log is kept; --on-crash stop ends the run at once instead)")
    return replace(summary, warnings=(*summary.warnings, f"died during the run, unplanned: {names}")), failure


def _with_launcher_cpu(summary: Summary, own: tuple[float, float] | None) -> Summary:
    """timing.cpu_share with this process's share, from (its CPU s, wall s) over the run (None: it did not run)."""
    if own is None or own[1] <= 0 or summary.timing is None:
        return summary
    shares = {**summary.timing.cpu_share, LAUNCHER: own[0] / own[1]}
    return replace(summary, timing=replace(summary.timing, cpu_share=shares))


def _with_scheduling(summary: Summary, scheduling: str) -> Summary:
    return replace(summary, timing=replace(summary.timing, scheduling=scheduling)) if summary.timing else summary




def _done(coord: Coordinator, name: str) -> bool:
    """Whether a component has done its part of the run (so that leaving is its normal end)."""
    rec = coord.recorder
    if name == "plant":
        return rec.plant_final is not None
    if name == "topology":
        return rec.topology is not None
    agent = name.removeprefix("agent-")
    return agent in rec.reports


def _check_gone(coord: Coordinator, children: Children, unheard: set[str]) -> None:
    """RunError for a component that left before doing its part (its token went away), unless a fault did it or its
    process, one of this launcher's, is still there: paused or hung, it is waited for (it may come back; its death
    is `Children.check`'s). `unheard`: those said so already."""
    now = time.monotonic()
    for name, since in list(coord.gone.items()):
        if name in coord.faulted or coord.returning.get(name, 0.0) > now:
            continue
        if _done(coord, name):
            del coord.gone[name]
        elif children.running(name):
            if name not in unheard and now - since > GONE_GRACE_S:
                unheard.add(name)
                print(f"voltswarm: {name} is not heard (its liveliness token went away {now - since:.1f} s ago) but "
                      "its process is there: paused or hung, the run goes on and waits for it", file=sys.stderr)
        elif now - since > GONE_GRACE_S:
            raise RunError(name, "left the run before it ended (its liveliness token went away)")


def _crashed(coord: Coordinator, child: Child, crashes: list[Crash]) -> None:
    """An agent or the topology controller died unplanned: the run goes on without it (see the module docstring)."""
    rec = coord.recorder
    t = rec.last.t if rec.last is not None else 0.0
    crashes.append(Crash(child.name, t, int(child.proc.returncode or 0)))
    coord.faulted.add(child.name)  # its token goes: not a failure now
    rec.killed(child.name)  # its rows from the first not in are empty; no final report is awaited
    print(f"voltswarm: {child.name} died at t ≈ {t:.2f} s (status {child.proc.returncode}; its log: {child.log}): the "
          "run goes on without it to its planned end, then exits 3 (--on-crash stop ends it at once)",
          file=sys.stderr, flush=True)


def _record(plan: RunPlan, coord: Coordinator, faults: injector.Injector, children: Children, control: RunControl,
            survive: bool = False, crashes: list[Crash] | None = None) -> str:
    """Record until the plant's stop (asking it to halt when the caller wants to stop), doing the faults the plant
    asks for; the stop reason. `survive`: the run goes on when an agent or the topology controller dies unplanned
    (those that did go to `crashes`); else such a death ends it."""
    halted, halted_at = False, 0.0
    last_t, last_progress = time.monotonic(), time.monotonic()
    seen = 0
    plant_done: float | None = None  # when the plant server's final report came
    unheard: set[str] = set()  # components whose token went while their process stayed (`_check_gone`)
    while not coord.recorder.complete:
        coord.pump(0.05)
        faults.poll()
        for c in children.check(lambda name: survive and name != "plant"):
            _crashed(coord, c, crashes if crashes is not None else [])
        _check_gone(coord, children, unheard)
        if coord.recorder.plant_final is not None:
            plant_done = plant_done or time.monotonic()
            if time.monotonic() - plant_done > LATE_RESTART_S and (late := coord.recorder.abandon_restarts()):
                print(f"voltswarm: {', '.join(late)}, restarted, did not run a step before the run ended: its rows from "
                      "its restart on are empty", file=sys.stderr)
        if control.stop is not None and not halted:
            coord.halt("interrupted")
            halted, halted_at = True, time.monotonic()
        if halted and time.monotonic() - halted_at > HALT_WAIT_S:  # interrupted: keep what is recorded
            return "interrupted"
        rec = coord.recorder
        now = time.monotonic()
        progress = rec.next_row + len(rec.reports) + len(rec.procs) + (rec.topology is not None)
        if progress != seen:
            seen, last_t = progress, now
        elif rec.rows_done and rec.plant_final is not None and now - last_t > FINAL_REPORTS_S:
            names = rec.give_up_reports()  # every row is in: what is missing is counts, not the run
            print(f"voltswarm: no final report from {', '.join(names)} within {FINAL_REPORTS_S:g} s of the last one; "
                  f"the run ends without it (last heard: {coord.last_heard()})", file=sys.stderr)
        elif now - last_t > STALL_S:
            raise RunError("swarm", f"no progress for {STALL_S:g} s: still waiting for {rec.waiting_for()}; last heard: "
                           f"{coord.last_heard()}")
        if control.progress is not None and rec.last is not None and now - last_progress > 0.5:
            last_progress = now
            control.progress(rec.last.t, plan.planned_s)
    coord.bye()
    return coord.recorder.reason
