"""The scenario's planned events in time order, as words: what the dashboard's event log, the demo's story
and summary.json `events` say (pure: reads the run plan only)."""

from __future__ import annotations

from voltswarm import lawplugins
from voltswarm.plant.events import IidgTrip, LineSwitch, LoadStep
from voltswarm.results.summary import EventRecord
from voltswarm.scenario.plan import RunPlan
from voltswarm.topology import schedule as sch


def _link(ev: object) -> list[EventRecord]:
    """What a link event says, and when."""
    if isinstance(ev, sch.PeriodicToggle):
        out = [EventRecord(ev.start_s, f"link {ev.link[0]}–{ev.link[1]} starts toggling every {ev.period_s:g} s")]
        return out + ([EventRecord(ev.stop_s, f"link {ev.link[0]}–{ev.link[1]} stops toggling")] if ev.stop_s else [])
    if isinstance(ev, sch.LinkOutage):
        out = [EventRecord(ev.down_s, f"link {ev.link[0]}–{ev.link[1]} down", "WARN")]
        return out + ([EventRecord(ev.up_s, f"link {ev.link[0]}–{ev.link[1]} up")] if ev.up_s is not None else [])
    if isinstance(ev, sch.AgentOutage):
        out = [EventRecord(ev.down_s, f"agent {ev.agent}: every link down ({ev.direction})", "WARN")]
        return out + ([EventRecord(ev.up_s, f"agent {ev.agent}: links up")] if ev.up_s is not None else [])
    if isinstance(ev, sch.RandomLinkSwitching | sch.RandomGraphSwitching):
        kind = "links switch at random" if isinstance(ev, sch.RandomLinkSwitching) else "random graph redraws"
        lo, hi = ev.dwell_s
        out = [EventRecord(ev.start_s, f"{kind} start (dwell {lo:g}–{hi:g} s)")]
        return out + ([EventRecord(ev.stop_s, f"{kind} stop")] if ev.stop_s else [])
    return []


def timeline(plan: RunPlan) -> list[EventRecord]:
    """The scenario's events in time order (s of simulated time)."""
    out: list[EventRecord] = []
    k_act = plan.agents[0].controller.k_activation if plan.agents else 0
    out.append(EventRecord(k_act * plan.dt, f"secondary control on ({lawplugins.name_of(type(plan.law))})"))
    ref = plan.reference
    if ref is not None and ref.kind == "step":
        out.append(EventRecord(ref.t_s, f"the reference steps to {ref.value:g} pu", "WARN"))
    elif ref is not None and ref.times_s:
        out.append(EventRecord(ref.times_s[0], f"the reference follows its profile until {ref.times_s[-1]:g} s"))
    for ev in plan.grid.events if plan.grid is not None else ():
        if isinstance(ev, LoadStep):
            what = "connected" if ev.on else "disconnected"
            out.append(EventRecord(ev.t, f"load {ev.s_mva:g} MVA (pf {ev.pf:g}) {what} at {ev.bus}", "WARN"))
        elif isinstance(ev, LineSwitch):
            out.append(EventRecord(ev.t, f"line {ev.line} {'reclosed' if ev.in_service else 'tripped'}", "WARN"))
        elif isinstance(ev, IidgTrip):
            out.append(EventRecord(ev.t, f"IIDG {ev.iidg} tripped", "WARN"))
    for lev in plan.link_events:
        out += _link(lev)
    for f in plan.faults:
        out.append(EventRecord(f.k * plan.dt, f"fault: {f.action} {f.target}", "WARN"))
        if f.k_back is not None:
            back = "restarted" if f.action == "kill" else "resumed"
            out.append(EventRecord(f.k_back * plan.dt, f"fault: {f.target} {back}"))
    return sorted(out, key=lambda e: e.t_s)
