"""The attacker's edges: the union of the edges of all simple start-goal paths.

The paper defines the attacker's pure strategies as the edges of the start-goal paths (Section
II; errata: the *union*, not the intersection, of their edge sets). Whether an edge lies on some
simple s-t path is

- undirected: polynomial. An edge is on a simple s-t path iff its biconnected component (block)
  lies on the path from s to t in the block-cut tree (in a 2-connected graph any two vertices and
  any edge lie on a common simple path). Computed here with an iterative Tarjan pass (pure
  Python, O(V + E); only needed when some ``delta_e < 0``).
- directed: NP-hard in general (it contains the 2-disjoint-paths problem). Decided exactly when
  the edge joins two different strongly connected components of the relevant subgraph (then the
  s->u and v->t parts cannot meet); otherwise :func:`attackable_edges` raises.

References
----------
S. Banik, S. D. Bopardikar, Section II (the attack set), Eq. (meta-game_W_matrix);
J. Hopcroft, R. Tarjan, "Efficient algorithms for graph manipulation", CACM 16(6), 1973.
"""

from __future__ import annotations

import numpy as np

from ._lazy import csgraph, sparse as sp
from .costgraph import CostGraph
from .errors import MetaGameError

__all__ = ["attackable_edges"]


def attackable_edges(graph: CostGraph) -> np.ndarray:
    """Mask of the edges on at least one simple source-target path.

    Parameters
    ----------
    graph : CostGraph

    Returns
    -------
    numpy.ndarray
        bool (E,).

    Raises
    ------
    MetaGameError
        Directed graph where some relevant edge lies inside a directed cycle (deciding it is
        NP-hard); use path enumeration there.

    References
    ----------
    Section II (attack set, errata: union of the edges of all s-t paths).
    """
    cached = graph.__dict__.get("_attackable_mask")
    if cached is not None:
        return cached
    mask = _undirected(graph) if not graph.directed else _directed(graph)
    mask.setflags(write=False)
    graph.__dict__["_attackable_mask"] = mask
    return mask


def _bfs_mask(n: int, tail: np.ndarray, head: np.ndarray, start: int) -> np.ndarray:
    m = sp.csr_array((np.ones(tail.size), (tail, head)), shape=(n, n))
    order = csgraph.breadth_first_order(m, start, directed=True, return_predecessors=False)
    mask = np.zeros(n, dtype=bool)
    mask[order] = True
    return mask


def _directed(g: CostGraph) -> np.ndarray:
    n, s, t = g.n_nodes, g.source, g.target
    tail, head = g.tail, g.head
    # simple s->u paths never pass through t (unless u == t); v->t paths never through s
    fwd = (tail != t) & (tail != head)
    rs = _bfs_mask(n, tail[fwd], head[fwd], s)
    bwd = (head != s) & (tail != head)
    rt = _bfs_mask(n, head[bwd], tail[bwd], t)
    rel = (tail != head) & (tail != t) & (head != s) & rs[tail] & rt[head]
    idx = np.flatnonzero(rel)
    if idx.size == 0:
        return rel
    m = sp.csr_array((np.ones(idx.size), (tail[idx], head[idx])), shape=(n, n))
    _, lab = csgraph.connected_components(m, directed=True, connection="strong")
    inner = idx[lab[tail[idx]] == lab[head[idx]]]
    if inner.size:
        raise MetaGameError(
            f"directed graph: edge {g.edge_label(int(inner[0]))} lies on a directed cycle, so "
            "whether it is on a simple start-goal path is NP-hard to decide in general; "
            "use solver='enumerate'")
    return rel


def _undirected(g: CostGraph) -> np.ndarray:
    """Attackable mask of an undirected graph: the edges of the blocks on the s-t block-cut path."""
    block, nblocks = _biconnected_blocks(g.n_nodes, g.source, _adjacency(g), g.n_edges)
    return _blocks_on_path(g, block, nblocks)


def _adjacency(g: CostGraph) -> list[list[tuple[int, int]]]:
    """Undirected adjacency lists ``(neighbour, edge)`` (self-loops dropped)."""
    tail, head = g.tail.tolist(), g.head.tolist()
    adj: list[list[tuple[int, int]]] = [[] for _ in range(g.n_nodes)]
    for e in range(g.n_edges):
        u, v = tail[e], head[e]
        if u != v:
            adj[u].append((v, e))
            adj[v].append((u, e))
    return adj


def _biconnected_blocks(n: int, s: int, adj: list[list[tuple[int, int]]], E: int
                        ) -> tuple[np.ndarray, int]:
    """Iterative Tarjan pass from ``s``: block index per edge (-1 if unreached), #blocks."""
    disc = [-1] * n
    low = [0] * n
    block = np.full(E, -1, dtype=np.int64)
    estack: list[int] = []
    nblocks = 0
    disc[s] = low[s] = 0
    clock = 1
    stack = [(s, -1, iter(adj[s]))]
    while stack:
        v, pe, it = stack[-1]
        pushed = False
        for w, e in it:
            if e == pe:
                continue
            if disc[w] < 0:
                estack.append(e)
                disc[w] = low[w] = clock
                clock += 1
                stack.append((w, e, iter(adj[w])))
                pushed = True
                break
            if disc[w] < disc[v]:                  # back edge (parallel edges included)
                estack.append(e)
                if disc[w] < low[v]:
                    low[v] = disc[w]
        if pushed:
            continue
        stack.pop()
        if stack:
            u = stack[-1][0]
            if low[v] < low[u]:
                low[u] = low[v]
            if low[v] >= disc[u]:                  # u separates v's subtree: close a block
                while True:
                    f = estack.pop()
                    block[f] = nblocks
                    if f == pe:
                        break
                nblocks += 1
    return block, nblocks


def _blocks_on_path(g: CostGraph, block: np.ndarray, nblocks: int) -> np.ndarray:
    """Mask of the edges whose block lies on the s-t path of the block-cut tree."""
    n, E, s, t = g.n_nodes, g.n_edges, g.source, g.target
    # block-vertex incidence tree: nodes 0..n-1 vertices, n..n+nblocks-1 blocks
    eidx = np.flatnonzero(block >= 0)
    b = block[eidx] + n
    rows = np.concatenate([g.tail[eidx], g.head[eidx], b, b])
    cols = np.concatenate([b, b, g.tail[eidx], g.head[eidx]])
    tree = sp.csr_array((np.ones(rows.size), (rows, cols)), shape=(n + nblocks, n + nblocks))
    _, pred = csgraph.breadth_first_order(tree, s, directed=True, return_predecessors=True)
    on_path = np.zeros(nblocks, dtype=bool)
    x = t
    while x != s:
        if x < 0:
            raise MetaGameError(f"goal {g.name(t)} is not reachable from start {g.name(s)}")
        if x >= n:
            on_path[x - n] = True
        x = int(pred[x])
    mask = np.zeros(E, dtype=bool)
    mask[eidx] = on_path[block[eidx]]
    return mask
