"""Scenario → RunPlan: everything an engine needs, typed, and built once before the run starts.

`build_plan(scenario)` compiles the law, each agent's controller configuration, the grid's case and
events, the communication graph, the link schedule and the channel, the metric and expectation specs.
Every time becomes a control step by the one rule of `voltswarm.timebase` (grid events are moved to
the step boundary k·dt where they take effect). Engines read only the plan, never the scenario or
its checks, so every engine builds its components from the same numbers. Should a core still reject
something the scenario checks let through, that is a ScenarioError naming the section (exit 2)
before the run starts, never a failure in the middle of it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from voltswarm import lawplugins
from voltswarm.agents.controller import ControllerConfig
from voltswarm.agents.laws import Law
from voltswarm.agents.leader import LeaderPI, ReferenceProfile
from voltswarm.agents.realization import TrackerConfig
from voltswarm.errors import ScenarioError
from voltswarm.plant.case import Case
from voltswarm.plant.events import GridEvent, IidgTrip, LineSwitch, LoadStep
from voltswarm.results.metrics import Expectation, MetricSpec
from voltswarm.scenario import network as netp
from voltswarm.scenario.faults import Fault
from voltswarm.scenario.file import Scenario, load_scenario
from voltswarm.schema import Problem
from voltswarm.timebase import VAR_PER_MVAR, step_at, steps_ceil, steps_exact, steps_floor
from voltswarm.topology.channel import ChannelPlan
from voltswarm.topology.links import LinkIndex
from voltswarm.topology.schedule import LinkEvent, LinkSchedule, compile_schedule

T = TypeVar("T")


@dataclass(frozen=True)
class AgentPlan:
    """One agent: its id, position, the IIDG it controls (grid: name and column in case.iidgs) and its
    controller's configuration."""

    id: str
    index: int
    iidg: str | None
    column: int | None
    controller: ControllerConfig


@dataclass(frozen=True)
class GridPlan:
    """The electrical plant: the case (the agents' droop overrides applied) and its events, each at the
    control step boundary where it takes effect."""

    case: Case
    events: tuple[GridEvent, ...]


@dataclass(frozen=True)
class RunPlan:
    """Everything an engine needs to run a scenario (see the module docstring)."""

    scenario: str
    source: str
    seed: int
    dt: float  # s, the control period
    n_steps: int
    trace_every: int  # steps between trace samples
    law: Law
    agents: tuple[AgentPlan, ...]
    grid: GridPlan | None
    reference: ReferenceProfile | None  # double integrator
    link_events: tuple[LinkEvent, ...]  # what `schedule` was compiled from (a topology controller compiles them again)
    schedule: LinkSchedule
    channel: ChannelPlan
    metrics: MetricSpec
    expect: tuple[Expectation, ...]
    warnings: tuple[str, ...]
    faults: tuple[Fault, ...] = ()  # scripted process faults (swarm engine only), in step order

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(a.id for a in self.agents)

    @property
    def links(self) -> LinkIndex:
        return self.schedule.links

    @property
    def leaders(self) -> tuple[int, ...]:
        """Indices of the pinned agents (ι = 1)."""
        return tuple(a.index for a in self.agents if a.controller.pinned)

    @property
    def planned_s(self) -> float:
        return self.n_steps * self.dt


def make_law(ctrl: Mapping[str, Any], folder: str = "") -> Law:
    """The `[controller]` section's law built from its checked `params` (`voltswarm.lawplugins` finds it by name;
    `folder`: the scenario's, for a module:Class there); ValueError or PluginError if it cannot be built."""
    try:
        found = lawplugins.find(ctrl["law"], folder)
    except lawplugins.PluginError as exc:
        raise ValueError(str(exc)) from None
    try:
        law: Law = found.cls.from_params(ctrl["params"])
    except ValueError:
        raise
    except Exception as exc:  # a plugin's bug: named, never a traceback
        raise ValueError(f"law {found.name!r}: its from_params raised {type(exc).__name__}: {exc}") from None
    return law


def _law_warnings(law: Law, dt: float) -> tuple[str, ...]:
    """The law's own check at dt (s); ValueError naming the law if a plugin's check raises or returns no strings."""
    name = lawplugins.name_of(type(law))
    try:
        out = law.check(dt)
    except Exception as exc:
        raise ValueError(f"law {name!r}: its check raised {type(exc).__name__}: {exc}") from None
    if not isinstance(out, list | tuple) or not all(isinstance(w, str) for w in out):
        raise ValueError(f"law {name!r}: its check must return a list of sentences (str), got {out!r}")
    return tuple(out)


def _core(source: str, key: str, make: Callable[[], T]) -> T:
    """Build a core object; a ValueError it raises becomes a ScenarioError naming `key`."""
    try:
        return make()
    except ValueError as exc:
        raise ScenarioError(source, [Problem(key, str(exc))]) from None


def grid_event(ev: Mapping[str, Any], dt: float) -> GridEvent:
    """One `[[grid_events]]` row, at the step boundary where it takes effect."""
    t = step_at(ev["t_s"], dt) * dt
    kind = ev["kind"]
    if kind in ("load_step", "load_off"):
        return LoadStep(t, ev["bus"], ev["s_mva"], ev["pf"], ev["lagging"], on=kind == "load_step")
    if kind in ("line_trip", "line_reclose"):
        return LineSwitch(t, ev["line"], kind == "line_reclose")
    return IidgTrip(t, ev["iidg"])


def _grid(sc: Scenario) -> tuple[GridPlan, list[TrackerConfig], list[int]]:
    assert sc.case is not None
    case = sc.case
    columns = [case.iidg_index(a.iidg) for a in sc.agents]
    iidgs = list(case.iidgs)
    for a, i in zip(sc.agents, columns, strict=True):
        if a.droop_v_per_var is not None:
            iidgs[i] = dataclasses.replace(iidgs[i], nq_v_per_var=a.droop_v_per_var)
    case = dataclasses.replace(case, iidgs=tuple(iidgs))
    tr, pct = sc.tracker, sc.tracker["vn_limit_pct"] / 100.0
    trackers = []
    for a, i in zip(sc.agents, columns, strict=True):
        g = case.iidgs[i]
        alpha = (g.alpha_mvar if a.alpha_mvar is None else a.alpha_mvar) * VAR_PER_MVAR
        trackers.append(TrackerConfig(alpha=alpha, n_q=g.nq_v_per_var, x_c=g.xc_ohm, v_nom=g.vn_v, kp=tr["kp"],
                                      ki=tr["ki"], vn_min=g.vn_v * (1 - pct), vn_max=g.vn_v * (1 + pct)))
    dt = sc.controller["control_period_s"]
    events = tuple(grid_event(ev, dt) for ev in sc.grid_events)
    return GridPlan(case, events), trackers, columns


def _disturbance_s(sc: Scenario, law: Law) -> float:
    """When the last disturbance happens (s): the latest grid event or the activation, or the reference's
    last change on the double integrator."""
    if sc.reference is not None:
        return sc.reference.last_change_s()
    t = sc.controller["activation_s"] if law.secondary else 0.0
    return float(max([t, *(ev["t_s"] for ev in sc.grid_events if ev["t_s"] <= sc.meta["duration_s"])]))


def _expectations(rows: Sequence[Mapping[str, Any]], dt: float) -> tuple[Expectation, ...]:
    out = []
    for ex in rows:
        vals = {f.name: ex[f.name] for f in dataclasses.fields(Expectation) if f.name in ex}
        vals["agents"] = tuple(ex["agents"])
        out.append(Expectation(k_after=step_at(ex["after_s"], dt), k_at=step_at(ex["at_s"], dt), **vals))
    return tuple(out)


def _folder(source: str) -> str:
    path = Path(source)
    return str(path.parent.resolve()) if path.suffix == ".toml" else ""


def build_plan(sc: Scenario) -> RunPlan:
    """The run plan of a validated scenario (see the module docstring)."""
    meta, ctrl, src = sc.meta, sc.controller, sc.source
    dt, seed = ctrl["control_period_s"], meta["seed"]
    n_steps = steps_ceil(meta["duration_s"], dt)
    law = _core(src, "controller.params", lambda: make_law(ctrl, _folder(src)))
    grid, trackers, columns = _grid(sc) if sc.grid else (None, [], [])
    k_act = step_at(ctrl["activation_s"], dt)
    lead = sc.leader
    pi = _core(src, "controller.leader", lambda: LeaderPI(lead["kp"], lead["ki"], lead["out_min"], lead["out_max"]))
    agents = tuple(
        AgentPlan(a.id, i, a.iidg or None, columns[i] if grid else None, ControllerConfig(
            law=law, dt=dt, k_activation=k_act, pinned=a.leader, pin_weight=ctrl["pin_weight"],
            leader=pi if a.leader and grid else None,
            v_ref_pu=lead["v_ref_pu"], reference=sc.reference if a.leader else None,
            tracker=trackers[i] if grid else None, hold_isolated=ctrl["isolated"] == "hold"))
        for i, a in enumerate(sc.agents))
    graph = _core(src, "network.graph", lambda: netp.build_graph(sc.network, sc.agent_ids, seed))
    events = [netp.link_event(ev) for ev in sc.link_events]
    schedule = _core(src, "network.events", lambda: compile_schedule(graph, events, dt=dt, n_steps=n_steps + 1,
                                                                         seed=seed))
    config = netp.channel_config(sc.network, sc.link_delays, ctrl["comm_period_s"], ctrl["stale_after_s"])
    channel = _core(src, "network", lambda: ChannelPlan.build(schedule.links, config, dt=dt, seed=seed))
    warnings = _core(src, "controller.law", lambda: _law_warnings(law, dt))
    disturbance = _disturbance_s(sc, law)
    k_dist = step_at(disturbance, dt)
    ref = sc.reference
    step = ref.at_step(n_steps, dt) - ref.at_step(max(0, k_dist - 1), dt) if ref is not None else 0.0
    spec = MetricSpec(ids=sc.agent_ids, grid=sc.grid, dt=dt, v_ref_pu=lead["v_ref_pu"] if sc.grid else None,
                      band_pct=meta["band_pct"], disturbance_s=disturbance, k_disturbance=k_dist, step=step,
                      tail_steps=steps_floor(0.2, dt))
    return RunPlan(
        scenario=sc.name, source=src, seed=seed, dt=dt, n_steps=n_steps,
        trace_every=steps_exact(meta["trace_period_s"], dt, "scenario.trace_period_s"), law=law, agents=agents,
        grid=grid, reference=sc.reference, link_events=tuple(events), schedule=schedule, channel=channel, metrics=spec,
        expect=_expectations(sc.expect, dt), warnings=warnings, faults=_faults(sc.faults, dt))


def _faults(rows: Sequence[Mapping[str, Any]], dt: float) -> tuple[Fault, ...]:
    out = [Fault(f["target"], f["action"], step_at(f["t_s"], dt), step_at(f["until_s"], dt) if f["until_s"] else None)
           for f in rows]
    return tuple(sorted(out, key=lambda f: (f.k, f.target)))


def load_plan(path: str | Path, overrides: Sequence[str] = ()) -> RunPlan:
    """Read, validate and plan a scenario file: every input problem is a ScenarioError (exit 2)."""
    return build_plan(load_scenario(path, overrides))
