"""The channel model applied in each agent's receive path: delay, loss, sample-and-hold, noisy weights.

Per directed link l (sender j → receiver i, see `links.LinkIndex`), at control steps k (t = k·dt):

- Publishing: a sender publishes its state x_j(k) at the steps with k % c == 0, c = comm_period_s/dt
  (every step by default). `ChannelPlan.publishes(k)` says when; both engines use it.
- Delay: the packet sent at step s arrives at step s + d_l, d_l = ceil(delay/dt) whole steps (never
  shorter than asked). With d_l = 0 the sample of step k is seen at step k. Delays are uniform
  (`delay_s`), drawn per directed link uniformly in `random_delay_s` (τ_ij ≠ τ_ji in general), and/or
  set per link by `link_delays` (both directions, or one way); later settings override earlier ones.
- Link state: a packet is dropped if its link is down at its arrival step (a link outage also loses
  the packets in flight on it). The up state comes from `schedule.LinkCursor` (or from link commands).
- Loss: a packet that arrives on an up link is lost with probability p, decided by a counter-based draw
  keyed on (seed, sender, receiver, send time in µs): the same packet has the same fate in every engine,
  and a packet sent at the same time has it whatever the control period.
- Sample and hold: the receiver keeps the last delivered sample of each neighbour and its send step.
  A packet older than the held one (possible only in real time) is counted but does not replace it.
- Weight: a_ij(k) = 1 + ε_ij(k) if link l is up at k and its held sample is fresh, else 0 (the paper's
  time-varying graph). Fresh: delivered at most `hold_steps` steps ago (the receiver's own clock: the
  step it arrived, not the sender's stamp), or ever delivered if hold_steps is None. A link that comes
  back after an outage thus counts only from its first new packet on, not with the sample it held from
  before (which, after a graph redraw, can be seconds old). ε is uniform in [−x, x) (x = `noise`, a
  fraction: 0.1 = ±10 %), redrawn every communication period and keyed on (seed, undirected pair, the
  period's start time in µs), so the noise is the same process at every control period; a_ij(k) = a_ji(k)
  whenever both directions are up, and a_ij ≥ 0 because x ≤ 1. With hold_steps None the held sample survives an
  outage: when the link comes back, the old sample is used (with its send step) until a new one arrives.
- Counters per directed link: sent (packets that reached their arrival step), delivered, dropped_loss,
  dropped_down, rejected (malformed messages, per-agent path only), late (arrived after their arrival
  step: real-time only). sent = delivered + dropped_loss + dropped_down.

Two paths, one set of decisions. `NetworkChannel` steps all links of the network at once (the
in-process engine): a ring buffer of the states published in the last 2^⌈log2(d_max+1)⌉ steps, stored
component-major as (dim, depth·N), and per-link held samples; a step costs a few array operations over
the 2E links and touches only the links that deliver.
`Receiver` is one agent's link layer (each agent process): messages (sender, step, x) arrive one by one
in any order, are buffered until their arrival step and then go through the same decisions. Every
random decision is a pure function of (seed, link, step) (see `draws`), never of processing order, so
for a seed both paths give bit-identical views and counters.

With the default `ChannelConfig()` (no delay, loss or noise, c = 1) and all links up, the channel is an
exact pass-through: at step k every neighbour's sample is x_j(k), sent at k, with weight 1.0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from voltswarm.timebase import check_dt, steps_at, steps_exact

from . import draws
from .errors import TopologyError
from .links import LinkIndex

BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


class ChannelError(TopologyError):
    """The channel configuration is invalid; `problems` names each field."""


@dataclass(frozen=True)
class LinkDelay:
    """The delay (s) of the link a–b in both directions, or only a → b if one_way."""

    a: str
    b: str
    delay_s: float
    one_way: bool = False


@dataclass(frozen=True)
class ChannelConfig:
    """What the emulated network does to packets; the defaults are an exact pass-through.

    delay_s: uniform delay of every link (s, ≥ 0); random_delay_s: (min, max) s, a delay drawn per
    directed link (overrides delay_s); link_delays: per-link delays (override both);
    loss_probability: p in [0, 1]; comm_period_s: publishing period (s, a whole multiple of dt;
    None = every control step); noise: x in [0, 1], a_ij = 1 + U[−x, x) (0.1 = ±10 %); hold_s: how long
    (s) a delivered sample counts (None = until the next one, however long that takes).
    """

    delay_s: float = 0.0
    random_delay_s: tuple[float, float] | None = None
    link_delays: tuple[LinkDelay, ...] = ()
    loss_probability: float = 0.0
    comm_period_s: float | None = None
    noise: float = 0.0
    hold_s: float | None = None

    @property
    def is_pass_through(self) -> bool:
        return (self.delay_s == 0.0 and self.random_delay_s is None and not self.link_delays
                and self.loss_probability == 0.0 and self.comm_period_s is None and self.noise == 0.0
                and self.hold_s is None)


@dataclass(frozen=True)
class CommCounters:
    """Packet counts; sent = delivered + dropped_loss + dropped_down; rejected and late apart."""

    sent: int = 0
    delivered: int = 0
    dropped_loss: int = 0
    dropped_down: int = 0
    rejected: int = 0
    late: int = 0

    @property
    def dropped(self) -> int:
        return self.dropped_loss + self.dropped_down

    def as_dict(self) -> dict[str, int]:
        """The `comm` block of summary.json: sent, delivered, dropped, rejected."""
        return {"sent": self.sent, "delivered": self.delivered, "dropped": self.dropped, "rejected": self.rejected}

    def __add__(self, other: CommCounters) -> CommCounters:
        return CommCounters(*(getattr(self, f) + getattr(other, f) for f in _COUNTER_FIELDS))


_COUNTER_FIELDS = ("sent", "delivered", "dropped_loss", "dropped_down", "rejected", "late")


def _num(value: object, what: str, lo: float, hi: float, problems: list[str]) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        problems.append(f"{what} = {value!r}: must be a finite number")
        return 0.0
    if not lo <= value <= hi:
        problems.append(f"{what} = {value!r}: must lie in [{lo:g}, {hi:g}]")
        return 0.0
    return float(value)


def _delay_steps(delay_s: FloatArray | float, dt: float) -> IntArray:
    return steps_at(delay_s, dt)


@dataclass(frozen=True, eq=False)
class ChannelPlan:
    """A channel configuration compiled for a link index, dt (s) and seed: per-link delays in steps."""

    links: LinkIndex
    dt: float
    key: int
    delay_steps: IntArray  # (2E,) per directed link
    comm_period: int  # c: senders publish at steps k with k % c == 0
    loss_probability: float
    noise: float
    hold_steps: int | None = None  # a delivered sample counts for this many steps after it arrived (None: forever)
    max_delay: int = field(init=False)
    uniform_delay: int | None = field(init=False)  # the common delay if all links share one
    dt_us: int = field(init=False)  # dt in whole µs: the time counter of the loss and noise draws

    def __post_init__(self) -> None:
        dt_us = round(self.dt * 1e6)
        if dt_us < 1 or abs(self.dt * 1e6 - dt_us) > 1e-6:
            raise ChannelError([f"dt = {self.dt!r} s must be a whole number of microseconds (the channel's draws are "
                                "keyed on time in µs)"])
        object.__setattr__(self, "dt_us", dt_us)
        d = np.array(self.delay_steps, dtype=np.int64)
        d.setflags(write=False)
        object.__setattr__(self, "delay_steps", d)
        object.__setattr__(self, "max_delay", int(d.max()) if d.size else 0)
        same = d.size == 0 or bool(np.all(d == d[0]))
        object.__setattr__(self, "uniform_delay", (int(d[0]) if d.size else 0) if same else None)

    @classmethod
    def build(cls, links: LinkIndex, config: ChannelConfig, *, dt: float, seed: int = 0) -> ChannelPlan:
        """Compile `config`; raises ChannelError naming every invalid field."""
        dt = check_dt(dt)
        key = draws.seed_key(seed)
        problems: list[str] = []
        delay = np.full(links.n_links, _num(config.delay_s, "delay_s", 0.0, math.inf, problems))
        if config.random_delay_s is not None:
            rd = config.random_delay_s
            if not (isinstance(rd, tuple | list) and len(rd) == 2):
                problems.append(f"random_delay_s = {rd!r}: must be a pair (min, max) of seconds")
            else:
                lo = _num(rd[0], "random_delay_s[0]", 0.0, math.inf, problems)
                hi = _num(rd[1], "random_delay_s[1]", 0.0, math.inf, problems)
                if hi < lo:
                    problems.append(f"random_delay_s = {tuple(rd)!r}: min must not exceed max")
                u = draws.uniform(key, draws.DELAY, draws.pair(links.sender, links.receiver))
                delay = lo + (hi - lo) * u
        for pos, ld in enumerate(config.link_delays):
            where = f"link_delays[{pos}]"
            d = _num(ld.delay_s, f"{where}.delay_s", 0.0, math.inf, problems)
            try:
                if ld.one_way:
                    delay[links.directed(ld.a, ld.b)] = d
                else:
                    e = links.edge(ld.a, ld.b)
                    delay[[e, e + links.n_edges]] = d
            except ValueError as exc:
                problems.append(f"{where}: {exc}")
        p = _num(config.loss_probability, "loss_probability", 0.0, 1.0, problems)
        x = _num(config.noise, "noise", 0.0, 1.0, problems)
        c = 1
        if config.comm_period_s is not None:
            try:
                c = steps_exact(_num(config.comm_period_s, "comm_period_s", 0.0, math.inf, problems), dt,
                                "comm_period_s")
            except ValueError as exc:
                problems.append(str(exc))
        hold = None
        if config.hold_s is not None:
            h = _num(config.hold_s, "hold_s", 0.0, math.inf, problems)
            hold = int(steps_at(h, dt)) if math.isfinite(h) else None
        if problems:
            raise ChannelError(problems)
        return cls(links, dt, key, _delay_steps(delay, dt), c, p, x, hold)

    def fresh(self, k: int, arrived: IntArray) -> BoolArray:
        """Whether held samples that arrived at steps `arrived` (−1: none yet) still count at step k."""
        if self.hold_steps is None:
            return arrived >= 0
        return (arrived >= 0) & (k - arrived <= self.hold_steps)

    def publishes(self, k: int) -> bool:
        """Whether senders publish their state at step k."""
        return k % self.comm_period == 0

    def lost(self, sender: IntArray, receiver: IntArray, sent_step: ArrayLike) -> BoolArray:
        """Loss decisions of packets (agent indices sender → receiver, send step): True = lost."""
        if self.loss_probability <= 0.0:
            return np.zeros(np.broadcast_shapes(np.shape(sender), np.shape(sent_step)), dtype=bool)
        t_us = np.asarray(sent_step, dtype=np.int64) * self.dt_us
        return draws.uniform(self.key, draws.LOSS, draws.pair(sender, receiver), t_us) < self.loss_probability

    def lost_one(self, sender: int, receiver: int, sent_step: int) -> bool:
        """`lost` of one packet (agent indices), in pure Python: the same decision."""
        if self.loss_probability <= 0.0:
            return False
        u = draws.uniform_one(self.key, draws.LOSS, (sender << 32) | receiver, sent_step * self.dt_us)
        return u < self.loss_probability

    def noise_time(self, k: int) -> int:
        """The counter of step k's weight noise: the start of its communication period, in µs."""
        return (k - k % self.comm_period) * self.dt_us

    def weights(self, sender: IntArray, receiver: IntArray, k: int) -> FloatArray:
        """a_ij(k) = 1 + ε for links that are up and have delivered; ε symmetric in (i, j)."""
        if self.noise <= 0.0:
            return np.ones(np.shape(sender))
        u = draws.uniform(self.key, draws.NOISE, draws.pair(np.minimum(sender, receiver), np.maximum(sender, receiver)),
                          self.noise_time(k))
        return 1.0 + self.noise * (2.0 * u - 1.0)

    def weight_one(self, sender: int, receiver: int, k: int) -> float:
        """`weights` of one link (agent indices), in pure Python: the same value."""
        if self.noise <= 0.0:
            return 1.0
        lo, hi = min(sender, receiver), max(sender, receiver)
        u = draws.uniform_one(self.key, draws.NOISE, (lo << 32) | hi, self.noise_time(k))
        return 1.0 + self.noise * (2.0 * u - 1.0)


_A = TypeVar("_A", bound=NDArray[Any])


def _ro(a: _A) -> _A:
    v = a.view()
    v.setflags(write=False)
    return v


@dataclass(frozen=True, eq=False)
class ReceiverView:
    """What agent `agent` sees at step k, one row per incoming link (in increasing sender index).

    samples (m, dim): the last delivered x_j (zeros if none); sent_step (m,): its send step (−1 if
    none); weights (m,): a_ij(k), 0 if the link is down at k or its held sample is not fresh;
    up (m,): the link state at k.
    """

    step: int
    agent: str
    senders: tuple[str, ...]
    links: IntArray
    samples: FloatArray
    sent_step: IntArray
    weights: FloatArray
    up: BoolArray


@dataclass(frozen=True, eq=False)
class NetworkView:
    """What every agent sees at step k, one row per directed link l (sender[l] → receiver[l]).

    Same fields as ReceiverView over all 2E links. The arrays are read-only views of the channel's
    state, valid until its next `advance`; copy what you keep. For agents.consensus.SwarmView use
    (n_agents, receiver, samples, weights).
    """

    step: int
    links: LinkIndex
    samples: FloatArray
    sent_step: IntArray
    weights: FloatArray
    up: BoolArray

    @property
    def sender(self) -> IntArray:
        return self.links.sender

    @property
    def receiver(self) -> IntArray:
        return self.links.receiver

    @property
    def n_agents(self) -> int:
        return self.links.n_agents

    def for_agent(self, agent: str) -> ReceiverView:
        """The rows of one receiver, as its `Receiver` would report them (copies)."""
        idx = self.links.incoming(agent)
        return ReceiverView(
            self.step, agent, tuple(self.links.ids[j] for j in self.links.sender[idx]), idx,
            self.samples[idx].copy(), self.sent_step[idx].copy(), self.weights[idx].copy(), self.up[idx].copy(),
        )

    def weight_matrix(self) -> FloatArray:
        """A (N, N) with A[i, j] = a_ij(k) (receiver i, sender j), for L(k) = graphs.laplacian(A)."""
        a = np.zeros((self.n_agents, self.n_agents))
        a[self.links.receiver, self.links.sender] = self.weights
        return a


def _check_dim(dim: int) -> None:
    if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
        raise ValueError(f"the state width dim must be an integer ≥ 1; got {dim!r}")


class NetworkChannel:
    """All links at once, for the in-process engine. Call `advance(k, x, up)` for k = k0, k0+1, ..."""

    def __init__(self, plan: ChannelPlan, dim: int = 2) -> None:
        _check_dim(dim)
        self.plan = plan
        n_l, n = plan.links.n_links, plan.links.n_agents
        self.dim = dim
        self._depth = 1 << plan.max_delay.bit_length()  # a power of two > max delay
        self._ring = np.zeros((dim, self._depth * n))  # published x_j(s) at [:, (s mod depth)·N + j]
        self._xt = np.zeros((dim, n_l))  # held samples, component-major (fast gathers)
        self._sent_step = np.full(n_l, -1, dtype=np.int64)
        self._arrived = np.full(n_l, -1, dtype=np.int64)  # step the held sample arrived (−1: none yet)
        self._w = np.zeros(n_l)
        self._up = np.ones(n_l, dtype=bool)
        self._count = {f: np.zeros(n_l, dtype=np.int64) for f in ("sent", "delivered", "dropped_loss", "dropped_down")}
        self._k0: int | None = None
        self._k = -1
        self._all = np.ones(n_l, dtype=bool)
        self._phase = plan.delay_steps % plan.comm_period  # packets arrive on l at k ≡ d_l (mod c)

    def advance(self, k: int, x: ArrayLike, up: ArrayLike) -> NetworkView:
        """Publish x (N, dim) = every agent's state at step k (if `plan.publishes(k)`), deliver the
        packets arriving at k on links up at k (`up`, (2E,) bool), and return the view at k."""
        if self._k0 is None:
            if k < 0:
                raise ValueError(f"steps start at 0 or later; got {k}")
            self._k0 = k
        elif k != self._k + 1:
            raise ValueError(f"NetworkChannel.advance must be called for consecutive steps: {self._k} then {k}")
        plan, links = self.plan, self.plan.links
        xa = np.asarray(x, dtype=np.float64)
        if xa.shape != (links.n_agents, self.dim):
            raise ValueError(f"x must have shape ({links.n_agents}, {self.dim}); got {xa.shape}")
        ua = np.asarray(up, dtype=bool)
        if ua.shape != (links.n_links,):
            raise ValueError(f"up must have one entry per directed link, shape ({links.n_links},); got {ua.shape}")
        self._up[:] = ua
        depth, n = self._depth, links.n_agents
        if plan.publishes(k):
            slot = (k & (depth - 1)) * n
            self._ring[:, slot : slot + n] = xa.T
        arrive = self._arrivals(k)
        if arrive is not None:
            c = self._count
            s = k - plan.delay_steps  # (2E,) send step of what arrives now on each link
            on = ua & arrive
            c["sent"] += arrive
            c["dropped_down"] += arrive & ~ua
            if plan.loss_probability > 0.0:
                live = np.flatnonzero(on)
                lost = np.zeros_like(on)
                lost[live] = plan.lost(links.sender[live], links.receiver[live], s[live])
                c["dropped_loss"] += lost
                on &= ~lost
            c["delivered"] += on
            ok = np.flatnonzero(on)  # only the delivered links are touched below
            s_ok = s[ok]
            flat = links.sender[ok] + (s_ok & (depth - 1)) * n
            for comp in range(self.dim):
                self._xt[comp, ok] = self._ring[comp][flat]
            self._sent_step[ok] = s_ok
            self._arrived[ok] = k
        act = ua & plan.fresh(k, self._arrived)
        if plan.noise > 0.0:
            idx = np.flatnonzero(act)
            self._w[:] = 0.0
            self._w[idx] = plan.weights(links.sender[idx], links.receiver[idx], k)
        else:
            np.copyto(self._w, act, casting="unsafe")
        self._k = k
        return NetworkView(k, links, _ro(self._xt.T), _ro(self._sent_step), _ro(self._w), _ro(self._up))

    def _arrivals(self, k: int) -> BoolArray | None:
        """Links on which a packet sent at a publishing step s ≥ k0 arrives at k = s + d_l (None: none)."""
        plan = self.plan
        assert self._k0 is not None
        if plan.uniform_delay is not None:
            s0 = k - plan.uniform_delay
            return self._all if (s0 >= self._k0 and plan.publishes(s0)) else None
        started = k - plan.max_delay >= self._k0  # every link's send step is ≥ k0
        if plan.comm_period == 1:
            return self._all if started else (k - plan.delay_steps >= self._k0)
        mask = self._phase == k % plan.comm_period
        if not started:
            mask &= k - plan.delay_steps >= self._k0
        return mask if mask.any() else None

    def link_counters(self) -> dict[str, IntArray]:
        """Per directed link counts (2E,) of sent, delivered, dropped_loss, dropped_down (copies)."""
        return {f: c.copy() for f, c in self._count.items()}

    def counters(self) -> CommCounters:
        """Totals over all links (rejected and late are 0 in this path)."""
        return CommCounters(**{f: int(c.sum()) for f, c in self._count.items()})

    def counters_by_agent(self) -> dict[str, CommCounters]:
        """Totals per receiving agent."""
        links = self.plan.links
        per = {f: np.bincount(links.receiver, weights=c, minlength=links.n_agents) for f, c in self._count.items()}
        return {a: CommCounters(**{f: int(v[i]) for f, v in per.items()}) for i, a in enumerate(links.ids)}


_BOOL = np.dtype(np.bool_)
_INTEGER = (int, np.integer)
FOREVER = 2**62  # `Receiver.forget`: no sample counts again until the neighbour is back


class Receiver:
    """One agent's link layer: `receive` messages in any order, then `advance(k, up)` every step.

    Its per-link state is kept in Python lists: an agent process steps one receiver with two or three links
    every control period, where each numpy call on so few numbers costs more than the arithmetic (docs/concepts/swarm.md,
    Speed).
    """

    def __init__(self, plan: ChannelPlan, agent: str, dim: int = 2) -> None:
        _check_dim(dim)
        links = plan.links
        self.plan = plan
        self.agent = agent
        self.dim = dim
        self._me = links.agent(agent)
        self.links = links.incoming(self._me)
        self._links_l = [int(lk) for lk in self.links]
        self._snd_l = [int(j) for j in links.sender[self.links]]  # for the loss and noise draws
        self.senders = tuple(links.ids[j] for j in self._snd_l)
        self._pos = {a: p for p, a in enumerate(self.senders)}
        self._delay_l = [int(d) for d in plan.delay_steps[self.links]]
        m = len(self._links_l)
        self._pending: list[dict[int, list[float]]] = [{} for _ in range(m)]
        self._n_pending = 0
        self._x = [[0.0] * dim for _ in range(m)]
        self._sent_step = [-1] * m
        self._arrived = [-1] * m  # step the held sample arrived (−1: none, or forgotten)
        self._fresh = [0] * m  # a sample counts only if sent at or after this step (see forget)
        self._count = {f: [0] * m for f in ("sent", "delivered", "dropped_loss", "dropped_down")}
        self.rejected = 0
        self.late = 0
        self.last_rejection: str | None = None
        self._k: int | None = None
        self._ua: list[bool] = [True] * m  # the link states of the last step
        self._w: list[float] | None = None  # the weights of the last step (None: to be computed)
        self._lists: tuple[list[list[float]], list[float]] | None = None  # take()'s answer while nothing changes
        # the steady path of `_step`: while the link states are those of the last step (`_up_raw`, their bytes), no
        # packet is due and no held sample expires before `_quiet_until`, the last step's answer holds
        self._next_due = FOREVER  # the earliest step at which a pending packet is due
        self._quiet_until = -1
        self._up_raw = b""

    def receive(self, sender: object, step: object, x: object) -> bool:
        """Take one message (sender id, send step, state x (dim,)); False if rejected as malformed."""
        pos = self._pos.get(sender) if isinstance(sender, str) else None
        if pos is None:
            return self._reject(f"sender {sender!r} is not a neighbour of agent {self.agent!r}")
        if isinstance(step, bool) or not isinstance(step, _INTEGER) or step < 0:
            return self._reject(f"step {step!r} from {sender!r} is not an integer ≥ 0")
        if isinstance(x, np.ndarray):
            x = x.tolist() if x.ndim == 1 else None
        try:
            xs = [float(v) for v in x] if isinstance(x, list | tuple) else []
        except (TypeError, ValueError):
            xs = []
        if len(xs) != self.dim or not all(map(math.isfinite, xs)):
            return self._reject(f"state from {sender!r} at step {step} is not {self.dim} finite numbers")
        s = int(step)
        if s in self._pending[pos]:
            return self._reject(f"duplicate message from {sender!r} for step {s}")
        self._pending[pos][s] = xs
        self._n_pending += 1
        self._next_due = min(self._next_due, s + self._delay_l[pos])
        self._quiet_until = min(self._quiet_until, self._next_due)
        return True

    def awaited(self, k: int, k0: int = 0) -> list[tuple[str, int]]:
        """(sender, send step) of the messages due at step k that have not been received: every sender
        publishes at the steps s ≥ k0 with s % c == 0, and its packet on link l is due at s + d_l, so in
        lockstep (where every message is sent) these must be in before `advance(k)`."""
        c = self.plan.comm_period
        out = []
        for pos, d in enumerate(self._delay_l):
            s = k - d
            if s >= k0 and s % c == 0 and s not in self._pending[pos]:
                out.append((self.senders[pos], s))
        return out

    def forget(self, sender: str, fresh_from: int) -> None:
        """A neighbour left (its process died or hangs): its held sample no longer counts (a_ij = 0) until one it
        sent at step ≥ fresh_from is delivered (FOREVER: not before another call sets a step)."""
        pos = self._pos[sender]
        self._arrived[pos] = -1
        self._fresh[pos] = fresh_from
        self._w, self._lists, self._quiet_until = None, None, -1

    @property
    def delays(self) -> tuple[int, ...]:
        """The delay in steps of each incoming link, in `senders` order."""
        return tuple(self._delay_l)

    def delay_of(self, sender: str) -> int:
        """The delay in steps of the link from `sender` to this agent."""
        return self._delay_l[self._pos[sender]]

    def _reject(self, problem: str) -> bool:
        self.rejected += 1
        self.last_rejection = problem
        return False

    def advance(self, k: int, up: ArrayLike) -> ReceiverView:
        """Deliver what arrives at step k on the incoming links and return the view at k.

        `up`: the state at k of this agent's incoming links ((m,) bool, in `self.links` order) or of
        every directed link ((2E,) bool). Steps must be consecutive from the first call.
        """
        w = self._step(k, up)
        x = np.array(self._x, dtype=np.float64).reshape(len(self._links_l), self.dim)
        return ReceiverView(k, self.agent, self.senders, self.links, x, np.array(self._sent_step, dtype=np.int64),
                            np.array(w, dtype=np.float64), np.array(self._ua, dtype=bool))

    def take(self, k: int, up: ArrayLike) -> tuple[list[list[float]], list[float]]:
        """`advance`, returning only what a controller steps on: the samples [[x1, x2], ...] and the weights
        a_ij, as lists (the per-step path of an agent process; the lists are this receiver's, do not change them).
        """
        w = self._step(k, up)
        if self._lists is None:
            self._lists = ([list(x) for x in self._x], list(w))
        return self._lists

    def _step(self, k: int, up: ArrayLike) -> list[float]:
        """Deliver the packets due at k; the weights a_ij(k) (the link states in `_ua`)."""
        if self._k is not None and k != self._k + 1:
            raise ValueError(f"Receiver.advance must be called for consecutive steps: {self._k} then {k}")
        raw = up.tobytes() if type(up) is np.ndarray and up.dtype is _BOOL else None  # (a builtin dtype is one object)
        if k < self._quiet_until and raw == self._up_raw and self._w is not None:
            self._k = k  # nothing changed since the last step (most steps)
            return self._w
        w = self._step_full(k, up, raw is not None and raw == self._up_raw and self._k is not None)
        self._up_raw = raw if raw is not None else b""
        self._quiet_until = self._next_change(k) if raw is not None and self.plan.noise == 0.0 else -1
        return w

    def _next_change(self, k: int) -> int:
        """After step k: the first step at which a packet is due or a held sample expires (the weights may change)."""
        hold = self.plan.hold_steps
        if hold is None:
            return self._next_due
        held = [a for a in self._arrived if a >= 0 and a + hold >= k]  # those that still count at k
        return min(self._next_due, min(held) + hold + 1 if held else FOREVER)

    def _step_full(self, k: int, up: ArrayLike, same_up: bool = False) -> list[float]:
        """`_step` when something may have changed; `same_up`: the link states are the last step's (`_ua` holds)."""
        if not same_up:
            m, n_links = len(self._links_l), self.plan.links.n_links
            ua = np.asarray(up, dtype=bool)
            if ua.shape != (m,) and ua.shape == (n_links,):
                every = ua.tolist()
                self._ua = [every[lk] for lk in self._links_l]
            elif ua.shape == (m,):
                self._ua = ua.tolist()
            else:
                raise ValueError(f"up must have shape ({m},) or ({n_links},); got {ua.shape}")
        if self._n_pending:
            delay = self._delay_l
            due = []
            for pos, pend in enumerate(self._pending):
                if pend:
                    last = k - delay[pos]
                    due += [(pos, s) for s in (sorted(pend) if len(pend) > 1 else pend) if s <= last]
            if due:
                self._deliver(k, due, self._ua)
            self._next_due = min((s + delay[pos] for pos, pend in enumerate(self._pending) for s in pend),
                                 default=FOREVER)
        self._k = k
        hold, arrived = self.plan.hold_steps, self._arrived
        act = [u and a >= 0 and (hold is None or k - a <= hold) for u, a in zip(self._ua, arrived, strict=True)]
        if self.plan.noise > 0.0:  # one draw per live link
            weight, me = self.plan.weight_one, self._me
            w = [weight(self._snd_l[p], me, k) if on else 0.0 for p, on in enumerate(act)]
        else:
            w = [1.0 if on else 0.0 for on in act]
        if w != self._w:  # the weights change with a delivery, a link state or an expiry (a new sample: `_deliver`)
            self._lists = None
        self._w = w
        return w

    def _deliver(self, k: int, due: list[tuple[int, int]], up: list[bool]) -> None:
        """The packets due at k, in order of link and send step: counted, dropped or taken."""
        lossy, lost_one, snd, me = self.plan.loss_probability > 0.0, self.plan.lost_one, self._snd_l, self._me
        c = self._count
        self._n_pending -= len(due)
        for pos, s in due:
            ls = lossy and lost_one(snd[pos], me, s)
            xs = self._pending[pos].pop(s)
            c["sent"][pos] += 1
            if s + self._delay_l[pos] < k:
                self.late += 1
            if not up[pos]:
                c["dropped_down"][pos] += 1
            elif ls:
                c["dropped_loss"][pos] += 1
            else:
                c["delivered"][pos] += 1
                if s > self._sent_step[pos]:
                    self._x[pos] = xs
                    self._sent_step[pos] = s
                    self._arrived[pos] = k if s >= self._fresh[pos] else -1
                    self._lists = None

    def link_counters(self) -> dict[str, IntArray]:
        """Per incoming link counts (m,) of sent, delivered, dropped_loss, dropped_down (copies)."""
        return {f: np.array(c, dtype=np.int64) for f, c in self._count.items()}

    @property
    def counters(self) -> CommCounters:
        return CommCounters(**{f: sum(c) for f, c in self._count.items()}, rejected=self.rejected, late=self.late)
