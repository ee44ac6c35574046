"""Random roadmaps for benches, batches and tests (deterministic per seed, vectorized).

Every generator returns a roadmap dictionary in the JSON file format of :mod:`planner.roadmap`
(nodes given as east/north metres around a real origin, integer ids 1..n, start 1, goal n), so
``roadmap_from_dict(sparse_roadmap(10))`` and ``save_roadmap(geometric_roadmap(10**5), path)``
work. Points are drawn uniformly in a square of side ``side`` metres centred on the origin; the
point nearest the south-west corner becomes node 1 (start) and the one nearest the north-east
corner node n (goal). Stages follow from ``stage_length`` (default ``side / stage_scale``), so an
edge of Euclidean length d (in units of the side) gets about ``stage_scale * d`` stages.
"""

from __future__ import annotations

import numpy as np

from .errors import RoadmapError
from .roadmap_parse import DEFAULT_STAGE_COST
from .roadmap_schema import no_gc

__all__ = ["sparse_roadmap", "complete_dag", "geometric_roadmap", "DEFAULT_ORIGIN"]

DEFAULT_ORIGIN = (-35.363262, 149.165237, 584.0)
"""Canberra Model Aircraft Club field (ArduPilot SITL's default home), metres AMSL."""


def _points(n: int, rng: np.random.Generator, side: float) -> np.ndarray:
    """n uniform points in [0, 1]^2, the SW-most first and the NE-most last."""
    p = rng.random((n, 2))
    first = int(np.argmin(p.sum(axis=1)))
    p[[0, first]] = p[[first, 0]]
    last = 1 + int(np.argmax(p[1:].sum(axis=1)))
    p[[n - 1, last]] = p[[last, n - 1]]
    return p


def _check_n(n, minimum: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < minimum:
        raise RoadmapError(f"must be an integer >= {minimum}, got {n!r}", field="n")
    return int(n)


def _as_dict(name, p, tail, head, *, side, directed, stage_scale, stage_length, stage_cost,
             origin, altitude, detections, attack_budget, stop) -> dict:
    """Roadmap dict from unit-square points p (n, 2) and 0-based edge arrays."""
    n = len(p)
    xy = np.round((p - 0.5) * side, 2)
    with no_gc():
        nodes = [{"id": i, "east": x, "north": y}
                 for i, x, y in zip(range(1, n + 1), xy[:, 0].tolist(), xy[:, 1].tolist())]
        edges = [{"from": a, "to": b} for a, b in zip((tail + 1).tolist(), (head + 1).tolist())]
    sl = float(stage_length) if stage_length is not None else side / float(stage_scale)
    return {"name": name,
            "origin": {"lat": origin[0], "lon": origin[1], "alt": origin[2]},
            "altitude": float(altitude), "stage_length": sl,
            "stage_cost": DEFAULT_STAGE_COST if stage_cost is None else stage_cost,
            "detections": detections, "attack_budget": attack_budget, "stop": stop,
            "directed": directed, "start": 1, "goal": n, "nodes": nodes, "edges": edges}


def _sorted_unique(a: np.ndarray) -> np.ndarray:
    """np.unique by sorting (numpy 2.4's np.unique took 4-6 s on 4e6 int64, this 0.05 s)."""
    s = np.sort(a)
    return s[np.r_[True, s[1:] != s[:-1]]] if len(s) else s


def _unique_pairs(u: np.ndarray, v: np.ndarray, n: int, existing: np.ndarray | None = None):
    """Undirected pairs (u, v) without self-loops, duplicates or pairs already in ``existing``
    (sorted keys min*n+max), first occurrence kept, original order."""
    a, b = np.minimum(u, v), np.maximum(u, v)
    keep = a != b
    key = a * n + b
    order = np.argsort(key, kind="stable")
    sk = key[order]
    once = np.zeros(len(key), bool)
    once[order[np.r_[True, sk[1:] != sk[:-1]]]] = True
    keep &= once
    if existing is not None and len(existing):
        keep &= ~np.isin(key, existing)
    return a[keep], b[keep]


def sparse_roadmap(n: int, *, degree=(2, 3), seed=0, stage_scale: float = 10.0,
                   stage_cost=None, side: float = 1000.0, stage_length: float | None = None,
                   origin=DEFAULT_ORIGIN, altitude: float = 50.0, detections: int = 1,
                   attack_budget: int = 1, stop: str = "zero", name: str | None = None) -> dict:
    """The paper's sparse random roadmap: every vertex has degree in ``degree``, graph connected.

    N points uniform in a square; a random Hamiltonian cycle (random visiting order) makes the
    graph connected with every degree 2; then each vertex draws a target degree uniformly in
    ``degree`` and the extra stubs are paired at random (configuration model; pairs that would
    make self-loops or parallel edges are redrawn a few times, then dropped). Edges join random,
    not nearby, vertices as in the paper. Stages ~ ``stage_scale`` * Euclidean distance.

    Parameters
    ----------
    n : int
        Number of nodes (>= 3).
    degree : (lo, hi)
        Per-vertex degree range, 2 <= lo <= hi (the paper: average in [2, 3]).
    seed : int or numpy Generator
    stage_scale, stage_length, side, stage_cost, origin, altitude, detections,
    attack_budget, stop, name
        See the module docstring; ``stage_cost`` None means the paper's S.

    Returns
    -------
    dict
        Undirected roadmap in the file format, start 1, goal n.

    References
    ----------
    Section V (simulations): "a sparse graph is generated by uniformly sampling N vertices from
    a unit square and randomly connecting them such that a desired degree for each vertex is
    obtained. The number of stages K_e ... is proportional to the Euclidean distance", average
    degree in [2, 3].
    """
    n = _check_n(n, 3)
    lo, hi = (int(d) for d in degree)
    if not 2 <= lo <= hi:
        raise RoadmapError(f"needs 2 <= lo <= hi, got {tuple(degree)!r}", field="degree")
    rng = np.random.default_rng(seed)
    p = _points(n, rng, side)
    order = rng.permutation(n)
    tail, head = order, np.roll(order, -1)
    a, b = np.minimum(tail, head), np.maximum(tail, head)
    existing = np.sort(a * n + b)
    want = rng.integers(lo, hi + 1, size=n) - 2
    stubs = np.repeat(np.arange(n), want)
    extra_a, extra_b = [], []
    for _ in range(6):
        if len(stubs) < 2:
            break
        stubs = rng.permutation(stubs)
        m = len(stubs) // 2
        u, v = stubs[:m], stubs[m: 2 * m]
        ua, vb = _unique_pairs(u, v, n, existing)
        extra_a.append(ua)
        extra_b.append(vb)
        existing = np.sort(np.concatenate([existing, ua * n + vb]))
        used = np.bincount(np.concatenate([ua, vb]), minlength=n)
        left = np.bincount(stubs, minlength=n) - used
        stubs = np.repeat(np.arange(n), left)
    tail = np.concatenate([a] + extra_a)
    head = np.concatenate([b] + extra_b)
    return _as_dict(name or f"sparse-{n}-seed{seed}", p, tail, head, side=side, directed=False,
                    stage_scale=stage_scale, stage_length=stage_length, stage_cost=stage_cost,
                    origin=origin, altitude=altitude, detections=detections,
                    attack_budget=attack_budget, stop=stop)


def complete_dag(n: int, *, seed=0, stage_scale: float = 10.0, stage_cost=None,
                 side: float = 1000.0, stage_length: float | None = None, origin=DEFAULT_ORIGIN,
                 altitude: float = 50.0, detections: int = 1, attack_budget: int = 1,
                 stop: str = "zero", name: str | None = None) -> dict:
    """The paper's fully connected DAG: edges i -> j for every i < j (N(N-1)/2 edges).

    Nodes are numbered by increasing x + y of their random position, so every edge heads
    roughly from the south-west start (node 1) to the north-east goal (node n); there are
    2^(N-2) start-goal paths.

    Parameters
    ----------
    n : int
        Number of nodes (>= 2).
    seed, stage_scale, stage_length, side, stage_cost, origin, altitude, detections,
    attack_budget, stop, name
        See :func:`sparse_roadmap`.

    Returns
    -------
    dict
        Directed roadmap in the file format, start 1, goal n.

    References
    ----------
    Section V: "for densely connected directed acyclic graphs (DAG) with N vertices, the
    possible paths scale as 2^(N-2) with total number of edges being N(N+1)/2 - N".
    """
    n = _check_n(n, 2)
    rng = np.random.default_rng(seed)
    p = rng.random((n, 2))
    p = p[np.argsort(p.sum(axis=1), kind="stable")]
    tail, head = np.triu_indices(n, k=1)
    return _as_dict(name or f"dag-{n}-seed{seed}", p, tail.astype(np.int64),
                    head.astype(np.int64), side=side, directed=True, stage_scale=stage_scale,
                    stage_length=stage_length, stage_cost=stage_cost, origin=origin,
                    altitude=altitude, detections=detections, attack_budget=attack_budget,
                    stop=stop)


def geometric_roadmap(n: int, *, k: int = 4, seed=0, stage_scale: float = 10.0,
                      stage_cost=None, side: float = 1000.0, stage_length: float | None = None,
                      origin=DEFAULT_ORIGIN, altitude: float = 50.0, detections: int = 1,
                      attack_budget: int = 1, stop: str = "zero", name: str | None = None) -> dict:
    """k-nearest-neighbour roadmap (undirected), made connected; scales to n = 10^6.

    Each point is joined to its k nearest neighbours (scipy.spatial.cKDTree); every connected
    component other than the largest is then joined to the largest one by the shortest edge
    between them, so the result is connected. Start (node 1) and goal (node n) are the points
    nearest the south-west and north-east corners.

    Parameters
    ----------
    n : int
        Number of nodes (>= 2).
    k : int
        Neighbours per point (1 <= k < n).
    seed, stage_scale, stage_length, side, stage_cost, origin, altitude, detections,
    attack_budget, stop, name
        See :func:`sparse_roadmap`.

    Returns
    -------
    dict
        Undirected roadmap in the file format, start 1, goal n.

    References
    ----------
    A roadmap G in the sense of the paper's Section II (probabilistic-roadmap style).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = _check_n(n, 2)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k < n:
        raise RoadmapError(f"must be an integer in [1, n-1], got {k!r}", field="k")
    rng = np.random.default_rng(seed)
    p = _points(n, rng, side)
    tree = cKDTree(p, balanced_tree=False, compact_nodes=False)   # faster for uniform points
    nb = np.empty((n, k + 1), dtype=np.int64)
    _, nb[tree.indices] = tree.query(p[tree.indices], k=k + 1)     # tree order: cache-friendly
    u = np.repeat(np.arange(n), k)
    v = nb[:, 1:].reshape(-1)
    key = _sorted_unique(np.minimum(u, v) * n + np.maximum(u, v))
    tail, head = key // n, key % n
    tail, head = tail[tail != head], head[tail != head]
    graph = coo_matrix((np.ones(len(tail), np.int8), (tail, head)), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    if count > 1:
        main = int(np.argmax(np.bincount(labels)))
        in_main = labels == main
        main_idx = np.flatnonzero(in_main)
        others = np.flatnonzero(~in_main)
        dist, near = cKDTree(p[main_idx]).query(p[others], k=1)
        order = np.lexsort((dist, labels[others]))
        lab = labels[others][order]
        pick = order[np.r_[True, lab[1:] != lab[:-1]]]
        a, b = others[pick], main_idx[near[pick]]
        tail = np.concatenate([tail, np.minimum(a, b)])
        head = np.concatenate([head, np.maximum(a, b)])
    return _as_dict(name or f"geometric-{n}-k{k}-seed{seed}", p, tail, head, side=side,
                    directed=False, stage_scale=stage_scale, stage_length=stage_length,
                    stage_cost=stage_cost, origin=origin, altitude=altitude,
                    detections=detections, attack_budget=attack_budget, stop=stop)
