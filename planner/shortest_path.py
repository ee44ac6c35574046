"""The shortest-path oracle every meta-game solver shares (scipy csgraph Dijkstra).

:class:`ArcIndex` sorts a graph's arcs by (tail, head) once and keeps one CSR entry per distinct
pair (parallel arcs merged: the entry holds the cheapest of them and remembers which edge that
is). :class:`ShortestPathOracle` holds one CSR matrix with base weights and answers "shortest
source-target path if these few edges had these weights" by patching the few entries in place,
running one single-source Dijkstra (optionally stopped at a distance ``limit``) and restoring
them, so a double-oracle round costs one Dijkstra and no matrix rebuild.

An oracle may see only a subset of the arcs (e.g. :meth:`CostGraph.ellipse_arcs`); its nodes are
then renumbered to the nodes those arcs touch, so each Dijkstra allocates and scans only them.

References
----------
S. Banik, S. D. Bopardikar, Algorithm 1 (Dijkstra); E. W. Dijkstra, "A note on two problems in
connexion with graphs", Numer. Math. 1 (1959).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import heapq
from functools import cached_property

import numpy as np

from ._arrays import sorted_unique
from ._lazy import csgraph, sparse as sp
from .errors import MetaGameError

if TYPE_CHECKING:
    from .costgraph import CostGraph

__all__ = ["ArcIndex", "ShortestPathOracle", "CsrDijkstra", "small_dijkstra", "SMALL_NNZ"]

#: CSR matrices with at most this many entries use the pure-Python Dijkstra below: scipy's
#: csgraph call costs ~30 us of input checks, more than the whole search on a small roadmap
SMALL_NNZ = 400


class CsrDijkstra:
    """Single-source Dijkstra on one fixed CSR pattern whose weights change in place.

    ``data`` (float64, one weight per entry; explicit zeros are arcs) is the buffer to patch;
    :meth:`run` searches with :func:`small_dijkstra` when there are at most :data:`SMALL_NNZ`
    entries and with scipy csgraph otherwise (same answer; predecessor -9999 where none).

    References
    ----------
    E. W. Dijkstra, "A note on two problems in connexion with graphs", Numer. Math. 1 (1959).
    """

    def __init__(self, data: np.ndarray, indices: np.ndarray, indptr: np.ndarray, n: int) -> None:
        self.data = np.asarray(data, dtype=np.float64)
        self.indices = np.asarray(indices, dtype=np.int32)
        self.indptr = np.asarray(indptr, dtype=np.int32)
        self.n = int(n)
        self.small = self.data.size <= SMALL_NNZ
        self._lists = (self.indptr.tolist(), self.indices.tolist()) if self.small else None
        if not self.small:
            _ = self.matrix

    @cached_property
    def matrix(self) -> sp.csr_matrix:
        """The scipy CSR matrix, sharing :attr:`data` (built on first use for small ones)."""
        m = sp.csr_matrix((self.data, self.indices, self.indptr), shape=(self.n, self.n),
                          copy=False)
        m.data = self.data                  # the very buffer callers patch
        return m

    def run(self, source: int, limit: float = np.inf, target: int = -1
            ) -> tuple[np.ndarray, np.ndarray]:
        """``(dist, pred)`` from ``source``; with ``target`` the search may stop once it is
        settled (then unsettled distances are tentative, ``>=`` the target's)."""
        if self.small:
            return small_dijkstra(self.data.tolist(), *self._lists, source, limit, target)
        return csgraph.dijkstra(self.matrix, directed=True, indices=source, return_predecessors=True,
                        limit=limit)


def small_dijkstra(data: list, indptr: list, indices: list, source: int,
                   limit: float = np.inf, target: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Dijkstra (heapq) on CSR arrays given as Python lists; ``(dist, pred)`` like scipy's.

    With a ``target`` the search may stop once it is settled: distances of unsettled nodes are
    then tentative (but ``>=`` the target's).

    References
    ----------
    E. W. Dijkstra, "A note on two problems in connexion with graphs", Numer. Math. 1 (1959).
    """
    n = len(indptr) - 1
    inf = float("inf")
    dist = [inf] * n
    pred = [-9999] * n
    dist[source] = 0.0
    heap = [(0.0, source)]
    pop, push = heapq.heappop, heapq.heappush
    while heap:
        d, u = pop(heap)
        if d > dist[u]:           # a stale entry (pushes happen only on strict improvement)
            continue
        if d > limit or u == target:
            break
        for k in range(indptr[u], indptr[u + 1]):
            nd = d + data[k]
            v = indices[k]
            if nd < dist[v]:
                dist[v] = nd
                pred[v] = u
                push(heap, (nd, v))
    out = np.array(dist)
    if limit < inf:         # like scipy: nothing beyond the limit
        beyond = out > limit
        out[beyond] = inf
        pr = np.array(pred)
        pr[beyond] = -9999
        return out, pr
    return out, np.array(pred)


class ArcIndex:
    """Arcs sorted by (tail, head); one CSR entry ("group") per distinct pair.

    Parameters
    ----------
    g : CostGraph
    arcs : arc ids (see ``CostGraph.arc_tail``) to include; default all. Self-loops are dropped.
    compress : renumber the nodes to those the arcs touch (plus source and target).
    """

    def __init__(self, g: CostGraph, arcs: np.ndarray | None = None,
                 compress: bool = False) -> None:
        if arcs is None:
            keep = np.flatnonzero(g.arc_tail != g.arc_head)
        else:
            arcs = np.asarray(arcs, dtype=np.int64)
            keep = arcs[g.arc_tail[arcs] != g.arc_head[arcs]]
        tail, head = g.arc_tail[keep], g.arc_head[keep]
        if compress:
            self.nodes = sorted_unique(np.concatenate([tail, head, [g.source, g.target]]))
            tail = np.searchsorted(self.nodes, tail)
            head = np.searchsorted(self.nodes, head)
            n = self.nodes.size
            self.source = int(np.searchsorted(self.nodes, g.source))
            self.target = int(np.searchsorted(self.nodes, g.target))
        else:
            self.nodes = None
            n = g.n_nodes
            self.source, self.target = g.source, g.target
        key = tail * n + head
        order = np.argsort(key, kind="stable")
        self.arcs = keep[order]                               # arc ids in key order
        skey = key[order]
        first = np.ones(skey.size, dtype=bool)
        first[1:] = skey[1:] != skey[:-1]
        self.starts = np.flatnonzero(first)                   # group start in self.arcs
        self.keys = skey[self.starts]                         # sorted distinct keys
        self.group_of_sorted = np.cumsum(first) - 1           # group of each sorted arc
        self.arc_edge = g.arc_edge[self.arcs]
        self.multi = np.flatnonzero(np.diff(np.append(self.starts, skey.size)) > 1)
        self.is_multi = np.zeros(self.starts.size, dtype=bool)
        self.is_multi[self.multi] = True
        rows = self.keys // n
        self.indptr = np.zeros(n + 1, dtype=np.int32)
        self.indptr[1:] = np.cumsum(np.bincount(rows, minlength=n))
        self.indices = (self.keys - rows * n).astype(np.int32)
        self.n = n
        # groups of each edge's arcs (1 row for directed, 2 for undirected), for weight updates
        grp = np.full(g.arc_edge.size, -1, dtype=np.int64)
        grp[self.arcs] = self.group_of_sorted
        self.edge_groups = grp.reshape(1 if g.directed else 2, g.n_edges)

    def group_min(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-group min arc weight and the edge attaining it (lowest edge index on ties)."""
        aw = w[self.arc_edge]
        data = aw[self.starts].copy()
        best = self.arc_edge[self.starts].copy()
        if self.multi.size:
            sel = np.isin(self.group_of_sorted, self.multi)
            idx = np.flatnonzero(sel)
            o = np.lexsort((self.arc_edge[idx], aw[idx], self.group_of_sorted[idx]))
            idx = idx[o]
            g = self.group_of_sorted[idx]
            firsts = np.ones(idx.size, dtype=bool)
            firsts[1:] = g[1:] != g[:-1]
            data[g[firsts]] = aw[idx[firsts]]
            best[g[firsts]] = self.arc_edge[idx[firsts]]
        return data, best

    def groups_of_pairs(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Group (CSR entry) of each (u, v) pair, in this index's node numbering."""
        return np.searchsorted(self.keys, np.asarray(u) * self.n + np.asarray(v))


class ShortestPathOracle:
    """Single-source Dijkstra (:class:`CsrDijkstra`) on one CSR pattern built once.

    ``path(update_edges, update_weights)`` runs Dijkstra from the source with the base edge
    weights, except for the few edges given (their weights replaced), and returns the
    shortest source-target path as edge indices. Weights must be ``>= 0``. With ``arcs`` the
    oracle sees only those arcs (e.g. :meth:`CostGraph.ellipse_arcs`), on renumbered nodes.
    """

    def __init__(self, graph: CostGraph, base: np.ndarray, arcs: np.ndarray | None = None
                 ) -> None:
        self.g = graph
        self.ix = graph.arc_index if arcs is None else ArcIndex(graph, arcs, compress=True)
        self.base = np.asarray(base, dtype=np.float64)
        data, self.best = self.ix.group_min(self.base)
        self.csr = CsrDijkstra(data, self.ix.indices, self.ix.indptr, self.ix.n)
        self.data = self.csr.data           # shared buffer, patched in place per query

    @property
    def mat(self) -> sp.csr_matrix:
        """The CSR matrix (sharing :attr:`data`, so in-place patches show)."""
        return self.csr.matrix

    def path(self, edges: np.ndarray | None = None, weights: np.ndarray | None = None,
             limit: float = np.inf) -> tuple[float, tuple[int, ...]]:
        """Shortest s-t path (distance, edge indices) with the given weight overrides.

        Raises
        ------
        MetaGameError
            If the target cannot be reached on the oracle's arcs.
        """
        ix = self.ix
        saved = None
        if edges is not None and len(edges):
            edges = np.asarray(edges, dtype=np.int64)
            w = dict(zip(edges.tolist(), np.asarray(weights, dtype=float).tolist()))
            groups = sorted_unique(ix.edge_groups[:, edges])
            groups = groups[groups >= 0]
            saved = (groups, self.data[groups].copy(), self.best[groups].copy())
            multi = ix.is_multi[groups]
            if not multi.all():             # one arc per (tail, head): the edge's own weight
                single = groups[~multi]
                e1 = ix.arc_edge[ix.starts[single]]
                self.data[single] = [w.get(e, self.base[e]) for e in e1.tolist()]
                self.best[single] = e1
            for gi in groups[multi].tolist():
                a0 = ix.starts[gi]
                a1 = ix.starts[gi + 1] if gi + 1 < ix.starts.size else ix.arcs.size
                cand = [(w.get(int(e), float(self.base[e])), int(e)) for e in ix.arc_edge[a0:a1]]
                wmin, emin = min(cand)
                self.data[gi] = wmin
                self.best[gi] = emin
        try:
            dist, pred = self._run(limit)
            if not np.isfinite(dist[ix.target]) and np.isfinite(limit):
                dist, pred = self._run(np.inf)
            d = float(dist[ix.target])
            if not np.isfinite(d):
                raise MetaGameError(f"goal {self.g.name(self.g.target)} is not reachable from "
                                    f"start {self.g.name(self.g.source)}")
            nodes = [ix.target]
            while nodes[-1] != ix.source:
                nodes.append(int(pred[nodes[-1]]))
            nodes.reverse()
            u = np.asarray(nodes[:-1], dtype=np.int64)
            v = np.asarray(nodes[1:], dtype=np.int64)
            path = tuple(int(e) for e in self.best[ix.groups_of_pairs(u, v)])
        finally:
            if saved is not None:
                groups, d0, b0 = saved
                self.data[groups] = d0
                self.best[groups] = b0
        return d, path

    def _run(self, limit: float):
        return self.csr.run(self.ix.source, limit)
