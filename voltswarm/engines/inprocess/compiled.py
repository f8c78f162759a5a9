"""The compiled path of the in-process engine for the double-integrator plant: link schedule, channel and
law of every agent stepped by one numba kernel, many control steps per call.

It does what the vectorized path does (`topology.schedule.LinkCursor`, `topology.channel.NetworkChannel`,
`agents.controller.ControllerGroup` with the law's `_update`), in the same order and with the same
floating-point operations, so both give the same bits; `tests/integration/test_engines.py` checks it
against the per-agent path (one `AgentController` and `Receiver` per agent, the swarm's) on every shipped
double-integrator scenario and every law. What makes it fast:

- one call advances up to a trace row, so Python runs once per row, not once per step;
- a step touches only the links up now, not every link a random-graph family could use (for 1000 agents:
  about 4000 of 36 000), and their data lie side by side (gathered, in increasing link order, whenever
  the schedule changes them), so that a step streams through memory instead of missing the cache;
- counter-based draws (`topology.draws`: splitmix64) are recomputed in the kernel, bit for bit;
- packets on links that are down are only counted, and in closed form (sent − delivered − lost).

The neighbour sums skip links whose weight is 0, which numpy's bincount adds as ±0: the running sum of
finite terms starting at +0.0 is the same either way.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
from numpy.typing import NDArray

from voltswarm.agents.laws import DapiLaw, DroopOnly, FixedGainLaw, Law, PaperLaw, SafeguardedLaw
from voltswarm.scenario.plan import RunPlan
from voltswarm.topology import draws
from voltswarm.topology.channel import CommCounters

F64 = NDArray[np.float64]
FuncT = TypeVar("FuncT", bound=Callable[..., Any])
njit = cast(Callable[[FuncT], FuncT], numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy"))

PAPER, SAFEGUARDED, FIXED, DAPI = 0, 1, 2, 3
_U30, _U27, _U31, _U11 = (np.uint64(v) for v in (30, 27, 31, 11))
_M1, _M2, _G = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB), np.uint64(0x9E3779B97F4A7C15)
_SCALE = 1.0 / 9007199254740992.0


def compiled_law(law: Law) -> bool:
    """Whether the kernel has this law (the built-in ones; a plugin's runs on the vectorized path)."""
    return type(law) in (PaperLaw, SafeguardedLaw, FixedGainLaw, DapiLaw, DroopOnly)


def law_params(law: Law) -> tuple[int, F64]:
    """The kernel's law code and its parameters (8 floats); ValueError for a law it does not know."""
    p = np.zeros(8)
    if isinstance(law, PaperLaw):
        p[:2] = law.gain
        return PAPER, p
    if isinstance(law, SafeguardedLaw):
        p[:5] = (*law.gain, law.rho_cap_c, law.deadzone, law.k_d)
        return SAFEGUARDED, p
    if isinstance(law, FixedGainLaw):
        p[:4] = (*law.gain, law.k, 1.0 if law.normalize else 0.0)
        return FIXED, p
    if isinstance(law, DapiLaw):
        p[:2] = (law.k_a, law.k_p)
        return DAPI, p
    if isinstance(law, DroopOnly):  # never active: the kernel never calls it
        return -1, p
    raise ValueError(f"the compiled path has no kernel for law {type(law).__qualname__}")


@njit
def _mix(z: np.uint64) -> np.uint64:
    """draws._mix on one 64-bit integer, compiled (draws works on numpy arrays, which a kernel cannot call)."""
    z = z ^ (z >> _U30)
    z = z * _M1
    z = z ^ (z >> _U27)
    z = z * _M2
    return z ^ (z >> _U31)


@njit
def _uniform2(head: np.uint64, c1: int, c2: int) -> float:
    """draws.uniform(key, stream, c1, c2) from head = _mix(key ^ stream·golden)."""
    h = _mix((head + _G) ^ np.uint64(c1))
    h = _mix((h + _G) ^ np.uint64(c2))
    return float(h >> _U11) * _SCALE


@njit
def _minimum(a: float, b: float) -> float:
    return a if (a <= b or np.isnan(a)) else b


@njit
def _maximum(a: float, b: float) -> float:
    return a if (a >= b or np.isnan(a)) else b


@njit
def _law1(code: int, p: F64, x1: float, x2: float, rho: float, n1: float, n2: float, p1: float, p2: float, s: float,
          dt: float) -> tuple[float, float, float]:
    """(x1, x2, ρ) after one step of the law's model: each law's `_update1` on floats, operation for operation."""
    if code == PAPER:
        v = (n1 + p1) * p[0] + (n2 + p2) * p[1]
        u = -rho * v
        rho_new = rho + dt * v * v
    elif code == SAFEGUARDED:
        cap = p[2] / (p[1] * dt)
        linked = s > 0.0
        sn = s if linked else 1.0
        v = (n1 + p1) / sn * p[0] + (n2 + p2) / sn * p[1]
        r = _minimum(rho, cap)
        u = -r * v if linked else -p[4] * x2
        d = _maximum(0.0, abs(v) - p[3])
        rho_dot = d * d if linked else 0.0
        rho_new = _minimum(r + dt * rho_dot, cap)
    elif code == FIXED:
        z1, z2 = n1 + p1, n2 + p2
        if p[3] != 0.0:
            sn = s if s > 0.0 else 1.0
            z1, z2 = z1 / sn, z2 / sn
        u = -p[2] * (z1 * p[0] + z2 * p[1])
        rho_new = p[2]
    else:  # DAPI: first order, x2 is the rate
        r = -p[0] * n1 - p[1] * p1
        return x1 + dt * r, r, 0.0
    return x1 + dt * x2 + 0.5 * dt * dt * u, x2 + dt * u, rho_new


@njit
def _law(code: int, p: F64, x1: float, x2: float, rho: float, n1: float, n2: float, p1: float, p2: float, s: float,
         dt: float, nsub: int) -> tuple[float, float, float]:
    """(x1, x2, ρ) after a control period: `_LawBase._update`, nsub = law.substeps(dt) steps of `_law1`."""
    if nsub == 1:
        return _law1(code, p, x1, x2, rho, n1, n2, p1, p2, s, dt)
    h = dt / nsub
    z1, z2 = n1 + p1, n2 + p2
    a1, a2 = x1, x2
    for _ in range(nsub):
        x1, x2, rho = _law1(code, p, x1, x2, rho, z1 + s * (x1 - a1), z2 + s * (x2 - a2), 0.0, 0.0, s, h)
    return x1, x2, rho


@njit
def _apply_changes(k: int, c: int, change_steps: NDArray[np.int64], change_starts: NDArray[np.int64],
                   targets: NDArray[np.int32], deltas: NDArray[np.int8], edge_of: NDArray[np.int64],
                   cnt_edge: NDArray[np.int32], cnt_link: NDArray[np.int32], up: NDArray[np.bool_]) -> int:
    """LinkCursor.advance(k): the transitions of the change steps ≤ k from change c on; the next change."""
    e = cnt_edge.size
    while c < change_steps.size and change_steps[c] <= k:
        for t in range(change_starts[c], change_starts[c + 1]):
            tg = targets[t]
            if tg < e:
                cnt_edge[tg] += deltas[t]
            else:
                cnt_link[tg - e] += deltas[t]
        for t in range(change_starts[c], change_starts[c + 1]):
            tg = np.int64(targets[t])
            a = tg if tg < e else tg - e
            b = tg + e if tg < e else tg - e
            up[a] = cnt_edge[edge_of[a]] == 0 and cnt_link[a] == 0
            up[b] = cnt_edge[edge_of[b]] == 0 and cnt_link[b] == 0
        c += 1
    return c


@njit
def _rebuild(up: NDArray[np.bool_], m_old: int, links: Any, xt: F64, arrived: NDArray[np.int64], cur: Any) -> int:
    """The links up now, in increasing order, gathered into the compact arrays `cur` (their held samples and
    arrival steps written back to the full arrays first, for the links of the old list); how many."""
    sender, receiver, delay, phase = links
    c_link, c_send, c_recv, c_delay, c_phase, c_xt, c_arr = cur
    for q in range(m_old):
        lk = c_link[q]
        xt[lk, 0], xt[lk, 1], arrived[lk] = c_xt[q, 0], c_xt[q, 1], c_arr[q]
    m = 0
    for lk in range(up.size):
        if up[lk]:
            c_link[m], c_send[m], c_recv[m], c_delay[m], c_phase[m] = lk, sender[lk], receiver[lk], delay[lk], phase[lk]
            c_xt[m, 0], c_xt[m, 1], c_arr[m] = xt[lk, 0], xt[lk, 1], arrived[lk]
            m += 1
    return m


@njit
def _receive(k: int, x: F64, comm: int, dt_us: int, loss: float, noise: float, hold: int, heads: NDArray[np.uint64],
             ring: F64, counts: NDArray[np.int64], cur: Any, m: int, z: F64) -> None:
    """NetworkChannel.advance and the neighbour sums on the m links up (the compact arrays `cur`, in increasing
    link order): z[i] = (ζ_i,1, ζ_i,2, Σ_j a_ij)."""
    _, c_send, c_recv, c_delay, c_phase, c_xt, c_arr = cur
    depth = ring.shape[0]
    z[:, :] = 0.0
    kc = k % comm
    t_noise = (k - kc) * dt_us  # ChannelPlan.noise_time
    for q in range(m):
        s = k - c_delay[q]
        if c_phase[q] == kc and s >= 0:  # s is a publishing step: s ≡ 0 (mod comm)
            if loss > 0.0 and _uniform2(heads[0], (c_send[q] << 32) | c_recv[q], s * dt_us) < loss:
                counts[1] += 1
            else:
                counts[0] += 1
                slot = s & (depth - 1)
                c_xt[q, 0] = ring[slot, c_send[q], 0]
                c_xt[q, 1] = ring[slot, c_send[q], 1]
                c_arr[q] = k
        if c_arr[q] >= 0 and (hold < 0 or k - c_arr[q] <= hold):
            w = 1.0
            if noise > 0.0:
                a, b = c_send[q], c_recv[q]
                lo, hi = (a, b) if a < b else (b, a)
                w = 1.0 + noise * (2.0 * _uniform2(heads[1], (lo << 32) | hi, t_noise) - 1.0)
            i = c_recv[q]
            z[i, 0] += w * (x[i, 0] - c_xt[q, 0])
            z[i, 1] += w * (x[i, 1] - c_xt[q, 1])
            z[i, 2] += w


@njit
def _diverged(x: F64) -> bool:
    for i in range(x.shape[0]):
        for d in range(2):
            if not np.isfinite(x[i, d]) or abs(x[i, d]) > 1e6:
                return True
    return False


@njit
def _steps(k0: int, k1: int, ints: NDArray[np.int64], x: F64, rho: F64, x1_ref: F64, refs: F64,
           agents: Any, law: int, lp: F64, dt: float, nsub: int, k_act: int, active_law: bool, links: Any, comm: int,
           dt_us: int, loss: float, noise: float, hold: int, heads: NDArray[np.uint64], ring: F64, xt: F64,
           arrived: NDArray[np.int64], counts: NDArray[np.int64], up: NDArray[np.bool_], cur: Any,
           sched: Any, z: F64) -> int:
    """Steps k0 ≤ k < k1; the number done (fewer if the states diverged: |x| > 1e6 or not finite)."""
    has_ref, iota = agents
    change_steps, change_starts, targets, deltas, edge_of, cnt_edge, cnt_link = sched
    n, depth = x.shape[0], ring.shape[0]
    for k in range(k0, k1):
        c = ints[0]
        ints[0] = _apply_changes(k, c, change_steps, change_starts, targets, deltas, edge_of, cnt_edge, cnt_link, up)
        if ints[0] != c or ints[1] < 0:
            ints[1] = _rebuild(up, max(ints[1], 0), links, xt, arrived, cur)
        if k % comm == 0:
            ring[k & (depth - 1)] = x
        _receive(k, x, comm, dt_us, loss, noise, hold, heads, ring, counts, cur, ints[1], z)
        if active_law and k >= k_act:
            for i in range(n):
                if has_ref[i]:
                    x1_ref[i] = refs[k - k0]
                x1, x2 = x[i, 0], x[i, 1]
                p1 = iota[i] * (x1 - x1_ref[i])
                p2 = iota[i] * (x2 - 0.0)
                x[i, 0], x[i, 1], rho[i] = _law(law, lp, x1, x2, rho[i], z[i, 0], z[i, 1], p1, p2, z[i, 2] + iota[i], dt,
                                                nsub)
        if _diverged(x):
            return k - k0 + 1
    return k1 - k0


class Compiled:
    """The double-integrator agents, the schedule and the channel of a plan, in arrays the kernel steps."""

    def __init__(self, plan: RunPlan) -> None:
        if plan.grid is not None:
            raise ValueError("the compiled path runs the double-integrator plant only")
        cfgs = [a.controller for a in plan.agents]
        first = cfgs[0]
        refs = {id(c.reference): c.reference for c in cfgs if c.reference is not None}
        if len(refs) > 1 or any(c.leader is not None for c in cfgs):
            raise ValueError("the compiled path needs one reference profile shared by the pinned agents")
        self.profile = next(iter(refs.values()), None)
        ch, sch, links = plan.channel, plan.schedule, plan.schedule.links
        self.plan, self.dt, n = plan, plan.dt, len(cfgs)
        self.law, self.lp = law_params(first.law)
        self.nsub = first.law.substeps(plan.dt)
        self.k_act, self.active_law = first.k_activation, first.law.secondary
        self.has_ref = np.array([c.reference is not None for c in cfgs])
        self.iota = np.array([c.iota for c in cfgs])
        self.x1_ref = np.array([c.reference.at_step(0, c.dt) if c.reference is not None else 0.0 for c in cfgs])
        a0 = first.law.init_state(n)
        self.x, self.rho = a0.x.copy(), a0.rho.copy()
        self.sender, self.receiver = links.sender.astype(np.int64), links.receiver.astype(np.int64)
        self.delay = ch.delay_steps.astype(np.int64)
        self.phase = self.delay % ch.comm_period  # link l delivers at the steps k ≡ d_l (mod comm period)
        self.heads = np.array([draws.hash64(ch.key, draws.LOSS), draws.hash64(ch.key, draws.NOISE)], dtype=np.uint64)
        depth = 1 << ch.max_delay.bit_length()
        self.ring = np.zeros((depth, n, 2))
        nl = links.n_links
        self.xt = np.zeros((nl, 2))
        self.arrived = np.full(nl, -1, dtype=np.int64)
        self.counts = np.zeros(2, dtype=np.int64)  # delivered, lost
        self.up = np.ones(nl, dtype=bool)
        i64 = [np.zeros(nl, dtype=np.int64) for _ in range(5)]
        self.cur = (*i64, np.zeros((nl, 2)), np.full(nl, -1, dtype=np.int64))  # the links up, compact (see _rebuild)
        self.ints = np.array([0, -1], dtype=np.int64)  # next schedule change, length of the up list (−1: build it)
        self.sched = (sch.change_steps.astype(np.int64), sch.change_starts.astype(np.int64),
                      np.ascontiguousarray(sch.targets), np.ascontiguousarray(sch.deltas),
                      links.edge_of.astype(np.int64), np.zeros(links.n_edges, dtype=np.int32),
                      np.zeros(nl, dtype=np.int32))
        self.z = np.zeros((n, 3))
        self.ints[0] = _apply_changes(0, 0, *self.sched, self.up)  # the links at step 0, as the first row shows
        self.k = 0

    def advance(self, m: int) -> int:
        """Steps k, ..., k + m − 1; the number done (fewer if the states diverged)."""
        k0, k1 = self.k, self.k + m
        prof = self.profile
        refs = np.array([prof.at_step(k, self.dt) for k in range(k0, k1)]) if prof is not None else np.zeros(m)
        ch = self.plan.channel
        done = _steps(k0, k1, self.ints, self.x, self.rho, self.x1_ref, refs, (self.has_ref, self.iota), self.law,
                      self.lp, self.dt, self.nsub, self.k_act, self.active_law,
                      (self.sender, self.receiver, self.delay, self.phase),
                      ch.comm_period, ch.dt_us, ch.loss_probability, ch.noise,
                      -1 if ch.hold_steps is None else ch.hold_steps,
                      self.heads, self.ring, self.xt, self.arrived, self.counts, self.up, self.cur, self.sched, self.z)
        self.k += done
        return done

    def arrays(self) -> tuple[F64, F64, F64, F64]:
        """x (N, 2), ρ (N,), V_n (N,: nan, no grid) and x1_ref (N,)."""
        return self.x, self.rho, np.full(len(self.rho), np.nan), self.x1_ref

    def counters(self) -> CommCounters:
        """Totals as NetworkChannel counts them; sent in closed form: the publishing steps s ≥ 0 whose packet
        arrived by the last step done, s + d_l ≤ k − 1."""
        last = self.k - 1 - self.delay
        c = self.plan.channel.comm_period
        sent = int(np.where(last >= 0, last // c + 1, 0).sum())
        delivered, lost = int(self.counts[0]), int(self.counts[1])
        return CommCounters(sent=sent, delivered=delivered, dropped_loss=lost, dropped_down=sent - delivered - lost)
