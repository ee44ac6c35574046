"""The parametric min-cost-flow solver (successive shortest paths): exact against enumeration."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from metagame_reference import check_equilibrium, complete_dag, reference_game, sparse_graph
from planner.costgraph import CostGraph
from planner.errors import MetaGameError, SolverLimitError
from planner.meta_game import solve_meta_game
from planner.parametric import parametric_meta_game


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 12), directed=st.booleans(),
       budget=st.integers(1, 3), kind=st.sampled_from(["edge-game", "random"]),
       parallel=st.booleans())
def test_parametric_equals_enumeration_sparse(seed, n, directed, budget, kind, parallel):
    g = sparse_graph(seed, n, directed, kind, parallel=parallel)
    r = parametric_meta_game(g, budget=budget)
    assert r.solver == "parametric" and r.status == 0
    check_equilibrium(g, r, budget, reference_game(g, budget))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 10), budget=st.integers(1, 2),
       kind=st.sampled_from(["edge-game", "random"]))
def test_parametric_equals_enumeration_complete_dag(seed, n, budget, kind):
    g = complete_dag(seed, n, kind)
    r = parametric_meta_game(g, budget=budget)
    check_equilibrium(g, r, budget, reference_game(g, budget))


def test_unlimited_path_is_played_pure():
    # the direct edge cannot be hurt (w = m): once the attacked detour costs more, t = 0
    g = CostGraph(n_nodes=3, tail=[0, 0, 1], head=[2, 1, 2], nominal=[30.0, 10.0, 10.0],
                  attacked=[30.0, 40.0, 40.0], directed=False, source=0, target=2)
    r = parametric_meta_game(g)
    assert r.value == pytest.approx(30.0, abs=1e-12) and r.paths == ((0, 2),)
    assert "t = 0" in r.message
    check_equilibrium(g, r, 1, reference_game(g, 1))


def test_zero_cost_edges_and_cycles():
    # zero nominal costs, a directed cycle 1 -> 2 -> 1 and a dead end
    g = CostGraph(n_nodes=5, tail=[0, 1, 2, 2, 0, 1], head=[1, 2, 1, 4, 2, 3],
                  nominal=[0.0, 0.0, 0.0, 5.0, 1.0, 0.0], attacked=[9.0, 3.0, 4.0, 8.0, 2.0, 7.0],
                  directed=True, source=0, target=4)
    for budget in (1, 2, 3):
        r = parametric_meta_game(g, budget=budget)
        check_equilibrium(g, r, budget, reference_game(g, budget))


def test_refusals():
    neg = CostGraph(n_nodes=2, tail=[0, 0], head=[1, 1], nominal=[4.0, 2.0],
                    attacked=[3.0, 3.0], directed=False, source=0, target=1)
    with pytest.raises(MetaGameError, match="w_e < m_e"):
        parametric_meta_game(neg)
    assert solve_meta_game(neg).solver != "parametric"        # auto goes elsewhere
    g = complete_dag(0, 9)
    with pytest.raises(SolverLimitError, match="augmenting paths"):
        parametric_meta_game(g, max_paths=1)


def test_runs_count_and_message():
    g = complete_dag(3, 12)
    r = parametric_meta_game(g)
    ref = solve_meta_game(g, solver="flow")
    assert abs(r.value - ref.value) <= 1e-9 * ref.value
    # one shortest-path run per path length (each run's max-flow phase sends all the paths of
    # that length), not one per path
    assert r.rounds <= len(r.paths) + 1 and "successive shortest paths" in r.message
    assert "max-flow phases" in r.message
    assert np.isclose(r.attack_marginals.sum(), 1.0)
