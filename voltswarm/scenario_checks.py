"""Cross-reference checks of a scenario: every key that names an agent, IIDG, bus, line or link must
name one that exists, and values that depend on each other must agree. All problems at once."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from voltswarm.errors import InputError, Problem

if TYPE_CHECKING:
    from voltswarm.scenario import Scenario


def _multiple(a: float, b: float) -> bool:
    r = a / b
    return abs(r - round(r)) < 1e-9 * max(1.0, r)


def resolve_case_path(case: str, base_dir: Path | None) -> str:
    """A case given by path is relative to the scenario file; a bare name is a built-in case."""
    if base_dir is not None and (case.endswith(".toml") or "/" in case):
        p = Path(case)
        return str(p if p.is_absolute() else (base_dir / p))
    return case


def check_references(sc: Scenario, agent_rows: list[dict[str, Any]], base_dir: Path | None) -> list[Problem]:
    problems: list[Problem] = []
    add = problems.append
    meta, plant, ctrl, net = sc.meta, sc.plant, sc.controller, sc.network
    dt = ctrl["control_period_s"]
    ids = sc.agent_ids
    known = set(ids)

    # -- plant ---------------------------------------------------------------------------------
    if sc.grid:
        if not plant["case"]:
            add(Problem("plant.case", "the grid plant needs a case: a built-in name (cigre-mv, pogaku-4dg) or a file"))
        if plant["n_agents"] or plant["leaders"]:
            add(Problem("plant.n_agents", "n_agents and leaders are for the double-integrator plant; "
                        "on the grid give [[agents]] with iidg and leader"))
        if sc.reference is not None:
            add(Problem("plant.reference", "the grid plant's reference comes from the leader's PI on the pilot "
                        "voltage ([controller.leader]); remove [plant.reference]"))
        if not agent_rows:
            add(Problem("agents", "the grid plant needs at least one [[agents]] table (id, iidg, leader)"))
        if plant["case"] and not problems:
            problems += _check_case(sc, base_dir)
    else:
        if plant["case"]:
            add(Problem("plant.case", "the double-integrator plant has no grid case; remove it"))
        if agent_rows:
            add(Problem("agents", "the double-integrator plant names its agents by plant.n_agents (ids \"1\"..\"N\") "
                        "and plant.leaders; remove [[agents]]"))
        if plant["n_agents"] < 1:
            add(Problem("plant.n_agents", "must be ≥ 1 for the double-integrator plant"))
        for k, a in enumerate(plant["leaders"]):
            if a not in known:
                add(Problem(f"plant.leaders[{k}]", f"no agent {a!r}; ids are \"1\"..\"{plant['n_agents']}\""))
        if sc.reference is None:
            add(Problem("plant.reference", "the double-integrator plant needs [plant.reference] (kind = step or "
                        "profile)"))
        elif sc.reference.kind == "profile":
            r = sc.reference
            if len(r.times_s) < 1 or len(r.times_s) != len(r.values):
                add(Problem("plant.reference.values", "profile needs as many values as times_s (at least one)"))
            elif any(b <= a for a, b in zip(r.times_s, r.times_s[1:], strict=False)):
                add(Problem("plant.reference.times_s", "must be strictly increasing"))
        if sc.grid_events:
            add(Problem("grid_events", "grid events need the grid plant (plant.model = \"grid\")"))
    seen: set[str] = set()
    for k, a in enumerate(agent_rows):
        if a["id"] in seen:
            add(Problem(f"agents[{k}].id", f"duplicate agent id {a['id']!r}"))
        seen.add(a["id"])
    if ids and not any(a.leader for a in sc.agents):
        where = "agents" if sc.grid else "plant.leaders"
        add(Problem(where, "no agent is a leader: at least one agent must see the reference (leader = true)"))

    # -- controller -------------------------------------------------------------------------------
    from voltswarm.agents.riccati import M_from_gain, solve_are

    if ctrl["m"]:
        m = ctrl["m"]
        if len(m) != 3:
            add(Problem("controller.m", "give M as [m11, m12, m22]"))
        else:
            try:
                solve_are([[m[0], m[1]], [m[1], m[2]]])
            except (ValueError, np.linalg.LinAlgError) as exc:
                add(Problem("controller.m", f"not a valid M: {exc}"))
    elif len(ctrl["gain"]) != 2:
        add(Problem("controller.gain", "give K as [k1, k2]"))
    else:
        try:
            M_from_gain(*ctrl["gain"])
        except ValueError as exc:
            add(Problem("controller.gain", str(exc)))
    if not _multiple(ctrl["comm_period_s"], dt):
        add(Problem("controller.comm_period_s", f"must be a whole multiple of control_period_s = {dt:g} s"))
    if not _multiple(meta["trace_period_s"], dt):
        add(Problem("scenario.trace_period_s", f"must be a whole multiple of control_period_s = {dt:g} s"))
    if ctrl["activation_s"] >= meta["duration_s"]:
        add(Problem("controller.activation_s", f"must be before the end of the run (duration_s = {meta['duration_s']:g})"))
    if dt > meta["duration_s"]:
        add(Problem("controller.control_period_s", "is longer than the whole run"))
    if sc.leader["out_min"] >= sc.leader["out_max"]:
        add(Problem("controller.leader.out_min", "must be smaller than out_max"))

    # -- network ----------------------------------------------------------------------------------
    from voltswarm.comm import build_graph

    graph = None
    try:
        graph = build_graph(sc)
    except ValueError as exc:
        key = "network.edges" if net["graph"] == "edges" else "network.graph"
        add(Problem(key, str(exc)))
    if net["delay_max_s"] and net["delay_max_s"] < net["delay_s"]:
        add(Problem("network.delay_max_s", "must be ≥ delay_s (or 0 for a uniform delay)"))
    edges = set(graph.edge_ids()) if graph is not None else set()

    def link_ok(path: str, link: list[str]) -> None:
        if len(link) != 2:
            add(Problem(path, "a link is [a, b], two agent ids"))
            return
        for a in link:
            if a not in known:
                add(Problem(path, f"no agent {a!r} (agents: {', '.join(ids[:8])}{' ...' if len(ids) > 8 else ''})"))
                return
        if graph is not None and (link[0], link[1]) not in edges and (link[1], link[0]) not in edges:
            add(Problem(path, f"{link[0]}–{link[1]} is not a link of the {net['graph']} graph"))

    for k, d in enumerate(sc.link_delays):
        link_ok(f"network.delay[{k}].link", d["link"])
    for k, ev in enumerate(sc.link_events):
        path = f"network.events[{k}]"
        kind = ev["kind"]
        if kind in ("toggle", "link_down"):
            link_ok(f"{path}.link", ev["link"])
        if kind == "toggle" and ev["period_s"] <= 0:
            add(Problem(f"{path}.period_s", "toggle needs period_s > 0"))
        if kind == "agent_down" and ev["agent"] not in known:
            add(Problem(f"{path}.agent", f"no agent {ev['agent']!r}"))
        if kind in ("link_down", "agent_down") and ev["up_s"] and ev["up_s"] <= ev["t_s"]:
            add(Problem(f"{path}.up_s", "must be after t_s (or 0 for never)"))
        if kind.startswith("random") and not (0 < ev["dwell_min_s"] <= ev["dwell_max_s"]):
            add(Problem(f"{path}.dwell_min_s", "random switching needs 0 < dwell_min_s ≤ dwell_max_s"))

    # -- expectations -----------------------------------------------------------------------------
    for k, ex in enumerate(sc.expect):
        path = f"expect[{k}]"
        kind = ex["kind"]
        if kind in ("band",) and not sc.grid:
            add(Problem(f"{path}.kind", "band checks the pilot voltage: grid plant only (use metric on the "
                        "double-integrator)"))
        if kind == "band" and ex["after_s"] >= meta["duration_s"]:
            add(Problem(f"{path}.after_s", "must be before the end of the run"))
        if kind == "ratio":
            for key in ("a", "b"):
                if ex[key] not in known:
                    add(Problem(f"{path}.{key}", f"ratio needs an agent id, got {ex[key]!r}"))
        if kind == "spread":
            for j, a in enumerate(ex["agents"]):
                if a not in known:
                    add(Problem(f"{path}.agents[{j}]", f"no agent {a!r}"))
        if kind == "excluded" and ex["agent"] not in known:
            add(Problem(f"{path}.agent", f"excluded needs an agent id, got {ex['agent']!r}"))
        if kind == "metric" and not ex["metric"]:
            add(Problem(f"{path}.metric", "metric needs the name of a summary metric"))
        if kind in ("metric",) and math.isinf(ex["min"]) and math.isinf(ex["max"]):
            add(Problem(f"{path}.max", "give min, max or both"))
        if kind in ("spread", "rho_bounded") and math.isinf(ex["max"]):
            add(Problem(f"{path}.max", f"{kind} needs max"))
    return problems


def _check_case(sc: Scenario, base_dir: Path | None) -> list[Problem]:
    from voltswarm.plant.case import load_case

    problems: list[Problem] = []
    try:
        case = load_case(resolve_case_path(sc.plant["case"], base_dir))
    except InputError as exc:
        return [Problem("plant.case", str(exc))]
    iidgs = {g.name for g in case.iidgs}
    buses = {b.name for b in case.buses}
    lines = {name for name, *_ in case.branches()}
    used: set[str] = set()
    for k, a in enumerate(sc.agents):
        if a.iidg not in iidgs:
            problems.append(Problem(f"agents[{k}].iidg", f"case {case.name!r} has no IIDG {a.iidg!r}; it has "
                                    f"{', '.join(sorted(iidgs))}"))
        elif a.iidg in used:
            problems.append(Problem(f"agents[{k}].iidg", f"IIDG {a.iidg!r} already has an agent"))
        used.add(a.iidg)
    for k, ev in enumerate(sc.grid_events):
        path = f"grid_events[{k}]"
        if ev["kind"] in ("load_step", "load_off"):
            if ev["bus"] not in buses:
                problems.append(Problem(f"{path}.bus", f"case {case.name!r} has no bus {ev['bus']!r}"))
            if ev["s_mva"] <= 0:
                problems.append(Problem(f"{path}.s_mva", "a load step needs s_mva > 0"))
        elif ev["kind"] in ("line_trip", "line_reclose") and ev["line"] not in lines:
            problems.append(Problem(f"{path}.line", f"case {case.name!r} has no line {ev['line']!r}"))
        elif ev["kind"] == "iidg_trip" and ev["iidg"] not in iidgs:
            problems.append(Problem(f"{path}.iidg", f"case {case.name!r} has no IIDG {ev['iidg']!r}"))
    return problems
