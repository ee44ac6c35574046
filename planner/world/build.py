"""Build a roadmap dictionary from a :class:`~planner.world.areas.World` (the front door).

Every method (:mod:`planner.world.methods`) goes through the same cleaning, vectorised with
shapely 2 (STRtree queries over arrays of LineStrings, so 10^4 nodes take milliseconds):

1. drop nodes outside the area or inside (or on) a no-fly zone;
2. drop edges that touch a no-fly zone or leave the area, duplicates and zero-length edges;
3. peel dead ends (a node of degree 1 other than start/goal lies on no simple start-goal path,
   so it can neither be flown nor attacked);
4. keep the connected component of the start (scipy.sparse.csgraph); refuse when the goal is
   not in it.

Stages and their cost matrices come from :mod:`planner.world.exposure`. The result is a roadmap
dict in the file format (``planner.roadmap_from_dict`` validates it), with the ``world`` key.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components

from ..errors import RoadmapError
from . import methods
from .exposure import edge_stage_costs, exposure_model, safe_matrix
from .frame import LocalWorld

__all__ = ["build_roadmap", "METHODS", "clean_graph"]

METHODS = ("voronoi", "grid", "prm", "visibility")
_GAME_KEYS = ("detections", "attack_budget", "stop")


def _edge_filter(local: LocalWorld, xy: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mask of edges that stay in the area and touch no no-fly zone."""
    if not len(edges):
        return np.zeros(0, dtype=bool)
    lines = shapely.linestrings(xy[edges])
    ok = shapely.covers(local.area, lines)
    if local.tree is not None:
        hit = local.tree.query(lines, predicate="intersects")
        ok[hit[0]] = False
    return ok


def _peel(n: int, edges: np.ndarray, keep: tuple[int, int]) -> np.ndarray:
    """Edges left after repeatedly removing degree-1 nodes other than ``keep``."""
    alive = np.ones(len(edges), dtype=bool)
    while True:
        deg = np.bincount(edges[alive].reshape(-1), minlength=n)
        deg[list(keep)] = 2
        leaf = deg == 1
        drop = alive & (leaf[edges[:, 0]] | leaf[edges[:, 1]])
        if not drop.any():
            return edges[alive]
        alive &= ~drop


def clean_graph(local: LocalWorld, xy: np.ndarray, edges: np.ndarray, method: str):
    """Steps 1-4 of the module docstring: ``(xy, edges)`` renumbered, start 0, goal 1.

    Raises
    ------
    RoadmapError
        The goal is not connected to the start.
    """
    n = len(xy)
    node_ok = local.in_area(xy) & ~local.in_no_fly(xy)
    node_ok[:2] = True
    e = np.sort(np.asarray(edges, dtype=np.int64).reshape(-1, 2), axis=1)
    e = e[(e[:, 0] != e[:, 1]) & node_ok[e[:, 0]] & node_ok[e[:, 1]]]
    e = np.unique(e, axis=0)
    d = xy[e[:, 1]] - xy[e[:, 0]]
    e = e[np.hypot(d[:, 0], d[:, 1]) > 1e-6]
    e = e[_edge_filter(local, xy, e)]
    e = _peel(n, e, (0, 1))
    graph = coo_array((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    if comp[1] != comp[0]:
        raise RoadmapError(f"start {local.world.start['name']!r} and goal "
                           f"{local.world.goal['name']!r} are not connected by the {method} "
                           f"roadmap: no-fly zones or the area's shape cut every way (try "
                           f"another --method, or a smaller --spacing / more --nodes)",
                           path=local.world.path, field=f"--method {method}")
    keep = comp == comp[0]
    e = e[keep[e[:, 0]]]
    used = np.zeros(n, dtype=bool)
    used[e.reshape(-1)] = True
    used[:2] = True
    new = np.cumsum(used) - 1
    return xy[used], new[e]


def _candidates(local, method, spacing, nodes, seed, lattice):
    if method == "voronoi":
        return methods.voronoi(local)
    if method == "grid":
        if spacing is not None and not spacing > 0:
            raise RoadmapError(f"must be positive, got {spacing:g}", field="--spacing")
        return methods.grid(local, spacing=spacing, nodes=nodes, lattice=lattice)
    if method == "prm":
        return methods.prm(local, nodes=nodes, seed=seed)
    return methods.visibility(local)


def _edges_json(ids: list, e: np.ndarray, K, mats, codes, safe) -> list:
    """Edge records: constant-cost edges as one matrix and ``stages``, others as S^1..S^K."""
    ends = np.concatenate([[0], np.cumsum(K)])
    lo = np.minimum.reduceat(codes, ends[:-1]) if len(codes) else codes
    hi = np.maximum.reduceat(codes, ends[:-1]) if len(codes) else codes
    out = []
    tails, heads = e[:, 0].tolist(), e[:, 1].tolist()
    Kl, lol, hil, endl = K.tolist(), lo.tolist(), hi.tolist(), ends.tolist()
    cl = codes.tolist()
    for i in range(len(tails)):
        rec = {"from": ids[tails[i]], "to": ids[heads[i]], "stages": Kl[i]}
        if lol[i] == hil[i]:
            if lol[i] != safe:
                rec["stage_cost"] = mats[lol[i]]
        else:
            rec["stage_cost"] = [mats[c] for c in cl[endl[i]:endl[i + 1]]]
        out.append(rec)
    return out


def build_roadmap(world, *, method: str = "voronoi", spacing=None, nodes=None, seed: int = 0,
                  stage_length=None, lattice: str = "square", power=None, base_stage_cost=None,
                  resolution=None) -> dict:
    """A roadmap dict (file format, with ``world``) over ``world`` by ``method``.

    Parameters
    ----------
    world : World or path
        From :func:`planner.world.load_area` (a path is loaded with it).
    method : {"voronoi", "grid", "prm", "visibility"}
    spacing : float, optional
        Grid spacing in metres (default: about ``nodes`` lattice points).
    nodes : int, optional
        PRM samples / grid size aimed at (default 400).
    seed : int
        PRM seed.
    stage_length, power, base_stage_cost, resolution : optional
        The exposure formula's settings (:mod:`planner.world.exposure`); default the file's.
    lattice : {"square", "hex"}
        Grid lattice.

    Returns
    -------
    dict
        Ready for :func:`planner.roadmap_from_dict`; edges carry ``stages`` and, where some
        stage is exposed, their stage cost (one matrix, or S^1..S^K when stages differ).

    Raises
    ------
    RoadmapError
        Unknown method, bad settings, or start and goal not connected.
    """
    if method not in METHODS:
        raise RoadmapError(f"unknown method {method!r} (one of {', '.join(METHODS)})",
                           field="--method")
    if lattice not in ("square", "hex"):
        raise RoadmapError(f"unknown lattice {lattice!r} (square or hex)", field="--lattice")
    if nodes is not None and (isinstance(nodes, bool) or int(nodes) < 1):
        raise RoadmapError(f"must be a positive integer, got {nodes!r}", field="--nodes")
    if isinstance(world, (str, bytes)) or hasattr(world, "__fspath__"):
        from .areas import load_area

        world = load_area(world)
    local = LocalWorld(world)
    model = exposure_model(world, local, stage_length=stage_length, power=power,
                           base_stage_cost=base_stage_cost, resolution=resolution)
    xy, e = clean_graph(local, *_candidates(local, method, spacing, nodes, seed, lattice), method)
    K, mats, codes, safe = edge_stage_costs(model, xy[e[:, 0]], xy[e[:, 1]])
    lat, lon = local.unproject(xy)
    ids = [world.start["name"], world.goal["name"]] + list(range(1, len(xy) - 1))
    node_recs = [{"id": i, "lat": a, "lon": b} for i, a, b in zip(ids, lat.tolist(), lon.tolist())]
    out = {"name": world.name,
           "origin": {"lat": world.origin[0], "lon": world.origin[1], "alt": world.origin[2]},
           "altitude": world.altitude, "stage_length": model.stage_length,
           "stage_cost": safe_matrix(model.base).tolist()}
    out.update({k: world.settings[k] for k in _GAME_KEYS if k in world.settings})
    out.update(directed=False, start=ids[0], goal=ids[1], nodes=node_recs,
               edges=_edges_json(ids, e, K, mats, codes, safe), world=world.contract())
    return out
