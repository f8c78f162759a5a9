"""Errors a user can act on. A leaf module: it imports nothing of the project, so every core may use it.

`VoltswarmError` is the one base; its `exit_code` is what `voltswarm` exits with:
- `InputError` (2): bad input found before the run starts: a file, a key, an option. It lists every
  problem at once (`CaseError` for case files, `ScenarioError` for scenarios and `--set`), each
  usually a `voltswarm.schema.Problem` naming its key.
- `RunError` (3): the run could not complete; `component` names what failed (the plant, an engine).
Anything else that escapes is a bug in voltswarm: the CLI prints its traceback and exits 3.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class VoltswarmError(Exception):
    """Base of every error voltswarm raises on purpose."""

    exit_code = 3


class InputError(VoltswarmError):
    """Bad input (a file, a key, an option). Lists every problem found, not just the first (exit 2)."""

    kind = "input"
    exit_code = 2

    def __init__(self, source: str, problems: Sequence[object] | str) -> None:
        """`problems`: one message, or the problems found (each printed by str(); voltswarm passes
        `voltswarm.schema.Problem`s, which name the key)."""
        self.source = source
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__(self.render())

    def __reduce__(self) -> tuple[type, tuple[str, list[Any]]]:  # picklable: it crosses process pools
        return type(self), (self.source, self.problems)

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

    def __reduce__(self) -> tuple[type, tuple[str, str]]:  # picklable: it crosses process pools
        return type(self), (self.component, self.message)


EXIT_LAW_FAILED = 4  # a swarm component's exit status when its law failed: its launcher says so and exits 3
LAW_FAILED = "its law failed:"  # how such a component's log says it, before the law's own words


def pandapower_module(what: str) -> object:
    """pandapower, imported for `what`; InputError saying how to install it when it is not (it is an extra)."""
    try:
        import pandapower
    except ModuleNotFoundError:
        raise InputError(what, "needs pandapower, an optional dependency: pip install 'voltswarm[pandapower]'") from None
    return pandapower
