"""The channel model (topology.channel): delay, loss, hold, noise, counters, and the two paths agreeing."""

from __future__ import annotations

import numpy as np
import pytest

from voltswarm.topology import channel as C
from voltswarm.topology import graphs as G
from voltswarm.topology import schedule as S
from voltswarm.topology.links import LinkIndex

DT = 1e-3


def _plan(g: G.Graph, seed: int = 0, **kw: object) -> C.ChannelPlan:
    return C.ChannelPlan.build(LinkIndex.from_graph(g), C.ChannelConfig(**kw), dt=DT, seed=seed)  # type: ignore[arg-type]


def _states(n: int, k: int) -> np.ndarray:
    """x_j(k) = [k + j/1000, −k]: every sample tells who sent it and when."""
    return np.stack([k + np.arange(n) / 1000.0, np.full(n, -float(k))], axis=1)


def _run_network(plan: C.ChannelPlan, n_steps: int, up: np.ndarray | None = None) -> list[C.NetworkView]:
    net = C.NetworkChannel(plan)
    n = plan.links.n_agents
    all_up = np.ones(plan.links.n_links, dtype=bool)
    out = []
    for k in range(n_steps):
        v = net.advance(k, _states(n, k), all_up if up is None else up[k])
        out.append(C.NetworkView(k, v.links, v.samples.copy(), v.sent_step.copy(), v.weights.copy(), v.up.copy()))
    return out


def test_pass_through_is_exact() -> None:
    assert C.ChannelConfig().is_pass_through
    g = G.ring(4)
    plan = _plan(g)
    net = C.NetworkChannel(plan)
    recv = {a: C.Receiver(plan, a) for a in g.ids}
    rng = np.random.default_rng(1)
    up = np.ones(plan.links.n_links, dtype=bool)
    for k in range(50):
        x = rng.normal(size=(4, 2)) * 10.0 ** rng.integers(-8, 8)
        v = net.advance(k, x, up)
        assert np.array_equal(v.samples, x[v.sender])
        assert np.all(v.sent_step == k)
        assert np.all(v.weights == 1.0)
        for r in recv.values():
            for j in r.senders:
                r.receive(j, k, x[g.index(j)])
            rv = r.advance(k, up)
            assert np.array_equal(rv.samples, x[[g.index(j) for j in r.senders]])
            assert np.all(rv.weights == 1.0) and np.all(rv.sent_step == k)
    assert np.array_equal(v.weight_matrix(), g.adjacency())
    c = net.counters()
    assert c.sent == c.delivered == 50 * 8 and c.dropped == 0


@pytest.mark.parametrize("d", [1, 3, 20])
def test_delay_of_d_steps_delivers_sample_k_at_k_plus_d(d: int) -> None:
    plan = _plan(G.ring(4), delay_s=d * DT)
    assert plan.uniform_delay == d
    views = _run_network(plan, 60)
    for k, v in enumerate(views):
        if k < d:
            assert np.all(v.weights == 0.0) and np.all(v.sent_step == -1)
        else:
            assert np.all(v.sent_step == k - d)
            assert np.array_equal(v.samples, _states(4, k - d)[v.sender])
            assert np.all(v.weights == 1.0)


def test_delay_seconds_round_up_to_steps() -> None:
    g = G.line(3)
    assert _plan(g, delay_s=0.020).uniform_delay == 20
    assert _plan(g, delay_s=0.0025).uniform_delay == 3
    assert _plan(g, delay_s=0.0201).uniform_delay == 21
    assert _plan(g, delay_s=0.0).uniform_delay == 0


def test_per_link_and_random_delays() -> None:
    g = G.ring(4)
    li = LinkIndex.from_graph(g)
    cfg = C.ChannelConfig(
        random_delay_s=(0.002, 0.010),
        link_delays=(C.LinkDelay("1", "2", 0.030), C.LinkDelay("3", "4", 0.005, one_way=True)),
    )
    plan = C.ChannelPlan.build(li, cfg, dt=DT, seed=4)
    d = plan.delay_steps
    assert d[li.directed("1", "2")] == d[li.directed("2", "1")] == 30
    assert d[li.directed("3", "4")] == 5
    rest = np.setdiff1d(np.arange(8), [li.directed("1", "2"), li.directed("2", "1"), li.directed("3", "4")])
    assert np.all((d[rest] >= 2) & (d[rest] <= 10))
    assert plan.uniform_delay is None and plan.max_delay == 30
    views = _run_network(plan, 80)
    for k in (40, 79):
        v = views[k]
        assert np.array_equal(v.sent_step, k - d)
        assert np.array_equal(v.samples[:, 0], (k - d) + v.sender / 1000.0)


def test_loss_rate_within_binomial_tolerance() -> None:
    p = 0.3
    plan = _plan(G.complete(10), seed=7, loss_probability=p)
    net = C.NetworkChannel(plan)
    up = np.ones(plan.links.n_links, dtype=bool)
    x = np.zeros((10, 2))
    for k in range(2000):
        net.advance(k, x, up)
    c = net.counters()
    assert c.sent == 90 * 2000 and c.sent == c.delivered + c.dropped and c.dropped_down == 0
    rate = c.dropped_loss / c.sent
    assert abs(rate - p) < 5 * np.sqrt(p * (1 - p) / c.sent)  # 5 sigma
    per_link = net.link_counters()["dropped_loss"] / 2000
    assert np.all(np.abs(per_link - p) < 5 * np.sqrt(p * (1 - p) / 2000))


def test_loss_extremes() -> None:
    everything = _run_network(_plan(G.ring(4), loss_probability=1.0), 20)
    assert all(np.all(v.weights == 0.0) for v in everything)
    nothing = _run_network(_plan(G.ring(4), loss_probability=0.0), 20)
    assert all(np.all(v.weights == 1.0) for v in nothing)


def test_noise_is_bounded_symmetric_and_redrawn_every_step() -> None:
    x = 0.1
    plan = _plan(G.complete(6), seed=3, noise=x)
    views = _run_network(plan, 300)
    w = np.stack([v.weights for v in views])
    assert np.all(np.abs(w - 1.0) <= x) and np.all(w >= 0.0)
    e = plan.links.n_edges
    assert np.array_equal(w[:, :e], w[:, e:])  # a_ij(k) = a_ji(k)
    assert np.all(w[1:] != w[:-1])  # redrawn every step
    assert abs(w.mean() - 1.0) < 5 * x / np.sqrt(3 * w.size / 2)  # U[-x, x) has sd x/sqrt(3)
    assert w.min() < 1 - 0.95 * x and w.max() > 1 + 0.95 * x
    w_full = np.stack([v.weights for v in _run_network(_plan(G.complete(6), seed=3, noise=1.0), 50)])
    assert np.all((w_full >= 0.0) & (w_full < 2.0))


def test_communication_period_and_sample_and_hold() -> None:
    plan = _plan(G.ring(4), comm_period_s=0.005, delay_s=0.002)
    assert plan.comm_period == 5
    assert [plan.publishes(k) for k in range(6)] == [True, False, False, False, False, True]
    for k, v in enumerate(_run_network(plan, 40)):
        if k < 2:
            assert np.all(v.weights == 0.0)
            continue
        s = ((k - 2) // 5) * 5
        assert np.all(v.sent_step == s)
        assert np.array_equal(v.samples, _states(4, s)[v.sender])
        assert np.all(v.weights == 1.0)


def test_link_down_delivers_nothing_weight_zero_and_the_sample_is_held() -> None:
    g = G.ring(4)
    sch = S.compile_schedule(g, [S.LinkOutage(("2", "3"), 0.010, up_s=0.020)], dt=DT, n_steps=40)
    plan = C.ChannelPlan.build(sch.links, C.ChannelConfig(delay_s=0.003), dt=DT)
    views = _run_network(plan, 40, sch.up_series(0, 40))
    l23 = sch.links.directed("2", "3")
    for k in range(10, 20):
        assert views[k].weights[l23] == 0.0 and not views[k].up[l23]
        assert views[k].sent_step[l23] == 6  # the last sample delivered before the outage, held
    # at 20 the link is back; the packet sent at 17 arrives (packets in flight during the outage were lost)
    assert views[20].sent_step[l23] == 17 and views[20].weights[l23] == 1.0
    net = C.NetworkChannel(plan)
    ups = sch.up_series(0, 40)
    for k in range(40):
        net.advance(k, _states(4, k), ups[k])
    lc = net.link_counters()
    assert lc["dropped_down"][l23] == 10 and lc["dropped_down"][sch.links.directed("3", "2")] == 10
    assert lc["dropped_down"].sum() == 20
    c = net.counters()
    assert c.sent == c.delivered + c.dropped and c.as_dict()["dropped"] == 20


def test_invalid_configuration_names_every_field() -> None:
    li = LinkIndex.from_graph(G.ring(4))
    cfg = C.ChannelConfig(
        delay_s=-0.01, loss_probability=1.5, noise=2.0, comm_period_s=0.0015,
        link_delays=(C.LinkDelay("1", "3", 0.01),), random_delay_s=(0.02, 0.01),
    )
    with pytest.raises(C.ChannelError) as info:
        C.ChannelPlan.build(li, cfg, dt=DT)
    text = "\n".join(info.value.problems)
    for needle in ("delay_s = -0.01", "loss_probability = 1.5", "noise = 2.0", "comm_period_s = 0.0015 s must be",
                   "link_delays[0]: link ('1', '3') is not an edge", "random_delay_s = (0.02, 0.01)"):
        assert needle in text
    assert len(info.value.problems) == 6


def test_receiver_rejects_malformed_messages_and_counts_them() -> None:
    plan = _plan(G.ring(4))
    r = C.Receiver(plan, "1")
    assert r.senders == ("2", "4")
    assert not r.receive("3", 0, [0.0, 0.0])  # not a neighbour
    assert not r.receive(2, 0, [0.0, 0.0])
    assert not r.receive("2", -1, [0.0, 0.0])
    assert not r.receive("2", 1.0, [0.0, 0.0])
    assert not r.receive("2", 0, [0.0])
    assert not r.receive("2", 0, [np.nan, 0.0])
    assert not r.receive("2", 0, "ab")
    assert not r.receive("2", 0, "12")  # two characters are not two numbers
    assert not r.receive("2", 0, {1.0: 0, 2.0: 0})
    assert not r.receive("2", 0, np.zeros((2, 1)))
    assert not r.receive("2", 0, [[1.0], [2.0]])
    assert r.receive("2", 0, [1.0, 2.0])
    assert not r.receive("2", 0, [1.0, 2.0])  # duplicate
    assert r.rejected == 12 and "duplicate" in (r.last_rejection or "")
    v = r.advance(0, np.ones(2, dtype=bool))
    assert v.samples[0].tolist() == [1.0, 2.0] and v.weights.tolist() == [1.0, 0.0]
    c = r.counters
    assert c.sent == 1 and c.delivered == 1 and c.rejected == 12


def test_receiver_late_message_does_not_replace_a_newer_sample() -> None:
    plan = _plan(G.line(2), delay_s=0.001)
    r = C.Receiver(plan, "2")
    up = np.ones(1, dtype=bool)
    r.receive("1", 0, [0.0, 0.0])
    r.receive("1", 2, [2.0, 0.0])
    for k in range(4):
        v = r.advance(k, up)
    assert v.sent_step[0] == 2
    r.receive("1", 1, [1.0, 0.0])  # would have arrived at step 2: late
    v = r.advance(4, up)
    assert v.sent_step[0] == 2 and v.samples[0, 0] == 2.0
    assert r.late == 1 and r.counters.sent == 3 and r.counters.delivered == 3
    with pytest.raises(ValueError, match="consecutive"):
        r.advance(6, up)


@pytest.mark.parametrize("noise", [0.0, 0.1])  # without noise a receiver reuses its answer while nothing changes
@pytest.mark.parametrize("hold_s", [None, 0.004])
def test_per_agent_path_equals_vectorized_path_bit_for_bit(hold_s: float | None, noise: float) -> None:
    n, n_steps = 12, 400
    g = G.random_connected(n, seed=21, mean_degree=3.5)
    a, b = g.edge_ids()[0]
    events = [
        S.PeriodicToggle((a, b), 0.013, start_s=0.02),
        S.AgentOutage(g.ids[5], 0.1, up_s=0.25, direction="send"),
        S.RandomLinkSwitching((0.005, 0.05), down_dwell_s=(0.003, 0.02), start_s=0.05),
    ]
    sch = S.compile_schedule(g, events, dt=DT, n_steps=n_steps, seed=77)
    cfg = C.ChannelConfig(
        random_delay_s=(0.0, 0.008), link_delays=(C.LinkDelay(a, b, 0.015),),
        loss_probability=0.2, noise=noise, comm_period_s=0.002, hold_s=hold_s,
    )
    plan = C.ChannelPlan.build(sch.links, cfg, dt=DT, seed=77)
    net = C.NetworkChannel(plan)
    recv = [C.Receiver(plan, i) for i in g.ids]
    cur = sch.cursor()
    rng = np.random.default_rng(5)
    x = rng.normal(size=(n, 2))
    inbox: list[tuple[int, str, int, np.ndarray]] = []  # messages not yet handed over
    for k in range(n_steps):
        x = x + rng.normal(size=(n, 2)) * 0.1
        if plan.publishes(k):
            for j, sender in enumerate(g.ids):
                for i, r in enumerate(recv):
                    if sender in r.senders:
                        inbox.append((i, sender, k, x[j].copy()))
        # hand over a random part of the messages early, and at the latest by their arrival step
        order = rng.permutation(len(inbox))
        keep = []
        for pos in order:
            i, sender, s, xs = inbox[pos]
            d = plan.delay_steps[plan.links.directed(sender, g.ids[i])]
            if s + d <= k or rng.random() < 0.5:
                assert recv[i].receive(sender, s, xs)
            else:
                keep.append(inbox[pos])
        inbox = keep
        up = cur.advance(k)
        v = net.advance(k, x, up)
        for i, r in enumerate(recv):
            rv = r.advance(k, up)
            ref = v.for_agent(g.ids[i])
            assert rv.senders == ref.senders
            assert np.array_equal(rv.samples, ref.samples)
            assert np.array_equal(rv.sent_step, ref.sent_step)
            assert np.array_equal(rv.weights, ref.weights)
            assert np.array_equal(rv.up, ref.up)
    total = sum((r.counters for r in recv), C.CommCounters())
    assert total == net.counters()
    lc = net.link_counters()
    for r in recv:
        for f, vals in r.link_counters().items():
            assert np.array_equal(vals, lc[f][r.links])
    assert total.dropped_loss > 0 and total.dropped_down > 0 and total.late == 0 and total.rejected == 0
    assert net.counters_by_agent()[g.ids[0]] == recv[0].counters


def test_a_held_sample_counts_for_hold_s_after_it_arrived_and_not_after_an_outage() -> None:
    """Link 1 → 2 of a line, comm period 4 steps, 2-step delay: packets arrive at k = 2, 6, 10, ... With
    hold_s = 5 steps every sample is replaced in time. The link is down over 12 ≤ k < 31 (the packets due
    then are lost); back up, it has weight 0 until the packet sent at 32 arrives at 34, although the receiver
    still holds the one sent at 8 (with hold_s None that one is used again at once)."""
    g = G.line(2)
    down = np.ones((40, 2), dtype=bool)
    down[12:31] = False
    w = {}
    for hold in (0.005, None):
        plan = _plan(g, delay_s=0.002, comm_period_s=0.004, hold_s=hold)
        views = _run_network(plan, 40, down)
        w[hold] = np.array([v.for_agent("2").weights[0] for v in views])
        assert views[33].for_agent("2").sent_step[0] == 8  # held through the outage
    assert np.array_equal(np.flatnonzero(w[0.005] == 0.0), [0, 1, *range(12, 34)])
    assert np.array_equal(np.flatnonzero(w[None] == 0.0), [0, 1, *range(12, 31)])


def test_a_sample_expires_when_no_newer_one_comes() -> None:
    """One agent's link layer in real time: the packet sent at step 0 arrives at 2 and, the next ones never
    coming, counts up to step 2 + 5 with hold_s = 5 steps, then no more (until another arrives)."""
    plan = _plan(G.line(2), delay_s=0.002, comm_period_s=0.004, hold_s=0.005)
    r = C.Receiver(plan, "2")
    assert r.receive("1", 0, [1.0, 2.0])
    weights = [r.advance(k, np.ones(1, dtype=bool)).weights[0] for k in range(10)]
    assert weights == [0.0, 0.0, *[1.0] * 6, 0.0, 0.0]
    assert r.receive("1", 8, [1.0, 2.0])
    assert r.advance(10, np.ones(1, dtype=bool)).weights[0] == 1.0
