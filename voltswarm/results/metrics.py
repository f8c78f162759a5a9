"""Metrics of a run and the scenario's expectations, accumulated sample by sample (pure, constant memory).

`MetricsAccumulator` takes the trace samples as the engine produces them and keeps only running
extremes, per-agent settling marks and the samples of the last 0.2 s, so a run of any duration costs
the same memory. The definitions are those of `voltswarm.results.summary.Metrics` (docs/reference/output.md).
Times are compared as control-step indices (`voltswarm.timebase`), never as floats.

Expectations of a run that did not complete (interrupted, crashed) are judged only where the part
that was recorded already decides them: a band left after its start, ρ above its bound, a divergence
that happened. Everything else is "not judged", never "failed".
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from voltswarm.results.summary import ExpectResult, Metrics, number

F64 = NDArray[np.float64]
TAIL_S = 0.2
DI_BAND_PCT = 2.0  # double integrator: settled within 2 % of the step


@dataclass(frozen=True)
class Expectation:
    """One `[[expect]]` of the scenario (docs/reference/scenario.md); k_after is after_s as a step."""

    name: str
    kind: str
    k_after: int = 0
    after_s: float = 0.0
    k_at: int = 0  # spread: judged on the tail before this step (0: the end)
    at_s: float = 0.0
    tol_pct: float = 0.5
    a: str = ""
    b: str = ""
    value: float = 1.0
    agents: tuple[str, ...] = ()
    agent: str = ""
    metric: str = ""
    min: float = -math.inf
    max: float = math.inf
    expected: bool = True


@dataclass(frozen=True)
class MetricSpec:
    """What the metrics need to know in advance. Double integrator: `step` is the reference's change at
    its last disturbance (x1_ref at the end − before), which sets the 2 % settling band."""

    ids: tuple[str, ...]
    grid: bool
    dt: float  # s
    v_ref_pu: float | None
    band_pct: float
    disturbance_s: float
    k_disturbance: int
    step: float = 0.0
    tail_steps: int = 200

    @property
    def settle_band_pct(self) -> float:
        """The settling band, %: band_pct of V_ref on the grid; 2 % of the step on the double integrator."""
        return self.band_pct if self.grid else DI_BAND_PCT


@dataclass(frozen=True)
class Sample:
    """One trace sample at step k (t = k·dt s). Per-agent arrays (N,); share is what the metrics call x1:
    the measured ΔQ/α on the grid, the state x1 on the double integrator. vt_pu: each agent's IIDG terminal
    voltage over its nominal voltage (grid; NaN on the double integrator)."""

    k: int
    t: float
    v_pilot_pu: float
    dq_ref: float
    x1: F64
    x2: F64
    rho: F64
    dq_mvar: F64
    vn_pu: F64
    vt_pu: F64
    share: F64
    links_up: NDArray[np.bool_]


class _Settle:
    """First time after which a condition held at every later sample (from the disturbance on)."""

    def __init__(self, n: int) -> None:
        self.since = np.full(n, np.nan)
        self.inside_last = np.zeros(n, dtype=bool)
        self.any = False

    def add(self, t: float, inside: NDArray[np.bool_]) -> None:
        self.since = np.where(inside, np.where(np.isnan(self.since), t, self.since), np.nan)
        self.inside_last = inside
        self.any = True

    def time(self, sel: NDArray[np.bool_], t0: float) -> float | None:
        if not self.any or not sel.any() or not self.inside_last[sel].all():
            return None
        return float(max(0.0, float(np.max(self.since[sel])) - t0))


@dataclass
class _Rejoin:
    """A rejoin expectation's agent: whether its controller was out, when it was back and when back in the
    consensus (s)."""

    out: bool = False
    back: float | None = None
    joined: float | None = None


class MetricsAccumulator:
    """Running metrics of one run (see the module docstring)."""

    def __init__(self, spec: MetricSpec, expect: Sequence[Expectation] = ()) -> None:
        n = len(spec.ids)
        self.spec = spec
        self.expect = tuple(expect)
        self.idx = {a: k for k, a in enumerate(spec.ids)}
        self.tail: deque[Sample] = deque(maxlen=max(2, spec.tail_steps + 2))
        self.last: Sample | None = None
        self.finite = True
        self.rho_max: float | None = None
        self.settle = _Settle(n if not spec.grid else 1)
        self.excess = np.full(n, -np.inf)
        self.side = 0.0  # grid: the sign of the pilot's first departure from the band after the disturbance
        self.pilot_excess = 0.0  # pu, beyond V_ref on the other side since
        self.band_max = [-math.inf] * len(self.expect)
        self.windows: dict[int, list[F64]] = {j: [] for j, ex in enumerate(self.expect) if ex.kind == "spread" and ex.k_at}
        self.rejoins = {j: _Rejoin() for j, ex in enumerate(self.expect) if ex.kind == "rejoin"}

    def on_sample(self, s: Sample) -> None:
        sp = self.spec
        self.tail.append(s)
        self.last = s
        # nan: an agent whose controller is not running (its process was killed); inf: a divergence
        self.finite = self.finite and not bool(np.any(np.isinf(s.share)))
        running = s.rho[~np.isnan(s.rho)]
        if running.size:
            r = float(np.max(running))
            self.rho_max = r if self.rho_max is None else max(self.rho_max, r)
        for j, state in self.rejoins.items():
            self._rejoin(state, self.expect[j], s)
        for j, rows in self.windows.items():
            if self.expect[j].k_at - sp.tail_steps <= s.k <= self.expect[j].k_at:
                rows.append(s.share)
        after = s.k >= sp.k_disturbance
        if sp.grid and sp.v_ref_pu is not None and not math.isnan(s.v_pilot_pu):  # nan: the plant's row was lost
            if after:
                d = s.v_pilot_pu - sp.v_ref_pu
                inside = abs(d) <= sp.band_pct / 100.0 * sp.v_ref_pu
                self.settle.add(s.t, np.array([inside]))
                if self.side:
                    self.pilot_excess = max(self.pilot_excess, -self.side * d)
                elif not inside and math.isfinite(d):
                    self.side = math.copysign(1.0, d)
            dev = abs(s.v_pilot_pu - sp.v_ref_pu) / sp.v_ref_pu * 100.0
            for j, ex in enumerate(self.expect):
                if ex.kind == "band" and s.k >= ex.k_after:
                    self.band_max[j] = max(self.band_max[j], dev)
        elif not sp.grid and sp.step != 0 and after:
            err = s.share - s.dq_ref
            self.settle.add(s.t, np.abs(err) <= DI_BAND_PCT / 100.0 * abs(sp.step))
            self.excess = np.fmax(self.excess, np.sign(sp.step) * err)

    def _rejoin(self, r: _Rejoin, ex: Expectation, s: Sample) -> None:
        out = np.isnan(s.x1)  # agents whose controller is not running (their process was killed)
        if out[self.idx[ex.agent]]:
            r.out, r.back, r.joined = True, None, None
        elif r.out and r.back is None:
            r.back = s.t
        if r.back is not None and r.joined is None and _spread(s.share[~out]) <= ex.tol_pct:
            r.joined = s.t

    # -- at the end -------------------------------------------------------------------------------

    def _tail(self) -> list[Sample]:
        assert self.last is not None
        k_end = self.last.k
        return [s for s in self.tail if s.k >= k_end - self.spec.tail_steps]

    def _tail_mean(self, what: str) -> F64:
        rows = np.array([getattr(s, what) for s in self._tail()])
        out: F64 = np.nanmean(rows, axis=0)
        return out

    def metrics(self, cons: NDArray[np.bool_], diverged: bool) -> Metrics:
        """The metrics, with `cons` the agents in the consensus and alive at the end."""
        sp = self.spec
        finite = self.finite and not diverged
        empty = Metrics(sp.v_ref_pu, None, None, None, None, self.rho_max, None, None, not finite, sp.settle_band_pct)
        if self.last is None:
            return empty
        spread = _spread(self._tail_mean("share")[cons]) if cons.sum() >= 1 and finite else None
        out: dict[str, float | None] = {"sharing_spread_pct": spread if spread is not None and math.isfinite(spread)
                                         else None}
        if sp.grid and sp.v_ref_pu is not None:
            vp = np.array([s.v_pilot_pu for s in self._tail()])
            out["v_pilot_final_pu"] = float(self.last.v_pilot_pu)
            out["v_pilot_error_pct"] = float(abs(np.mean(vp) - sp.v_ref_pu) / sp.v_ref_pu * 100.0)
            out["settling_s"] = self.settle.time(np.array([True]), sp.disturbance_s)
            out["overshoot_pct"] = self.pilot_excess / sp.v_ref_pu * 100.0
        elif not sp.grid and finite and sp.step != 0:
            sel = cons if cons.any() else np.ones_like(cons)
            out["settling_s"] = self.settle.time(sel, sp.disturbance_s)
            excess = float(np.max(self.excess[cons])) if cons.any() else 0.0
            out["overshoot_pct"] = max(0.0, excess) / abs(sp.step) * 100.0
            err = np.abs(self.last.share - self.last.dq_ref)
            out["final_error_pct"] = float(np.max(err[cons])) / abs(sp.step) * 100.0 if cons.any() else None
        return replace(empty, **out)  # type: ignore[arg-type]  # every key is a float | None field

    def judge(self, m: Metrics, in_consensus: NDArray[np.bool_], alive: NDArray[np.bool_], completed: bool
              ) -> tuple[ExpectResult, ...]:
        """Every expectation, judged on the metrics and the samples (see the module docstring)."""
        return tuple(self._judge(j, ex, m, in_consensus, alive, completed) for j, ex in enumerate(self.expect))

    def _judge(self, j: int, ex: Expectation, m: Metrics, in_cons: NDArray[np.bool_], alive: NDArray[np.bool_],
               completed: bool) -> ExpectResult:
        def res(passed: bool | None, value: object, limit: object, unit: str, text: str) -> ExpectResult:
            """passed None: the recorded part does not decide it (only possible when not completed)."""
            if completed or passed is False:
                return ExpectResult(ex.name, ex.kind, "passed" if passed else "failed", bool(passed), value, limit,
                                    unit, text)
            return ExpectResult(ex.name, ex.kind, "not judged", None, value, limit, unit,
                                text + " (not judged: the run stopped before the end)")

        if ex.kind == "diverged":
            said = "diverged" if m.diverged else "did not diverge"
            text = f"{said} (expected: {'a divergence' if ex.expected else 'none'})"
            decided = completed or m.diverged
            return res(m.diverged == ex.expected if decided else None, m.diverged, ex.expected, "", text)
        if m.diverged:
            return res(False, "diverged", ex.max if math.isfinite(ex.max) else None, "", "the run diverged")
        if self.last is None:
            return res(None, None, None, "", "nothing was recorded")
        if ex.kind == "band":
            v = self.band_max[j]
            if v == -math.inf:
                return res(None, None, ex.tol_pct, "%", f"no sample after {ex.after_s:g} s")
            text = (f"largest deviation from V_ref after {ex.after_s:g} s: {number(v, '%')} "
                    f"(limit ≤ {number(ex.tol_pct, '%')})")
            return res(v <= ex.tol_pct if completed or v > ex.tol_pct else None, v, ex.tol_pct, "%", text)
        if ex.kind == "rho_bounded":
            r = m.rho_max
            text = f"largest ρ: {number(r)} (limit ≤ {number(ex.max)})"
            bounded = r is not None and r <= ex.max
            return res(bounded if completed or not bounded else None, r, ex.max, "", text)
        def res_end(passed: bool | None, value: object, limit: object, unit: str, text: str) -> ExpectResult:
            return res(passed if completed else None, value, limit, unit, text)

        return self._judge_end(j, ex, m, in_cons, alive, res_end)

    def _judge_end(self, j: int, ex: Expectation, m: Metrics, in_cons: NDArray[np.bool_], alive: NDArray[np.bool_],
                   res: Callable[[bool | None, object, object, str, str], ExpectResult]) -> ExpectResult:
        """The expectations about the end state (tail means over the last 0.2 s)."""
        idx = self.idx
        cons = in_cons & alive
        if ex.kind == "ratio":
            src = self._tail_mean("dq_mvar" if self.spec.grid else "share")
            a, b = float(src[idx[ex.a]]), float(src[idx[ex.b]])
            v = a / b if b != 0 else math.inf
            lim = [ex.value * (1 - ex.tol_pct / 100), ex.value * (1 + ex.tol_pct / 100)]
            text = f"ΔQ_{ex.a}/ΔQ_{ex.b} = {number(v)} (limit {number(lim[0])} … {number(lim[1])})"
            return res(lim[0] <= v <= lim[1], v, lim, "", text)
        share = self._tail_mean("share")
        if ex.kind == "spread":
            cols = [idx[a] for a in ex.agents] if ex.agents else [int(i) for i in np.flatnonzero(cons)]
            when = ""
            if ex.k_at:
                rows = self.windows[j]
                if not rows:
                    return res(None, None, ex.max, "%", f"no sample before {ex.at_s:g} s")
                share, when = np.nanmean(np.array(rows), axis=0), f" at {ex.at_s:g} s"
            v = _spread(share[cols])
            text = f"ΔQ/α spread over {len(cols)} agents{when}: {number(v, '%')} (limit ≤ {number(ex.max, '%')})"
            return res(v <= ex.max, v, ex.max, "%", text)
        if ex.kind == "rejoin":
            back, joined = self.rejoins[j].back, self.rejoins[j].joined
            if back is None:
                return res(False, None, ex.max, "s", f"agent {ex.agent}'s controller was not restarted")
            took: float | None = joined - back if joined is not None else None
            text = (f"agent {ex.agent} within {number(ex.tol_pct, '%')} of the others "
                    + (f"{number(took, 's')} after its restarted controller's first step" if took is not None else
                       "never after its restart") + f" (limit ≤ {number(ex.max, 's')})")
            return res(took is not None and took <= ex.max, took, ex.max, "s", text)
        if ex.kind == "excluded":
            k = idx[ex.agent]
            others = [j for j in np.flatnonzero(cons) if j != k]
            rest = float(np.mean(share[others])) if others else math.nan
            inside = bool(in_cons[k])
            value = {"in_consensus": inside, "x1": float(share[k]), "x1_consensus": rest}
            text = (f"agent {ex.agent} {'is still in' if inside else 'is out of'} the consensus "
                    f"(its ΔQ/α {number(float(share[k]), 'pu')}, the consensus {number(rest, 'pu')})")
            return res(not inside, value, "not in the consensus", "pu", text)
        v = getattr(m, ex.metric)
        unit = Metrics.unit(ex.metric)
        lo, hi = (ex.min if math.isfinite(ex.min) else None), (ex.max if math.isfinite(ex.max) else None)
        bound = " and ".join(p for p in ((f"≥ {number(lo, unit)}" if lo is not None else ""),
                                         (f"≤ {number(hi, unit)}" if hi is not None else "")) if p)
        text = f"{ex.metric} = {number(v, unit) if v is not None else 'none'} (limit {bound})"
        return res(v is not None and ex.min <= v <= ex.max, v, [lo, hi], unit, text)


def _spread(xs: F64) -> float:
    """(max − min) / |mean| · 100; inf when the mean is 0 or there is nothing to compare."""
    if xs.size == 0:
        return math.inf
    mean = float(np.mean(xs))
    return float((xs.max() - xs.min()) / abs(mean) * 100.0) if mean != 0 else math.inf
