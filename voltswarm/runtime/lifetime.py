"""Processes that do not outlive the one that started them, and that hear a stop whichever thread it reached."""

from __future__ import annotations

import contextlib
import ctypes
import os
import select
import signal
from collections.abc import Sequence
from types import TracebackType


def die_with_parent() -> None:
    """Linux: this process gets SIGTERM when its parent dies, so no component outlives its launcher (also as a
    `preexec_fn`: the setting survives exec)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class SignalWake:
    """A pipe the main thread waits on, written to by every signal, whichever thread the kernel gave it to.

    A signal sent to the process (PR_SET_PDEATHSIG's SIGTERM, a terminal's Ctrl-C) goes to any one thread that does
    not block it, one of Zenoh's as well, and then does not interrupt the main thread's blocking wait: the Python
    handler, which only the main thread runs, would wait for that wait to end by itself (a component outlived its
    SIGKILLed launcher so: docs/notes/implementation.md). Python's C handler writes to `signal.set_wakeup_fd` on
    whichever thread it runs, and the main thread runs the Python handler as soon as `wait` returns. Main thread
    only, as a context manager."""

    def __init__(self) -> None:
        self.r, self.w = os.pipe()
        for fd in (self.r, self.w):
            os.set_blocking(fd, False)
        self.before = -1

    def __enter__(self) -> SignalWake:
        self.before = signal.set_wakeup_fd(self.w, warn_on_full_buffer=False)
        return self

    def __exit__(self, *_exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        signal.set_wakeup_fd(self.before)
        os.close(self.r)
        os.close(self.w)

    def poke(self) -> None:
        """Wake the main thread's `wait` (from any thread: a worker that has finished)."""
        with contextlib.suppress(OSError):  # the pipe is full: the main thread is awake already
            os.write(self.w, b"\0")

    def wait(self, also: Sequence[int] = ()) -> list[int]:
        """Block until a signal comes, `poke` is called or one of the file descriptors `also` is readable; return
        those of `also` that are. The signals' Python handlers run when this returns (or inside it, if the main
        thread took the signal)."""
        ready = select.select([self.r, *also], [], [])[0]
        if self.r in ready:
            with contextlib.suppress(BlockingIOError):
                os.read(self.r, 4096)
        return [f for f in ready if f is not self.r]
