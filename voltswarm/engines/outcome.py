"""A run's trace samples and summary from what an engine observed: one way for every engine.

An engine knows, at a trace step k, every agent's state (x, ρ), the V_n it commands and the x1_ref it
used, the plant's filtered Q, terminal voltages and pilot voltage (grid), and the link states; at the end, the step it
reached, why it stopped and the link layers' counters. `sample` and `finish` turn these into the
`Sample`s the sinks get and the `Summary`, with the same arithmetic whichever engine calls them, so
the in-process engine and the swarm write the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from voltswarm import lawplugins
from voltswarm.results.metrics import MetricsAccumulator, Sample
from voltswarm.results.summary import AgentSummary, CommSummary, Metrics, Summary
from voltswarm.scenario.plan import RunPlan
from voltswarm.scenario.timeline import timeline
from voltswarm.timebase import VAR_PER_MVAR
from voltswarm.topology.graphs import Graph

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class GridRefs:
    """What turns the plant's measurements into trace columns: each agent's IIDG column, Q at step 0
    (var), α (var per pu) and nominal V_n (V)."""

    cols: NDArray[np.int64]
    q0: F64
    alpha: F64
    vn_nom: F64

    @staticmethod
    def of(plan: RunPlan, q_var_at_0: F64) -> GridRefs:
        cols = np.array([a.column for a in plan.agents], dtype=np.int64)
        trackers = [a.controller.tracker for a in plan.agents]
        assert all(t is not None for t in trackers)
        return GridRefs(cols, np.asarray(q_var_at_0, dtype=np.float64)[cols].copy(),
                        np.array([t.alpha for t in trackers if t]), np.array([t.v_nom for t in trackers if t]))


def head(plan: RunPlan, engine: str, clock: str) -> Summary:
    """The summary before the first step: what is planned, nothing measured yet."""
    empty = Metrics(plan.metrics.v_ref_pu, None, None, None, None, None, None, None, False,
                    plan.metrics.settle_band_pct)
    return Summary(scenario=plan.scenario, source=plan.source, engine=engine, clock=clock, seed=plan.seed,
                   law=lawplugins.name_of(type(plan.law)), control_period_s=plan.dt, sim_s=0.0,
                   planned_s=plan.planned_s, wall_s=0.0,
                   startup_s=0.0, completed=False, stop="running",
                   error=None, metrics=empty, agents={}, expect=(), comm=CommSummary(0, 0, 0, 0, {}), timing=None,
                   warnings=plan.warnings, events=tuple(timeline(plan)))


def sample(plan: RunPlan, k: int, x: F64, rho: F64, vn: F64, x1_ref: F64, up: NDArray[np.bool_],
           grid: GridRefs | None = None, q_var: F64 | None = None, v_pilot_pu: float = float("nan"),
           v_term_v: F64 | None = None) -> Sample:
    """Trace row k: agent arrays (N, 2) and (N,), the directed link states `up` (2E,) shown for the row,
    and on the grid the IIDGs' filtered Q (var) and terminal voltages (V), every IIDG of the case, and the
    pilot voltage (pu)."""
    n, e = x.shape[0], plan.links.n_edges
    lead = plan.leaders[0] if plan.leaders else None
    if grid is None and plan.reference is not None:  # the scenario's x_r, also under a law that does not track it
        dq_ref = plan.reference.at_step(max(k - 1, 0), plan.dt)  # what step k − 1 used, as x1_ref
    else:
        dq_ref = float(x1_ref[lead]) if lead is not None else 0.0
    links_up = up[:e] & up[e:]
    if grid is None:
        nan = np.full(n, np.nan)
        return Sample(k, k * plan.dt, np.nan, dq_ref, x[:, 0].copy(), x[:, 1].copy(), rho.copy(), nan, nan, nan,
                      x[:, 0].copy(), links_up)
    assert q_var is not None and v_term_v is not None
    dq = np.asarray(q_var, dtype=np.float64)[grid.cols] - grid.q0
    vt = np.asarray(v_term_v, dtype=np.float64)[grid.cols] / grid.vn_nom
    return Sample(k, k * plan.dt, v_pilot_pu, dq_ref, x[:, 0].copy(), x[:, 1].copy(), rho.copy(), dq / VAR_PER_MVAR,
                  vn / grid.vn_nom, vt, dq / grid.alpha, links_up)


def in_consensus(plan: RunPlan, up: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Agents connected to a leader through links up in both directions (`up`: every directed link)."""
    links, ids, e = plan.links, plan.ids, plan.links.n_edges
    g = Graph(ids, tuple((int(i), int(j)) for i, j in links.edges[up[:e] & up[e:]]))
    lead = {ids[i] for i in plan.leaders}
    members = {a for comp in g.components() if lead & set(comp) for a in comp}
    return np.array([a in members for a in ids], dtype=bool)


def finish(plan: RunPlan, start: Summary, acc: MetricsAccumulator, last: Sample | None, stop: str, error: str | None,
           k_done: int, wall_s: float, final: tuple[F64, F64] | None, in_cons: NDArray[np.bool_],
           alive: NDArray[np.bool_], comm: CommSummary, grid: GridRefs | None = None) -> Summary:
    """The summary of a run that reached step k_done; `final` = (x (N, 2), ρ (N,)) at the end, if known; `grid`
    gives each IIDG's Q(0)."""
    completed = stop in ("end", "diverged")
    metrics = acc.metrics(in_cons & alive, stop == "diverged")
    agents = {}
    if final is not None and last is not None:
        x, rho = final
        agents = {a: AgentSummary(float(rho[i]), float(x[i, 0]),
                                  float(last.dq_mvar[i]) if plan.grid is not None else None, bool(alive[i]),
                                  bool(in_cons[i]), float(grid.q0[i]) / VAR_PER_MVAR if grid is not None else None)
                  for i, a in enumerate(plan.ids)}
    return replace(start, sim_s=k_done * plan.dt, wall_s=wall_s, completed=completed, stop=stop, error=error,
                   metrics=metrics, agents=agents, expect=acc.judge(metrics, in_cons, alive, completed), comm=comm)
