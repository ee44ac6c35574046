"""The paper's meta-game solver: every simple path x every attack set, one LP.

:func:`simple_paths` enumerates the simple start-goal paths with an iterative DFS that counts
lazily and refuses (``SolverLimitError``) as soon as there are more than ``max_paths`` or the
search has spent its step budget, so it never hangs. :func:`meta_game_matrix` builds ``W`` of
Eq. (meta-game_W_matrix) and :func:`enumerate_meta_game` solves Eq. (MGZS-sol) with one HiGHS LP
whose duals give the attacker's mix.

The attacker's pure strategies are the sets of exactly ``min(B, #attackable)`` attackable edges
(attackable: the union of the edges of all simple s-t paths, errata to Section II); B = 1 is the
paper's game.

References
----------
S. Banik, S. D. Bopardikar, Section II, Eqs. (meta-game_W_matrix), (MGZS-sol); Section IV.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence

import numpy as np

from ._lazy import sparse as sp
from .costgraph import CostGraph
from .lp import solve_game_highs
from .errors import MetaGameError, SolverLimitError
from .meta_result import MetaGameResult, _check_budget, make_result

__all__ = ["simple_paths", "count_simple_paths", "meta_game_matrix", "enumerate_meta_game",
           "solve_matrix_lp", "MAX_PATHS", "MAX_ENTRIES"]

#: Default limit of :func:`enumerate_meta_game` on the number of simple paths.
MAX_PATHS = 20000
#: Default limit on the entries of W (paths x attack sets).
MAX_ENTRIES = 4_000_000


def _adjacency(graph: CostGraph) -> tuple[list[int], list[int], list[int]]:
    """CSR adjacency (indptr, neighbour, edge) over relevant arcs, edge order within a node."""
    rel = graph.relevant_edges
    arcs = np.flatnonzero(np.concatenate([rel] if graph.directed else [rel, rel]))
    tail, head, edge = graph.arc_tail[arcs], graph.arc_head[arcs], graph.arc_edge[arcs]
    ok = (head != graph.source) & (tail != graph.target) & graph.reaches_target[head]
    tail, head, edge = tail[ok], head[ok], edge[ok]
    order = np.lexsort((edge, tail))
    indptr = np.zeros(graph.n_nodes + 1, dtype=np.int64)
    np.add.at(indptr, tail + 1, 1)
    return np.cumsum(indptr).tolist(), head[order].tolist(), edge[order].tolist()


def simple_paths(graph: CostGraph, max_paths: int = MAX_PATHS, *,
                 max_steps: int | None = None) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    """All simple source-target paths, as ``(nodes, edges)`` pairs (iterative DFS).

    Parameters
    ----------
    graph : CostGraph
    max_paths : int
        Refuse if there are more simple paths than this.
    max_steps : int, optional
        DFS step budget (default ``100 * max_paths + 100000``).

    Returns
    -------
    list of (node tuple, edge tuple)
        In DFS order (edges tried by increasing index): deterministic.

    Raises
    ------
    SolverLimitError
        More than ``max_paths`` paths, or the step budget is spent.

    References
    ----------
    Section II (the path set P_ST).
    """
    if max_steps is None:
        max_steps = 100 * int(max_paths) + 100_000
    indptr, nbr, edg = _adjacency(graph)
    s, t = graph.source, graph.target
    on = bytearray(graph.n_nodes)
    on[s] = 1
    nodes, edges, pos = [s], [], [indptr[s]]
    out: list[tuple[tuple[int, ...], tuple[int, ...]]] = []
    steps = 0
    where = f"from {graph.name(s)} to {graph.name(t)}"
    while pos:
        v = nodes[-1]
        i = pos[-1]
        if i < indptr[v + 1]:
            pos[-1] = i + 1
            steps += 1
            if steps > max_steps:
                raise SolverLimitError(
                    f"simple-path enumeration {where} exceeded {max_steps} steps "
                    f"({len(out)} paths so far); use solver='double-oracle'")
            w = nbr[i]
            if on[w]:
                continue
            if w == t:
                out.append((tuple(nodes) + (t,), tuple(edges) + (edg[i],)))
                if len(out) > max_paths:
                    raise SolverLimitError(
                        f"graph has more than {max_paths} simple paths {where}; "
                        "use solver='double-oracle'")
                continue
            on[w] = 1
            nodes.append(w)
            edges.append(edg[i])
            pos.append(indptr[w])
        else:
            pos.pop()
            on[nodes.pop()] = 0
            if edges:
                edges.pop()
    if not out:
        raise MetaGameError(f"goal {graph.name(t)} is not reachable from start {graph.name(s)}")
    return out


def count_simple_paths(graph: CostGraph, limit: int, *, max_steps: int | None = None
                       ) -> int | None:
    """Number of simple s-t paths, or None if more than ``limit`` (or too many steps)."""
    try:
        return len(simple_paths(graph, limit, max_steps=max_steps))
    except SolverLimitError:
        return None


def meta_game_matrix(graph: CostGraph, paths: Sequence[Sequence[int]],
                     attacks: Sequence[Sequence[int]]) -> np.ndarray:
    """The meta-game matrix ``W`` (payoff to the attacker).

    Parameters
    ----------
    graph : CostGraph
    paths : sequence of edge-index sequences (rows)
    attacks : sequence of attack sets, edge-index sequences (columns)

    Returns
    -------
    numpy.ndarray
        ``W[i, j] = sum_{e in pi_i} m_e + sum_{e in pi_i & A_j} (w_e - m_e)``, shape
        (len(paths), len(attacks)); for single-edge attacks this is Eq. (meta-game_W_matrix).

    References
    ----------
    Eq. (meta-game_W_matrix).
    """
    E = graph.n_edges
    if len(paths) * E <= 1_000_000 and len(attacks) * E <= 1_000_000:
        # small games (the Tables' roadmaps): dense incidence, no sparse-matrix overhead
        Pd = _dense_incidence(paths, E)
        Ad = _dense_incidence(attacks, E)
        return (Pd * graph.delta[None, :]) @ Ad.T + (Pd @ graph.nominal)[:, None]
    P = _incidence(paths, E)
    A = _incidence(attacks, E)
    base = P @ graph.nominal
    W = (P.multiply(graph.delta[None, :]).tocsr() @ A.T.tocsc()).toarray()
    return W + base[:, None]


def _dense_incidence(sets: Sequence[Sequence[int]], E: int) -> np.ndarray:
    m = np.zeros((len(sets), E))
    for i, s in enumerate(sets):
        m[i, list(s)] = 1.0  # a set holds an edge once
    return m


def _incidence(sets: Sequence[Sequence[int]], E: int) -> sp.csr_array:
    lens = [len(s) for s in sets]
    cols = np.fromiter(itertools.chain.from_iterable(sets), dtype=np.int64, count=sum(lens))
    rows = np.repeat(np.arange(len(sets)), lens)
    m = sp.csr_array((np.ones(cols.size), (rows, cols)), shape=(len(sets), E))
    m.sum_duplicates()
    m.data[:] = 1.0          # a set holds an edge once
    return m


def solve_matrix_lp(W: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, int, str]:
    """``min_y max_z y'Wz`` by one HiGHS LP (rows minimize); ``z`` from the LP's duals.

    Returns ``(y, z, value, status, message)``; ``y``, ``z`` clipped and normalized. HiGHS is
    called directly (:func:`planner.lp.solve_game_highs`): small games cost ~0.3 ms, not ~1.4 ms.
    """
    y, z, value = solve_game_highs(W)
    return y, z, value, 0, "optimal"


def enumerate_meta_game(graph: CostGraph, *, budget: int = 1, max_paths: int = MAX_PATHS,
                        max_entries: int = MAX_ENTRIES) -> MetaGameResult:
    """Solve the meta-game by enumerating all paths and attack sets (the paper's method).

    Parameters
    ----------
    graph : CostGraph
    budget : int
        Attack budget B; attack sets have exactly ``min(B, #attackable)`` attackable edges.
    max_paths : int
        Refuse past this many simple paths.
    max_entries : int
        Refuse if ``#paths * #attack sets`` exceeds this.

    Returns
    -------
    MetaGameResult
        ``solver="enumerate"``; bounds are the two mixes' guarantees on the full ``W``.

    Raises
    ------
    SolverLimitError
        Too many paths / attack sets ("... has more than N simple paths; use
        solver='double-oracle'").
    MetaGameError
        Unreachable goal, LP failure.

    References
    ----------
    Eqs. (meta-game_W_matrix), (MGZS-sol).
    """
    t0 = time.perf_counter()
    B = _check_budget(budget)
    return _solve_enumerated(graph, simple_paths(graph, max_paths), B, max_entries, t0)


def _solve_enumerated(graph: CostGraph, found: list, B: int, max_entries: int,
                      t0: float) -> MetaGameResult:
    """:func:`enumerate_meta_game` on already enumerated paths."""
    pedges = [e for _, e in found]
    att = sorted(set(itertools.chain.from_iterable(pedges)))
    k = min(B, len(att))
    n_sets = math.comb(len(att), k)
    if n_sets * len(pedges) > max_entries:
        raise SolverLimitError(
            f"enumerate: {len(pedges)} paths x {n_sets} attack sets of {k} edges exceeds "
            f"{max_entries} entries; use solver='double-oracle'")
    sets = list(itertools.combinations(att, k))
    W = meta_game_matrix(graph, pedges, sets)
    y, z, value, status, msg = solve_matrix_lp(W)
    upper = float((y @ W).max())
    lower = float((W @ z).min())
    heur = _heuristic_or_none(graph, B)
    return make_result(graph, solver="enumerate", value=value, path_edges=pedges,
                       path_probs=y, attacks=sets, attack_probs=z, heuristic=heur, budget=B,
                       rounds=1, lower=lower, upper=upper, status=0,
                       message=f"{len(pedges)} simple paths x {len(sets)} attack sets of {k} "
                               f"edge(s), one HiGHS LP ({msg})",
                       seconds=time.perf_counter() - t0)


def _heuristic_or_none(graph: CostGraph, budget: int):
    """Algorithm 1's (nodes, edges, L_SEA), or ((), (), nan) if it cannot run (w_e < 0)."""
    from .heuristic import algorithm1

    try:
        return algorithm1(graph, budget=budget)
    except MetaGameError:
        return (), (), float("nan")
