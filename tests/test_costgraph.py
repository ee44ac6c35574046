"""CostGraph helpers: the shared Dijkstra oracle, ellipse pruning, node paths."""

from __future__ import annotations

import networkx as nx
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.costgraph import CostGraph
from planner.shortest_path import ShortestPathOracle


def _graph(seed: int, n: int, directed: bool) -> CostGraph:
    rng = np.random.default_rng(seed)
    E = 3 * n
    tail = rng.integers(0, n, E)
    head = rng.integers(0, n, E)
    tail[: n - 1] = np.arange(n - 1)                  # a path 0 -> ... -> n-1 keeps t reachable
    head[: n - 1] = np.arange(1, n)
    m = rng.integers(0, 5, E).astype(float)           # zeros included: explicit zero weights
    w = m + rng.integers(0, 5, E)
    return CostGraph(n_nodes=n, tail=tail, head=head, nominal=m, attacked=w,
                     directed=directed, source=0, target=n - 1)


def _nx_dist(g: CostGraph, weight: np.ndarray) -> float:
    G = nx.DiGraph() if g.directed else nx.Graph()
    for e, (u, v) in enumerate(zip(g.tail.tolist(), g.head.tolist())):
        if u == v:
            continue
        if not G.has_edge(u, v) or G[u][v]["weight"] > weight[e]:   # parallel edges: cheapest
            G.add_edge(u, v, weight=float(weight[e]))
    return nx.dijkstra_path_length(G, g.source, g.target)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 15), directed=st.booleans(),
       k=st.integers(0, 6))
def test_oracle_with_overrides_matches_networkx(seed, n, directed, k):
    g = _graph(seed, n, directed)
    rng = np.random.default_rng(seed + 1)
    edges = rng.choice(g.n_edges, size=min(k, g.n_edges), replace=False)
    new = rng.uniform(0, 10, size=edges.size)
    weight = g.nominal.copy()
    weight[edges] = new
    oracle = ShortestPathOracle(g, g.nominal)
    d, path = oracle.path(edges, new)
    assert abs(d - _nx_dist(g, weight)) <= 1e-9
    assert g.is_simple_st_path(path)
    assert abs(sum(weight[e] for e in path) - d) <= 1e-9
    # the overrides are undone: the next query sees the base weights again
    d0, _ = oracle.path()
    assert abs(d0 - _nx_dist(g, g.nominal)) <= 1e-9


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 15), directed=st.booleans(),
       slack=st.floats(0.0, 10.0))
def test_ellipse_keeps_every_short_path(seed, n, directed, slack):
    g = _graph(seed, n, directed)
    floor = np.minimum(g.nominal, g.attacked)
    bound = _nx_dist(g, floor) + slack
    arcs = set(g.ellipse_arcs(bound).tolist())
    E = g.n_edges
    G = nx.MultiDiGraph() if g.directed else nx.MultiGraph()
    for e, (u, v) in enumerate(zip(g.tail.tolist(), g.head.tolist())):
        if u != v:
            G.add_edge(u, v, key=e)
    for p in nx.all_simple_edge_paths(G, g.source, g.target, cutoff=8):
        if sum(floor[k] for _, _, k in p) <= bound:
            for u, v, e in p:                     # the arc used, in the direction flown
                arc = e if g.directed or int(g.tail[e]) == u else e + E
                assert arc in arcs


def test_node_path_and_simple_check():
    g = CostGraph(n_nodes=3, tail=[0, 2], head=[1, 1], nominal=[1.0, 1.0],
                  attacked=[1.0, 1.0], directed=False, source=0, target=2)
    assert g.node_path([0, 1]) == (0, 1, 2)
    assert g.is_simple_st_path([0, 1]) and not g.is_simple_st_path([0])
    assert not g.is_simple_st_path([1])
    assert g.edge_label(1) == "2-1"
