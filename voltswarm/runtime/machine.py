"""What the machine's CPUs did over a run besides running it: the time a hypervisor gave to other guests.

On a virtual machine the host can take a virtual CPU away while a thread of the run is ready on it; Linux counts that
time as *steal* in /proc/stat. A real-time step that loses its core so misses its deadline whatever its scheduling
policy, so a run's report gives the share of CPU time stolen beside its misses: a run that missed while the host
took much of the CPU met the machine, not the swarm. Bare metal steals nothing; where /proc/stat is absent
(not Linux) the share is not known (None).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

STAT = Path("/proc/stat")


class CpuTicks(NamedTuple):
    """The CPU time of all CPUs since boot, in clock ticks: stolen by the hypervisor, and in total."""

    steal: int
    total: int


def cpu_ticks(stat: Path = STAT) -> CpuTicks | None:
    """All CPUs' steal and total ticks from the `cpu` line of /proc/stat; None where it cannot be read."""
    try:
        with stat.open() as f:
            fields = f.readline().split()
        if fields[0] != "cpu":
            return None
        ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal (guest is in user)
    except (OSError, ValueError, IndexError):
        return None
    if len(ticks) < 8:
        return None
    return CpuTicks(ticks[7], sum(ticks))


def steal_pct(start: CpuTicks | None, end: CpuTicks | None) -> float | None:
    """The share of the CPU time between two readings that the hypervisor took (%); None if either is missing or
    no time passed between them."""
    if start is None or end is None or end.total <= start.total:
        return None
    return 100.0 * max(0, end.steal - start.steal) / (end.total - start.total)
