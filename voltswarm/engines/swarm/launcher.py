"""The swarm's processes on this host: started, watched, and always stopped.

Each component runs as `python -m voltswarm <component> ...` in its own session (process group), with
its stderr in a log file, the run's id in its environment (VOLTSWARM_RUN_ID) and, on Linux, a signal to
stop if the launcher dies. `stop_all` sends SIGTERM to every group still running, waits, then SIGKILL:
no process survives the launcher, whether the run ends, is interrupted or a component fails.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from voltswarm.errors import EXIT_LAW_FAILED, LAW_FAILED, RunError
from voltswarm.runtime import rtsched
from voltswarm.runtime.timeouts import STOP_GRACE_S

TAIL_LINES = 12


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]
    log: Path
    fh: IO[bytes]
    argv: list[str]
    killed: bool = False  # by a scripted fault, or it died and the run goes on without it: its exit is not a failure
    standing_by: bool = False  # started with --standby: loaded, waiting for its go on stdin
    stdin_line: bytes = b""  # its identity, written first to its standard input (`--certs -`)


class Children:
    """The component processes of one run."""

    def __init__(self, run_id: str, log_dir: Path) -> None:
        self.run_id = run_id
        self.log_dir = log_dir
        self.children: list[Child] = []

    def start(self, name: str, argv: list[str], standby: bool = False, stdin_line: bytes = b"") -> None:
        """Start a component's process; `standby`: with --standby, to be let go by `restart`; `stdin_line`: written
        to its standard input first (its identity: `--certs -`), through a pipe, so never to disk."""
        lives = sum(1 for c in self.children if c.name == name)
        log = self.log_dir / (f"{name}.log" if not lives else f"{name}.{lives + 1}.log")  # a restart: its own log
        fh = log.open("wb")
        env = {**os.environ, "VOLTSWARM_RUN_ID": self.run_id, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen([sys.executable, "-m", "voltswarm", *argv, *(["--standby"] if standby else [])],
                                stdin=subprocess.PIPE if standby or stdin_line else subprocess.DEVNULL, stdout=fh,
                                stderr=subprocess.STDOUT, env=env, start_new_session=True)
        self.children.append(Child(name, proc, log, fh, argv, standing_by=standby, stdin_line=stdin_line))
        if stdin_line:
            assert proc.stdin is not None
            with contextlib.suppress(BrokenPipeError):  # it died at once: `check` names it
                proc.stdin.write(stdin_line)
                proc.stdin.flush()
                if not standby:
                    proc.stdin.close()

    def current(self, name: str) -> Child:
        """The latest process of a component (a restarted one has had several)."""
        return next(c for c in reversed(self.children) if c.name == name)

    def kill(self, name: str) -> None:
        """SIGKILL a component's process group (a scripted fault) and wait for it."""
        c = self.current(name)
        c.killed = True
        _signal(c.proc.pid, signal.SIGKILL)
        c.proc.wait()
        c.fh.close()  # its log is complete; a soak restarts processes by the thousand, each with its own log

    def stand_by(self, name: str) -> None:
        """Start the next process of a component just killed, with its command line and --standby: it loads
        (interpreter and imports: docs/concepts/swarm.md, Process faults) during the outage, at the normal policy
        (`rtsched.children_at_normal`: its imports must not take a core from the running swarm), and waits for
        `restart`, which raises it."""
        with rtsched.children_at_normal():
            self.start(name, self.current(name).argv, standby=True, stdin_line=self.current(name).stdin_line)

    def restart(self, name: str) -> None:
        """Let a killed component's process standing by go (`stand_by`; one is stood by first if none is), at the
        real-time priority its command line asks for from now on, whether it has finished loading or not."""
        if not self.current(name).standing_by:
            self.stand_by(name)
        c = self.current(name)
        c.standing_by = False
        if rtsched.OPTION in c.argv:
            rtsched.raise_process(c.proc.pid, int(c.argv[c.argv.index(rtsched.OPTION) + 1]))
        assert c.proc.stdin is not None
        with contextlib.suppress(BrokenPipeError):  # it died meanwhile: `check` names it
            c.proc.stdin.write(b"go\n")
            c.proc.stdin.close()

    def pause(self, name: str, paused: bool) -> None:
        """SIGSTOP (paused) or SIGCONT a component's process group (a scripted fault: a hung process)."""
        _signal(self.current(name).proc.pid, signal.SIGSTOP if paused else signal.SIGCONT)

    def tail(self, child: Child) -> str:
        if not child.fh.closed:
            child.fh.flush()
        lines = child.log.read_text(encoding="utf-8", errors="replace").splitlines()[-TAIL_LINES:]
        return "\n".join(f"    {ln}" for ln in lines) or "    (it printed nothing)"

    def check(self, survivable: Callable[[str], bool] = lambda name: False) -> list[Child]:
        """RunError naming the first component that exited with a failure, with its last lines, unless
        `survivable(its name)`: then it is taken as killed, and returned (the components that died so since the last
        call)."""
        died = []
        for c in self.children:
            code = c.proc.poll()
            if code is not None and code != 0 and not c.killed:
                if code == EXIT_LAW_FAILED:  # not a crash: the law failed, and the run cannot go on with it
                    said = next((ln for ln in reversed(self.tail(c).splitlines()) if LAW_FAILED in ln), "")
                    raise RunError(c.name, f"{LAW_FAILED} {said.partition(LAW_FAILED)[2].strip()} (its log: {c.log}); "
                                   "the run stopped there (the trace holds the rows before): fix the law "
                                   "(docs/concepts/your-own-law.md)")
                if not survivable(c.name):
                    raise RunError(c.name, f"exited with status {code}; its last lines ({c.log}):\n{self.tail(c)}")
                c.killed = True
                died.append(c)
        return died

    def running(self, name: str) -> bool:
        """Whether this launcher started a process for component `name` and its latest one has not exited (it may be
        paused or hung: its liveliness token goes, its process stays)."""
        return any(c.name == name for c in self.children) and self.current(name).proc.poll() is None

    def all_exited(self) -> bool:
        return all(c.proc.poll() is not None for c in self.children)

    def stop_all(self, grace_s: float = STOP_GRACE_S, wait: Callable[[float], None] = time.sleep) -> None:
        """SIGTERM (and SIGCONT, for one a fault paused) to every process group still running, SIGKILL after
        grace_s; waits for all. `wait(s)` passes the time meanwhile (the coordinator records what still comes)."""
        for c in self.children:
            if c.proc.poll() is None:
                _signal(c.proc.pid, signal.SIGTERM)
                _signal(c.proc.pid, signal.SIGCONT)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and not self.all_exited():
            wait(0.02)
        for c in self.children:
            if c.proc.poll() is None:  # it did not stop: its threads' stacks go to its log (faulthandler), then KILL
                _signal(c.proc.pid, signal.SIGUSR1)
                time.sleep(0.2)
            _signal(c.proc.pid, signal.SIGKILL)  # the group, in case a component left a child of its own
            c.proc.wait()
            c.fh.close()
            if c.proc.stdin is not None:
                with contextlib.suppress(BrokenPipeError):
                    c.proc.stdin.close()


def _signal(pgid: int, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)
