"""What every consensus law shares: agent states, neighbour views, ζ̄ (eqs. 21, 24-26), the exact step.

Units. The agent state is x = [x1, x2] with x1 = ΔQ/α in per unit (α in var per pu, so x1 = 1 means
a change of α var) and x2 = dx1/dt in pu/s; the input u = dx2/dt is in pu/s². Per unit is a choice
that matters: the adaptive law is not scale-invariant (docs/notes/adaptive-law.md §2).

Two views of the same information, one computation. `NeighbourView` is what one agent i receives
in a step: samples x_j as delivered by the channel layer (already delayed or held), weights a_ij,
its pinning ι_i and the reference x_r. `SwarmView` is the same for N agents at once as a list of
directed links (receiver, sample, weight), so that a step of 1000 agents is a few vectorized
operations. The per-agent path converts to a one-agent `SwarmView`, so both paths run the same code.

Every object here is immutable (frozen dataclasses holding read-only copies of their arrays, compared
by identity); a step returns new objects and never changes its inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
Num = Any  # a float (one agent) or an (N,) float array (N agents)


def _frozen(a: ArrayLike, shape: tuple[int, ...], what: str) -> NDArray[np.float64]:
    """A read-only float copy of `a`, checked to have `shape`."""
    arr: NDArray[np.float64] = np.array(a, dtype=float)
    if arr.size == 0 and 0 in shape:
        arr = arr.reshape(shape)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}; got {arr.shape}")
    arr.setflags(write=False)
    return arr


def _check_weights(w: Array, what: str) -> None:
    """Every weight finite and ≥ 0 (one pass: NaN fails `>=`, inf fails the finite sum)."""
    if w.size and not (bool((w >= 0.0).all()) and math.isfinite(float(w.sum()))):
        raise ValueError(f"{what} must be finite and ≥ 0; got min {np.min(w)!r}")


@dataclass(frozen=True, eq=False)
class AgentState:
    """One agent: x = [x1 (pu), x2 (pu/s)], gain ρ (dimensionless), u applied over the last step (pu/s²)."""

    x: Array = field(default_factory=lambda: np.zeros(2))
    rho: float = 0.0
    u: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _frozen(self.x, (2,), "AgentState.x"))
        object.__setattr__(self, "rho", float(self.rho))
        object.__setattr__(self, "u", float(self.u))

    def as_swarm(self) -> SwarmState:
        return SwarmState(self.x[None, :], np.array([self.rho]), np.array([self.u]))


@dataclass(frozen=True, eq=False)
class SwarmState:
    """N agents: x (N, 2) rows [x1 pu, x2 pu/s], ρ (N,), u (N,) in pu/s² applied over the last step."""

    x: Array
    rho: Array
    u: Array

    def __post_init__(self) -> None:
        x = np.asarray(self.x)
        if x.ndim != 2:
            raise ValueError(f"SwarmState.x must have shape (N, 2); got {x.shape}")
        n = x.shape[0]
        object.__setattr__(self, "x", _frozen(x, (n, 2), "SwarmState.x"))
        object.__setattr__(self, "rho", _frozen(self.rho, (n,), "SwarmState.rho"))
        object.__setattr__(self, "u", _frozen(self.u, (n,), "SwarmState.u"))

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    @classmethod
    def zeros(cls, n: int, rho0: float = 0.0) -> SwarmState:
        return cls(np.zeros((n, 2)), np.full(n, float(rho0)), np.zeros(n))

    def agent(self, i: int) -> AgentState:
        return AgentState(self.x[i], float(self.rho[i]), float(self.u[i]))


@dataclass(frozen=True, eq=False)
class SwarmView:
    """What N agents received in one step, as directed links.

    Link e delivers to agent `receiver[e]` the sample `samples[e]` (2,) of a neighbour's x, as the
    channel layer delivered it (delayed, held, possibly noisy), with weight `weights[e]` = a_ij ≥ 0
    (0 = link down). `iota` (N,) is ι_i ≥ 0 (1 for agents that see the reference, eq. 26) and
    `x_ref` (N, 2) the reference x_r each pinned agent sees (rows of unpinned agents are ignored);
    a (2,) x_ref is broadcast to every agent.
    """

    n: int
    receiver: NDArray[np.int64]
    samples: Array
    weights: Array
    iota: Array
    x_ref: Array

    def __post_init__(self) -> None:
        n = int(self.n)
        if n < 1:
            raise ValueError(f"SwarmView.n must be ≥ 1; got {n}")
        recv = np.array(self.receiver, dtype=np.int64).reshape(-1)
        if recv.size and (recv.min() < 0 or recv.max() >= n):
            raise ValueError(f"SwarmView.receiver must lie in [0, {n}); got [{recv.min()}, {recv.max()}]")
        recv.setflags(write=False)
        e = recv.size
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "receiver", recv)
        object.__setattr__(self, "samples", _frozen(self.samples, (e, 2), "SwarmView.samples"))
        object.__setattr__(self, "weights", _frozen(self.weights, (e,), "weights"))
        object.__setattr__(self, "iota", _frozen(np.broadcast_to(self.iota, (n,)), (n,), "iota"))
        object.__setattr__(self, "x_ref", _frozen(np.broadcast_to(self.x_ref, (n, 2)), (n, 2), "x_ref"))
        _check_weights(self.weights, "SwarmView.weights (a_ij)")
        _check_weights(self.iota, "SwarmView.iota (ι_i)")

    @classmethod
    def of_channel(cls, n: int, receiver: NDArray[np.int64], samples: Array, weights: Array, iota: Array,
                   x_ref: Array) -> SwarmView:
        """A view of arrays that are already what the fields require (a channel's read-only link arrays,
        iota (N,) and x_ref (N, 2) owned by the caller): no copies and no checks, for the per-step path."""
        view = object.__new__(cls)
        for name, value in (("n", n), ("receiver", receiver), ("samples", samples), ("weights", weights),
                            ("iota", iota), ("x_ref", x_ref)):
            object.__setattr__(view, name, value)
        return view

    @classmethod
    def from_dense(
        cls,
        weights: ArrayLike,
        sent: ArrayLike,
        iota: ArrayLike = 0.0,
        x_ref: ArrayLike = (0.0, 0.0),
    ) -> SwarmView:
        """From a weight matrix W (N, N), W[i, j] = a_ij, and the samples `sent` (N, 2) every receiver
        sees of agent j (no per-link delay). Only links with a_ij > 0 are kept."""
        w = np.asarray(weights, dtype=float)
        if w.ndim != 2 or w.shape[0] != w.shape[1]:
            raise ValueError(f"weights must be a square (N, N) matrix; got shape {w.shape}")
        i, j = np.nonzero(w)
        sent_x = np.asarray(sent, dtype=float)[j]
        iota_a, x_ref_a = np.asarray(iota, dtype=float), np.asarray(x_ref, dtype=float)
        return cls(w.shape[0], i, sent_x, w[i, j], iota_a, x_ref_a)


@dataclass(frozen=True, eq=False)
class NeighbourView:
    """What one agent received in one step: samples x_j (k, 2) as delivered, weights a_ij (k,) ≥ 0,
    pinning ι_i ≥ 0 (0 or 1 in the paper) and the reference x_r (2,) = [x1_ref pu, 0]."""

    samples: Array = field(default_factory=lambda: np.zeros((0, 2)))
    weights: Array = field(default_factory=lambda: np.zeros(0))
    iota: float = 0.0
    x_ref: Array = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        w = _frozen(np.reshape(self.weights, -1), (np.size(self.weights),), "NeighbourView.weights")
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "samples", _frozen(self.samples, (w.size, 2), "NeighbourView.samples"))
        object.__setattr__(self, "iota", float(self.iota))
        object.__setattr__(self, "x_ref", _frozen(self.x_ref, (2,), "NeighbourView.x_ref"))
        _check_weights(w, "NeighbourView.weights (a_ij)")
        if not (math.isfinite(self.iota) and self.iota >= 0.0):
            raise ValueError(f"NeighbourView.iota (ι_i) must be finite and ≥ 0; got {self.iota!r}")

    def as_swarm(self) -> SwarmView:
        k = self.weights.size
        recv = np.zeros(k, dtype=np.int64)
        return SwarmView(1, recv, self.samples, self.weights, np.full(1, self.iota), self.x_ref)


def weight_sum(view: SwarmView) -> Array:
    """Σ_j a_ij + ι_i per agent (N,): the local weight sum, the diagonal of L̄ (eq. 27)."""
    return np.bincount(view.receiver, weights=view.weights, minlength=view.n) + view.iota


def neighbour_term(x: Array, view: SwarmView) -> Array:
    """ζ_i = Σ_j a_ij (x_i − x_j) (eq. 21), (N, 2): x_i the agent's own current state (undelayed),
    x_j the delivered samples."""
    diff = view.weights[:, None] * (x[view.receiver] - view.samples)
    z = np.empty((view.n, 2))
    for c in range(2):
        z[:, c] = np.bincount(view.receiver, weights=diff[:, c], minlength=view.n)
    return z


def pinning_term(x: Array, view: SwarmView) -> Array:
    """ι_i (x_i − x_r), (N, 2) (eq. 26)."""
    return view.iota[:, None] * (x - view.x_ref)


def zeta_bar(x: Array, view: SwarmView) -> Array:
    """ζ̄_i = Σ_j a_ij (x_i − x_j) + ι_i (x_i − x_r) (eqs. 21, 24-26), (N, 2)."""
    return neighbour_term(x, view) + pinning_term(x, view)


def propagate(x1: Num, x2: Num, u: Num, dt: float) -> tuple[Num, Num]:
    """Exact step of the double integrator (20) over dt (s) with u (pu/s²) held, on floats or arrays:
    (x1 + dt·x2 + dt²/2·u, x2 + dt·u)."""
    return x1 + dt * x2 + 0.5 * dt * dt * u, x2 + dt * u


DIVERGED = 1e6  # |x| beyond this (pu) counts as divergence


def diverged(x: Array) -> bool:
    """Whether agent states (N, 2), or one agent's (2,), have diverged: not finite, or |x| beyond 1e6 pu."""
    return not bool(np.all(np.isfinite(x))) or float(np.max(np.abs(x))) > DIVERGED


def check_dt(dt: float) -> float:
    """The control period dt in s, checked to be finite and > 0."""
    try:
        ok = math.isfinite(dt) and dt > 0.0
    except TypeError:
        ok = False
    if not ok:
        raise ValueError(f"control period dt must be a finite number of seconds > 0; got {dt!r}")
    return float(dt)


def clamp(x: float, lo: float, hi: float) -> float:
    """x limited to [lo, hi] on floats, as numpy's clip does it (NaN stays NaN), at a fraction of its cost."""
    return min(max(x, lo), hi)
