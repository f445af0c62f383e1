"""The team's communication graph: who hears whom, how far a value must travel, who is still reachable.

One place for the graph algorithms the mission config (the consensus time, the simulator's
links) and the flight program (a team split by lost peers) both need. UAVs are nodes, given as
indices ``0 .. n - 1`` (the config) or as ids (the companion); edges are undirected pairs.

Named graphs (``ring``, ``chain``, ``complete``) have closed forms for their diameter, so a
10,000-UAV ring costs nothing to set up; a graph given edge by edge is searched breadth first
from every node, O(n (n + e)), which is exact for any graph and quick for the hand-written
ones it serves (tens of UAVs). Pure: no I/O.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable

NAMED = ("ring", "chain", "complete")


def named_edges(kind: str, n: int) -> list[tuple[int, int]]:
    """The undirected edges (i < j, sorted) of a named graph on ``n`` nodes."""
    if n < 2:
        return []
    if kind == "ring":
        pairs = [(i, (i + 1) % n) for i in range(n)] if n > 2 else [(0, 1)]
    elif kind == "chain":
        pairs = [(i, i + 1) for i in range(n - 1)]
    elif kind == "complete":
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    else:
        raise ValueError(f"unknown graph {kind!r} (named graphs: {', '.join(NAMED)})")
    return normalised(pairs)


def normalised(pairs: Iterable[tuple[int, int]]) -> list[tuple[int, int]]:
    """Each undirected edge once, as (smaller, larger), sorted."""
    return sorted({(min(a, b), max(a, b)) for a, b in pairs})


def neighbours(node: int, edges: Iterable[tuple[int, int]]) -> list[int]:
    """The nodes one edge away from ``node``, sorted."""
    return sorted({b if a == node else a for a, b in edges if node in (a, b)})


def adjacency(nodes: Iterable[Hashable], edges: Iterable[tuple[Hashable, Hashable]]) -> dict:
    """Node -> set of neighbours, over ``nodes`` only (an edge with an end outside is left out)."""
    adj: dict = {u: set() for u in nodes}
    for a, b in edges:
        if a in adj and b in adj:
            adj[a].add(b)
            adj[b].add(a)
    return adj


def reachable(start: Hashable, adj: dict) -> frozenset:
    """The nodes ``start`` reaches along ``adj`` (itself included)."""
    seen, todo = {start}, [start]
    while todo:
        for nxt in adj[todo.pop()] - seen:
            seen.add(nxt)
            todo.append(nxt)
    return frozenset(seen)


def eccentricity(start: Hashable, adj: dict) -> int:
    """Hops from ``start`` to the farthest node it reaches (breadth first)."""
    hops, frontier, seen = 0, {start}, {start}
    while frontier:
        frontier = {j for i in frontier for j in adj[i]} - seen
        seen |= frontier
        hops += bool(frontier)
    return hops


def diameter(kind: str, n: int, edges: Iterable[tuple[int, int]] = ()) -> int:
    """Hops a value needs to reach every node of its part of the graph (the longest shortest path).

    ``kind`` a named graph (closed form: a ring of n n // 2, a chain n - 1, complete 1) or any
    other name for the ``edges`` given (breadth first from every node).
    """
    if n < 2:
        return 0
    closed = {"ring": n // 2, "chain": n - 1, "complete": 1}
    if kind in closed:
        return closed[kind]
    adj = adjacency(range(n), edges)
    return max(eccentricity(s, adj) for s in range(n))
