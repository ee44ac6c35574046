"""The meta-game over a roadmap (Section II / IV of the paper): one front door, five solvers.

The defender picks a simple start-goal path ``pi``, the attacker an attack set ``A`` of at most
``B`` attackable edges (B = 1 in the paper: exactly one edge); the attacker receives (Eq.
meta-game_W_matrix)

    W[pi, A] = sum_{e in pi} m_e + sum_{e in pi & A} (w_e - m_e),

and ``W_NE = min_y max_z y'Wz`` (Eq. MGZS-sol). Solvers (all return :class:`MetaGameResult`):

- ``"enumerate"`` -- :func:`enumerate_meta_game`, the paper's method (all paths x attack sets,
  one LP); refuses past ``max_paths`` simple paths.
- ``"flow"`` -- :func:`flow_meta_game`, the exact polynomial edge-usage LP + flow decomposition.
- ``"parametric"`` -- :func:`parametric_meta_game`, exact parametric min-cost flow (successive
  shortest paths, no LP) when every ``w_e >= m_e``; the default.
- ``"double-oracle"`` -- :func:`double_oracle_meta_game`, exact, also for ``w_e < m_e``; scales to
  10^6 nodes.
- ``"algorithm1"`` -- :func:`algorithm1_meta_game`, the paper's heuristic (not an equilibrium).

Budget semantics: attack sets have ``min(B, #attackable)`` edges. With every ``delta_e = w_e -
m_e >= 0`` (the paper's matrices: ``s_{D,NA} >= s_{ND,NA}``) the value equals that of the "at
most B" game, which the flow and double-oracle solvers then use (their sets may be smaller than
B; padding them cannot lower W). With some ``delta_e < 0`` they need the attackable set
(:mod:`planner.attackable`: exact for undirected graphs, NP-hard for directed graphs with cycles,
where they raise and ``auto`` falls back to enumeration).

References
----------
S. Banik, S. D. Bopardikar, "Secure Route Planning Using Dynamic Games with Stopping States",
Section II (Eqs. edge_weight, we, MGZS-sol), Section IV (Eq. meta-game_W_matrix, Algorithm 1).
"""

from __future__ import annotations

import math
import time

from . import SOLVERS
from .costgraph import CostGraph
from .double_oracle import double_oracle_meta_game
from .enumerate import MAX_PATHS, _solve_enumerated, enumerate_meta_game, meta_game_matrix, \
    simple_paths
from .errors import MetaGameError, SolverLimitError
from .flow import flow_meta_game
from .heuristic import algorithm1, algorithm1_meta_game
from .meta_result import MetaGameResult, _check_budget, negative_delta
from .parametric import parametric_meta_game

__all__ = ["MetaGameResult", "CostGraph", "solve_meta_game", "enumerate_meta_game",
           "flow_meta_game", "parametric_meta_game", "double_oracle_meta_game", "algorithm1", "algorithm1_meta_game",
           "meta_game_matrix", "simple_paths", "negative_delta", "SOLVERS", "AUTO_MAX_PATHS", "AUTO_MAX_EDGES"]

#: ``auto`` enumerates when the graph has at most this many edges ...
AUTO_MAX_EDGES = 2000
#: ... and at most this many simple paths (counted with a small step budget).
AUTO_MAX_PATHS = 256
_AUTO_STEPS = 50_000
_AUTO_MAX_ENTRIES = 50_000


def solve_meta_game(graph: CostGraph, *, solver: str = "auto", budget: int = 1,
                    tol: float = 1e-9, max_paths: int = MAX_PATHS,
                    max_rounds: int = 1000) -> MetaGameResult:
    """Solve the meta-game (Eq. MGZS-sol) with the chosen solver.

    Parameters
    ----------
    graph : CostGraph
    solver : {"auto", "enumerate", "flow", "parametric", "double-oracle", "algorithm1"}
        ``"auto"``: ``parametric`` when every ``w_e >= m_e >= 0`` (the paper's matrices: one
        shortest-path run per equilibrium path and no LP; the fastest exact solver measured
        from 4 to 10^5 nodes, and within 1.3x of the double oracle at 10^6, see the README;
        a pathological augmenting-path count falls through to the rules below); otherwise
        enumeration if the graph has at most
        ``AUTO_MAX_EDGES`` edges, at most ``AUTO_MAX_PATHS`` = 256 simple paths (enumerated
        lazily, at most 50000 DFS steps) and W at most 50000 entries; else double oracle. If
        double oracle cannot run (``w_e < 0``, or ``delta_e < 0`` on a directed graph with
        cycles) auto falls back to enumeration (which refuses past ``max_paths``).
    budget : int
        Attack budget B (edges attacked), default 1 as in the paper.
    tol : float
        Relative optimality gap of the double-oracle / flow certificates.
    max_paths : int
        Path limit of the enumeration.
    max_rounds : int
        Double-oracle round limit.

    Returns
    -------
    MetaGameResult

    Raises
    ------
    MetaGameError
        Unknown solver, invalid budget, or a solver that cannot handle the graph.
    SolverLimitError
        Enumeration past its limit.

    References
    ----------
    Eq. (MGZS-sol), Eq. (meta-game_W_matrix), Algorithm 1.
    """
    if not isinstance(graph, CostGraph):
        raise MetaGameError(f"solve_meta_game needs a CostGraph, got {type(graph).__name__}")
    B = _check_budget(budget)
    if solver not in SOLVERS:
        raise MetaGameError(f"unknown meta-game solver {solver!r}; expected one of "
                            + ", ".join(repr(s) for s in SOLVERS))
    if solver == "enumerate":
        return enumerate_meta_game(graph, budget=B, max_paths=max_paths)
    if solver == "flow":
        return flow_meta_game(graph, budget=B, tol=tol)
    if solver == "parametric":
        return parametric_meta_game(graph, budget=B, tol=tol)
    if solver == "double-oracle":
        return double_oracle_meta_game(graph, budget=B, tol=tol, max_rounds=max_rounds)
    if solver == "algorithm1":
        return algorithm1_meta_game(graph, budget=B)
    # auto
    t0 = time.perf_counter()
    if not negative_delta(graph):             # (a CostGraph has every m_e >= 0)
        try:
            return parametric_meta_game(graph, budget=B, tol=tol)
        except SolverLimitError:
            pass                      # pathological augmenting-path count: the others below
    if graph.n_edges <= AUTO_MAX_EDGES:
        try:
            found = simple_paths(graph, AUTO_MAX_PATHS, max_steps=_AUTO_STEPS)
        except SolverLimitError:
            found = None
        if found is not None:
            n_att = len({e for _, p in found for e in p})
            if len(found) * math.comb(n_att, min(B, n_att)) <= _AUTO_MAX_ENTRIES:
                return _solve_enumerated(graph, found, B, _AUTO_MAX_ENTRIES, t0)
    try:
        return double_oracle_meta_game(graph, budget=B, tol=tol, max_rounds=max_rounds)
    except MetaGameError as exc:
        try:
            return enumerate_meta_game(graph, budget=B, max_paths=max_paths)
        except SolverLimitError as lim:
            raise SolverLimitError(f"{exc}; enumeration fallback refused: {lim}") from None

