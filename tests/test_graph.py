"""The graph algorithms (companion.core.graph): the named graphs' closed forms agree with the
breadth-first search that serves hand-written graphs, and reachability sees a split."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.core import graph


@pytest.mark.parametrize("kind", graph.NAMED)
@given(n=st.integers(min_value=0, max_value=40))
def test_closed_form_diameters_match_the_search(kind: str, n: int) -> None:
    edges = graph.named_edges(kind, n)
    assert graph.diameter(kind, n) == graph.diameter("edges", n, edges)
    assert all(a < b for a, b in edges) and edges == sorted(set(edges))


def test_reachable_sees_a_team_split_by_lost_members() -> None:
    ring = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1)]
    alive = {1, 2, 4}  # 3 and 5 lost: 1-2 still joined, 4 cut off
    adj = graph.adjacency(alive, ring)
    assert graph.reachable(1, adj) == {1, 2}
    assert graph.reachable(4, adj) == {4}
    assert graph.neighbours(1, ring) == [2, 5]


def test_an_unknown_named_graph_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown graph"):
        graph.named_edges("star", 5)
