"""Meta-game solvers (planner.meta_game and friends) against independent references.

References come from tests/metagame_reference.py (networkx path enumeration + a plain LP, and
an own 2x2 edge-game recursion) or from the issue text (the paper's simple network).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from metagame_reference import S_PAPER, check_equilibrium, complete_dag, edge_game_value, \
    reference_game, reference_paths, sparse_graph
from planner.costgraph import CostGraph
from planner.errors import MetaGameError, SolverLimitError
from planner.meta_game import algorithm1, enumerate_meta_game, meta_game_matrix, \
    negative_delta, simple_paths, solve_meta_game

EXACT = ("enumerate", "flow", "parametric", "double-oracle", "auto")

# -- the paper's simple network (Section IV, Fig. simple_network) ---------------------------
W_NE = 86.648285585169          # issue text
L_SEA = 127.75981735886
W3, W6 = 73.92156862745, 127.75981735886


def simple_network(directed: bool = False) -> CostGraph:
    w3, w6 = edge_game_value(S_PAPER, 3), edge_game_value(S_PAPER, 6)
    # S-1 (K=3), 1-T (K=3), S-T (K=6); m = 10 K
    return CostGraph(n_nodes=3, tail=[0, 1, 0], head=[1, 2, 2], nominal=[30.0, 30.0, 60.0],
                     attacked=[w3, w3, w6], directed=directed, source=0, target=2,
                     node_names=["S", "1", "T"])


def test_edge_game_reference_values():
    assert edge_game_value(S_PAPER, 3) == pytest.approx(W3, abs=1e-10)
    assert edge_game_value(S_PAPER, 6) == pytest.approx(W6, abs=1e-10)


@pytest.mark.parametrize("solver", EXACT)
@pytest.mark.parametrize("directed", [False, True])
def test_simple_network(solver, directed):
    g = simple_network(directed)
    r = solve_meta_game(g, solver=solver)
    assert r.value == pytest.approx(W_NE, abs=1e-9)
    assert r.heuristic_value == pytest.approx(L_SEA, abs=1e-10)
    assert r.heuristic_path == (0, 2)
    probs = dict(zip(r.paths, r.path_probabilities))
    assert probs[(0, 2)] == pytest.approx(0.393, abs=5e-4)          # errata: ~0.39, not > 0.5
    assert probs[(0, 1, 2)] == pytest.approx(1 - probs[(0, 2)], abs=1e-12)
    assert r.status == 0 and r.solver in ("enumerate", "flow", "parametric", "double-oracle")
    check_equilibrium(g, r, 1)


def test_simple_network_algorithm1():
    g = simple_network()
    nodes, edges, value = algorithm1(g)
    assert nodes == (0, 2) and edges == (2,)
    assert value == pytest.approx(L_SEA, abs=1e-10)
    r = solve_meta_game(g, solver="algorithm1")
    assert r.solver == "algorithm1" and r.value == pytest.approx(L_SEA, abs=1e-10)
    assert r.paths == ((0, 2),) and r.attacks == ((2,),) and r.status == 3
    assert r.upper_bound >= W_NE and r.lower_bound <= W_NE


def test_meta_game_matrix_simple_network():
    g = simple_network()
    W = meta_game_matrix(g, [(2,), (0, 1)], [(0,), (1,), (2,)])
    w3, w6 = g.attacked[0], g.attacked[2]
    expected = np.array([[60.0, 60.0, w6], [w3 + 30.0, w3 + 30.0, 60.0]])
    np.testing.assert_allclose(W, expected, rtol=0, atol=1e-12)
    W2 = meta_game_matrix(g, [(2,), (0, 1)], [(0, 1)])
    np.testing.assert_allclose(W2[:, 0], [60.0, 2 * w3], atol=1e-12)


# -- every solver == the reference on random small roadmaps ------------------------------------
CASES = ([("sparse", s, n, d, k) for s, (n, d, k) in enumerate(
            [(n, d, k) for n in (4, 6, 8, 10, 12) for d in (False, True)
             for k in ("edge-game", "random")])]
         + [("dag", s, n, True, k) for s, (n, k) in enumerate(
            [(n, k) for n in (4, 6, 8, 10, 12) for k in ("edge-game", "random")])])


def _graph(case):
    kind, seed, n, directed, costs = case
    if kind == "sparse":
        return sparse_graph(seed, n, directed, costs)
    return complete_dag(seed, n, costs)


@pytest.mark.parametrize("budget", [1, 2])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-n{c[2]}-{'dir' if c[3] else 'und'}"
                                                      f"-{c[4]}-s{c[1]}")
def test_solvers_match_reference(case, budget):
    g = _graph(case)
    ref = reference_game(g, budget)
    for solver in ("enumerate", "flow", "double-oracle", "auto"):
        r = solve_meta_game(g, solver=solver, budget=budget)
        check_equilibrium(g, r, budget, ref)
    a = solve_meta_game(g, solver="algorithm1", budget=budget)
    assert a.value >= ref[3] - 1e-9 * max(1.0, ref[3])      # L_SEA >= W_NE (delta >= 0)


def test_simple_paths_match_networkx():
    for seed in range(6):
        g = sparse_graph(seed, 9, directed=bool(seed % 2), parallel=True)
        mine = sorted(e for _, e in simple_paths(g))
        assert mine == sorted(reference_paths(g))
        for nodes, edges in simple_paths(g):
            assert g.node_path(edges) == nodes


# -- equilibrium property (hypothesis) ---------------------------------------------------------
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), n=st.integers(3, 9), directed=st.booleans(),
       costs=st.sampled_from(["edge-game", "random"]), budget=st.integers(1, 3),
       parallel=st.booleans())
def test_equilibrium_property(seed, n, directed, costs, budget, parallel):
    g = sparse_graph(seed, n, directed, costs, parallel=parallel)
    ref = reference_game(g, budget)
    for solver in ("enumerate", "flow", "double-oracle"):
        check_equilibrium(g, solve_meta_game(g, solver=solver, budget=budget), budget, ref)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), n=st.integers(3, 9), budget=st.integers(1, 2),
       parallel=st.booleans())
def test_negative_delta_undirected_exact(seed, n, budget, parallel):
    """Some w_e < m_e: the flow solvers use the exact attackable set (block-cut tree)."""
    g = sparse_graph(seed, n, False, "negative", parallel=parallel)
    ref = reference_game(g, budget)
    for solver in ("enumerate", "flow", "double-oracle", "auto"):
        r = solve_meta_game(g, solver=solver, budget=budget)
        check_equilibrium(g, r, budget, ref)
        if negative_delta(g):         # exact game: sets of exactly min(B, #attackable) edges
            assert all(len(a) == min(budget, len(ref[4])) for a in r.attacks)


def test_negative_delta_directed():
    # a DAG: decidable, exact
    g = complete_dag(3, 7, "negative")
    ref = reference_game(g, 2)
    for solver in ("flow", "double-oracle", "enumerate"):
        check_equilibrium(g, solve_meta_game(g, solver=solver, budget=2), 2, ref)
    # a directed cycle through relevant edges: flow/double-oracle refuse, auto enumerates
    tail = [0, 1, 2, 1, 3]
    head = [1, 2, 1, 3, 4]
    g = CostGraph(n_nodes=5, tail=tail, head=head, nominal=[10.0, 10, 10, 40, 10],
                  attacked=[5.0, 30, 30, 20, 30], directed=True, source=0, target=4)
    for solver in ("flow", "double-oracle"):
        with pytest.raises(MetaGameError, match="NP-hard"):
            solve_meta_game(g, solver=solver)
    r = solve_meta_game(g, solver="auto")
    assert r.solver == "enumerate"
    check_equilibrium(g, r, 1)


def test_single_edge_and_budget_larger_than_attackable():
    g = CostGraph(n_nodes=3, tail=[0, 0, 2], head=[1, 2, 1], nominal=[5.0, 1.0, 1.0],
                  attacked=[9.0, 3.0, 4.0], directed=True, source=0, target=1)
    ref = reference_game(g, 5)
    for solver in EXACT:
        check_equilibrium(g, solve_meta_game(g, solver=solver, budget=5), 5, ref)


def test_zero_costs_and_zero_delta():
    # zero-cost edges (explicit zeros must stay edges for Dijkstra) and delta = 0 everywhere
    g = CostGraph(n_nodes=4, tail=[0, 1, 0, 2], head=[1, 3, 2, 3], nominal=[0.0, 0, 1, 0],
                  attacked=[0.0, 0, 1, 0], directed=False, source=0, target=3)
    for solver in EXACT:
        r = solve_meta_game(g, solver=solver)
        assert r.value == 0.0 and r.paths == ((0, 1, 3),)
        check_equilibrium(g, r, 1)


def test_deterministic():
    g = sparse_graph(11, 12, False, "random")
    for solver in ("enumerate", "flow", "double-oracle"):
        a = solve_meta_game(g, solver=solver, budget=2)
        b = solve_meta_game(g, solver=solver, budget=2)
        assert a.value == b.value and a.paths == b.paths and a.attacks == b.attacks
        assert np.array_equal(a.path_probabilities, b.path_probabilities)
        assert np.array_equal(a.attack_probabilities, b.attack_probabilities)


# -- limits and errors ---------------------------------------------------------------------------
def test_enumerate_refuses_quickly():
    g = complete_dag(0, 40)                    # 2^38 simple paths
    t0 = time.perf_counter()
    with pytest.raises(SolverLimitError, match=r"more than 1000 simple paths.*double-oracle"):
        enumerate_meta_game(g, max_paths=1000)
    assert time.perf_counter() - t0 < 2.0
    t0 = time.perf_counter()
    with pytest.raises(SolverLimitError, match="double-oracle"):
        solve_meta_game(g, solver="enumerate")
    assert time.perf_counter() - t0 < 10.0
    r = solve_meta_game(g)                     # auto -> parametric
    assert r.solver == "parametric" and r.status == 0


def test_enumerate_step_budget_on_dead_ends():
    # a long ladder: few s-t paths through a bridge, but a huge dead-end region hanging off s
    n_ladder = 60
    tail, head = [], []
    for i in range(n_ladder - 1):                 # ladder nodes 0..2*n_ladder-1
        tail += [2 * i, 2 * i + 1, 2 * i]
        head += [2 * i + 2, 2 * i + 3, 2 * i + 1]
    t = 2 * n_ladder
    tail += [0]
    head += [t]
    n = t + 1
    E = len(tail)
    g = CostGraph(n_nodes=n, tail=tail, head=head, nominal=np.ones(E), attacked=2 * np.ones(E),
                  directed=False, source=0, target=t)
    t0 = time.perf_counter()
    with pytest.raises(SolverLimitError):
        simple_paths(g, 10**9, max_steps=200_000)
    assert time.perf_counter() - t0 < 5.0


def test_unreachable_goal():
    with pytest.raises(MetaGameError, match=r"goal 'T' is not reachable from start 'S'"):
        CostGraph(n_nodes=4, tail=[0, 2], head=[1, 3], nominal=[1.0, 1.0], attacked=[2.0, 2.0],
                  directed=False, source=0, target=3, node_names=["S", "A", "B", "T"])
    with pytest.raises(MetaGameError, match="not reachable"):       # wrong direction
        CostGraph(n_nodes=2, tail=[1], head=[0], nominal=[1.0], attacked=[2.0], directed=True,
                  source=0, target=1)


@pytest.mark.parametrize("kwargs, match", [
    (dict(nominal=[-1.0, 1.0]), r"edge 'S'-'T'.*nominal cost -1 is negative"),
    (dict(attacked=[np.nan, 1.0]), "must be finite"),
    (dict(target=0), "start and goal are the same node 'S'"),
    (dict(target=7), "target 7 is not a node index"),
    (dict(head=[1, 5]), "edge 1: head node index 5 is outside"),
    (dict(head=[1]), "head has 1 entries"),
])
def test_cost_graph_validation(kwargs, match):
    base = dict(n_nodes=2, tail=[0, 0], head=[1, 1], nominal=[1.0, 2.0], attacked=[2.0, 3.0],
                directed=False, source=0, target=1, node_names=["S", "T"])
    base.update(kwargs)
    with pytest.raises(MetaGameError, match=match):
        CostGraph(**base)


def test_solver_argument_errors():
    g = simple_network()
    with pytest.raises(MetaGameError, match="unknown meta-game solver 'fast'"):
        solve_meta_game(g, solver="fast")
    with pytest.raises(MetaGameError, match="attack budget"):
        solve_meta_game(g, budget=0)
    neg = CostGraph(n_nodes=2, tail=[0, 0], head=[1, 1], nominal=[1.0, 2.0],
                    attacked=[-1.0, 3.0], directed=False, source=0, target=1)
    for solver in ("flow", "double-oracle", "algorithm1"):
        with pytest.raises(MetaGameError, match="negative attacked cost"):
            solve_meta_game(neg, solver=solver)
    r = solve_meta_game(neg)                  # auto: enumeration handles w_e < 0
    # W = [[-1, 1], [2, 3]] (rows: paths e0, e1; columns: attack e0, e1): value 1
    assert r.solver == "enumerate" and r.value == pytest.approx(1.0, abs=1e-12)
    check_equilibrium(neg, r, 1)


def test_double_oracle_round_limit_keeps_certified_bounds():
    g = simple_network()
    r = solve_meta_game(g, solver="double-oracle", max_rounds=1)
    assert r.status == 1 and r.rounds == 1 and "round limit" in r.message
    assert r.lower_bound <= W_NE - 1.0 and r.upper_bound >= W_NE + 1.0   # not yet closed
    full = solve_meta_game(g, solver="double-oracle")
    assert full.status == 0 and full.rounds > 1
    with pytest.raises(MetaGameError, match="max_rounds"):
        solve_meta_game(g, solver="double-oracle", max_rounds=0)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(-5, 40), max_size=60))
def test_sorted_unique_is_np_unique(values):
    from planner._arrays import sorted_unique

    a = np.array(values, dtype=np.int64)
    got = sorted_unique(a)
    assert got.dtype == a.dtype and got.tolist() == np.unique(a).tolist()
    assert sorted_unique(a.reshape(-1, 1) if len(a) else a).tolist() == np.unique(a).tolist()
