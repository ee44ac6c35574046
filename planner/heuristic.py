"""Algorithm 1 of the paper: the shortest path on the attacked costs and its worst attack.

``pi_SP = Dijkstra(w)``; ``L_SEA = max_{e in pi_SP} W[pi_SP, e]`` (errata: the last line of
Algorithm 1 is a max, not an argmax). With an attack budget B the attack is the top-B edges of
``pi_SP`` by ``delta_e``. It is a heuristic, not an equilibrium: ``L_SEA >= W_NE``.

References
----------
S. Banik, S. D. Bopardikar, Section IV, Algorithm 1 ("Shortest path edge attack").
"""

from __future__ import annotations

import time

import numpy as np

from .costgraph import CostGraph
from .errors import MetaGameError
from .meta_result import MetaGameResult, _check_budget, attacker_best_response, \
    budget_semantics, defender_best_response, make_result, require_nonnegative_attacked

__all__ = ["algorithm1", "algorithm1_meta_game"]


def algorithm1(graph: CostGraph, *, budget: int = 1
               ) -> tuple[tuple[int, ...], tuple[int, ...], float]:
    """Algorithm 1: Dijkstra on ``w_e``, then the path's worst attack.

    Parameters
    ----------
    graph : CostGraph
    budget : int
        Attack budget B (B = 1 in the paper).

    Returns
    -------
    path_nodes, path_edges, L_SEA
        ``L_SEA = sum_{e in pi} m_e + (sum of the top-B delta_e over e in pi)``; for B = 1 this
        is ``max_{e in pi_SP} W[pi_SP, e]`` (Eq. meta-game_W_matrix).

    Raises
    ------
    MetaGameError
        If some ``w_e < 0`` (Dijkstra needs non-negative weights) or the budget is invalid.

    References
    ----------
    Algorithm 1 (last line: a max over the path's edges).
    """
    path, _ = _algorithm1(graph, budget)
    edges, attack, value = path
    return graph.node_path(edges), edges, value


def _algorithm1(graph: CostGraph, budget: int):
    B = _check_budget(budget)
    require_nonnegative_attacked(graph, "algorithm1")
    oracle = graph.attacked_oracle
    _, edges = oracle.path()
    ed = np.asarray(edges, dtype=np.int64)
    d = graph.delta[ed]
    order = sorted(range(ed.size), key=lambda i: (-d[i], int(ed[i])))[:B]
    attack = tuple(sorted(int(ed[i]) for i in order))
    value = float(graph.nominal[ed].sum() + d[order].sum())
    return (tuple(int(e) for e in edges), attack, value), oracle


def heuristic_bound(graph: CostGraph, budget: int, B: int, attackable: np.ndarray | None):
    """Algorithm 1's path, its best attack and what that concedes: ``ub >= W_NE``.

    Returns
    -------
    heuristic, ub, attack
        ``(nodes, edges, L_SEA)``, ``m(pi_SP) + max_A delta(pi_SP & A)`` and that ``A``.

    References
    ----------
    Algorithm 1; Eq. (meta-game_W_matrix) for the path's worst attack.
    """
    (hedges, _, hval), _ = _algorithm1(graph, budget)
    gain, attack = attacker_best_response(graph, {e: 1.0 for e in hedges}, B, attackable,
                                          known=hedges)
    ub = float(graph.nominal[list(hedges)].sum()) + gain
    return (graph.node_path(hedges), hedges, hval), ub, attack


def algorithm1_meta_game(graph: CostGraph, *, budget: int = 1) -> MetaGameResult:
    """Algorithm 1 as a :class:`MetaGameResult` (``solver="algorithm1"``).

    The defender flies ``pi_SP`` with probability 1, the attacker plays its worst attack set on
    that path; ``value = lower_bound = upper_bound = L_SEA`` is *not* the game value (status 3).

    References
    ----------
    Algorithm 1.
    """
    t0 = time.perf_counter()
    (edges, attack, value), _ = _algorithm1(graph, budget)
    nodes = graph.node_path(edges)
    # certified bounds on W_NE from the two pure strategies
    lower, _ = defender_best_response(graph.nominal_oracle, {e: 1.0 for e in attack})
    try:
        B, att = budget_semantics(graph, budget)
        gain, _ = attacker_best_response(graph, {e: 1.0 for e in edges}, B, att, known=edges)
        upper = float(graph.nominal[list(edges)].sum()) + gain
    except MetaGameError:
        upper = float("inf")
    return make_result(graph, solver="algorithm1", value=value, path_edges=[edges],
                       path_probs=np.ones(1), attacks=[attack], attack_probs=np.ones(1),
                       heuristic=(nodes, edges, value), budget=budget, rounds=1,
                       lower=lower, upper=upper, status=3,
                       message="Algorithm 1 (shortest path on w_e, worst attack on it): "
                               "a heuristic, L_SEA >= W_NE; bounds are those of its two pure "
                               "strategies",
                       seconds=time.perf_counter() - t0)
