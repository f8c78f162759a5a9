"""Exchange with pandapower: build a case from any pandapower net, export a case as a pandapower net.

pandapower is the field's standard for network data and power-flow validation; voltswarm uses it for
data (the CIGRE MV benchmark) and as the independent reference of `voltswarm validate`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from voltswarm.errors import CaseError, pandapower_module
from voltswarm.plant.case import IIDG_FIELDS, Case, Iidg, case_from_dict
from voltswarm.schema import Problem
from voltswarm.timebase import V_PER_KV, VA_PER_MVA


@dataclass(frozen=True)
class Injections:
    """An operating point for `to_pandapower`: P/Q of every IIDG at its terminal, the slack's voltage and
    the frequency.

    `pq` maps IIDG name -> (P MW, Q Mvar); the `slack` IIDG becomes the ext_grid at its terminal with
    voltage `slack_vm_pu` (of vn_v) and angle `slack_va_deg`; tripped IIDGs are absent from `pq`.
    `f_hz` is the island's frequency (the droop moves it off the case's f_hz); None means f_hz.
    """

    pq: Mapping[str, tuple[float, float]]
    slack: str
    slack_vm_pu: float
    slack_va_deg: float
    f_hz: float | None = None


def lv_bus_name(iidg: Iidg) -> str:
    return f"{iidg.name} terminal"


def coupling_vk(iidg: Iidg, ratio: float = 1.0) -> tuple[float, float]:
    """(vk %, vkr %) on the IIDG rating of its coupling impedance at ratio·f_hz, as a pandapower transformer."""
    zb = iidg.vn_v**2 / (iidg.sn_mva * VA_PER_MVA)
    return math.hypot(iidg.rc_ohm, iidg.xc_ohm * ratio) / zb * 100.0, iidg.rc_ohm / zb * 100.0


def _vk_at(vk_percent: float, vkr_percent: float, ratio: float) -> float:
    """A transformer's vk % with its reactive part at ratio·f_hz."""
    return math.hypot(vkr_percent, math.sqrt(vk_percent**2 - vkr_percent**2) * ratio)


def _shunt_at(p_mw: float, q_mvar: float, ratio: float) -> tuple[float, float]:
    """(P MW, Q Mvar) at 1 pu of a constant-impedance load given by p_mw, q_mvar at f_hz, at ratio·f_hz.

    The load is the series impedance z = 1/(p − jq) (pu): its reactance scales with ω if inductive,
    with 1/ω if capacitive; its resistance is unchanged.
    """
    if p_mw == 0 and q_mvar == 0:
        return 0.0, 0.0
    z = 1.0 / complex(p_mw, -q_mvar)
    s = 1.0 / complex(z.real, -(z.imag * ratio if z.imag > 0 else z.imag / ratio))
    return s.real, s.imag


def to_pandapower(case: Case, injections: Injections | None = None) -> Any:
    """The case as a pandapower net.

    Each IIDG becomes a terminal bus (vn_v), its coupling impedance a transformer from the grid bus
    (no phase shift), and an sgen at the terminal. Loads become shunts: constant impedance, like the plant
    (pandapower's voltage-dependent load model did not converge on pogaku-4dg; the shunt is exact).
    Without `injections` the first IIDG is the ext_grid at its V_n set point and the others inject
    nothing; with them the net reproduces an operating point of the plant.

    The net is at the operating point's frequency (`injections.f_hz`, else the case's f_hz): net.f_hz,
    which pandapower applies to the line capacitances only, and every reactance scaled here (line
    x_ohm_per_km, transformer and coupling vk, the loads' shunt P and Q).
    """
    pp: Any = pandapower_module("to_pandapower")

    f_hz = case.f_hz if injections is None or injections.f_hz is None else injections.f_hz
    ratio = f_hz / case.f_hz
    net = pp.create_empty_network(name=case.name, f_hz=f_hz, sn_mva=case.s_base_mva)
    ids: dict[str, int] = {}
    for b in case.buses:
        ids[b.name] = pp.create_bus(net, vn_kv=b.vn_kv, name=b.name)
    for ln in case.lines:
        pp.create_line_from_parameters(
            net, ids[ln.from_bus], ids[ln.to_bus], length_km=ln.length_km, r_ohm_per_km=ln.r_ohm_per_km,
            x_ohm_per_km=ln.x_ohm_per_km * ratio, c_nf_per_km=ln.c_nf_per_km, g_us_per_km=ln.g_us_per_km,
            max_i_ka=math.nan, parallel=ln.parallel, in_service=ln.in_service, name=ln.name)
    vn = {b.name: b.vn_kv for b in case.buses}
    for tr in case.transformers:
        pp.create_transformer_from_parameters(
            net, ids[tr.hv_bus], ids[tr.lv_bus], sn_mva=tr.sn_mva, vn_hv_kv=vn[tr.hv_bus], vn_lv_kv=vn[tr.lv_bus],
            vkr_percent=tr.vkr_percent, vk_percent=_vk_at(tr.vk_percent, tr.vkr_percent, ratio), pfe_kw=0.0, i0_percent=0.0,
            in_service=tr.in_service, name=tr.name)
    for ld in case.loads:  # pandapower's exact constant-impedance element is the shunt
        p, q = _shunt_at(ld.p_mw, ld.q_mvar, ratio)
        pp.create_shunt(net, ids[ld.bus], q_mvar=q, p_mw=p, vn_kv=vn[ld.bus], in_service=ld.in_service, name=ld.name)
    for k, g in enumerate(case.iidgs):
        lv = pp.create_bus(net, vn_kv=g.vn_v / V_PER_KV, name=lv_bus_name(g))
        ids[lv_bus_name(g)] = lv
        vk, vkr = coupling_vk(g, ratio)
        pp.create_transformer_from_parameters(
            net, ids[g.bus], lv, sn_mva=g.sn_mva, vn_hv_kv=vn[g.bus], vn_lv_kv=g.vn_v / V_PER_KV, vkr_percent=vkr,
            vk_percent=vk, pfe_kw=0.0, i0_percent=0.0, name=f"{g.name} coupling")
        if injections is None:
            if k == 0:
                pp.create_ext_grid(net, lv, vm_pu=g.vn_set_v / g.vn_v, va_degree=0.0, name=g.name)
            else:
                pp.create_sgen(net, lv, p_mw=0.0, q_mvar=0.0, name=g.name)
        elif g.name == injections.slack:
            pp.create_ext_grid(net, lv, vm_pu=injections.slack_vm_pu, va_degree=injections.slack_va_deg,
                               name=g.name)
        elif g.name in injections.pq:
            p, q = injections.pq[g.name]
            pp.create_sgen(net, lv, p_mw=p, q_mvar=q, name=g.name)
        else:  # tripped: its breaker is open
            net.trafo.loc[net.trafo.index[-1], "in_service"] = False
    return net


def _bus_names(net: Any) -> dict[int, str]:
    """Bus index -> a unique name (its own if all are unique and set, else "Bus <index>")."""
    names = {int(i): (str(r["name"]) if isinstance(r["name"], str) and r["name"] else f"Bus {i}")
             for i, r in net.bus.iterrows()}
    return names if len(set(names.values())) == len(names) else {i: f"Bus {i}" for i in names}


def _branches(net: Any) -> tuple[list[tuple[int, Any, bool]], list[tuple[int, Any, bool]], list[tuple[int, int]]]:
    """(lines, transformers, in-service edges); a branch is in service if its switches are closed."""

    def switch_open(et: str, element: int, bus: int) -> bool:
        sw = net.switch[(net.switch.et == et) & (net.switch.element == element) & (net.switch.bus == bus)]
        return bool(len(sw)) and not bool(sw.closed.all())

    lines, trafos, edges = [], [], []
    for i, ln in net.line.iterrows():
        on = bool(ln.in_service) and not (switch_open("l", i, ln.from_bus) or switch_open("l", i, ln.to_bus))
        lines.append((i, ln, on))
        if on:
            edges.append((int(ln.from_bus), int(ln.to_bus)))
    for i, tr in net.trafo.iterrows():
        on = bool(tr.in_service) and not (switch_open("t", i, tr.hv_bus) or switch_open("t", i, tr.lv_bus))
        trafos.append((i, tr, on))
        if on:
            edges.append((int(tr.hv_bus), int(tr.lv_bus)))
    return lines, trafos, edges


def _reachable(buses: Iterable[int], edges: list[tuple[int, int]], seeds: list[int]) -> set[int]:
    adj: dict[int, set[int]] = {b: set() for b in buses}
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    island: set[int] = set()
    stack = list(seeds)
    while stack:
        b = stack.pop()
        if b not in island:
            island.add(b)
            stack.extend(adj[b] - island)
    return island


def _element_rows(net: Any, names: dict[int, str], island: set[int], lines: list[tuple[int, Any, bool]],
                  trafos: list[tuple[int, Any, bool]], load_scale: float, notes: list[str]) -> dict[str, list[Any]]:
    """The case tables of the lines, transformers and loads inside the island."""
    out: dict[str, list[Any]] = {"line": [], "transformer": [], "load": []}
    for i, ln, on in lines:
        if ln.from_bus in island and ln.to_bus in island:
            out["line"].append({
                "name": str(ln["name"]) if ln["name"] else f"Line {i}", "from_bus": names[ln.from_bus],
                "to_bus": names[ln.to_bus], "length_km": float(ln.length_km), "r_ohm_per_km": float(ln.r_ohm_per_km),
                "x_ohm_per_km": float(ln.x_ohm_per_km), "c_nf_per_km": float(ln.c_nf_per_km),
                "g_us_per_km": float(ln.g_us_per_km), "parallel": int(ln.parallel), "in_service": on})
    for i, tr, on in trafos:
        if tr.hv_bus in island and tr.lv_bus in island:
            if float(tr.shift_degree) or float(tr.pfe_kw) or float(tr.i0_percent):
                notes.append(f"transformer {tr['name']}: phase shift and magnetizing branch dropped")
            out["transformer"].append({
                "name": str(tr["name"]) if tr["name"] else f"Trafo {i}", "hv_bus": names[tr.hv_bus],
                "lv_bus": names[tr.lv_bus], "sn_mva": float(tr.sn_mva), "vk_percent": float(tr.vk_percent),
                "vkr_percent": float(tr.vkr_percent), "in_service": on})
    for i, ld in net.load.iterrows():
        if ld.bus in island:
            s = float(ld.scaling) * load_scale
            out["load"].append({"name": str(ld["name"]) if ld["name"] else f"Load {i}", "bus": names[ld.bus],
                                "p_mw": float(ld.p_mw) * s, "q_mvar": float(ld.q_mvar) * s,
                                "in_service": bool(ld.in_service)})
    return out


def from_pandapower(
    net: Any,
    iidgs: Sequence[Mapping[str, Any]],
    *,
    name: str,
    pilot_bus: int,
    iidg_defaults: Mapping[str, Any] | None = None,
    load_scale: float = 1.0,
    description: str = "",
    notes: Sequence[str] = (),
) -> Case:
    """Build a case from a pandapower net and IIDGs placed on chosen buses.

    `iidgs` are IIDG tables (the keys of a case file's [[iidg]]) whose `bus` is a pandapower bus index;
    `iidg_defaults` supplies the keys they share. The island is what the IIDGs can reach through
    in-service lines and transformers with closed switches; every other element is dropped (listed in
    the notes). ext_grids, gens and sgens are not modeled: the IIDGs form the island. Loads are scaled
    by `load_scale` and modeled as constant impedances. Transformers keep their series impedance at
    nominal ratio (phase shift, taps and magnetizing branch are dropped, with a note).
    """
    problems: list[Problem] = []
    names = _bus_names(net)
    if len(net.switch[(net.switch.et == "b") & net.switch.closed]):
        problems.append(Problem("switch", "closed bus-bus switches are not supported; fuse the buses first "
                                "(pandapower.toolbox.fuse_buses)"))
    lines, trafos, edges = _branches(net)
    seeds = []
    for k, g in enumerate(iidgs):
        b = g.get("bus")
        if not isinstance(b, int) or b not in names:
            problems.append(Problem(f"iidgs[{k}].bus", f"must be a bus index of the net, got {b!r}"))
        else:
            seeds.append(b)
    if pilot_bus not in names:
        problems.append(Problem("pilot_bus", f"must be a bus index of the net, got {pilot_bus!r}"))
    if problems:
        raise CaseError(f"pandapower net {name!r}", problems)
    island = _reachable(names, edges, seeds)
    dropped = sorted(set(names) - island)
    out_notes = list(notes)
    if dropped:
        out_notes.append("buses not reachable from an IIDG were dropped: " + ", ".join(names[b] for b in dropped))
    if len(net.ext_grid) or len(net.gen) or len(net.sgen):
        out_notes.append("ext_grid, gen and sgen elements are not modeled: the IIDGs form the island")
    if load_scale != 1.0:
        out_notes.append(f"every load is scaled by {load_scale:g}")
    tables = _element_rows(net, names, island, lines, trafos, load_scale, out_notes)
    keys = {f.name for f in IIDG_FIELDS}
    data: dict[str, Any] = {
        "case": {"name": name, "description": description, "f_hz": float(net.f_hz),
                 "s_base_mva": float(net.sn_mva), "pilot_bus": names.get(pilot_bus, ""), "notes": out_notes},
        "bus": [{"name": names[b], "vn_kv": float(net.bus.vn_kv[b])} for b in sorted(island)],
        **tables,
        "iidg": [{**{k: v for k, v in (iidg_defaults or {}).items() if k in keys},
                  **{k: v for k, v in g.items() if k != "bus"}, "bus": names[int(g["bus"])]} for g in iidgs],
    }
    return case_from_dict(data, source=f"pandapower net {name!r}")


def line_table(net: Any) -> dict[str, tuple[float, float, float, float]]:
    """name -> (length km, r Ω/km, x Ω/km, c nF/km) of every line of a pandapower net."""
    return {str(r["name"]): (float(r.length_km), float(r.r_ohm_per_km), float(r.x_ohm_per_km), float(r.c_nf_per_km))
            for _, r in net.line.iterrows()}
