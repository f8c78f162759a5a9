"""Numbering of edges and directed links (topology.links)."""

from __future__ import annotations

import numpy as np
import pytest

from voltswarm.topology import graphs as G
from voltswarm.topology.links import LinkIndex


def test_directed_links_of_a_ring() -> None:
    li = LinkIndex.from_graph(G.ring(4))
    assert li.n_edges == 4 and li.n_links == 8
    e = li.edge("3", "2")
    assert e == li.edge("2", "3")
    assert li.sender[li.directed("2", "3")] == 1 and li.receiver[li.directed("2", "3")] == 2
    assert li.directed("3", "2") == li.directed("2", "3") + 4
    for a in ("1", "2", "3", "4"):
        inc = li.incoming(a)
        assert np.all(li.receiver[inc] == li.agent(a))
        assert np.all(np.diff(li.sender[inc]) > 0)  # increasing sender index


def test_union_with_extra_edges_stays_sorted() -> None:
    li = LinkIndex.from_graph(G.line(4), np.array([[0, 3], [0, 1]]))
    assert li.edges.tolist() == [[0, 1], [0, 3], [1, 2], [2, 3]]


def test_missing_link_is_named() -> None:
    li = LinkIndex.from_graph(G.line(4))
    with pytest.raises(ValueError, match=r"link \('1', '3'\) is not an edge"):
        li.edge("1", "3")
    with pytest.raises(ValueError, match="unknown agent '9'"):
        li.edge("1", "9")
