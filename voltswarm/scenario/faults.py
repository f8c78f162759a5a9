"""Scripted process faults (`[[faults]]`): what happens to which process at which control step.

A fault SIGKILLs a process (`kill`, restarted at `until_s` if given) or SIGSTOPs it (`pause`, a hung
process, SIGCONT at `until_s`). Times become steps by `voltswarm.timebase.step_at`: a fault happens at
the start of its step, before the plant publishes that step's measurement. The plant server is the
clock of the run, so it asks the launcher for each operation when its step begins (in lockstep it
waits until the operation is done, which makes a fault run deterministic; in real time it goes on).
Pure data: nothing here touches a process.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

KILL, PAUSE = "kill", "pause"
ACTIONS = (KILL, PAUSE)
RESTART, RESUME = "restart", "resume"
OPERATIONS = (KILL, RESTART, PAUSE, RESUME)
PLANT, TOPOLOGY = "plant", "topology"


@dataclass(frozen=True)
class Fault:
    """One `[[faults]]` entry: `target` (plant, topology or agent-<id>) is killed or paused at the start of
    step k and restarted or resumed at the start of step k_back, or never (None)."""

    target: str
    action: str
    k: int
    k_back: int | None


def agent_of(target: str) -> str | None:
    """The agent id of a process name (agent-<id>), None for the plant server and the topology controller."""
    return target.removeprefix("agent-") if target.startswith("agent-") else None


@dataclass(frozen=True)
class Operation:
    """What the launcher does to a process at the start of step k: kill, restart, pause or resume."""

    k: int
    target: str
    op: str


def operations(faults: Sequence[Fault]) -> tuple[Operation, ...]:
    """Every operation of the faults, in step order (then by target)."""
    ops = []
    for f in faults:
        ops.append(Operation(f.k, f.target, f.action))
        if f.k_back is not None:
            ops.append(Operation(f.k_back, f.target, RESTART if f.action == KILL else RESUME))
    return tuple(sorted(ops, key=lambda o: (o.k, o.target)))


@dataclass(frozen=True)
class Outage:
    """A process not running over steps [k, k_back) (k_back None: to the end); restart: it comes back as a new
    process (a kill), else as the same one (a pause)."""

    k: int
    k_back: int | None
    restart: bool

    def covers(self, k: int) -> bool:
        return self.k <= k and (self.k_back is None or k < self.k_back)


def outages(faults: Sequence[Fault], target: str) -> tuple[Outage, ...]:
    """The outages of one process, in step order."""
    return tuple(sorted((Outage(f.k, f.k_back, f.action == KILL) for f in faults if f.target == target),
                        key=lambda o: o.k))
