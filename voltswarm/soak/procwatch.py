"""Resident memory and CPU time of a launcher and of every swarm process it started, sampled from /proc.

`ProcessWatch` is a thread in the launcher's process (`voltswarm soak`). Every `every_s` it reads, for the
launcher itself and for each of its child processes that is a swarm component (`python -m voltswarm
plant|topology|agent ...`, found by its parent pid and its command line), VmRSS from /proc/<pid>/status and
utime + stime from /proc/<pid>/stat. A component restarted by a fault is a new process: a new `Life` of the
same name. Nothing here is in a numerical core or on the bus; Linux only (elsewhere `available()` is false).

Each sample is (wall s since the watch started, simulated s the run had reached then, RSS KiB, CPU s). The
samples are kept in arrays of floats, 32 bytes a sample, so that the watch does not itself grow the
launcher's memory by more than about 1 MiB per 30 000 samples.
"""

from __future__ import annotations

import os
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

PROC = Path("/proc")
COMPONENTS = ("plant", "topology", "agent")
LAUNCHER = "launcher"


def available() -> bool:
    return (PROC / "self" / "stat").exists()


@dataclass
class Life:
    """One process of a component, from the first sample that saw it to the last."""

    name: str  # launcher, plant, topology or agent-<id>
    life: int  # 1 for the first process of the name, 2 for its first restart, ...
    pid: int
    wall_s: array[float] = field(default_factory=lambda: array("d"))
    sim_s: array[float] = field(default_factory=lambda: array("d"))
    rss_kib: array[float] = field(default_factory=lambda: array("d"))
    cpu_s: array[float] = field(default_factory=lambda: array("d"))

    @property
    def label(self) -> str:
        return self.name if self.life == 1 else f"{self.name} (life {self.life})"


def read_rss_kib(pid: int) -> int | None:
    """VmRSS of a process (KiB); None if it is gone (or a zombie, which has none)."""
    try:
        for line in (PROC / str(pid) / "status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def _stat(pid: int) -> list[str] | None:
    """The fields of /proc/<pid>/stat after the command name (field 3, the state, is [0])."""
    try:
        text = (PROC / str(pid) / "stat").read_text()
    except OSError:
        return None
    return text[text.rfind(")") + 2:].split()


def read_cpu_s(pid: int) -> float | None:
    """utime + stime of a process, all its threads (s); None if it is gone."""
    f = _stat(pid)
    if f is None or len(f) < 13:
        return None
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def component_of(pid: int) -> str | None:
    """plant, topology or agent-<id> for a swarm component's process (from its command line), else None."""
    try:
        argv = (PROC / str(pid) / "cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return None
    if argv[1:3] != ["-m", "voltswarm"]:
        return None
    rest = argv[3:]
    if not rest or rest[0] not in COMPONENTS:
        return None
    if rest[0] != "agent":
        return rest[0]
    return f"agent-{rest[rest.index('--id') + 1]}" if "--id" in rest[:-1] else None


def children(parent: int) -> dict[int, str]:
    """{pid: component} of the swarm components whose parent is `parent`."""
    out = {}
    for d in PROC.iterdir():
        if not d.name.isdigit():
            continue
        f = _stat(int(d.name))
        if f is None or len(f) < 2 or int(f[1]) != parent or f[0] == "Z":
            continue
        name = component_of(int(d.name))
        if name is not None:
            out[int(d.name)] = name
    return out


class ProcessWatch:
    """Samples the launcher (this process) and its swarm components every `every_s` in a daemon thread until
    `stop()`; `sim_s()` says how far the run has got (for the samples' simulated time)."""

    def __init__(self, every_s: float, sim_s: Callable[[], float] = lambda: 0.0) -> None:
        self.every_s = every_s
        self.sim_s = sim_s
        self.lives: list[Life] = []
        self._by_pid: dict[int, Life] = {}
        self.t0 = time.monotonic()  # the samples' wall_s count from here (the system's monotonic clock, s)
        self._stop = threading.Event()
        self._lock = threading.Lock()  # a sample is appended whole; readers copy under it (`snapshot`)
        self._thread = threading.Thread(target=self._loop, name="voltswarm-procwatch", daemon=True)
        self.errors = 0  # processes gone between listing and reading them
        self.failure: str | None = None  # what stopped a sample, if anything did (the watch goes on)

    def start(self) -> None:
        self.t0 = time.monotonic()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _loop(self) -> None:
        while True:
            try:
                self.sample()
            except Exception as exc:  # the sampler must not die silently: the report says so
                self.failure = f"{type(exc).__name__}: {exc}"
            if self._stop.wait(self.every_s):
                return

    def sample(self) -> None:
        """One sample of every process now."""
        me = os.getpid()
        procs = {me: LAUNCHER, **children(me)}
        sim = float(self.sim_s())
        for pid, name in procs.items():
            wall = time.monotonic() - self.t0  # this process's moment (listing them all takes a while under load)
            rss, cpu = read_rss_kib(pid), read_cpu_s(pid)
            if rss is None or cpu is None:
                self.errors += 1
                continue
            with self._lock:
                life = self._by_pid.get(pid)
                if life is None:
                    life = Life(name, 1 + sum(1 for x in self.lives if x.name == name), pid)
                    self._by_pid[pid] = life
                    self.lives.append(life)
                life.wall_s.append(wall)
                life.sim_s.append(sim)
                life.rss_kib.append(float(rss))
                life.cpu_s.append(cpu)

    def snapshot(self) -> list[Life]:
        """A copy of every life's samples so far, taken whole (the thread may be sampling meanwhile)."""
        with self._lock:
            return [Life(x.name, x.life, x.pid, array("d", x.wall_s), array("d", x.sim_s), array("d", x.rss_kib),
                         array("d", x.cpu_s)) for x in self.lives]

    def latest(self) -> dict[str, float]:
        """The latest RSS (MiB) of each component's current process (for progress lines)."""
        out: dict[str, float] = {}
        for life in self.snapshot():
            if len(life.rss_kib):
                out[life.name] = life.rss_kib[-1] / 1024.0
        return out
