"""Errors a user can act on. A leaf module: it imports nothing of the project, so every core may use it.

`VoltswarmError` is the one base; its `exit_code` is what `voltswarm` exits with:
- `InputError` (2): bad input found before the run starts: a file, a key, an option. It lists every
  problem at once (`CaseError` for case files, `ScenarioError` for scenarios and `--set`).
- `RunError` (3): the run could not complete; `component` names what failed (the plant, an engine).
Anything else that escapes is a bug in voltswarm: the CLI prints its traceback and exits 3.
"""

from __future__ import annotations

from dataclasses import dataclass


class VoltswarmError(Exception):
    """Base of every error voltswarm raises on purpose."""

    exit_code = 3


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input: where (dotted key path), what to do about it, and, when the value
    came from the command line rather than the file, that origin (e.g. "--set controller.law=magic")."""

    key: str
    message: str
    origin: str = ""

    def __str__(self) -> str:
        where = f"{self.origin} ({self.key})" if self.origin and self.key else (self.origin or self.key)
        return f"{where}: {self.message}" if where else self.message


class InputError(VoltswarmError):
    """Bad input (a file, a key, an option). Lists every problem found, not just the first (exit 2)."""

    kind = "input"
    exit_code = 2

    def __init__(self, source: str, problems: list[Problem] | Problem | str) -> None:
        if isinstance(problems, str):
            problems = [Problem("", problems)]
        elif isinstance(problems, Problem):
            problems = [problems]
        self.source = source
        self.problems = list(problems)
        super().__init__(self.render())

    def render(self) -> str:
        head = f"{self.kind} {self.source}" if self.source else self.kind
        if len(self.problems) == 1:
            return f"{head}: {self.problems[0]}"
        lines = [f"{head}: the following {len(self.problems)} errors occurred:"]
        lines += [f"  - {p}" for p in self.problems]
        return "\n".join(lines)


class CaseError(InputError):
    """A case file (network and devices) is malformed or inconsistent."""

    kind = "case"


class ScenarioError(InputError):
    """A scenario file or a --set override is malformed or inconsistent."""

    kind = "scenario"


class RunError(VoltswarmError):
    """The run could not complete (exit 3); `component` names what failed, the message says why."""

    exit_code = 3

    def __init__(self, component: str, message: str) -> None:
        self.component = component
        self.message = message
        super().__init__(f"{component}: {message}")
