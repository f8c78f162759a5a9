"""The churn of a soak (voltswarm.soak.churn): drawn from the seed, one disturbance at a time, leaders never touched,
inside the window it is given, at the rate asked for."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from voltswarm.soak import churn

AGENTS = ("2", "3", "4")
LINKS = (("1", "2"), ("2", "3"), ("3", "4"), ("1", "4"))
STREAMS = (churn.Stream(churn.KILL, 60.0, 1.0, 5.0, after_s=3.0), churn.Stream(churn.PAUSE, 90.0, 1.5, 3.0),
           churn.Stream(churn.LINK, 30.0, 1.0, 5.0))


def _plan(seed: int, streams: tuple[churn.Stream, ...] = STREAMS, end_s: float = 3600.0) -> tuple[churn.Event, ...]:
    return churn.plan_churn(streams, agents=AGENTS, links=LINKS, start_s=60.0, end_s=end_s, grace_s=2.0, dt=1e-3,
                            seed=seed)


def test_the_same_seed_draws_the_same_churn_and_another_seed_another():
    assert _plan(0) == _plan(0)
    assert _plan(0) != _plan(1)


@pytest.mark.parametrize("seed", range(5))
def test_one_disturbance_at_a_time_inside_the_soak_on_the_control_grid(seed: int):
    events = _plan(seed)
    assert events
    after = {s.kind: s.after_s for s in STREAMS}
    for a, b in itertools.pairwise(events):  # the next starts after the previous is over, and its grace time
        assert b.t_s >= a.until_s + after[a.kind] + 2.0 - 1e-9, (a, b)
    assert events[0].t_s >= 60.0 and events[-1].until_s + after[events[-1].kind] + 2.0 <= 3600.0
    for e in events:
        assert e.t_s == pytest.approx(round(e.t_s / 1e-3) * 1e-3, abs=1e-9) and e.until_s > e.t_s
        lo, hi = {s.kind: (s.down_min_s, s.down_max_s) for s in STREAMS}[e.kind]
        assert lo - 1e-3 <= e.until_s - e.t_s <= hi + 1e-3
        if e.kind == churn.LINK:
            assert e.link in LINKS and e.link_row()["kind"] == "link_down"
        else:  # never the leader, agent 1
            assert e.target in {f"agent-{a}" for a in AGENTS} and e.fault_row()["action"] == e.kind


def test_the_rates_are_the_ones_asked_for_give_or_take_what_waits_for_another_event():
    counts = np.array([[sum(1 for e in _plan(seed) if e.kind == k) for k in churn.KINDS] for seed in range(10)])
    mean = counts.mean(axis=0)
    # an hour after a minute of warm-up: 59 kills, 39 pauses, 118 link outages asked for; the means over ten seeds
    # come within 15 % below (a few events that waited for another slid past the end)
    assert 0.85 * 59 <= mean[0] <= 59.5 and 0.85 * 39 <= mean[1] <= 39.5 and 0.85 * 118 <= mean[2] <= 118.5, mean
    targets = {e.target for seed in range(3) for e in _plan(seed) if e.kind == churn.KILL}
    assert targets == {"agent-2", "agent-3", "agent-4"}


def test_a_stream_too_fast_for_its_outages_is_told_apart_by_its_minimum():
    s = churn.Stream(churn.KILL, 10.0, 1.0, 5.0, after_s=3.0)
    assert churn.min_every_s(s, 2.0) == 20.0  # the shortest interval, half the mean, holds 5 + 3 + 2 s
    assert not churn.Stream(churn.LINK, 0.0, 1.0, 2.0).active
    assert _plan(0, (churn.Stream(churn.LINK, 0.0, 1.0, 2.0),)) == ()
