"""Tests of planner.generate (random roadmaps)."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from planner.errors import RoadmapError
from planner.generate import complete_dag, geometric_roadmap, sparse_roadmap
from planner.roadmap import load_roadmap, roadmap_from_dict, save_roadmap


def n_components(r) -> int:
    g = coo_matrix((np.ones(r.n_edges), (r.tail, r.head)), shape=(r.n_nodes, r.n_nodes))
    return connected_components(g, directed=False)[0]


def degrees(r) -> np.ndarray:
    return np.bincount(np.concatenate([r.tail, r.head]), minlength=r.n_nodes)


def check_common(d: dict, n: int):
    r = roadmap_from_dict(d)
    assert r.n_nodes == n and r.node_ids == tuple(range(1, n + 1))
    assert r.node_ids[r.start] == 1 and r.node_ids[r.goal] == n
    assert len(r.stage_costs) == 1
    np.testing.assert_array_equal(r.stage_costs[0], [[30, 30], [70, 10]])
    xy = np.array([[nd["east"], nd["north"]] for nd in d["nodes"]])
    s = xy.sum(axis=1)
    assert s[0] == s.min() and s[-1] == s.max()       # start SW-most, goal NE-most
    # stages from the Euclidean distance, recomputed by hand
    for e in range(0, r.n_edges, max(1, r.n_edges // 50)):
        a, b = d["edges"][e]["from"] - 1, d["edges"][e]["to"] - 1
        dist = math.dist(xy[a], xy[b])
        assert r.stages[e] == max(1, math.ceil(dist / d["stage_length"] - 1e-6))
    return r


@settings(max_examples=25, deadline=None)
@given(st.integers(3, 300), st.integers(0, 2**31), st.sampled_from([(2, 2), (2, 3), (2, 4), (3, 3)]))
def test_sparse_degree_and_connectivity(n, seed, degree):
    d = sparse_roadmap(n, seed=seed, degree=degree)
    r = check_common(d, n)
    deg = degrees(r)
    assert deg.min() >= 2 and deg.max() <= degree[1]
    assert n_components(r) == 1
    assert not r.directed


def test_sparse_average_degree_in_2_3():
    for seed in range(5):
        r = roadmap_from_dict(sparse_roadmap(1000, seed=seed))
        avg = 2 * r.n_edges / r.n_nodes
        assert 2.3 < avg <= 3.0          # cycle (2) + about half the vertices get a third edge


def test_sparse_stage_scale():
    d = sparse_roadmap(50, seed=3, stage_scale=20, side=2000)
    assert d["stage_length"] == 100
    r = check_common(d, 50)
    assert r.stages.max() > 10            # random long edges span many stages
    d = sparse_roadmap(50, seed=3, stage_length=250.0)
    assert d["stage_length"] == 250.0


def test_determinism_per_seed():
    for gen in (sparse_roadmap, complete_dag, geometric_roadmap):
        assert gen(40, seed=7) == gen(40, seed=7)
        assert gen(40, seed=7)["nodes"] != gen(40, seed=8)["nodes"]


def test_complete_dag():
    n = 7
    d = complete_dag(n, seed=1)
    r = check_common(d, n)
    assert r.directed and r.n_edges == n * (n - 1) // 2
    assert (r.tail < r.head).all()
    g = r.to_networkx()
    assert nx.is_directed_acyclic_graph(g)
    assert sum(1 for _ in nx.all_simple_paths(g, 1, n)) == 2 ** (n - 2)


@pytest.mark.parametrize("n,k", [(2, 1), (30, 1), (200, 3), (1000, 1), (1000, 4)])
def test_geometric_connected_knn(n, k):
    d = geometric_roadmap(n, k=k, seed=n + k)
    r = check_common(d, n)
    assert n_components(r) == 1
    # every point is joined to its k nearest neighbours (brute force on the unrounded layout:
    # compare by distance so that ties from rounding to cm do not matter)
    xy = np.c_[r.east, r.north]
    dist = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1)) if n <= 1000 else None
    adj = {(int(a), int(b)) for a, b in zip(r.tail, r.head)}
    adj |= {(b, a) for a, b in adj}
    for i in range(0, n, max(1, n // 100)):
        order = np.argsort(dist[i])
        kth = dist[i][order[k]]
        near = [int(j) for j in order[1:] if dist[i][j] < kth - 0.02]
        assert all((i, j) in adj for j in near)
        assert sum((i, j) in adj for j in range(n)) >= k
    assert degrees(r).min() >= k


def test_generator_argument_errors():
    with pytest.raises(RoadmapError, match=r"^n: must be an integer >= 3, got 2$"):
        sparse_roadmap(2)
    with pytest.raises(RoadmapError, match=r"^degree: needs 2 <= lo <= hi, got \(1, 3\)$"):
        sparse_roadmap(10, degree=(1, 3))
    with pytest.raises(RoadmapError, match=r"^k: must be an integer in \[1, n-1\], got 5$"):
        geometric_roadmap(5, k=5)
    with pytest.raises(RoadmapError, match="n: must be an integer >= 2"):
        complete_dag(1)


def test_options_pass_through(tmp_path):
    tv = [[[30, 30], [70, 10]], [[30, 30], [80, 10]]]
    d = sparse_roadmap(12, seed=2, detections=2, attack_budget=3, stop="mobility",
                       stage_cost=tv, origin=(47.397742, 8.545594, 488.0), altitude=30.0,
                       name="custom")
    r = roadmap_from_dict(d)
    assert (r.detections, r.attack_budget, r.stop, r.name) == (2, 3, "mobility", "custom")
    assert r.stages.tolist() == [2] * r.n_edges and r.stage_costs[0].shape == (2, 2, 2)
    assert r.origin == (47.397742, 8.545594, 488.0) and (r.alt == 30.0).all()
    save_roadmap(d, tmp_path / "c.json", validate=False)
    assert load_roadmap(tmp_path / "c.json").to_dict() == r.to_dict()


def test_large_generation_1e5():
    n = 100_000
    r = roadmap_from_dict(geometric_roadmap(n, k=4, seed=0))
    assert r.n_nodes == n and 2 * n <= r.n_edges <= 4 * n
    assert n_components(r) == 1 and degrees(r).min() >= 4
    r = roadmap_from_dict(sparse_roadmap(n, seed=0))
    assert r.n_nodes == n and n_components(r) == 1
    deg = degrees(r)
    assert deg.min() == 2 and deg.max() == 3 and 2.3 < deg.mean() <= 3
