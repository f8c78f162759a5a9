"""Freed heap memory goes back to the OS: one thread per process that calls glibc's `malloc_trim(0)` every second.

Zenoh keeps a received message in its receive buffer until the message is read. When a process falls behind
(an overloaded real-time step, a burst of states), the backlog is read a moment later and freed, but glibc keeps
the freed pages: without the trimming, a process's resident memory stays at the largest backlog it ever had, and
a long run can fail its memory bound on that alone (docs/concepts/swarm.md, Soak with churn: Found by soaking). Unlike
glibc's own trimming of the top of a heap, `malloc_trim` also gives back the free pages inside the heaps of every
thread's arena; once a second, because a call that finds nothing to give back costs next to nothing.

The thread runs at the scheduling policy of the thread that starts it (the process's real-time priority, if it
has one), so that it never holds an arena's lock while a higher-priority thread of its process waits for it.
Where the C library is not glibc (no `malloc_trim`) nothing is started.
"""

from __future__ import annotations

import ctypes
import threading
import time
from collections.abc import Callable

EVERY_S = 1.0

_started = threading.Lock()
_thread: threading.Thread | None = None


def trimmer() -> Callable[[], int] | None:
    """glibc's malloc_trim(0) as a function (it releases the GIL while it runs), or None without glibc. Looked up
    among the symbols the process has loaded (`ctypes.util.find_library` would run ldconfig at every start)."""
    fn = getattr(ctypes.CDLL(None), "malloc_trim", None)
    if fn is None:
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return lambda: int(fn(0))


def _loop(trim: Callable[[], int], every_s: float) -> None:
    while True:
        time.sleep(every_s)
        trim()


def keep_trimmed(every_s: float = EVERY_S) -> None:
    """Start this process's trimming thread, once (later calls do nothing; without glibc, nothing)."""
    global _thread
    with _started:
        if _thread is None and (trim := trimmer()) is not None:
            _thread = threading.Thread(target=_loop, args=(trim, every_s), name="heap-trim", daemon=True)
            _thread.start()
