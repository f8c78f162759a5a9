"""The one error type of the topology core: invalid graphs, link events or channel settings."""

from __future__ import annotations

from collections.abc import Sequence

from voltswarm.errors import VoltswarmError


class TopologyError(VoltswarmError, ValueError):
    """Invalid input (exit 2 if it reaches the CLI); `problems` lists every problem, each naming its item."""

    exit_code = 2

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems = list(problems)
        many = f"{len(self.problems)} problems: " + "; ".join(self.problems)
        super().__init__(self.problems[0] if len(self.problems) == 1 else many)
