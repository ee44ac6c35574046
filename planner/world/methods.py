"""Candidate roadmaps over a :class:`~planner.world.frame.LocalWorld` (metres), one per method.

Each function returns ``(xy, edges)``: node coordinates (N, 2) with the start at index 0 and
the goal at index 1, and candidate undirected edges (E, 2) as node indices. They may contain
nodes in no-fly zones and edges that cross them: :mod:`planner.world.build` drops those, keeps
the component joining start and goal and prices the stages.

- :func:`voronoi`: the Voronoi diagram of the threat sites (scipy.spatial.Voronoi), its ridges
  clipped to the free space (shapely), the classic threat roadmap: every point of a ridge is as
  far as possible from the two nearest threats;
- :func:`grid`: a square lattice with diagonals (8-neighbour) or a hex lattice (6-neighbour);
- :func:`prm`: a probabilistic roadmap, seeded uniform samples of the free space joined to
  their k nearest neighbours (scipy.spatial.cKDTree);
- :func:`visibility`: the vertices of the no-fly zones inflated by a margin (and of the area
  deflated by it) joined where they see each other.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.spatial import Voronoi, cKDTree

from ..errors import RoadmapError

__all__ = ["voronoi", "grid", "prm", "visibility", "terminal_edges", "DEFAULT_NODES",
           "MARGIN"]

DEFAULT_NODES = 400
"""Nodes aimed at by grid (when no spacing is given) and prm."""
MARGIN = 5.0
"""Metres kept between the visibility/Voronoi roadmaps and a no-fly zone."""
_TERMINAL_K = 12


def terminal_edges(xy: np.ndarray, k: int = _TERMINAL_K) -> np.ndarray:
    """Candidate edges from the start (0) and the goal (1) to their k nearest other nodes."""
    others = np.arange(2, len(xy))
    if not others.size:
        return np.array([[0, 1]])
    tree = cKDTree(xy[others])
    kk = min(k, others.size)
    _, idx = tree.query(xy[:2], k=kk)
    idx = others[np.asarray(idx).reshape(2, kk)]
    src = np.repeat([0, 1], kk)
    return np.vstack([np.column_stack([src, idx.reshape(-1)]), [[0, 1]]])


def _with_terminals(local, pts: np.ndarray) -> np.ndarray:
    return np.vstack([local.start_xy, local.goal_xy, pts.reshape(-1, 2)])


def grid(local, *, spacing=None, nodes=None, lattice: str = "square"):
    """Square (8-neighbour) or hex (6-neighbour) lattice at ``spacing`` metres over the area.

    Without ``spacing`` it is chosen so that about ``nodes`` (default 400) lattice points fall
    in the free space.
    """
    x0, y0, x1, y1 = local.area.bounds
    if spacing is None:
        n = DEFAULT_NODES if nodes is None else nodes
        a = max(local.free.area, 1.0)
        spacing = math.sqrt(a / n) if lattice == "square" else math.sqrt(2 * a / (math.sqrt(3) * n))
    dy = spacing if lattice == "square" else spacing * math.sqrt(3) / 2
    nx = int((x1 - x0) // spacing) + 2
    ny = int((y1 - y0) // dy) + 2
    if nx * ny > 4_000_000:
        raise RoadmapError(f"spacing {spacing:g} m gives {nx * ny} lattice points over the area "
                           f"(at most 4000000)", field="--spacing")
    ox = x0 + ((x1 - x0) - (nx - 1) * spacing) / 2
    oy = y0 + ((y1 - y0) - (ny - 1) * dy) / 2
    j, i = np.divmod(np.arange(nx * ny), nx)             # row j, column i
    x = ox + i * spacing + (0.5 * spacing * (j % 2) if lattice == "hex" else 0.0)
    pts = np.column_stack([x, oy + j * dy])
    idx = np.arange(nx * ny).reshape(ny, nx)
    pairs = [(idx[:, :-1], idx[:, 1:]), (idx[:-1, :], idx[1:, :])]
    if lattice == "square":
        pairs += [(idx[:-1, :-1], idx[1:, 1:]), (idx[:-1, 1:], idx[1:, :-1])]
    else:                                                # odd rows are shifted right
        even, odd = idx[0:-1:2], idx[1::2]
        pairs += [(even[:len(odd), 1:], odd[:len(even), :-1])]
        if ny > 2:
            o2, e2 = idx[1:-1:2], idx[2::2]
            pairs += [(o2[:len(e2), :-1], e2[:len(o2), 1:])]
    lat = np.vstack([np.column_stack([a.reshape(-1), b.reshape(-1)]) for a, b in pairs]) + 2
    xy = _with_terminals(local, pts)
    return xy, np.vstack([lat, terminal_edges(xy)])


def prm(local, *, nodes=None, seed=0, k: int = 10):
    """``nodes`` seeded uniform samples of the free space, each joined to its k nearest."""
    n = DEFAULT_NODES if nodes is None else int(nodes)
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = local.area.bounds
    frac = max(local.free.area / max((x1 - x0) * (y1 - y0), 1e-9), 1e-3)
    got: list = []
    have = 0
    for _ in range(100):
        m = int((n - have) / frac * 1.2) + 16
        cand = rng.uniform([x0, y0], [x1, y1], size=(m, 2))
        cand = cand[local.in_area(cand) & ~local.in_no_fly(cand)]
        got.append(cand[: n - have])
        have += len(got[-1])
        if have >= n:
            break
    xy = _with_terminals(local, np.vstack(got) if got else np.zeros((0, 2)))
    kk = min(k + 1, len(xy))
    _, idx = cKDTree(xy).query(xy, k=kk)
    idx = np.asarray(idx).reshape(len(xy), kk)
    edges = np.column_stack([np.repeat(np.arange(len(xy)), kk - 1), idx[:, 1:].reshape(-1)])
    return xy, edges


def _segments_to_graph(local, segs: np.ndarray):
    """Nodes and edges of straight segments (S, 2, 2), endpoints merged to the millimetre."""
    if not len(segs):
        xy = _with_terminals(local, np.zeros((0, 2)))
        return xy, np.array([[0, 1]])
    ends = segs.reshape(-1, 2)
    key = np.round(ends, 3)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    edges = inv.reshape(-1, 2) + 2
    xy = _with_terminals(local, uniq)
    return xy, np.vstack([edges, terminal_edges(xy)])


def voronoi(local, *, margin: float = MARGIN):
    """Voronoi ridges of the threat sites clipped to the free space (eroded by ``margin``).

    Raises
    ------
    RoadmapError
        Fewer than 2 distinct threat sites.
    """
    sites = np.unique(np.round(local.threat_xy, 6), axis=0)
    if len(sites) < 2:
        raise RoadmapError(f"the voronoi method needs at least 2 distinct threat sites, the "
                           f"file has {len(sites)} (use --method grid, prm or visibility)",
                           path=local.world.path, field="--method voronoi")
    x0, y0, x1, y1 = shapely.total_bounds([local.area, shapely.multipoints(sites)])
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    R = max(math.hypot(x1 - x0, y1 - y0), 1.0)
    far = np.array([[cx - 10 * R, cy - 10 * R], [cx + 10 * R, cy - 10 * R],
                    [cx + 10 * R, cy + 10 * R], [cx - 10 * R, cy + 10 * R]])
    vor = Voronoi(np.vstack([sites, far]))
    rv = np.asarray(vor.ridge_vertices)
    rp = np.asarray(vor.ridge_points)
    ok = (rv >= 0).all(axis=1) & (rp < len(sites)).all(axis=1)
    segs = vor.vertices[rv[ok]]                                   # (S, 2, 2)
    free = local.free.buffer(-margin) if local.no_fly else local.area
    clipped = shapely.intersection(shapely.linestrings(segs), free)
    parts = shapely.get_parts(clipped)
    parts = parts[shapely.get_type_id(parts) == 1]                # LineStrings
    if not len(parts):
        return _segments_to_graph(local, np.zeros((0, 2, 2)))
    coords, which = shapely.get_coordinates(parts, return_index=True)
    same = which[1:] == which[:-1]
    segs = np.stack([coords[:-1][same], coords[1:][same]], axis=1)
    return _segments_to_graph(local, segs)


def visibility(local, *, margin: float = MARGIN, k: int = 60):
    """Visibility graph of the inflated no-fly vertices (and deflated area vertices).

    Candidate edges are all pairs up to 1500 nodes, else each node's k nearest.
    """
    rings = []
    if local.no_fly:
        grown = shapely.union_all([z.buffer(margin, join_style="mitre", mitre_limit=3.0)
                                   for z in local.no_fly])
        for poly in shapely.get_parts(grown):
            rings += [poly.exterior, *poly.interiors]
    inner = local.area.buffer(-margin, join_style="mitre", mitre_limit=3.0)
    for poly in shapely.get_parts(inner):
        rings += [poly.exterior, *poly.interiors]
    pts = [shapely.get_coordinates(r)[:-1] for r in rings]
    xy = _with_terminals(local, np.vstack(pts) if pts else np.zeros((0, 2)))
    n = len(xy)
    if n <= 1500:
        i, j = np.triu_indices(n, 1)
        return xy, np.column_stack([i, j])
    kk = min(k + 1, n)
    _, idx = cKDTree(xy).query(xy, k=kk)
    return xy, np.column_stack([np.repeat(np.arange(n), kk - 1), idx[:, 1:].reshape(-1)])
