"""The in-process engine: plant, agents and the channel model stepped in one process, deterministically.

It runs the same pure cores the processes will run (voltswarm.plant, voltswarm.agents, voltswarm.topology)
and is the reference the multi-process swarm engine must reproduce exactly in lockstep. One control
step k (t = k·dt) is, in this order:

1. the link schedule gives the up links at k; the channel publishes every agent's state x(k) (at the
   communication period), delivers what arrives at k, and gives each agent its neighbours' samples and
   weights a_ij(k);
2. leaders compute x_r: on the grid a PI on the pilot voltage measured at the end of step k − 1, on the
   double integrator the reference profile at t;
3. once the controller is active, every agent's law steps its state (the vectorized path);
4. grid only: each agent's tracker turns its x1 into V_n (saturation fed back to x), the plant holds the
   V_n set points for dt and returns the next measurements.

At activation each agent's reference model starts at its measured ΔQ/α (ΔQ from the pre-event
dispatch Q(0)), x2 = 0, and each leader's PI integral at its own x1: the switch-on is bumpless.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from voltswarm.agents.consensus import SwarmState, SwarmView, weight_sum
from voltswarm.agents.laws import DapiLaw, DroopOnly, FixedGainLaw, Law, PaperLaw, SafeguardedLaw
from voltswarm.agents.leader import LeaderPI, LeaderState
from voltswarm.agents.realization import TrackerConfig, TrackerState
from voltswarm.agents.riccati import gain_from_M
from voltswarm.comm import build_graph, build_schedule
from voltswarm.metrics import Record, compute, evaluate
from voltswarm.plant.case import Case, load_case
from voltswarm.plant.events import GridEvent, IidgTrip, LineSwitch, LoadStep
from voltswarm.plant.simulator import Plant
from voltswarm.scenario import Scenario
from voltswarm.scenario_checks import resolve_case_path
from voltswarm.topology.channel import ChannelConfig, ChannelPlan, LinkDelay, NetworkChannel
from voltswarm.topology.graphs import Graph
from voltswarm.topology.links import LinkIndex

F64 = NDArray[np.float64]
DIVERGED = 1e6  # |x| beyond this (pu) counts as divergence


def make_law(ctrl: dict[str, Any]) -> Law:
    """The controller section's law, with its parameters."""
    if ctrl["m"]:
        m = ctrl["m"]
        k = gain_from_M(np.array([[m[0], m[1]], [m[1], m[2]]]))
        gain = (float(k[0]), float(k[1]))
    else:
        gain = (float(ctrl["gain"][0]), float(ctrl["gain"][1]))
    law = ctrl["law"]
    if law == "paper":
        return PaperLaw(gain) if ctrl["rho0"] is None else PaperLaw(gain, rho0=ctrl["rho0"])
    if law == "safeguarded":
        safe = SafeguardedLaw(gain, rho_cap_c=ctrl["rho_cap_c"], deadzone=ctrl["deadzone"], damping=ctrl["damping"])
        return safe if ctrl["rho0"] is None else dataclasses.replace(safe, rho0=ctrl["rho0"])
    if law == "fixed":
        return FixedGainLaw(gain, k=ctrl["k_fixed"], normalize=ctrl["normalize"])
    if law == "dapi":
        return DapiLaw(k_a=ctrl["dapi_ka"], k_p=ctrl["dapi_kp"])
    return DroopOnly()


def grid_events(sc: Scenario) -> list[GridEvent]:
    out: list[GridEvent] = []
    for ev in sc.grid_events:
        kind, t = ev["kind"], ev["t_s"]
        if kind in ("load_step", "load_off"):
            out.append(LoadStep(t, ev["bus"], ev["s_mva"], ev["pf"], ev["lagging"], on=kind == "load_step"))
        elif kind in ("line_trip", "line_reclose"):
            out.append(LineSwitch(t, ev["line"], kind == "line_reclose"))
        else:
            out.append(IidgTrip(t, ev["iidg"]))
    return out


def channel_config(sc: Scenario) -> ChannelConfig:
    net = sc.network
    rnd = (net["delay_s"], net["delay_max_s"]) if net["delay_max_s"] > net["delay_s"] else None
    return ChannelConfig(
        delay_s=net["delay_s"], random_delay_s=rnd,
        link_delays=tuple(LinkDelay(d["link"][0], d["link"][1], d["delay_s"]) for d in sc.link_delays),
        loss_probability=net["loss"], comm_period_s=sc.controller["comm_period_s"],
        noise=net["weight_noise_pct"] / 100.0)


@dataclass
class RunResult:
    summary: dict[str, Any]
    trace: dict[str, Any]
    passed: bool


class _Grid:
    """The electrical side: the plant and one tracker per agent."""

    def __init__(self, sc: Scenario, base_dir: Path | None) -> None:
        case = load_case(resolve_case_path(sc.plant["case"], base_dir))
        iidgs = list(case.iidgs)
        self.col = [case.iidg_index(a.iidg) for a in sc.agents]
        for a, i in zip(sc.agents, self.col, strict=True):
            if a.droop_v_per_var is not None:
                iidgs[i] = dataclasses.replace(iidgs[i], nq_v_per_var=a.droop_v_per_var)
        self.case: Case = dataclasses.replace(case, iidgs=tuple(iidgs))
        self.plant = Plant(self.case, events=grid_events(sc))
        self.m = self.plant.measure()
        self.q0 = self.m.q_var.copy()
        g = [self.case.iidgs[i] for i in self.col]
        self.alpha = np.array([(gi.alpha_mvar if a.alpha_mvar is None else a.alpha_mvar) * 1e6
                               for a, gi in zip(sc.agents, g, strict=True)])
        tr, pct = sc.tracker, sc.tracker["vn_limit_pct"] / 100.0
        self.trackers = [TrackerConfig(alpha=float(al), n_q=gi.nq_v_per_var, x_c=gi.xc_ohm, v_nom=gi.vn_v,
                                       kp=tr["kp"], ki=tr["ki"], vn_min=gi.vn_v * (1 - pct), vn_max=gi.vn_v * (1 + pct))
                         for al, gi in zip(self.alpha, g, strict=True)]
        self.vn_nom = np.array([gi.vn_v for gi in g])
        self.states: list[TrackerState] = []
        self.vn = self.plant.u[self.col, 0].copy()

    def share(self) -> F64:
        """Measured ΔQ/α per agent (pu): ΔQ from the pre-event dispatch Q(0)."""
        out: F64 = (self.m.q_var[self.col] - self.q0[self.col]) / self.alpha
        return out

    def activate(self) -> None:
        self.states = [cfg.activate(float(self.q0[i]), float(self.m.v_term[i]), float(self.vn[k]))
                       for k, (cfg, i) in enumerate(zip(self.trackers, self.col, strict=True))]

    def realize(self, state: SwarmState, isolated: NDArray[np.bool_], hold_isolated: bool, dt: float) -> SwarmState:
        x = state.x.copy()
        changed = False
        for k, (cfg, i) in enumerate(zip(self.trackers, self.col, strict=True)):
            self.states[k], out = cfg.step(self.states[k], float(x[k, 0]), float(self.m.q_var[i]), dt,
                                           hold=bool(hold_isolated and isolated[k]))
            self.vn[k] = out.vn
            if out.x1_limit is not None:
                x[k] = (out.x1_limit, 0.0)
                changed = True
        if not changed:
            return state
        return SwarmState(x, state.rho, state.u)

    def step(self, dt: float) -> None:
        v = self.plant.u[:, 0].copy()
        v[self.col] = self.vn
        self.m = self.plant.advance(dt, v_n=v)


def run(sc: Scenario, base_dir: Path | None = None, progress: Callable[[float, float], None] | None = None
        ) -> RunResult:
    """Run a validated scenario in one process; returns the summary, the trace arrays and the verdict."""
    wall0 = time.perf_counter()
    meta, ctrl = sc.meta, sc.controller
    dt = ctrl["control_period_s"]
    n_steps = round(meta["duration_s"] / dt)
    every = max(1, round(meta["trace_period_s"] / dt))
    k_act = math.ceil(ctrl["activation_s"] / dt - 1e-9)
    ids = sc.agent_ids
    n = len(ids)
    graph = build_graph(sc)
    schedule = build_schedule(sc, graph, n_steps + 1)
    links = schedule.links
    cursor = schedule.cursor()
    channel = NetworkChannel(ChannelPlan.build(links, channel_config(sc), dt=dt, seed=meta["seed"]))
    law = make_law(ctrl)
    warnings = law.check(dt)
    iota = np.array([1.0 if a.leader else 0.0 for a in sc.agents])
    leaders = [int(i) for i in np.flatnonzero(iota > 0)]
    state = law.init_state(n)
    grid = _Grid(sc, base_dir) if sc.grid else None
    pi = LeaderPI(sc.leader["kp"], sc.leader["ki"], sc.leader["out_min"], sc.leader["out_max"])
    lead: dict[int, LeaderState] = {}
    x_ref = np.zeros((n, 2))
    hold = ctrl["isolated"] == "hold"

    rows = n_steps // every + 1
    rec_t = np.zeros(rows)
    rec = {key: np.full((rows, n), np.nan) for key in ("x1", "x2", "rho", "dq", "vn", "share")}
    rec_vp = np.full(rows, np.nan)
    rec_ref = np.zeros(rows)
    e = links.n_edges
    rec_links = np.ones((rows, e), dtype=bool)

    def record(r: int, t: float, up: NDArray[np.bool_]) -> None:
        rec_t[r] = t
        rec["x1"][r], rec["x2"][r], rec["rho"][r] = state.x[:, 0], state.x[:, 1], state.rho
        rec_ref[r] = x_ref[leaders[0], 0] if leaders else 0.0
        rec_links[r] = up[:e] & up[e:]
        if grid is not None:
            rec["dq"][r] = (grid.m.q_var[grid.col] - grid.q0[grid.col]) / 1e6
            rec["vn"][r] = grid.vn / grid.vn_nom
            rec["share"][r] = grid.share()
            rec_vp[r] = grid.m.v_pilot_pu
        else:
            rec["share"][r] = state.x[:, 0]

    up = cursor.advance(0)
    if sc.reference is not None:
        x_ref[:, 0] = sc.reference.at(0.0)
    record(0, 0.0, up)
    diverged = False
    k_done = r_last = 0
    last_progress = wall0
    interrupted = False
    try:
        for k in range(n_steps):
            t = k * dt
            up = cursor.advance(k)
            view = channel.advance(k, state.x, up)
            if sc.reference is not None:
                x_ref[:, 0] = sc.reference.at(t)
            if k >= k_act and law.secondary:
                if k == k_act and grid is not None:
                    x = state.x.copy()
                    x[:, 0], x[:, 1] = grid.share(), 0.0
                    state = SwarmState(x, state.rho, state.u)
                    grid.activate()
                if grid is not None:
                    for i in leaders:
                        ls = lead.get(i) or pi.init(float(state.x[i, 0]))
                        lead[i] = pi.step(ls, sc.leader["v_ref_pu"], grid.m.v_pilot_pu, dt)
                        x_ref[i] = (lead[i].x1_ref, 0.0)
                sv = SwarmView(n, links.receiver, view.samples, view.weights, iota, x_ref)
                state = law.step_all(state, sv, dt)
                if grid is not None:
                    isolated = weight_sum(sv) == 0.0
                    state = grid.realize(state, isolated, hold, dt)
            if grid is not None:
                grid.step(dt)
            k_done = k + 1
            if k_done % every == 0:
                r_last = k_done // every
                record(r_last, k_done * dt, up)
            if not np.all(np.isfinite(state.x)) or np.max(np.abs(state.x)) > DIVERGED:
                diverged = True
                if k_done % every:
                    r_last = min(r_last + 1, rows - 1)
                    record(r_last, k_done * dt, up)
                break
            if progress is not None and time.perf_counter() - last_progress > 0.5:
                last_progress = time.perf_counter()
                progress(k_done * dt, meta["duration_s"])
    except KeyboardInterrupt:
        interrupted = True
    used = r_last + 1
    sl = slice(0, used)
    final_up = cursor.advance(k_done) if k_done <= n_steps else up
    in_cons = _consensus(ids, links, final_up, leaders)
    alive = np.ones(n, dtype=bool) if grid is None else grid.m.alive[grid.col].copy()
    disturbance = ctrl["activation_s"] if law.secondary else 0.0
    if grid is not None:
        ev_times = [ev["t_s"] for ev in sc.grid_events if ev["t_s"] <= meta["duration_s"]]
        disturbance = max([disturbance, *ev_times])
    elif sc.reference is not None:
        r = sc.reference
        disturbance = r.t_s if r.kind == "step" else (r.times_s[-1] if r.times_s else 0.0)
    record_ = Record(
        t=rec_t[sl], v_pilot=rec_vp[sl] if grid is not None else None, x_ref=rec_ref[sl],
        x1=rec["share"][sl], x2=rec["x2"][sl], rho=rec["rho"][sl],
        dq_mvar=rec["dq"][sl] if grid is not None else None, ids=ids, in_consensus=in_cons, alive=alive,
        v_ref=sc.leader["v_ref_pu"] if grid is not None else None, band_pct=meta["band_pct"],
        disturbance_t=disturbance, diverged=diverged)
    metrics = compute(record_)
    results = evaluate(sc.expect, record_, metrics)
    comm = channel.counters()
    summary: dict[str, Any] = {
        "scenario": sc.name, "source": sc.source, "engine": "inprocess", "clock": "lockstep",
        "seed": meta["seed"], "sim_s": k_done * dt, "wall_s": time.perf_counter() - wall0,
        "completed": not interrupted, "law": ctrl["law"], "metrics": metrics,
        "agents": {a: {"rho_final": float(state.rho[k]), "x1_final": float(state.x[k, 0]),
                       "dq_final_mvar": float(rec["dq"][used - 1, k]) if grid is not None else None,
                       "alive": bool(alive[k]), "in_consensus": bool(in_cons[k])} for k, a in enumerate(ids)},
        "expect": results, "comm": comm.as_dict(), "warnings": warnings,
    }
    trace = {"ids": ids, "links": links.edge_ids(), "t": rec_t[sl], "v_pilot": rec_vp[sl] if grid is not None else None,
             "dq_ref": rec_ref[sl], "x1": rec["x1"][sl], "x2": rec["x2"][sl], "rho": rec["rho"][sl],
             "dq": rec["dq"][sl] if grid is not None else None, "vn": rec["vn"][sl] if grid is not None else None,
             "link_up": rec_links[sl]}
    passed = all(r["passed"] for r in results) and not interrupted
    if interrupted:
        print(f"interrupted at t = {k_done * dt:.3f} s; what was recorded is written", file=sys.stderr)
    return RunResult(summary=summary, trace=trace, passed=passed)


def _consensus(ids: tuple[str, ...], links: LinkIndex, up: NDArray[np.bool_], leaders: list[int]) -> NDArray[np.bool_]:
    """Agents connected to a leader through links up in both directions at the end."""
    e = links.n_edges
    g = Graph(ids, tuple((int(i), int(j)) for i, j in links.edges[up[:e] & up[e:]]))
    lead = {ids[i] for i in leaders}
    members = {a for comp in g.components() if lead & set(comp) for a in comp}
    return np.array([a in members for a in ids], dtype=bool)
