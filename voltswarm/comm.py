"""The scenario's communication network as topology objects: the graph and the compiled link schedule."""

from __future__ import annotations

from typing import TYPE_CHECKING

from voltswarm.topology import graphs
from voltswarm.topology.schedule import (
    AgentOutage,
    LinkEvent,
    LinkOutage,
    LinkSchedule,
    PeriodicToggle,
    RandomGraphSwitching,
    RandomLinkSwitching,
    compile_schedule,
)

if TYPE_CHECKING:
    from voltswarm.scenario import Scenario


def build_graph(sc: Scenario) -> graphs.Graph:
    """The base communication graph (raises ValueError / GraphError naming the problem)."""
    net, ids = sc.network, list(sc.agent_ids)
    if not ids:
        raise ValueError("there are no agents")
    kind = net["graph"]
    if kind == "ring":
        return graphs.ring(ids) if len(ids) > 2 else graphs.line(ids)
    if kind == "line":
        return graphs.line(ids)
    if kind == "complete":
        return graphs.complete(ids)
    if kind == "random":
        return graphs.random_connected(ids, seed=sc.meta["seed"], mean_degree=net["mean_degree"])
    edges = net["edges"]
    if not edges:
        raise ValueError("graph = \"edges\" needs a non-empty list of links [[\"1\", \"2\"], ...]")
    if not all(isinstance(e, list) and len(e) == 2 and all(isinstance(a, str) for a in e) for e in edges):
        raise ValueError("every entry must be a pair of agent ids, e.g. [\"1\", \"2\"]")
    return graphs.from_edges(ids, edges)


def _none(x: float) -> float | None:
    return x if x > 0 else None


def link_events(sc: Scenario) -> list[LinkEvent]:
    out: list[LinkEvent] = []
    for ev in sc.link_events:
        kind = ev["kind"]
        if kind == "toggle":
            out.append(PeriodicToggle(tuple(ev["link"]), ev["period_s"], start_s=ev["t_s"], stop_s=_none(ev["up_s"])))
        elif kind == "link_down":
            out.append(LinkOutage(tuple(ev["link"]), ev["t_s"], _none(ev["up_s"])))
        elif kind == "agent_down":
            out.append(AgentOutage(ev["agent"], ev["t_s"], _none(ev["up_s"])))
        elif kind == "random_links":
            out.append(RandomLinkSwitching((ev["dwell_min_s"], ev["dwell_max_s"]), start_s=ev["t_s"],
                                           stop_s=_none(ev["up_s"])))
        else:
            out.append(RandomGraphSwitching((ev["dwell_min_s"], ev["dwell_max_s"]), ev["mean_degree"],
                                            start_s=ev["t_s"], stop_s=_none(ev["up_s"])))
    return out


def build_schedule(sc: Scenario, graph: graphs.Graph, n_steps: int) -> LinkSchedule:
    return compile_schedule(graph, link_events(sc), dt=sc.controller["control_period_s"], n_steps=n_steps,
                            seed=sc.meta["seed"])
