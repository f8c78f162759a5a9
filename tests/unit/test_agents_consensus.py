"""ζ̄ against hand computations (delays, pinning), the vectorized path against the per-agent one,
the exact double-integrator step against the analytic solution."""

import numpy as np
import pytest
from scipy.linalg import expm

from voltswarm.agents.consensus import (
    AgentState,
    NeighbourView,
    SwarmState,
    SwarmView,
    propagate,
    weight_sum,
    zeta_bar,
)


def test_zeta_bar_by_hand_with_pinning():
    x_i = np.array([[1.0, 0.2]])
    view = NeighbourView(samples=[[0.4, -0.1], [1.5, 0.3]], weights=[0.5, 2.0], iota=1.0, x_ref=[2.0, 0.0])
    # 0.5·([1, .2] − [.4, −.1]) + 2·([1, .2] − [1.5, .3]) + ([1, .2] − [2, 0])
    np.testing.assert_allclose(zeta_bar(x_i, view.as_swarm())[0], [-1.7, 0.15], rtol=0, atol=1e-15)
    np.testing.assert_allclose(weight_sum(view.as_swarm()), [3.5], rtol=0, atol=0)


def test_zeta_bar_uses_delayed_samples_of_neighbours_and_own_current_state():
    # three agents on a line 0-1-2; agent 1 hears 0 with 3 steps of delay and 2 with 5 steps
    t = np.arange(10) * 1e-3
    hist = np.stack([np.column_stack([np.sin(40 * t + k), np.cos(40 * t + k)]) for k in range(3)], axis=1)
    now = 9
    x_now = hist[now]
    s0, s2 = hist[now - 3, 0], hist[now - 5, 2]
    view = SwarmView(
        3,
        [1, 1, 0, 2],
        [s0, s2, hist[now - 2, 1], hist[now - 1, 1]],
        [1.0, 0.7, 1.0, 0.7],
        [0.0, 1.0, 0.0],
        [[0.0, 0.0], [0.3, 0.0], [0.0, 0.0]],
    )
    z = zeta_bar(x_now, view)
    expected_1 = 1.0 * (x_now[1] - s0) + 0.7 * (x_now[1] - s2) + 1.0 * (x_now[1] - [0.3, 0.0])
    np.testing.assert_allclose(z[1], expected_1, rtol=0, atol=1e-15)
    np.testing.assert_allclose(z[0], x_now[0] - hist[now - 2, 1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(z[2], 0.7 * (x_now[2] - hist[now - 1, 1]), rtol=0, atol=1e-15)


def test_vectorized_zeta_bar_equals_per_agent_and_dense_forms():
    rng = np.random.default_rng(3)
    n = 12
    W = rng.uniform(0, 1, (n, n)) * (rng.uniform(size=(n, n)) < 0.4)
    np.fill_diagonal(W, 0.0)
    x = rng.normal(size=(n, 2))
    iota = (rng.uniform(size=n) < 0.3).astype(float)
    x_ref = np.array([0.7, 0.0])
    z = zeta_bar(x, SwarmView.from_dense(W, x, iota, x_ref))
    laplacian = np.diag(W.sum(axis=1)) - W
    np.testing.assert_allclose(z, (laplacian + np.diag(iota)) @ x - iota[:, None] * x_ref, rtol=0, atol=1e-12)
    for i in range(n):
        nb = np.nonzero(W[i])[0]
        one = NeighbourView(x[nb], W[i, nb], iota[i], x_ref)
        np.testing.assert_allclose(zeta_bar(x[i : i + 1], one.as_swarm())[0], z[i], rtol=0, atol=1e-12)


def test_isolated_agent_has_zero_zeta_and_weight_sum():
    view = NeighbourView().as_swarm()
    assert zeta_bar(np.array([[3.0, -1.0]]), view).tolist() == [[0.0, 0.0]]
    assert weight_sum(view).tolist() == [0.0]


def test_exact_step_matches_analytic_double_integrator_and_zoh():
    rng = np.random.default_rng(0)
    dt, steps = 1e-3, 250
    u_seq = rng.normal(size=(steps, 3))
    x = rng.normal(size=(3, 2))
    x1, x2 = x[:, 0].copy(), x[:, 1].copy()
    for u in u_seq:
        x = np.column_stack(propagate(x[:, 0], x[:, 1], u, dt))
        x1, x2 = x1 + x2 * dt + 0.5 * u * dt**2, x2 + u * dt  # analytic solution, u constant on the step
    np.testing.assert_allclose(x, np.column_stack([x1, x2]), rtol=0, atol=1e-12)
    # and the single step is the zero-order-hold discretization expm([[A, B], [0, 0]]·dt)
    aug = np.zeros((3, 3))
    aug[0, 1] = aug[1, 2] = 1.0
    phi = expm(aug * dt)
    x0 = np.array([[0.3, -2.0]])
    np.testing.assert_allclose(
        propagate(0.3, -2.0, 5.0, dt), phi[:2, :2] @ x0[0] + phi[:2, 2] * 5.0, rtol=0, atol=1e-15
    )


def test_states_and_views_are_immutable_and_validated():
    s = AgentState([1.0, 2.0], 3.0)
    with pytest.raises(ValueError):
        s.x[0] = 5.0
    sw = SwarmState.zeros(4, rho0=2.0)
    assert sw.rho.tolist() == [2.0] * 4 and not sw.x.flags.writeable
    src = np.array([[1.0, 0.0]])
    view = NeighbourView(src, [1.0])
    src[0, 0] = 9.0  # the view took a copy
    assert view.samples[0, 0] == 1.0
    with pytest.raises(ValueError, match="≥ 0"):
        NeighbourView([[0.0, 0.0]], [-0.1])
    with pytest.raises(ValueError, match="receiver"):
        SwarmView(2, [2], [[0.0, 0.0]], [1.0], 0.0, [0.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        NeighbourView([[0.0, 0.0], [1.0, 1.0]], [1.0])
