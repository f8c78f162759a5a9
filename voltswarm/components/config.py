"""What each component of the swarm is told at start: typed configurations and their plain-data form.

The coordinator builds these from the run plan and serves them on the bus (`wire.Config`); a plant
server, topology controller or agent process fetches its own and rebuilds the core objects from it, so
the processes never read the scenario. `to_data` / `*_from_data` convert both ways with msgpack-safe
values only (numbers, strings, lists, dicts), and a round trip gives equal objects (a test checks it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from voltswarm import lawplugins
from voltswarm.agents.controller import ControllerConfig
from voltswarm.agents.laws import Law
from voltswarm.agents.leader import LeaderPI, ReferenceProfile
from voltswarm.agents.realization import TrackerConfig
from voltswarm.plant.case import Case, case_from_dict, case_to_dict
from voltswarm.plant.events import GridEvent, IidgTrip, LineSwitch, LoadStep
from voltswarm.runtime.clock import CLOCKS
from voltswarm.scenario.faults import Fault
from voltswarm.topology import schedule as sch
from voltswarm.topology.channel import ChannelPlan
from voltswarm.topology.links import LinkIndex

Data = dict[str, Any]


@dataclass(frozen=True)
class PlantAgent:
    """What the plant server knows of one agent: its IIDG column, whether it gets the pilot voltage (a
    leader), and the range its V_n set points must lie in (V)."""

    id: str
    column: int
    pilot: bool
    vn_min: float
    vn_max: float


@dataclass(frozen=True)
class PlantServerConfig:
    """The plant server: the case (None for the double integrator, which has no plant, only the clock); a
    trace row every trace_every steps, trace_batch rows to a message."""

    dt: float
    n_steps: int
    trace_every: int
    clock_every: int
    trace_batch: int
    agents: tuple[PlantAgent, ...]
    case: Case | None
    events: tuple[GridEvent, ...]
    clock: str = "lockstep"  # or realtime (`voltswarm.runtime.clock`)
    faults: tuple[Fault, ...] = ()  # the scripted process faults, whose operations the plant asks for


@dataclass(frozen=True)
class AgentNodeConfig:
    """One agent process: its id and position among the run's n_agents (its entry in the plant's `Meas`),
    its controller, neighbours (senders of its incoming links, receivers of its outgoing ones), and when
    it reports to the recorder: a trace row every trace_every steps, trace_batch rows to a message."""

    id: str
    index: int
    n_agents: int
    controller: ControllerConfig
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    trace_every: int
    trace_batch: int
    n_steps: int
    grid: bool
    clock: str = "lockstep"
    faults: tuple[Fault, ...] = ()  # the run's process faults (in lockstep, the outages of its peers)
    start_k: int = 0  # a restarted agent: the step of its restart (it starts at the first measurement from then)
    q0_var: float | None = None  # a restarted agent: its IIDG's Q at step 0 (var), which it cannot measure now
    # the plan's changes [step, directed link, up] of its incoming links and its channel model: what the topology
    # controller sends it must be these (a link layer takes no link states the plan does not have)
    links: tuple[tuple[int, int, bool], ...] = ()
    channel: ChannelPlan | None = None


@dataclass(frozen=True)
class TopologyConfig:
    """The topology controller: the graph, the link events and the channel it plays (topology core)."""

    ids: tuple[str, ...]
    edges: tuple[tuple[int, int], ...]
    events: tuple[sch.LinkEvent, ...]
    dt: float
    n_steps: int
    seed: int
    channel: ChannelPlan
    window: int
    start_k: int = 0  # restarted: the step of its restart (it sends every agent its link states from then)


# -- to plain data ----------------------------------------------------------------------------------


def _plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, tuple | list):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _law(law: Law) -> Data:
    """A law as its name, the folder its module imports from (for a module:Class), and its parameters: each agent
    process finds it by that name (`voltswarm.lawplugins`) and builds it from them."""
    cls = type(law)
    return {"name": lawplugins.name_of(cls), "folder": lawplugins.folder_of(cls), "params": _plain(law)}


def _event(ev: Any) -> Data:
    return {"type": type(ev).__name__, **_plain(ev)}


def channel_data(plan: ChannelPlan) -> Data:
    return {"ids": list(plan.links.ids), "edges": plan.links.edges.tolist(), "dt": plan.dt, "key": plan.key,
            "delay_steps": plan.delay_steps.tolist(), "comm_period": plan.comm_period,
            "loss_probability": plan.loss_probability, "noise": plan.noise, "hold_steps": plan.hold_steps}


def controller_data(c: ControllerConfig) -> Data:
    return {"law": _law(c.law), "dt": c.dt, "k_activation": c.k_activation, "pinned": c.pinned, "pin_weight": c.pin_weight,
            "leader": _plain(c.leader) if c.leader else None, "v_ref_pu": c.v_ref_pu,
            "reference": _plain(c.reference) if c.reference else None,
            "tracker": _plain(c.tracker) if c.tracker else None, "hold_isolated": c.hold_isolated}


AGENT_DATA = {  # what each key of an agent's `Config.data` holds (docs/reference/wire.md is generated from these)
    "id": "the agent's id", "index": "its position in the run's order: its entry in the plant's `Meas` lists",
    "n_agents": "how many agents the run has", "controller": "its controller (the table below)",
    "senders": "the ids of its neighbours that send to it (its incoming links, in increasing sender index)",
    "receivers": "the ids of the neighbours it sends its `State` to", "trace_every": "a trace row every this many "
    "steps (at k % trace_every == 0)", "trace_batch": "rows to an `AgentTelemetry` message",
    "n_steps": "the run's steps: its `Stop` with reason end comes at k = n_steps", "grid": "whether the plant is a "
    "grid (then `Meas`, else `Tick`)", "clock": "lockstep or realtime", "faults": "the run's scripted process faults "
    "[target, action, k, k_back]", "start_k": "0, or for a restarted agent the step of its restart",
    "q0_var": "a restarted agent: its IIDG's Q at step 0 (var), else null",
    "links": "the plan's changes [k, directed link, up] of its incoming links: the topology controller sends these",
    "channel": "the channel model (the table below); its `LinkPlan` carries the same",
}
CONTROLLER_DATA = {
    "law": "{name, folder, params}: the law's name (as `voltswarm laws` lists it), the folder its module imports "
           "from (a module:Class law), its parameters", "dt": "the control period (s)",
    "k_activation": "the first step at which the law acts (before it, the state stays)",
    "pinned": "whether the agent sees the reference (a leader)", "pin_weight": "ι of a pinned agent",
    "leader": "a grid leader's PI {kp, ki, out_min, out_max}, else null", "v_ref_pu": "the pilot voltage reference",
    "reference": "a double-integrator leader's reference profile, else null",
    "tracker": "a grid agent's realization x1 → V_n (docs/concepts/controllers.md), else null",
    "hold_isolated": "grid: an agent with no live link holds its V_n",
}
CHANNEL_DATA = {
    "ids": "the agents' ids in the run's order", "edges": "the undirected edges [i, j], i < j, sorted: directed link l "
    "< E is edges[l][0] → edges[l][1], link E + l is edges[l][1] → edges[l][0]", "dt": "the control period (s)",
    "key": "the seed of the loss and noise draws", "delay_steps": "each directed link's delay (steps)",
    "comm_period": "c: agents send their `State` at the steps k with k % c == 0", "loss_probability": "each packet's "
    "probability to be lost (a counter-based draw: topology/draws.py)", "noise": "relative noise on a_ij (a draw per "
    "link and communication period)", "hold_steps": "a delivered sample counts this many steps after it arrived (null: "
    "until a newer one)",
}


def to_data(cfg: PlantServerConfig | AgentNodeConfig | TopologyConfig) -> Data:
    """The plain-data form of a component configuration."""
    if isinstance(cfg, PlantServerConfig):
        return {"dt": cfg.dt, "n_steps": cfg.n_steps, "trace_every": cfg.trace_every,
                "trace_batch": cfg.trace_batch, "clock_every": cfg.clock_every, "agents": _plain(cfg.agents),
                "case": case_to_dict(cfg.case) if cfg.case else None,
                "events": [_event(e) for e in cfg.events], "clock": cfg.clock, "faults": _plain(cfg.faults)}
    if isinstance(cfg, AgentNodeConfig):
        return {"id": cfg.id, "index": cfg.index, "n_agents": cfg.n_agents, "controller": controller_data(cfg.controller),
                "senders": list(cfg.senders),
                "receivers": list(cfg.receivers), "trace_every": cfg.trace_every,
                "trace_batch": cfg.trace_batch, "n_steps": cfg.n_steps, "grid": cfg.grid, "clock": cfg.clock,
                "faults": _plain(cfg.faults), "start_k": cfg.start_k, "q0_var": cfg.q0_var,
                "links": [list(c) for c in cfg.links],
                "channel": channel_data(cfg.channel) if cfg.channel is not None else None}
    return {"ids": list(cfg.ids), "edges": [list(e) for e in cfg.edges], "events": [_event(e) for e in cfg.events],
            "dt": cfg.dt, "n_steps": cfg.n_steps, "seed": cfg.seed, "channel": channel_data(cfg.channel),
            "window": cfg.window, "start_k": cfg.start_k}


# -- from plain data --------------------------------------------------------------------------------

_GRID_EVENTS = {c.__name__: c for c in (LoadStep, LineSwitch, IidgTrip)}
_LINK_EVENTS = {c.__name__: c for c in (sch.PeriodicToggle, sch.LinkOutage, sch.AgentOutage,
                                         sch.RandomLinkSwitching, sch.RandomGraphSwitching)}
_TUPLES = {"link", "dwell_s", "down_dwell_s", "times_s", "values"}


def _args(d: Data) -> Data:
    """Lists back to the tuples the frozen configs hold."""
    out = {}
    for k, v in d.items():
        if k in _TUPLES and isinstance(v, list):
            v = tuple(v)
        elif k == "links" and isinstance(v, list):
            v = tuple(tuple(x) for x in v)
        out[k] = v
    return out


def _clock(v: Any) -> str:
    if v not in CLOCKS:
        raise ValueError(f"clock {v!r}: expected one of {', '.join(CLOCKS)}")
    return str(v)


def law_from_data(d: Data) -> Law:
    """The law of `_law`'s data: found by name, built from the parameters it was built with (PluginError or
    ValueError if this process cannot)."""
    found = lawplugins.find(str(d["name"]), str(d.get("folder") or ""))
    law: Law = found.cls.from_params(d["params"])
    return law


def channel_from_data(d: Data) -> ChannelPlan:
    links = LinkIndex(tuple(d["ids"]), np.array(d["edges"], dtype=np.int64).reshape(-1, 2))
    return ChannelPlan(links, float(d["dt"]), int(d["key"]), np.array(d["delay_steps"], dtype=np.int64),
                       int(d["comm_period"]), float(d["loss_probability"]), float(d["noise"]),
                       int(d["hold_steps"]) if d["hold_steps"] is not None else None)


def controller_from_data(d: Data) -> ControllerConfig:
    return ControllerConfig(
        law=law_from_data(d["law"]), dt=float(d["dt"]), k_activation=int(d["k_activation"]), pinned=bool(d["pinned"]),
        pin_weight=float(d["pin_weight"]), leader=LeaderPI(**d["leader"]) if d["leader"] else None,
        v_ref_pu=float(d["v_ref_pu"]),
        reference=ReferenceProfile(**_args(d["reference"])) if d["reference"] else None,
        tracker=TrackerConfig(**d["tracker"]) if d["tracker"] else None, hold_isolated=bool(d["hold_isolated"]))


def plant_from_data(d: Data) -> PlantServerConfig:
    return PlantServerConfig(
        dt=float(d["dt"]), n_steps=int(d["n_steps"]), trace_every=int(d["trace_every"]),
        trace_batch=int(d["trace_batch"]), clock_every=int(d["clock_every"]),
        agents=tuple(PlantAgent(**a) for a in d["agents"]),
        case=case_from_dict(d["case"], source="the coordinator's configuration") if d["case"] else None,
        events=tuple(_GRID_EVENTS[e["type"]](**{k: v for k, v in e.items() if k != "type"}) for e in d["events"]),
        clock=_clock(d["clock"]), faults=_faults(d["faults"]))


def _faults(rows: list[Data]) -> tuple[Fault, ...]:
    return tuple(Fault(**r) for r in rows)


def agent_from_data(d: Data) -> AgentNodeConfig:
    return AgentNodeConfig(id=d["id"], index=int(d["index"]), n_agents=int(d["n_agents"]),
                           controller=controller_from_data(d["controller"]), senders=tuple(d["senders"]),
                           receivers=tuple(d["receivers"]), trace_every=int(d["trace_every"]),
                           trace_batch=int(d["trace_batch"]), n_steps=int(d["n_steps"]), grid=bool(d["grid"]),
                           clock=_clock(d["clock"]), faults=_faults(d["faults"]), start_k=int(d["start_k"]),
                           q0_var=float(d["q0_var"]) if d["q0_var"] is not None else None,
                           links=tuple((int(k), int(link), bool(up)) for k, link, up in d["links"]),
                           channel=channel_from_data(d["channel"]) if d["channel"] is not None else None)


def topology_from_data(d: Data) -> TopologyConfig:
    events = tuple(_LINK_EVENTS[e["type"]](**_args({k: v for k, v in e.items() if k != "type"})) for e in d["events"])
    return TopologyConfig(ids=tuple(d["ids"]), edges=tuple((int(a), int(b)) for a, b in d["edges"]), events=events,
                          dt=float(d["dt"]), n_steps=int(d["n_steps"]), seed=int(d["seed"]),
                          channel=channel_from_data(d["channel"]), window=int(d["window"]), start_k=int(d["start_k"]))
