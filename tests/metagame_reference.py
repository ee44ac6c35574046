"""Independent reference code for the meta-game tests (networkx + a plain LP; no planner code).

- ``edge_game_value``: the 2x2 edge-game recursion V_{k-1} = Val(V_k D + S), V_K = 0, with its
  own 2x2 game value (pure saddle, else the equalizer), so the tests do not depend on
  ``planner.edge_game``.
- ``reference_paths``: all simple s-t paths as edge-index tuples, by networkx.
- ``reference_game``: W (paths x attack sets of exactly min(B, #attackable) edges) and its value
  by a textbook LP written here.
- random roadmap generators (sparse degree 2-3, complete DAG) with edge-game-like costs.
"""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
from scipy.optimize import linprog

from planner.costgraph import CostGraph

S_PAPER = np.array([[30.0, 30.0], [70.0, 10.0]])


def val2x2(A) -> float:
    a, b, c, d = (float(v) for v in np.asarray(A, dtype=float).ravel())
    # pure saddle: the row minimizes its max, the column maximizes its min
    upper = min(max(a, b), max(c, d))
    lower = max(min(a, c), min(b, d))
    if upper <= lower:
        return upper
    return (a * d - b * c) / (a + d - b - c)


def edge_game_value(S, K: int) -> float:
    S = np.asarray(S, dtype=float)
    v = 0.0
    for _ in range(K):
        v = val2x2(S + v * np.array([[0.0, 1.0], [1.0, 1.0]]))
    return v


def reference_paths(g: CostGraph) -> list[tuple[int, ...]]:
    G = nx.MultiDiGraph() if g.directed else nx.MultiGraph()
    G.add_nodes_from(range(g.n_nodes))
    for e, (u, v) in enumerate(zip(g.tail.tolist(), g.head.tolist())):
        if u != v:
            G.add_edge(u, v, key=e)
    return [tuple(k for _, _, k in p)
            for p in nx.all_simple_edge_paths(G, g.source, g.target)]


def reference_game(g: CostGraph, budget: int):
    """(paths, attack sets, W, value, attackable edges) of the literal game."""
    paths = reference_paths(g)
    att = sorted({e for p in paths for e in p})
    k = min(budget, len(att))
    sets = list(itertools.combinations(att, k))
    m, w = g.nominal, g.attacked
    P = np.zeros((len(paths), g.n_edges))
    for i, p in enumerate(paths):
        P[i, list(p)] = 1.0
    A = np.zeros((len(sets), g.n_edges))
    for j, a in enumerate(sets):
        A[j, list(a)] = 1.0
    # sum over the path of w_e on attacked edges, m_e on the others
    W = (P * m) @ (1.0 - A).T + (P * w) @ A.T
    # min v s.t. y'W <= v, sum y = 1
    nP = len(paths)
    c = np.r_[np.zeros(nP), 1.0]
    A_ub = np.c_[W.T, -np.ones(len(sets))]
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(len(sets)), A_eq=[np.r_[np.ones(nP), 0.0]],
                  b_eq=[1.0], bounds=[(0, None)] * nP + [(None, None)], method="highs")
    assert res.status == 0
    return paths, sets, W, float(res.fun), att


def check_equilibrium(g: CostGraph, r, budget: int, ref=None, rtol: float = 1e-9) -> None:
    """Assert that ``r``'s mixes are an equilibrium of the full game with value ``r.value``."""
    paths, sets, W, value, att = ref if ref is not None else reference_game(g, budget)
    tol = rtol * max(1.0, abs(value))
    assert abs(r.value - value) <= tol, (r.value, value)
    pp = np.asarray(r.path_probabilities)
    assert np.all(pp > 0) and abs(pp.sum() - 1.0) <= 1e-12
    assert len(r.paths) == len(r.path_edges) == pp.size
    pindex = {p: i for i, p in enumerate(paths)}
    y = np.zeros(len(paths))
    usage = np.zeros(g.n_edges)
    for nodes, edges, p in zip(r.paths, r.path_edges, pp):
        assert edges in pindex, f"{edges} is not a simple s-t path"
        assert nodes[0] == g.source and nodes[-1] == g.target and len(set(nodes)) == len(nodes)
        assert len(nodes) == len(edges) + 1
        for j, e in enumerate(edges):
            assert {nodes[j], nodes[j + 1]} == {int(g.tail[e]), int(g.head[e])}
            if g.directed:
                assert (nodes[j], nodes[j + 1]) == (int(g.tail[e]), int(g.head[e]))
        y[pindex[edges]] += p
        usage[list(edges)] += p
    np.testing.assert_allclose(r.edge_usage, usage, atol=1e-12)
    ap = np.asarray(r.attack_probabilities)
    assert np.all(ap > 0) and abs(ap.sum() - 1.0) <= 1e-12
    atts = set(att)
    marg = np.zeros(g.n_edges)
    for a, p in zip(r.attacks, ap):
        assert 1 <= len(a) <= budget and len(set(a)) == len(a)
        assert set(a) <= atts, f"attack set {a} has an edge on no s-t path"
        marg[list(a)] += p
    np.testing.assert_allclose(r.attack_marginals, marg, atol=1e-12)
    # attacker's best reply against the defender's usage (literal game: sets in `sets`)
    m, d = g.nominal, g.attacked - g.nominal
    gains = np.array([sum(d[e] * usage[e] for e in a) for a in sets])
    best_attack = float(m @ usage) + float(gains.max())
    assert best_attack <= value + tol, (best_attack, value)
    # defender's best reply against the attacker's marginals (linear in marginals)
    best_path = min(sum(m[e] + d[e] * marg[e] for e in p) for p in paths)
    assert best_path >= value - tol, (best_path, value)
    assert r.lower_bound <= value + tol and r.upper_bound >= value - tol
    assert r.upper_bound - r.lower_bound <= tol


def _costs(rng: np.random.Generator, E: int, kind: str):
    K = rng.integers(1, 7, size=E)
    m = 10.0 * K
    if kind == "edge-game":
        table = [edge_game_value(S_PAPER, k) for k in range(8)]
        w = np.array([table[k] for k in K])
    elif kind == "random":
        w = m + rng.uniform(0.0, 80.0, size=E) * (rng.random(E) < 0.9)
    elif kind == "negative":                      # some w_e < m_e (but >= 0)
        w = m + rng.uniform(-1.0, 1.0, size=E) * m
    else:
        raise ValueError(kind)
    return m, w


def sparse_graph(seed: int, n: int, directed: bool, kind: str = "edge-game",
                 parallel: bool = False) -> CostGraph:
    """Random connected graph, average degree 2-3, s = 0, t = n - 1 (reachable)."""
    rng = np.random.default_rng(seed)
    for _ in range(1000):
        pairs = [(int(rng.integers(0, i)), i) for i in range(1, n)]     # random tree
        target_edges = int(round(n * rng.uniform(2.0, 3.0) / 2))
        if not parallel:
            target_edges = min(target_edges, n * (n - 1) // 2)
        while len(pairs) < target_edges:
            u, v = (int(x) for x in rng.choice(n, 2, replace=False))
            if parallel or (u, v) not in pairs and (v, u) not in pairs:
                pairs.append((u, v))
        if directed:
            pairs = [(u, v) if rng.random() < 0.6 else (v, u) for u, v in pairs]
        tail = np.array([p[0] for p in pairs])
        head = np.array([p[1] for p in pairs])
        G = nx.DiGraph(list(zip(tail, head))) if directed else nx.Graph(list(zip(tail, head)))
        if n - 1 in G and nx.has_path(G, 0, n - 1):
            m, w = _costs(rng, tail.size, kind)
            return CostGraph(n_nodes=n, tail=tail, head=head, nominal=m, attacked=w,
                             directed=directed, source=0, target=n - 1)
    raise RuntimeError("no reachable graph drawn")


def complete_dag(seed: int, n: int, kind: str = "edge-game") -> CostGraph:
    """All edges i -> j (i < j): 2^(n-2) paths from 0 to n - 1."""
    rng = np.random.default_rng(seed)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    tail = np.array([p[0] for p in pairs])
    head = np.array([p[1] for p in pairs])
    m, w = _costs(rng, tail.size, kind)
    return CostGraph(n_nodes=n, tail=tail, head=head, nominal=m, attacked=w, directed=True,
                     source=0, target=n - 1)
