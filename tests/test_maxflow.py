"""planner.maxflow's two engines (scipy's Dinic on rescaled integers with rounds for what rounding
left; a float Dinic in Python) against an LP (tests/maxflow_reference.py) and against scipy on
integer capacities, and the parametric solver's max-flow phases on tie-heavy grids against the
flow LP."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_array
from scipy.sparse.csgraph import dijkstra, maximum_flow

from maxflow_reference import lp_max_flow
from planner.costgraph import CostGraph
from planner.maxflow import max_flow, unlimited_path
from planner.meta_game import solve_meta_game
from planner.parametric import parametric_meta_game


def random_network(seed: int, n: int, m: int, *, integer: bool = False, unlimited: float = 0.0):
    rng = np.random.default_rng(seed)
    tail = rng.integers(0, n, m)
    head = (tail + rng.integers(1, n, m)) % n                  # no self-loops
    if integer:
        fw = rng.integers(0, 50, m).astype(float)
        bw = np.zeros(m)
    else:
        fw = rng.exponential(1.0, m) * 10.0 ** rng.uniform(-3, 3, m)
        bw = np.where(rng.random(m) < 0.3, rng.exponential(1.0, m), 0.0)
    fw[rng.random(m) < unlimited] = np.inf
    return tail, head, fw, bw


def conserved(n, tail, head, pushed, s, t, value, tol):
    net = np.zeros(n)
    np.add.at(net, tail, -pushed)
    np.add.at(net, head, pushed)
    inner = np.delete(net, [s, t])
    assert np.all(np.abs(inner) <= tol), np.abs(inner).max()
    assert abs(net[t] - value) <= tol and abs(net[s] + value) <= tol


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 30), m=st.integers(1, 120),
       unlimited=st.sampled_from([0.0, 0.2]), engine=st.sampled_from(["scipy", "python"]))
def test_both_engines_equal_the_lp_and_give_a_feasible_flow(seed, n, m, unlimited, engine):
    tail, head, fw, bw = random_network(seed, n, m, unlimited=unlimited)
    s, t = 0, n - 1
    if unlimited_path(n, tail, head, fw, s, t) is not None:
        path = unlimited_path(n, tail, head, fw, s, t)
        assert np.all(np.isinf(fw[path])) and tail[path[0]] == s and head[path[-1]] == t
        assert all(head[a] == tail[b] for a, b in zip(path[:-1], path[1:]))
        return
    value, pushed = max_flow(n, tail, head, fw, bw, s, t, eps=1e-15, engine=engine)
    ref = lp_max_flow(n, tail, head, fw, bw, s, t)
    scale = max(1.0, float(np.abs(pushed).max(initial=0.0)), ref)
    assert abs(value - ref) <= 1e-9 * scale, (value, ref)
    # within capacity both ways, and conserved at every node but s and t
    assert np.all(pushed <= fw + 1e-12 * scale) and np.all(-pushed <= bw + 1e-12 * scale)
    conserved(n, tail, head, pushed, s, t, value, 1e-9 * scale)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 40), m=st.integers(1, 200))
def test_integer_capacities_give_scipys_value(seed, n, m):
    tail, head, fw, bw = random_network(seed, n, m, integer=True)
    s, t = 0, n - 1
    value, pushed = max_flow(n, tail, head, fw, bw, s, t, engine="scipy")
    assert abs(max_flow(n, tail, head, fw, bw, s, t, engine="python")[0] - value) <= 1e-9 * max(1.0, value)
    cap = csr_array((fw.astype(np.int32), (tail, head)), shape=(n, n))
    cap.sum_duplicates()
    assert abs(value - maximum_flow(cap, s, t).flow_value) <= 1e-9 * max(1.0, value)


def grid_graph(side: int, seed: int, ties: bool) -> CostGraph:
    """A side x side grid (s, t at opposite corners): with ``ties`` every edge costs the same,
    so the shortest paths are all monotone staircases (a binomial number of them)."""
    rng = np.random.default_rng(seed)
    idx = np.arange(side * side).reshape(side, side)
    tail = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    head = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    m = np.full(tail.size, 10.0) if ties else rng.integers(1, 4, tail.size) * 10.0
    w = m + (rng.integers(1, 4, tail.size) * 5.0 if ties else rng.uniform(1, 30, tail.size))
    return CostGraph(n_nodes=side * side, tail=tail, head=head, nominal=m, attacked=w,
                     directed=False, source=0, target=side * side - 1)


@settings(max_examples=20, deadline=None)
@given(side=st.integers(2, 9), seed=st.integers(0, 10**6), ties=st.booleans(),
       budget=st.integers(1, 3))
def test_parametric_with_max_flow_phases_equals_the_flow_lp_on_grids(side, seed, ties, budget):
    g = grid_graph(side, seed, ties)
    r = parametric_meta_game(g, budget=budget)
    ref = solve_meta_game(g, solver="flow", budget=budget)
    assert r.status == 0 and abs(r.value - ref.value) <= 1e-9 * ref.value
    assert abs(sum(r.path_probabilities) - 1.0) <= 1e-12
    # no unilateral gain. Attacker's mix (marginals q, sum <= B): the defender's best reply, a
    # shortest path under m + delta q, costs W. Defender's mix: the attacker's best B edges
    # add at most W - (expected nominal cost).
    q = np.asarray(r.attack_marginals)
    assert np.all((q >= 0) & (q <= 1 + 1e-12)) and q.sum() <= budget + 1e-9
    wq = g.nominal + g.delta * q
    adj = csr_array((np.r_[wq, wq], (np.r_[g.tail, g.head], np.r_[g.head, g.tail])),
                    shape=(g.n_nodes, g.n_nodes))
    best = dijkstra(adj, indices=g.source)[g.target]
    assert best >= r.value * (1 - 1e-9), (best, r.value)
    pp = np.asarray(r.path_probabilities)
    usage = np.zeros(g.n_edges)
    nominal = 0.0
    for es, p in zip(r.path_edges, pp):
        usage[list(es)] += p
        nominal += p * g.nominal[list(es)].sum()
    gain = np.sort(usage * g.delta)[::-1][:budget].sum()
    assert nominal + gain <= r.value * (1 + 1e-9), (nominal + gain, r.value)
    if ties and side >= 4:                 # many equal paths, few lengths: few runs
        assert r.rounds <= 8, r.message
