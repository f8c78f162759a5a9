"""Metric definitions of the run contract, checked on synthetic samples with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from voltswarm.results.metrics import Expectation, MetricsAccumulator, MetricSpec, Sample

DT = 0.01  # the synthetic samples are one per step


def _feed(t, vp, share, *, grid=True, dq=None, ref=None, rho=None, disturbance=0.5, step=0.0, expect=()):
    n = share.shape[1]
    spec = MetricSpec(ids=tuple(str(k + 1) for k in range(n)), grid=grid, dt=DT, v_ref_pu=1.0 if grid else None,
                      band_pct=0.5, disturbance_s=disturbance, k_disturbance=round(disturbance / DT), step=step,
                      tail_steps=20)
    acc = MetricsAccumulator(spec, expect)
    nan = np.full(n, np.nan)
    for r, tr in enumerate(t):
        acc.on_sample(Sample(round(tr / DT), float(tr), float(vp[r]) if vp is not None else np.nan,
                             float(ref[r]) if ref is not None else 0.0, share[r], nan,
                             np.ones(n) if rho is None else rho[r], share[r] * 90 if dq is None else dq[r], nan,
                             nan, share[r], np.ones(0, bool)))
    return acc


def _metrics(acc, in_cons=None):
    n = len(acc.spec.ids)
    return acc.metrics(np.ones(n, bool) if in_cons is None else in_cons, diverged=False)


def _t(t_end):
    return np.round(np.arange(0, t_end + DT / 2, DT), 10)


def test_grid_metrics_by_hand():
    t = _t(3.0)
    vp = np.where(t < 0.5, 1.0, 0.97)
    vp = np.where(t >= 1.2, 1.0 + 0.004 * np.exp(-(t - 1.2)), vp)  # enters the ±0.5 % band at 1.2 s, stays
    share = np.tile([0.010, 0.011, 0.012], (t.size, 1))
    m = _metrics(_feed(t, vp, share))
    assert m.settling_s == pytest.approx(0.7, abs=1e-9)  # from the disturbance at 0.5 s
    tail = t >= 2.8 - 1e-9
    assert m.v_pilot_error_pct == pytest.approx(abs(vp[tail].mean() - 1.0) * 100)
    assert m.sharing_spread_pct == pytest.approx((0.012 - 0.010) / 0.011 * 100)
    assert m.rho_max == 1.0 and not m.diverged


def test_grid_overshoot_is_the_excursion_past_v_ref_after_the_first_departure_from_the_band():
    t = _t(3.0)
    vp = np.where(t < 0.5, 1.0, 0.97)  # the load step takes the pilot below the band
    vp = np.where(t >= 1.0, 1.0 + 0.006 * np.exp(-(t - 1.0)), vp)  # the control takes it 0.6 % past V_ref
    ones = np.ones((t.size, 2))
    m = _metrics(_feed(t, vp, ones))
    assert m.overshoot_pct == pytest.approx(0.6, rel=1e-9) and m.band_pct == 0.5
    assert _metrics(_feed(t, 2.0 - vp, ones)).overshoot_pct == pytest.approx(0.6, rel=1e-9)  # a rise, then a dip
    assert _metrics(_feed(t, np.where(t < 1, 0.97, 0.999), ones)).overshoot_pct == 0.0  # back without crossing
    assert _metrics(_feed(t, np.full_like(t, 1.004), ones)).overshoot_pct == 0.0  # never left the band


def test_never_settles_is_none():
    t = _t(2.0)
    m = _metrics(_feed(t, np.full_like(t, 0.98), np.ones((t.size, 2))))
    assert m.settling_s is None
    assert m.v_pilot_error_pct == pytest.approx(2.0)


def test_spread_only_over_agents_in_consensus():
    t = _t(2.0)
    share = np.tile([0.01, 0.01, 0.05], (t.size, 1))
    m = _metrics(_feed(t, np.ones_like(t), share), in_cons=np.array([True, True, False]))
    assert m.sharing_spread_pct == pytest.approx(0.0)


def test_rho_max_is_the_largest_of_running_controllers_and_infinite_if_one_diverged():
    t = _t(1.0)
    rho = np.tile([1.0, 2.0], (t.size, 1))
    rho[50, 1] = 7.5
    assert _metrics(_feed(t, np.ones_like(t), np.ones((t.size, 2)), rho=rho)).rho_max == 7.5
    rho[40:70, 1] = np.nan  # agent 2's process was killed then: no ρ, not a divergence
    assert _metrics(_feed(t, np.ones_like(t), np.ones((t.size, 2)), rho=rho)).rho_max == 2.0
    rho[60, 0] = np.inf
    assert _metrics(_feed(t, np.ones_like(t), np.ones((t.size, 2)), rho=rho)).rho_max == np.inf


def test_double_integrator_overshoot_and_settling():
    t = _t(5.0)
    ref = np.where(t >= 1.0, 2.0, 0.0)
    tau = np.clip(t - 1.0, 0, None)
    x = ref * (1 - np.exp(-3 * tau) * np.cos(4 * tau))  # a damped second-order step response
    acc = _feed(t, None, x[:, None].repeat(3, 1), grid=False, ref=ref, disturbance=1.0, step=2.0)
    m = _metrics(acc)
    excess = (x - ref)[t >= 1.0] / 2.0 * 100
    assert m.overshoot_pct == pytest.approx(max(0.0, excess.max()))
    inside = np.abs(x - ref) <= 0.04
    last_out = t[(t >= 1.0) & ~inside].max()
    assert m.settling_s == pytest.approx(last_out + DT - 1.0, abs=1e-9)
    assert m.final_error_pct == pytest.approx(abs(x[-1] - 2.0) / 2.0 * 100)


def test_expectations():
    t = _t(3.0)
    vp = np.where(t < 1.0, 0.97, 1.001)
    dq = np.tile([1.0, 1.0, 0.2, 1.25], (t.size, 1))
    share = dq / np.array([90, 90, 90, 112.5])
    expect = (
        Expectation("band", "band", k_after=150, after_s=1.5, tol_pct=0.5),
        Expectation("band too early", "band", k_after=50, after_s=0.5, tol_pct=0.5),
        Expectation("ratio", "ratio", a="4", b="1", value=1.25, tol_pct=2.0),
        Expectation("spread", "spread", agents=("1", "2", "4"), max=1.0),
        Expectation("spread all", "spread", agents=("1", "2", "3", "4"), max=1.0),
        Expectation("out", "excluded", agent="3"),
        Expectation("in", "excluded", agent="1"),
        Expectation("metric", "metric", metric="v_pilot_error_pct", max=0.2),
    )
    acc = _feed(t, vp, share, dq=dq, expect=expect)
    in_cons = np.array([True, True, False, True])
    res = acc.judge(_metrics(acc, in_cons), in_cons, np.ones(4, bool), completed=True)
    assert [r.passed for r in res] == [True, False, True, True, False, True, False, True]
    assert res[2].value == pytest.approx(1.25)
    assert res[0].text == "largest deviation from V_ref after 1.5 s: 0.1 % (limit ≤ 0.5 %)"


def test_a_run_that_stopped_early_is_judged_only_where_the_record_decides():
    """Interrupted before the end: a band already left fails, everything still open is 'not judged'."""
    t = _t(1.2)
    vp = np.where(t < 1.0, 0.97, 1.001)
    expect = (
        Expectation("left the band after 0.5 s", "band", k_after=50, after_s=0.5, tol_pct=0.5),
        Expectation("inside after 1.1 s so far", "band", k_after=110, after_s=1.1, tol_pct=0.5),
        Expectation("spread", "spread", max=1.0),
        Expectation("does not diverge", "diverged", expected=False),
    )
    acc = _feed(t, vp, np.ones((t.size, 2)), expect=expect)
    res = acc.judge(_metrics(acc), np.ones(2, bool), np.ones(2, bool), completed=False)
    assert [r.status for r in res] == ["failed", "not judged", "not judged", "not judged"]
    assert [r.passed for r in res] == [False, None, None, None]
    assert "not judged" in res[1].text
