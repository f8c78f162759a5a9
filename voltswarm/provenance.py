"""Where a measurement was made: the date, the code and the machine, in one line every benchmark and `voltswarm
compare --markdown` print first, so that a table pasted into docs/results/ carries its own stamp.

The code is the commit of the clone voltswarm runs from (with `+changes` when its tracked files differ from it),
else the installed version; the machine is the CPU model, its cores, memory, kernel and Python. A leaf module:
it imports nothing of the project.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def commit() -> str:
    """The short commit of the clone this package runs from, `+changes` if its tracked files differ; else the
    installed version (`voltswarm 0.1.0`)."""
    if (ROOT / ".git").exists():
        try:
            head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                  text=True, timeout=10, check=True).stdout.strip()
            dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=10, check=True).stdout.strip()
            return head + ("+changes" if dirty else "")
        except (OSError, subprocess.SubprocessError):
            pass
    try:
        return f"voltswarm {importlib.metadata.version('voltswarm')}"
    except importlib.metadata.PackageNotFoundError:
        return "voltswarm (version unknown)"


def machine() -> str:
    """The CPU model, cores, memory, kernel and Python of this host, e.g. `AMD EPYC, 2 cores, 24 GB, Linux 7.3,
    Python 3.11.7`."""
    cpu = platform.processor() or platform.machine()
    mem = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        kib = next(int(line.split()[1]) for line in Path("/proc/meminfo").read_text().splitlines()
                   if line.startswith("MemTotal"))
        mem = f", {round(kib / 1024 ** 2)} GB"
    except (OSError, StopIteration, ValueError):
        pass
    kernel = ".".join(platform.release().split(".")[:2])
    return (f"{cpu}, {os.cpu_count()} cores{mem}, {platform.system()} {kernel}, "
            f"Python {platform.python_version()}")


def stamp(command: str) -> str:
    """One line: when (UTC, to the minute), at which commit, on which machine, by which command."""
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"Measured {now} at {commit()} on {machine()} · reproduce: `{command}`"
