"""The meta-game's result type and the small helpers every solver shares.

:class:`MetaGameResult` is one frozen object for every solver (``enumerate``, ``flow``,
``parametric``, ``double-oracle``, ``algorithm1``); :func:`comb_decomposition` turns attack marginals into a
distribution over attack sets; :func:`attacker_best_response` / :func:`defender_best_response`
are the two best-response oracles used for certified bounds.

The game (Section II, Eqs. meta-game_W_matrix, MGZS-sol): the defender picks a simple start-goal
path ``pi``, the attacker an attack set ``A`` of attackable edges, and the attacker receives

    W[pi, A] = sum_{e in pi} m_e + sum_{e in pi & A} (w_e - m_e).

Attack sets have ``min(B, #attackable)`` edges (B = 1: exactly one edge, the paper). When every
``delta_e = w_e - m_e >= 0`` the value is the same if the attacker may attack *at most* B edges
(adding an edge to a set never lowers W), so the solvers then work with "at most B" and report
sets that may have fewer than B edges; such a set is payoff-equivalent to it padded with any
other attackable edges (padding can only raise W).

References
----------
S. Banik, S. D. Bopardikar, Section II, Eqs. (meta-game_W_matrix), (MGZS-sol).
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .costgraph import CostGraph, ShortestPathOracle
from .errors import MetaGameError

__all__ = ["MetaGameResult", "comb_decomposition", "attacker_best_response",
           "defender_best_response", "negative_delta", "budget_semantics"]

#: delta_e below ``-NEG_RTOL * max(1, max|w|, max|m|)`` counts as negative.
NEG_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class MetaGameResult:
    """Equilibrium (or heuristic) of the meta-game, as found by one solver.

    Attributes
    ----------
    value : float
        ``W_NE`` (Eq. MGZS-sol); for ``solver="algorithm1"`` it is ``L_SEA``.
    solver : str
        ``"enumerate" | "flow" | "parametric" | "double-oracle" | "algorithm1"``.
    paths : tuple of tuple of int
        Node sequences of the defender's support, most likely first.
    path_probabilities : numpy.ndarray
    path_edges : tuple of tuple of int
        Edge indices of each path, in flight order.
    attacks : tuple of tuple of int
        Attack sets (sorted edge indices), support of the attacker's mix.
    attack_probabilities : numpy.ndarray
    edge_usage : numpy.ndarray
        ``x_e = P(e on the flown path)``, shape (E,).
    attack_marginals : numpy.ndarray
        ``P(e attacked)``, shape (E,).
    heuristic_path : tuple of int
        Algorithm 1's path (node indices).
    heuristic_value : float
        ``L_SEA`` of Algorithm 1.
    budget : int
        Attack budget B.
    rounds : int
        Double-oracle rounds (1 for direct LPs).
    lower_bound, upper_bound : float
        Certified bounds on the game value: the attacker's mix guarantees ``lower_bound``
        against every path, the defender's mix concedes at most ``upper_bound`` to every attack.
    status : int
        0 = solved (bounds closed to tolerance); 1 = iteration limit; 2 = stalled; 3 = heuristic.
    message : str
    seconds : float
    """

    value: float
    solver: str
    paths: tuple
    path_probabilities: np.ndarray
    path_edges: tuple
    attacks: tuple
    attack_probabilities: np.ndarray
    edge_usage: np.ndarray
    attack_marginals: np.ndarray
    heuristic_path: tuple
    heuristic_value: float
    budget: int
    rounds: int
    lower_bound: float
    upper_bound: float
    status: int
    message: str
    seconds: float

    @property
    def gap(self) -> float:
        """``upper_bound - lower_bound``."""
        return float(self.upper_bound - self.lower_bound)


def negative_delta(graph: CostGraph) -> bool:
    """True if some edge has ``w_e < m_e`` (beyond rounding)."""
    scale = max(1.0, float(np.max(np.abs(graph.attacked))), float(np.max(graph.nominal)))
    return bool(np.any(graph.delta < -NEG_RTOL * scale))


def budget_semantics(graph: CostGraph, budget: int) -> tuple[int, np.ndarray | None]:
    """``(B_eff, attackable mask or None)``.

    With every ``delta_e >= 0`` "at most B" is used (same value, no attackable set needed):
    returns ``(B, None)``. Otherwise the exact game needs the attackable set (which may raise,
    see :func:`planner.attackable.attackable_edges`): returns ``(min(B, #att), mask)``.
    """
    B = _check_budget(budget)
    if not negative_delta(graph):
        return B, None
    from .attackable import attackable_edges

    att = attackable_edges(graph)
    return min(B, int(att.sum())), att


def _check_budget(budget) -> int:
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
        raise MetaGameError(f"attack budget must be an integer >= 1, got {budget!r}")
    return int(budget)


def require_nonnegative_attacked(graph: CostGraph, solver: str) -> None:
    """Dijkstra-based solvers need ``w_e >= 0`` (then every ``m_e + delta_e q_e >= 0``)."""
    bad = np.flatnonzero(graph.attacked < 0)
    if bad.size:
        raise MetaGameError(f"{solver}: edge {graph.edge_label(int(bad[0]))} has a negative "
                            f"attacked cost {graph.attacked[bad[0]]:g}; use solver='enumerate'")


def comb_decomposition(marginals: np.ndarray, *, atol: float = 1e-12
                       ) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """Attack sets with the given marginals (systematic "comb" sampling).

    Parameters
    ----------
    marginals : (E,) array with entries in [0, 1]; their sum S is at most the budget.

    Returns
    -------
    sets, probabilities
        Sets of ``floor(S)`` or ``ceil(S)`` edges (each edge at most once, since every marginal
        is <= 1) whose mixture has exactly these marginals; at most ``#support + 1`` sets.
        A comb of teeth spaced 1 apart with a uniform offset ``u`` in [0, 1) picks edge ``i``
        iff a tooth falls in ``[c_{i-1}, c_i)`` (cumulative marginals); the offset intervals
        between the fractional parts of the ``c_i`` give the sets and their probabilities.

    References
    ----------
    W. G. Madow, "On the theory of systematic sampling, II", Ann. Math. Stat. 20 (1949);
    the attacker's mix of Eq. (MGZS-sol) from its marginals.
    """
    q = np.clip(np.asarray(marginals, dtype=float), 0.0, 1.0)
    idx = np.flatnonzero(q > atol).tolist()
    if not idx:
        return [], np.zeros(0)
    qs = q[idx].tolist()
    c = [0.0]
    for v in qs:
        c.append(c[-1] + v)
    total = c[-1]
    if abs(total - round(total)) <= 1e-9:      # round-off: make the sum the integer it is
        r = round(total)
        c = [v * (r / total) for v in c]
        c[-1] = total = float(r)
    cuts = sorted({0.0, 1.0, *(v % 1.0 for v in c)})
    sets: dict[tuple[int, ...], float] = {}
    last = len(idx) - 1
    for a, b in zip(cuts[:-1], cuts[1:]):
        p = b - a
        if p <= atol:
            continue
        tooth, chosen = 0.5 * (a + b), set()
        while tooth < total:                   # interval [c_i, c_{i+1}) holding the tooth
            chosen.add(idx[min(bisect_right(c, tooth) - 1, last)])
            tooth += 1.0
        key = tuple(sorted(chosen))
        sets[key] = sets.get(key, 0.0) + p
    keys = sorted(sets, key=lambda s: (-sets[s], s))
    probs = np.array([sets[k] for k in keys])
    return keys, probs / probs.sum()


def attacker_best_response(graph: CostGraph, usage: dict[int, float] | np.ndarray,
                           budget: int, attackable: np.ndarray | None = None,
                           known: Sequence[int] = ()) -> tuple[float, tuple[int, ...]]:
    """Attacker's best attack set against edge usage ``x``: the top-B of ``delta_e x_e``.

    Parameters
    ----------
    usage : dict edge -> x_e (edges absent have x_e = 0) or an (E,) array.
    budget : B_eff.
    attackable : the attackable mask in the exact (negative-delta) game, else None ("at most
        B" game: only used edges are candidates; zero-gain padding comes from ``known``).
    known : further edges known to be attackable (padding candidates, in order).

    Returns
    -------
    gain, attack set
        ``max_A sum_{e in A} delta_e x_e`` and a maximizing set (deterministic ties: larger
        gain first, then lower edge index).

    References
    ----------
    Eq. (meta-game_W_matrix): ``y'W[:, A] = m.x + sum_{e in A} delta_e x_e``.
    """
    if not isinstance(usage, dict):
        arr = np.asarray(usage, dtype=float)
        nz = np.flatnonzero(arr > 0)
        usage = dict(zip(nz.tolist(), arr[nz].tolist()))
    delta = graph.delta
    cand = {int(e): float(delta[e]) * x for e, x in usage.items() if x > 0}
    for e in known:
        cand.setdefault(int(e), 0.0)
    if attackable is not None:
        cand = {e: v for e, v in cand.items() if attackable[e]}
        need = budget - sum(1 for v in cand.values() if v >= 0)
        if need > 0:       # unused attackable edges gain 0, better than negative ones
            for e in np.flatnonzero(attackable).tolist():
                if need <= 0:
                    break
                if e not in cand:
                    cand[e] = 0.0
                    need -= 1
    order = sorted(cand.items(), key=lambda kv: (-kv[1], kv[0]))[:budget]
    gain = float(sum(v for _, v in order))
    return gain, tuple(sorted(e for e, _ in order))


def defender_best_response(oracle: ShortestPathOracle, marginals: dict[int, float],
                           limit: float = np.inf) -> tuple[float, tuple[int, ...]]:
    """Defender's best path against attack marginals ``q``.

    Parameters
    ----------
    oracle : ShortestPathOracle with base weights ``m``
    marginals : dict edge -> ``q_e = P(e attacked)``
    limit : Dijkstra stops beyond this distance (must be >= the answer)

    Returns
    -------
    distance, path edges
        The shortest path for the weights ``m_e + delta_e q_e = (1 - q_e) m_e + q_e w_e``
        (``>= 0`` when ``w, m >= 0``): ``min_pi W[pi, :] z``.

    References
    ----------
    Eq. (meta-game_W_matrix), linear in the attack marginals; Algorithm 1 (Dijkstra).
    """
    g = oracle.g
    if marginals:
        edges = np.fromiter(marginals.keys(), dtype=np.int64, count=len(marginals))
        q = np.fromiter(marginals.values(), dtype=float, count=len(marginals))
        w = g.nominal[edges] + g.delta[edges] * q
        w = np.maximum(w, 0.0)
        return oracle.path(edges, w, limit=limit)
    return oracle.path(limit=limit)


def marginals_of(attacks: Sequence[Sequence[int]], probs: np.ndarray) -> dict[int, float]:
    """P(e attacked) of a mix over attack sets (only edges with positive mass)."""
    q: dict[int, float] = {}
    for a, p in zip(attacks, probs):
        if p > 0:
            for e in a:
                q[int(e)] = q.get(int(e), 0.0) + float(p)
    return {e: min(v, 1.0) for e, v in q.items()}


def usage_of(path_edges: Sequence[Sequence[int]], probs: np.ndarray) -> dict[int, float]:
    """x_e = P(e on the path) of a mix over paths (only used edges)."""
    x: dict[int, float] = {}
    for pe, p in zip(path_edges, probs):
        if p > 0:
            for e in pe:
                x[int(e)] = x.get(int(e), 0.0) + float(p)
    return x


def make_result(graph: CostGraph, *, solver: str, value: float, path_edges: Sequence,
                path_probs: np.ndarray, attacks: Sequence, attack_probs: np.ndarray,
                heuristic: tuple, budget: int, rounds: int, lower: float, upper: float,
                status: int, message: str, seconds: float, drop: float = 1e-12
                ) -> MetaGameResult:
    """Assemble a :class:`MetaGameResult` (normalizes and orders both mixes)."""
    merged: dict[tuple[int, ...], float] = {}
    for pe, p in zip(path_edges, np.asarray(path_probs, dtype=float).tolist()):
        if p > drop:
            k = tuple(int(e) for e in pe)
            merged[k] = merged.get(k, 0.0) + p
    if not merged:
        raise MetaGameError(f"{solver}: empty defender mix")
    pkeys = sorted(merged, key=lambda k: (-merged[k], k))
    pprob = np.array([merged[k] for k in pkeys])
    pprob /= pprob.sum()
    amerged: dict[tuple[int, ...], float] = {}
    for a, p in zip(attacks, np.asarray(attack_probs, dtype=float).tolist()):
        if p > drop:
            k = tuple(sorted(int(e) for e in a))
            amerged[k] = amerged.get(k, 0.0) + p
    akeys = sorted(amerged, key=lambda k: (-amerged[k], k))
    aprob = np.array([amerged[k] for k in akeys])
    if aprob.size:
        aprob /= aprob.sum()
    E = graph.n_edges
    usage = np.zeros(E)
    if pkeys:
        np.add.at(usage, np.concatenate([np.asarray(k, dtype=np.int64) for k in pkeys]),
                  np.repeat(pprob, [len(k) for k in pkeys]))
    marg = np.zeros(E)
    if akeys:
        np.add.at(marg, np.concatenate([np.asarray(k, dtype=np.int64) for k in akeys]),
                  np.repeat(aprob, [len(k) for k in akeys]))
    np.minimum(marg, 1.0, out=marg)
    for arr in (pprob, aprob, usage, marg):
        arr.setflags(write=False)
    hp, _, hv = heuristic
    return MetaGameResult(
        value=float(value), solver=solver, paths=tuple(graph.node_path(k) for k in pkeys),
        path_probabilities=pprob, path_edges=tuple(pkeys), attacks=tuple(akeys),
        attack_probabilities=aprob, edge_usage=usage, attack_marginals=marg,
        heuristic_path=tuple(hp), heuristic_value=float(hv), budget=int(budget),
        rounds=int(rounds), lower_bound=float(lower), upper_bound=float(upper),
        status=int(status), message=message, seconds=float(seconds))
