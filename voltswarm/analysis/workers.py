"""Independent runs in worker processes, one per core, for the analysis commands (margin, loop, compare).

Ctrl-C and SIGTERM are the parent's to handle: the workers ignore SIGINT and die with their parent, SIGTERM
in the parent is raised as KeyboardInterrupt while the call lasts, and the pool is terminated whatever ends it.
The workers come from a fork server, never by forking the caller: a caller with threads (Zenoh's, a test
runner's) can hold a lock at the fork that the child would then wait on forever.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

T = TypeVar("T")


def _init() -> None:
    from voltswarm.runtime.lifetime import die_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()


def _interrupt(_sig: int, _frame: object) -> None:
    raise KeyboardInterrupt


def starmap(func: Callable[..., T], jobs: Sequence[tuple[Any, ...]]) -> list[T]:
    """func(*job) for every job, in parallel, results in the jobs' order; an error in a job is raised here."""
    before = signal.signal(signal.SIGTERM, _interrupt)  # before the pool: its start takes a while too
    pool = None
    try:
        pool = multiprocessing.get_context("forkserver").Pool(max(1, min(len(jobs), os.cpu_count() or 1)),
                                                              initializer=_init)
        return pool.starmap(func, jobs)
    finally:
        signal.signal(signal.SIGTERM, before)
        if pool is not None:
            pool.terminate()
            pool.join()
