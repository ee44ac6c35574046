"""The scaling exact meta-game solver: double oracle over paths and attack sets.

A restricted game (a few paths P' x a few attack sets A') is solved by LP; then each player's
best response to the other's restricted mix in the *full* game is computed:

- defender: the shortest s-t path with weights ``m_e + delta_e q_e`` where ``q_e = P(e
  attacked)`` (``= (1 - q_e) m_e + q_e w_e >= 0``): one scipy csgraph Dijkstra from the source,
  stopped at the restricted game's best path length (``limit``), on a CSR matrix built once
  and patched in place at the few attacked edges;
- attacker: the top-B edges by ``delta_e x_e`` where ``x_e = P(e on the path)``.

Their values bound the game value: ``lower = dist_q(s, t) <= W_NE <= m.x + topB(delta x) =
upper``. New best responses join the restricted game until ``upper - lower <= tol * max(1,
|value|)``. With B = 1 every single-edge attack on a restricted path is in the restricted game
(small graphs; past 1000 edges the 4 best single-edge replies join each round). Seeded with Algorithm 1's path and its worst attack. Exact (both bounds are attained
by the returned mixes), and each round costs one Dijkstra plus one small LP.

References
----------
S. Banik, S. D. Bopardikar, Eq. (MGZS-sol), Algorithm 1 (seed);
H. B. McMahan, G. Gordon, A. Blum, "Planning in the presence of cost functions controlled by an
adversary", ICML 2003 (double oracle).
"""

from __future__ import annotations

import time

import numpy as np

from .costgraph import CostGraph, ShortestPathOracle
from .enumerate import solve_matrix_lp
from .errors import MetaGameError
from .meta_result import MetaGameResult, attacker_best_response, budget_semantics, \
    defender_best_response, make_result, marginals_of, require_nonnegative_attacked, usage_of

__all__ = ["double_oracle_meta_game"]

#: with B = 1, all single-edge attacks on restricted paths join the game up to this many edges
_SINGLES_MAX_EDGES = 1000
#: ... past it, this many best single-edge replies join per round
_EXTRA_ATTACKS = 4


def double_oracle_meta_game(graph: CostGraph, *, budget: int = 1, tol: float = 1e-9,
                            max_rounds: int = 1000) -> MetaGameResult:
    """Exact meta-game equilibrium by double oracle.

    Parameters
    ----------
    graph : CostGraph
        Needs ``w_e >= 0``; with some ``delta_e < 0`` also a decidable attackable set.
    budget : int
        Attack budget B.
    tol : float
        Stop when ``upper - lower <= tol * max(1, |value|)``.
    max_rounds : int
        Round limit (status 1 if reached; the bounds are still certified).

    Returns
    -------
    MetaGameResult
        ``solver="double-oracle"``, ``rounds`` = restricted games solved.

    Raises
    ------
    MetaGameError
        ``w_e < 0`` or undecidable attackable set.

    References
    ----------
    Eq. (MGZS-sol); Algorithm 1 (seed).
    """
    from .heuristic import heuristic_bound

    t0 = time.perf_counter()
    if int(max_rounds) < 1:
        raise MetaGameError(f"double oracle: max_rounds must be >= 1, got {max_rounds!r}")
    require_nonnegative_attacked(graph, "double-oracle")
    B, att = budget_semantics(graph, budget)
    # Every restricted game contains Algorithm 1's path, so its value (and the restricted
    # best path length under the attacker's mix, which bounds each Dijkstra) is <= ub, what
    # that path concedes in the full game. A path beating ub under some mix has floor cost
    # sum min(m_e, w_e) <= ub: the oracle only needs the arcs of that ellipse (exact pruning).
    heur, ub, a_seed = heuristic_bound(graph, budget, B, att)
    hedges = heur[1]
    oracle = ShortestPathOracle(graph, graph.nominal, graph.ellipse_arcs(ub, att))
    # B_eff = 1: every single-edge attack on a restricted path joins the restricted game, so
    # the attacker's side is always a best response (upper == restricted value) and only the
    # defender's oracle drives the rounds (fewer rounds; exactness is unaffected: the bounds
    # below are still certified on the full game).
    game = _RestrictedGame(graph, att, singles=B == 1 and graph.n_edges <= _SINGLES_MAX_EDGES)
    game.add_path(tuple(hedges))
    game.add_attack(a_seed)
    game.add_singles(tuple(hedges))

    status, rounds, best = _run_rounds(graph, oracle, game, B, att, tol, max_rounds)
    y, z, v, lower, upper = best
    msg = _summary(status, rounds, max_rounds, game, att, lower, upper)
    if not np.isfinite(lower) or not np.isfinite(upper):
        raise MetaGameError("double oracle: non-finite bounds")
    return make_result(graph, solver="double-oracle", value=min(max(v, lower), upper),
                       path_edges=game.paths, path_probs=y, attacks=game.attacks,
                       attack_probs=z, heuristic=heur, budget=budget, rounds=rounds,
                       lower=lower, upper=upper, status=status, message=msg,
                       seconds=time.perf_counter() - t0)


class _RestrictedGame:
    """The restricted game P' x A' and its payoff matrix ``W`` (Eq. meta-game_W_matrix).

    ``W[i, j] = m(pi_i) + sum_{e in A_j, e in pi_i} delta_e``; ``known`` lists the edges of the
    restricted paths in order of first appearance (the attacker oracle's candidates).
    """

    def __init__(self, graph: CostGraph, att: np.ndarray | None, *, singles: bool):
        self.m, self.delta, self.att, self.singles = graph.nominal, graph.delta, att, singles
        self.paths: list[tuple[int, ...]] = []
        self.pcost: list[float] = []          # m(pi)
        self.pindex: dict[tuple[int, ...], int] = {}
        self.known: list[int] = []            # edges of the restricted paths, first seen
        self.known_set: set[int] = set()
        self.attacks: list[tuple[int, ...]] = []
        self.aindex: dict[tuple[int, ...], int] = {}
        self.W = np.zeros((0, 0))

    def add_path(self, p: tuple[int, ...]) -> None:
        """Add path ``p`` (a new row of W) unless already present."""
        if p in self.pindex:
            return
        delta = self.delta
        self.pindex[p] = len(self.paths)
        self.paths.append(p)
        self.pcost.append(float(self.m[list(p)].sum()))
        for e in p:
            if e not in self.known_set:
                self.known_set.add(e)
                self.known.append(e)
        ps = set(p)
        row = np.array([self.pcost[-1] + sum(float(delta[e]) for e in a if e in ps)
                        for a in self.attacks])
        self.W = np.vstack([self.W, row.reshape(1, len(self.attacks))])

    def add_attack(self, a: tuple[int, ...]) -> None:
        """Add attack set ``a`` (a new column of W) unless already present."""
        if a in self.aindex:
            return
        delta = self.delta
        self.aindex[a] = len(self.attacks)
        self.attacks.append(a)
        col = np.array([self.pcost[i] + sum(float(delta[e]) for e in a if e in set(p))
                        for i, p in enumerate(self.paths)])
        self.W = np.hstack([self.W, col[:, None]])

    def add_singles(self, p: tuple[int, ...]) -> None:
        """With ``singles``: every attackable single-edge attack on path ``p`` joins."""
        if self.singles:
            for e in p:
                if float(self.delta[e]) > 0 and (self.att is None or self.att[e]):
                    self.add_attack((int(e),))

    def best_path_cost(self, q: dict) -> float:
        """The restricted game's best path length under attack marginals ``q``."""
        delta = self.delta
        return min(self.pcost[i] + sum(float(delta[e]) * q[e] for e in p if e in q)
                   for i, p in enumerate(self.paths))


def _run_rounds(graph: CostGraph, oracle: ShortestPathOracle, game: _RestrictedGame, B: int,
                att: np.ndarray | None, tol: float, max_rounds: int):
    """Solve restricted games until the bounds close (0), the round limit (1) or a stall (2).

    Returns ``(status, rounds, (y, z, v, lower, upper))`` of the last restricted game, with
    ``lower = dist_q(s, t) <= W_NE <= m.x + topB(delta x) = upper`` (Eq. MGZS-sol).
    """
    m = graph.nominal
    status, rounds = 1, 0
    best = None
    while rounds < max_rounds:
        rounds += 1
        y, z, v, _, _ = solve_matrix_lp(game.W)
        x = usage_of(game.paths, y)
        gain, abr = attacker_best_response(graph, x, B, att, known=game.known)
        upper = float(sum(m[e] * xe for e, xe in x.items())) + gain
        q = marginals_of(game.attacks, z)
        # the restricted game's best path under q bounds dist(s, t): Dijkstra stops there
        bound = game.best_path_cost(q)
        lower, pbr = defender_best_response(oracle, q,
                                            limit=bound + 1e-9 * max(1.0, abs(bound)))
        best = (y, z, v, lower, upper)
        if upper - lower <= tol * max(1.0, abs(v)):
            status = 0
            break
        if not _grow(game, pbr, abr, x, B, graph.delta, att):
            status = 2
            break
    return status, rounds, best


def _grow(game: _RestrictedGame, pbr: tuple[int, ...], abr: tuple[int, ...], x: dict, B: int,
          delta: np.ndarray, att: np.ndarray | None) -> bool:
    """Add the best responses (and, B = 1 on large graphs, a few more single-edge attacks).

    Returns whether a best response was new (False: the double oracle stalled).
    """
    grew = False
    if pbr not in game.pindex:
        game.add_path(pbr)
        game.add_singles(pbr)
        grew = True
    if abr not in game.aindex:
        game.add_attack(abr)
        grew = True
    if B == 1 and not game.singles:
        # a few more single-edge attacks per round: the next best replies to x
        top = sorted(((-float(delta[e]) * xe, e) for e, xe in x.items()
                      if float(delta[e]) > 0 and (att is None or att[e])))[:_EXTRA_ATTACKS]
        for _, e in top:
            game.add_attack((int(e),))
    return grew


def _summary(status: int, rounds: int, max_rounds: int, game: _RestrictedGame,
             att: np.ndarray | None, lower: float, upper: float) -> str:
    """The result's message: rounds, restricted game size, game kind, stop reason, gap."""
    msg = {0: "bounds closed", 1: f"round limit {max_rounds} reached",
           2: "stalled: best responses already in the restricted game (LP precision)"}[status]
    return (f"double oracle: {rounds} rounds, {len(game.paths)} paths x {len(game.attacks)} "
            f"attack sets ({'exact attackable set' if att is not None else 'at-most-B game'}), "
            f"{msg}, gap {upper - lower:.3g}")
