"""The meta-game's input: a roadmap reduced to its two edge costs, m_e and w_e.

A :class:`CostGraph` is what the meta-game solvers read: the roadmap's edges with the nominal
(mobility) cost ``m_e = sum_k S^k_{ND,NA}`` and the attacked cost ``w_e = V_0`` of the edge's
edge-game (Eq. edge_weight), the start and the goal. It validates itself on construction
(finite costs, ``m_e >= 0``, start != goal, goal reachable) and builds, once and lazily, the
arc arrays and the CSR matrix that the shortest-path oracle of every solver shares.

No networkx here: everything is numpy + :mod:`scipy.sparse.csgraph` so that a 10^6-node roadmap
costs a few vectorized passes.

References
----------
S. Banik, S. D. Bopardikar, "Secure Route Planning Using Dynamic Games with Stopping States",
Section II, Eqs. (edge_weight), (we), (meta-game_W_matrix).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ._lazy import csgraph, sparse as sp
from .errors import MetaGameError
from .shortest_path import ArcIndex, ShortestPathOracle

#: below this many arcs, reachability is a plain Python BFS (faster than building a CSR)
_SMALL_ARCS = 2000

__all__ = ["CostGraph", "ShortestPathOracle"]


@dataclass(frozen=True, eq=False)
class CostGraph:
    """A roadmap with the two per-edge costs of the meta-game.

    Attributes
    ----------
    n_nodes : int
    tail, head : numpy.ndarray
        int64 (E,), edge endpoints (node indices). Parallel edges are distinct edges.
    nominal : numpy.ndarray
        float64 (E,), ``m_e`` (cost of the edge when it is not attacked), ``>= 0``.
    attacked : numpy.ndarray
        float64 (E,), ``w_e`` (edge-game value V_0 when it is attacked).
    directed : bool
        If False each edge may be flown either way; the attack is on the edge.
    source, target : int
        Start and goal node indices.
    node_names : sequence, optional
        Node names used in error messages (default: the indices).

    Raises
    ------
    MetaGameError
        On any invalid field, naming the node or edge (e.g. ``goal 'T' is not reachable from
        start 'S'``).
    """

    n_nodes: int
    tail: np.ndarray
    head: np.ndarray
    nominal: np.ndarray
    attacked: np.ndarray
    directed: bool
    source: int
    target: int
    node_names: Sequence | None = None

    def __post_init__(self) -> None:
        n = int(self.n_nodes)
        if n < 2:
            raise MetaGameError(f"cost graph needs at least 2 nodes, got {n}")
        tail = _int_array(self.tail, "tail")
        head = _int_array(self.head, "head")
        nominal = _float_array(self.nominal, "nominal")
        attacked = _float_array(self.attacked, "attacked")
        E = tail.size
        for name, arr in (("head", head), ("nominal", nominal), ("attacked", attacked)):
            if arr.size != E:
                raise MetaGameError(f"cost graph: {name} has {arr.size} entries, tail has {E}")
        if E == 0:
            raise MetaGameError("cost graph has no edges")
        object.__setattr__(self, "n_nodes", n)
        if self.node_names is not None and len(self.node_names) != n:
            raise MetaGameError(f"cost graph: node_names has {len(self.node_names)} entries, "
                                f"n_nodes is {n}")
        for name, arr in (("tail", tail), ("head", head)):
            bad = np.flatnonzero((arr < 0) | (arr >= n))
            if bad.size:
                raise MetaGameError(f"cost graph: edge {int(bad[0])}: {name} node index "
                                    f"{int(arr[bad[0]])} is outside 0..{n - 1}")
        for name, arr in (("nominal", nominal), ("attacked", attacked)):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise MetaGameError(f"cost graph: edge {self._label(tail, head, int(bad[0]))}: "
                                    f"{name} cost is {arr[bad[0]]} (must be finite)")
        bad = np.flatnonzero(nominal < 0)
        if bad.size:
            raise MetaGameError(f"cost graph: edge {self._label(tail, head, int(bad[0]))}: "
                                f"nominal cost {nominal[bad[0]]:g} is negative")
        for name in ("source", "target"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or not 0 <= int(v) < n:
                raise MetaGameError(f"cost graph: {name} {v!r} is not a node index in 0..{n - 1}")
            object.__setattr__(self, name, int(v))
        if self.source == self.target:
            raise MetaGameError(f"start and goal are the same node {self.name(self.source)}")
        for name, arr in (("tail", tail), ("head", head), ("nominal", nominal),
                          ("attacked", attacked)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "directed", bool(self.directed))
        if not self.reachable_from_source[self.target]:
            raise MetaGameError(f"goal {self.name(self.target)} is not reachable from start "
                                f"{self.name(self.source)}")

    # -- names for messages ----------------------------------------------------------------
    def name(self, node: int) -> str:
        """The node's name, quoted, for messages: ``'T'``."""
        node = int(node)
        return repr(self.node_names[node]) if self.node_names is not None else repr(node)

    def edge_label(self, e: int) -> str:
        """``'u'->'v'`` (directed) or ``'u'-'v'`` (undirected) for messages."""
        return self._label(self.tail, self.head, int(e))

    def _label(self, tail: np.ndarray, head: np.ndarray, e: int) -> str:
        sep = "->" if self.directed else "-"
        u, v = int(tail[e]), int(head[e])
        if self.node_names is not None and 0 <= u < len(self.node_names) \
                and 0 <= v < len(self.node_names):
            return f"{self.node_names[u]!r}{sep}{self.node_names[v]!r}"
        return f"{u}{sep}{v}"

    # -- derived arrays ---------------------------------------------------------------------
    @property
    def n_edges(self) -> int:
        return int(self.tail.size)

    @cached_property
    def delta(self) -> np.ndarray:
        """``delta_e = w_e - m_e``: what an attack on ``e`` adds to a path through ``e``."""
        d = self.attacked - self.nominal
        d.setflags(write=False)
        return d

    @cached_property
    def arc_tail(self) -> np.ndarray:
        """Arcs (directed: one per edge; undirected: ``e`` then its reverse ``E + e``)."""
        return self.tail if self.directed else np.concatenate([self.tail, self.head])

    @cached_property
    def arc_head(self) -> np.ndarray:
        return self.head if self.directed else np.concatenate([self.head, self.tail])

    @cached_property
    def arc_edge(self) -> np.ndarray:
        E = self.n_edges
        idx = np.arange(E, dtype=np.int64)
        return idx if self.directed else np.concatenate([idx, idx])

    @cached_property
    def _pattern(self) -> sp.csr_array:
        """0/1 arc pattern (self-loops kept; duplicates merged): reachability only."""
        n = self.n_nodes
        m = sp.csr_array((np.ones(self.arc_tail.size), (self.arc_tail, self.arc_head)),
                         shape=(n, n))
        m.sum_duplicates()
        return m

    @cached_property
    def reachable_from_source(self) -> np.ndarray:
        """bool (n,): nodes reachable from the source."""
        return self._reach(self.source, backwards=False)

    @cached_property
    def reaches_target(self) -> np.ndarray:
        """bool (n,): nodes from which the target is reachable."""
        return self._reach(self.target, backwards=True)

    def _reach(self, root: int, backwards: bool) -> np.ndarray:
        """Nodes reached from ``root`` along the arcs (against them if ``backwards``)."""
        frm, to = (self.arc_head, self.arc_tail) if backwards else (self.arc_tail, self.arc_head)
        mask = np.zeros(self.n_nodes, dtype=bool)
        if frm.size <= _SMALL_ARCS:        # plain BFS: no sparse matrix for small roadmaps
            adj: dict[int, list[int]] = {}
            for u, v in zip(frm.tolist(), to.tolist()):
                adj.setdefault(u, []).append(v)
            seen, stack = {root}, [root]
            while stack:
                for v in adj.get(stack.pop(), ()):
                    if v not in seen:
                        seen.add(v)
                        stack.append(v)
            mask[list(seen)] = True
            return mask
        pat = self._pattern.T.tocsr() if backwards and self.directed else self._pattern
        order = csgraph.breadth_first_order(pat, root, directed=True, return_predecessors=False)
        mask[order] = True
        return mask

    @cached_property
    def relevant_edges(self) -> np.ndarray:
        """bool (E,): edges that can possibly lie on an s-t path (a cheap superset of the
        attackable edges: reachable from s, target reachable after it, no self-loop)."""
        rs, rt = self.reachable_from_source, self.reaches_target
        t, h = self.tail, self.head
        ok = t != h
        if self.directed:
            return ok & rs[t] & rt[h]
        return ok & ((rs[t] & rt[h]) | (rs[h] & rt[t]))

    @cached_property
    def arc_index(self) -> ArcIndex:
        """The CSR structure (one entry per distinct (tail, head) pair) shared by all oracles."""
        return ArcIndex(self)

    @cached_property
    def nominal_oracle(self) -> ShortestPathOracle:
        """Dijkstra oracle on the whole graph with base weights ``m_e`` (built once)."""
        return ShortestPathOracle(self, self.nominal)

    @cached_property
    def attacked_oracle(self) -> ShortestPathOracle:
        """Dijkstra oracle on the whole graph with base weights ``w_e`` (Algorithm 1)."""
        return ShortestPathOracle(self, self.attacked)

    @cached_property
    def floor_cost(self) -> np.ndarray:
        """``min(m_e, w_e)``: the least an edge can cost a path under any attack mix."""
        f = np.minimum(self.nominal, self.attacked)
        f.setflags(write=False)
        return f

    @cached_property
    def floor_oracle(self) -> ShortestPathOracle:
        """Dijkstra oracle on ``min(m_e, w_e)`` (the nominal one when every ``w_e >= m_e``)."""
        if np.array_equal(self.floor_cost, self.nominal):
            return self.nominal_oracle
        return ShortestPathOracle(self, self.floor_cost)

    def floor_distances(self, limit: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """``d(s, .)`` and ``d(., t)`` for the weights :attr:`floor_cost` (inf beyond ``limit``)."""
        mat = self.floor_oracle.mat
        ds = csgraph.dijkstra(mat, directed=True, indices=self.source, limit=limit)
        rev = mat if not self.directed else mat.T.tocsr()
        dt = csgraph.dijkstra(rev, directed=True, indices=self.target, limit=limit)
        return ds, dt

    def ellipse_arcs(self, bound: float, usable: np.ndarray | None = None) -> np.ndarray:
        """Arcs that can lie on an s-t path whose floor cost is ``<= bound``.

        Against any attack mix a path costs at least its floor cost ``sum min(m_e, w_e)``, so
        every path that costs ``<= bound`` under some mix (an equilibrium path when ``bound >=
        W_NE``, a best reply that beats ``bound``) uses only these arcs.

        Parameters
        ----------
        bound : float
        usable : bool (E,), optional
            Edges allowed at all (default: :attr:`relevant_edges`).

        Returns
        -------
        numpy.ndarray
            Arc ids ``a`` (see :attr:`arc_tail`) with ``d(s, u) + floor_e + d(v, t) <= bound``
            (floor-cost distances), no self-loops, none entering s or leaving t.
        """
        lim = bound * (1 + 1e-9) + 1e-9
        ds, dt = self.floor_distances(lim)
        ae = self.arc_edge
        at, ah = self.arc_tail, self.arc_head
        # finite distances already imply "reachable from s" and "reaches t" (relevance)
        ok = ds[at] + self.floor_cost[ae] + dt[ah] <= lim
        ok &= (ah != self.source) & (at != self.target) & (at != ah)
        if usable is not None:
            ok &= usable[ae]
        return np.flatnonzero(ok)

    def candidate_arcs(self, bound: float) -> np.ndarray:
        """:meth:`ellipse_arcs` on large graphs; on small ones (where the two extra Dijkstras
        cost more than they save) every arc reachable from s that neither enters s nor leaves t
        (arcs into dead ends may stay: no s-t flow uses them)."""
        if self.arc_tail.size > _SMALL_ARCS:
            return self.ellipse_arcs(bound)
        at, ah = self.arc_tail, self.arc_head
        ok = self.reachable_from_source[at] & (ah != self.source) & (at != self.target)
        ok &= at != ah
        return np.flatnonzero(ok)

    def node_path(self, edges: Sequence[int]) -> tuple[int, ...]:
        """Node sequence of an s-started edge sequence (walks undirected edges either way).

        Raises
        ------
        MetaGameError
            If the edges do not form a walk from the source.
        """
        cur = self.source
        nodes = [cur]
        for e in edges:
            e = int(e)
            u, v = int(self.tail[e]), int(self.head[e])
            if u == cur:
                cur = v
            elif not self.directed and v == cur:
                cur = u
            else:
                raise MetaGameError(f"edge {self.edge_label(e)} does not continue the path at "
                                    f"node {self.name(cur)}")
            nodes.append(cur)
        return tuple(nodes)

    def is_simple_st_path(self, edges: Sequence[int]) -> bool:
        """True iff ``edges`` is a simple source-target path (no repeated node)."""
        try:
            nodes = self.node_path(edges)
        except MetaGameError:
            return False
        return nodes[-1] == self.target and len(set(nodes)) == len(nodes)


def _int_array(x, name: str) -> np.ndarray:
    a = np.array(x, copy=True)
    if a.ndim != 1:
        raise MetaGameError(f"cost graph: {name} must be 1-D, got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        if not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
            raise MetaGameError(f"cost graph: {name} must hold integer node indices")
    return a.astype(np.int64)


def _float_array(x, name: str) -> np.ndarray:
    try:
        a = np.array(x, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise MetaGameError(f"cost graph: {name} is not numeric ({exc})") from None
    if a.ndim != 1:
        raise MetaGameError(f"cost graph: {name} must be 1-D, got shape {a.shape}")
    return a
