"""Case files: the network and its inverters as validated, typed, frozen data.

A case is a TOML file (format: docs/reference/case-format.md, generated from the declarations below). Units are
SI unless the key says otherwise; voltages of IIDGs are line-to-line RMS volts. Built-in cases live in
plant/cases/ and are loaded by name (`load_case("cigre-mv")`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from voltswarm.errors import CaseError
from voltswarm.schema import Field, Problem, check_table, join, table_list

CASES_DIR = Path(__file__).with_name("cases")

CASE_FIELDS = (
    Field("name", str, "", "short name of the case"),
    Field("description", str, "", "what the case models and where its data comes from", default=""),
    Field("f_hz", float, "Hz", "nominal system frequency", lo=0, lo_open=True),
    Field("s_base_mva", float, "MVA", "system power base for per-unit network quantities", default=1.0,
          lo=0, lo_open=True),
    Field("pilot_bus", str, "", "bus whose voltage the secondary control regulates"),
    Field("notes", "list[str]", "", "every deviation from the source data, one line each", default=[]),
)
BUS_FIELDS = (
    Field("name", str, "", "unique bus name, referenced by lines, loads, IIDGs and scenarios"),
    Field("vn_kv", float, "kV", "nominal line-to-line voltage (the per-unit base of the bus)", lo=0, lo_open=True),
)
LINE_FIELDS = (
    Field("name", str, "", "unique line name"),
    Field("from_bus", str, "", "bus at one end"),
    Field("to_bus", str, "", "bus at the other end"),
    Field("length_km", float, "km", "length", lo=0, lo_open=True),
    Field("r_ohm_per_km", float, "Ω/km", "series resistance", lo=0),
    Field("x_ohm_per_km", float, "Ω/km", "series reactance at f_hz", lo=0),
    Field("c_nf_per_km", float, "nF/km", "shunt capacitance (π model, half at each end)", default=0.0, lo=0),
    Field("g_us_per_km", float, "µS/km", "shunt conductance (π model)", default=0.0, lo=0),
    Field("parallel", int, "", "number of identical parallel systems", default=1, lo=1),
    Field("in_service", bool, "", "false for an open line (e.g. a normally open tie switch)", default=True),
)
TRAFO_FIELDS = (
    Field("name", str, "", "unique transformer name"),
    Field("hv_bus", str, "", "high-voltage bus"),
    Field("lv_bus", str, "", "low-voltage bus (ratio = the buses' vn_kv: no off-nominal taps)"),
    Field("sn_mva", float, "MVA", "rating (base of vk/vkr)", lo=0, lo_open=True),
    Field("vk_percent", float, "%", "short-circuit voltage", lo=0, lo_open=True),
    Field("vkr_percent", float, "%", "real part of vk", lo=0),
    Field("in_service", bool, "", "false when open", default=True),
)
LOAD_FIELDS = (
    Field("name", str, "", "unique load name"),
    Field("bus", str, "", "bus it is connected to"),
    Field("p_mw", float, "MW", "active power at the bus's nominal voltage (constant impedance)"),
    Field("q_mvar", float, "Mvar", "reactive power at nominal voltage, positive inductive"),
    Field("in_service", bool, "", "false when disconnected", default=True),
)
IIDG_FIELDS = (
    Field("name", str, "", "unique IIDG name (an agent's `iidg`)"),
    Field("bus", str, "", "grid bus at the high side of its coupling impedance"),
    Field("sn_mva", float, "MVA", "rating", lo=0, lo_open=True),
    Field("vn_v", float, "V", "nominal terminal voltage, line-to-line RMS (the LV side)", lo=0, lo_open=True),
    Field("rc_ohm", float, "Ω", "coupling resistance (transformer or inductor) referred to the IIDG side", lo=0),
    Field("xc_ohm", float, "Ω", "coupling reactance at f_hz referred to the IIDG side", lo=0, lo_open=True),
    Field("lf_h", float, "H", "LC filter inductance", lo=0, lo_open=True),
    Field("rf_ohm", float, "Ω", "LC filter inductor resistance", lo=0),
    Field("cf_f", float, "F", "LC filter capacitance", lo=0, lo_open=True),
    Field("wc_rad_s", float, "rad/s", "cut-off of the power-measurement low-pass filter", lo=0, lo_open=True),
    Field("mp_rad_s_per_w", float, "rad/s/W", "P–ω droop m_p: ω = ω_n − m_p·P", lo=0),
    Field("nq_v_per_var", float, "V/var", "Q–V droop m (n_q): V_od* = V_n − m·Q", lo=0),
    Field("vn_set_v", float, "V", "initial voltage set point V_n (line-to-line RMS)", lo=0, lo_open=True),
    Field("wn_rad_s", float, "rad/s", "frequency set point ω_n; 0 means 2π·f_hz", default=0.0, lo=0),
    Field("kpv", float, "S", "voltage loop proportional gain", lo=0, lo_open=True),
    Field("kiv", float, "S/s", "voltage loop integral gain", lo=0),
    Field("kpc", float, "Ω", "current loop proportional gain (current_loop = 'pi')", lo=0, lo_open=True),
    Field("kic", float, "Ω/s", "current loop integral gain (current_loop = 'pi')", lo=0),
    Field("ff", float, "", "output-current feed-forward gain F of the voltage loop", default=1.0, lo=0, hi=1),
    Field("current_loop", str, "", "inner current loop: ideal (the paper's assumption) or a modeled PI loop",
          default="ideal", choices=("ideal", "pi")),
    Field("alpha_mvar", float, "Mvar", "participation factor α: ΔQ = α·x1 with x1 in per unit", lo=0, lo_open=True),
)


@dataclass(frozen=True)
class Bus:
    name: str
    vn_kv: float


@dataclass(frozen=True)
class Line:
    name: str
    from_bus: str
    to_bus: str
    length_km: float
    r_ohm_per_km: float
    x_ohm_per_km: float
    c_nf_per_km: float = 0.0
    g_us_per_km: float = 0.0
    parallel: int = 1
    in_service: bool = True


@dataclass(frozen=True)
class Transformer:
    name: str
    hv_bus: str
    lv_bus: str
    sn_mva: float
    vk_percent: float
    vkr_percent: float
    in_service: bool = True


@dataclass(frozen=True)
class Load:
    name: str
    bus: str
    p_mw: float
    q_mvar: float
    in_service: bool = True


@dataclass(frozen=True)
class Iidg:
    """One inverter-interfaced DG: the average model of Pogaku et al. 2007 (SI units, LL-RMS volts)."""

    name: str
    bus: str
    sn_mva: float
    vn_v: float
    rc_ohm: float
    xc_ohm: float
    lf_h: float
    rf_ohm: float
    cf_f: float
    wc_rad_s: float
    mp_rad_s_per_w: float
    nq_v_per_var: float
    vn_set_v: float
    wn_rad_s: float
    kpv: float
    kiv: float
    kpc: float
    kic: float
    ff: float
    current_loop: str
    alpha_mvar: float


@dataclass(frozen=True)
class Case:
    name: str
    description: str
    f_hz: float
    s_base_mva: float
    pilot_bus: str
    notes: tuple[str, ...]
    buses: tuple[Bus, ...]
    lines: tuple[Line, ...]
    transformers: tuple[Transformer, ...]
    loads: tuple[Load, ...]
    iidgs: tuple[Iidg, ...]
    source: str = "<dict>"

    @property
    def w0(self) -> float:
        """Nominal angular frequency, rad/s."""
        return 2.0 * math.pi * self.f_hz

    def branches(self) -> list[tuple[str, str, str, bool]]:
        """(name, bus, bus, in_service) of every line, then every transformer: the network's branch order."""
        return [(x.name, x.from_bus, x.to_bus, x.in_service) for x in self.lines] + [
            (x.name, x.hv_bus, x.lv_bus, x.in_service) for x in self.transformers]

    def bus_index(self, name: str) -> int:
        for k, b in enumerate(self.buses):
            if b.name == name:
                return k
        raise KeyError(f"case {self.name!r} has no bus {name!r}; buses: {', '.join(b.name for b in self.buses)}")

    def iidg_index(self, name: str) -> int:
        for k, g in enumerate(self.iidgs):
            if g.name == name:
                return k
        raise KeyError(f"case {self.name!r} has no IIDG {name!r}; IIDGs: {', '.join(g.name for g in self.iidgs)}")


def builtin_cases() -> list[str]:
    return sorted(p.stem for p in CASES_DIR.glob("*.toml"))


def load_case(name_or_path: str | Path) -> Case:
    """Load a built-in case by name (`cigre-mv`, `pogaku-4dg`) or a case file by path."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = CASES_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise CaseError(
            str(name_or_path),
            f"no such case file; give a path to a .toml case file or one of the built-in cases: "
            f"{', '.join(builtin_cases())}",
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CaseError(str(path), f"not valid TOML: {exc}") from None
    return case_from_dict(data, source=str(path))


def case_from_dict(data: dict[str, Any], source: str = "<dict>") -> Case:
    """Validate a parsed case (as read from TOML) and build the typed case; CaseError lists every problem."""
    problems: list[Problem] = []
    allowed = {"case", "bus", "line", "transformer", "load", "iidg", "iidg_defaults"}
    for key in data:
        if key not in allowed:
            problems.append(Problem(key, f"unknown table; a case has {', '.join(sorted(allowed))}"))
    head = data.get("case")
    if not isinstance(head, dict):
        problems.append(Problem("case", "missing [case] table (name, f_hz, pilot_bus, ...)"))
        head = {}
    meta = check_table(head, CASE_FIELDS, "case", problems)

    def rows(key: str, spec: tuple[Field, ...], cls: type, defaults: dict[str, Any] | None = None) -> list[Any]:
        out = []
        for k, row in enumerate(table_list(data.get(key), key, problems)):
            merged = {**(defaults or {}), **row}
            vals = check_table(merged, spec, join(key, k), problems)
            if len(vals) == len(spec):
                out.append(cls(**vals))
        return out

    defaults = data.get("iidg_defaults", {})
    if not isinstance(defaults, dict):
        problems.append(Problem("iidg_defaults", "must be a table of IIDG keys shared by every [[iidg]]"))
        defaults = {}
    buses = rows("bus", BUS_FIELDS, Bus)
    lines = rows("line", LINE_FIELDS, Line)
    trafos = rows("transformer", TRAFO_FIELDS, Transformer)
    loads = rows("load", LOAD_FIELDS, Load)
    iidgs = rows("iidg", IIDG_FIELDS, Iidg, defaults)
    if problems:
        raise CaseError(source, problems)
    f_hz = meta["f_hz"]
    iidgs = [
        g if g.wn_rad_s > 0 else Iidg(**{**asdict(g), "wn_rad_s": 2.0 * math.pi * f_hz}) for g in iidgs
    ]
    case = Case(
        name=meta["name"], description=meta["description"], f_hz=f_hz, s_base_mva=meta["s_base_mva"],
        pilot_bus=meta["pilot_bus"], notes=tuple(meta["notes"]), buses=tuple(buses), lines=tuple(lines),
        transformers=tuple(trafos), loads=tuple(loads), iidgs=tuple(iidgs), source=source,
    )
    problems = _consistency(case)
    if problems:
        raise CaseError(source, problems)
    return case


def _consistency(case: Case) -> list[Problem]:
    """Cross-references, uniqueness and electrical sanity: every problem at once."""
    problems: list[Problem] = []
    if not case.buses:
        problems.append(Problem("bus", "a case needs at least one [[bus]]"))
    if not case.iidgs:
        problems.append(Problem("iidg", "a case needs at least one [[iidg]] (an island needs a grid-forming source)"))
    problems += _unique_names(case) + _bus_references(case)
    return problems or _electrical(case)


def _unique_names(case: Case) -> list[Problem]:
    problems: list[Problem] = []
    tables: tuple[tuple[str, tuple[Bus, ...] | tuple[Line, ...] | tuple[Transformer, ...] | tuple[Load, ...]
                        | tuple[Iidg, ...]], ...] = (
        ("bus", case.buses), ("line", case.lines), ("transformer", case.transformers), ("load", case.loads),
        ("iidg", case.iidgs))
    for table, items in tables:
        seen: set[str] = set()
        for k, name in enumerate(x.name for x in items):
            if name in seen:
                problems.append(Problem(join(join(table, k), "name"), f"duplicate name {name!r}"))
            seen.add(name)
    return problems


def _bus_references(case: Case) -> list[Problem]:
    problems: list[Problem] = []
    bus_names = [b.name for b in case.buses]
    known = set(bus_names)

    def ref(path: str, name: str) -> None:
        if name not in known:
            problems.append(Problem(path, f"unknown bus {name!r}; known buses: {', '.join(bus_names)}"))

    ref("case.pilot_bus", case.pilot_bus)
    for k, ln in enumerate(case.lines):
        ref(f"line[{k}].from_bus", ln.from_bus)
        ref(f"line[{k}].to_bus", ln.to_bus)
        if ln.from_bus == ln.to_bus:
            problems.append(Problem(f"line[{k}]", "a line must join two different buses"))
        if ln.r_ohm_per_km == 0 and ln.x_ohm_per_km == 0:
            problems.append(Problem(f"line[{k}]", "zero series impedance; merge the two buses instead"))
    for k, tr in enumerate(case.transformers):
        ref(f"transformer[{k}].hv_bus", tr.hv_bus)
        ref(f"transformer[{k}].lv_bus", tr.lv_bus)
        if tr.vkr_percent >= tr.vk_percent:
            problems.append(Problem(f"transformer[{k}].vkr_percent", "must be smaller than vk_percent"))
    for k, ld in enumerate(case.loads):
        ref(f"load[{k}].bus", ld.bus)
    for k, g in enumerate(case.iidgs):
        ref(f"iidg[{k}].bus", g.bus)
    return problems


def _electrical(case: Case) -> list[Problem]:
    """Lines join buses of one voltage level, and every bus is reachable from an IIDG."""
    problems: list[Problem] = []
    vn = {b.name: b.vn_kv for b in case.buses}
    for k, ln in enumerate(case.lines):
        if not math.isclose(vn[ln.from_bus], vn[ln.to_bus], rel_tol=1e-9):
            problems.append(Problem(f"line[{k}]", "joins buses of different vn_kv; use a [[transformer]]"))
    adj: dict[str, set[str]] = {b: set() for b in vn}
    for _, a, b, on in case.branches():
        if on:
            adj[a].add(b)
            adj[b].add(a)
    reach: set[str] = set()
    stack = [g.bus for g in case.iidgs]
    while stack:
        b = stack.pop()
        if b not in reach:
            reach.add(b)
            stack.extend(adj[b] - reach)
    for k, bus in enumerate(case.buses):
        if bus.name not in reach:
            problems.append(Problem(f"bus[{k}]", f"bus {bus.name!r} is not connected to any IIDG; remove it or "
                                    "connect it with an in-service line"))
    return problems


def case_to_dict(case: Case) -> dict[str, Any]:
    """The TOML-ready dict of a case (inverse of `case_from_dict`)."""
    meta = {f.name: getattr(case, f.name) for f in CASE_FIELDS}
    meta["notes"] = list(case.notes)
    out: dict[str, Any] = {"case": meta, "bus": [asdict(b) for b in case.buses], "line": [asdict(x) for x in case.lines]}
    if case.transformers:
        out["transformer"] = [asdict(t) for t in case.transformers]
    out["load"] = [asdict(x) for x in case.loads]
    out["iidg"] = [asdict(g) for g in case.iidgs]
    return out


def save_case(case: Case, path: str | Path) -> None:
    """Write a case file that `load_case` reads back to an equal case."""
    import tomli_w

    Path(path).write_text(tomli_w.dumps(case_to_dict(case)), encoding="utf-8")
