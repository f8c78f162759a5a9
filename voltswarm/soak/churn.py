"""The churn of a soak (`voltswarm soak`): random agent kills, pauses and link outages drawn from a seed, as the
scenario's ordinary `[[faults]]` and `[[network.events]]` rows.

Pure data: nothing here touches a process. Each kind of churn is a stream of events whose intervals are drawn
uniformly in [every/2, 3·every/2] (mean `every`), each event lasting a time drawn uniformly in its range:

- kill: SIGKILL of an agent's process, restarted `down` later;
- pause: SIGSTOP of an agent's process, SIGCONT `down` later (a hung process);
- link: a link of the communication graph down (both directions), up `down` later.

Rules, so that every disturbance's effect can be told apart and the pilot regulation stays defined:

- the leaders (pinned agents: on the grid, the agents running the PI on the pilot voltage) are never killed or
  paused; the other agents are chosen uniformly;
- one disturbance at a time: an event due while the previous one is not over (a kill is over `after_s` after the
  restart: its new process has to come up), or within `grace_s` after it is over, is postponed to the end of that
  grace time (so at most one agent is out at any time, and a link outage never meets an agent outage);
- no event starts before `start_s` (the scenario's own story is over) or is over less than `grace_s` before
  `end_s` (the run ends quiet, and the summary's end-of-run expectations are decided on a settled swarm).

Times are rounded to the control period, so that the rows say exactly the steps they take effect at.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

KILL, PAUSE, LINK = "kill", "pause", "link"
KINDS = (KILL, PAUSE, LINK)


@dataclass(frozen=True)
class Stream:
    """One kind of churn: a mean interval `every_s` between events (0: none), each lasting a time drawn in
    [down_min_s, down_max_s], and `after_s` more until it is over (a kill: the restarted process coming up)."""

    kind: str
    every_s: float
    down_min_s: float
    down_max_s: float
    after_s: float = 0.0

    @property
    def active(self) -> bool:
        return self.every_s > 0


@dataclass(frozen=True)
class Event:
    """One churn event: `target` (agent-<id> for a kill or pause, the link "a-b") out over [t_s, until_s)."""

    kind: str
    target: str
    t_s: float
    until_s: float
    link: tuple[str, str] | None = None

    def fault_row(self) -> dict[str, object]:
        """A kill or pause as a `[[faults]]` row."""
        return {"target": self.target, "action": self.kind, "t_s": self.t_s, "until_s": self.until_s}

    def link_row(self) -> dict[str, object]:
        """A link outage as a `[[network.events]]` row."""
        assert self.link is not None
        return {"kind": "link_down", "link": list(self.link), "t_s": self.t_s, "up_s": self.until_s}


def min_every_s(stream: Stream, grace_s: float) -> float:
    """The shortest mean interval a stream may have: its shortest interval (every/2) must leave room for its
    longest outage, what follows it (after_s) and the grace time, else its events would pile up behind one another."""
    return 2.0 * (stream.down_max_s + stream.after_s + grace_s)


def plan_churn(streams: Sequence[Stream], *, agents: Sequence[str], links: Sequence[tuple[str, str]], start_s: float,
               end_s: float, grace_s: float, dt: float, seed: int) -> tuple[Event, ...]:
    """Every churn event of a soak, in time order (see the module docstring). `agents`: the agents that may be
    killed or paused (not the leaders); `links`: the links of the communication graph."""
    rng = np.random.default_rng([seed, 0x50A4])  # the churn's own stream, apart from the scenario's draws

    def q(t: float) -> float:  # on the control-period grid
        return round(math.ceil(t / dt - 1e-6) * dt, 9)

    due: list[tuple[float, int, Stream]] = []
    for j, s in enumerate(streams):
        if not s.active or (s.kind == LINK and not links) or (s.kind != LINK and not agents):
            continue
        t = start_s
        while True:
            t += float(rng.uniform(0.5, 1.5)) * s.every_s
            if t >= end_s:
                break
            due.append((t, j, s))
    due.sort(key=lambda d: (d[0], d[1]))
    out: list[Event] = []
    free_at = start_s
    for t, _, s in due:
        t0 = q(max(t, free_at))
        down = float(rng.uniform(s.down_min_s, s.down_max_s))
        t1 = q(t0 + down)
        if t1 <= t0:
            t1 = round(t0 + dt, 9)
        if t1 + s.after_s + grace_s > end_s:
            continue
        if s.kind == LINK:
            a, b = links[int(rng.integers(len(links)))]
            out.append(Event(LINK, f"{a}-{b}", t0, t1, (a, b)))
        else:
            out.append(Event(s.kind, f"agent-{agents[int(rng.integers(len(agents)))]}", t0, t1))
        free_at = t1 + s.after_s + grace_s
    return tuple(out)
