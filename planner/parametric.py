"""The fast exact meta-game solver: parametric min-cost flow by successive shortest paths.

When every ``delta_e = w_e - m_e >= 0`` (the paper's matrices) the meta-game is the edge-usage
LP of :mod:`planner.flow` (Washburn & Wood 1995),

    W_NE = min_{x unit s-t flow, t >= 0}  m.x + B t + sum_e max(0, delta_e x_e - t).

For a fixed ``t`` this is a min-cost flow with two parallel arcs per edge direction: cost
``m_e`` up to capacity ``t / delta_e`` and cost ``w_e`` beyond (convex, piecewise linear).
Scaling the flow by ``d = kappa / t`` gives ``W_NE = min_{d > 0} (B kappa + G(d)) / d`` where
``G(d)`` is the min cost of sending ``d`` units with capacities ``kappa / delta_e``. ``G`` is
convex and piecewise linear, and successive shortest paths (SSP, reduced costs on node
potentials) walk its breakpoints in order: the slope of segment ``i`` is the length ``l_i`` of
the ``i``-th augmenting path. ``(B kappa + G(d)) / d`` is smallest at the first breakpoint where
``l_{i+1} d - G(d) >= B kappa``, i.e. after as many shortest-path runs as the equilibrium has
paths (plus saturated detours), with no LP at all. At that breakpoint the potentials before and
after the last run are both optimal duals of the flow problem; the convex combination with
``sum_e kappa mu_e / delta_e = B kappa`` is the attacker's side: ``q_e = mu_e / delta_e`` with
``mu_e = max(0, pi_v - pi_u - m_e)``, ``sum q = B`` and ``dist_{m + delta q}(s, t) = W_NE``. If the
next augmenting path has unlimited capacity first, the optimum is ``t = 0`` (that path alone).

On large graphs the network holds only the arcs of Algorithm 1's ellipse (exact, see
:meth:`CostGraph.candidate_arcs`), and the result goes through the same flow decomposition, comb
decomposition and certified bounds as the flow LP (:func:`planner.flow.finish_flow`).

References
----------
S. Banik, S. D. Bopardikar, Eqs. (meta-game_W_matrix), (MGZS-sol), Algorithm 1 (seed bound);
A. Washburn, K. Wood, "Two-person zero-sum games for network interdiction", Oper. Res. 43(2),
1995; R. Ahuja, T. Magnanti, J. Orlin, "Network Flows", Sec. 9.7 (successive shortest paths)
and Sec. 11 (parametric analysis).
"""

from __future__ import annotations

import time

import numpy as np

from ._arrays import sorted_unique
from .costgraph import CostGraph
from .errors import MetaGameError, SolverLimitError
from .flow import finish_flow
from .maxflow import max_flow, unlimited_path
from .meta_result import MetaGameResult, budget_semantics, require_nonnegative_attacked
from .shortest_path import SMALL_NNZ, CsrDijkstra

__all__ = ["parametric_meta_game"]

_INF = np.inf


def parametric_meta_game(graph: CostGraph, *, budget: int = 1, tol: float = 1e-9,
                         max_paths: int | None = None) -> MetaGameResult:
    """Exact meta-game equilibrium by parametric min-cost flow (successive shortest paths).

    Parameters
    ----------
    graph : CostGraph
        Needs ``w_e >= m_e >= 0`` on every edge (every ``delta_e >= 0``; else use
        ``double-oracle`` or ``enumerate``).
    budget : int
        Attack budget B ("at most B" game, same value when every ``delta_e >= 0``).
    tol : float
        Relative gap of the certified bounds accepted as solved (status 0).
    max_paths : int, optional
        Limit on augmenting paths (default ``4 * arcs + 16``); past it ``SolverLimitError``.

    Returns
    -------
    MetaGameResult
        ``solver="parametric"``, ``rounds`` = shortest-path runs.

    Raises
    ------
    MetaGameError
        ``w_e < 0`` or some ``delta_e < 0``.
    SolverLimitError
        More augmenting paths than ``max_paths``.

    References
    ----------
    Eq. (MGZS-sol) via the edge-usage LP (Washburn & Wood 1995); successive shortest paths
    (Ahuja, Magnanti, Orlin, Sec. 9.7).
    """
    from .heuristic import heuristic_bound

    t0 = time.perf_counter()
    require_nonnegative_attacked(graph, "parametric")     # (CostGraph already has m_e >= 0)
    B, att = budget_semantics(graph, budget)
    if att is not None:
        raise MetaGameError("parametric: some edge has w_e < m_e (the exact-B game); "
                            "use solver='double-oracle'")
    heur, ub, _ = heuristic_bound(graph, budget, B, att)
    arcs = graph.candidate_arcs(ub)
    net = _Network(graph, arcs)
    lim = 4 * net.J + 16 if max_paths is None else int(max_paths)
    f, pi, runs, how = net.solve(B, lim)
    delta = graph.delta
    # attack marginals from the potentials: q_e = max(0, pi_v - pi_u - m_e) / delta_e
    capped = net.cap < _INF
    mu = np.maximum(pi[net.head] - pi[net.tail] - net.cost, 0.0)
    q = np.zeros(graph.n_edges)
    j = np.flatnonzero(capped & (mu > 0))
    np.maximum.at(q, net.edge[j], mu[j] / delta[net.edge[j]])
    q = np.minimum(q, 1.0)
    value = float(pi[net.t] - pi[net.s])
    return finish_flow(graph, solver="parametric", at=net.nodes[net.tail], ae=net.edge, f=f,
                       q=q, value=value, budget=budget, B=B, att=None, heur=heur, tol=tol,
                       t0=t0, rounds=runs,
                       what=f"parametric min-cost flow (successive shortest paths: {runs} "
                            f"runs and {net.phases} max-flow phases on {arcs.size} arcs, {how}, "
                            f"B={B}, at-most-B game)")


class _Network:
    """The flow network on the pruned arcs: per arc a cost-``m`` arc (capacity ``kappa /
    delta``, unlimited if ``delta = 0``) and, if ``delta > 0``, an unlimited cost-``w`` arc.

    The residual graph's candidates (arc ``j`` forward, or backward as ``J + j`` with cost
    ``-c_j``) are grouped by node pair: one CSR entry per pair, holding the cheapest *available*
    candidate's true cost. That minimum does not depend on the potentials (a pair's candidates
    share them), so it is kept up to date only where an augmentation changed residual
    capacities, and each run's reduced costs are one vector expression over the pairs."""

    def __init__(self, g: CostGraph, arcs: np.ndarray) -> None:
        at, ah, ae = g.arc_tail[arcs], g.arc_head[arcs], g.arc_edge[arcs]
        if arcs.size <= SMALL_NNZ:            # small: keep the graph's own node numbers
            self.nodes = np.arange(g.n_nodes)
            ti, hi, self.s, self.t = at, ah, g.source, g.target
        else:                                  # renumber to the nodes the arcs touch
            self.nodes = sorted_unique(np.concatenate([at, ah, [g.source, g.target]]))
            ti, hi = np.searchsorted(self.nodes, at), np.searchsorted(self.nodes, ah)
            self.s = int(np.searchsorted(self.nodes, g.source))
            self.t = int(np.searchsorted(self.nodes, g.target))
        n = self.nodes.size
        m, delta = g.nominal[ae], g.delta[ae]
        pos = delta > 0
        self.kappa = float(delta[pos].max()) if pos.any() else 1.0
        cap1 = np.full(ae.size, _INF)
        cap1[pos] = self.kappa / delta[pos]
        k = np.flatnonzero(pos)
        self.tail = np.concatenate([ti, ti[k]])
        self.head = np.concatenate([hi, hi[k]])
        self.edge = np.concatenate([ae, ae[k]])
        self.cost = np.concatenate([m, m[k] + delta[k]])
        self.cap = np.concatenate([cap1, np.full(k.size, _INF)])
        self.J = J = self.tail.size
        key = np.concatenate([self.tail * n + self.head, self.head * n + self.tail])
        order = np.argsort(key, kind="stable")                  # sorted position -> candidate
        skey = key[order]
        first = np.ones(skey.size, dtype=bool)
        first[1:] = skey[1:] != skey[:-1]
        starts = np.flatnonzero(first)
        self.keys = skey[starts]
        self.rows = self.keys // n
        self.cols = self.keys - self.rows * n
        indptr = np.zeros(n + 1, dtype=np.int32)
        indptr[1:] = np.cumsum(np.bincount(self.rows, minlength=n))
        self.n = n
        # per pair: cheapest available candidate (at first: forward ones; backward need flow)
        init = np.concatenate([self.cost, np.full(J, _INF)])[order]
        grp = np.cumsum(first) - 1
        self.gcost = np.minimum.reduceat(init, starts)
        hit = np.flatnonzero(init == self.gcost[grp])           # first minimum per pair
        hit = hit[np.r_[True, grp[hit][1:] != grp[hit][:-1]]]
        self.gbest = np.full(starts.size, -1, dtype=np.int64)
        self.gbest[grp[hit]] = order[hit]
        self.gbest = self.gbest.tolist()
        group_of = np.empty(2 * J, dtype=np.int64)
        group_of[order] = grp
        self.group_of = group_of.tolist()
        self.order_list = order.tolist()
        self.bounds = np.append(starts, skey.size).tolist()
        self.csr = CsrDijkstra(np.zeros(self.keys.size), self.cols, indptr, n)
        self.cap_eps = 1e-12 * max(1.0, float(np.max(cap1[np.isfinite(cap1)], initial=1.0)))
        self.cost_list = self.cost.tolist()
        self.phases = 0
        # reduced costs this small are zero (potentials are sums of costs: relative rounding)
        self.rc_eps = 1e-11 * max(1.0, float(np.max(np.abs(self.cost), initial=1.0)))
        self.cap_list = self.cap.tolist()

    def _regroup(self, groups: set, f: list, gcost: np.ndarray, gbest: list) -> None:
        """Recompute the cheapest available candidate of these pairs after an augmentation."""
        J, eps, cost, cap = self.J, self.cap_eps, self.cost_list, self.cap_list
        ol, bounds = self.order_list, self.bounds
        for gi in groups:
            best, bc = -1, _INF
            for c in ol[bounds[gi]:bounds[gi + 1]]:
                if c < J:
                    if cap[c] - f[c] > eps and cost[c] < bc:
                        best, bc = c, cost[c]
                elif f[c - J] > eps and -cost[c - J] < bc:
                    best, bc = c, -cost[c - J]
            gcost[gi] = bc
            gbest[gi] = best

    def _phase(self, pi: np.ndarray, f: np.ndarray):
        """Push the maximum flow through the arcs of zero reduced cost (all of them lie on
        paths as long as the one just found; Ahuja, Magnanti, Orlin, Sec. 9.8). Updates ``f``;
        returns ``(sent, changed arcs, cost added)``, the unit flow on an unlimited path
        (the optimum is ``t = 0``), or None when rounding left no admissible path."""
        rc = self.cost + pi[self.tail] - pi[self.head]
        room = self.cap - f
        adm = np.flatnonzero((np.abs(rc) <= self.rc_eps) & ((room > self.cap_eps) |
                                                            (f > self.cap_eps)))
        if adm.size == 0:
            return None
        tl, hd, fw = self.tail[adm], self.head[adm], room[adm]
        free = unlimited_path(self.n, tl, hd, fw, self.s, self.t)
        if free is not None:
            x = np.zeros(self.J)
            x[adm[free]] = 1.0
            return x
        self.phases += 1
        sent, pushed = max_flow(self.n, tl, hd, fw, f[adm], self.s, self.t, self.cap_eps)
        if not sent > 0.0:
            return None
        moved = np.flatnonzero(pushed)
        j = adm[moved]
        f[j] = np.maximum(f[j] + pushed[moved], 0.0)
        return sent, j.tolist(), float(self.cost[j] @ pushed[moved])

    def solve(self, B: int, limit: int) -> tuple[np.ndarray, np.ndarray, int, str]:
        """SSP until the breakpoint where ``l d - G(d) >= B kappa``; returns the flow per arc
        scaled to one unit, the optimal potentials, the number of runs and how it ended."""
        J, target, n = self.J, B * self.kappa, self.n
        gcost, gbest = self.gcost.copy(), list(self.gbest)
        f = np.zeros(J)
        pi = np.zeros(n)
        prev = None              # (pi, slope) of the last segment
        d = g = 0.0
        for runs in range(1, limit + 1):
            np.maximum(gcost + pi[self.rows] - pi[self.cols], 0.0, out=self.csr.data)
            # stop at t: the potential update below caps every distance at dist(t)
            dist, pred = self.csr.run(self.s, target=self.t)
            dt = float(dist[self.t])
            if dt == _INF:
                raise MetaGameError("parametric: the goal is not reachable in the residual "
                                    "network")
            pi = pi + np.minimum(dist, dt)
            slope = float(pi[self.t] - pi[self.s])
            h = slope * d - g
            if d > 0 and h >= target:
                # breakpoint: combine the two optimal duals so that sum_e q_e = B
                pi0, slope0 = prev
                h0 = slope0 * d - g
                lam = (h - target) / (h - h0) if h > h0 else 0.0
                return f / d, lam * pi0 + (1.0 - lam) * pi, runs, "breakpoint"
            # every path of this length at once: the max flow of the admissible network
            phase = self._phase(pi, f)
            if isinstance(phase, np.ndarray):
                return phase, pi, runs, "unlimited path (t = 0)"
            if phase is not None:
                sent, changed, dg = phase
                g += dg
                self._regroup({self.group_of[j] for j in changed} |
                              {self.group_of[j + J] for j in changed}, f, gcost, gbest)
                d += sent
                prev = (pi, slope)
                continue
            # (rounding hid the admissible arcs) the shortest path alone: per node pair, the
            # candidate its CSR entry came from
            pairs, v = [], self.t
            while v != self.s:
                u = int(pred[v])
                pairs.append(u * n + v)
                v = u
            steps = [gbest[gi] for gi in np.searchsorted(self.keys, pairs).tolist()]
            room = min(self.cap_list[c] - f[c] if c < J else f[c - J] for c in steps)
            if room == _INF:
                # the cheapest way to send more is unlimited: t = 0, that path alone
                x = np.zeros(J)
                x[[c for c in steps if c < J]] = 1.0
                return x, pi, runs, "unlimited path (t = 0)"
            touched = set()
            for c in steps:
                j = c if c < J else c - J
                f[j] = f[j] + room if c < J else max(f[j] - room, 0.0)
                g += room * (self.cost_list[j] if c < J else -self.cost_list[j])
                touched.add(self.group_of[j])
                touched.add(self.group_of[j + J])
            self._regroup(touched, f, gcost, gbest)
            d += room
            prev = (pi, slope)
        raise SolverLimitError(f"parametric: more than {limit} augmenting paths; "
                               "use solver='double-oracle'")
