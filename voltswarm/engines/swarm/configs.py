"""The run plan as each component of the swarm gets it (`voltswarm.components.config`)."""

from __future__ import annotations

from voltswarm.components import config as cc
from voltswarm.runtime import wire
from voltswarm.runtime.clock import LOCKSTEP
from voltswarm.scenario.plan import RunPlan

WINDOW = 1000  # steps of link states the topology controller sends at a time
CLOCK_EVERY = WINDOW // 4  # steps between the plant's clock messages
TRACE_BATCH_S = 0.1  # simulated time of the trace rows a component sends in one message


def trace_batch(plan: RunPlan) -> int:
    """How many trace rows go in one telemetry message: about TRACE_BATCH_S of simulated time."""
    return max(1, round(TRACE_BATCH_S / (plan.trace_every * plan.dt)))


def components(plan: RunPlan, clock: str = LOCKSTEP
               ) -> dict[str, cc.PlantServerConfig | cc.AgentNodeConfig | cc.TopologyConfig]:
    """Every component's configuration by its name on the bus (plant, topology, agent-<id>)."""
    links = plan.links
    out: dict[str, cc.PlantServerConfig | cc.AgentNodeConfig | cc.TopologyConfig] = {}
    agents = []
    for a in plan.agents:
        t = a.controller.tracker
        agents.append(cc.PlantAgent(a.id, a.column if a.column is not None else -1, a.controller.pinned,
                                    *(t.vn_limits if t is not None else (0.0, 0.0))))
    out["plant"] = cc.PlantServerConfig(
        dt=plan.dt, n_steps=plan.n_steps, trace_every=plan.trace_every, trace_batch=trace_batch(plan),
        clock_every=CLOCK_EVERY, agents=tuple(agents),
        case=plan.grid.case if plan.grid is not None else None, events=plan.grid.events if plan.grid is not None else (),
        clock=clock, faults=plan.faults)
    changes, _ = plan.schedule.window(0, plan.schedule.n_steps)
    for a in plan.agents:
        mine = tuple((int(k), int(link), bool(up)) for k, link, up in changes if links.receiver[link] == a.index)
        senders = tuple(links.ids[j] for j in links.sender[links.incoming(a.index)])
        receivers = tuple(links.ids[j] for j in links.receiver[links.outgoing(a.index)])
        out[wire.component_name("agent", a.id)] = cc.AgentNodeConfig(
            id=a.id, index=a.index, n_agents=len(plan.ids), controller=a.controller, senders=senders,
            receivers=receivers, trace_every=plan.trace_every, trace_batch=trace_batch(plan), n_steps=plan.n_steps,
            grid=plan.grid is not None, clock=clock, faults=plan.faults, links=mine, channel=plan.channel)
    base = plan.schedule.base
    out["topology"] = cc.TopologyConfig(
        ids=plan.ids, edges=tuple((int(i), int(j)) for i, j in base.edge_array.tolist()), events=plan.link_events,
        dt=plan.dt, n_steps=plan.schedule.n_steps, seed=plan.seed, channel=plan.channel, window=WINDOW)
    return out
