"""The laws: one step against the formulas, the safeguards doing what they say, convergence on the
paper's ring, and the documented discrete-time failure of eq. (29) under fast switching."""

import numpy as np
import pytest

from voltswarm.agents.consensus import AgentState, NeighbourView, SwarmView
from voltswarm.agents.laws import LAWS, DapiLaw, DroopOnly, FixedGainLaw, PaperLaw, SafeguardedLaw

DT = 1e-3
RING = np.roll(np.eye(4), 1, axis=1) + np.roll(np.eye(4), -1, axis=1)  # 0-1-2-3-0, a_ij = 1
LEADER = np.array([1.0, 0.0, 0.0, 0.0])


def simulate_ring(law, step, seconds, delay_steps=0):
    """x1 (steps, 4) on the ring with agent 0 pinned to x_r = [step, 0]; every link delayed alike."""
    state = law.init_state(4)
    history = [state.x] * (delay_steps + 1)
    trace = np.empty((round(seconds / DT), 4))
    for k in range(trace.shape[0]):
        view = SwarmView.from_dense(RING, history[0], LEADER, [step, 0.0])
        state = law.step_all(state, view, DT)
        history = [*history[1:], state.x]
        trace[k] = state.x[:, 0]
    return trace, state


def settling_time(trace, ref, band=0.02):
    outside = np.nonzero(np.any(np.abs(trace - ref) > band * abs(ref), axis=1))[0]
    return 0.0 if outside.size == 0 else (outside[-1] + 1) * DT


def test_paper_law_one_step_is_eq29_with_exact_hold_and_euler():
    law = PaperLaw(gain=(60.0, 12.0), rho0=1.0)
    state = AgentState([0.5, -0.2], rho=2.0)
    view = NeighbourView([[0.1, 0.0]], [1.0], iota=1.0, x_ref=[1.0, 0.0])
    z = np.array([0.4 - 0.5, -0.2 - 0.2])  # (x − x_j) + (x − x_r)
    v = 60.0 * z[0] + 12.0 * z[1]
    u = -2.0 * v  # old ρ
    new = law.step(state, view, DT)
    assert new.u == pytest.approx(u, rel=1e-14)
    assert new.rho == pytest.approx(2.0 + DT * v * v, rel=1e-14)
    np.testing.assert_allclose(new.x, [0.5 - 0.2 * DT + 0.5 * DT**2 * u, -0.2 + DT * u], rtol=1e-14)
    assert state.rho == 2.0  # the input state is untouched


@pytest.mark.parametrize("dt", [DT, 0.01, 0.02])  # one step of the law's model; 10 and 20 (its float loop)
def test_every_law_steps_one_agent_exactly_like_the_vectorized_path(dt):
    rng = np.random.default_rng(11)
    n = 9
    W = rng.uniform(0.5, 2.0, (n, n)) * (rng.uniform(size=(n, n)) < 0.3)
    np.fill_diagonal(W, 0.0)
    W[3, :] = 0.0  # agent 3 hears nobody and is not pinned
    W[7, :], W[7, 8] = 0.0, 1.0  # agent 7 hears agent 8 only, which sends agent 7's own state: inside the dead zone
    iota = np.zeros(n)
    iota[[0, 5]] = 1.0
    scale = DT / dt  # states small enough that the paper's law stays finite over a long period's steps
    sent = scale * rng.normal(size=(n, 2))
    for cls in LAWS.values():
        law = cls()
        state = law.init_state(n)
        x = scale * rng.normal(size=(n, 2))
        sent[8] = x[7]
        state = type(state)(x, state.rho + rng.uniform(0, 50, n), state.u)  # ρ above the safeguarded cap for some
        out = law.step_all(state, SwarmView.from_dense(W, sent, iota, [0.4, 0.0]), dt)
        assert np.isfinite(out.x).all() and np.isfinite(out.rho).all(), law.name
        for i in range(n):
            nb = np.nonzero(W[i])[0]
            one = law.step(state.agent(i), NeighbourView(sent[nb], W[i, nb], iota[i], [0.4, 0.0]), dt)
            # bit for bit: one agent on floats, N agents on arrays, the same arithmetic in the same order
            assert one.x.tolist() == out.x[i].tolist(), law.name
            assert one.rho == out.rho[i] and one.u == out.u[i], law.name


@pytest.mark.parametrize("step", [0.01, 1.0, 100.0])
def test_safeguarded_rho_never_exceeds_its_cap(step):
    law = SafeguardedLaw()
    cap = 0.5 / (12.0 * DT)
    _, state = simulate_ring(law, step, 0.5)
    assert law.rho_max(DT) == pytest.approx(cap, rel=1e-15)
    assert np.max(state.rho) <= cap
    # and from a ρ(0) above the cap the first step already respects it
    big = SafeguardedLaw(rho0=1e6)
    assert big.step(big.init_agent(), NeighbourView([[5.0, 0.0]], [1.0]), DT).rho <= cap


def test_safeguarded_isolated_agent_damps_its_velocity_and_holds_rho():
    law = SafeguardedLaw()  # k_d = k2 = 12 s⁻¹
    state = AgentState([0.3, 0.5], rho=7.0)
    alone = NeighbourView()
    for _ in range(500):
        state = law.step(state, alone, DT)
    # u = −k_d·x2 held over each step: x2 ← (1 − k_d·dt)·x2 exactly
    assert state.x[1] == pytest.approx(0.5 * (1 - 12.0 * DT) ** 500, rel=1e-10)
    assert abs(state.x[1]) < 0.5 * np.exp(-5.0) * 1.01  # 0.5 s = 6 time constants
    assert state.x[0] == pytest.approx(0.3 + 0.5 / 12.0, abs=2e-3)  # stops ≈ x2/k_d further on
    assert state.rho == 7.0
    # the paper's law has no fallback: with u = 0 it drifts on its last velocity
    paper = PaperLaw()
    drift = AgentState([0.3, 0.5], rho=7.0)
    for _ in range(500):
        drift = paper.step(drift, alone, DT)
    assert drift.x[1] == 0.5 and drift.x[0] == pytest.approx(0.3 + 0.5 * 0.5, rel=1e-12)


def test_dead_zone_stops_rho_growth_under_small_persistent_noise():
    rng = np.random.default_rng(5)
    safe, paper = SafeguardedLaw(), PaperLaw()
    s_safe, s_paper = safe.init_agent(), paper.init_agent()
    for _ in range(2000):  # 2 s of noisy samples of a neighbour sitting at the same point
        noise = rng.uniform(-1.0, 1.0, 2) * [2e-4, 1e-3]  # pu, pu/s: |v| ≤ 60·2e-4 + 12·1e-3 = 0.024
        view = NeighbourView([noise], [1.0])
        s_safe = safe.step(s_safe, view, DT)
        s_paper = paper.step(s_paper, view, DT)
    assert s_safe.rho == safe.rho0  # not one increment
    assert s_paper.rho > paper.rho0  # the paper's ρ̇ ≥ 0 integrates the noise
    # outside the dead-zone ρ̇ = (|v| − δ)²: |v| = 0.15 gives ρ̇ = 0.01
    one = safe.step(safe.init_agent(), NeighbourView([[-0.15 / 60.0, 0.0]], [1.0]), DT)
    assert one.rho == pytest.approx(safe.rho0 + DT * 0.1**2, rel=1e-9)


def test_normalization_makes_the_safeguarded_step_independent_of_the_weight_scale():
    state = AgentState([0.2, 0.1], rho=10.0)
    base = NeighbourView([[0.0, 0.0], [0.5, 0.0]], [1.0, 3.0], iota=1.0, x_ref=[1.0, 0.0])
    scaled = NeighbourView(base.samples, 10.0 * base.weights, iota=10.0, x_ref=base.x_ref)
    a, b = SafeguardedLaw().step(state, base, DT), SafeguardedLaw().step(state, scaled, DT)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12)
    assert a.rho == pytest.approx(b.rho, rel=1e-12)


@pytest.mark.parametrize("step", [0.01, 1.0, 100.0])
def test_safeguarded_ring_converges_within_one_second_for_any_step_size(step):
    trace, _ = simulate_ring(SafeguardedLaw(), step, 1.5)
    assert settling_time(trace, step) < 1.0  # measured 0.73-0.85 s
    np.testing.assert_allclose(trace[-1], step, rtol=1e-3)


@pytest.mark.parametrize("normalize, limit", [(True, 0.8), (False, 0.9)])
def test_fixed_gain_ring_converges(normalize, limit):
    law = FixedGainLaw(normalize=normalize)
    trace, state = simulate_ring(law, 1.0, 1.5)
    assert settling_time(trace, 1.0) < limit  # measured 0.64 s / 0.73 s
    np.testing.assert_allclose(trace[-1], 1.0, rtol=1e-3)
    assert np.all(state.rho == law.k)


def test_dapi_ring_converges_and_one_step_is_its_euler_formula():
    trace, _ = simulate_ring(DapiLaw(), 1.0, 2.0)
    assert settling_time(trace, 1.0) < 1.3  # measured 1.08 s
    law = DapiLaw(k_a=3.0, k_p=5.0)
    state = AgentState([0.2, 9.0])  # x2 is not used by DAPI
    new = law.step(state, NeighbourView([[0.5, 1.0], [0.0, -4.0]], [1.0, 2.0], 1.0, [1.0, 0.0]), DT)
    r = -3.0 * ((0.2 - 0.5) + 2.0 * (0.2 - 0.0)) - 5.0 * (0.2 - 1.0)
    np.testing.assert_allclose(new.x, [0.2 + DT * r, r], rtol=1e-14)
    assert new.rho == 0.0 and new.u == 0.0


def test_safeguarded_ring_converges_with_20ms_delays():
    trace, _ = simulate_ring(SafeguardedLaw(), 1.0, 3.0, delay_steps=20)
    assert settling_time(trace, 1.0) < 2.5
    assert np.max(np.abs(trace)) < 2.0


def test_paper_law_reproduces_small_step_overshoot_of_notes():
    # docs/notes/adaptive-law.md §2: a step of 0.01 overshoots (29 % on the ring)
    trace, _ = simulate_ring(PaperLaw(), 0.01, 1.0)
    assert 0.2 < np.max(trace) / 0.01 - 1.0 < 0.5


def test_droop_only_does_nothing():
    law = DroopOnly()
    state = law.step(AgentState([0.0, 0.0]), NeighbourView([[5.0, 1.0]], [1.0], 1.0, [3.0, 0.0]), DT)
    assert state.x.tolist() == [0.0, 0.0] and state.rho == 0.0 and state.u == 0.0
    assert law.secondary is False and all(LAWS[name].secondary for name in LAWS if name != "droop")


def random_graph(n, rng, extra_edges):
    """A random spanning tree plus extra random edges: connected when every link is up."""
    edges = set()
    order = rng.permutation(n)
    for k in range(1, n):
        a, b = order[k], order[rng.integers(k)]
        edges.add((min(a, b), max(a, b)))
    while len(edges) < n - 1 + extra_edges:
        a, b = rng.choice(n, 2, replace=False)
        edges.add((min(a, b), max(a, b)))
    return np.array(sorted(edges))


def simulate_switching(law, seed, seconds, n=20):
    """20 agents, agent 0 pinned to x_r = [1, 0]; every link toggles after a random dwell of 5-50 ms.
    Returns (time of divergence or None, max |x1| seen, max ρ seen, final max error)."""
    rng = np.random.default_rng(seed)
    edges = random_graph(n, rng, extra_edges=n - 1)
    receiver, sender = np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]]
    up = np.ones(len(edges), dtype=bool)
    next_flip = rng.integers(5, 51, len(edges))
    iota = np.zeros(n)
    iota[0] = 1.0
    state, peak, rho_peak = law.init_state(n), 0.0, 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(round(seconds / DT)):
            flip = next_flip <= k
            up[flip] = ~up[flip]
            next_flip[flip] = k + rng.integers(5, 51, flip.sum())
            weights = np.r_[up, up].astype(float)
            view = SwarmView(n, receiver, state.x[sender], weights, iota, [1.0, 0.0])
            state = law.step_all(state, view, DT)
            peak, rho_peak = max(peak, np.max(np.abs(state.x[:, 0]))), max(rho_peak, np.max(state.rho))
            if not np.isfinite(peak) or peak > 1e6:
                return k * DT, peak, rho_peak, np.inf
    return None, peak, rho_peak, np.max(np.abs(state.x[:, 0] - 1.0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_law_diverges_under_fast_switching_where_safeguarded_survives(seed):
    # docs/notes/adaptive-law.md §3; here K = [60, 12], ρ(0) = 1, dt = 1 ms, and it diverges within 0.25-0.4 s
    diverged_at, _, _, _ = simulate_switching(PaperLaw(gain=(60.0, 12.0), rho0=1.0), seed, 1.0)
    assert diverged_at is not None and diverged_at < 0.8
    safe = SafeguardedLaw()
    never, peak, rho_peak, final_error = simulate_switching(safe, seed, 2.0)
    assert never is None
    assert peak < 1.5  # measured ≤ 1.3
    assert rho_peak <= safe.rho_max(DT)
    assert final_error < 0.15  # still converging under permanent switching; measured 0.02-0.13 at 2 s


def test_checks_and_validation():
    assert SafeguardedLaw().check(DT) == []
    assert any("damping" in p for p in SafeguardedLaw(substep_s=0.0).check(0.2))
    assert any("capped" in p for p in SafeguardedLaw(rho0=100.0).check(DT))
    assert FixedGainLaw(k=100.0).check(DT)
    with pytest.raises(ValueError, match="k2² > 2·k1"):
        SafeguardedLaw(gain=(60.0, 10.0))
    with pytest.raises(ValueError, match="rho0"):
        PaperLaw(rho0=-1.0)
    with pytest.raises(ValueError, match="dt"):
        PaperLaw().step(AgentState(), NeighbourView(), 0.0)


@pytest.mark.parametrize("dt", [0.005, 0.02])
def test_a_long_control_period_keeps_the_continuous_time_loop(dt):
    """An agent pinned to a held reference, the fixed gain k = 20 (unstable as one step of 20 ms: k·2·k2·dt = 9.6):
    with the law's own steps of at most 1 ms, its x1 over 1 s is the continuous-time closed loop ẍ = −k(k1(x1 − r) +
    k2·ẋ1) (scipy's matrix exponential, an independent reference) to within 1 % of the step, at every period."""
    from scipy.linalg import expm

    law, r = FixedGainLaw(k=20.0), 1.0
    k1, k2 = law.gain
    a = np.array([[0.0, 1.0], [-law.k * k1, -law.k * k2]])  # ι = 1, s = 1: the normalization divides by 1
    view = NeighbourView(np.zeros((0, 2)), [], iota=1.0, x_ref=[r, 0.0])
    state = law.init_agent()
    worst = 0.0
    for k in range(1, round(1.0 / dt) + 1):
        state = law.step(state, view, dt)
        exact = r + (expm(a * k * dt) @ np.array([-r, 0.0]))[0]
        worst = max(worst, abs(float(state.x[0]) - exact))
    assert worst < 0.01 * r
    assert FixedGainLaw().check(dt) == []


def test_as_one_20ms_step_the_same_gain_runs_away():
    """What the law's own steps prevent: k = 20 as one step of 20 ms (substep_s = 0) diverges, and check says so."""
    one_step, r = FixedGainLaw(k=20.0, substep_s=0.0), 1.0
    view = NeighbourView(np.zeros((0, 2)), [], iota=1.0, x_ref=[r, 0.0])
    state = one_step.init_agent()
    for _ in range(50):
        state = one_step.step(state, view, 0.02)
    assert not abs(float(state.x[0]) - r) < 1.0 and one_step.check(0.02)
