"""The engines that run a plan, by name: `voltswarm run --engine NAME` takes its choices from `ENGINES`.

An engine is a module with `run(plan, sinks, control, clock) -> Summary`. It reads the run plan only
(never the scenario, its checks or another engine), emits every trace sample to the sinks, and
always ends them with a summary, also when the run is interrupted or fails (then it re-raises the
failure). Engines are imported when used, so the registry costs nothing. `outcome` is what every engine turns
its observations into: the trace samples and the summary.

Imports: voltswarm.agents, voltswarm.plant, voltswarm.topology, voltswarm.scenario.plan, voltswarm.scenario.faults,
voltswarm.scenario.timeline, voltswarm.results, voltswarm.runtime, voltswarm.components.config; an engine imports no
other engine.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from voltswarm.results.sinks import Sink
    from voltswarm.results.summary import Summary
    from voltswarm.scenario.plan import RunPlan


@dataclass
class RunControl:
    """How the caller steers a running engine: `stop` is set (e.g. by a signal handler) to ask it to end
    at the next step, keeping what was recorded; `progress(t, total)` is called about twice a second."""

    stop: str | None = None
    progress: Callable[[float, float], None] | None = None


@dataclass(frozen=True)
class Engine:
    name: str
    clocks: tuple[str, ...]
    help: str
    module: str

    def run(self, plan: RunPlan, sinks: Sequence[Sink], control: RunControl, clock: str) -> Summary:
        if clock not in self.clocks:
            raise ValueError(f"engine {self.name} has no {clock!r} clock; it has {', '.join(self.clocks)}")
        mod = importlib.import_module(self.module)
        summary: Summary = mod.run(plan, sinks, control, clock)
        return summary


ENGINES = {e.name: e for e in (
    Engine("swarm", ("lockstep", "realtime"), "every agent its own process, with a plant server and a topology controller, "
           "over Zenoh on this host", "voltswarm.engines.swarm"),
    Engine("inprocess", ("lockstep",), "plant, agents and channel stepped in one process: the deterministic "
           "reference", "voltswarm.engines.inprocess"),
)}
CLOCKS = tuple(sorted({c for e in ENGINES.values() for c in e.clocks}))
