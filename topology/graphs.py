"""Undirected communication graphs over agents named by string ids, and their Laplacians.

Agents are named by strings ("1", "2", ...), as in the scenario files; inside a `Graph` agent i is the
position of its id in `Graph.ids`. Constructors accept either a count n (ids "1".."n") or a sequence of
ids. Edges are stored as index pairs (i, j) with i < j, sorted, so a graph has one canonical form.

Invalid input raises `GraphError` (a ValueError) that lists every problem found, each naming the edge
(`edges[2]`, 0-based) or agent concerned: self loop, duplicate edge, unknown agent, no agents, no
edges, disconnected.

`random_connected` is deterministic for a seed and independent of numpy's Generator stream policy: a
random recursive spanning tree (guarantees connectivity) plus extra edges chosen uniformly among the
remaining pairs, all from counter-based draws (see `draws`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import draws
from .errors import TopologyError

Agents = int | Sequence[str]


class GraphError(TopologyError):
    """A graph is malformed; `problems` lists every problem found."""


def agent_ids(agents: Agents) -> tuple[str, ...]:
    """Agent ids from a count n (→ "1".."n") or a sequence of distinct, non-empty strings."""
    if isinstance(agents, bool):
        raise GraphError([f"agents must be a count or a sequence of string ids; got {agents!r}"])
    if isinstance(agents, int | np.integer):
        if agents < 1:
            raise GraphError([f"the graph has no agents: a graph needs at least 1 agent; got n = {agents}"])
        return tuple(str(i) for i in range(1, int(agents) + 1))
    if isinstance(agents, str):
        raise GraphError([f"agents must be a sequence of string ids, not one string {agents!r}"])
    ids = tuple(agents)
    problems: list[str] = []
    if not ids:
        problems.append("the graph has no agents: a graph needs at least 1 agent")
    seen: set[str] = set()
    for pos, a in enumerate(ids):
        if not isinstance(a, str):
            problems.append(f"agents[{pos}] = {a!r}: agent ids are strings (write {str(a)!r})")
        elif not a:
            problems.append(f"agents[{pos}] is an empty string: agent ids must be non-empty")
        elif a in seen:
            problems.append(f"agents[{pos}] = {a!r}: duplicate agent id")
        else:
            seen.add(a)
    if problems:
        raise GraphError(problems)
    return ids


def _components(n: int, edges: NDArray[np.int64]) -> list[list[int]]:
    """Connected components (lists of agent indices, each sorted, ordered by smallest member)."""
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in edges.tolist():
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    groups: dict[int, list[int]] = {}
    for a in range(n):
        groups.setdefault(find(a), []).append(a)
    return sorted(groups.values(), key=lambda g: g[0])


@dataclass(frozen=True)
class Graph:
    """An undirected simple graph: agent ids and edges as sorted index pairs (i, j), i < j."""

    ids: tuple[str, ...]
    edges: tuple[tuple[int, int], ...]

    def __post_init__(self) -> None:
        ids = agent_ids(self.ids)
        edges = tuple((int(i), int(j)) for i, j in self.edges)
        n = len(ids)
        bad = [e for e in edges if not (0 <= e[0] < e[1] < n)]
        if bad:
            raise GraphError([f"edge index pairs must satisfy 0 ≤ i < j < {n}; got {bad[:3]}"])
        if len(set(edges)) != len(edges) or list(edges) != sorted(edges):
            raise GraphError(["Graph.edges must be sorted and without duplicates; build graphs with from_edges"])
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "edges", edges)

    @property
    def n(self) -> int:
        """Number of agents."""
        return len(self.ids)

    @property
    def m(self) -> int:
        """Number of (undirected) edges."""
        return len(self.edges)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {a: i for i, a in enumerate(self.ids)}

    def index(self, agent: str) -> int:
        """The index of an agent id; ValueError naming the known ids if it is not in the graph."""
        try:
            return self._index[agent]
        except KeyError:
            raise GraphError([f"unknown agent {agent!r}: the graph's agents are {_show(self.ids)}"]) from None

    @cached_property
    def edge_array(self) -> NDArray[np.int64]:
        """Edges as an (m, 2) read-only int64 array of index pairs, i < j."""
        arr = np.array(self.edges, dtype=np.int64).reshape(-1, 2)
        arr.setflags(write=False)
        return arr

    def edge_ids(self) -> tuple[tuple[str, str], ...]:
        """Edges as pairs of agent ids."""
        return tuple((self.ids[i], self.ids[j]) for i, j in self.edges)

    def degrees(self) -> NDArray[np.int64]:
        """Degree of every agent, (n,)."""
        return np.bincount(self.edge_array.reshape(-1), minlength=self.n).astype(np.int64)

    def neighbours(self, agent: str) -> tuple[str, ...]:
        """The neighbours of an agent, in index order."""
        i = self.index(agent)
        out = sorted(j if a == i else a for a, j in self.edges if i in (a, j))
        return tuple(self.ids[j] for j in out)

    def components(self) -> list[tuple[str, ...]]:
        """Connected components as tuples of agent ids."""
        return [tuple(self.ids[a] for a in g) for g in _components(self.n, self.edge_array)]

    def is_connected(self) -> bool:
        return len(_components(self.n, self.edge_array)) == 1

    def adjacency(self, weights: ArrayLike | None = None) -> NDArray[np.float64]:
        """Symmetric adjacency matrix A (n, n): A[i, j] = A[j, i] = weight of edge e (1 if None)."""
        w = np.ones(self.m) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (self.m,):
            raise ValueError(f"weights must have one entry per edge, shape ({self.m},); got {w.shape}")
        a = np.zeros((self.n, self.n))
        e = self.edge_array
        a[e[:, 0], e[:, 1]] = w
        a[e[:, 1], e[:, 0]] = w
        return a


def _show(ids: Sequence[str], limit: int = 8) -> str:
    shown = ", ".join(repr(a) for a in ids[:limit])
    return f"[{shown}{', ...' if len(ids) > limit else ''}] ({len(ids)} agents)"


def _connectivity_problems(g: Graph) -> list[str]:
    if g.n > 1 and g.m == 0:
        return [f"the graph is empty: {g.n} agents but no edges"]
    comps = g.components()
    if len(comps) > 1:
        parts = "; ".join(_show(c, 5) for c in comps[:4])
        more = f" and {len(comps) - 4} more" if len(comps) > 4 else ""
        return [f"the graph is disconnected: {len(comps)} components: {parts}{more}; add edges between them"]
    return []


def _finish(ids: tuple[str, ...], pairs: Iterable[tuple[int, int]], require_connected: bool) -> Graph:
    g = Graph(ids, tuple(sorted(pairs)))
    if require_connected:
        problems = _connectivity_problems(g)
        if problems:
            raise GraphError(problems)
    return g


def from_edges(agents: Agents, edges: Iterable[Sequence[str]], *, require_connected: bool = True) -> Graph:
    """A graph from an explicit edge list of agent-id pairs (order within a pair does not matter).

    Raises GraphError listing every self loop, duplicate edge (also reversed), edge to an unknown agent,
    and, if `require_connected`, an empty edge list or a disconnected graph.
    """
    ids = agent_ids(agents)
    index = {a: i for i, a in enumerate(ids)}
    problems: list[str] = []
    first: dict[tuple[int, int], int] = {}
    for pos, e in enumerate(edges):
        where = f"edges[{pos}]"
        if isinstance(e, str) or not isinstance(e, Sequence) or len(e) != 2:
            problems.append(f"{where} = {e!r}: an edge is a pair of agent ids, e.g. ('1', '2')")
            continue
        a, b = e
        unknown = [x for x in (a, b) if not isinstance(x, str) or x not in index]
        if unknown:
            for x in dict.fromkeys(unknown):
                hint = f" (agent ids are strings: {str(x)!r})" if not isinstance(x, str) else ""
                problems.append(f"{where} ({a!r}, {b!r}) names unknown agent {x!r}{hint}; agents are {_show(ids)}")
            continue
        if a == b:
            problems.append(f"{where} ({a!r}, {b!r}) is a self loop on agent {a!r}")
            continue
        key = (min(index[a], index[b]), max(index[a], index[b]))
        if key in first:
            problems.append(f"{where} ({a!r}, {b!r}) duplicates edges[{first[key]}]")
            continue
        first[key] = pos
    if problems:
        raise GraphError(problems)
    return _finish(ids, first.keys(), require_connected)


def ring(agents: Agents) -> Graph:
    """Agent k linked to k+1 and the last to the first (n ≥ 3: a cycle; n = 2: one edge; n = 1: none)."""
    ids = agent_ids(agents)
    n = len(ids)
    pairs = {(min(k, (k + 1) % n), max(k, (k + 1) % n)) for k in range(n)} if n > 1 else set()
    return _finish(ids, pairs, True)


def line(agents: Agents) -> Graph:
    """Agent k linked to k+1 (a path of n−1 edges)."""
    ids = agent_ids(agents)
    return _finish(ids, ((k, k + 1) for k in range(len(ids) - 1)), True)


def complete(agents: Agents) -> Graph:
    """Every pair of agents linked (n(n−1)/2 edges)."""
    ids = agent_ids(agents)
    n = len(ids)
    return _finish(ids, ((i, j) for i in range(n) for j in range(i + 1, n)), True)


def random_connected(
    agents: Agents,
    *,
    seed: int,
    mean_degree: float | None = None,
    edge_probability: float | None = None,
) -> Graph:
    """A random connected graph, deterministic for a seed (give exactly one of the two densities).

    A random recursive spanning tree (each agent, in a random order, links to a uniformly chosen
    earlier one) guarantees connectivity; then
    - `mean_degree` d: extra edges chosen uniformly among the other pairs up to exactly
      round(d·n/2) edges in all; needs 2(n−1)/n ≤ d ≤ n−1 (rounded edge count within [n−1, n(n−1)/2]);
    - `edge_probability` p in [0, 1]: each pair not in the tree is added independently with
      probability p (a G(n, p) graph united with the tree).
    """
    ids = agent_ids(agents)
    n = len(ids)
    if (mean_degree is None) == (edge_probability is None):
        raise GraphError(["random_connected needs exactly one of mean_degree or edge_probability"])
    key = draws.seed_key(seed)
    pairs_max = n * (n - 1) // 2
    if mean_degree is not None:
        target = round(float(mean_degree) * n / 2)
        if not np.isfinite(mean_degree) or not n - 1 <= target <= pairs_max:
            lo = 2 * (n - 1) / n
            raise GraphError([
                f"mean_degree = {mean_degree!r} is out of range for a connected graph of {n} agents: "
                f"it must lie in [{lo:g}, {n - 1}] (round(d·n/2) edges between n−1 and n(n−1)/2)"
            ])
    elif edge_probability is not None and not 0.0 <= edge_probability <= 1.0:
        raise GraphError([f"edge_probability = {edge_probability!r} must lie in [0, 1]"])
    tree = _random_tree(key, n)
    if mean_degree is not None:
        extra = _extra_exact(key, n, tree, target - (n - 1))
    else:
        extra = _extra_bernoulli(key, n, tree, float(edge_probability or 0.0))
    keys = np.concatenate([tree, extra])
    return Graph(ids, tuple(sorted((int(k // n), int(k % n)) for k in keys)))


def _random_tree(key: int, n: int) -> NDArray[np.int64]:
    """Edge keys i·n + j (i < j) of a random recursive tree on n nodes."""
    if n < 2:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(draws.hash64(key, draws.TREE_ORDER, np.arange(n)), kind="stable")
    k = np.arange(1, n)
    parent = order[np.minimum(np.floor(draws.uniform(key, draws.TREE_PARENT, k) * k).astype(np.int64), k - 1)]
    child = order[1:]
    a, b = np.minimum(child, parent), np.maximum(child, parent)
    return np.sort(a * n + b)


def _all_pair_keys(n: int) -> NDArray[np.int64]:
    i, j = np.triu_indices(n, 1)
    return (i * n + j).astype(np.int64)


def _extra_exact(key: int, n: int, tree: NDArray[np.int64], count: int) -> NDArray[np.int64]:
    """`count` edge keys chosen uniformly among pairs not in `tree`."""
    if count <= 0:
        return np.zeros(0, dtype=np.int64)
    available = n * (n - 1) // 2 - tree.size
    if count * 4 > available:  # dense: rank every candidate pair by a hash and take the first
        cand = np.setdiff1d(_all_pair_keys(n), tree, assume_unique=True)
        rank = np.argsort(draws.hash64(key, draws.PICK, cand), kind="stable")
        return np.sort(cand[rank[:count]])
    chosen = np.zeros(0, dtype=np.int64)
    drawn = 0
    while chosen.size < count:  # sparse: draw pairs, keep new ones in draw order
        batch = int(1.3 * (count - chosen.size)) + 16
        r = np.arange(drawn, drawn + batch)
        drawn += batch
        a = draws.integers(key, draws.PAIR, 0, n - 1, r, 0)
        b = draws.integers(key, draws.PAIR, 0, n - 1, r, 1)
        ok = a != b
        k = (np.minimum(a, b) * n + np.maximum(a, b))[ok]
        k = k[~np.isin(k, tree) & ~np.isin(k, chosen)]
        _, first = np.unique(k, return_index=True)
        chosen = np.concatenate([chosen, k[np.sort(first)]])
    return np.sort(chosen[:count])


def _extra_bernoulli(key: int, n: int, tree: NDArray[np.int64], p: float) -> NDArray[np.int64]:
    if p <= 0.0 or n < 2:
        return np.zeros(0, dtype=np.int64)
    cand = np.setdiff1d(_all_pair_keys(n), tree, assume_unique=True)
    return cand[draws.uniform(key, draws.EDGE, cand) < p]


def laplacian(adjacency: ArrayLike) -> NDArray[np.float64]:
    """L = diag(A·1) − A for a weighted adjacency A (n, n), A[i, j] = a_ij ≥ 0 (eq. 22)."""
    a = np.asarray(adjacency, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"the adjacency matrix must be square (n, n); got shape {a.shape}")
    a = a - np.diag(np.diag(a))
    out: NDArray[np.float64] = np.diag(a.sum(axis=1)) - a
    return out


def pinned_laplacian(adjacency: ArrayLike, iota: ArrayLike) -> NDArray[np.float64]:
    """L̄ = L + diag(ι) (eq. 27): ι_i ≥ 0 (1 for agents that see the reference x_r)."""
    lap = laplacian(adjacency)
    io = np.broadcast_to(np.asarray(iota, dtype=np.float64), (lap.shape[0],))
    if np.any(io < 0) or not np.all(np.isfinite(io)):
        raise ValueError("the pinning gains ι must be finite and ≥ 0")
    return lap + np.diag(io)
