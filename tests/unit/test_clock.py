"""The real-time clock: the deadline timer fires when the loop waits on a step, at its deadline, and follows
the loop's step."""

from __future__ import annotations

import threading
import time

import pytest

from voltswarm.runtime.clock import DeadlineTimer, Pacer


@pytest.mark.realtime  # it times wake-ups against the wall clock: the real-time tier runs it on a machine left alone
def test_the_deadline_timer_fires_at_each_deadline_the_loop_waits_on_and_follows_the_loop():
    """A loop at step k waiting for it gets fire(k) at t0 + (k + DEADLINE_FRACTION)·dt, not before; steps it is
    not waiting on are not fired; a loop that jumps ahead is followed."""
    dt = 0.02
    pacer = Pacer(dt, t0=time.monotonic() + 0.01)
    state = {"k": 0, "waiting": True}
    fired: list[tuple[int, float]] = []
    done = threading.Event()

    def fire(k: int) -> None:
        fired.append((k, time.monotonic()))
        if k == 0:
            state["waiting"] = False  # step 1 is not waited on
            state["k"] = 1
        elif k == 1:
            pytest.fail("fired for a step nobody waited on")
        if k >= 5:
            done.set()

    timer = DeadlineTimer(pacer, lambda: state["k"], lambda k: state["waiting"] and k == state["k"], fire)
    try:
        time.sleep(pacer.deadline(1) + dt / 2 - time.monotonic())
        state["k"], state["waiting"] = 5, True  # the loop jumped to step 5 and waits
        assert done.wait(2.0)
    finally:
        timer.stop()
    assert [k for k, _ in fired] == [0, 5]
    for k, at in fired:
        assert pacer.deadline(k) <= at < pacer.deadline(k) + dt / 2, (k, at - pacer.deadline(k))
