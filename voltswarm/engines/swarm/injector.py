"""The launcher's side of scripted process faults (`voltswarm.scenario.faults`): the plant server asks, this does it.

The plant server sends a `FaultRequest` at the start of the step a fault is due; the launcher SIGKILLs,
restarts, SIGSTOPs or SIGCONTs the target's process group and answers `FaultDone`. A kill waits for the
process to be gone, and starts its next process standing by if it is to be restarted (it loads meanwhile:
`Children.stand_by`); a restart lets that process go once the old liveliness token has gone, and waits
for its new one (the new process is served its restart step, and an agent its IIDG's Q0, with its
configuration). In lockstep an agent is killed only once the recorder has all its trace rows before the
fault's step, so that every run records the same. Killing the plant server ends the run: a `RunError`
naming it (exit 3).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from voltswarm.engines.swarm.coordinator import Coordinator
from voltswarm.engines.swarm.launcher import Children
from voltswarm.errors import RunError
from voltswarm.results.summary import FaultResult
from voltswarm.runtime import wire
from voltswarm.runtime.clock import LOCKSTEP
from voltswarm.runtime.timeouts import FAULT_LATE_S, FAULT_WAIT_S, RESUME_GRACE_S, START_LEAD_S
from voltswarm.scenario import faults as flt
from voltswarm.scenario.plan import RunPlan


def _until(coord: Coordinator, done: Callable[[], bool], timeout_s: float, check: Callable[[], None] = lambda: None
           ) -> bool:
    """Record (pump the bus) until done() or the timeout; whether done."""
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > deadline:
            return False
        check()
        coord.pump(0.01)
    return True


class Injector:
    """The faults of one run: `perform` each request as it comes, `poll` in the recording loop (a restart is
    answered once the new process is up, and the loop records meanwhile)."""

    def __init__(self, plan: RunPlan, coord: Coordinator, children: Children, clock: str, startup_timeout_s: float
                 ) -> None:
        self.plan, self.coord, self.children, self.clock = plan, coord, children, clock
        self.startup_timeout_s = startup_timeout_s
        self.starting: list[tuple[wire.FaultRequest, float]] = []  # restarts not up yet, with their deadlines
        self.done: set[tuple[int, str, str]] = set()  # operations performed (a request may come twice)
        self.planned = list(flt.operations(plan.faults))  # real time: done on the wall clock if no request came
        self.restarts = {(f.k, f.target) for f in plan.faults if f.action == flt.KILL and f.k_back is not None}
        self.when: dict[tuple[int, str, str], float] = {}  # each operation done: when (monotonic s)
        self.up: dict[tuple[int, str], float] = {}  # each restart: when its new process's token was up (monotonic s)

    def poll(self) -> None:
        """Take the plant's requests; answer the restarts whose process is up (RunError for one that is not in time)."""
        coord = self.coord
        while coord.requests:
            self.perform(coord.requests.pop(0))
        if self.clock != LOCKSTEP and coord.go_at is not None:  # the plant's request may be lost with a transport
            late = time.monotonic() - coord.go_at - FAULT_LATE_S
            while self.planned and self.planned[0].k * self.plan.dt < late:
                op = self.planned.pop(0)
                if (op.k, op.target, op.op) not in self.done:
                    print(f"voltswarm: the plant server did not ask for {op.op} {op.target} at step {op.k}; done "
                          f"{FAULT_LATE_S:g} s late on the wall clock", file=sys.stderr)
                    self.perform(wire.FaultRequest(op.k, op.target, op.op))
        for m, deadline in list(self.starting):
            if m.target in coord.alive:
                self.up[(m.k, m.target)] = time.monotonic()
                self.starting.remove((m, deadline))
                coord.faulted.discard(m.target)
                coord.answer_fault(m)
            elif time.monotonic() > deadline:
                raise RunError(m.target, f"was restarted at step {m.k} but did not come up within "
                               f"{self.startup_timeout_s:g} s")

    def perform(self, m: wire.FaultRequest) -> None:
        """Do one fault operation and answer the plant server (see the module docstring)."""
        coord, children = self.coord, self.children
        name, op = m.target, m.op
        if (m.k, name, op) in self.done:  # asked again (lockstep: the answer was lost): answer again
            if not any(s == m for s, _ in self.starting):
                coord.answer_fault(m)
            return
        self.done.add((m.k, name, op))
        self.when[(m.k, name, op)] = time.monotonic()
        agent = flt.agent_of(name)
        if op == flt.KILL:
            if name == flt.PLANT:
                children.kill(name)
                raise RunError(name, f"was killed by the scenario's fault at step {m.k} (t = {m.k * self.plan.dt:g} s): "
                               "a run cannot go on without its grid (the agents held their last set points)")
            if agent is not None and self.clock == LOCKSTEP:
                _until(coord, lambda: coord.recorder.has_rows(agent, m.k), FAULT_WAIT_S)
            coord.faulted.add(name)
            children.kill(name)
            coord.recorder.killed(name)
            if (m.k, name) in self.restarts:  # its next process loads during the outage
                children.stand_by(name)
        elif op == flt.RESTART:
            _until(coord, lambda: name not in coord.alive, FAULT_WAIT_S)  # the killed process's token
            coord.restart_config(name, m.k)
            coord.recorder.restarted(name, m.k)
            children.restart(name)
            self.starting.append((m, time.monotonic() + self.startup_timeout_s))
            return
        elif op == flt.PAUSE:
            children.pause(name, True)
            coord.faulted.add(name)
        elif op == flt.RESUME:  # its token may have gone (the lease): it has RESUME_GRACE_S to be back
            children.pause(name, False)
            coord.faulted.discard(name)
            coord.returning[name] = time.monotonic() + RESUME_GRACE_S
        coord.answer_fault(m)

    def results(self) -> tuple[FaultResult, ...]:
        """Each fault of the plan as it was done (summary.json `faults`)."""
        go, dt = self.coord.go_at, self.plan.dt
        if go is not None and self.clock != LOCKSTEP:
            go += START_LEAD_S

        def wall(t: float | None) -> float | None:
            return t - go if t is not None and go is not None else None

        out = []
        for f in self.plan.faults:
            back = flt.RESTART if f.action == flt.KILL else flt.RESUME
            done = self.when.get((f.k, f.target, f.action))
            back_t = self.when.get((f.k_back, f.target, back)) if f.k_back is not None else None
            up = self.up.get((f.k_back, f.target)) if f.k_back is not None and f.action == flt.KILL else None
            out.append(FaultResult(
                target=f.target, action=f.action, t_s=f.k * dt, until_s=f.k_back * dt if f.k_back is not None else None,
                done_s=wall(done), back_s=wall(back_t),
                up_s=up - back_t if up is not None and back_t is not None else None))
        return tuple(out)
