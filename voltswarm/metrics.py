"""Metrics of a run and the scenario's expectations, computed from the recorded samples (pure).

Definitions (ARCHITECTURE.md, the `voltswarm run` contract):
- v_pilot_error_pct = |mean of v_pilot over the last 0.2 s − V_ref| / V_ref · 100
- settling_s: grid: time from the last disturbance (grid event or controller activation, whichever is
  later) until v_pilot stays inside ±band_pct of V_ref; double integrator: time from the last change of
  the reference until every agent's x1 stays within 2 % of the step; None if never
- sharing_spread_pct = (max − min) / |mean| · 100 of x1 = ΔQ/α (each averaged over the last 0.2 s) over
  the agents still in the consensus at the end
- rho_max: the largest ρ of any agent at any sample
- overshoot_pct, final_error_pct (double integrator): the largest excursion of x1 beyond the reference
  after the step, and the largest |x1 − x_ref| at the end, both in % of the step
Samples are the trace's rows, so times resolve to the trace period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
TAIL_S = 0.2


@dataclass(frozen=True)
class Record:
    """What the engine recorded, one row per trace sample. x1, x2, rho, dq: (S, N)."""

    t: F64
    v_pilot: F64 | None
    x_ref: F64  # (S,) x1 of the reference (leader's output on the grid)
    x1: F64
    x2: F64
    rho: F64
    dq_mvar: F64 | None
    ids: tuple[str, ...]
    in_consensus: NDArray[np.bool_]
    alive: NDArray[np.bool_]
    v_ref: float | None
    band_pct: float
    disturbance_t: float
    diverged: bool


def _tail(rec: Record) -> NDArray[np.bool_]:
    mask: NDArray[np.bool_] = rec.t >= rec.t[-1] - TAIL_S - 1e-9
    if not mask.any():
        mask[-1] = True
    return mask


def _settle_time(t: F64, inside: NDArray[np.bool_], t0: float) -> float | None:
    """First time ≥ t0 after which `inside` holds at every later sample, measured from t0."""
    after = t >= t0 - 1e-12
    if not after.any() or not inside[-1]:
        return None
    idx = np.flatnonzero(after)
    outside = idx[~inside[idx]]
    first = idx[0] if outside.size == 0 else outside[-1] + 1
    return float(max(0.0, t[first] - t0))


def _spread(xs: F64) -> float:
    """(max − min) / |mean| · 100; inf when the mean is 0."""
    mean = float(np.mean(xs))
    return float((xs.max() - xs.min()) / abs(mean) * 100.0) if mean != 0 else math.inf


def compute(rec: Record) -> dict[str, Any]:
    tail = _tail(rec)
    finite = bool(np.all(np.isfinite(rec.x1))) and not rec.diverged
    x1_end = np.nanmean(rec.x1[tail], axis=0) if rec.x1.size else np.zeros(0)
    cons = rec.in_consensus & rec.alive
    out: dict[str, Any] = {"v_ref_pu": rec.v_ref, "v_pilot_final_pu": None, "v_pilot_error_pct": None,
                           "settling_s": None, "sharing_spread_pct": None, "rho_max": None,
                           "overshoot_pct": None, "final_error_pct": None, "diverged": not finite}
    if rec.rho.size:
        out["rho_max"] = float(np.nanmax(np.where(np.isfinite(rec.rho), rec.rho, np.inf)))
    if cons.sum() >= 1 and finite:
        spread = _spread(x1_end[cons])
        out["sharing_spread_pct"] = spread if math.isfinite(spread) else None
    if rec.v_pilot is not None and rec.v_ref is not None:
        vp = rec.v_pilot
        out["v_pilot_final_pu"] = float(vp[-1])
        out["v_pilot_error_pct"] = float(abs(np.mean(vp[tail]) - rec.v_ref) / rec.v_ref * 100.0)
        inside = np.abs(vp - rec.v_ref) <= rec.band_pct / 100.0 * rec.v_ref
        out["settling_s"] = _settle_time(rec.t, inside, rec.disturbance_t)
    elif rec.v_pilot is None and finite:
        ref = rec.x_ref
        before = rec.t < rec.disturbance_t - 1e-12
        step = float(ref[-1] - (ref[before][-1] if before.any() else 0.0))
        if step != 0:
            err = rec.x1 - ref[:, None]
            inside = np.all(np.abs(err[:, cons if cons.any() else slice(None)]) <= 0.02 * abs(step), axis=1)
            out["settling_s"] = _settle_time(rec.t, inside, rec.disturbance_t)
            after = rec.t >= rec.disturbance_t - 1e-12
            excess = np.sign(step) * err[after][:, cons] if cons.any() else np.zeros((1, 1))
            out["overshoot_pct"] = float(max(0.0, np.max(excess)) / abs(step) * 100.0)
            out["final_error_pct"] = float(np.max(np.abs(err[-1][cons])) / abs(step) * 100.0) if cons.any() else None
    return out


def evaluate(expect: tuple[dict[str, Any], ...], rec: Record, metrics: dict[str, Any]) -> list[dict[str, Any]]:
    """Each expectation as {name, passed, value, limit}."""
    results = []
    tail = _tail(rec)
    idx = {a: k for k, a in enumerate(rec.ids)}
    for ex in expect:
        kind = ex["kind"]
        value: Any = None
        limit: Any = None
        passed = False
        if kind == "diverged":
            value, limit = metrics["diverged"], ex["expected"]
            passed = value == limit
        elif metrics["diverged"]:
            value, limit = "diverged", ex.get("max")
        elif kind == "band":
            assert rec.v_pilot is not None and rec.v_ref is not None
            after = rec.t >= ex["after_s"] - 1e-12
            value = float(np.max(np.abs(rec.v_pilot[after] - rec.v_ref)) / rec.v_ref * 100.0)
            limit = ex["tol_pct"]
            passed = value <= limit
        elif kind == "ratio":
            src = rec.dq_mvar if rec.dq_mvar is not None else rec.x1
            a, b = np.mean(src[tail][:, idx[ex["a"]]]), np.mean(src[tail][:, idx[ex["b"]]])
            value = float(a / b) if b != 0 else math.inf
            limit = [ex["value"] * (1 - ex["tol_pct"] / 100), ex["value"] * (1 + ex["tol_pct"] / 100)]
            passed = limit[0] <= value <= limit[1]
        elif kind == "spread":
            cols = [idx[a] for a in ex["agents"]] if ex["agents"] else list(np.flatnonzero(rec.in_consensus & rec.alive))
            value = _spread(np.mean(rec.x1[tail][:, cols], axis=0))
            limit = ex["max"]
            passed = value <= limit
        elif kind == "rho_bounded":
            value, limit = metrics["rho_max"], ex["max"]
            passed = value is not None and value <= limit
        elif kind == "excluded":
            k = idx[ex["agent"]]
            others = [j for j in np.flatnonzero(rec.in_consensus & rec.alive) if j != k]
            mine = float(np.mean(rec.x1[tail][:, k]))
            rest = float(np.mean(rec.x1[tail][:, others])) if others else math.nan
            value = {"in_consensus": bool(rec.in_consensus[k]), "x1": mine, "x1_consensus": rest}
            limit = "not in the consensus"
            passed = not bool(rec.in_consensus[k])
        elif kind == "metric":
            value = metrics[ex["metric"]]
            limit = [ex["min"] if math.isfinite(ex["min"]) else None, ex["max"] if math.isfinite(ex["max"]) else None]
            passed = value is not None and ex["min"] <= value <= ex["max"]
        results.append({"name": ex["name"], "kind": kind, "passed": bool(passed), "value": value, "limit": limit})
    return results
