"""Attackable edges (union of the edges of all simple s-t paths) against networkx enumeration."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from metagame_reference import complete_dag, reference_paths
from planner.attackable import attackable_edges
from planner.costgraph import CostGraph
from planner.errors import MetaGameError


def _reference_mask(g: CostGraph) -> np.ndarray:
    mask = np.zeros(g.n_edges, dtype=bool)
    for p in reference_paths(g):
        mask[list(p)] = True
    return mask


def _random_graph(seed: int, n: int, directed: bool, extra: int) -> CostGraph | None:
    rng = np.random.default_rng(seed)
    tail = [int(rng.integers(0, i)) for i in range(1, n)]         # a random tree ...
    head = list(range(1, n))
    for _ in range(extra):                                         # ... plus random edges,
        u, v = (int(x) for x in rng.integers(0, n, 2))             # parallel ones and loops
        tail.append(u)
        head.append(v)
    if directed:
        flip = rng.random(len(tail)) < 0.4
        tail, head = ([h if f else t for t, h, f in zip(tail, head, flip)],
                      [t if f else h for t, h, f in zip(tail, head, flip)])
    E = len(tail)
    s, t = (int(x) for x in rng.choice(n, 2, replace=False))
    try:
        return CostGraph(n_nodes=n, tail=tail, head=head, nominal=np.ones(E),
                         attacked=np.full(E, 2.0), directed=directed, source=s, target=t)
    except MetaGameError:
        return None                                                # goal not reachable


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 11), extra=st.integers(0, 8))
def test_undirected_matches_enumeration(seed, n, extra):
    g = _random_graph(seed, n, False, extra)
    if g is not None:
        np.testing.assert_array_equal(attackable_edges(g), _reference_mask(g))


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 11), extra=st.integers(0, 8))
def test_directed_matches_enumeration_or_refuses(seed, n, extra):
    g = _random_graph(seed, n, True, extra)
    if g is None:
        return
    try:
        mask = attackable_edges(g)
    except MetaGameError as exc:
        assert "NP-hard" in str(exc)
        return
    np.testing.assert_array_equal(mask, _reference_mask(g))


def test_articulation_points_and_dangling_blocks():
    # s=0 - 1 = cut vertex; block {1,2,3} (triangle) on the way; block {1,4,5} hangs off 1
    tail = [0, 1, 2, 3, 1, 4, 5, 3, 3]
    head = [1, 2, 3, 1, 4, 5, 1, 6, 6]        # 3-6 twice (parallel), 6 = goal
    g = CostGraph(n_nodes=7, tail=tail, head=head, nominal=np.ones(9), attacked=np.ones(9) * 2,
                  directed=False, source=0, target=6)
    expected = np.array([1, 1, 1, 1, 0, 0, 0, 1, 1], dtype=bool)
    np.testing.assert_array_equal(attackable_edges(g), expected)
    np.testing.assert_array_equal(_reference_mask(g), expected)


def test_dag_is_exact_and_cycle_refused():
    g = complete_dag(0, 7)
    assert attackable_edges(g).all()
    # cycle 1 -> 2 -> 1 between s and t: refused
    g = CostGraph(n_nodes=4, tail=[0, 1, 2, 1], head=[1, 2, 1, 3], nominal=np.ones(4),
                  attacked=np.ones(4), directed=True, source=0, target=3)
    with pytest.raises(MetaGameError, match=r"edge 1->2 lies on a directed cycle"):
        attackable_edges(g)
    # a cycle that no s-t path can use (hangs behind the goal) is fine
    g = CostGraph(n_nodes=5, tail=[0, 1, 3, 4], head=[1, 3, 4, 3], nominal=np.ones(4),
                  attacked=np.ones(4), directed=True, source=0, target=3)
    np.testing.assert_array_equal(attackable_edges(g), [True, True, False, False])
