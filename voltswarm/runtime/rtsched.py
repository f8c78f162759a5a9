"""Real-time scheduling of the swarm's processes (Linux SCHED_FIFO): the one place that asks the OS for it.

A real-time step is a chain of wake-ups: the plant server's measurement wakes every agent, each agent's
set point wakes the plant server, all within one control period. Under Linux's default time-sharing
policy a woken thread may wait behind whatever else runs on its core; under SCHED_FIFO it takes the core
from every normal thread at once, and runs until it waits again, so that a small machine shared by the
whole swarm misses far fewer deadlines (docs/concepts/swarm.md, Real-time scheduling, has the figures).

Priorities: the plant server runs at the base priority + 1 (it paces every step and must not wait for
an agent); the agents, the topology controller and, for the run, the launcher with its recorder at the
base. The launcher is not below its components: below them, where they keep the cores occupied, it can go
without CPU for longer than the transport lease and lose their telemetry with its session. At their
priority it takes its turn whenever the running thread waits.

A process asks for its policy from its main thread before its Zenoh session opens, so every thread it
starts afterwards (Zenoh's, its worker) has it too. The components the launcher starts at the run's
beginning inherit its priority while they load; the next process of one it kills to restart loads during
the outage at the normal policy (`children_at_normal`, `--standby`), on the CPU the swarm leaves: at a real-time
priority its imports would take a core from the running agents whenever they wait and cool their caches (a
real-time run's agents then missed a step at the kill more often). The
launcher raises it to the component's priority at the restart (`raise_process`): below a swarm that keeps the
cores occupied, a process gets no CPU to finish loading or even to read its go. The
launcher goes back to its old policy after the run. By default Linux keeps 5 % of every core for normal
processes whatever the real-time ones ask for (real-time throttling: kernel.sched_rt_runtime_us of
kernel.sched_rt_period_us), so a run at real-time priority cannot lock the machine up; a kernel set to keep
nothing back (sched_rt_runtime_us = -1 or the whole period, as on the project's development machine) relies on
the components waiting every step, which they do.

Who may: root, a process with CAP_SYS_NICE, or a user whose real-time priority limit (RLIMIT_RTPRIO:
`ulimit -r`, or `rtprio` in /etc/security/limits.conf) is at least the priority asked for.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from voltswarm.errors import InputError

DEFAULT = 20  # the base priority of `run --rt-priority auto`
MAX = 98  # the highest base: the plant server takes one more, and 99 is left to the kernel's own threads
AUTO, OFF = "auto", "off"
OPTION = "--rt-priority"
NO_FIFO = "this OS has no SCHED_FIFO (Linux only)"


def how_to_allow(priority: int) -> str:
    return (f"run as root, give the interpreter CAP_SYS_NICE (sudo setcap cap_sys_nice+ep "
            f"{os.path.realpath(sys.executable)}), or raise this user's real-time priority limit to {priority} "
            f"(`ulimit -r {priority}`, or `rtprio` in /etc/security/limits.conf)")


def refusal(priority: int) -> str | None:
    """Why this process may not run a thread at SCHED_FIFO `priority`; None if it may. Tried on a thread of its
    own, which then ends: the caller's policy is unchanged."""
    if not hasattr(os, "sched_setscheduler"):
        return NO_FIFO
    why: list[str] = []

    def attempt() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            why.append(exc.strerror or str(exc))

    t = threading.Thread(target=attempt, name="rt-probe")
    t.start()
    t.join()
    return why[0] if why else None


def _in_range(priority: int) -> None:
    if not 1 <= priority <= MAX + 1:
        raise InputError(OPTION, f"{priority}: a component's real-time priority is 1–{MAX + 1} (the plant server's is "
                         "the run's + 1)")


def _not_permitted(priority: int, why: str) -> InputError:
    return InputError(OPTION, f"{priority}: this process may not use real-time scheduling ({why}): "
                      f"{how_to_allow(priority)}; or leave the option out")


def check(priority: int) -> None:
    """InputError naming --rt-priority if `priority` is not 1..MAX + 1 or this process may not use it."""
    _in_range(priority)
    why = refusal(priority)
    if why is not None:
        raise _not_permitted(priority, why)


def apply(priority: int) -> None:
    """Run the calling thread, and every thread it starts from now on, at SCHED_FIFO `priority` (InputError naming
    --rt-priority, with what to do, if it may not)."""
    _in_range(priority)
    if not hasattr(os, "sched_setscheduler"):
        raise _not_permitted(priority, NO_FIFO)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        raise _not_permitted(priority, exc.strerror or str(exc)) from None


@contextmanager
def lifted(priority: int | None) -> Iterator[None]:
    """The calling thread (and the threads it starts meanwhile) at SCHED_FIFO `priority` for the block, then back
    at its old policy (None: nothing changes)."""
    if priority is None:
        yield
        return
    old = os.sched_getscheduler(0), os.sched_getparam(0)
    apply(priority)
    try:
        yield
    finally:
        os.sched_setscheduler(0, *old)


def raise_process(pid: int, priority: int) -> None:
    """Every thread of process `pid` to SCHED_FIFO `priority` (the launcher's restart of a process standing by);
    a thread that ended meanwhile, or a refusal, leaves it as it was (the process asks for its priority itself)."""
    with contextlib.suppress(OSError):
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))


@contextmanager
def children_at_normal() -> Iterator[None]:
    """The processes the calling thread starts in the block begin at the normal policy (SCHED_RESET_ON_FORK); the
    thread keeps its own priority. Nothing changes for a thread at normal priority."""
    policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    if policy != os.SCHED_FIFO:
        yield
        return
    param = os.sched_getparam(0)
    os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, param)  # the same policy, for itself
    try:
        yield
    finally:
        os.sched_setscheduler(0, os.SCHED_FIFO, param)


@dataclass(frozen=True)
class Scheduling:
    """How a local swarm's processes are scheduled: `base` None is the normal policy, for `why`."""

    base: int | None
    why: str = ""

    def priority(self, component: str) -> int | None:
        """The SCHED_FIFO priority of `component` (plant, topology, agent-<id>, launcher); None: normal."""
        if self.base is None:
            return None
        return self.base + 1 if component == "plant" else self.base

    def describe(self) -> str:
        """What summary.json says of it."""
        if self.base is None:
            return f"normal ({self.why})"
        return f"SCHED_FIFO {self.base} (the plant server {self.base + 1})"


NORMAL = Scheduling(None, "not asked for")


def parse(value: str) -> str | int:
    """The value of run's --rt-priority: auto, off or a base priority 1..MAX (InputError naming the option)."""
    if value in (AUTO, OFF):
        return value
    try:
        n = int(value)
    except ValueError:
        raise InputError(OPTION, f"{value!r}: give auto, off or a priority 1–{MAX}") from None
    if not 1 <= n <= MAX:
        raise InputError(OPTION, f"{n}: a real-time priority is 1–{MAX}")
    return n


def resolve(value: str | int, realtime: bool = True) -> tuple[Scheduling, str | None]:
    """run's --rt-priority as a `Scheduling`, and for auto where it is not permitted, a note saying so and how to
    allow it. A number that is not permitted is an InputError. auto is normal priority in lockstep (`realtime`
    False): nothing waits for the wall clock there, and real-time processes that keep both cores busy would
    take the machine from everything else for the whole run."""
    if value == OFF:
        return Scheduling(None, "--rt-priority off"), None
    if value == AUTO and not realtime:
        return Scheduling(None, "lockstep: --rt-priority N to ask for it"), None
    if value == AUTO:
        why = refusal(DEFAULT + 1)
        if why is None:
            return Scheduling(DEFAULT), None
        note = (f"real-time scheduling is not permitted here ({why}): the swarm runs at normal priority, and in real "
                f"time misses more deadlines; to allow it, {how_to_allow(DEFAULT + 1)}")
        return Scheduling(None, f"real-time scheduling not permitted: {why}"), note
    assert isinstance(value, int)
    check(value + 1)
    return Scheduling(value), None
