"""Link events in simulated time, compiled into the set of up links at every control step.

State is kept per directed link (see `links.LinkIndex`) so that an agent's radio can fail one way;
every event except a one-way `AgentOutage` acts on both directions of an undirected link at once, so
without one-way outages a_ij and a_ji are up or down together (the paper's undirected graph).

Combination rule: a link is up at step k iff no event holds it down at k (AND of all events). Each
event compiles into transitions (step, target, ±1) of a per-link "down count"; a link is up when its
count is zero, so events may overlap in any way and their order does not matter.

Times are in seconds and take effect at the first step k with k·dt ≥ t (`voltswarm.timebase.step_at`). Intervals
are half-open: a link "down at t1, up at t2" is down for the steps k1 ≤ k < k2. Every event is
compiled once for a run of `n_steps` steps; `LinkCursor.advance(k)` then costs nothing at steps where
nothing changes and O(changes) otherwise. Random events draw from counter-based hashes (`draws`)
keyed on (seed, event, link, count), so a schedule is a pure function of its inputs. Random dwells are drawn in
seconds, not in steps: the switching is a process of the network, and every control period samples the same one
(each switch takes effect at the first step at or after it; a dwell shorter than dt is seen only if it is the last
in its step).

Events:
- `PeriodicToggle`: from start_s the link's state flips every period_s (50 % duty, cycle 2·period_s),
  down first by default; up again from stop_s. The paper's "link 2–3 dropping packets every 0.1 s" is
  PeriodicToggle(("2", "3"), 0.1, start_s=...).
- `LinkOutage`: a link down from down_s, up again from up_s (never, if None). A link that is down
  from the start and comes up at t is LinkOutage(link, 0.0, t).
- `AgentOutage`: all links of an agent down from down_s (to up_s), both ways or only its
  transmitter ("send") or receiver ("receive"); includes links that only `RandomGraphSwitching` uses.
- `RandomLinkSwitching`: each chosen link (default: every edge of the base graph) independently up
  for a dwell uniform in dwell_s, then down for a dwell uniform in down_dwell_s (default dwell_s), and
  so on, starting up at start_s; up from stop_s.
- `RandomGraphSwitching`: the switched graph of the paper's Theorem 2: a family of `family_size`
  random connected graphs over all agents (mean degree `mean_degree`) is drawn once; from start_s the
  up links are those of one member, and after each dwell (uniform in dwell_s) another
  member, uniform among the others, takes over; the base graph is back from stop_s. Links of the
  family that are not in the base graph exist only during the switching interval. Two such events
  must not overlap in time.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from voltswarm.timebase import check_dt, check_time, step_at, steps_at, steps_floor

from . import draws
from .errors import TopologyError
from .graphs import Graph, random_connected
from .links import LinkIndex

Direction = Literal["both", "send", "receive"]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]


class ScheduleError(TopologyError):
    """One or more link events are invalid; `problems` names each event by its position."""


@dataclass(frozen=True)
class PeriodicToggle:
    """A link whose state flips every period_s (s) from start_s (s) until stop_s (s, None = never)."""

    link: tuple[str, str]
    period_s: float
    start_s: float = 0.0
    stop_s: float | None = None
    start_state: Literal["down", "up"] = "down"


@dataclass(frozen=True)
class LinkOutage:
    """A link down from down_s (s), up again from up_s (s; None = stays down)."""

    link: tuple[str, str]
    down_s: float
    up_s: float | None = None


@dataclass(frozen=True)
class AgentOutage:
    """All links of `agent` down from down_s (s) to up_s (s; None = stays down), in `direction`."""

    agent: str
    down_s: float
    up_s: float | None = None
    direction: Direction = "both"


@dataclass(frozen=True)
class RandomLinkSwitching:
    """Links switching independently: up for U(dwell_s), down for U(down_dwell_s), ... (s)."""

    dwell_s: tuple[float, float]
    links: tuple[tuple[str, str], ...] | None = None
    down_dwell_s: tuple[float, float] | None = None
    start_s: float = 0.0
    stop_s: float | None = None
    seed: int | None = None


@dataclass(frozen=True)
class RandomGraphSwitching:
    """The up links switch among `family_size` random connected graphs every U(dwell_s) s."""

    dwell_s: tuple[float, float]
    mean_degree: float
    family_size: int = 8
    start_s: float = 0.0
    stop_s: float | None = None
    seed: int | None = None


LinkEvent = PeriodicToggle | LinkOutage | AgentOutage | RandomLinkSwitching | RandomGraphSwitching


@dataclass(frozen=True, eq=False)
class LinkSchedule:
    """Compiled link events: transitions (step, target, delta) sorted by step.

    target < E is an undirected edge (both directions), target ≥ E the directed link target − E.
    """

    links: LinkIndex
    base: Graph
    dt: float
    n_steps: int
    steps: NDArray[np.int32]
    targets: NDArray[np.int32]
    deltas: NDArray[np.int8]
    change_steps: IntArray = field(init=False)  # (C,) the distinct steps of the transitions
    change_starts: IntArray = field(init=False)  # (C + 1,) transitions of change_steps[c]: [starts[c], starts[c+1])

    def __post_init__(self) -> None:
        for name in ("steps", "targets", "deltas"):
            getattr(self, name).setflags(write=False)
        cs, first = np.unique(self.steps, return_index=True)
        starts = np.append(first, self.steps.size).astype(np.int64)
        cs = cs.astype(np.int64)
        cs.setflags(write=False)
        starts.setflags(write=False)
        object.__setattr__(self, "change_steps", cs)
        object.__setattr__(self, "change_starts", starts)

    def cursor(self) -> LinkCursor:
        """A fresh cursor at the start of the run (every link up until the first transition)."""
        return LinkCursor(self)

    def up_at(self, k: int) -> BoolArray:
        """The up state of every directed link (2E,) at step k (replays transitions up to k)."""
        return self.cursor().advance(k).copy()

    def window(self, k0: int, size: int) -> tuple[list[list[int | bool]], int]:
        """The link changes [step, directed link, up] with k0 ≤ step < k0 + size, in step and link order, and the
        horizon: the next step at which a link changes after them (the schedule's end if none). What the topology
        controller sends, and what an agent checks it against."""
        steps = self.change_steps
        k1 = k0 + size
        cursor = self.cursor()
        before = cursor.advance(max(0, k0 - 1)).copy() if k0 > 0 else np.ones(self.links.n_links, dtype=bool)
        changes: list[list[int | bool]] = []
        for c in steps[(steps >= k0) & (steps < k1)].tolist():
            after = cursor.advance(c)
            for link in np.flatnonzero(after != before).tolist():
                changes.append([c, link, bool(after[link])])
            before = after.copy()
        later = steps[steps >= k1]
        return changes, int(later[0]) if later.size else self.n_steps

    def up_series(self, k0: int, k1: int) -> BoolArray:
        """Up states (k1 − k0, 2E) of every directed link for steps k0 ≤ k < k1."""
        out = np.empty((max(0, k1 - k0), self.links.n_links), dtype=bool)
        cur = self.cursor()
        marks = [k0, *[int(c) for c in self.change_steps if k0 < c < k1], k1]
        for a, b in itertools.pairwise(marks):
            out[a - k0 : b - k0] = cur.advance(a)
        return out

    def edges_up_series(self, k0: int, k1: int) -> BoolArray:
        """(k1 − k0, E): an undirected edge counts as up when both its directions are up."""
        s = self.up_series(k0, k1)
        e = self.links.n_edges
        return s[:, :e] & s[:, e:]


class LinkCursor:
    """Walks a schedule forward: `advance(k)` returns the up state (2E,) at step k (k never decreasing).

    The returned array is read-only and is updated in place by the next `advance`; copy it to keep it.
    """

    def __init__(self, schedule: LinkSchedule) -> None:
        self._s = schedule
        e = schedule.links.n_edges
        self._cnt_edge = np.zeros(e, dtype=np.int32)
        self._cnt_link = np.zeros(2 * e, dtype=np.int32)
        self._up = np.ones(2 * e, dtype=bool)
        self._view = self._up.view()
        self._view.setflags(write=False)
        self._c = 0  # next change step to apply
        self._k = -1
        self.changed = False  # whether the last advance changed any link

    @property
    def step(self) -> int:
        """The last step advanced to (−1 before the first advance)."""
        return self._k

    def advance(self, k: int) -> BoolArray:
        if k < self._k:
            raise ValueError(f"a LinkCursor only moves forward: asked for step {k} after step {self._k}")
        cs = self._s.change_steps
        c = self._c
        self.changed = bool(c < cs.size and cs[c] <= k)
        if self.changed:
            c2 = c + 1 if (c + 1 >= cs.size or cs[c + 1] > k) else int(np.searchsorted(cs, k, side="right"))
            starts = self._s.change_starts
            self._apply(int(starts[c]), int(starts[c2]))
            self._c = c2
        self._k = k
        return self._view

    def edges_up(self) -> BoolArray:
        """(E,) both directions of each edge up at the current step."""
        e = self._s.links.n_edges
        return self._up[:e] & self._up[e:]

    def _apply(self, a: int, b: int) -> None:
        e = self._s.links.n_edges
        tg = self._s.targets[a:b].astype(np.int64)
        dl = self._s.deltas[a:b].astype(np.int32)
        und = tg < e
        ue = tg[und]
        dirl = tg[~und] - e
        np.add.at(self._cnt_edge, ue, dl[und])
        np.add.at(self._cnt_link, dirl, dl[~und])
        aff = np.unique(np.concatenate([ue, ue + e, dirl]))
        self._up[aff] = (self._cnt_edge[self._s.links.edge_of[aff]] == 0) & (self._cnt_link[aff] == 0)


# ----------------------------------------------------------------------------------------- compile


@dataclass
class _Acc:
    steps: list[IntArray] = field(default_factory=list)
    targets: list[IntArray] = field(default_factory=list)
    deltas: list[IntArray] = field(default_factory=list)

    def add(self, steps: IntArray | int, targets: IntArray | int, delta: IntArray | int) -> None:
        s, t, d = np.broadcast_arrays(np.asarray(steps), np.asarray(targets), np.asarray(delta))
        self.steps.append(s.reshape(-1).astype(np.int64))
        self.targets.append(t.reshape(-1).astype(np.int64))
        self.deltas.append(d.reshape(-1).astype(np.int64))


def _interval(start_s: float, stop_s: float | None, dt: float, n_steps: int) -> tuple[int, int]:
    check_time(start_s, "start_s")
    k0 = step_at(start_s, dt)
    if stop_s is None:
        return k0, max(k0, n_steps)
    check_time(stop_s, "stop_s")
    if stop_s <= start_s:
        raise ValueError(f"stop_s = {stop_s!r} must be later than start_s = {start_s!r}")
    return k0, max(k0, min(step_at(stop_s, dt), n_steps))  # nothing after the run is compiled


MAX_DWELLS = 10**8  # random dwells one event may draw: (its duration / its shortest dwell), per link


def _dwell_s(dwell: tuple[float, float], what: str, span_s: float) -> tuple[float, float]:
    """(min, max) of a dwell in seconds, checked; a dwell may be shorter than dt (several switches then fall in one
    control step, and the step sees the last)."""
    if not (isinstance(dwell, tuple | list) and len(dwell) == 2):
        raise ValueError(f"{what} must be a pair (min, max) of seconds; got {dwell!r}")
    lo_s, hi_s = (check_time(v, what) for v in dwell)
    if not 0.0 < lo_s <= hi_s:
        raise ValueError(f"{what} = {tuple(dwell)!r} must satisfy 0 < min ≤ max")
    if span_s / lo_s > MAX_DWELLS:
        raise ValueError(f"{what} = {tuple(dwell)!r}: a minimum of {lo_s!r} s would draw more than {MAX_DWELLS:.0e} "
                         f"dwells over the event's {span_s:g} s; lengthen the minimum or shorten the event")
    return lo_s, hi_s


def _check_link(link: object) -> tuple[str, str]:
    if not (isinstance(link, tuple | list) and len(link) == 2 and all(isinstance(a, str) for a in link)):
        raise ValueError(f"a link is a pair of agent ids such as ('2', '3'); got {link!r}")
    return (link[0], link[1])


def _event_keys(evs: Sequence[LinkEvent], seed: int, problems: list[str]) -> list[int]:
    """The draw key of each event: its own seed's, or one derived from (seed, its position)."""
    key = draws.seed_key(seed)
    keys: list[int] = []
    for i, ev in enumerate(evs):
        own = getattr(ev, "seed", None)
        try:
            keys.append(draws.subkey(key, i) if own is None else draws.seed_key(own))
        except ValueError as exc:
            problems.append(f"events[{i}] ({type(ev).__name__}): seed: {exc}")
            keys.append(0)
    return keys


def _families(evs: Sequence[LinkEvent], graph: Graph, keys: list[int], problems: list[str]
              ) -> dict[int, list[IntArray]]:
    """The family of random graphs of every RandomGraphSwitching event, by event position."""
    families: dict[int, list[IntArray]] = {}
    for i, ev in enumerate(evs):
        if isinstance(ev, RandomGraphSwitching):
            try:
                families[i] = _family(ev, graph, keys[i])
            except ValueError as exc:
                problems.append(f"events[{i}] (RandomGraphSwitching): {exc}")
    return families


def _link_universe(graph: Graph, families: dict[int, list[IntArray]]) -> tuple[LinkIndex, IntArray, BoolArray]:
    """The links of the base graph and of every random family: (index, edge keys i·n + j, in the base graph)."""
    n = graph.n
    extra = np.unique(np.concatenate([np.zeros(0, np.int64), *[k for f in families.values() for k in f]]))
    links = LinkIndex.from_graph(graph, np.stack([extra // n, extra % n], axis=1))
    all_keys = links.edges[:, 0] * n + links.edges[:, 1]
    base_keys = graph.edge_array[:, 0] * n + graph.edge_array[:, 1]
    return links, all_keys, np.isin(all_keys, base_keys)


def compile_schedule(
    graph: Graph,
    events: Sequence[LinkEvent] = (),
    *,
    dt: float,
    n_steps: int,
    seed: int = 0,
) -> LinkSchedule:
    """Compile link events on `graph` for steps 0 ≤ k < n_steps of dt (s) each.

    Events without their own seed draw from a key derived from (seed, position in `events`).
    Raises ScheduleError naming every invalid event (`events[i] (Kind): problem`).
    """
    dt = check_dt(dt)
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 0:
        raise ValueError(f"n_steps must be an integer ≥ 0; got {n_steps!r}")
    evs = list(events)
    problems: list[str] = []
    keys = _event_keys(evs, seed, problems)
    families = _families(evs, graph, keys, problems)  # pass 1: their links join the link universe
    links, all_keys, in_base = _link_universe(graph, families)
    acc = _Acc()
    intervals: list[tuple[int, int, int]] = []
    for i, ev in enumerate(evs):
        try:
            if isinstance(ev, RandomGraphSwitching):
                if i in families:
                    k0, k1 = _random_graph(ev, families[i], links, all_keys, in_base, keys[i], dt, n_steps, acc)
                    intervals.append((k0, k1, i))
            else:
                _compile_one(ev, links, in_base, keys[i], dt, n_steps, acc)
        except ValueError as exc:
            problems.append(f"events[{i}] ({type(ev).__name__}): {exc}")
    intervals.sort()
    for (_, e0, i0), (s1, _, i1) in itertools.pairwise(intervals):
        if s1 < e0:
            problems.append(f"events[{i1}] (RandomGraphSwitching) overlaps events[{i0}] in time; make them disjoint")
    if problems:
        raise ScheduleError(problems)
    if intervals and not in_base.all():
        acc.add(0, np.flatnonzero(~in_base), 1)  # links only in a family exist only while it switches
    return _assemble(acc, links, graph, dt, n_steps)


def _compile_one(ev: LinkEvent, links: LinkIndex, in_base: BoolArray, key: int, dt: float, n_steps: int,
                 acc: _Acc) -> None:
    if isinstance(ev, PeriodicToggle):
        _periodic(ev, links, dt, n_steps, acc)
    elif isinstance(ev, LinkOutage):
        a, b = _check_link(ev.link)
        _outage(links.edge(a, b), ev.down_s, ev.up_s, dt, acc)
    elif isinstance(ev, AgentOutage):
        _agent_outage(ev, links, dt, acc)
    elif isinstance(ev, RandomLinkSwitching):
        _random_links(ev, links, in_base, key, dt, n_steps, acc)
    else:
        raise ValueError(f"not a link event: {ev!r}")


def _assemble(acc: _Acc, links: LinkIndex, graph: Graph, dt: float, n_steps: int) -> LinkSchedule:
    """The transitions before n_steps, sorted by step (stable: the order of the events is kept)."""
    steps = np.concatenate([np.zeros(0, np.int64), *acc.steps])
    targets = np.concatenate([np.zeros(0, np.int64), *acc.targets])
    deltas = np.concatenate([np.zeros(0, np.int64), *acc.deltas])
    keep = steps < n_steps
    order = np.argsort(steps[keep], kind="stable")
    return LinkSchedule(links=links, base=graph, dt=dt, n_steps=n_steps, steps=steps[keep][order].astype(np.int32),
                        targets=targets[keep][order].astype(np.int32), deltas=deltas[keep][order].astype(np.int8))


def _periodic(ev: PeriodicToggle, links: LinkIndex, dt: float, n_steps: int, acc: _Acc) -> None:
    a, b = _check_link(ev.link)
    e = links.edge(a, b)
    p = check_time(ev.period_s, "period_s")
    if steps_floor(p, dt) < 1:
        raise ValueError(f"period_s = {p!r} s is shorter than one control step dt = {dt!r} s")
    if ev.start_state not in ("down", "up"):
        raise ValueError(f"start_state must be 'down' or 'up'; got {ev.start_state!r}")
    _, k1 = _interval(ev.start_s, ev.stop_s, dt, n_steps)
    t_end = k1 * dt
    offset = 0 if ev.start_state == "down" else 1
    count = max(0, math.ceil((t_end - ev.start_s) / p) + 1)
    t = ev.start_s + (np.arange(count) + offset) * p
    ks = steps_at(t, dt)
    ks = ks[ks < k1]
    acc.add(ks, e, np.where(np.arange(ks.size) % 2 == 0, 1, -1))
    if ks.size % 2 == 1:
        acc.add(k1, e, -1)


def _outage(target: int, down_s: float, up_s: float | None, dt: float, acc: _Acc) -> None:
    check_time(down_s, "down_s")
    acc.add(step_at(down_s, dt), target, 1)
    if up_s is not None:
        check_time(up_s, "up_s")
        if up_s <= down_s:
            raise ValueError(f"up_s = {up_s!r} must be later than down_s = {down_s!r}")
        acc.add(step_at(up_s, dt), target, -1)


def _agent_outage(ev: AgentOutage, links: LinkIndex, dt: float, acc: _Acc) -> None:
    i = links.agent(ev.agent)
    e = links.n_edges
    if ev.direction == "both":
        targets = np.flatnonzero((links.edges[:, 0] == i) | (links.edges[:, 1] == i))
    elif ev.direction == "send":
        targets = links.outgoing(i) + e
    elif ev.direction == "receive":
        targets = links.incoming(i) + e
    else:
        raise ValueError(f"direction must be 'both', 'send' or 'receive'; got {ev.direction!r}")
    check_time(ev.down_s, "down_s")
    acc.add(step_at(ev.down_s, dt), targets, 1)
    if ev.up_s is not None:
        check_time(ev.up_s, "up_s")
        if ev.up_s <= ev.down_s:
            raise ValueError(f"up_s = {ev.up_s!r} must be later than down_s = {ev.down_s!r}")
        acc.add(step_at(ev.up_s, dt), targets, -1)


def _random_links(
    ev: RandomLinkSwitching, links: LinkIndex, in_base: BoolArray, key: int, dt: float, n_steps: int, acc: _Acc
) -> None:
    k0, k1 = _interval(ev.start_s, ev.stop_s, dt, n_steps)
    span_s = max(0.0, (k1 - k0) * dt)
    up_lo, up_hi = _dwell_s(ev.dwell_s, "dwell_s", span_s)
    dn_lo, dn_hi = _dwell_s(ev.down_dwell_s or ev.dwell_s, "down_dwell_s", span_s)
    if ev.links is None:
        edges = np.flatnonzero(in_base)
    else:
        edges = np.array([links.edge(*_check_link(lk)) for lk in ev.links], dtype=np.int64)
        if np.unique(edges).size != edges.size:
            raise ValueError("links lists the same link twice")
    if edges.size == 0 or k1 <= k0:
        return
    n = links.n_agents
    link_keys = links.edges[edges, 0] * n + links.edges[edges, 1]
    mean = (up_lo + up_hi + dn_lo + dn_hi) / 4.0
    width = int(min(span_s / mean * 1.25 + 8, span_s / min(up_lo, dn_lo) + 2))
    width += width % 2  # even, so that every chunk of columns starts with an up dwell
    block = max(1, 2_000_000 // width)
    lo = np.where(np.arange(width) % 2 == 0, up_lo, dn_lo)
    rng = np.where(np.arange(width) % 2 == 0, up_hi - up_lo, dn_hi - dn_lo)
    sign = np.where(np.arange(width) % 2 == 0, 1, -1)  # even toggles go down, odd ones up
    t_start = max(float(ev.start_s), 0.0)
    for b0 in range(0, edges.size, block):
        sel = np.arange(b0, min(edges.size, b0 + block))
        start = np.full(sel.size, t_start)
        flips = np.zeros(sel.size, dtype=np.int64)
        col0 = 0
        while sel.size:
            cols = np.arange(col0, col0 + width)
            u = draws.uniform(key, draws.DWELL, link_keys[sel][:, None], cols[None, :])
            t_s = start[:, None] + np.cumsum(lo + u * rng, axis=1)  # switch times (s), whatever dt
            t = steps_at(t_s, dt)
            valid = t < k1
            rows = np.broadcast_to(sel[:, None], t.shape)
            acc.add(t[valid], edges[rows[valid]], np.broadcast_to(sign, t.shape)[valid])
            flips[sel - b0] += valid.sum(axis=1)
            more = t[:, -1] < k1
            start, sel = t_s[more, -1], sel[more]
            col0 += width  # width is even, so parity of the columns is preserved
        down = np.flatnonzero(flips % 2 == 1) + b0
        acc.add(k1, edges[down], -1)


def _family(ev: RandomGraphSwitching, graph: Graph, key: int) -> list[IntArray]:
    if isinstance(ev.family_size, bool) or not isinstance(ev.family_size, int) or ev.family_size < 1:
        raise ValueError(f"family_size must be an integer ≥ 1; got {ev.family_size!r}")
    n = graph.n
    out = []
    for f in range(ev.family_size):
        g = random_connected(graph.ids, seed=draws.subkey(key, f), mean_degree=ev.mean_degree)
        out.append(g.edge_array[:, 0] * n + g.edge_array[:, 1])
    return out


def _random_graph(
    ev: RandomGraphSwitching,
    family: list[IntArray],
    links: LinkIndex,
    all_keys: IntArray,
    in_base: BoolArray,
    key: int,
    dt: float,
    n_steps: int,
    acc: _Acc,
) -> tuple[int, int]:
    k0, k1 = _interval(ev.start_s, ev.stop_s, dt, n_steps)
    lo, hi = _dwell_s(ev.dwell_s, "dwell_s", max(0.0, (k1 - k0) * dt))
    if k1 <= k0:
        return k0, k1
    f = len(family)
    member = np.stack([np.isin(all_keys, fk) for fk in family])  # (F, E)
    count = int((k1 - k0) * dt / lo) + 2
    dwell = lo + (hi - lo) * draws.uniform(key, draws.DWELL, np.arange(count))  # s, whatever dt
    starts = np.concatenate([[k0], steps_at(max(float(ev.start_s), 0.0) + np.cumsum(dwell), dt)])
    starts = starts[starts < k1]
    m0 = int(draws.integers(key, draws.PICK, 0, f - 1, 0))
    if f > 1:
        hops = draws.integers(key, draws.PICK, 1, f - 1, np.arange(1, starts.size))
        seq = (m0 + np.concatenate([[0], np.cumsum(hops)])) % f
    else:
        seq = np.full(starts.size, m0)
    acc.add(k0, np.flatnonzero(~member[seq[0]]), 1)
    diffs: dict[tuple[int, int], tuple[IntArray, IntArray]] = {}
    for s, a, b in zip(starts[1:].tolist(), seq[:-1].tolist(), seq[1:].tolist(), strict=True):
        if (a, b) not in diffs:
            diffs[(a, b)] = (np.flatnonzero(member[a] & ~member[b]), np.flatnonzero(~member[a] & member[b]))
        went_down, came_up = diffs[(a, b)]
        acc.add(s, went_down, 1)
        acc.add(s, came_up, -1)
    acc.add(k1, np.flatnonzero(~member[seq[-1]]), -1)
    extra = np.flatnonzero(~in_base)
    acc.add(k0, extra, -1)
    acc.add(k1, extra, 1)
    return k0, k1
