"""The realization x1 -> V_n against a small inverter-and-grid model: tracking, limits, saturation
feedback, hold when isolated and bumpless re-entry."""

import numpy as np
import pytest

from voltswarm.agents.realization import TrackerConfig, apply_limit

# a 4.3 MVA, 630 V inverter (the paper's units): droop 7e-6 V/var, coupling 5.5 mΩ, grid behind 3 mΩ
V, X_C, X_G, N_Q, OMEGA_C, V_B0 = 630.0, 0.0055, 0.003, 7e-6, 31.4, 600.0
ALPHA = 4.3e6  # var per pu of x1
DT = 1e-3


def q_unfiltered(vn, q):
    """Q̃ = V·(E − V_b)/X_c with droop E = V_n − n_q·Q and the grid bus V_b = V_b0 + X_g·Q̃/V."""
    return (V / X_C) * (vn - N_Q * q - V_B0) / (1.0 + X_G / X_C)


class Inverter:
    """Filtered reactive power Q̇ = ω_c (Q̃ − Q), integrated with 10 Euler substeps per control step."""

    def __init__(self, vn):
        a = (V / X_C) / (1.0 + X_G / X_C)
        self.q = a * (vn - V_B0) / (1.0 + a * N_Q)  # equilibrium

    def advance(self, vn):
        for _ in range(10):
            self.q += DT / 10 * OMEGA_C * (q_unfiltered(vn, self.q) - self.q)
        return self.q


def run(cfg, x1_of_k, steps, hold_of_k=lambda k: False):
    """Rows (V_n, delivered ΔQ/α, saturated, x1_limit, integrator) per step, and the last output."""
    plant = Inverter(630.0)
    state = cfg.activate(plant.q, V, 630.0)
    q0 = plant.q
    rows = []
    for k in range(steps):
        state, out = cfg.step(state, x1_of_k(k), plant.q, DT, hold=hold_of_k(k))
        plant.advance(out.vn)
        rows.append((out.vn, (plant.q - q0) / ALPHA, out.saturated, out.x1_limit, state.integral))
    return rows, out


def test_sensitivity_estimate_is_the_documented_formula_and_over_estimates_this_grid():
    cfg = TrackerConfig(alpha=ALPHA, n_q=N_Q, x_c=X_C, v_nom=V)
    k_hat = cfg.sensitivity(V)
    assert k_hat == pytest.approx(1.0 / (N_Q + X_C / V), rel=1e-15)
    a = (V / X_C) / (1.0 + X_G / X_C)
    true = a / (1.0 + a * N_Q)  # steady-state dQ/dV_n of the model above
    assert true < k_hat < 1.0 / N_Q
    assert TrackerConfig(alpha=ALPHA, n_q=N_Q, x_c=X_C, v_nom=V, k_v_hat=5e4).sensitivity(V) == 5e4


def test_tracks_a_ramp_within_one_percent():
    cfg = TrackerConfig(alpha=ALPHA, n_q=N_Q, x_c=X_C, v_nom=V)
    rows, _ = run(cfg, lambda k: 0.2 * min(1.0, k / 300), 1500)
    dq = np.array([r[1] for r in rows])
    assert np.all(np.array([r[2] for r in rows]) == 0)
    assert dq[-1] == pytest.approx(0.2, rel=1e-3)
    assert np.all(np.abs(dq[600:] - 0.2) < 0.002)  # within 1 % from 0.3 s after the ramp ended


@pytest.mark.parametrize("target, side", [(0.9, 1), (-0.9, -1)])
def test_v_n_stays_within_limits_and_saturation_is_flagged_and_fed_back(target, side):
    cfg = TrackerConfig(alpha=ALPHA, n_q=N_Q, x_c=X_C, v_nom=V)  # V_n in [567, 693] V
    lo, hi = cfg.vn_limits
    assert (lo, hi) == pytest.approx((0.9 * V, 1.1 * V))
    rows, out = run(cfg, lambda k: target * min(1.0, k / 300), 2000)
    vn = np.array([r[0] for r in rows])
    assert np.all((lo <= vn) & (vn <= hi))
    last = rows[-1]
    assert last[2] == side and last[0] == (hi if side > 0 else lo)
    # the reported realizable x1 is what the inverter actually delivers once settled
    assert last[3] == pytest.approx(last[1], abs=1e-4)
    assert abs(last[3]) < abs(target)
    assert apply_limit(target, 0.3, out) == (out.x1_limit, 0.0)
    unsaturated = run(cfg, lambda k: 0.1, 10)[1]
    assert apply_limit(0.1, 0.3, unsaturated) == (0.1, 0.3)


def test_anti_windup_never_winds_the_integrator_further_out_while_saturated():
    cfg = TrackerConfig(alpha=ALPHA, n_q=N_Q, x_c=X_C, v_nom=V)
    rows, _ = run(cfg, lambda k: 0.9, 3000)
    integrals = np.array([r[4] for r in rows])
    at_limit = np.array([r[2] for r in rows]) == 1
    assert at_limit[100:].all()
    assert np.all(np.diff(integrals)[at_limit[1:]] <= 0.0)  # Q still lags (e_Q > 0), I stays put


def test_q_limit_binds_before_the_voltage_limit():
    cfg = TrackerConfig(alpha=ALPHA, n_q=N_Q, x_c=X_C, v_nom=V, q_max=2.0e6)
    plant = Inverter(630.0)
    state = cfg.activate(plant.q, V, 630.0)
    state, out = cfg.step(state, 0.5, plant.q, DT)
    assert out.saturated == 1 and out.q_ref == 2.0e6
    assert out.x1_limit == pytest.approx((2.0e6 - plant.q) / ALPHA, rel=1e-12)


def test_hold_keeps_v_n_and_re_entry_is_bumpless():
    cfg = TrackerConfig(alpha=ALPHA, n_q=N_Q, x_c=X_C, v_nom=V)
    holding = lambda k: 500 <= k < 800  # noqa: E731
    x1 = lambda k: 0.1 if k < 500 else (0.3 if k < 800 else 0.15)  # noqa: E731  # x1 moves while held
    rows, _ = run(cfg, x1, 1600, holding)
    vn = np.array([r[0] for r in rows])
    assert np.all(vn[500:800] == vn[499])  # droop plus the last secondary command
    assert vn[800] == pytest.approx(vn[799], abs=1e-9)  # no jump when the links come back
    assert np.array([r[1] for r in rows])[-1] == pytest.approx(0.15, rel=1e-3)  # and tracking resumes


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"alpha": 0.0}, "alpha"),
        ({"n_q": 0.0, "x_c": 0.0}, "n_q"),
        ({"vn_min": 700.0}, "vn_min"),
        ({"ki": -1.0}, "ki"),
        ({"q_min": 1.0, "q_max": 0.0}, "q_min"),
    ],
)
def test_bad_tracker_parameters_are_rejected(kwargs, key):
    base = {"alpha": ALPHA, "n_q": N_Q, "x_c": X_C, "v_nom": V}
    with pytest.raises(ValueError, match=key):
        TrackerConfig(**{**base, **kwargs})
