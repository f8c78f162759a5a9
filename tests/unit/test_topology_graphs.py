"""Graph constructors, validation messages and Laplacians (topology.graphs)."""

from __future__ import annotations

import numpy as np
import pytest

from voltswarm.topology import graphs as G


@pytest.mark.parametrize("n", [3, 4, 7, 50])
def test_ring_is_a_cycle(n: int) -> None:
    g = G.ring(n)
    assert g.ids == tuple(str(i) for i in range(1, n + 1))
    assert g.m == n
    assert np.array_equal(g.degrees(), np.full(n, 2))
    assert g.is_connected()
    assert g.neighbours("1") == ("2", str(n))


def test_small_rings_collapse() -> None:
    assert G.ring(2).edges == ((0, 1),)
    assert G.ring(1).edges == ()
    assert G.ring(1).is_connected()


def test_line_and_complete_degrees() -> None:
    g = G.line(5)
    assert np.array_equal(g.degrees(), [1, 2, 2, 2, 1])
    assert g.m == 4 and g.is_connected()
    c = G.complete(6)
    assert c.m == 15
    assert np.array_equal(c.degrees(), np.full(6, 5))


def test_string_ids_are_kept_in_order() -> None:
    g = G.ring(["a", "b", "c"])
    assert g.ids == ("a", "b", "c")
    assert g.edge_ids() == (("a", "b"), ("a", "c"), ("b", "c"))
    assert g.index("c") == 2


@pytest.mark.parametrize(("n", "d"), [(2, 1.0), (10, 3.0), (100, 4.0), (1000, 6.0), (30, 29.0)])
def test_random_connected_mean_degree(n: int, d: float) -> None:
    for seed in (0, 1, 2):
        g = G.random_connected(n, seed=seed, mean_degree=d)
        assert g.is_connected()
        assert g.m == round(d * n / 2)
        assert abs(g.degrees().mean() - d) <= 1.0 / n  # exact up to the rounding of the edge count


def test_random_connected_is_deterministic_for_a_seed() -> None:
    a = G.random_connected(200, seed=42, mean_degree=5)
    b = G.random_connected(200, seed=42, mean_degree=5)
    c = G.random_connected(200, seed=43, mean_degree=5)
    assert a == b
    assert a != c


def test_random_connected_edge_probability() -> None:
    n = 60
    assert G.random_connected(n, seed=3, edge_probability=0.0).m == n - 1  # a spanning tree
    assert G.random_connected(n, seed=3, edge_probability=1.0).m == n * (n - 1) // 2
    p = 0.3
    pairs = n * (n - 1) // 2 - (n - 1)
    for seed in range(5):
        g = G.random_connected(n, seed=seed, edge_probability=p)
        assert g.is_connected()
        extra = g.m - (n - 1)
        assert abs(extra - p * pairs) <= 5 * np.sqrt(pairs * p * (1 - p))  # binomial, 5 sigma


def test_random_connected_rejects_bad_density() -> None:
    with pytest.raises(G.GraphError, match=r"mean_degree = 0\.5 is out of range"):
        G.random_connected(10, seed=0, mean_degree=0.5)
    with pytest.raises(G.GraphError, match=r"mean_degree = 12 .*\[1.8, 9\]"):
        G.random_connected(10, seed=0, mean_degree=12)
    with pytest.raises(G.GraphError, match="exactly one of"):
        G.random_connected(10, seed=0)
    with pytest.raises(G.GraphError, match="edge_probability"):
        G.random_connected(10, seed=0, edge_probability=1.5)


def test_from_edges_accepts_either_order_and_sorts() -> None:
    g = G.from_edges(3, [("3", "2"), ("1", "2")])
    assert g.edges == ((0, 1), (1, 2))


def test_self_loop_is_named() -> None:
    with pytest.raises(G.GraphError, match=r"edges\[1\] \('2', '2'\) is a self loop on agent '2'"):
        G.from_edges(3, [("1", "2"), ("2", "2"), ("2", "3")])


def test_duplicate_edge_is_named_even_reversed() -> None:
    with pytest.raises(G.GraphError, match=r"edges\[2\] \('2', '1'\) duplicates edges\[0\]"):
        G.from_edges(3, [("1", "2"), ("2", "3"), ("2", "1")])


def test_unknown_agent_is_named() -> None:
    with pytest.raises(G.GraphError, match=r"edges\[0\] \('1', '7'\) names unknown agent '7'"):
        G.from_edges(4, [("1", "7")])
    with pytest.raises(G.GraphError, match=r"agent ids are strings: '2'"):
        G.from_edges(4, [("1", 2)])  # type: ignore[list-item]


def test_empty_graphs_are_rejected() -> None:
    with pytest.raises(G.GraphError, match="no agents"):
        G.from_edges([], [])
    with pytest.raises(G.GraphError, match="no agents"):
        G.ring(0)
    with pytest.raises(G.GraphError, match="the graph is empty: 3 agents but no edges"):
        G.from_edges(3, [])


def test_disconnected_graph_is_rejected_when_required() -> None:
    edges = [("1", "2"), ("3", "4")]
    with pytest.raises(G.GraphError, match=r"disconnected: 2 components: \['1', '2'\].*\['3', '4'\]"):
        G.from_edges(4, edges)
    g = G.from_edges(4, edges, require_connected=False)
    assert not g.is_connected()
    assert g.components() == [("1", "2"), ("3", "4")]


def test_every_problem_is_listed_at_once() -> None:
    with pytest.raises(G.GraphError) as info:
        G.from_edges(3, [("1", "1"), ("1", "9"), ("2", "3"), ("3", "2")])
    assert len(info.value.problems) == 3
    assert str(info.value).startswith("3 problems:")


def test_bad_agent_ids() -> None:
    with pytest.raises(G.GraphError, match=r"agents\[1\] = 'a': duplicate agent id"):
        G.ring(["a", "a", "b"])
    with pytest.raises(G.GraphError, match="agent ids are strings"):
        G.ring([1, 2, 3])  # type: ignore[list-item]


def test_laplacian_of_a_ring_of_four() -> None:
    a = G.ring(4).adjacency()
    lap = G.laplacian(a)
    assert np.allclose(lap, lap.T)
    assert np.allclose(lap.sum(axis=1), 0.0, atol=1e-15)
    assert np.allclose(np.linalg.eigvalsh(lap), [0, 2, 2, 4], atol=1e-12)


def test_pinned_laplacian_is_positive_definite_when_connected_and_pinned() -> None:
    g = G.random_connected(20, seed=1, mean_degree=3)
    lbar = G.pinned_laplacian(g.adjacency(), np.eye(20)[0])
    assert np.linalg.eigvalsh(lbar).min() > 1e-9
    assert np.allclose(np.diag(lbar), g.degrees() + np.eye(20)[0])
    disconnected = G.from_edges(4, [("1", "2"), ("3", "4")], require_connected=False)
    assert np.linalg.eigvalsh(G.pinned_laplacian(disconnected.adjacency(), [1, 0, 0, 0])).min() < 1e-12


def test_weighted_adjacency() -> None:
    g = G.line(3)
    a = g.adjacency([0.5, 2.0])
    assert a[0, 1] == a[1, 0] == 0.5 and a[1, 2] == a[2, 1] == 2.0 and a[0, 2] == 0.0
