"""Errors a user can act on: bad input found at load time, distinct from run-time failures."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input: where (file and dotted key path) and what to do about it."""

    key: str
    message: str

    def __str__(self) -> str:
        return f"{self.key}: {self.message}" if self.key else self.message


class InputError(Exception):
    """Bad input (a file, a key, an option). Lists every problem found, not just the first.

    The CLI turns it into exit status 2.
    """

    kind = "input"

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
