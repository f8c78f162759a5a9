"""Validation of the plant against independent references: pandapower's Newton–Raphson power flow, and for a
case that has one, a published steady state (`REFERENCES`: ORNL GridKit's solution of Pogaku's microgrid).

The plant is run to its steady state; the IIDGs' terminal P and Q become pandapower sgens (one IIDG is
the ext_grid at the plant's terminal voltage, the angle reference) on `to_pandapower(case)`, exported at
the plant's frequency (the droop moves it off f_hz). If the dynamic model and its network are right,
every bus voltage magnitude and angle agree, and each IIDG's P, Q and v_od agree with the published solution.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from voltswarm.errors import RunError, pandapower_module
from voltswarm.plant.case import Case, Load
from voltswarm.plant.pandapower_io import Injections, lv_bus_name, to_pandapower
from voltswarm.plant.simulator import Plant
from voltswarm.timebase import VAR_PER_MVAR, W_PER_MW

VM_TOL_PCT = 0.1
VA_TOL_DEG = 0.1
REF_TOL_PCT = 0.1  # against a published steady state: each IIDG's P, Q and v_od


@dataclass(frozen=True)
class Reference:
    """A published steady state of a case, per IIDG in the case's order: active and reactive power (W, var) and
    the d-axis output voltage v_od (V); `bus_resistor_ohm` the virtual resistor from every bus to ground that the
    reference's model has and the case leaves out (0: none)."""

    source: str
    p_w: tuple[float, ...]
    q_var: tuple[float, ...]
    v_od: tuple[float, ...]
    bus_resistor_ohm: float = 0.0


REFERENCES = {
    "pogaku-4dg": Reference(
        "ORNL GridKit's MATLAB solution of Pogaku's microgrid (dynamic RL lines and loads, t = 1 s)",
        p_w=(22975.43, 22975.80, 17277.76, 17277.24), q_var=(12753.12, 8742.03, 16493.65, 9182.39),
        v_od=(363.4209, 368.6354, 355.2597, 366.2262), bus_resistor_ohm=10e3),
}


@dataclass(frozen=True)
class RefRow:
    """The largest relative error (%) of P, Q and v_od over the IIDGs, as the case is (`with_resistors` False) or
    with the reference's bus resistors added as loads."""

    with_resistors: bool
    p_pct: float
    q_pct: float
    v_od_pct: float


def against_reference(case: Case, ref: Reference) -> tuple[RefRow, ...]:
    """Each IIDG's P, Q and v_od at the case's initial steady state against `ref`: as the case is, and, if the
    reference has bus resistors, with them added as constant-impedance loads at the buses' nominal voltage."""

    def row(c: Case, with_resistors: bool) -> RefRow:
        m = Plant(c).measure()
        err = [float(np.max(np.abs(np.asarray(got) / np.asarray(want) - 1.0))) * 100.0
               for got, want in ((m.p_w, ref.p_w), (m.q_var, ref.q_var), (m.v_od, ref.v_od))]
        return RefRow(with_resistors, *err)

    rows = [row(case, False)]
    if ref.bus_resistor_ohm > 0:
        extra = tuple(Load(f"reference resistor {b.name}", b.name, (b.vn_kv * 1e3) ** 2 / ref.bus_resistor_ohm / 1e6,
                           0.0) for b in case.buses)  # MW at the bus's nominal voltage
        rows.append(row(dataclasses.replace(case, loads=case.loads + extra), True))
    return tuple(rows)


@dataclass(frozen=True)
class BusRow:
    bus: str
    vm_plant_pu: float
    vm_pp_pu: float
    va_plant_deg: float
    va_pp_deg: float

    @property
    def vm_error_pct(self) -> float:
        return abs(self.vm_plant_pu - self.vm_pp_pu) / self.vm_pp_pu * 100.0

    @property
    def va_error_deg(self) -> float:
        return abs(self.va_plant_deg - self.va_pp_deg)


@dataclass(frozen=True)
class Report:
    case: str
    rows: tuple[BusRow, ...]
    drift: float
    p_slack_plant_mw: float
    p_slack_pp_mw: float
    notes: tuple[str, ...] = field(default=())
    reference: Reference | None = None
    ref_rows: tuple[RefRow, ...] = ()

    @property
    def max_vm_error_pct(self) -> float:
        return max(r.vm_error_pct for r in self.rows)

    @property
    def max_va_error_deg(self) -> float:
        return max(r.va_error_deg for r in self.rows)

    @property
    def passed(self) -> bool:
        return (self.max_vm_error_pct <= VM_TOL_PCT and self.max_va_error_deg <= VA_TOL_DEG
                and all(max(r.p_pct, r.q_pct, r.v_od_pct) <= REF_TOL_PCT for r in self.ref_rows))

    def to_json(self) -> dict[str, Any]:
        return {
            "case": self.case, "passed": self.passed, "max_vm_error_pct": self.max_vm_error_pct,
            "max_va_error_deg": self.max_va_error_deg, "vm_tol_pct": VM_TOL_PCT, "va_tol_deg": VA_TOL_DEG,
            "steady_drift": self.drift, "p_slack_plant_mw": self.p_slack_plant_mw,
            "p_slack_pandapower_mw": self.p_slack_pp_mw,
            "buses": [{"bus": r.bus, "vm_plant_pu": r.vm_plant_pu, "vm_pandapower_pu": r.vm_pp_pu,
                       "va_plant_deg": r.va_plant_deg, "va_pandapower_deg": r.va_pp_deg,
                       "vm_error_pct": r.vm_error_pct, "va_error_deg": r.va_error_deg} for r in self.rows],
            "reference": None if self.reference is None else {
                "source": self.reference.source, "tol_pct": REF_TOL_PCT,
                "rows": [dataclasses.asdict(r) for r in self.ref_rows]},
        }

    def table(self) -> str:
        lines = [f"case {self.case}: plant steady state vs pandapower Newton-Raphson",
                 f"{'bus':<18} {'|V| plant':>10} {'|V| pp':>10} {'err %':>8} {'θ plant °':>10} {'θ pp °':>10} {'err °':>8}"]
        for r in self.rows:
            lines.append(f"{r.bus:<18} {r.vm_plant_pu:>10.5f} {r.vm_pp_pu:>10.5f} {r.vm_error_pct:>8.5f} "
                         f"{r.va_plant_deg:>10.4f} {r.va_pp_deg:>10.4f} {r.va_error_deg:>8.5f}")
        verdict = "PASS" if self.passed else "FAIL"
        lines.append(f"max |ΔV| {self.max_vm_error_pct:.2e} % (tol {VM_TOL_PCT}), max |Δθ| "
                     f"{self.max_va_error_deg:.2e} ° (tol {VA_TOL_DEG}); slack P plant {self.p_slack_plant_mw:.6f} "
                     f"MW, pandapower {self.p_slack_pp_mw:.6f} MW")
        if self.reference is not None:
            lines.append(f"each IIDG's P, Q, v_od vs {self.reference.source}: largest error (tol {REF_TOL_PCT} %)")
            for e in self.ref_rows:
                what = (f"with its {self.reference.bus_resistor_ohm / 1e3:g} kΩ bus resistors added"
                        if e.with_resistors else "the case as it is")
                lines.append(f"  {what:<36} P {e.p_pct:.4f} %   Q {e.q_pct:.4f} %   v_od {e.v_od_pct:.5f} %")
        lines.append(verdict)
        return "\n".join(lines)


def validate(case: Case, settle_s: float = 1.0, dt: float = 1e-3) -> Report:
    """Run `case` to steady state, then compare every bus with pandapower's power flow (an extra: InputError if it
    is not installed)."""
    pp: Any = pandapower_module("voltswarm validate")

    plant = Plant(case)
    x0 = plant.x.copy()
    for _ in range(round(settle_s / dt)):
        m = plant.advance(dt)
    scale = np.maximum(np.abs(x0), 1.0)
    drift = float(np.max(np.abs(plant.x - x0) / scale))
    ref = plant.ref
    vo = plant.terminal_voltages()
    g_ref = case.iidgs[ref]
    inj = Injections(
        pq={g.name: (float(m.p_inst[k]) / W_PER_MW, float(m.q_inst[k]) / VAR_PER_MVAR) for k, g in enumerate(case.iidgs)
            if m.alive[k] and k != ref},
        slack=g_ref.name, slack_vm_pu=float(abs(vo[ref])) / g_ref.vn_v, slack_va_deg=float(np.degrees(np.angle(vo[ref]))),
        f_hz=float(m.omega[ref]) / (2.0 * np.pi),
    )
    net = to_pandapower(case, inj)
    try:
        pp.runpp(net, algorithm="nr", calculate_voltage_angles=True, tolerance_mva=1e-9 * case.s_base_mva,
                 max_iteration=50)
    except pp.LoadflowNotConverged as exc:
        raise RunError("pandapower", f"Newton-Raphson did not converge on the plant's operating point: {exc}") from None
    by_name = {str(n): i for i, n in net.bus.name.items()}
    rows = []
    for k, b in enumerate(case.buses):
        i = by_name[b.name]
        rows.append(BusRow(b.name, float(m.v_bus_pu[k]), float(net.res_bus.vm_pu[i]), float(m.v_bus_deg[k]),
                           float(net.res_bus.va_degree[i])))
    for k, g in enumerate(case.iidgs):
        i = by_name[lv_bus_name(g)]
        rows.append(BusRow(lv_bus_name(g), float(abs(vo[k])) / g.vn_v, float(net.res_bus.vm_pu[i]),
                           float(np.degrees(np.angle(vo[k]))), float(net.res_bus.va_degree[i])))
    published = REFERENCES.get(case.name)
    return Report(case=case.name, rows=tuple(rows), drift=drift, p_slack_plant_mw=float(m.p_inst[ref]) / W_PER_MW,
                  p_slack_pp_mw=float(net.res_ext_grid.p_mw.iloc[0]), reference=published,
                  ref_rows=() if published is None else against_reference(case, published))
