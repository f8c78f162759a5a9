"""Metric definitions of the run contract, checked on synthetic records with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from voltswarm.metrics import Record, compute, evaluate


def _grid(t, vp, share, in_cons=None, dq=None, rho=None, disturbance=0.5):
    n = share.shape[1]
    return Record(t=t, v_pilot=vp, x_ref=np.zeros_like(t), x1=share, x2=np.zeros_like(share),
                  rho=np.ones_like(share) if rho is None else rho, dq_mvar=share * 90 if dq is None else dq,
                  ids=tuple(str(k + 1) for k in range(n)),
                  in_consensus=np.ones(n, bool) if in_cons is None else in_cons, alive=np.ones(n, bool),
                  v_ref=1.0, band_pct=0.5, disturbance_t=disturbance, diverged=False)


def test_grid_metrics_by_hand():
    t = np.round(np.arange(0, 3.0001, 0.01), 10)
    vp = np.where(t < 0.5, 1.0, 0.97)
    vp = np.where(t >= 1.2, 1.0 + 0.004 * np.exp(-(t - 1.2)), vp)  # enters the ±0.5 % band at 1.2 s, stays
    share = np.tile([0.010, 0.011, 0.012], (t.size, 1))
    m = compute(_grid(t, vp, share))
    assert m["settling_s"] == pytest.approx(0.7, abs=1e-9)  # from the disturbance at 0.5 s
    tail = t >= 2.8
    assert m["v_pilot_error_pct"] == pytest.approx(abs(vp[tail].mean() - 1.0) * 100)
    assert m["sharing_spread_pct"] == pytest.approx((0.012 - 0.010) / 0.011 * 100)
    assert m["rho_max"] == 1.0 and not m["diverged"]


def test_never_settles_is_none():
    t = np.linspace(0, 2, 201)
    m = compute(_grid(t, np.full_like(t, 0.98), np.ones((t.size, 2))))
    assert m["settling_s"] is None
    assert m["v_pilot_error_pct"] == pytest.approx(2.0)


def test_spread_only_over_agents_in_consensus():
    t = np.linspace(0, 2, 201)
    share = np.tile([0.01, 0.01, 0.05], (t.size, 1))
    m = compute(_grid(t, np.ones_like(t), share, in_cons=np.array([True, True, False])))
    assert m["sharing_spread_pct"] == pytest.approx(0.0)


def test_double_integrator_overshoot_and_settling():
    t = np.linspace(0, 5, 501)
    ref = np.where(t >= 1.0, 2.0, 0.0)
    tau = np.clip(t - 1.0, 0, None)
    x = ref * (1 - np.exp(-3 * tau) * np.cos(4 * tau))  # a damped second-order step response
    rec = Record(t=t, v_pilot=None, x_ref=ref, x1=x[:, None].repeat(3, 1), x2=np.zeros((t.size, 3)),
                 rho=np.ones((t.size, 3)), dq_mvar=None, ids=("1", "2", "3"), in_consensus=np.ones(3, bool),
                 alive=np.ones(3, bool), v_ref=None, band_pct=0.5, disturbance_t=1.0, diverged=False)
    m = compute(rec)
    excess = (x - ref)[t >= 1.0] / 2.0 * 100
    assert m["overshoot_pct"] == pytest.approx(max(0.0, excess.max()))
    inside = np.abs(x - ref) <= 0.04
    last_out = t[(t >= 1.0) & ~inside].max()
    assert m["settling_s"] == pytest.approx(last_out + 0.01 - 1.0, abs=1e-9)
    assert m["final_error_pct"] == pytest.approx(abs(x[-1] - 2.0) / 2.0 * 100)


def test_expectations():
    t = np.linspace(0, 3, 301)
    vp = np.where(t < 1.0, 0.97, 1.001)
    dq = np.tile([1.0, 1.0, 0.2, 1.25], (t.size, 1))
    share = dq / np.array([90, 90, 90, 112.5])
    rec = _grid(t, vp, share, dq=dq, in_cons=np.array([True, True, False, True]))
    expect = (
        {"name": "band", "kind": "band", "after_s": 1.5, "tol_pct": 0.5},
        {"name": "band too early", "kind": "band", "after_s": 0.5, "tol_pct": 0.5},
        {"name": "ratio", "kind": "ratio", "a": "4", "b": "1", "value": 1.25, "tol_pct": 2.0},
        {"name": "spread", "kind": "spread", "agents": ["1", "2", "4"], "max": 1.0},
        {"name": "spread all", "kind": "spread", "agents": ["1", "2", "3", "4"], "max": 1.0},
        {"name": "out", "kind": "excluded", "agent": "3"},
        {"name": "in", "kind": "excluded", "agent": "1"},
        {"name": "metric", "kind": "metric", "metric": "v_pilot_error_pct", "min": -np.inf, "max": 0.2},
    )
    res = evaluate(expect, rec, compute(rec))
    assert [r["passed"] for r in res] == [True, False, True, True, False, True, False, True]
    assert res[2]["value"] == pytest.approx(1.25)
