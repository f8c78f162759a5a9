"""What a scenario's keys must agree on beyond their own declarations, checked in the same pass.

Every key that names an agent, IIDG, bus, line or link must name one that exists; values that depend
on each other must agree (periods that are whole numbers of control steps, a toggle no faster than
the control period, a random graph whose degree can be drawn); and the run must fit in one machine
(`voltswarm.scenario.limits`). The checks run on the tables as parsed: a key that failed its own declaration
is absent and every check that needs it is skipped, so one pass reports every problem at once.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from voltswarm.errors import InputError
from voltswarm.scenario import limits
from voltswarm.scenario import network as netp
from voltswarm.schema import Problem
from voltswarm.timebase import is_multiple, steps_ceil, steps_floor

if TYPE_CHECKING:
    from voltswarm.plant.case import Case
    from voltswarm.topology.graphs import Graph

Row = Mapping[str, Any]
Add = Callable[[str, str], None]


@dataclass(frozen=True)
class Parsed:
    """The scenario's tables after their own declarations were checked; a bad key is absent."""

    meta: Row
    plant: Row
    reference: Row | None
    grid_events: Sequence[Row]
    controller: Row
    leader: Row
    tracker: Row
    agent_rows: Sequence[Row]
    network: Row
    link_delays: Sequence[Row]
    link_events: Sequence[Row]
    expect: Sequence[Row]
    faults: Sequence[Row] = ()

    @property
    def model(self) -> str | None:
        return self.plant.get("model")

    @property
    def ids(self) -> list[str]:
        if self.model == "double-integrator":
            return [str(k) for k in range(1, int(self.plant.get("n_agents", 0)) + 1)]
        return [str(a["id"]) for a in self.agent_rows if "id" in a]


def resolve_case_path(case: str, base_dir: Path | None) -> str:
    """A case given by path is relative to the scenario file; a bare name is a built-in case."""
    if base_dir is not None and (case.endswith(".toml") or "/" in case):
        p = Path(case)
        return str(p if p.is_absolute() else (base_dir / p))
    return case


def check(p: Parsed, base_dir: Path | None) -> tuple[list[Problem], Case | None]:
    """Every cross-reference, dependency and limit problem of a parsed scenario, and its case (grid)."""
    problems: list[Problem] = []

    def add(key: str, message: str) -> None:
        problems.append(Problem(key, message))

    case = None
    if p.model == "grid":
        _grid_plant(p, add)
        case = _case(p, base_dir, add)
    elif p.model == "double-integrator":
        _double_integrator(p, add)
    _agents(p, add)
    _controller(p, add)
    graph = _graph(p, add)
    _delays(p, graph, add)
    _link_events(p, graph, add)
    _expect(p, add)
    _faults(p, add)
    return problems, case


# -- plant ----------------------------------------------------------------------------------------


def _grid_plant(p: Parsed, add: Add) -> None:
    if p.plant.get("case") == "":
        add("plant.case", "the grid plant needs a case: a built-in name (`voltswarm cases` lists them) or a file")
    if p.plant.get("n_agents") or p.plant.get("leaders"):
        add("plant.n_agents", "n_agents and leaders are for the double-integrator plant; "
            "on the grid give [[agents]] with iidg and leader")
    if p.reference is not None:
        add("plant.reference", "the grid plant's reference comes from the leader's PI on the pilot "
            "voltage ([controller.leader]); remove [plant.reference]")
    if not p.agent_rows:
        add("agents", "the grid plant needs at least one [[agents]] table (id, iidg, leader)")


def _double_integrator(p: Parsed, add: Add) -> None:
    if p.plant.get("case"):
        add("plant.case", "the double-integrator plant has no grid case; remove it")
    if p.agent_rows:
        add("agents", "the double-integrator plant names its agents by plant.n_agents (ids \"1\"..\"N\") "
            "and plant.leaders; remove [[agents]]")
    if p.plant.get("n_agents") == 0:
        add("plant.n_agents", "must be ≥ 1 for the double-integrator plant")
    known = set(p.ids)
    for k, a in enumerate(p.plant.get("leaders", [])):
        if "n_agents" in p.plant and a not in known:
            add(f"plant.leaders[{k}]", f"no agent {a!r}; ids are \"1\"..\"{p.plant['n_agents']}\"")
    if p.reference is None:
        add("plant.reference", "the double-integrator plant needs [plant.reference] (kind = step or profile)")
    elif p.reference.get("kind") == "profile" and {"times_s", "values"} <= set(p.reference):
        times, values = p.reference["times_s"], p.reference["values"]
        if len(times) < 1 or len(times) != len(values):
            add("plant.reference.values", "profile needs as many values as times_s (at least one)")
        elif any(b <= a for a, b in itertools.pairwise(times)):
            add("plant.reference.times_s", "must be strictly increasing")
    if p.grid_events:
        add("grid_events", "grid events need the grid plant (plant.model = \"grid\")")


def _case(p: Parsed, base_dir: Path | None, add: Add) -> Case | None:
    """Load the case and check every name the scenario takes from it."""
    from voltswarm.plant.case import load_case

    if not p.plant.get("case"):
        return None
    try:
        case = load_case(resolve_case_path(p.plant["case"], base_dir))
    except InputError as exc:
        add("plant.case", str(exc))
        return None
    iidgs = {g.name for g in case.iidgs}
    used: set[str] = set()
    for k, a in enumerate(p.agent_rows):
        if "iidg" not in a:
            continue
        if a["iidg"] not in iidgs:
            add(f"agents[{k}].iidg", f"case {case.name!r} has no IIDG {a['iidg']!r}; it has {', '.join(sorted(iidgs))}")
        elif a["iidg"] in used:
            add(f"agents[{k}].iidg", f"IIDG {a['iidg']!r} already has an agent")
        used.add(a["iidg"])
    _grid_event_names(p, case, add)
    return case


def _grid_event_names(p: Parsed, case: Case, add: Add) -> None:
    buses = {b.name for b in case.buses}
    lines = {name for name, *_ in case.branches()}
    iidgs = {g.name for g in case.iidgs}
    for k, ev in enumerate(p.grid_events):
        path, kind = f"grid_events[{k}]", ev.get("kind")
        if kind in ("load_step", "load_off"):
            if "bus" in ev and ev["bus"] not in buses:
                add(f"{path}.bus", f"case {case.name!r} has no bus {ev['bus']!r}")
            if ev.get("s_mva", 1.0) <= 0:
                add(f"{path}.s_mva", "a load step needs s_mva > 0")
        elif kind in ("line_trip", "line_reclose") and "line" in ev and ev["line"] not in lines:
            add(f"{path}.line", f"case {case.name!r} has no line {ev['line']!r}")
        elif kind == "iidg_trip" and "iidg" in ev and ev["iidg"] not in iidgs:
            add(f"{path}.iidg", f"case {case.name!r} has no IIDG {ev['iidg']!r}")


def _agents(p: Parsed, add: Add) -> None:
    seen: set[str] = set()
    for k, a in enumerate(p.agent_rows):
        if "id" in a and a["id"] in seen:
            add(f"agents[{k}].id", f"duplicate agent id {a['id']!r}")
        seen.add(a.get("id", ""))
    if p.model == "grid" and p.agent_rows and all("leader" in a for a in p.agent_rows) \
            and not any(a["leader"] for a in p.agent_rows):
        add("agents", "no agent is a leader: at least one agent must see the reference (leader = true)")
    if p.model == "double-integrator" and p.plant.get("leaders") == []:
        add("plant.leaders", "no agent is a leader: at least one agent must see the reference")


# -- controller and run length --------------------------------------------------------------------


def _controller(p: Parsed, add: Add) -> None:
    lead = p.leader
    if {"out_min", "out_max"} <= set(lead) and lead["out_min"] >= lead["out_max"]:
        add("controller.leader.out_min", "must be smaller than out_max")
    ctrl, meta = p.controller, p.meta
    dt, duration = ctrl.get("control_period_s"), meta.get("duration_s")
    if dt is None or duration is None:
        return
    if abs(dt * 1e6 - round(dt * 1e6)) > 1e-6:
        add("controller.control_period_s", f"must be a whole number of microseconds (the network's random draws are "
            f"keyed on time in µs); got {dt!r} s, use for example {round(dt * 1e6) / 1e6:g}")
    for key, period in (("controller.comm_period_s", ctrl.get("comm_period_s")),
                        ("scenario.trace_period_s", meta.get("trace_period_s"))):
        if period is not None and not is_multiple(period, dt):
            add(key, f"must be a whole multiple of control_period_s = {dt:g} s")
    if ctrl.get("activation_s", 0.0) >= duration:
        add("controller.activation_s", f"must be before the end of the run (duration_s = {duration:g})")
    if dt > duration:
        add("controller.control_period_s", "is longer than the whole run")
    steps = duration / dt
    if steps > limits.MAX_STEPS:
        add("scenario.duration_s", f"duration_s / control_period_s = {steps:.3g} control steps; one run holds at most "
            f"{limits.MAX_STEPS} (2³¹ − 1): shorten duration_s or lengthen controller.control_period_s")


# -- network --------------------------------------------------------------------------------------


def _graph(p: Parsed, add: Add) -> Graph | None:
    """The base graph, if it can and may be built; problems with it are named by their key."""
    net, ids = p.network, p.ids
    if "graph" not in net or not ids or (p.model == "double-integrator" and "n_agents" not in p.plant):
        return None
    n = len(ids)
    if net["graph"] == "random" and "mean_degree" in net:
        target = round(net["mean_degree"] * n / 2)
        if n > 1 and not n - 1 <= target <= n * (n - 1) // 2:
            add("network.mean_degree", f"{net['mean_degree']:g} cannot be drawn for a connected graph of {n} agents: "
                f"it must lie in [{2 * (n - 1) / n:g}, {n - 1}]")
            return None
    if "mean_degree" not in net and net["graph"] == "random":
        return None
    edges = netp.edge_count(net, n)
    if edges > limits.MAX_LINKS:
        add("network.graph", f"a {net['graph']} graph of {n} agents has {edges} links; one run holds at most "
            f"{limits.MAX_LINKS}: use a sparser graph (random with a small mean_degree)")
        return None
    try:
        return netp.build_graph(net, ids, int(p.meta.get("seed", 0)))
    except ValueError as exc:
        add("network.edges" if net["graph"] == "edges" else "network.graph", str(exc))
        return None


def _link_ok(path: str, link: list[str], ids: list[str], graph: Graph | None, add: Add) -> None:
    if len(link) != 2:
        add(path, "a link is [a, b], two agent ids")
        return
    for a in link:
        if a not in ids:
            add(path, f"no agent {a!r} (agents: {', '.join(ids[:8])}{' ...' if len(ids) > 8 else ''})")
            return
    if graph is not None and not ({(link[0], link[1]), (link[1], link[0])} & set(graph.edge_ids())):
        add(path, f"{link[0]}–{link[1]} is not a link of the communication graph")


def _delays(p: Parsed, graph: Graph | None, add: Add) -> None:
    net, ids = p.network, p.ids
    if {"delay_s", "delay_max_s"} <= set(net) and net["delay_max_s"] and net["delay_max_s"] < net["delay_s"]:
        add("network.delay_max_s", "must be ≥ delay_s (or 0 for a uniform delay)")
    for k, d in enumerate(p.link_delays):
        if "link" in d:
            _link_ok(f"network.delay[{k}].link", d["link"], ids, graph, add)
    dt = p.controller.get("control_period_s")
    if dt is None or not {"delay_s", "delay_max_s"} <= set(net) or not all("delay_s" in d for d in p.link_delays):
        return
    longest = netp.max_delay_s(net, p.link_delays)
    depth = 1 << steps_ceil(longest, dt).bit_length()
    need = depth * max(1, len(ids)) * 2 * 8
    if need > limits.MAX_DELAY_BUFFER_BYTES:
        add("network.delay_s", f"a delay of {longest:g} s is {steps_ceil(longest, dt)} control steps; with {len(ids)} "
            f"agents the states in flight need {need / 2**20:.0f} MiB, more than the {limits.MAX_DELAY_BUFFER_BYTES >> 20} "
            "MiB limit: shorten the delays or lengthen controller.control_period_s")


def _link_events(p: Parsed, graph: Graph | None, add: Add) -> None:
    ids, dt = p.ids, p.controller.get("control_period_s")
    n_links = graph.m if graph is not None else 0
    total = 0.0
    graph_intervals: list[tuple[float, float, int]] = []
    for k, ev in enumerate(p.link_events):
        path, kind = f"network.events[{k}]", ev.get("kind")
        if kind in ("toggle", "link_down") and "link" in ev:
            _link_ok(f"{path}.link", ev["link"], ids, graph, add)
        if kind == "agent_down" and "agent" in ev and ev["agent"] not in ids:
            add(f"{path}.agent", f"no agent {ev['agent']!r}")
        if ev.get("up_s", 0.0) and "t_s" in ev and ev["up_s"] <= ev["t_s"]:
            add(f"{path}.up_s", "must be after t_s (or 0 for never)")
        if kind == "toggle":
            _toggle(path, ev, dt, add)
        if kind in ("random_links", "random_graph"):
            _random(path, ev, dt, len(ids), add)
        if kind == "random_graph" and {"t_s", "up_s"} <= set(ev):
            graph_intervals.append((ev["t_s"], ev["up_s"] or math.inf, k))
        if "duration_s" in p.meta and {"kind", "t_s", "up_s", "period_s", "dwell_min_s", "mean_degree"} <= set(ev):
            family = round(ev["mean_degree"] * len(ids) / 2) if kind == "random_graph" else 0
            total += netp.transition_estimate(ev, n_links + family, p.meta["duration_s"])
    graph_intervals.sort()
    for (_, end0, k0), (start1, _, k1) in itertools.pairwise(graph_intervals):
        if start1 < end0:
            add(f"network.events[{k1}].t_s", f"random_graph switching overlaps network.events[{k0}]; make them disjoint")
    if total > limits.MAX_TRANSITIONS:
        add("network.events", f"the link events switch links about {total:.3g} times over the run; one run holds at most "
            f"{limits.MAX_TRANSITIONS:.3g}: lengthen the dwell times or periods, or shorten scenario.duration_s")


def _toggle(path: str, ev: Row, dt: float | None, add: Add) -> None:
    period = ev.get("period_s")
    if period is None:
        return
    if period <= 0:
        add(f"{path}.period_s", "toggle needs period_s > 0")
    elif dt is not None and steps_floor(period, dt) < 1:
        add(f"{path}.period_s", f"{period:g} s is shorter than one control period ({dt:g} s): the link cannot change "
            "state that often; use period_s ≥ control_period_s")


def _random(path: str, ev: Row, dt: float | None, n: int, add: Add) -> None:
    lo, hi = ev.get("dwell_min_s"), ev.get("dwell_max_s")
    if lo is not None and hi is not None:
        _dwell_range(path, "dwell", lo, hi, dt, add)
        dlo, dhi = ev.get("down_min_s"), ev.get("down_max_s")
        if dlo is not None or dhi is not None:
            if ev.get("kind") != "random_links":
                add(f"{path}.down_min_s", "down_min_s / down_max_s apply to random_links only; remove them")
            else:
                _dwell_range(path, "down", lo if dlo is None else dlo, hi if dhi is None else dhi, dt, add)
    if ev.get("kind") == "random_graph" and "mean_degree" in ev and n > 1:
        target = round(ev["mean_degree"] * n / 2)
        if not n - 1 <= target <= n * (n - 1) // 2:
            add(f"{path}.mean_degree", f"{ev['mean_degree']:g} cannot be drawn for a connected graph of {n} agents: "
                f"it must lie in [{2 * (n - 1) / n:g}, {n - 1}]")


def _dwell_range(path: str, name: str, lo: float, hi: float, dt: float | None, add: Add) -> None:
    key = "dwell" if name == "dwell" else "down"
    if not 0 < lo <= hi:
        add(f"{path}.{key}_min_s", f"random switching needs 0 < {key}_min_s ≤ {key}_max_s")
    elif dt is not None and max(1, steps_ceil(lo, dt)) > steps_floor(hi, dt):
        add(f"{path}.{key}_max_s", f"[{lo:g}, {hi:g}] s holds no whole number of control periods of {dt:g} s; "
            "widen the range")


# -- expectations ---------------------------------------------------------------------------------


def _expect_faults(p: Parsed, path: str, ex: Row, add: Add) -> None:
    """A spread at a time within the run; a rejoin of an agent that a fault kills and restarts."""
    kind, duration = ex.get("kind"), p.meta.get("duration_s")
    if ex.get("at_s", 0.0) and kind != "spread":
        add(f"{path}.at_s", "is for spread only (the other kinds have their own times)")
    elif duration is not None and ex.get("at_s", 0.0) > duration:
        add(f"{path}.at_s", f"must be within the run ({duration:g} s)")
    agent = ex.get("agent")
    if kind == "rejoin" and agent in p.ids and not any(
            f.get("target") == f"agent-{agent}" and f.get("action") == "kill" and f.get("until_s") for f in p.faults):
        add(f"{path}.agent", f"rejoin needs a [[faults]] entry that kills agent-{agent} and restarts it (until_s)")


def _expect(p: Parsed, add: Add) -> None:
    ids = set(p.ids)
    duration = p.meta.get("duration_s")
    for k, ex in enumerate(p.expect):
        path, kind = f"expect[{k}]", ex.get("kind")
        if kind == "band" and p.model == "double-integrator":
            add(f"{path}.kind", "band checks the pilot voltage: grid plant only (use metric on the double-integrator)")
        if kind == "band" and duration is not None and ex.get("after_s", 0.0) >= duration:
            add(f"{path}.after_s", "must be before the end of the run")
        _expect_faults(p, path, ex, add)
        names = {"ratio": ("a", "b"), "excluded": ("agent",), "rejoin": ("agent",)}.get(kind or "", ())
        for key in names:
            if key in ex and ex[key] not in ids:
                add(f"{path}.{key}", f"{kind} needs an agent id, got {ex[key]!r}")
        if kind == "spread":
            for j, a in enumerate(ex.get("agents", [])):
                if a not in ids:
                    add(f"{path}.agents[{j}]", f"no agent {a!r}")
        if kind == "metric" and ex.get("metric") == "":
            add(f"{path}.metric", "metric needs the name of a summary metric")
        if kind == "metric" and math.isinf(ex.get("min", 0.0)) and math.isinf(ex.get("max", 0.0)):
            add(f"{path}.max", "give min, max or both")
        if kind in ("spread", "rho_bounded", "rejoin") and math.isinf(ex.get("max", 0.0)):
            add(f"{path}.max", f"{kind} needs max")


# -- process faults -------------------------------------------------------------------------------


def _faults(p: Parsed, add: Add) -> None:
    """Targets that exist, times inside the run and a whole step apart, one fault at a time per process,
    nothing after the plant server's kill (it ends the run)."""
    targets = {"plant", "topology", *(f"agent-{a}" for a in p.ids)}
    spans: dict[str, list[tuple[float, float, int]]] = {}
    for k, f in enumerate(p.faults):
        target = _fault_row(p, f"faults[{k}]", f, targets, add)
        if target is not None and "t_s" in f:
            spans.setdefault(target, []).append((f["t_s"], f.get("until_s") or math.inf, k))
    for target, rows in spans.items():
        rows.sort()
        for (_, end0, k0), (start1, _, k1) in itertools.pairwise(rows):
            if start1 < end0:
                add(f"faults[{k1}].t_s", f"{target} is still killed or paused by faults[{k0}] then; one fault at a "
                    "time per process")
    plant_kill = min((t for t, _, _ in spans.get("plant", [])), default=None)
    for k, f in enumerate(p.faults if plant_kill is not None else ()):
        if f.get("target") != "plant" and max(f.get("t_s", 0.0), f.get("until_s") or 0.0) >= (plant_kill or 0.0):
            add(f"faults[{k}].t_s", f"comes after the plant server's kill at {plant_kill:g} s, which ends the run")


def _fault_row(p: Parsed, path: str, f: Row, targets: set[str], add: Add) -> str | None:
    """The checks of one fault on its own; its target if that exists."""
    target, action, t, until = f.get("target"), f.get("action"), f.get("t_s"), f.get("until_s", 0.0)
    duration, dt = p.meta.get("duration_s"), p.controller.get("control_period_s")
    if target is not None and target not in targets:
        add(f"{path}.target", f"no process {target!r}; the processes are plant, topology and agent-<id> "
            f"(agent-{p.ids[0] if p.ids else '1'}, ...)")
        target = None
    if target == "plant" and action == "pause":
        add(f"{path}.action", "the plant server can only be killed (it is the grid: pausing it pauses time)")
    if target == "plant" and until:
        add(f"{path}.until_s", "the plant server cannot be restarted (its state is the grid's); leave until_s out: "
            "the run ends with exit 3 at its kill")
    if action == "pause" and not until:
        add(f"{path}.until_s", "a pause needs the time it ends (a process paused to the end would hold the run)")
    if t is not None and duration is not None and t >= duration:
        add(f"{path}.t_s", f"must be before the end of the run ({duration:g} s)")
    if t is not None and until:
        if until <= t or (dt is not None and steps_ceil(until, dt) <= steps_ceil(t, dt)):
            add(f"{path}.until_s", "must be at least one control step after t_s (or 0 for never)")
        elif duration is not None and until >= duration:
            add(f"{path}.until_s", f"must be before the end of the run ({duration:g} s), or 0 for never")
    return target
