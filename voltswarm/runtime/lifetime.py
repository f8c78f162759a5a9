"""Processes that do not outlive the one that started them."""

from __future__ import annotations

import ctypes
import signal


def die_with_parent() -> None:
    """Linux: this process gets SIGTERM when its parent dies, so no component outlives its launcher (also as a
    `preexec_fn`: the setting survives exec)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass
