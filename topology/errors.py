"""The one error type of the topology core: invalid graphs, link events or channel settings."""

from __future__ import annotations

from collections.abc import Sequence


class TopologyError(ValueError):
    """Invalid input; `problems` lists every problem found, each naming the item concerned."""

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems = list(problems)
        many = f"{len(self.problems)} problems: " + "; ".join(self.problems)
        super().__init__(self.problems[0] if len(self.problems) == 1 else many)
