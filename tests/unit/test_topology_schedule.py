"""Link events compiled into up states per step (topology.schedule)."""

from __future__ import annotations

import numpy as np
import pytest

from voltswarm.topology import graphs as G
from voltswarm.topology import schedule as S

DT = 1e-3


def _edges(sch: S.LinkSchedule, k1: int) -> np.ndarray:
    return sch.edges_up_series(0, k1)


def _runs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Change points of a boolean series and the lengths of the runs between them."""
    ch = np.flatnonzero(np.diff(x.astype(np.int8))) + 1
    return ch, np.diff(ch)


def test_no_events_means_every_link_up() -> None:
    sch = S.compile_schedule(G.ring(4), dt=DT, n_steps=100)
    assert sch.change_steps.size == 0
    assert sch.up_series(0, 100).all()


def test_paper_periodic_toggle_is_exact_at_the_step_level() -> None:
    # Scenario 2: link 2-3 dropping packets every 0.1 s, from the controller's activation at 0.55 s.
    sch = S.compile_schedule(G.ring(4), [S.PeriodicToggle(("2", "3"), 0.1, start_s=0.55)], dt=DT, n_steps=2000)
    up = _edges(sch, 2000)
    e = sch.links.edge("2", "3")
    k = np.arange(2000)
    expect = (k < 550) | (((k - 550) // 100) % 2 == 1)
    assert np.array_equal(up[:, e], expect)
    others = np.delete(up, e, axis=1)
    assert others.all()
    # both directions together
    s = sch.up_series(0, 2000)
    assert np.array_equal(s[:, e], s[:, e + sch.links.n_edges])


def test_periodic_toggle_up_first_and_stop() -> None:
    ev = S.PeriodicToggle(("1", "2"), 0.02, start_s=0.01, stop_s=0.075, start_state="up")
    sch = S.compile_schedule(G.ring(4), [ev], dt=DT, n_steps=120)
    up = _edges(sch, 120)[:, sch.links.edge("1", "2")]
    k = np.arange(120)
    expect = ~(((k >= 30) & (k < 50)) | ((k >= 70) & (k < 75)))
    assert np.array_equal(up, expect)


def test_link_outage_at_decimal_time() -> None:
    sch = S.compile_schedule(G.ring(4), [S.LinkOutage(("2", "3"), 0.8, up_s=1.25)], dt=DT, n_steps=1500)
    up = _edges(sch, 1500)[:, sch.links.edge("2", "3")]
    assert up[799] and not up[800] and not up[1249] and up[1250]
    assert np.flatnonzero(~up).tolist() == list(range(800, 1250))


def test_agent_outage_removes_all_its_links_at_t() -> None:
    g = G.ring(4)
    sch = S.compile_schedule(g, [S.AgentOutage("3", 0.6)], dt=DT, n_steps=1000)
    up = _edges(sch, 1000)
    li = sch.links
    mine = [li.edge("2", "3"), li.edge("3", "4")]
    rest = [li.edge("1", "2"), li.edge("1", "4")]
    assert up[:600].all()
    assert not up[600:, mine].any()
    assert up[:, rest].all()


def test_agent_outage_one_way_and_back_up() -> None:
    sch = S.compile_schedule(G.ring(4), [S.AgentOutage("3", 0.1, up_s=0.2, direction="send")], dt=DT, n_steps=300)
    li = sch.links
    s = sch.up_series(0, 300)
    out, inc = li.outgoing("3"), li.incoming("3")
    assert not s[100:200, out].any() and s[:100, out].all() and s[200:, out].all()
    assert s[:, inc].all()


def test_events_combine_by_and() -> None:
    evs = [S.PeriodicToggle(("2", "3"), 0.1), S.LinkOutage(("2", "3"), 0.15, up_s=0.45)]
    sch = S.compile_schedule(G.ring(4), evs, dt=DT, n_steps=600)
    up = _edges(sch, 600)[:, sch.links.edge("2", "3")]
    k = np.arange(600)
    toggle_up = (k // 100) % 2 == 1
    assert np.array_equal(up, toggle_up & ~((k >= 150) & (k < 450)))
    # order of events does not matter
    sch2 = S.compile_schedule(G.ring(4), evs[::-1], dt=DT, n_steps=600)
    assert np.array_equal(_edges(sch2, 600), _edges(sch, 600))


def test_random_link_switching_is_deterministic_and_respects_dwell_bounds() -> None:
    g = G.random_connected(30, seed=5, mean_degree=3)
    ev = S.RandomLinkSwitching((0.005, 0.05), down_dwell_s=(0.002, 0.004), start_s=0.1, seed=11)
    a = S.compile_schedule(g, [ev], dt=DT, n_steps=3000)
    b = S.compile_schedule(g, [ev], dt=DT, n_steps=3000)
    c = S.compile_schedule(g, [S.RandomLinkSwitching((0.005, 0.05), seed=12)], dt=DT, n_steps=3000)
    assert np.array_equal(a.steps, b.steps) and np.array_equal(a.targets, b.targets)
    assert not np.array_equal(_edges(a, 3000), _edges(c, 3000))
    up = _edges(a, 3000)
    assert up[:100].all()
    for e in range(g.m):
        ch, runs = _runs(up[:, e])
        assert ch[0] >= 100 + 5 and ch[0] <= 100 + 50  # first up dwell from start_s
        state_after = up[ch[:-1], e]  # state of each complete run
        assert np.all(runs[state_after] >= 5) and np.all(runs[state_after] <= 50)
        assert np.all(runs[~state_after] >= 2) and np.all(runs[~state_after] <= 4)


def test_random_link_switching_of_chosen_links_only() -> None:
    g = G.ring(6)
    ev = S.RandomLinkSwitching((0.003, 0.006), links=(("1", "2"), ("4", "5")))
    sch = S.compile_schedule(g, [ev], dt=DT, n_steps=500, seed=3)
    up = _edges(sch, 500)
    chosen = [sch.links.edge("1", "2"), sch.links.edge("4", "5")]
    assert not up[:, chosen].all()
    assert np.delete(up, chosen, axis=1).all()
    assert not np.array_equal(up[:, chosen[0]], up[:, chosen[1]])  # independent


def test_random_graph_switching_walks_a_family_of_connected_graphs() -> None:
    n = 20
    g = G.ring(n)
    ev = S.RandomGraphSwitching((0.005, 0.05), mean_degree=3, family_size=4, start_s=0.2, stop_s=1.5)
    sch = S.compile_schedule(g, [ev], dt=DT, n_steps=2000, seed=9)
    li = sch.links
    s = sch.up_series(0, 2000)
    e = li.n_edges
    up = s[:, :e]
    assert np.array_equal(up, s[:, e:])  # undirected
    base = np.isin(li.edges[:, 0] * n + li.edges[:, 1], g.edge_array[:, 0] * n + g.edge_array[:, 1])
    assert np.array_equal(up[:200], np.broadcast_to(base, (200, e)))
    assert np.array_equal(up[1500:], np.broadcast_to(base, (500, e)))
    change = np.flatnonzero(np.any(up[1:] != up[:-1], axis=1)) + 1
    assert change[0] == 200 and change[-1] == 1500
    dwell = np.diff(change[:-1])
    assert dwell.min() >= 5 and dwell.max() <= 50
    members = {tuple(up[k]) for k in change[:-1]}
    assert 2 <= len(members) <= 4
    for k in change[:-1]:
        links = li.edges[up[k]]
        assert G.Graph(g.ids, tuple(map(tuple, links.tolist()))).is_connected()
        assert round(up[k].sum()) == round(3 * n / 2)


def test_agent_outage_also_cuts_family_links() -> None:
    ev = S.RandomGraphSwitching((0.01, 0.02), mean_degree=4, family_size=3)
    sch = S.compile_schedule(G.line(10), [ev, S.AgentOutage("5", 0.1)], dt=DT, n_steps=300)
    s = sch.up_series(0, 300)
    li = sch.links
    mine = np.concatenate([li.incoming("5"), li.outgoing("5")])
    assert not s[100:, mine].any()
    assert s[:100, mine].any()


def test_cursor_costs_nothing_between_changes_and_only_moves_forward() -> None:
    sch = S.compile_schedule(G.ring(4), [S.LinkOutage(("1", "2"), 0.5)], dt=DT, n_steps=1000)
    cur = sch.cursor()
    cur.advance(0)
    assert cur.changed is False
    cur.advance(499)
    assert not cur.changed
    cur.advance(500)
    assert cur.changed and not cur.edges_up()[sch.links.edge("1", "2")]
    with pytest.raises(ValueError, match="only moves forward"):
        cur.advance(10)
    assert np.array_equal(sch.up_at(700), cur.advance(700))


def test_validation_names_every_bad_event() -> None:
    evs = [
        S.LinkOutage(("1", "3"), 0.1),  # not an edge of a ring of 4
        S.PeriodicToggle(("1", "2"), 0.0005),  # shorter than dt
        S.AgentOutage("9", 0.1),
        S.LinkOutage(("1", "2"), 0.5, up_s=0.4),
        S.RandomLinkSwitching((0.0018, 0.0012)),  # min above max
    ]
    with pytest.raises(S.ScheduleError) as info:
        S.compile_schedule(G.ring(4), evs, dt=DT, n_steps=1000)
    msgs = info.value.problems
    assert len(msgs) == 5
    assert msgs[0].startswith("events[0] (LinkOutage): link ('1', '3') is not an edge")
    assert "shorter than one control step" in msgs[1]
    assert "unknown agent '9'" in msgs[2]
    assert "up_s = 0.4 must be later than down_s = 0.5" in msgs[3]
    assert "must satisfy 0 < min ≤ max" in msgs[4]


def test_graph_switching_intervals_must_not_overlap() -> None:
    evs = [
        S.RandomGraphSwitching((0.01, 0.02), mean_degree=3, stop_s=0.5),
        S.RandomGraphSwitching((0.01, 0.02), mean_degree=3, start_s=0.4),
    ]
    with pytest.raises(S.ScheduleError, match=r"events\[1\] \(RandomGraphSwitching\) overlaps events\[0\]"):
        S.compile_schedule(G.ring(6), evs, dt=DT, n_steps=1000)


@pytest.mark.parametrize("event", [S.RandomLinkSwitching((0.003, 0.03), down_dwell_s=(0.002, 0.02), start_s=0.105),
                                   S.RandomGraphSwitching((0.005, 0.05), mean_degree=3, start_s=0.105, stop_s=1.7)])
def test_random_switching_is_one_process_whatever_the_control_period(event: S.LinkEvent) -> None:
    """Dwells are drawn in seconds: the links up at 10 ms and at 20 ms steps are those of the 1 ms run at the
    same instants (dwells shorter than a step are seen only when they are the last in it), and at dt = 20 ms the
    dwells of 2-3 ms still switch the links (they once had to hold a whole step)."""
    g = G.random_connected(12, seed=4, mean_degree=3)
    fine = S.compile_schedule(g, [event], dt=0.001, n_steps=2000, seed=5).up_series(0, 2000)
    for m in (10, 20):
        coarse = S.compile_schedule(g, [event], dt=m * 0.001, n_steps=2000 // m, seed=5).up_series(0, 2000 // m)
        assert np.array_equal(coarse, fine[::m]), m
        assert np.any(coarse[1:] != coarse[:-1])


def test_random_switching_of_a_large_graph_keeps_every_dwell_within_its_bounds() -> None:
    """2000 links of a 1000-agent graph switching for 5 s: every up and every down interval of every link
    lasts 5 to 50 steps (the last one of each link may be cut by the end of the run)."""
    g = G.random_connected(1000, seed=0, mean_degree=4)
    sch = S.compile_schedule(g, [S.RandomLinkSwitching((0.005, 0.05))], dt=DT, n_steps=5000)
    up = sch.edges_up_series(0, 5000)
    assert up.shape == (5000, g.m)
    changes = np.flatnonzero(np.diff(up.astype(np.int8), axis=0).T.reshape(-1))  # per link, concatenated
    link, step = np.divmod(changes, 4999)
    for e in range(0, g.m, 97):  # a sample of the links, each over its whole run
        k = step[link == e] + 1
        lengths = np.diff(np.concatenate([[0], k]))
        assert lengths.size > 50 and lengths.min() >= 5 and lengths.max() <= 50, (e, lengths.min(), lengths.max())
    assert 0.3 < up.mean() < 0.7  # up about half the time (equal up and down dwell ranges)
