"""An agent's link layer takes only the link states of the run's plan: the topology controller's windows and syncs
are checked against the plan's changes of the agent's incoming links (`voltswarm.agents.node.LinkLayer`)."""

from __future__ import annotations

from pathlib import Path

from voltswarm.agents.node import LinkLayer
from voltswarm.engines.swarm.configs import WINDOW, components
from voltswarm.runtime import wire
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]


def _layer(agent: str = "2") -> tuple[LinkLayer, object]:
    """Agent 2's link layer on paper-s2 at 1 ms for 4 s (the link to agent 3 toggles every 0.1 s), and the plan."""
    plan = load_plan(ROOT / "scenarios/paper-s2.toml", ["controller.control_period_s=0.001", "scenario.duration_s=4"])
    cfg = components(plan)[f"agent-{agent}"]
    return LinkLayer(plan.channel, agent, planned=cfg.links), plan


def test_the_topology_controllers_windows_are_taken_and_a_window_the_plan_does_not_have_is_not():
    link, plan = _layer()
    sched = plan.schedule
    mine = set(link.receiver.links.tolist())
    first, horizon = sched.window(0, WINDOW)
    assert link.command(wire.LinkChanges(horizon, [c for c in first if c[1] in mine])) is None
    assert link.horizon == horizon and link.changes  # the link to agent 3 toggles in the first window
    up = link.at(horizon - 1).copy()
    # the forgery of issue 27: "no change before step 4000" would freeze the toggling link
    assert link.command(wire.LinkChanges(4000, [])) == wire.UNPLANNED
    assert link.horizon == horizon
    nxt, h2 = sched.window(horizon, WINDOW)
    ours = [c for c in nxt if c[1] in mine]
    assert ours, "the link to agent 3 toggles in the second window too"
    flipped = [[k, lk, not u] for k, lk, u in ours]
    assert link.command(wire.LinkChanges(h2, flipped)) == wire.UNPLANNED
    assert link.command(wire.LinkChanges(h2, ours[1:])) == wire.UNPLANNED  # one change left out
    other = next(lk for lk in range(plan.links.n_links) if lk not in mine)
    assert link.command(wire.LinkChanges(h2, [*ours, [horizon, other, False]])) == wire.UNPLANNED  # not its link
    assert link.horizon == horizon and (link.at(horizon - 1) == up).all()
    assert link.command(wire.LinkChanges(h2, ours)) is None and link.horizon == h2


def test_a_sync_must_give_the_plans_link_states_at_its_step():
    link, plan = _layer()
    sched = plan.schedule
    mine = set(link.receiver.links.tolist())
    k = 1234
    up = sched.up_at(k)
    down = sorted(lk for lk in mine if not up[lk])
    _, horizon = sched.window(k + 1, WINDOW)
    changes = [c for c in sched.window(k + 1, horizon - k - 1)[0] if c[1] in mine]
    wrong = sorted(mine - set(down))[:1]
    assert link.sync(wire.LinkSync(k, wrong, horizon, changes)) == wire.UNPLANNED
    assert link.synced == -1 and link.horizon == 0
    assert link.sync(wire.LinkSync(k, down, horizon, changes)) is None
    assert link.synced == k and link.horizon == horizon
    assert [bool(link.at(k)[lk]) for lk in sorted(mine)] == [bool(up[lk]) for lk in sorted(mine)]
