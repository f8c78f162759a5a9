"""The scenario's communication network as topology objects: the graph, the link events, the channel.

Functions of the validated `[network]` section and its `[[network.delay]]` / `[[network.events]]`
rows (plain mappings, so the scenario checks and the run plan both use them without importing each
other). `edge_count` and `transition_estimate` size what a network will cost before it is built.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from voltswarm.topology import graphs
from voltswarm.topology.channel import ChannelConfig, LinkDelay
from voltswarm.topology.schedule import (
    AgentOutage,
    LinkEvent,
    LinkOutage,
    PeriodicToggle,
    RandomGraphSwitching,
    RandomLinkSwitching,
)

Section = Mapping[str, Any]


def edge_count(network: Section, n: int) -> int:
    """The number of undirected links the base graph will have, without building it."""
    kind = network["graph"]
    if kind == "ring":
        return n if n > 2 else n - 1
    if kind == "line":
        return n - 1
    if kind == "complete":
        return n * (n - 1) // 2
    if kind == "random":
        return round(float(network["mean_degree"]) * n / 2)
    return len(network["edges"])


def build_graph(network: Section, ids: Sequence[str], seed: int) -> graphs.Graph:
    """The base communication graph; GraphError or ValueError names the problem."""
    if not ids:
        raise ValueError("there are no agents")
    kind = network["graph"]
    if kind == "ring":
        return graphs.ring(ids) if len(ids) > 2 else graphs.line(ids)
    if kind == "line":
        return graphs.line(ids)
    if kind == "complete":
        return graphs.complete(ids)
    if kind == "random":
        return graphs.random_connected(ids, seed=seed, mean_degree=network["mean_degree"])
    edges = network["edges"]
    if not edges:
        raise ValueError("graph = \"edges\" needs a non-empty list of links [[\"1\", \"2\"], ...]")
    if not all(isinstance(e, list) and len(e) == 2 and all(isinstance(a, str) for a in e) for e in edges):
        raise ValueError("every entry must be a pair of agent ids, e.g. [\"1\", \"2\"]")
    return graphs.from_edges(ids, edges)


def _never(x: float) -> float | None:
    """The scenario's "0 means never" for up_s."""
    return x if x > 0 else None


def link_event(ev: Section) -> LinkEvent:
    """One `[[network.events]]` row as a topology link event."""
    kind = ev["kind"]
    if kind == "toggle":
        return PeriodicToggle(tuple(ev["link"]), ev["period_s"], start_s=ev["t_s"], stop_s=_never(ev["up_s"]))
    if kind == "link_down":
        return LinkOutage(tuple(ev["link"]), ev["t_s"], _never(ev["up_s"]))
    if kind == "agent_down":
        return AgentOutage(ev["agent"], ev["t_s"], _never(ev["up_s"]))
    dwell = (ev["dwell_min_s"], ev["dwell_max_s"])
    if kind == "random_links":
        lo, hi = ev["down_min_s"], ev["down_max_s"]
        down = None if lo is None and hi is None else (dwell[0] if lo is None else lo, dwell[1] if hi is None else hi)
        return RandomLinkSwitching(dwell, down_dwell_s=down, start_s=ev["t_s"], stop_s=_never(ev["up_s"]))
    if kind == "random_graph":
        return RandomGraphSwitching(dwell, ev["mean_degree"], start_s=ev["t_s"], stop_s=_never(ev["up_s"]))
    raise ValueError(f"unknown link event kind {kind!r}")


def transition_estimate(ev: Section, n_links: int, duration_s: float) -> float:
    """About how many link state changes an event compiles into over a run of duration_s (s)."""
    stop = ev["up_s"] if ev["up_s"] > 0 else duration_s
    span = max(0.0, min(stop, duration_s) - ev["t_s"])
    if ev["kind"] == "toggle":
        return span / ev["period_s"] + 2 if ev["period_s"] > 0 else math.inf
    if ev["kind"].startswith("random"):
        shortest = min(ev["dwell_min_s"], ev.get("down_min_s") or math.inf)
        return (span / shortest + 2) * n_links if shortest > 0 else math.inf
    return 2.0 * n_links


STALE_PERIODS = 3  # a sample counts for this many communication periods after it arrived, unless the scenario says


def channel_config(network: Section, link_delays: Sequence[Section], comm_period_s: float,
                   stale_after_s: float | None = None) -> ChannelConfig:
    """The channel model of the `[network]` section and its per-link delays; samples count stale_after_s (s)
    after they arrived (None: STALE_PERIODS communication periods; 0: until the next one)."""
    rnd = (network["delay_s"], network["delay_max_s"]) if network["delay_max_s"] > network["delay_s"] else None
    hold = STALE_PERIODS * comm_period_s if stale_after_s is None else (stale_after_s or None)
    return ChannelConfig(
        delay_s=network["delay_s"], random_delay_s=rnd,
        link_delays=tuple(LinkDelay(d["link"][0], d["link"][1], d["delay_s"]) for d in link_delays),
        loss_probability=network["loss"], comm_period_s=comm_period_s, noise=network["weight_noise_pct"] / 100.0,
        hold_s=hold)


def max_delay_s(network: Section, link_delays: Sequence[Section]) -> float:
    """The longest delay (s) any link will have."""
    return float(max([network["delay_s"], network["delay_max_s"], *(d["delay_s"] for d in link_delays)]))
