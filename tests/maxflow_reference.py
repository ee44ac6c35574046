"""Reference for tests: maximum flow on floats by a plain Python Dinic (blocking flows), an
independent check of :func:`planner.maxflow.max_flow` (scipy Dinic on rescaled integers).

References
----------
E. A. Dinic, "Algorithm for solution of a problem of maximum flow in networks with power
estimation", Soviet Math. Doklady 11 (1970); R. Ahuja, T. Magnanti, J. Orlin, "Network Flows"
(1993), Sec. 7.4 (Dinic) and Sec. 9.8 (primal-dual).
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["dinic_max_flow"]


def dinic_max_flow(n: int, tail: np.ndarray, head: np.ndarray, forward: np.ndarray, backward: np.ndarray,
             source: int, sink: int, eps: float = 0.0) -> tuple[float, np.ndarray]:
    """Maximum ``source``-``sink`` flow through arcs ``tail[i] -> head[i]`` that can carry
    ``forward[i]`` more units (``inf`` allowed) and ``backward[i]`` units back (their current
    flow); residual capacities ``<= eps`` count as saturated.

    Returns ``(value, pushed)``: the flow sent and, per arc, the net amount it sent forward
    (negative: sent back). The caller must exclude source-sink paths of unlimited capacity
    (the value would be infinite).

    References
    ----------
    Dinic (1970): BFS levels, then blocking flows by depth-first search with current-arc
    pointers, until the sink is unreachable; Ahuja, Magnanti, Orlin, Sec. 7.4.
    """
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

