"""Roadmap files: the model, loading/saving, validation and geometry of a secure-route roadmap.

A roadmap is the graph G = (V, E) of the paper (Section II) on which every edge e is an
edge-game of K_e stages with stage costs S^1..S^{K_e}. The JSON file format::

    {"name": "simple", "origin": {"lat": -35.36, "lon": 149.16, "alt": 584},
     "altitude": 50, "stage_length": 100, "stage_cost": [[30, 30], [70, 10]],
     "detections": 1, "attack_budget": 1, "stop": "zero", "directed": false,
     "start": "S", "goal": "T",
     "nodes": [{"id": "S", "lat": ..., "lon": ...}, {"id": 1, "east": 120, "north": 80, "alt": 60}],
     "edges": [{"from": "S", "to": 1, "stages": 3}, {"from": 1, "to": "T", "stage_cost": [...]}]}

``stage_cost`` is an m x n matrix (rows defend..., no-defend; columns attack..., no-attack) or a
list of K matrices (time-varying S^1..S^K); absent means :data:`DEFAULT_STAGE_COST`. An edge's
``stages`` defaults to K = len(list) for a time-varying S, else
``max(1, ceil(length / stage_length))``. Validation errors are :class:`RoadmapError` with a
one-line ``file: field: problem`` message (see :mod:`planner.roadmap_parse`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .errors import RoadmapError
from .geo import local_to_geodetic
from .roadmap_geo import Completed, fill_geodetic, fill_local
from .roadmap_parse import DEFAULT_STAGE_COST, STAGE_TOLERANCE, parse_roadmap
from .roadmap_schema import fmt, no_gc

__all__ = ["Roadmap", "load_roadmap", "roadmap_from_dict", "save_roadmap", "DEFAULT_STAGE_COST"]

_ARRAYS = ("alt", "up", "tail", "head", "stages", "cost_index", "latlon_given")  # + Completed


@dataclass(frozen=True, eq=False)
class Roadmap:
    """A validated roadmap (use :func:`load_roadmap` / :func:`roadmap_from_dict` to make one).

    Node arrays have shape (N,) in file order; edge arrays shape (E,) in file order. ``alt`` and
    ``up`` are metres above the origin; ``east``/``north`` the local ENU frame at ``origin``.
    ``stage_costs`` holds each distinct stage-cost spec once ((m, n) or (K, m, n) arrays) and
    ``cost_index[e]`` points into it. ``latlon_given`` (optional) marks nodes the file gave as
    lat/lon, so that :meth:`to_dict` writes them back the way they came. The arrays are made
    read-only on construction.
    """

    name: str
    origin: tuple[float, float, float]
    altitude: float
    stage_length: float | None
    node_ids: tuple
    lat: np.ndarray = Completed(fill_geodetic)
    lon: np.ndarray = Completed(fill_geodetic)
    alt: np.ndarray
    east: np.ndarray = Completed(fill_local)
    north: np.ndarray = Completed(fill_local)
    up: np.ndarray
    tail: np.ndarray
    head: np.ndarray
    stages: np.ndarray
    length: np.ndarray = Completed(fill_local)
    cost_index: np.ndarray
    stage_costs: tuple[np.ndarray, ...]
    detections: int
    attack_budget: int
    stop: str
    directed: bool
    start: int
    goal: int
    source_path: str | None = None
    latlon_given: np.ndarray | None = None
    world: dict | None = None
    """Area, no-fly zones, threats and rally points (see :mod:`planner.world.schema`), or None."""

    def __post_init__(self):
        for name in _ARRAYS:
            a = getattr(self, name)
            if isinstance(a, np.ndarray) and a.flags.writeable:
                a.flags.writeable = False
        for a in self.stage_costs:
            if isinstance(a, np.ndarray) and a.flags.writeable:
                a.flags.writeable = False

    def __repr__(self) -> str:
        return (f"Roadmap(name={self.name!r}, n_nodes={self.n_nodes}, n_edges={self.n_edges}, "
                f"directed={self.directed}, start={fmt(self.node_ids[self.start])}, "
                f"goal={fmt(self.node_ids[self.goal])}, stage_costs={len(self.stage_costs)})")

    @property
    def n_nodes(self) -> int:
        """Number of nodes N."""
        return len(self.node_ids)

    @property
    def n_edges(self) -> int:
        """Number of edges E."""
        return int(self.tail.shape[0])

    @cached_property
    def _index(self) -> dict:
        return dict(zip(self.node_ids, range(self.n_nodes)))

    @cached_property
    def _edge_lookup(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_nodes
        t, h = self.tail, self.head
        key = t * n + h if self.directed else np.minimum(t, h) * n + np.maximum(t, h)
        order = np.argsort(key, kind="stable")
        return key[order], order

    def node_index(self, node_id) -> int:
        """Index of the node with id ``node_id``; RoadmapError if there is none."""
        try:
            return self._index[node_id]
        except (KeyError, TypeError):
            raise RoadmapError(f"unknown node {fmt(node_id)}", path=self.source_path) from None

    def edge_index(self, u, v) -> int:
        """Index of the edge between node ids ``u`` and ``v`` (undirected: either order).

        Raises
        ------
        RoadmapError
            If either node is unknown or there is no such edge.
        """
        i, j = self.node_index(u), self.node_index(v)
        n = self.n_nodes
        key = i * n + j if self.directed else min(i, j) * n + max(i, j)
        keys, order = self._edge_lookup
        pos = int(np.searchsorted(keys, key))
        if pos == len(keys) or keys[pos] != key:
            arrow = "->" if self.directed else "-"
            raise RoadmapError(f"no edge {fmt(u)} {arrow} {fmt(v)}", path=self.source_path)
        return int(order[pos])

    def edge_nodes(self, e: int) -> tuple:
        """The node ids ``(from, to)`` of edge ``e`` as written in the file."""
        e = self._check_edge(e)
        return self.node_ids[self.tail[e]], self.node_ids[self.head[e]]

    def _check_edge(self, e) -> int:
        if isinstance(e, (bool, np.bool_)) or not isinstance(e, (int, np.integer)) \
                or not 0 <= e < self.n_edges:
            raise RoadmapError(f"edge {fmt(e)} out of range (the roadmap has {self.n_edges} "
                               f"edges)", path=self.source_path)
        return int(e)

    def stage_waypoints(self, edge: int, *, reverse: bool = False):
        """The K_e + 1 stage boundaries of ``edge``: the points where stages begin and end.

        Points are equally spaced on the straight segment in the local (east, north, alt) frame
        and converted back to WGS84 with pymap3d (:func:`planner.geo.local_to_geodetic`); the
        first and last points are exactly the nodes' own coordinates.

        Parameters
        ----------
        edge : int
            Edge index.
        reverse : bool
            Fly the edge from its ``to`` node to its ``from`` node (undirected roadmaps only).

        Returns
        -------
        lat, lon, alt : ndarray, shape (K_e + 1,)
            Degrees, degrees, metres above the origin; point 0 is the start of the flown
            direction, point k the end of stage k.

        Raises
        ------
        RoadmapError
            Edge out of range, or ``reverse`` on a directed roadmap.
        """
        e = self._check_edge(edge)
        a, b = int(self.tail[e]), int(self.head[e])
        if reverse:
            if self.directed:
                raise RoadmapError(f"edge {e} ({fmt(self.node_ids[a])} -> "
                                   f"{fmt(self.node_ids[b])}) is directed and cannot be flown "
                                   f"reversed", path=self.source_path)
            a, b = b, a
        t = np.linspace(0.0, 1.0, int(self.stages[e]) + 1)
        east = self.east[a] + t * (self.east[b] - self.east[a])
        north = self.north[a] + t * (self.north[b] - self.north[a])
        alt = self.alt[a] + t * (self.alt[b] - self.alt[a])
        lat, lon = local_to_geodetic(east, north, alt, self.origin)
        for k, node in ((0, a), (-1, b)):
            lat[k], lon[k], alt[k] = self.lat[node], self.lon[node], self.alt[node]
        return lat, lon, alt

    def to_dict(self) -> dict:
        """The roadmap in the JSON file format (``roadmap_from_dict`` inverts it exactly).

        Nodes are written the way they came (lat/lon or east/north; ``alt`` only where it differs
        from ``altitude``); the most used stage-cost spec becomes the roadmap's ``stage_cost``
        and the others are written on their edges; ``stages`` is written only where it does not
        follow from ``stage_length`` or a time-varying spec.
        """
        with no_gc():
            return self._to_dict()

    def _to_dict(self) -> dict:
        ids = [i.item() if isinstance(i, np.generic) else i for i in self.node_ids]
        given = (np.ones(self.n_nodes, bool) if self.latlon_given is None
                 else np.asarray(self.latlon_given, bool))
        a_vals, b_vals = (np.where(given, self.lat, self.east).tolist(),
                          np.where(given, self.lon, self.north).tolist())
        keys = [("lat", "lon") if g else ("east", "north") for g in given.tolist()] \
            if not given.all() else None
        own_alt = self.alt != self.altitude
        if keys is None and not own_alt.any():
            nodes = [{"id": i, "lat": x, "lon": y} for i, x, y in zip(ids, a_vals, b_vals)]
        else:
            keys = keys or [("lat", "lon")] * self.n_nodes
            alts = self.alt.tolist()
            nodes = [{"id": i, k[0]: x, k[1]: y} for i, k, x, y in zip(ids, keys, a_vals, b_vals)]
            for i in np.flatnonzero(own_alt).tolist():
                nodes[i]["alt"] = alts[i]
        counts = np.bincount(self.cost_index, minlength=len(self.stage_costs))
        top = int(np.argmax(counts)) if len(counts) else 0
        implied = self._implied_stages()
        write_k = self.stages != implied
        tails = [ids[t] for t in self.tail.tolist()]
        heads = [ids[h] for h in self.head.tolist()]
        edges = [{"from": f, "to": t} for f, t in zip(tails, heads)]
        stages = self.stages.tolist()
        for i in np.flatnonzero(write_k).tolist():
            edges[i]["stages"] = stages[i]
        specs = [_plain(s) for s in self.stage_costs]
        for i in np.flatnonzero(self.cost_index != top).tolist():
            edges[i]["stage_cost"] = specs[int(self.cost_index[i])]
        out = {"name": self.name,
               "origin": {"lat": self.origin[0], "lon": self.origin[1], "alt": self.origin[2]},
               "altitude": self.altitude}
        if self.stage_length is not None:
            out["stage_length"] = self.stage_length
        out.update(stage_cost=specs[top], detections=self.detections,
                   attack_budget=self.attack_budget, stop=self.stop, directed=self.directed,
                   start=ids[self.start], goal=ids[self.goal], nodes=nodes, edges=edges)
        if self.world is not None:
            out["world"] = self.world
        return out

    def _implied_stages(self) -> np.ndarray:
        """K_e each edge would get without an explicit ``stages`` (0 where none follows)."""
        spec_k = np.array([s.shape[0] if s.ndim == 3 else 0 for s in self.stage_costs],
                          dtype=np.int64)
        tv = spec_k[self.cost_index] if self.n_edges else np.zeros(0, np.int64)
        if self.stage_length is None:
            return tv
        by_len = np.maximum(1.0, np.ceil(self.length / self.stage_length - STAGE_TOLERANCE))
        return np.where(tv > 0, tv, by_len.astype(np.int64))

    def to_networkx(self):
        """A networkx Graph (DiGraph if directed) keyed by the original node ids.

        Node attributes: index, lat, lon, alt, east, north. Edge attributes: index, stages,
        length, cost_index. Built on demand (networkx is imported lazily).
        """
        import networkx as nx

        g = nx.DiGraph() if self.directed else nx.Graph()
        g.graph.update(name=self.name, start=self.node_ids[self.start],
                       goal=self.node_ids[self.goal])
        cols = [self.lat.tolist(), self.lon.tolist(), self.alt.tolist(), self.east.tolist(),
                self.north.tolist()]
        g.add_nodes_from((nid, {"index": i, "lat": la, "lon": lo, "alt": al, "east": ea,
                                "north": no})
                         for i, (nid, la, lo, al, ea, no) in enumerate(zip(self.node_ids, *cols)))
        ids = self.node_ids
        g.add_edges_from((ids[t], ids[h], {"index": e, "stages": k, "length": ln, "cost_index": c})
                         for e, (t, h, k, ln, c) in enumerate(zip(
                             self.tail.tolist(), self.head.tolist(), self.stages.tolist(),
                             self.length.tolist(), self.cost_index.tolist())))
        return g


def _plain(spec: np.ndarray) -> list:
    """Nested lists of a stage-cost spec, integral entries written as integers."""
    if np.all(spec == np.round(spec)) and np.all(np.abs(spec) < 2.0**53):
        return spec.astype(np.int64).tolist()
    return spec.tolist()


def roadmap_from_dict(data: dict, *, path: str | None = None) -> Roadmap:
    """Validate a roadmap dictionary (the JSON file model) and build a :class:`Roadmap`.

    Parameters
    ----------
    data : dict
        Roadmap in the file format (see the module docstring).
    path : str, optional
        File name used in error messages and stored as ``source_path``.

    Returns
    -------
    Roadmap
        The graph G of the paper's Section II with K_e and S^k for every edge-game.

    Raises
    ------
    RoadmapError
        One line naming the file, the field and the problem.

    References
    ----------
    Banik & Bopardikar, "Secure Route Planning Using Dynamic Games with Stopping States",
    Section II (graph G, edge-games with stages K_e and stage costs S^k).
    """
    default = Path(path).stem if path else "roadmap"
    with no_gc():
        return Roadmap(**parse_roadmap(data, path, default_name=default))


from .roadmap_io import load_roadmap, save_roadmap  # noqa: E402  (they build Roadmaps)
