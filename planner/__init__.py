"""secure-route's planner: edge-games with stopping states and the meta-game over a roadmap.

Pure functions and small result objects; no network or vehicle I/O. The public surface:

>>> import planner
>>> roadmap = planner.load_roadmap("missions/simple.json")
>>> route = planner.solve(roadmap)            # SecureRoute: W_NE, paths, attacks, policies
>>> path = route.sample(seed := 1)            # the path to fly

See ``planner.edge_game.solve_edge_game`` (Eq. V_k - lvl1, Theorem 1) and
``planner.meta_game.solve_meta_game`` (Eq. MGZS-sol, Algorithm 1).
"""

from __future__ import annotations

from .errors import GameError, MetaGameError, RoadmapError, SecureRouteError, SolverLimitError

__all__ = [
    "GameError", "MetaGameError", "RoadmapError", "SecureRouteError", "SolverLimitError",
    "load_roadmap", "roadmap_from_dict", "save_roadmap", "solve", "edge_costs",
    "solve_edge_game", "solve_matrix_game", "solve_meta_game", "SOLVERS",
]

#: meta-game solvers (see :func:`planner.meta_game.solve_meta_game`)
SOLVERS = ("auto", "enumerate", "flow", "parametric", "double-oracle", "algorithm1")

_LAZY = {
    "load_roadmap": "roadmap", "roadmap_from_dict": "roadmap", "save_roadmap": "roadmap",
    "Roadmap": "roadmap", "solve": "route", "edge_costs": "route", "SecureRoute": "route",
    "solve_edge_game": "edge_game", "solve_matrix_game": "stage_game",
    "solve_meta_game": "meta_game", "CostGraph": "costgraph",
}


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'planner' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f".{mod}", __name__), name)
