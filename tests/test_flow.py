"""Flow LP solver, its decompositions, and the scaling smoke test (double oracle == flow)."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from metagame_reference import S_PAPER, check_equilibrium, edge_game_value, reference_game
from planner.costgraph import CostGraph
from planner.flow import decompose_flow, flow_meta_game
from planner.meta_game import solve_meta_game
from planner.meta_result import comb_decomposition


# -- comb decomposition of attack marginals ----------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=12), st.integers(1, 4))
def test_comb_decomposition(raw, budget):
    q = np.array(raw)
    if q.sum() > budget:
        q *= budget / q.sum()
    sets, probs = comb_decomposition(q)
    marg = np.zeros(q.size)
    S = q[q > 1e-12].sum()
    if S == 0:
        assert sets == []
        return
    assert probs.sum() == pytest.approx(1.0, abs=1e-12) and np.all(probs > 0)
    assert len(sets) <= np.count_nonzero(q > 1e-12) + 1
    for a, p in zip(sets, probs):
        assert len(set(a)) == len(a)
        assert np.floor(S - 1e-9) <= len(a) <= np.ceil(S + 1e-9)
        marg[list(a)] += p
    np.testing.assert_allclose(marg, np.where(q > 1e-12, q, 0.0), atol=1e-9)


def test_comb_decomposition_integral_sum_gives_exact_sizes():
    sets, probs = comb_decomposition(np.array([0.5, 0.5, 1.0, 0.25, 0.75]))
    assert all(len(a) == 3 for a in sets)
    assert (2,) == tuple(sorted({2}.intersection(*map(set, sets))))   # q = 1: in every set


# -- flow decomposition ---------------------------------------------------------------------------
def _check_decomposition(source, target, arcs):
    tails, heads = (list(x) for x in zip(*arcs))
    edges = list(range(len(arcs)))
    paths, weights, cycles = decompose_flow(source, target, tails, heads, edges,
                                            list(arcs.values()))
    got = {}
    for p, w in zip(paths, weights):
        nodes = [source] + [heads[e] for e in p]
        assert nodes[-1] == target and len(set(nodes)) == len(nodes)
        assert all(tails[e] == nodes[i] for i, e in enumerate(p))
        got[p] = got.get(p, 0.0) + w
    usage = np.zeros(len(arcs))
    for p, w in got.items():
        usage[list(p)] += w
    assert np.all(usage <= np.array(list(arcs.values())) + 1e-12)
    return got, cycles


def test_decompose_flow_paths():
    # paths 0-1-3 (0.3), 0-2-3 (0.7) plus a circulation 1->2->4->1 (0.2) never walked into
    arcs = {(0, 1): 0.3, (1, 3): 0.3, (0, 2): 0.7, (2, 3): 0.7,
            (1, 2): 0.2, (2, 4): 0.2, (4, 1): 0.2}
    got, _ = _check_decomposition(0, 3, arcs)
    assert got == pytest.approx({(0, 1): 0.3, (2, 3): 0.7}, abs=1e-12)


def test_decompose_flow_cancels_cycles():
    # the path 0-1-2-3 (1.0) plus a circulation 1->2->4->1 of 2.0: the largest-flow walk
    # from 2 enters the cycle, which must be cancelled
    arcs = {(0, 1): 1.0, (1, 2): 3.0, (2, 3): 1.0, (2, 4): 2.0, (4, 1): 2.0}
    got, cycles = _check_decomposition(0, 3, arcs)
    assert cycles == 1
    assert got == pytest.approx({(0, 1, 2): 1.0}, abs=1e-12)


# -- degenerate duals are cleaned: no attack on an edge of no s-t path ----------------------------
def test_flow_attack_sets_only_attackable_edges():
    # direct s-t edge plus a zero-cost triangle hanging off s (never on a simple s-t path)
    tail = [0, 0, 2, 3]
    head = [1, 2, 3, 0]
    g = CostGraph(n_nodes=4, tail=tail, head=head, nominal=[1.0, 0.0, 0.0, 0.0],
                  attacked=[2.0, 5.0, 5.0, 5.0], directed=False, source=0, target=1)
    for budget in (1, 2, 3):
        r = flow_meta_game(g, budget=budget)
        assert r.value == pytest.approx(2.0, abs=1e-12)
        assert r.attacks == ((0,),) and r.paths == ((0, 1),)
        check_equilibrium(g, r, budget)


def test_flow_reports_what_it_did():
    w3, w6 = edge_game_value(S_PAPER, 3), edge_game_value(S_PAPER, 6)
    g = CostGraph(n_nodes=3, tail=[0, 1, 0], head=[1, 2, 2], nominal=[30.0, 30.0, 60.0],
                  attacked=[w3, w3, w6], directed=False, source=0, target=2)
    r = flow_meta_game(g)
    assert r.solver == "flow" and r.rounds == 1 and r.status == 0
    for word in ("flow LP", "flow decomposition", "comb decomposition"):
        assert word in r.message


# -- scaling smoke test ------------------------------------------------------------------------
def geometric_graph(n: int, seed: int) -> CostGraph:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0.0, np.sqrt(n) * 100.0, size=(n, 2))
    k = rng.integers(3, 7, size=n)
    _, nbr = cKDTree(pts).query(pts, k=7)
    pairs = {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in nbr[i, 1:k[i] + 1]}
    tail, head = np.array(sorted(pairs)).T
    G = nx.Graph(list(zip(tail.tolist(), head.tolist())))
    comp = max(nx.connected_components(G), key=len)
    idx = np.array(sorted(comp))
    s = int(idx[np.argmin(np.hypot(*pts[idx].T))])
    t = int(idx[np.argmax(np.hypot(*pts[idx].T))])
    length = np.hypot(*(pts[tail] - pts[head]).T)
    K = np.maximum(1, np.ceil(length / 40.0)).astype(int)
    table = np.array([edge_game_value(S_PAPER, kk) for kk in range(K.max() + 1)])
    return CostGraph(n_nodes=n, tail=tail, head=head, nominal=10.0 * K, attacked=table[K],
                     directed=False, source=s, target=t)


@pytest.mark.parametrize("budget", [1, 2])
def test_scaling_smoke_double_oracle_equals_flow(budget):
    g = geometric_graph(5000, seed=budget)
    do = solve_meta_game(g, solver="double-oracle", budget=budget)
    fl = solve_meta_game(g, solver="flow", budget=budget)
    pm = solve_meta_game(g, solver="parametric", budget=budget)
    assert do.status == 0 and fl.status == 0 and pm.status == 0
    assert abs(do.value - fl.value) <= 1e-9 * max(1.0, abs(fl.value))
    assert abs(pm.value - fl.value) <= 1e-9 * max(1.0, abs(fl.value))
    heur = solve_meta_game(g, solver="algorithm1", budget=budget)
    assert heur.value >= do.value - 1e-9 * do.value
    # equilibrium check with networkx (independent of the planner's Dijkstra oracle)
    G = nx.Graph()
    delta = g.attacked - g.nominal
    for r in (do, fl, pm):
        q = r.attack_marginals
        for e, (u, v) in enumerate(zip(g.tail.tolist(), g.head.tolist())):
            G.add_edge(u, v, weight=float(g.nominal[e] + delta[e] * q[e]))
        best_path = nx.dijkstra_path_length(G, g.source, g.target)
        x = r.edge_usage
        contrib = np.sort(delta * x)[::-1][:budget]
        best_attack = float(g.nominal @ x + contrib.sum())
        tol = 1e-9 * r.value
        assert best_path >= r.value - tol and best_attack <= r.value + tol
        for nodes in r.paths:
            assert nodes[0] == g.source and nodes[-1] == g.target
            assert len(set(nodes)) == len(nodes) and nx.is_path(G, list(nodes))


def test_flow_matches_reference_with_parallel_edges():
    # two parallel S-T edges and a detour; the cheaper parallel edge must be the one flown
    g = CostGraph(n_nodes=3, tail=[0, 0, 0, 1], head=[2, 2, 1, 2],
                  nominal=[20.0, 25.0, 10.0, 10.0], attacked=[60.0, 30.0, 35.0, 35.0],
                  directed=False, source=0, target=2)
    ref = reference_game(g, 1)
    for solver in ("flow", "parametric", "double-oracle", "enumerate"):
        check_equilibrium(g, solve_meta_game(g, solver=solver), 1, ref)


def test_comb_decomposition_sum_just_above_an_integer():
    # found by hypothesis: marginals summing to 1 + 1e-10 (LP round-off) once indexed past the end
    sets, probs = comb_decomposition(np.array([1e-10, 1.0]))
    assert sets[0] == (1,) and all(len(a) == 1 for a in sets)
    assert probs[0] == pytest.approx(1.0, abs=1e-9) and probs.sum() == pytest.approx(1.0)
