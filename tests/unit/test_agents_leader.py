"""The leader's PI: sign, a sampled-data PI when unsaturated, clamping anti-windup."""

import numpy as np
import pytest

from voltswarm.agents.leader import LeaderPI

DT = 1e-3


def test_pilot_below_reference_raises_x1_ref():
    pi = LeaderPI(kp=1.0, ki=10.0)
    state = pi.step(pi.init(), v_ref_pu=1.0, v_pilot_pu=0.98, dt=DT)
    assert state.x1_ref > 0.0
    np.testing.assert_array_equal(state.x_ref, [state.x1_ref, 0.0])
    assert pi.step(pi.init(), 1.0, 1.02, DT).x1_ref < 0.0


def test_unsaturated_leader_is_a_pi_on_the_error_predicted_for_the_middle_of_its_period():
    pi = LeaderPI(kp=0.5, ki=4.0, out_min=-10.0, out_max=10.0)
    errors = np.sin(np.linspace(0, 6, 400)) * 0.03
    state = pi.init()
    for e in errors:
        state = pi.step(state, 1.0, 1.0 - e, DT)
    held = np.concatenate([errors[:1], 1.5 * errors[1:] - 0.5 * errors[:-1]])  # e_k + (e_k − e_{k−1})/2
    assert state.integral == pytest.approx(4.0 * DT * held.sum(), rel=1e-12)
    assert state.x1_ref == pytest.approx(0.5 * held[-1] + 4.0 * DT * held.sum(), rel=1e-12)
    assert state.saturated == 0


@pytest.mark.parametrize("dt", [1e-3, 1e-2, 2e-2])
def test_the_integral_of_an_error_ramp_is_the_continuous_pis(dt: float):
    """A sampled PI at any period: for an error growing linearly, e(t) = a·t, measured at the start of each period
    and acted on over it, the integrator holds ki·∫e dt exactly, but for the first period (acted on with e(0), half
    a period early). Acting on e_k alone (forward Euler) lags by ki·a·t·dt/2, a fraction dt/t of it."""
    a, ki, n = 0.02, 3.0, round(1.0 / dt)
    pi = LeaderPI(kp=0.0, ki=ki, out_min=-10.0, out_max=10.0)
    state = pi.init()
    for k in range(n):
        state = pi.step(state, 1.0, 1.0 - a * k * dt, dt)
    exact = ki * a * (n * dt) ** 2 / 2
    assert state.integral == pytest.approx(exact - ki * a * dt ** 2 / 2, rel=1e-9)


def test_anti_windup_bounds_the_integrator_and_releases_at_once():
    pi = LeaderPI(kp=1.0, ki=10.0, out_min=-0.5, out_max=0.5)
    state = pi.init()
    for _ in range(10_000):  # 10 s of a 10 % voltage deficit: an unclamped integrator would reach 10
        state = pi.step(state, 1.0, 0.9, DT)
        assert pi.out_min <= state.integral <= pi.out_max
    assert state.x1_ref == 0.5 and state.saturated == 1
    assert state.integral == pytest.approx(0.5 - 1.0 * 0.1, abs=1e-9)  # stopped where the output hit 0.5
    released = pi.step(state, 1.0, 1.01, DT)  # error changes sign: off the limit in one step
    assert released.x1_ref < 0.5 and released.saturated == 0


def test_integrator_is_clamped_to_the_output_range_even_with_proportional_help():
    pi = LeaderPI(kp=0.0, ki=100.0, out_min=0.0, out_max=0.2)
    state = pi.init()
    for _ in range(1000):
        state = pi.step(state, 1.0, 0.95, DT)
    assert state.integral == 0.2 and state.x1_ref == 0.2
    assert pi.init(integral=5.0).integral == 0.2


@pytest.mark.parametrize("kwargs", [{"kp": -1.0}, {"ki": np.nan}, {"out_min": 1.0, "out_max": 1.0}])
def test_bad_leader_parameters_are_rejected(kwargs):
    with pytest.raises(ValueError, match="leader"):
        LeaderPI(**kwargs)
