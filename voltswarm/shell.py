"""What every process of the swarm does around its core: command line, bus, configuration, readiness, exit.

A component (`voltswarm plant|agent|topology ...`) opens its bus session (connecting to the endpoints
given, by default none: then it listens and waits to be found), fetches its configuration from the
run's coordinator, declares what it receives and publishes, waits until each publisher has its
subscribers (so that no message is published into the void), and only then announces itself with a
liveliness token: the coordinator starts the run once every token is there.

It runs its loop in a worker thread while the main thread runs asyncio; SIGINT, SIGTERM, the coordinator's
token disappearing and the parent process dying (Linux: PR_SET_PDEATHSIG) all put `QUIT` into the
loop's inbox, so the loop ends at once and the session is closed on every path.
"""

from __future__ import annotations

import argparse
import asyncio
import ctypes
import queue
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from voltswarm import wire
from voltswarm.bus import Bus, BusConfig, BusError, Inbox, opened

QUIT = ("quit",)


@dataclass(frozen=True)
class ShellArgs:
    run_id: str
    bus: BusConfig
    timeout_s: float


def shell_args(args: argparse.Namespace) -> ShellArgs:
    if not wire.NAME.match(args.run_id):
        raise SystemExit(f"error: --run-id {args.run_id!r}: use 1–64 letters, digits, '_', '.' or '-'")
    if not args.timeout > 0:
        raise SystemExit("error: --timeout must be > 0 s")
    listen = tuple(args.listen) or ("tcp/127.0.0.1:0",)
    return ShellArgs(args.run_id, BusConfig(listen=listen, connect=tuple(args.connect)), args.timeout)


def die_with_parent() -> None:
    """Linux: this process gets SIGTERM when its parent dies, so no component outlives its launcher."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def fetch_config(bus: Bus, keys: wire.Keys, component: str, timeout_s: float) -> wire.Config:
    raw = bus.fetch(keys.config(component), timeout_s)
    cfg, why = wire.decode(raw, wire.Config)
    if cfg is None or cfg.component != component:
        raise BusError(f"the coordinator's configuration for {component} is not usable ({why or 'another component'})")
    return cfg


def watch_coordinator(bus: Bus, keys: wire.Keys, inbox: Inbox) -> None:
    """QUIT into the inbox when the coordinator's liveliness token goes away."""

    def changed(_key: str, alive: bool) -> None:
        if not alive:
            inbox.put((QUIT[0], b"the coordinator is gone"))

    bus.watch(keys.alive("coordinator"), changed)


LINGER_S = 10.0


def linger(inbox: Inbox) -> None:
    """After a component's last report: wait (at most LINGER_S) until the coordinator says bye, so that the
    report is not lost with a session closed too early."""
    deadline = time.monotonic() + LINGER_S
    while (left := deadline - time.monotonic()) > 0:
        try:
            tag, raw = inbox.get(timeout=left)
        except queue.Empty:
            return
        if tag[0] == QUIT[0]:
            return
        if tag[0] == "ctl" and isinstance(wire.decode(raw, (wire.Bye, wire.Go, wire.Halt))[0], wire.Bye):
            return


def serve(work: Callable[[Bus, Inbox], int], args: ShellArgs, name: str) -> int:
    """Run `work(bus, inbox)` in a worker thread under asyncio, with the session always closed and
    SIGINT/SIGTERM turned into QUIT; the exit status is work's, 1 for a bus error."""
    die_with_parent()
    inbox: Inbox = Inbox()

    async def main() -> int:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, inbox.put, (QUIT[0], signal.Signals(sig).name.encode()))
        try:
            with opened(args.bus) as bus:
                async with asyncio.TaskGroup() as tg:
                    task = tg.create_task(asyncio.to_thread(work, bus, inbox), name=name)
                return task.result()
        except BusError as exc:
            print(f"error: {name}: {exc}", file=sys.stderr)
            return 1

    return asyncio.run(main())
