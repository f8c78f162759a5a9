"""A soak's windows: the run cut into windows of simulated time, each judged by the scenario's kinds of expectations
adapted to a long run with churn (a sink: it sees every trace sample as the recorder emits it).

What a window checks, on its judged samples (see `Judging.of` for where each limit comes from):

- band (grid): the pilot voltage within ±tol_pct of V_ref (the scenario's `band` expectation);
- settled (double integrator): every agent in the consensus within 2 % of the step of the reference (the
  scenario's `metric` expectation on settling_s or final_error_pct);
- spread: ΔQ/α (double integrator: x1) of the live agents in the consensus within the scenario's `spread`
  limit, sample by sample ((max − min)/|mean|);
- ratio: ΔQ_a/ΔQ_b within the scenario's `ratio` limits, whenever both agents are live and in the consensus;
- rejoin: every agent killed and restarted is within rejoin_tol_pct of the others (x1 spread over the
  consensus, as the scenario's `rejoin` expectation) at most rejoin_max_s after its restarted controller's first
  step; judged in the window where it is decided.

Which samples are judged: none before `judge_from_s` (the scenario's own story: its start, load step and own
faults, which `voltswarm run` judges); none within `grace_s` after a disturbance: a fault's kill, restart,
pause or resume, a link or agent outage going down or up, a grid event, a change of the reference, and a
restarted controller's first step (seen in the trace: the first row with a state after its restart).

Live agents: those whose controller runs (a killed agent's rows are empty until its restarted process sends
rows; a paused one is out over its pause). The consensus: the live agents connected to a live leader through
links up in both directions between live agents. Pure: reads the plan and the samples, writes nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from voltswarm.results.metrics import DI_BAND_PCT, Sample, _spread
from voltswarm.results.sinks import LatencyBatch, Timing, TimingBatch, TraceLayout
from voltswarm.results.summary import OVERLOADED_PCT, Summary
from voltswarm.scenario import faults as flt
from voltswarm.scenario.plan import RunPlan
from voltswarm.topology import schedule as sch


@dataclass(frozen=True)
class Ratio:
    name: str
    a: int
    b: int
    lo: float
    hi: float


@dataclass(frozen=True)
class Disturbance:
    t_s: float
    text: str


@dataclass(frozen=True)
class Judging:
    """What the windows judge and with which limits (None: not judged)."""

    window_s: float
    judge_from_s: float
    grace_s: float
    band_pct: float | None  # grid: pilot within ± this % of V_ref
    settle_pct: float | None  # double integrator: every agent in the consensus within this % of the step
    spread_max_pct: float | None
    ratios: tuple[Ratio, ...]
    rejoin_tol_pct: float
    rejoin_max_s: float
    v_ref_pu: float | None
    step: float
    disturbances: tuple[Disturbance, ...]  # known in advance, in time order

    @property
    def checks(self) -> list[str]:
        """The checks a window makes, in words."""
        out = []
        if self.band_pct is not None:
            out.append(f"band: pilot within ±{self.band_pct:g} % of V_ref = {self.v_ref_pu:g} pu")
        if self.settle_pct is not None:
            out.append(f"settled: every agent in the consensus within {self.settle_pct:g} % of the reference's step")
        if self.spread_max_pct is not None:
            out.append(f"spread: ΔQ/α of the live agents in the consensus within {self.spread_max_pct:g} %")
        out += [f"ratio {r.name} within [{r.lo:.4g}, {r.hi:.4g}] when both are in the consensus" for r in self.ratios]
        out.append(f"rejoin: a restarted agent within {self.rejoin_tol_pct:g} % of the others at most "
                   f"{self.rejoin_max_s:g} s after its restarted controller's first step")
        return out

    @staticmethod
    def of(plan: RunPlan, *, window_s: float, judge_from_s: float, grace_s: float, rejoin_tol_pct: float,
           rejoin_max_s: float) -> Judging:
        """The windows' judging of a plan: limits from the scenario's own expectations (the first of each kind)."""
        grid = plan.grid is not None
        band = settle = spread = None
        ratios = []
        idx = {a: i for i, a in enumerate(plan.ids)}
        for ex in plan.expect:
            if ex.kind == "band" and grid and band is None:
                band = ex.tol_pct
            elif ex.kind == "metric" and not grid and ex.metric in ("settling_s", "final_error_pct") and \
                    math.isfinite(ex.max) and plan.metrics.step != 0:
                settle = DI_BAND_PCT
            elif ex.kind == "spread" and (spread is None or (not ex.agents and not ex.k_at)):
                spread = ex.max  # the end-of-run spread over the consensus wins over one at a time or over some agents
            elif ex.kind == "ratio":
                tol = ex.tol_pct / 100.0
                ratios.append(Ratio(f"ΔQ_{ex.a}/ΔQ_{ex.b}", idx[ex.a], idx[ex.b], ex.value * (1 - tol),
                                    ex.value * (1 + tol)))
        return Judging(window_s, judge_from_s, grace_s, band, settle, spread, tuple(ratios), rejoin_tol_pct,
                       rejoin_max_s, plan.metrics.v_ref_pu, plan.metrics.step, disturbances(plan))

    @property
    def judges_anything(self) -> bool:
        return any(v is not None for v in (self.band_pct, self.settle_pct, self.spread_max_pct)) or bool(self.ratios)


def disturbances(plan: RunPlan) -> tuple[Disturbance, ...]:
    """Every planned disturbance of a run, in time order: faults, link and agent outages, grid events, the
    reference's changes. (A toggling link or random switching is the network's condition, not a disturbance.)"""
    dt = plan.dt
    out: list[Disturbance] = []
    for f in plan.faults:
        out.append(Disturbance(f.k * dt, f"{f.action} {f.target}"))
        if f.k_back is not None:
            out.append(Disturbance(f.k_back * dt, f"{'restart' if f.action == flt.KILL else 'resume'} {f.target}"))
    for ev in plan.link_events:
        if isinstance(ev, sch.LinkOutage):
            name = f"link {ev.link[0]}–{ev.link[1]}"
            out.append(Disturbance(ev.down_s, f"{name} down"))
            if ev.up_s is not None:
                out.append(Disturbance(ev.up_s, f"{name} up"))
        elif isinstance(ev, sch.AgentOutage):
            out.append(Disturbance(ev.down_s, f"agent {ev.agent}'s links down"))
            if ev.up_s is not None:
                out.append(Disturbance(ev.up_s, f"agent {ev.agent}'s links up"))
    for gev in plan.grid.events if plan.grid is not None else ():
        out.append(Disturbance(gev.t, f"grid event: {type(gev).__name__}"))
    ref = plan.reference
    if ref is not None and ref.kind == "step":
        out.append(Disturbance(ref.t_s, "the reference steps"))
    elif ref is not None:
        out += [Disturbance(t, "the reference's profile") for t in ref.times_s]
    return tuple(sorted(out, key=lambda d: d.t_s))


@dataclass
class Rejoin:
    """A killed and restarted agent: when its restarted controller's first step came and when it was back within
    the tolerance of the others (simulated s)."""

    agent: str
    killed_s: float
    restart_s: float
    first_step_s: float | None = None
    joined_s: float | None = None
    ok: bool | None = None  # None: not decided yet
    why: str = ""

    @property
    def first_step_after_restart_s(self) -> float | None:
        return None if self.first_step_s is None else self.first_step_s - self.restart_s

    @property
    def rejoin_s(self) -> float | None:
        return None if self.joined_s is None or self.first_step_s is None else self.joined_s - self.first_step_s

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "first_step_after_restart_s": self.first_step_after_restart_s,
                "rejoin_s": self.rejoin_s}


@dataclass
class Window:
    """One window [t0_s, t1_s) and what it saw."""

    index: int
    t0_s: float
    t1_s: float
    samples: int = 0
    judged: int = 0
    before_start: int = 0  # samples before judge_from_s
    in_grace: int = 0
    pilot_dev_max_pct: float | None = None
    pilot_dev_at_s: float | None = None
    settle_err_max_pct: float | None = None
    settle_err_at_s: float | None = None
    spread_max_pct: float | None = None
    spread_at_s: float | None = None
    consensus_min: int | None = None  # fewest agents in the consensus at a judged sample
    ratios: dict[str, list[float]] = field(default_factory=dict)  # name: [min, max]
    disturbances: list[dict[str, Any]] = field(default_factory=list)
    rejoins: list[dict[str, Any]] = field(default_factory=list)  # decided in this window
    steps: int = 0  # control steps the plant's timing batches of this window covered
    slots: int = 0
    deadline_misses: int = 0
    sp_latency_max_us: float | None = None
    failures: list[str] = field(default_factory=list)
    partial: bool = False  # the run stopped inside it

    @property
    def miss_pct(self) -> float | None:
        return 100.0 * self.deadline_misses / self.slots if self.slots else None

    @property
    def status(self) -> str:
        """fail, pass, or not judged: no sample judged, or overloaded (its expectations would judge set points that
        mostly came too late, whatever they say)."""
        if self.overloaded:
            return "not judged"
        if self.failures:
            return "fail"
        return "pass" if self.judged else "not judged"

    @property
    def overloaded(self) -> bool:
        """More than half of its deadlines missed: the machine did not run this window in real time."""
        return self.miss_pct is not None and self.miss_pct > OVERLOADED_PCT

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "status": self.status, "deadline_miss_pct": self.miss_pct,
                "overloaded": self.overloaded}


def n_windows(duration_s: float, window_s: float) -> int:
    """How many windows a run of duration_s has: the last holds the remainder, unless that is under 1 % of a window
    (then the window before holds it)."""
    return max(1, math.ceil(duration_s / window_s - 0.01))


def _max(cur: float | None, at: float | None, v: float, t: float) -> tuple[float, float | None]:
    return (v, t) if cur is None or v > cur else (cur, at)


class WindowJudge:
    """The windows of one soak (see the module docstring); a `Sink`. `on_window(w)` is called as each window
    closes (its rejoins and deadline misses may still grow: they are decided or reported later)."""

    def __init__(self, plan: RunPlan, judging: Judging, on_window: Callable[[Window], None] = lambda w: None) -> None:
        self.plan, self.j, self.on_window = plan, judging, on_window
        self.grid = plan.grid is not None
        self.ids = plan.ids
        n = len(self.ids)
        self.leaders = np.zeros(n, dtype=bool)
        self.leaders[list(plan.leaders)] = True
        self.edges = plan.links.edges
        self.pauses = [(plan.ids.index(a), f.k * plan.dt, (f.k_back or plan.n_steps) * plan.dt) for f in plan.faults
                       if f.action == flt.PAUSE and (a := flt.agent_of(f.target)) is not None]
        self.rejoins = [Rejoin(a, f.k * plan.dt, f.k_back * plan.dt) for f in plan.faults
                        if f.action == flt.KILL and f.k_back is not None and (a := flt.agent_of(f.target)) is not None]
        self.pending = list(self.rejoins)
        self.planned = list(judging.disturbances)
        self.last_disturbance = -math.inf
        self.windows: list[Window] = []
        self.n_windows = n_windows(plan.planned_s, judging.window_s)
        self.cur = self._window(0)
        self.sim_s = 0.0
        self.timing: dict[int, list[float]] = {}
        self.summary: Summary | None = None  # the run's summary, once it ended

    # -- the sink ------------------------------------------------------------------------------------

    def on_start(self, layout: TraceLayout, head: Summary) -> None:
        pass

    def on_timing(self, batch: Timing) -> None:
        if isinstance(batch, TimingBatch):
            w = min(int(batch.k_from * self.plan.dt // self.j.window_s), self.n_windows - 1)
            t = self.timing.setdefault(w, [0, 0, 0, -1.0])
            t[0] += batch.k_to - batch.k_from
            t[1] += batch.slots
            t[2] += batch.misses
            if batch.sp_max_us is not None:
                t[3] = max(t[3], batch.sp_max_us)
        elif isinstance(batch, LatencyBatch):
            pass

    def on_sample(self, s: Sample) -> None:
        t = s.t
        self.sim_s = t
        while t >= self.cur.t1_s - 1e-9 and self.cur.index < self.n_windows - 1:  # the last holds the run's end
            self._close(self.cur)
            self.cur = self._window(self.cur.index + 1)
        w = self.cur
        w.samples += 1
        while self.planned and self.planned[0].t_s <= t + 1e-9:
            d = self.planned.pop(0)
            self._disturbed(d)
        live = ~np.isnan(s.x1)
        for i, t0, t1 in self.pauses:
            if t0 <= t < t1:
                live[i] = False
        members = self._consensus(live, s.links_up)
        self._rejoins(s, live, members)
        if t < self.j.judge_from_s - 1e-9:
            w.before_start += 1
            return
        if t - self.last_disturbance < self.j.grace_s - 1e-9:
            w.in_grace += 1
            return
        if self.grid and math.isnan(s.v_pilot_pu):  # the plant's row was lost on the way (summary: lost_rows)
            return
        w.judged += 1
        self._judge(w, s, members)

    def on_end(self, summary: Summary) -> None:
        """The last window (partial if the run stopped inside it); rejoins not decided are decided now."""
        self.summary = summary
        w = self.cur
        last = w if w.samples or not self.windows else self.windows[-1]
        last.partial = not summary.completed or last.t1_s > summary.sim_s + 1e-9
        for r in list(self.pending):
            if r.ok is not None or r.restart_s > summary.sim_s + 1e-9:
                self.pending.remove(r)  # decided (and not back meanwhile), or planned after the run's end
            elif not summary.completed:  # the run stopped before it was decided: not judged
                r.why = "not decided: the run stopped first"
                self.pending.remove(r)
            else:
                self._decide(r, False, "never back: its restarted controller never ran" if r.first_step_s is None
                             else f"not within {self.j.rejoin_tol_pct:g} % of the others by the end of the run", last)
        if last is w:
            self._close(w)
        self._fill_timing()

    def _window(self, i: int) -> Window:
        w = self.j.window_s
        return Window(i, i * w, self.plan.planned_s if i == self.n_windows - 1 else (i + 1) * w)

    # -- judging ------------------------------------------------------------------------------------

    def _disturbed(self, d: Disturbance) -> None:
        self.last_disturbance = max(self.last_disturbance, d.t_s)
        self.cur.disturbances.append({"t_s": round(d.t_s, 9), "text": d.text})

    def _consensus(self, live: NDArray[np.bool_], links_up: NDArray[np.bool_]) -> NDArray[np.bool_]:
        n = live.size
        e = self.edges
        use = links_up & live[e[:, 0]] & live[e[:, 1]] if e.size else np.zeros(0, dtype=bool)
        g = coo_matrix((np.ones(int(use.sum())), (e[use, 0], e[use, 1])), shape=(n, n))
        _, labels = connected_components(g, directed=False)
        lead = set(labels[live & self.leaders].tolist())
        out: NDArray[np.bool_] = live & np.isin(labels, list(lead))
        return out

    def _rejoins(self, s: Sample, live: NDArray[np.bool_], members: NDArray[np.bool_]) -> None:
        t = s.t
        for r in list(self.pending):
            i = self.ids.index(r.agent)
            if t < r.restart_s - 1e-9:
                continue
            if r.first_step_s is None:
                if not live[i]:
                    continue
                r.first_step_s = t
                self._disturbed(Disturbance(t, f"agent-{r.agent}'s restarted controller's first step"))
            if members[i] and _spread(s.share[members]) <= self.j.rejoin_tol_pct:
                r.joined_s = t
                ok = t - r.first_step_s <= self.j.rejoin_max_s + 1e-9
                self._decide(r, ok, "" if ok else f"within {self.j.rejoin_tol_pct:g} % of the others only "
                             f"{t - r.first_step_s:.3g} s after its restarted controller's first step", self.cur)
            elif t - r.first_step_s > self.j.rejoin_max_s + 1e-9 and r.ok is None and not members[i]:
                r.why = "not judged: out of the consensus then (no link up to a leader's component)"
                self.pending.remove(r)  # the scenario's network cut it off: there was nothing to rejoin
            elif t - r.first_step_s > self.j.rejoin_max_s + 1e-9 and r.ok is None:
                self._decide(r, False, f"not within {self.j.rejoin_tol_pct:g} % of the others "
                             f"{self.j.rejoin_max_s:g} s after its restarted controller's first step", self.cur,
                             keep=True)

    def _decide(self, r: Rejoin, ok: bool, why: str, w: Window, keep: bool = False) -> None:
        """A rejoin decided in window w; keep: a failed one is still watched (for when it did come back)."""
        if r.ok is None:
            r.ok, r.why = ok, why
            w.rejoins.append({"agent": r.agent, "restart_s": r.restart_s})
            if not ok:
                w.failures.append(f"agent {r.agent} restarted at {r.restart_s:g} s: {why}")
        if not keep and r in self.pending:
            self.pending.remove(r)

    def _judge(self, w: Window, s: Sample, members: NDArray[np.bool_]) -> None:
        j, t = self.j, s.t
        n_cons = int(members.sum())
        w.consensus_min = n_cons if w.consensus_min is None else min(w.consensus_min, n_cons)
        if j.band_pct is not None and j.v_ref_pu is not None:
            dev = abs(s.v_pilot_pu - j.v_ref_pu) / j.v_ref_pu * 100.0
            if not math.isfinite(dev):
                dev = math.inf
            before = w.pilot_dev_max_pct
            w.pilot_dev_max_pct, w.pilot_dev_at_s = _max(w.pilot_dev_max_pct, w.pilot_dev_at_s, dev, t)
            if dev > j.band_pct and (before is None or before <= j.band_pct):
                w.failures.append(f"pilot voltage {dev:.3g} % off V_ref at {t:.3f} s (limit ±{j.band_pct:g} %)")
        if j.settle_pct is not None and n_cons:
            err = float(np.max(np.abs(s.share[members] - s.dq_ref))) / abs(j.step) * 100.0
            before = w.settle_err_max_pct
            w.settle_err_max_pct, w.settle_err_at_s = _max(w.settle_err_max_pct, w.settle_err_at_s, err, t)
            if err > j.settle_pct and (before is None or before <= j.settle_pct):
                w.failures.append(f"an agent {err:.3g} % of the step off the reference at {t:.3f} s "
                                  f"(limit {j.settle_pct:g} %)")
        if j.spread_max_pct is not None and n_cons >= 2:
            sp = _spread(s.share[members])
            before = w.spread_max_pct
            w.spread_max_pct, w.spread_at_s = _max(w.spread_max_pct, w.spread_at_s, sp, t)
            if sp > j.spread_max_pct and (before is None or before <= j.spread_max_pct):
                w.failures.append(f"ΔQ/α spread {sp:.3g} % over the {n_cons} agents in the consensus at {t:.3f} s "
                                  f"(limit {j.spread_max_pct:g} %)")
        src = s.dq_mvar if self.grid else s.share
        for r in j.ratios:
            if not (members[r.a] and members[r.b]):
                continue
            v = float(src[r.a] / src[r.b]) if src[r.b] != 0 else math.inf
            lo_hi = w.ratios.setdefault(r.name, [v, v])
            if not r.lo <= v <= r.hi and lo_hi[0] >= r.lo and lo_hi[1] <= r.hi:
                w.failures.append(f"{r.name} = {v:.4g} at {t:.3f} s (limit {r.lo:.4g} … {r.hi:.4g})")
            lo_hi[0], lo_hi[1] = min(lo_hi[0], v), max(lo_hi[1], v)

    def _close(self, w: Window) -> None:
        self._fill_timing(w)
        self.windows.append(w)
        self.on_window(w)

    def _fill_timing(self, only: Window | None = None) -> None:
        for w in [only] if only is not None else self.windows:
            t = self.timing.get(w.index)
            if t is not None:
                w.steps, w.slots, w.deadline_misses = int(t[0]), int(t[1]), int(t[2])
                w.sp_latency_max_us = t[3] if t[3] >= 0 else None



def rejoin_summary(rejoins: Sequence[Rejoin]) -> dict[str, Any]:
    """The largest rejoin time and first-step delay over the kills (s), and how many were back in time."""
    took = [r.rejoin_s for r in rejoins if r.rejoin_s is not None]
    first = [r.first_step_after_restart_s for r in rejoins if r.first_step_after_restart_s is not None]
    return {"kills": len(rejoins), "back_in_time": sum(1 for r in rejoins if r.ok),
            "rejoin_max_s": max(took) if took else None, "rejoin_median_s": float(np.median(took)) if took else None,
            "first_step_after_restart_max_s": max(first) if first else None,
            "first_step_after_restart_median_s": float(np.median(first)) if first else None}
