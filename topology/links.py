"""Numbering of the undirected edges and directed links that a schedule and a channel act on.

A `LinkIndex` holds E undirected edges (i, j), i < j, sorted, over the agents `ids`, and the 2E
directed links: link l in [0, E) carries messages i → j of edge l, link l in [E, 2E) carries
j → i of edge l − E. A packet on link l goes from `sender[l]` to `receiver[l]`. Because the edges
are sorted, the links into one agent listed in increasing l come in increasing sender index.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .graphs import Graph, GraphError

IntArray = NDArray[np.int64]


def _ro(a: ArrayLike) -> IntArray:
    arr = np.array(a, dtype=np.int64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class LinkIndex:
    """E undirected edges and 2E directed links over agents `ids` (see the module docstring)."""

    ids: tuple[str, ...]
    edges: IntArray  # (E, 2), i < j, sorted
    sender: IntArray = field(init=False)  # (2E,)
    receiver: IntArray = field(init=False)  # (2E,)
    edge_of: IntArray = field(init=False)  # (2E,) the undirected edge of each directed link
    _keys: IntArray = field(init=False, repr=False)  # (E,) i·n + j, increasing
    _pos: dict[str, int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        e = np.array(self.edges, dtype=np.int64).reshape(-1, 2)
        n = len(self.ids)
        if e.size and not (np.all(e[:, 0] < e[:, 1]) and e.min() >= 0 and e.max() < n):
            raise GraphError([f"link edges must be index pairs 0 ≤ i < j < {n}"])
        keys = e[:, 0] * n + e[:, 1]
        if keys.size and not np.all(np.diff(keys) > 0):
            raise GraphError(["link edges must be sorted and without duplicates"])
        m = e.shape[0]
        object.__setattr__(self, "ids", tuple(self.ids))
        object.__setattr__(self, "edges", _ro(e))
        object.__setattr__(self, "sender", _ro(np.concatenate([e[:, 0], e[:, 1]])))
        object.__setattr__(self, "receiver", _ro(np.concatenate([e[:, 1], e[:, 0]])))
        object.__setattr__(self, "edge_of", _ro(np.concatenate([np.arange(m), np.arange(m)])))
        object.__setattr__(self, "_keys", _ro(keys))
        object.__setattr__(self, "_pos", {a: i for i, a in enumerate(self.ids)})

    @classmethod
    def from_graph(cls, graph: Graph, extra_edges: ArrayLike | None = None) -> LinkIndex:
        """The edges of `graph`, united with `extra_edges` (index pairs i < j) if given."""
        e = graph.edge_array
        if extra_edges is not None:
            x = np.asarray(extra_edges, dtype=np.int64).reshape(-1, 2)
            n = graph.n
            keys = np.union1d(e[:, 0] * n + e[:, 1], x[:, 0] * n + x[:, 1])
            e = np.stack([keys // n, keys % n], axis=1)
        return cls(graph.ids, e)

    @property
    def n_agents(self) -> int:
        return len(self.ids)

    @property
    def n_edges(self) -> int:
        return int(self.edges.shape[0])

    @property
    def n_links(self) -> int:
        """Number of directed links, 2E."""
        return 2 * self.n_edges

    def agent(self, agent: str) -> int:
        """The index of an agent id."""
        pos = self._pos
        if agent not in pos:
            shown = ", ".join(repr(a) for a in self.ids[:8])
            raise GraphError([f"unknown agent {agent!r}: agents are [{shown}{', ...' if self.n_agents > 8 else ''}]"])
        return pos[agent]

    def edge(self, a: str, b: str) -> int:
        """The undirected edge between agents a and b (either order); GraphError if there is none."""
        i, j = self.agent(a), self.agent(b)
        if i == j:
            raise GraphError([f"link ({a!r}, {b!r}) is a self loop"])
        key = min(i, j) * self.n_agents + max(i, j)
        keys = self._keys
        pos = int(np.searchsorted(keys, key))
        if pos >= keys.size or keys[pos] != key:
            raise GraphError([f"link ({a!r}, {b!r}) is not an edge of the communication graph"])
        return pos

    def directed(self, sender: str, receiver: str) -> int:
        """The directed link sender → receiver."""
        e = self.edge(sender, receiver)
        return e if self.agent(sender) < self.agent(receiver) else e + self.n_edges

    def incoming(self, receiver: str | int) -> IntArray:
        """The directed links into an agent, in increasing link index (= increasing sender index)."""
        i = self.agent(receiver) if isinstance(receiver, str) else int(receiver)
        return np.flatnonzero(self.receiver == i).astype(np.int64)

    def outgoing(self, sender: str | int) -> IntArray:
        """The directed links out of an agent, in increasing link index."""
        i = self.agent(sender) if isinstance(sender, str) else int(sender)
        return np.flatnonzero(self.sender == i).astype(np.int64)

    def edge_ids(self) -> tuple[tuple[str, str], ...]:
        """The undirected edges as pairs of agent ids."""
        return tuple((self.ids[i], self.ids[j]) for i, j in self.edges.tolist())
