"""Scenario files: what to run, as validated data (format: docs/reference/scenario.md, generated).

`load_scenario(path, overrides)` reads a TOML scenario, applies `--set key.path=value` overrides,
checks every key against its declaration here and every cross-reference, dependency and size limit
(`scenario_checks`), and returns a frozen `Scenario`. All problems are reported in one pass as a
`ScenarioError` naming the file and each key path (a value that came from `--set` is named as such);
nothing is replaced by a guess. Times are in seconds, voltages in per unit unless a key says otherwise.
The engines never read a `Scenario`: `voltswarm.scenario.plan` turns it into a typed run plan.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from voltswarm import lawplugins
from voltswarm import scenarios as shipped_scenarios
from voltswarm.agents.leader import ReferenceProfile
from voltswarm.errors import ScenarioError
from voltswarm.scenario import faults
from voltswarm.scenario.checks import Parsed, check
from voltswarm.scenario.limits import MAX_AGENTS, MAX_DELAY_S, MIN_CONTROL_PERIOD_S
from voltswarm.schema import Field, Problem, check_table, declaration_problems, join, table_list
from voltswarm.timebase import steps_at_least

if TYPE_CHECKING:
    from voltswarm.plant.case import Case

MOVED_TO_PARAMS = {"gain": "gain", "m": "m", "rho0": "rho0", "rho_cap_c": "rho_cap_c", "deadzone": "deadzone",
                   "damping": "damping", "substep_s": "substep_s", "k_fixed": "k", "normalize": "normalize",
                   "dapi_ka": "k_a", "dapi_kp": "k_p"}  # [controller] keys of old scenario files: now the law's own
PERIOD_FLOOR_S = 0.01  # an absent trace or communication period: the shortest multiple of dt at least this long
# an absent control period, per plant model (docs/notes/adaptive-law.md, "Control periods": why these)
DEFAULT_CONTROL_PERIOD_S = {"grid": 0.01, "double-integrator": 0.001}
GRID_EVENT_KINDS = ("load_step", "load_off", "line_trip", "line_reclose", "iidg_trip")
LINK_EVENT_KINDS = ("toggle", "link_down", "agent_down", "random_links", "random_graph")
EXPECT_KINDS = ("band", "ratio", "spread", "rho_bounded", "excluded", "metric", "diverged", "rejoin")
METRICS = ("v_pilot_error_pct", "settling_s", "sharing_spread_pct", "rho_max", "overshoot_pct",
           "final_error_pct", "v_pilot_final_pu")


def _pos(lo: float = 0.0) -> dict[str, Any]:
    return {"lo": lo, "lo_open": True}


SCENARIO_FIELDS = (
    Field("name", str, "", "short name, copied to summary.json"),
    Field("description", str, "", "what the scenario shows", default=""),
    Field("duration_s", float, "s", "simulated duration", **_pos()),
    Field("seed", int, "", "seed of every random choice (graph, switching, loss, noise, delays)", default=0, lo=0,
          hi=2**64 - 1),
    Field("trace_period_s", float, "s", "period of trace.csv rows (a multiple of the control period); if absent, "
          f"the shortest multiple of control_period_s that is at least {PERIOD_FLOOR_S * 1e3:g} ms", default=None,
          **_pos()),
    Field("band_pct", float, "%", "settling band of the pilot voltage around V_ref (the settling_s metric)",
          default=0.5, **_pos()),
)
PLANT_FIELDS = (
    Field("model", str, "", "grid: the electrical plant of a case; double-integrator: the paper's agent model "
          "(20) with no grid", choices=("grid", "double-integrator")),
    Field("case", str, "", "grid: built-in case name or case file (relative to the scenario file)", default=""),
    Field("n_agents", int, "", "double-integrator: number of agents, ids \"1\"..\"N\"", default=0, lo=0,
          hi=MAX_AGENTS),
    Field("leaders", "list[str]", "", "double-integrator: ids of the agents that see the reference (ι = 1)",
          default=[]),
)
REFERENCE_FIELDS = (
    Field("kind", str, "", "shape of x_r = [x1_ref, 0] for the double-integrator plant", choices=("step", "profile")),
    Field("t_s", float, "s", "step: time of the step", default=0.0, lo=0),
    Field("value", float, "pu", "step: x1_ref after the step (0 before)", default=1.0),
    Field("times_s", "list[float]", "s", "profile: increasing times", default=[], lo=0),
    Field("values", "list[float]", "pu", "profile: x1_ref at those times (linear in between, held after)", default=[]),
)
GRID_EVENT_FIELDS = (
    Field("kind", str, "", "what happens", choices=GRID_EVENT_KINDS),
    Field("t_s", float, "s", "when", lo=0),
    Field("bus", str, "", "load_step / load_off: bus of the load", default=""),
    Field("s_mva", float, "MVA", "load_step / load_off: apparent power at nominal voltage", default=0.0, lo=0),
    Field("pf", float, "", "load_step / load_off: power factor", default=1.0, lo=0, lo_open=True, hi=1),
    Field("lagging", bool, "", "load_step / load_off: inductive (true) or capacitive", default=True),
    Field("line", str, "", "line_trip / line_reclose: line or transformer name of the case", default=""),
    Field("iidg", str, "", "iidg_trip: IIDG name of the case", default=""),
)
CONTROLLER_FIELDS = (
    Field("law", str, "", "secondary control law: a name `voltswarm laws` lists (paper, safeguarded, fixed, dapi, "
          "droop and those of installed plugins) or a class as package.module:Class (docs/concepts/your-own-law.md)",
          default="safeguarded"),
    Field("params", "table", "", "the law's parameters, checked against those it declares (below for the built-in "
          "laws; `voltswarm laws` lists every law's)", default={}),
    Field("control_period_s", float, "s", "local loop period dt (plant exchange, law step; a whole number of µs); "
          "every time in the scenario takes effect at the first step k with k·dt ≥ t; if absent, "
          f"{DEFAULT_CONTROL_PERIOD_S['grid']:g} s on the grid, {DEFAULT_CONTROL_PERIOD_S['double-integrator']:g} s "
          "on the double integrator", default=None, lo=MIN_CONTROL_PERIOD_S),
    Field("comm_period_s", float, "s", "period of neighbour messages (a multiple of dt; the receiver holds the "
          f"last sample); if absent, the shortest multiple of dt that is at least {PERIOD_FLOOR_S * 1e3:g} ms",
          default=None, **_pos()),
    Field("stale_after_s", float, "s", "a neighbour's sample counts this long after it arrived (then a_ij = 0 until "
          "the next one); if absent, 3 communication periods; 0: until the next one, however old", default=None, lo=0),
    Field("pin_weight", float, "", "ι_i of a pinned agent: the weight of the reference in its ζ̄ (eq. 26), against "
          "a_ij ≈ 1 per neighbour", default=1.0, **_pos()),
    Field("activation_s", float, "s", "time the secondary control starts (droop only before)", default=0.0, lo=0),
    Field("isolated", str, "", "grid: an agent with no live link and no pinning holds its last V_n (hold, "
          "the paper's scenario 4) or keeps tracking its virtual state (track)", default="hold",
          choices=("hold", "track")),
)
LEADER_FIELDS = (
    Field("v_ref_pu", float, "pu", "pilot voltage reference V_ref", default=1.0, **_pos()),
    Field("kp", float, "pu/pu", "PI proportional gain: x1_ref per pu of V_ref − V_pilot (docs/concepts/controllers.md: why "
          "it is proportional-dominant, and `voltswarm loop` to check it on your island)", default=3.0, lo=0),
    Field("ki", float, "1/s", "PI integral gain (kp/ki = 3 s: slower than the group's delayed response)",
          default=1.0, lo=0),
    Field("out_min", float, "pu", "lower limit of x1_ref (anti-windup clamp)", default=-1.0),
    Field("out_max", float, "pu", "upper limit of x1_ref", default=1.0),
)
TRACKER_FIELDS = (
    Field("kp", float, "", "PI gain on the Q error (var per var)", default=0.2, lo=0),
    Field("ki", float, "1/s", "PI integral gain (docs/concepts/controllers.md: 2 s⁻¹ keeps the trackers of 16 IIDGs on a "
          "well-connected graph stable)", default=2.0, lo=0),
    Field("vn_limit_pct", float, "%", "V_n limits ± this much around the IIDG's nominal voltage", default=10.0,
          **_pos()),
)
AGENT_FIELDS = (
    Field("id", str, "", "agent id, used in graphs, links and the trace (x1_<id>, ...)"),
    Field("iidg", str, "", "the case's IIDG this agent controls"),
    Field("leader", bool, "", "sees the reference x_r (ι = 1, eq. 26): runs the PI on the pilot voltage",
          default=False),
    Field("alpha_mvar", float, "Mvar", "participation factor α; if absent, the case's value", default=None,
          lo=0, lo_open=True),
    Field("droop_v_per_var", float, "V/var", "override of the IIDG's Q–V droop m; if absent, the case's",
          default=None, lo=0),
)
NETWORK_FIELDS = (
    Field("graph", str, "", "communication graph", default="ring",
          choices=("ring", "line", "complete", "random", "edges")),
    Field("edges", "list", "", "graph = edges: [[\"1\", \"2\"], ...]", default=[]),
    Field("mean_degree", float, "", "graph = random: mean degree of the random connected graph", default=4.0,
          lo=1),
    Field("delay_s", float, "s", "delay of every link (rounded up to whole control periods)", default=0.0, lo=0,
          hi=MAX_DELAY_S),
    Field("delay_max_s", float, "s", "if > delay_s: each link's delay drawn uniformly in [delay_s, delay_max_s] "
          "(non-uniform delays)", default=0.0, lo=0, hi=MAX_DELAY_S),
    Field("loss", float, "", "probability that a packet is lost", default=0.0, lo=0, hi=1, hi_open=True),
    Field("weight_noise_pct", float, "%", "multiplicative noise on a_ij: a_ij = 1 + ε, ε uniform in ±x %",
          default=0.0, lo=0, hi=100, hi_open=True),
)
LINK_DELAY_FIELDS = (
    Field("link", "list[str]", "", "the link [a, b] (both directions)"),
    Field("delay_s", float, "s", "its delay", lo=0, hi=MAX_DELAY_S),
)
LINK_EVENT_FIELDS = (
    Field("kind", str, "", "toggle: a link up/down every period; link_down: a link down at t (up at "
          "up_s); agent_down: all links of an agent; random_links / random_graph: random switching",
          choices=LINK_EVENT_KINDS),
    Field("link", "list[str]", "", "toggle, link_down: the link [a, b]", default=[]),
    Field("agent", str, "", "agent_down: the agent", default=""),
    Field("t_s", float, "s", "link_down, agent_down: time it goes down; toggle, random_*: start", default=0.0,
          lo=0),
    Field("up_s", float, "s", "link_down, agent_down: time it comes back; toggle, random_*: time the switching "
          "stops (links up again); 0 means never", default=0.0, lo=0),
    Field("period_s", float, "s", "toggle: the link changes state every period_s", default=0.0, lo=0),
    Field("dwell_min_s", float, "s", "random_*: shortest dwell between changes", default=0.0, lo=0),
    Field("dwell_max_s", float, "s", "random_*: longest dwell", default=0.0, lo=0),
    Field("down_min_s", float, "s", "random_links: shortest time a link stays down; if absent, dwell_min_s",
          default=None, lo=0),
    Field("down_max_s", float, "s", "random_links: longest time a link stays down; if absent, dwell_max_s",
          default=None, lo=0),
    Field("mean_degree", float, "", "random_graph: mean degree of each drawn random connected graph",
          default=4.0, lo=1),
)
EXPECT_FIELDS = (
    Field("name", str, "", "what the check claims, in words"),
    Field("kind", str, "", "band: |v_pilot − V_ref| ≤ tol_pct after after_s; ratio: ΔQ_a/ΔQ_b = value ± tol_pct; "
          "spread: x1 spread over agents ≤ max; rho_bounded: ρ ≤ max; excluded: agent out of the consensus; "
          "metric: a summary metric within [min, max]; diverged: the run diverged (or not); rejoin: an agent whose "
          "process was killed and restarted is within tol_pct of the others (x1 spread) at most max s after its "
          "restarted controller's first step", choices=EXPECT_KINDS),
    Field("after_s", float, "s", "band: from this time to the end", default=0.0, lo=0),
    Field("tol_pct", float, "%", "band, ratio, rejoin: tolerance", default=0.5, lo=0),
    Field("a", str, "", "ratio: numerator agent", default=""),
    Field("b", str, "", "ratio: denominator agent", default=""),
    Field("value", float, "", "ratio: expected ΔQ_a/ΔQ_b", default=1.0),
    Field("agents", "list[str]", "", "spread: agents (default: those in the consensus at the end)", default=[]),
    Field("at_s", float, "s", "spread: judged on the 0.2 s before this time instead of the run's last 0.2 s (0: the "
          "end)", default=0.0, lo=0),
    Field("agent", str, "", "excluded, rejoin: the agent", default=""),
    Field("metric", str, "", "metric: which summary metric", default="", choices=("", *METRICS)),
    Field("min", float, "", "metric: lower bound", default=-math.inf),
    Field("max", float, "", "spread (%), rho_bounded, metric, rejoin (s): upper bound", default=math.inf),
    Field("expected", bool, "", "diverged: true if the scenario is meant to show a divergence", default=True),
)

FAULT_FIELDS = (
    Field("target", str, "", "the process: plant, topology or agent-<id> (swarm engine only)"),
    Field("action", str, "", "kill: SIGKILL, restarted at until_s (the plant server cannot be: the run ends "
          "with exit 3); pause: SIGSTOP, a hung process, resumed (SIGCONT) at until_s", choices=faults.ACTIONS),
    Field("t_s", float, "s", "when: the start of the control step at or after it", **_pos()),
    Field("until_s", float, "s", "kill: restart, pause: resume, at the start of the step at or after it; 0 means "
          "never (kill only)", default=0.0, lo=0),
)

SECTIONS = {"scenario", "plant", "grid_events", "controller", "agents", "network", "expect", "faults"}
Section = Mapping[str, Any]


@dataclass(frozen=True)
class Agent:
    id: str
    iidg: str
    leader: bool
    alpha_mvar: float | None
    droop_v_per_var: float | None


def _frozen(d: Mapping[str, Any]) -> Section:
    return MappingProxyType(dict(d))


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: one read-only mapping of checked values per TOML table (every declared key
    present, defaults filled in), the agents, and the case it runs on (grid only, already loaded)."""

    source: str
    meta: Section
    plant: Section
    reference: ReferenceProfile | None
    grid_events: tuple[Section, ...]
    controller: Section
    leader: Section
    tracker: Section
    agents: tuple[Agent, ...]
    network: Section
    link_delays: tuple[Section, ...]
    link_events: tuple[Section, ...]
    expect: tuple[Section, ...]
    faults: tuple[Section, ...]
    case: Case | None

    @property
    def name(self) -> str:
        return str(self.meta["name"])

    @property
    def grid(self) -> bool:
        return bool(self.plant["model"] == "grid")

    @property
    def agent_ids(self) -> tuple[str, ...]:
        return tuple(a.id for a in self.agents)


# -- --set overrides ------------------------------------------------------------------------------


def parse_override(item: str) -> tuple[list[str], Any]:
    """`a.b.c=VALUE` → (["a", "b", "c"], value); VALUE is a TOML value, or a bare string."""
    if "=" not in item:
        raise ScenarioError("--set", [Problem(item, "expected KEY=VALUE, e.g. --set controller.law=paper")])
    key, text = item.split("=", 1)
    path = [p.strip() for p in key.strip().split(".")]
    if not key.strip() or any(not p for p in path):
        raise ScenarioError("--set", [Problem(item, "the key must be a dotted path like controller.params.rho0")])
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    return path, value


def override_key(path: Sequence[str]) -> str:
    """The key path of an override as problems name it: agents.2.iidg → agents[2].iidg."""
    out = ""
    for part in path:
        out = join(out, int(part)) if part.isdigit() else join(out, part)
    return out


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, str]:
    """Apply --set overrides to `data` in place; an integer segment indexes an array of tables
    (agents.2.leader). Returns {key path: the override} so that problems can name their origin."""
    problems: list[Problem] = []
    origins: dict[str, str] = {}
    for item in overrides:
        path, value = parse_override(item)
        node: Any = data
        for k, part in enumerate(path[:-1]):
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    problems.append(Problem(item, f"{'.'.join(path[:k])} has {len(node)} entries; "
                                            f"{part!r} is not an index of it"))
                    break
                node = node[int(part)]
            else:
                node = node.setdefault(part, {})
                if not isinstance(node, dict | list):
                    problems.append(Problem(item, f"{'.'.join(path[:k + 1])} is a value, not a table"))
                    break
        else:
            if isinstance(node, list):
                problems.append(Problem(item, "cannot replace a whole entry of an array of tables; set one key"))
            else:
                node[path[-1]] = value
                origins[override_key(path)] = f"--set {item}"
    if problems:
        raise ScenarioError("--set", problems)
    return origins


def _with_origin(problems: list[Problem], origins: Mapping[str, str]) -> list[Problem]:
    out = []
    for p in problems:
        origin = next((o for key, o in origins.items()
                       if p.key == key or p.key.startswith((key + ".", key + "["))), "")
        out.append(Problem(p.key, p.message, origin) if origin else p)
    return out


# -- loading --------------------------------------------------------------------------------------


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override and validate a scenario file; ScenarioError lists every problem with its key."""
    p = shipped_scenarios.resolve(path) or Path(path)  # a file, or a shipped scenario's name (`voltswarm scenarios`)
    if p.is_dir():
        shipped = sorted(q.name for q in p.glob("*.toml"))
        hint = f" (it holds {', '.join(shipped[:20])}{', ...' if len(shipped) > 20 else ''})" if shipped else ""
        raise ScenarioError(str(path), f"is a directory, not a scenario file; give one .toml file in it{hint}")
    if not p.is_file():
        hint = f" (did you mean {hit!r}?)" if (hit := shipped_scenarios.closest(str(path))) else ""
        raise ScenarioError(str(path), f"no such scenario file, nor a shipped scenario of that name{hint}; give a "
                            ".toml file or a name `voltswarm scenarios` lists")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(str(p), f"not valid TOML: {exc}") from None
    ctrl = data.get("controller")
    file_law = ctrl.get("law", "safeguarded") if isinstance(ctrl, dict) else None
    origins = apply_overrides(data, overrides)
    ctrl = data.get("controller")
    if isinstance(ctrl, dict) and ctrl.get("law", "safeguarded") != file_law and "params" in ctrl:
        # the file's [controller.params] are its own law's: another law from --set takes only those given there
        ctrl["params"] = {}
        apply_overrides(data, [o for o in overrides if o.strip().startswith("controller.params.")])
    return scenario_from_dict(data, source=str(p), base_dir=p.parent, origins=origins)


def _law_params(ctrl: dict[str, Any], base_dir: Path | None, problems: list[Problem]) -> None:
    """Find the law (`voltswarm.lawplugins`) and check `params` against its declared parameters, in place."""
    if "law" not in ctrl or "params" not in ctrl:
        return  # reported by the fields' checks
    try:
        found = lawplugins.find(ctrl["law"], str(base_dir.resolve()) if base_dir is not None else "")
    except lawplugins.PluginError as exc:
        problems.append(Problem("controller.law", str(exc)))
        del ctrl["params"]
        return
    if bad := declaration_problems(found.cls.PARAMS):
        problems += [Problem("controller.law", f"law {found.name!r}: PARAMS: {why}") for why in bad]
        del ctrl["params"]
        return
    before = len(problems)
    ctrl["params"] = check_table(ctrl["params"], found.cls.PARAMS, "controller.params", problems)
    if len(problems) == before:  # each value fits its declaration: whether they make a law together
        try:
            found.cls.from_params(ctrl["params"])
        except ValueError as exc:
            problems.append(Problem("controller.params", str(exc)))
        except Exception as exc:  # a plugin's bug: named, never a traceback
            problems.append(Problem("controller.params", f"law {found.name!r}: its from_params raised "
                                    f"{type(exc).__name__}: {exc}"))


def _parse(data: Mapping[str, Any], problems: list[Problem], base_dir: Path | None = None) -> Parsed:
    """Check every table against its declaration; bad keys are left out (and reported), good ones kept."""
    for key in data:
        if key not in SECTIONS:
            problems.append(Problem(key, f"unknown table; a scenario has {', '.join(sorted(SECTIONS))}"))

    def sub(where: Mapping[str, Any], key: str, path: str, required: bool = False) -> Mapping[str, Any]:
        value = where.get(key)
        if value is None:
            if required:
                problems.append(Problem(path, f"missing [{path}] table"))
            return {}
        if not isinstance(value, dict):
            problems.append(Problem(path, "must be a table"))
            return {}
        return value

    def table(raw: Mapping[str, Any], spec: tuple[Field, ...], path: str, subtables: tuple[str, ...] = ()
              ) -> dict[str, Any]:
        return check_table({k: v for k, v in raw.items() if k not in subtables}, spec, path, problems)

    def rows(value: Any, spec: tuple[Field, ...], path: str) -> list[dict[str, Any]]:
        return [check_table(row, spec, join(path, k), problems) for k, row in enumerate(table_list(value, path, problems))]

    plant_raw = sub(data, "plant", "plant", required=True)
    ctrl_raw = sub(data, "controller", "controller")
    net_raw = sub(data, "network", "network")
    ref_raw = sub(plant_raw, "reference", "plant.reference") if "reference" in plant_raw else None
    meta = table(sub(data, "scenario", "scenario", required=True), SCENARIO_FIELDS, "scenario")
    plant = table(plant_raw, PLANT_FIELDS, "plant", ("reference",))
    moved = [k for k in ctrl_raw if k in MOVED_TO_PARAMS]
    for k in moved:
        problems.append(Problem(join("controller", k), f"is a parameter of the law now: give it as "
                                f"controller.params.{MOVED_TO_PARAMS[k]} (in a [controller.params] table)"))
    controller = table({k: v for k, v in ctrl_raw.items() if k not in moved}, CONTROLLER_FIELDS, "controller",
                       ("leader", "tracker"))
    _law_params(controller, base_dir, problems)
    _resolve_periods(meta, plant, controller)
    return Parsed(
        meta=meta,
        plant=plant,
        reference=table(ref_raw, REFERENCE_FIELDS, "plant.reference") if ref_raw is not None else None,
        grid_events=rows(data.get("grid_events"), GRID_EVENT_FIELDS, "grid_events"),
        controller=controller,
        leader=table(sub(ctrl_raw, "leader", "controller.leader"), LEADER_FIELDS, "controller.leader"),
        tracker=table(sub(ctrl_raw, "tracker", "controller.tracker"), TRACKER_FIELDS, "controller.tracker"),
        agent_rows=rows(data.get("agents"), AGENT_FIELDS, "agents"),
        network=table(net_raw, NETWORK_FIELDS, "network", ("delay", "events")),
        link_delays=rows(net_raw.get("delay"), LINK_DELAY_FIELDS, "network.delay"),
        link_events=rows(net_raw.get("events"), LINK_EVENT_FIELDS, "network.events"),
        expect=rows(data.get("expect"), EXPECT_FIELDS, "expect"),
        faults=rows(data.get("faults"), FAULT_FIELDS, "faults"),
    )


def _resolve_periods(meta: dict[str, Any], plant: dict[str, Any], ctrl: dict[str, Any]) -> None:
    """Fill the absent periods: dt from the plant model, the trace's and the neighbour messages' from dt."""
    if ctrl.get("control_period_s", 0) is None:
        ctrl["control_period_s"] = DEFAULT_CONTROL_PERIOD_S.get(str(plant.get("model")), DEFAULT_CONTROL_PERIOD_S["grid"])
    dt = ctrl.get("control_period_s")
    if not (isinstance(dt, float) and dt >= MIN_CONTROL_PERIOD_S):
        return  # reported by the field's check
    for row, key in ((meta, "trace_period_s"), (ctrl, "comm_period_s")):
        if key in row and row[key] is None:
            row[key] = steps_at_least(PERIOD_FLOOR_S, dt) * dt


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>", base_dir: Path | None = None,
                       origins: Mapping[str, str] | None = None) -> Scenario:
    """Validate a parsed scenario in one pass (declarations, cross-references, limits) and build it."""
    problems: list[Problem] = []
    parsed = _parse(data, problems, base_dir)
    more, case = check(parsed, base_dir)
    problems += more
    if problems:
        raise ScenarioError(source, _with_origin(problems, origins or {}))
    p = parsed
    if p.plant["model"] == "double-integrator":
        agents = tuple(Agent(a, "", a in p.plant["leaders"], None, None) for a in p.ids)
    else:
        agents = tuple(Agent(**a) for a in p.agent_rows)
    ref = p.reference
    reference = (ReferenceProfile(ref["kind"], ref["t_s"], ref["value"], tuple(ref["times_s"]), tuple(ref["values"]))
                 if ref is not None else None)
    return Scenario(
        source=source, meta=_frozen(p.meta), plant=_frozen(p.plant), reference=reference,
        grid_events=tuple(_frozen(e) for e in p.grid_events), controller=_frozen(p.controller),
        leader=_frozen(p.leader), tracker=_frozen(p.tracker), agents=agents, network=_frozen(p.network),
        link_delays=tuple(_frozen(d) for d in p.link_delays), link_events=tuple(_frozen(e) for e in p.link_events),
        expect=tuple(_frozen(e) for e in p.expect), faults=tuple(_frozen(f) for f in p.faults), case=case)
