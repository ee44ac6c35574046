"""Maximum flow with real-valued capacities on a residual network (scipy's Dinic, rescaled).

The parametric meta-game solver (:mod:`planner.parametric`) walks the breakpoints of the
min-cost-flow function ``G(d)``; between two breakpoints every augmenting path has the same
length, i.e. is a path of the *admissible* network (arcs of zero reduced cost). On roadmaps
with many equal-length detours (grids, symmetric threat layouts) one breakpoint hides hundreds
of such paths; sending the maximum flow through the admissible network at once replaces one
shortest-path search per path by one max-flow per breakpoint (the primal-dual algorithm).

scipy's ``maximum_flow`` (Dinic, compiled) takes int32 capacities, so the capacities are scaled
to integers and rounded down (the flow stays feasible); the flow that rounding left out is at
most one unit per arc, and is sent by the next rounds at a finer scale (capacities above that
bound are capped at it: a maximum flow that small never needs more on one arc) until no unit
is left, i.e. what remains is below ``eps`` x the number of arcs. Small networks (the paper's
roadmaps) use a plain float Dinic in Python instead, so a small plan never imports scipy.

References
----------
E. A. Dinic, "Algorithm for solution of a problem of maximum flow in networks with power
estimation", Soviet Math. Doklady 11 (1970); R. Ahuja, T. Magnanti, J. Orlin, "Network Flows"
(1993), Sec. 7.3 (capacity scaling) and Sec. 9.8 (primal-dual).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ._lazy import csgraph, sparse as sp

__all__ = ["max_flow", "unlimited_path"]

#: integer units of the largest capacity (a node pair's sum is capped there too: a flow never
#: needs more than the bound on its value)
_UNITS = float(2 ** 30)
_ROUNDS = 8
#: networks with at most this many arcs use the pure-Python Dinic (no scipy import, as
#: :data:`planner.shortest_path.SMALL_NNZ` for Dijkstra)
SMALL_ARCS = 400


def max_flow(n: int, tail: np.ndarray, head: np.ndarray, forward: np.ndarray, backward: np.ndarray,
             source: int, sink: int, eps: float = 0.0, *, engine: str = "auto"
             ) -> tuple[float, np.ndarray]:
    """Maximum ``source``-``sink`` flow through arcs ``tail[i] -> head[i]`` that can carry
    ``forward[i]`` more units (``inf`` allowed) and ``backward[i]`` units back (their current
    flow); what is left unsent is below ``eps`` per arc.

    Returns ``(value, pushed)``: the flow sent and, per arc, the net amount it sent forward
    (negative: sent back). The network must have no source-sink path of unlimited capacity
    (:func:`unlimited_path`; the value would be infinite). ``engine``: "scipy" (the rescaled
    Dinic), "python" (exact floats, pure Python) or "auto" (Python up to :data:`SMALL_ARCS`
    arcs: a small roadmap never imports scipy).

    References
    ----------
    Dinic (1970) in scipy.sparse.csgraph.maximum_flow; rounds of capacity scaling (Ahuja,
    Magnanti, Orlin, Sec. 7.3).
    """
    m = int(np.size(tail))
    pushed = np.zeros(m)
    if m == 0 or source == sink:
        return 0.0, pushed
    tail, head = np.asarray(tail, np.int64), np.asarray(head, np.int64)
    forward, backward = np.asarray(forward, float), np.asarray(backward, float)
    if engine == "python" or engine == "auto" and m <= SMALL_ARCS:
        return _dinic(n, tail, head, forward, backward, source, sink, eps)
    # only arcs on a source-sink path of the residual network can carry flow: the rest is
    # left out before any work (often most of an admissible network)
    frm0, to0 = np.r_[tail, head], np.r_[head, tail]
    useful = _on_paths(n, frm0, to0, np.r_[forward, backward] > eps, source, sink)
    keep = np.flatnonzero(useful[:m] | useful[m:])
    if keep.size < m:
        value, sub = max_flow(n, tail[keep], head[keep], forward[keep], backward[keep], source,
                              sink, eps, engine=engine) if keep.size else (0.0, np.zeros(0))
        pushed[keep] = sub
        return value, pushed
    # residual edges: 2i forward along arc i, 2i + 1 backward; grouped by node pair
    frm = np.empty(2 * m, np.int64)
    to = np.empty(2 * m, np.int64)
    frm[0::2], frm[1::2], to[0::2], to[1::2] = tail, head, head, tail
    res = np.empty(2 * m)
    res[0::2], res[1::2] = forward, backward
    key = frm * n + to
    order = np.argsort(key, kind="stable")
    skey = key[order]
    first = np.r_[True, skey[1:] != skey[:-1]]
    starts = np.flatnonzero(first)
    grp = np.cumsum(first) - 1
    rows, cols = skey[starts] // n, skey[starts] % n
    bound = _cut_bound(n, frm, to, res, source, sink, np.isinf(res))
    value = 0.0
    for _ in range(_ROUNDS):
        if not bound > eps:
            break
        scale = _UNITS / bound
        units = np.floor(np.minimum(res[order], bound) * scale)
        units[~(res[order] > eps)] = 0.0
        pair = np.bincount(grp, weights=units, minlength=starts.size)
        pair = np.minimum(pair, 2.0 ** 30)
        keep = pair > 0
        if not keep.any():
            break
        cap = sp.csr_array((pair[keep].astype(np.int32), (rows[keep], cols[keep])), shape=(n, n))
        out = csgraph.maximum_flow(cap, source, sink)
        if out.flow_value <= 0:
            break
        flow = out.flow.tocoo()
        fkey = flow.row.astype(np.int64) * n + flow.col
        fpos = np.flatnonzero(flow.data > 0)
        sent = np.zeros(starts.size)
        at = np.searchsorted(skey[starts], fkey[fpos])
        sent[at] = flow.data[fpos]
        # share each pair's units among its edges in order, each up to its own units
        cum = np.cumsum(units)
        before = cum - units - (cum - units)[starts][grp]        # units of the pair's earlier edges
        take = np.clip(sent[grp] - before, 0.0, units) / scale
        e = order[take > 0]
        x = take[take > 0]
        res[e] -= x
        res[e ^ 1] += x
        value += out.flow_value / scale
        # what rounding left out, at most: the float residual of the cut this scale saturates
        left = np.floor(np.minimum(res, bound) * scale) >= 1.0
        bound = _cut_bound(n, frm, to, res, source, sink, left & (res > eps),
                           fallback=float(np.count_nonzero(units)) / scale)
    pushed = (res[1::2] - np.asarray(backward, float))
    return value, pushed


def _on_paths(n: int, frm: np.ndarray, to: np.ndarray, usable: np.ndarray, source: int,
              sink: int) -> np.ndarray:
    """The residual edges on some source-sink path (tail reachable from the source, head
    reaching the sink): no other edge can carry flow, now or after any augmentation (the
    reverse of an edge on such a path joins two nodes already on one)."""
    k = np.flatnonzero(usable)
    g = sp.csr_array((np.ones(k.size), (frm[k], to[k])), shape=(n, n))
    fwd = np.zeros(n, dtype=bool)
    fwd[csgraph.breadth_first_order(g, source, return_predecessors=False)] = True
    back = np.zeros(n, dtype=bool)
    back[csgraph.breadth_first_order(g.T.tocsr(), sink, return_predecessors=False)] = True
    return fwd[frm] & back[to]


def _cut_bound(n: int, frm: np.ndarray, to: np.ndarray, res: np.ndarray, source: int, sink: int,
               usable: np.ndarray, fallback: float = np.inf) -> float:
    """An upper bound of the maximum flow: the residual capacity leaving the nodes the source
    reaches over the ``usable`` edges (unlimited ones at first; later those a round left whole
    units on), or ``fallback`` if that set holds the sink."""
    reach = np.zeros(n, dtype=bool)
    reach[source] = True
    if usable.any():
        g = sp.csr_array((np.ones(int(usable.sum())), (frm[usable], to[usable])), shape=(n, n))
        reach[csgraph.breadth_first_order(g, source, return_predecessors=False)] = True
    if reach[sink]:
        return fallback
    leave = reach[frm] & ~reach[to]
    return float(res[leave].sum())


def unlimited_path(n: int, tail: np.ndarray, head: np.ndarray, forward: np.ndarray,
                   source: int, sink: int) -> list[int] | None:
    """Arcs (indices, source to sink) of a path whose every arc has unlimited ``forward``
    capacity, or None: the case where the maximum flow is infinite (BFS)."""
    free = np.flatnonzero(np.isinf(forward))
    if free.size == 0:
        return None
    order = free[np.argsort(tail[free], kind="stable")]
    start = np.searchsorted(tail[order], np.arange(n + 1)).tolist()
    arcs, hd = order.tolist(), head.tolist()
    via = [-1] * n
    seen = [False] * n
    seen[source] = True
    queue = deque([source])
    while queue:
        x = queue.popleft()
        if x == sink:
            out, y = [], sink
            while y != source:
                out.append(via[y])
                y = int(tail[via[y]])
            return out[::-1]
        for k in range(start[x], start[x + 1]):
            i = arcs[k]
            y = hd[i]
            if not seen[y]:
                seen[y], via[y] = True, i
                queue.append(y)
    return None


def _dinic(n: int, tail: np.ndarray, head: np.ndarray, forward: np.ndarray, backward: np.ndarray,
           source: int, sink: int, eps: float = 0.0) -> tuple[float, np.ndarray]:
    """:func:`max_flow` on floats in pure Python (small networks: no scipy import): Dinic's
    BFS levels, then blocking flows by depth-first search with current-arc pointers, until the
    sink is unreachable (Ahuja, Magnanti, Orlin, Sec. 7.4)."""
    m = int(np.size(tail))
    if m == 0 or source == sink:
        return 0.0, np.zeros(m)
    # residual edges: 2i forward along arc i, 2i + 1 backward; the reverse of edge e is e ^ 1
    frm = np.empty(2 * m, dtype=np.int64)
    to = np.empty(2 * m, dtype=np.int64)
    frm[0::2], frm[1::2] = tail, head
    to[0::2], to[1::2] = head, tail
    res0 = np.empty(2 * m)
    res0[0::2], res0[1::2] = forward, backward
    order = np.argsort(frm, kind="stable")
    start = np.searchsorted(frm[order], np.arange(n + 1)).tolist()
    adj, to_l, res = order.tolist(), to.tolist(), res0.tolist()
    value = 0.0
    while True:
        level = _levels(n, start, adj, to_l, res, source, sink, eps)
        if level[sink] < 0:
            break
        value += _blocking_flow(start, adj, to_l, res, level, source, sink, eps)
    r = np.asarray(res)
    return value, r[1::2] - res0[1::2]


def _levels(n: int, start: list, adj: list, to: list, res: list, s: int, t: int,
            eps: float) -> list:
    """BFS distance (in arcs) from ``s`` over residual edges above ``eps``; -1 unreached."""
    level = [-1] * n
    level[s] = 0
    queue = deque([s])
    while queue:
        x = queue.popleft()
        if x == t:
            break
        lx = level[x] + 1
        for k in range(start[x], start[x + 1]):
            e = adj[k]
            y = to[e]
            if level[y] < 0 and res[e] > eps:
                level[y] = lx
                queue.append(y)
    return level


def _blocking_flow(start: list, adj: list, to: list, res: list, level: list, s: int, t: int,
                   eps: float) -> float:
    """Augment along level-increasing paths until none is left (one Dinic phase)."""
    ptr = start[:-1].copy()
    sent = 0.0
    path: list[int] = []
    x = s
    while True:
        if x == t:
            b = min(res[e] for e in path)
            for e in path:
                res[e] -= b
                res[e ^ 1] += b
            sent += b
            path.clear()
            x = s
            continue
        end, k, lx = start[x + 1], ptr[x], level[x] + 1
        while k < end:
            e = adj[k]
            if res[e] > eps and level[to[e]] == lx:
                break
            k += 1
        ptr[x] = k
        if k < end:
            e = adj[k]
            path.append(e)
            x = to[e]
            continue
        if x == s:                         # the source is stuck: the phase is over
            return sent
        level[x] = -1                      # a dead end: never enter it again in this phase
        e = path.pop()
        x = to[e ^ 1]
        ptr[x] += 1
