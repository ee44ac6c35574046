"""The exact polynomial meta-game solver: one flow LP, its duals, two decompositions.

The defender's mix enters the payoff only through the edge usage ``x_e = P(e on the path)``:
against attack set ``A`` a mix pays ``m.x + sum_{e in A} delta_e x_e``, so the attacker's best
reply is the top-B sum of ``delta_e x_e`` and (cf. Washburn & Wood 1995)

    W_NE = min  m.x + B t + sum_e u_e
           s.t. f is a unit s-t flow (undirected: two arcs per edge, x_e = f_uv + f_vu),
                u_e >= delta_e x_e - t  (every candidate edge e),  u >= 0,

with ``t >= 0`` and candidates = the edges with ``delta_e > 0`` when every ``delta_e >= 0`` ("at
most B" game, same value), and ``t`` free, candidates = the attackable edges, B = min(B,
#attackable) otherwise (the exact game). For B = 1 the ``u`` are dropped (``t >= delta_e x_e``).
A circulation never lowers the objective when ``w, m >= 0`` (it adds ``m.c`` and lowers the top-B
sum by at most ``sum |delta_e| c_e <= m.c`` since ``delta_e >= -m_e``), so the LP optimum is
attained by a mix of simple paths and the LP value is ``W_NE``.

Pruning (exact): every path of an equilibrium mix is a best reply to the attacker's mix, so it
costs ``W_NE <= ub`` against it (``ub`` = what Algorithm 1's path concedes to its best attack),
hence its floor cost ``sum min(m_e, w_e)`` is ``<= ub``; arcs with ``d(s, u) + min(m_e, w_e) +
d(v, t) > ub`` (two Dijkstras on the floor costs) are left out of the LP. Their paths cost more
than ``ub`` under every attack mix, so the LP's dual guarantee still holds on the full graph.

The LP dual is the attacker's problem ``max_q dist_{m + delta q}(s, t)`` over marginals ``0 <= q
<= 1``, ``sum q <= B`` (= B when t is free): the duals of the ``u``/``t`` rows are the attack
marginals. The flow is split into paths by flow decomposition (opposite arcs of an edge
cancelled, cycles cancelled), the marginals into attack sets by the systematic comb.

References
----------
S. Banik, S. D. Bopardikar, Eqs. (meta-game_W_matrix), (MGZS-sol);
A. Washburn, K. Wood, "Two-person zero-sum games for network interdiction", Oper. Res. 43(2),
1995; R. Ahuja, T. Magnanti, J. Orlin, "Network Flows", Sec. 3.5 (flow decomposition).
"""

from __future__ import annotations

import time

import numpy as np

from ._lazy import optimize, sparse as sp
from .costgraph import CostGraph
from .errors import MetaGameError, SolverLimitError
from .meta_result import MetaGameResult, attacker_best_response, budget_semantics, \
    comb_decomposition, defender_best_response, make_result, marginals_of, \
    require_nonnegative_attacked, usage_of

__all__ = ["flow_meta_game", "decompose_flow"]

_HIGHS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
_FLOW_EPS = 1e-11


def flow_meta_game(graph: CostGraph, *, budget: int = 1, tol: float = 1e-9,
                   method: str = "highs-ds", time_limit: float | None = None
                   ) -> MetaGameResult:
    """Exact meta-game value and equilibrium from one flow LP (HiGHS).

    Parameters
    ----------
    graph : CostGraph
        Needs ``w_e >= 0``; with some ``delta_e < 0`` also a decidable attackable set
        (undirected graphs, or directed ones where no relevant edge lies on a directed cycle).
    budget : int
        Attack budget B.
    tol : float
        Relative gap ``(upper - lower) / max(1, |value|)`` accepted as solved (status 0).
    method : str
        ``scipy.optimize.linprog`` HiGHS method; dual simplex (default) was faster than the
        interior point (+ crossover) at every size measured (10^3..10^5 nodes).
    time_limit : float, optional
        Seconds HiGHS may spend on the LP; past it ``SolverLimitError``.

    Returns
    -------
    MetaGameResult
        ``solver="flow"``; paths by flow decomposition, attack sets by the comb decomposition of
        the LP's dual marginals; bounds from the two best-response oracles.

    Raises
    ------
    MetaGameError
        ``w_e < 0``, undecidable attackable set, or LP failure.
    SolverLimitError
        The LP hit ``time_limit``.

    References
    ----------
    Eq. (MGZS-sol) via the edge-usage LP (Washburn & Wood 1995); Algorithm 1 for the heuristic.
    """
    from .heuristic import heuristic_bound

    t0 = time.perf_counter()
    require_nonnegative_attacked(graph, "flow")
    B, att = budget_semantics(graph, budget)
    exact = att is not None
    # an upper bound on W_NE: what Algorithm 1's path concedes to its best attack
    heur, ub, _ = heuristic_bound(graph, budget, B, att)
    # every equilibrium path costs W_NE <= ub against the attacker's mix, hence its floor cost
    # sum min(m_e, w_e) is <= ub: arcs outside that "ellipse" are never used (exact pruning)
    arcs = graph.ellipse_arcs(ub, att if exact else None)
    at, ah, ae = graph.arc_tail[arcs], graph.arc_head[arcs], graph.arc_edge[arcs]
    nA = ae.size
    cand = np.flatnonzero(att) if exact else np.unique(ae[graph.delta[ae] > 0])
    nC = cand.size
    lp = _flow_lp(graph, at, ah, ae, cand, B, exact)
    res = _solve_flow_lp(lp, nA, nC, method, time_limit)
    value = float(res.fun)
    f = res.x[:nA]
    q = np.zeros(graph.n_edges)
    if nC:
        q[cand] = np.clip(-np.asarray(res.ineqlin.marginals), 0.0, 1.0)

    return finish_flow(graph, solver="flow", at=at, ae=ae, f=f, q=q, value=value, budget=budget,
                       B=B, att=att, heur=heur, tol=tol, t0=t0, rounds=1,
                       what=f"flow LP (HiGHS, {nA} arcs, {nC} attack rows, t "
                            f"{'free' if exact else '>= 0'}, B={B}"
                            f"{', exact attackable set' if exact else ', at-most-B game'})")


def _flow_lp(graph: CostGraph, at: np.ndarray, ah: np.ndarray, ae: np.ndarray,
             cand: np.ndarray, B: int, exact: bool) -> dict:
    """The edge-usage LP (module docstring; Eq. MGZS-sol) over arcs ``at -> ah`` of edges ``ae``.

    Variables ``[f (one per arc), t, u (one per candidate, only if B > 1)]``; returns the
    ``linprog`` arguments ``c, A_ub, b_ub, A_eq, b_eq, bounds``.
    """
    nA, nC = ae.size, cand.size
    nodes, inv = np.unique(np.concatenate([at, ah]), return_inverse=True)
    ti, hi = inv[:nA], inv[nA:]
    use_u = B > 1 and nC > 0
    nvar = nA + 1 + (nC if use_u else 0)
    c = np.zeros(nvar)
    c[:nA] = graph.nominal[ae]
    c[nA] = B
    if use_u:
        c[nA + 1:] = 1.0
    A_eq = sp.csr_array((np.concatenate([np.ones(nA), -np.ones(nA)]),
                         (np.concatenate([ti, hi]), np.concatenate([np.arange(nA)] * 2))),
                        shape=(nodes.size, nvar))
    b_eq = np.zeros(nodes.size)
    b_eq[np.searchsorted(nodes, graph.source)] = 1.0
    b_eq[np.searchsorted(nodes, graph.target)] = -1.0
    bounds = np.zeros((nvar, 2))
    bounds[:, 1] = np.inf
    if exact:
        bounds[nA, 0] = -np.inf
    return dict(c=c, A_ub=_attack_rows(graph, ae, cand, nvar, use_u),
                b_ub=np.zeros(nC) if nC else None, A_eq=A_eq, b_eq=b_eq, bounds=bounds)


def _attack_rows(graph: CostGraph, ae: np.ndarray, cand: np.ndarray, nvar: int,
                 use_u: bool) -> sp.csr_array | None:
    """Rows ``delta_e x_e - t (- u_e) <= 0``, one per candidate edge (None without candidates)."""
    nA, nC = ae.size, cand.size
    if not nC:
        return None
    row_of_edge = np.full(graph.n_edges, -1, dtype=np.int64)
    row_of_edge[cand] = np.arange(nC)
    sel = np.flatnonzero(row_of_edge[ae] >= 0)
    r = row_of_edge[ae[sel]]
    rows = [r, np.arange(nC)]
    cols = [sel, np.full(nC, nA)]
    vals = [graph.delta[ae[sel]], -np.ones(nC)]
    if use_u:
        rows.append(np.arange(nC))
        cols.append(nA + 1 + np.arange(nC))
        vals.append(-np.ones(nC))
    return sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                        shape=(nC, nvar))


def _solve_flow_lp(lp: dict, nA: int, nC: int, method: str, time_limit: float | None):
    """Run HiGHS on the flow LP; ``SolverLimitError`` at its limit, ``MetaGameError`` on failure."""
    opts = dict(_HIGHS)
    if time_limit is not None:
        opts["time_limit"] = float(time_limit)
    res = optimize.linprog(lp["c"], A_ub=lp["A_ub"], b_ub=lp["b_ub"], A_eq=lp["A_eq"], b_eq=lp["b_eq"],
                  bounds=lp["bounds"], method=method, options=opts)
    if res.status == 1:
        raise SolverLimitError(f"flow LP ({nA} arcs, {nC} attack rows) stopped at its limit: "
                               f"{res.message}; use solver='double-oracle'")
    if res.status != 0 or res.x is None:
        raise MetaGameError(f"flow LP failed: {res.message}")
    return res


def finish_flow(graph: CostGraph, *, solver: str, at: np.ndarray, ae: np.ndarray, f: np.ndarray,
                q: np.ndarray, value: float, budget: int, B: int, att: np.ndarray | None,
                heur: tuple, tol: float, t0: float, rounds: int, what: str) -> MetaGameResult:
    """Equilibrium result from an optimal edge-usage flow and attack marginals.

    ``f`` is the flow on arcs (tails ``at`` in the graph's numbering, edges ``ae``; parallel
    arcs allowed), ``q`` (E,) the attack marginals (the LP dual). Paths by flow decomposition,
    attack sets by the comb decomposition; both bounds certified by the best-response oracles.

    References
    ----------
    Eq. (MGZS-sol); Ahuja, Magnanti, Orlin, Sec. 3.5 (flow decomposition).
    """
    exact = att is not None
    E = graph.n_edges
    oracle = graph.nominal_oracle

    # -- defender: net flow per edge -> paths -----------------------------------------------
    net = np.zeros(E)
    np.add.at(net, ae, np.where(at == graph.tail[ae], f, -f))
    used = np.flatnonzero(np.abs(net) > _FLOW_EPS)
    fwd = net[used] > 0
    u = np.where(fwd, graph.tail[used], graph.head[used])
    v = np.where(fwd, graph.head[used], graph.tail[used])
    paths, weights, n_cycles = decompose_flow(graph.source, graph.target, u.tolist(),
                                              v.tolist(), used.tolist(), np.abs(net[used]).tolist())
    weights = np.asarray(weights) / np.sum(weights)
    x = usage_of(paths, weights)
    known = sorted(x)
    gain, _ = attacker_best_response(graph, x, B, att, known=known)
    upper = float(sum(graph.nominal[e] * xe for e, xe in x.items())) + gain

    # -- attacker: dual marginals -> (sanitized) -> attack sets ------------------------------
    scale_tol = tol * max(1.0, abs(value))
    qd = {int(e): float(q[e]) for e in np.flatnonzero(q > 1e-12)}
    restored = 0
    if not exact:
        qd, restored = _sanitize(graph, oracle, qd, set(known), value - scale_tol)
        qd = _pad(graph, qd, B, x, known)
    qarr = np.zeros(E)
    for e, val in qd.items():
        qarr[e] = val
    sets, probs = comb_decomposition(qarr)
    lower, _ = defender_best_response(oracle, marginals_of(sets, probs))
    gap = upper - lower
    status = 0 if gap <= scale_tol else 2
    msg = (f"{what}; flow decomposition: {len(paths)} paths, {n_cycles} cycles cancelled; "
           f"comb decomposition of dual marginals: {len(sets)} attack sets"
           + (f"; {restored} off-support marginals kept" if restored else "")
           + ("" if status == 0 else f"; LP precision: gap {gap:.3g}"))
    value = min(max(value, lower), upper)
    return make_result(graph, solver=solver, value=value, path_edges=paths, path_probs=weights,
                       attacks=sets, attack_probs=probs, heuristic=heur, budget=budget,
                       rounds=rounds, lower=lower, upper=upper, status=status, message=msg,
                       seconds=time.perf_counter() - t0)


def _sanitize(graph, oracle, q: dict, known: set, target: float) -> tuple[dict, int]:
    """Drop dual mass on edges not known to be attackable unless it is needed.

    Degenerate LP duals may put mass on edges of no simple s-t path (they then do nothing).
    Mass on edges off the defender's support is kept only where the defender's best response
    would otherwise beat ``target``; such edges lie on a shortest (simple) s-t path, so they
    are attackable.
    """
    off = {e for e in q if e not in known}
    if not off:
        return q, 0
    keep = {e: v for e, v in q.items() if e in known}
    restored = 0
    while off:
        d, path = defender_best_response(oracle, keep)
        if d >= target:
            break
        hit = [e for e in path if e in off]
        if not hit:              # numerically inconsistent duals: keep all of them
            hit = sorted(off)
        for e in hit:
            keep[e] = q[e]
            off.discard(e)
            restored += 1
    return keep, restored


def _pad(graph, q: dict, B: int, x: dict, known: list) -> dict:
    """Top up the marginals to sum B with edges of the defender's paths (cannot lower W)."""
    rest = B - sum(q.values())
    if rest <= 1e-12:
        return q
    q = dict(q)
    order = sorted(known, key=lambda e: (-graph.delta[e] * x.get(e, 0.0), e))
    for e in order:
        if rest <= 1e-12:
            break
        add = min(1.0 - q.get(e, 0.0), rest)
        if add > 0:
            q[e] = q.get(e, 0.0) + add
            rest -= add
    return q


def decompose_flow(source: int, target: int, tails: list, heads: list, edges: list,
                   flows: list, eps: float = _FLOW_EPS
                   ) -> tuple[list[tuple[int, ...]], list[float], int]:
    """Split an s-t flow on arcs into simple s-t paths, cancelling cycles.

    Parameters
    ----------
    source, target : node indices
    tails, heads, edges, flows : the arcs with positive flow (one per edge; the edge index
        names the arc in the output)
    eps : flows at or below this are treated as zero (LP round-off)

    Returns
    -------
    paths, weights, n_cycles
        Paths as edge tuples with their flow (sum = the flow value, up to round-off) and the
        number of cycles cancelled. Deterministic: from each node the arc with the largest
        remaining flow (lowest edge index on ties) is followed.

    References
    ----------
    Ahuja, Magnanti, Orlin, "Network Flows", Sec. 3.5 (flow decomposition).
    """
    out: dict[int, list[list]] = {}
    for u, v, e, fl in zip(tails, heads, edges, flows):
        out.setdefault(int(u), []).append([float(fl), int(e), int(v)])
    paths: list[tuple[int, ...]] = []
    weights: list[float] = []
    cycles = 0
    for _ in range(4 * len(edges) + 4):
        if sum(a[0] for a in out.get(source, ()) if a[0] > eps) <= eps:
            break
        walk_nodes, walk_arcs, index = [source], [], {source: 0}
        v = source
        dead = False
        while v != target:
            best = None
            for a in out.get(v, ()):
                if a[0] > eps and (best is None or a[0] > best[0]
                                   or (a[0] == best[0] and a[1] < best[1])):
                    best = a
            if best is None:               # round-off dead end: drop the arc into it
                if walk_arcs:
                    walk_arcs[-1][0] = 0.0
                dead = True
                break
            w = best[2]
            if w in index:                 # cycle: cancel it, back up to w
                k = index[w]
                cyc = walk_arcs[k:] + [best]
                mf = min(a[0] for a in cyc)
                for a in cyc:
                    a[0] -= mf
                cycles += 1
                for node in walk_nodes[k + 1:]:
                    del index[node]
                walk_nodes, walk_arcs = walk_nodes[:k + 1], walk_arcs[:k]
                v = w
                continue
            walk_arcs.append(best)
            index[w] = len(walk_nodes)
            walk_nodes.append(w)
            v = w
        if dead:
            if not walk_arcs:
                break
            continue
        mf = min(a[0] for a in walk_arcs)
        for a in walk_arcs:
            a[0] -= mf
        paths.append(tuple(a[1] for a in walk_arcs))
        weights.append(mf)
    if not paths:
        raise MetaGameError("flow decomposition found no source-target path")
    return paths, weights, cycles
