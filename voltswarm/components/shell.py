"""What every process of the swarm does around its core: bus, configuration, readiness, exit.

A component (`voltswarm plant|agent|topology ...`) opens its bus session (connecting to the endpoints
given, by default none: then it listens and waits to be found), fetches its configuration from the
run's coordinator, declares what it receives and publishes, waits until each publisher has its
subscribers (so that no message is published into the void), and only then announces itself with a
liveliness token: the coordinator starts the run once every token is there.

It runs its loop in a worker thread on blocking receives, the cheapest hand-over from Zenoh measured, while the
main thread waits and takes the signals (an asyncio loop cost the agents more CPU per step:
docs/concepts/decisions.md, 1). SIGINT, SIGTERM, the coordinator's token disappearing and the parent process dying (Linux:
PR_SET_PDEATHSIG, turned into SIGTERM) all put a `quit` message into the loop's mailboxes, so the loop ends at once
and the session is closed on every path; the main thread waits on a pipe every signal writes to, so that it hears a
signal one of Zenoh's threads took (`voltswarm.runtime.lifetime.SignalWake`).
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import gc
import math
import re
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from voltswarm.agents.laws import LawFailure
from voltswarm.errors import EXIT_LAW_FAILED, LAW_FAILED, InputError
from voltswarm.runtime import rtsched, security, wire
from voltswarm.runtime.bus import (
    LOCAL,
    Bus,
    BusClosed,
    BusConfig,
    BusError,
    BusRefused,
    Mailbox,
    Publisher,
    Topic,
    opened,
)
from voltswarm.runtime.latency import Histogram
from voltswarm.runtime.lifetime import SignalWake, die_with_parent
from voltswarm.runtime.security import Identity
from voltswarm.runtime.timeouts import COORDINATOR_GRACE_S, LINGER_S, SLOW_START_S, TIMEOUT_MAX_S

QUIT = LOCAL + "quit"  # the stop signal in a component's mailboxes (session-local: no peer can send it)


class Quit(Exception):
    """A stop request reached a component: SIGINT or SIGTERM, its coordinator gone, its parent dead (`Stopper`), or
    a signal while it stood by; the text says which."""


@dataclass(frozen=True)
class ShellArgs:
    run_id: str
    bus: BusConfig
    timeout_s: float
    priority: int | None = None  # SCHED_FIFO, from before the session opens (`voltswarm.runtime.rtsched`); None: normal
    standby: bool = False  # loaded, wait for a line on stdin before anything else (`wait_for_go`)
    clock: str = "lockstep"  # the run's, as --clock says: its session's transport timeouts; checked against its config


def shell_args(args: argparse.Namespace, name: str) -> ShellArgs:
    """The bus arguments of component `name` (`voltswarm.commands.cli` declares them); InputError naming a bad one."""
    if not wire.NAME.match(args.run_id):
        raise InputError("--run-id", f"{args.run_id!r}: use 1–64 letters, digits, '_', '.' or '-'")
    check_timeout(args.timeout)
    identity = secure_identity(args.secure, args.certs, name, required=True)
    if args.client and (args.listen or not args.connect):
        raise InputError("--client", "joins through a router: give --connect the router's endpoint, and no --listen")
    listen = () if args.client else tuple(args.listen) or (f"{'tls' if identity else 'tcp'}/127.0.0.1:0",)
    check_endpoints(identity is not None, listen=listen, connect=args.connect)
    if args.rt_priority is not None:
        rtsched.check(args.rt_priority)
    return ShellArgs(args.run_id, BusConfig(listen=listen, connect=tuple(args.connect), identity=identity,
                                            run_id=args.run_id, mode="client" if args.client else "peer",
                                            lockstep=args.clock == "lockstep"),
                     args.timeout, args.rt_priority, args.standby, args.clock)


def secure_identity(secure: bool, certs: Path | None, name: str, *, required: bool) -> Identity | None:
    """--secure and --certs DIR: the identity of component `name` (None when not secure); `--certs -`: one line on
    standard input, as the launcher hands a component its identity of a throwaway set (`security.Identity.to_line`).
    `required`: --secure needs --certs (a component; `run` makes a throwaway set instead)."""
    check_secure_options(secure, certs, required)
    if not secure or certs is None:
        return None
    if str(certs) == "-":
        return security.Identity.from_line(sys.stdin.buffer.readline(), name)
    return security.identity(certs, name)


def check_secure_options(secure: bool, certs: Path | None, certs_required: bool) -> None:
    """InputError for --certs without --secure, and for --secure without --certs where it is required."""
    if certs is not None and not secure:
        raise InputError("--certs", "is for a secure run: add --secure")
    if secure and certs is None and certs_required:
        raise InputError("--secure", "needs --certs DIR, the run's certificates (`voltswarm certs DIR --agents ...` "
                         "makes them)")


def check_timeout(value: float, option: str = "--timeout") -> None:
    """A wait in seconds: > 0 and at most TIMEOUT_MAX_S (InputError naming the option otherwise)."""
    if not (math.isfinite(value) and 0 < value <= TIMEOUT_MAX_S):
        raise InputError(option, f"{value:g}: give a number of seconds > 0 and at most {TIMEOUT_MAX_S:g}")


ENDPOINT = re.compile(r"(?P<proto>[a-z0-9-]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})\Z")


def check_endpoints(secure: bool, **by_option: Sequence[str]) -> None:
    """Endpoints as tcp/HOST:PORT or tls/HOST:PORT (HOST a name, an IPv4 address or [an IPv6 address]; a port in
    1-65535, or 0 for a listen endpoint: any free one); a secure session has TLS endpoints only, any other none.
    by_option: {"listen": [...], "connect": [...]}; InputError naming the option and the first bad endpoint."""
    for name, endpoints in by_option.items():
        option = f"--{name}"
        for e in endpoints:
            m = ENDPOINT.match(e)
            if m is None or m["proto"] not in ("tcp", "tls"):
                raise InputError(option, f"{e!r}: give tcp/HOST:PORT (tls/HOST:PORT with --secure), e.g. "
                                 "tcp/127.0.0.1:7447")
            low = 0 if name == "listen" else 1
            if not low <= int(m["port"]) <= 65535:
                raise InputError(option, f"{e!r}: the port must be in {low}-65535")
            if secure != (m["proto"] == "tls"):
                raise InputError(option, f"{e!r}: a secure run (--secure) has TLS endpoints only (tls/HOST:PORT)"
                                 if secure else f"{e!r}: a tls/ endpoint needs --secure and --certs DIR")


@dataclass
class Stopper:
    """The component's bus and mailboxes, so that a stop request from any thread reaches it, whether it is
    still starting (waiting for its configuration or its subscribers) or in its loop."""

    boxes: list[Mailbox] = field(default_factory=list)
    bus: Bus | None = None
    why: str | None = None

    def attach(self, bus: Bus) -> None:
        self.bus = bus
        if self.why is not None:  # the stop came while the session opened
            bus.interrupt()

    def stop(self, why: str) -> None:
        """Stop the component (from a signal handler or any thread). Once only: a signal that comes while the first
        stop runs (SIGTERM twice, the parent's death and a SIGTERM) would re-enter it, and a lock held by the
        interrupted frame would then never be released (seen: a component left hanging after its launcher died)."""
        if self.why is not None:
            return
        self.why = why
        if self.bus is not None:
            self.bus.interrupt()
        for box in self.boxes:
            with contextlib.suppress(BusClosed):  # closing already: the loop ends with BusClosed
                box.wake(QUIT, why.encode())


def _peers(bus: Bus) -> str:
    n = bus.peer_count()
    return f"connected to {n} peer{'' if n == 1 else 's'}"


def fetch_config(bus: Bus, keys: wire.Keys, component: str, timeout_s: float) -> wire.Config:
    raw = bus.fetch(keys.config(component), timeout_s)
    cfg, why = wire.decode(raw, wire.Config)
    if cfg is None or cfg.component != component:
        raise BusError(f"the coordinator's configuration for {component} is not usable ({why or 'another component'})")
    return cfg


def watch_coordinator(bus: Bus, keys: wire.Keys, stopper: Stopper, grace_s: float = COORDINATOR_GRACE_S) -> None:
    """Stop the loop when the coordinator's liveliness token has been gone for grace_s: a process that was
    paused (SIGSTOP) past the transport lease sees every peer go, and back once it has reconnected."""
    timer: list[threading.Timer] = []

    def changed(_key: str, alive: bool) -> None:
        for t in timer:
            t.cancel()
        timer.clear()
        if not alive:
            timer.append(threading.Timer(grace_s, stopper.stop, ("the coordinator is gone",)))
            timer[0].daemon = True
            timer[0].start()

    bus.watch(keys.alive("coordinator"), changed)


class Meter:
    """A component's own figures for its `ProcessReport`: CPU time of the whole process (Zenoh's threads too)
    and wall time, both from `start()` (call it at the loop's first step, so that the imports and the wait
    for the other components do not count), and its peak resident memory."""

    def __init__(self) -> None:
        self.t0: tuple[float, float] | None = None

    def start(self) -> None:
        if self.t0 is None:
            self.t0 = (time.monotonic(), time.process_time())

    def report(self, name: str, latency: dict[str, Histogram], misses: dict[str, int], late: dict[str, int],
               absent: dict[str, int] | None = None) -> bytes:
        wall0, cpu0 = self.t0 if self.t0 is not None else (time.monotonic(), time.process_time())
        rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
        return wire.encode(wire.ProcessReport(name, time.process_time() - cpu0, time.monotonic() - wall0, rss_mib,
                                              {t: h.counts for t, h in latency.items()}, misses, late, absent or {}))


def linger(box: Mailbox) -> None:
    """After a component's last report: wait (at most LINGER_S) until the coordinator says bye, so that the
    report is not lost with a session closed too early."""
    deadline = time.monotonic() + LINGER_S
    while time.monotonic() < deadline:
        got = box.poll(deadline - time.monotonic())
        if got is None or got[0] == QUIT:
            return
        if got[0] == "ctl" and isinstance(wire.decode(got[1], (wire.Bye, wire.Go, wire.Halt))[0], wire.Bye):
            return


def wait_for_go(name: str) -> bool:
    """--standby: this process has loaded; block until a line comes on stdin (the launcher's restart). False if
    stdin ends first or SIGTERM or SIGINT comes meanwhile (the run ended before the restart): exit quietly."""

    def stop(_sig: int, _frame: object) -> None:
        raise Quit(signal.Signals(_sig).name)

    old = {sig: signal.signal(sig, stop) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        with SignalWake() as wake:
            while not wake.wait([sys.stdin.fileno()]):  # a signal taken by another thread wakes it too (SignalWake)
                pass
        line = sys.stdin.buffer.readline()
    except Quit:
        return False
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if not line:
        print(f"{name}: standing by, stdin ended before the go: exiting", file=sys.stderr, flush=True)
    return bool(line)


def serve(work: Callable[[Bus, Stopper], int], args: ShellArgs, name: str) -> int:
    """Run `work(bus, stopper)` in a worker thread, with the session always closed and SIGINT and SIGTERM turned into
    a stop; the exit status is work's, 2 when the coordinator refused it (a wrong --id or --run-id), 3 when it could
    not join (no session, no coordinator, no peers). The main thread only waits and takes the signals: the worker
    may be blocked inside Zenoh, where no Python signal handler can run (docs/concepts/decisions.md, 1)."""
    die_with_parent()
    if args.standby and not wait_for_go(name):
        return 0
    if args.priority is not None:  # before the session opens: Zenoh's threads and the worker inherit it
        rtsched.apply(args.priority)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # the launcher's last word to a process that hangs
    stopper = Stopper()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, _frame: stopper.stop(signal.Signals(s).name))
    try:
        with SignalWake() as wake, opened(args.bus) as bus:
            stopper.attach(bus)
            outcome: list[int | BaseException] = []

            def loop() -> None:
                try:
                    outcome.append(work(bus, stopper))
                except BaseException as exc:  # handed to the main thread
                    outcome.append(exc)
                finally:
                    wake.poke()

            worker = threading.Thread(target=loop, name=name)
            worker.start()
            while not outcome:  # a signal, whichever thread took it, wakes the wait and its handler runs
                wake.wait()
            worker.join()
    except BusError as exc:  # opening the session
        print(f"error: {name}: {exc}", file=sys.stderr)
        return 3
    result = outcome[0]
    if isinstance(result, BusClosed):
        return 0
    if isinstance(result, BusError):
        print(f"error: {name}: {result}", file=sys.stderr)
        return 2 if isinstance(result, BusRefused) else 3
    if isinstance(result, BaseException):
        raise result  # a bug: its traceback
    return result


class Component:
    """What the swarm's three process shells (plant server, topology controller, agent) share: a mailbox that a stop
    reaches, publishers that wait for their subscribers, rejections counted by reason, and an end that keeps what
    was recorded. `run` calls `steps()` (the loop, to the run's end and its final reports), then lingers for the
    coordinator's bye; on a stop (`Quit`) it sends what is not sent yet (`flush`) and the process report (`report`),
    and prints `stopped(why)`."""

    def __init__(self, name: str, bus: Bus, keys: wire.Keys, stopper: Stopper, inbox: str) -> None:
        self.name = name
        self.box = bus.mailbox(inbox)
        stopper.boxes.append(self.box)
        self.proc = bus.publisher(keys.to("recorder", "process", name), Topic.TELEMETRY)
        self.rejected: dict[str, int] = {}
        self.meter = Meter()
        self.law_label = ""  # an agent's: "law 'NAME': ", for the message of a LawFailure

    def wait_subscribed(self, bus: Bus, pubs: Sequence[Publisher], timeout_s: float, who: str) -> None:
        """Block until each publisher has a subscriber, so that nothing is published into the void; BusError naming
        the keys nobody subscribed to and `who` should have. A wait past SLOW_START_S is said in the log with the
        keys still waited for and how many peers the session has (few: the mesh is not formed)."""
        unmatched = bus.wait_matched(list(pubs), min(timeout_s, SLOW_START_S))
        if unmatched and timeout_s > SLOW_START_S:
            print(f"{self.name}: after {SLOW_START_S:g} s still no subscriber to {', '.join(unmatched)} "
                  f"({_peers(bus)})", file=sys.stderr, flush=True)
            unmatched = bus.wait_matched(list(pubs), timeout_s - SLOW_START_S)
        if unmatched:
            raise BusError(f"nobody subscribed within {timeout_s:g} s to {', '.join(unmatched)} ({_peers(bus)}): "
                           f"are {who} up?")

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def steps(self) -> None:
        raise NotImplementedError

    def flush(self) -> None:
        """Send what was recorded and not sent yet (on a stop)."""

    def report(self) -> None:
        """Send this process's `ProcessReport` (its CPU, memory and latencies)."""
        self.proc.put(self.meter.report(self.name, {}, {}, {}))

    def stopped(self, why: Quit) -> str:
        return f"{self.name}: stopped ({why})"

    def run(self) -> int:
        try:
            self.steps()
            linger(self.box)
        except Quit as why:
            with contextlib.suppress(BusError):  # the rows so far still reach the recorder if it is there
                self.flush()
                self.report()
            print(self.stopped(why), file=sys.stderr)
        except LawFailure as exc:  # the law's bug: said as such (the launcher ends the run naming it), rows kept
            with contextlib.suppress(BusError):
                self.flush()
            print(f"{self.name}: {LAW_FAILED} {self.law_label}{exc}", file=sys.stderr, flush=True)
            return EXIT_LAW_FAILED
        return 0


def start(args: ShellArgs, name: str, from_data: Callable[[Any], Any],
          make: Callable[[Any, Bus, wire.Keys, Stopper, float], Component], label: str | None = None) -> int:
    """A component's whole life (see the module docstring): fetch its configuration (`from_data` turns the
    wire data into its typed config), `make` it (it declares and waits for its subscribers), watch the
    coordinator, announce `alive/<name>`, and run it under `serve`; the exit status."""

    who = label or name
    where = ", ".join(args.bus.connect) or "its peers"

    def work(bus: Bus, stopper: Stopper) -> int:
        keys = wire.Keys(args.run_id)
        print(f"{who}: waiting for the coordinator of run {args.run_id} at {where} (at most {args.timeout_s:g} s)",
              file=sys.stderr, flush=True)
        cfg = from_data(fetch_config(bus, keys, name, args.timeout_s).data)
        clock = getattr(cfg, "clock", args.clock)
        if clock != args.clock:
            raise BusRefused(f"started with --clock {args.clock}, but run {args.run_id} is in {clock}: start it with "
                             f"--clock {clock} (its transport timeouts must be the run's)")
        component = make(cfg, bus, keys, stopper, args.timeout_s)
        watch_coordinator(bus, keys, stopper)
        gc.collect()
        gc.freeze()  # what the start made is never scanned again: no collection in the loop walks the libraries' objects
        bus.announce(keys.alive(name))
        print(f"{who}: joined run {args.run_id} as {name} (its coordinator answered at {where})", file=sys.stderr,
              flush=True)
        code = component.run()
        print(f"{who}: left run {args.run_id}" + ("" if code == 0 else f" (exit {code})"), file=sys.stderr, flush=True)
        return code

    return serve(work, args, who)
