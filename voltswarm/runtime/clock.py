"""The swarm's clocks: where pacing lives (never in the integrator or the controller).

- lockstep: simulated time only. Step k begins when the plant server has every agent's set point of
  step k − 1; nothing waits for the wall clock, nothing can miss a deadline, and the run is one
  deterministic discrete-time system.
- realtime: step k begins at t0 + k·dt on the host's monotonic clock (`Pacer`), when the plant server
  publishes the measurements of step k. The set points of step k are due before step k + 1 begins
  (an implicit deadline: DEADLINE_FRACTION = 1 control period after step k began); the plant model
  applies them over step k, as in lockstep (the controller's computing time inside the period is not
  modelled, the paper's discrete-time loop). The plant integrates once every set point is in, or at
  the deadline with those that are: an agent whose set point is not in misses the deadline, and its
  IIDG keeps the V_n it had (zero-order hold); step k + 1's measurements then go out as soon as the
  plant has integrated (late by that much). If the plant falls behind, the next step starts as soon
  as it can and the lag shows in the latencies; steps are never skipped.

`DeadlineTimer` is the thread that tells a waiting loop that its deadline has passed (Zenoh's FIFO
receive has no timeout, and a callback that hands messages to a queue with a timeout cost the plant
server several times more deadline misses: each message then also passes the GIL between threads):
one wake-up per step, at the deadline. Threads that pace ask the kernel for a timer slack of 1 µs
(Linux), so that their sleeps end on time.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
import time
from collections.abc import Callable

from voltswarm.runtime.timeouts import START_LEAD_S

LOCKSTEP = "lockstep"
REALTIME = "realtime"
CLOCKS = (LOCKSTEP, REALTIME)
DEADLINE_FRACTION = 1.0  # control periods after a step begins: when its set points are due


def precise_sleeps() -> None:
    """Linux: this thread's sleeps end within about 1 µs of their time (PR_SET_TIMERSLACK, default 50 µs)."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(29, 1000)  # PR_SET_TIMERSLACK, ns


def sleep_until(t: float) -> None:
    """Sleep until time.monotonic() ≥ t (s)."""
    while (left := t - time.monotonic()) > 0:
        time.sleep(left)


class Pacer:
    """Step k of a realtime run starts at t0 + k·dt (s, monotonic clock)."""

    def __init__(self, dt: float, t0: float | None = None) -> None:
        if not dt > 0:
            raise ValueError(f"the control period must be > 0 s; got {dt!r}")
        self.dt = dt
        self.t0 = time.monotonic() + START_LEAD_S if t0 is None else t0

    def start_of(self, k: int) -> float:
        return self.t0 + k * self.dt

    def deadline(self, k: int) -> float:
        """When the set points of step k are due (s, monotonic)."""
        return self.t0 + (k + DEADLINE_FRACTION) * self.dt

    def wait_start(self, k: int) -> float:
        """Sleep until step k starts; how late it starts (s, 0 if on time)."""
        sleep_until(self.start_of(k))
        return max(0.0, time.monotonic() - self.start_of(k))


class _Thread:
    """A daemon thread that runs `_run` until `stop()` (which waits for it, at most 1 s)."""

    def _start(self, name: str) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


class DeadlineTimer(_Thread):
    """Calls fire(k) from its own thread at the deadline of step k, for every k from 0, if waiting(k) is
    true then (the loop waits for step k's set points); fire must not raise. It follows the loop's step
    (`current()`): a loop that is late for a step it has not begun waiting on must see for itself that
    the deadline has passed (`Pacer.deadline`), after it says it waits. Stop it with `stop()`."""

    def __init__(self, pacer: Pacer, current: Callable[[], int], waiting: Callable[[int], bool],
                 fire: Callable[[int], None]) -> None:
        self.pacer, self.current, self.waiting, self.fire = pacer, current, waiting, fire
        self._start("deadlines")

    def _run(self) -> None:
        precise_sleeps()
        k = 0
        while not self._stop.is_set():
            k = max(k, self.current())
            if self._stop.wait(max(0.0, self.pacer.deadline(k) - time.monotonic())):
                return
            if self.waiting(k):
                self.fire(k)
            k = max(k + 1, self.current())


class Watchdog(_Thread):
    """Calls fire(k) from its own thread when the loop has been at step k (`current()`) for every_s and
    `waiting(k)` is true; again every every_s while it stays there. Stop it with `stop()`."""

    def __init__(self, every_s: float, current: Callable[[], int], waiting: Callable[[int], bool],
                 fire: Callable[[int], None]) -> None:
        self.every_s, self.current, self.waiting, self.fire = every_s, current, waiting, fire
        self._start("watchdog")

    def _run(self) -> None:
        last = -1
        while not self._stop.wait(self.every_s):
            k = self.current()
            if k == last and self.waiting(k):
                self.fire(k)
            last = k
