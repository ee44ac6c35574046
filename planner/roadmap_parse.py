"""Parse and validate a roadmap dictionary (the JSON file model) into arrays.

:func:`parse_roadmap` returns the keyword arguments of :class:`planner.roadmap.Roadmap`. It never
builds a graph object; the checks on nodes and edges are vectorized (see
:mod:`planner.roadmap_schema` for the field-level helpers and for why no validation library).
"""

from __future__ import annotations

import difflib
import numpy as np

from .errors import RoadmapError
from .geo import geodetic_to_local
from .roadmap_schema import (EDGE_KEYS, MAX_INT, MAX_STAGES, NODE_KEYS, ORIGIN_KEYS, STOP_MODES, TOP_KEYS,
                             IdLookup, RecordTable, _type_name, check_keys, column_values, describe, fmt, freeze,
                             has_key, id_column, int_column,
                             integer, number, number_column, parse_stage_cost)

__all__ = ["parse_roadmap", "DEFAULT_STAGE_COST", "STAGE_TOLERANCE"]

DEFAULT_STAGE_COST = [[30, 30], [70, 10]]
"""The paper's stage cost S (rows defend, no-defend; columns attack, no-attack)."""

STAGE_TOLERANCE = 1e-6
"""K_e = max(1, ceil(length / stage_length - STAGE_TOLERANCE)): an edge a hair longer than a
whole number of stages (geodesy round-off) does not get an extra stage."""

ALT_RANGE = (-1e4, 1e5)
"""Accepted altitudes in metres (origin AMSL, node and default altitude above the origin)."""
MAX_OFFSET = 1e6
"""Largest |east| / |north| in metres: the local ENU frame is meaningless beyond ~1000 km."""

_REQUIRED = ("origin", "altitude", "start", "goal", "nodes", "edges")


def _records(value, field: str, path: str | None, allowed, *, nonempty: bool):
    if type(value) is RecordTable:          # the fast path: objects with known keys already
        if nonempty and not len(value):
            raise RoadmapError("must not be empty", path=path, field=field)
        return value, value.keys
    if type(value) is not list:
        raise RoadmapError(f"must be an array of objects, got {_type_name(value)}", path=path,
                           field=field)
    if nonempty and not value:
        raise RoadmapError("must not be empty", path=path, field=field)
    if not set(map(type, value)) <= {dict}:
        i = next(i for i, r in enumerate(value) if type(r) is not dict)
        raise RoadmapError(f"must be an object, got {describe(value[i])}",
                           path=path, field=f"{field}[{i}]")
    keys = set().union(*value) if value else set()
    if not keys <= set(allowed):
        i = next(i for i, r in enumerate(value) if not r.keys() <= set(allowed))
        check_keys(value[i], allowed, f"{field}[{i}]", path)
    return value, keys


def _origin(value, path):
    if type(value) is not dict:
        raise RoadmapError(f"must be an object {{lat, lon, alt}}, got {fmt(value)}", path=path,
                           field="origin")
    check_keys(value, ORIGIN_KEYS, "origin", path)
    for key in ("lat", "lon"):
        if key not in value:
            raise RoadmapError("missing", path=path, field=f"origin.{key}")
    lat = number(value["lat"], "origin.lat", path)
    lon = number(value["lon"], "origin.lon", path)
    alt = number(value.get("alt", 0.0), "origin.alt", path)
    _check_range(np.array([alt]), *ALT_RANGE, "origin.alt", path)
    _check_range(np.array([lat]), -90, 90, "origin.lat", path)
    _check_range(np.array([lon]), -180, 180, "origin.lon", path)
    return (lat, lon, alt)


def _check_range(values: np.ndarray, lo: float, hi: float, field, path, mask=None):
    bad = (values < lo) | (values > hi)
    if mask is not None:
        bad &= mask
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        where = field if isinstance(field, str) else field(i)
        raise RoadmapError(f"{fmt(float(values[i]))} outside [{_num(lo)}, {_num(hi)}]", path=path,
                           field=where)


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


def _nodes(value, origin, altitude, path):
    nodes, keys = _records(value, "nodes", path, NODE_KEYS, nonempty=True)
    n = len(nodes)
    kinds: list = []
    ids = id_column(nodes, "id", "nodes", path, kinds)
    index = IdLookup(ids, kinds[0])
    _check_int_ids(ids, index.array, path)
    if index.duplicated:
        seen: dict = {}
        for i, v in enumerate(ids):
            if v in seen:
                raise RoadmapError(f"duplicate node id {fmt(v)} (also nodes[{seen[v]}])",
                                   path=path, field=f"nodes[{i}].id")
            seen[v] = i
    cols = {k: number_column(nodes, k, "nodes", path) if k in keys else (None, np.zeros(n, bool))
            for k in ("lat", "lon", "east", "north", "alt")}
    have = {k: (np.ones(n, bool) if p is None else p) for k, (_, p) in cols.items()}
    ll = have["lat"] & have["lon"]
    en = have["east"] & have["north"]
    both = (have["lat"] | have["lon"]) & (have["east"] | have["north"])
    if both.any():
        i = int(np.flatnonzero(both)[0])
        raise RoadmapError("give either lat/lon or east/north, not both", path=path,
                           field=f"nodes[{i}]")
    bad = ~(ll | en)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        has = [k for k in ("lat", "lon", "east", "north") if k in nodes[i]]
        detail = f" (has only {has[0]!r})" if has else ""
        raise RoadmapError(f"needs lat/lon or east/north{detail}", path=path, field=f"nodes[{i}]")
    lat, lon = np.full(n, np.nan), np.full(n, np.nan)
    east, north = np.full(n, np.nan), np.full(n, np.nan)
    alt = cols["alt"][0]
    if alt is None:
        alt = np.full(n, altitude)
    elif cols["alt"][1] is not None:
        alt = np.where(cols["alt"][1], alt, altitude)
    if cols["alt"][0] is not None:
        _check_range(alt, *ALT_RANGE, lambda i: f"nodes[{i}].alt", path)
    for k in ("east", "north"):
        if cols[k][0] is not None:
            _check_range(cols[k][0], -MAX_OFFSET, MAX_OFFSET, lambda i: f"nodes[{i}].{k}", path,
                         have[k])
    if ll.any():
        lat[ll], lon[ll] = cols["lat"][0][ll], cols["lon"][0][ll]
        _check_range(lat, -90, 90, lambda i: f"nodes[{i}].lat", path, ll)
        _check_range(lon, -180, 180, lambda i: f"nodes[{i}].lon", path, ll)
        if _may_be_far(lat[ll], lon[ll], origin):    # else the Roadmap converts at first read
            _to_local(lat, lon, alt, east, north, ll, origin)
        far = ll & (np.maximum(np.abs(east), np.abs(north)) > MAX_OFFSET)   # NaN: not far
        if far.any():
            i = int(np.flatnonzero(far)[0])
            raise RoadmapError(f"too far from the origin ({np.hypot(east[i], north[i]) / 1e3:.0f} "
                               f"km in its east/north frame; at most {MAX_OFFSET / 1e3:.0f} km "
                               f"each way)", path=path, field=f"nodes[{i}]")
    if en.any():
        east[en], north[en] = cols["east"][0][en], cols["north"][0][en]
        lat[en] = lon[en] = np.nan       # Roadmap converts them at the first read of lat/lon
    return tuple(ids), index, dict(lat=lat, lon=lon, alt=alt, east=east, north=north,
                                   up=alt.copy(), latlon_given=ll)


def _to_local(lat, lon, alt, east, north, ll, origin) -> None:
    """east/north of the nodes ``ll`` given in lat/lon, in place (pymap3d)."""
    east[ll], north[ll] = geodetic_to_local(lat[ll], lon[ll], alt[ll], origin)


def _may_be_far(lat, lon, origin) -> bool:
    """Whether a node could lie more than MAX_OFFSET from the origin in either ENU axis: the
    haversine distance bounds both (|east|, |north| <= the chord <= the arc, up to the
    ellipsoid's 0.5 %), so only a node within 5 % of the limit needs the exact conversion."""
    la0, lo0 = np.radians(origin[0]), np.radians(origin[1])
    la, lo = np.radians(lat), np.radians(lon)
    h = np.sin((la - la0) / 2) ** 2 + np.cos(la0) * np.cos(la) * np.sin((lo - lo0) / 2) ** 2
    arc = 2 * 6371008.8 * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))
    return bool((arc > 0.95 * MAX_OFFSET).any())


def _check_int_ids(ids: list, arr: np.ndarray | None, path) -> None:
    """Integer node ids must lie in [-MAX_INT, MAX_INT] (vectorized: ``arr`` is the ids as
    int64 when every id is an int, :attr:`IdLookup.array`)."""
    if arr is None:
        types = set(map(type, ids))
        if int not in types:
            return
        try:
            arr = np.array([v for v in ids if type(v) is int], dtype=np.int64)
        except OverflowError:
            arr = None
    if arr is not None and -MAX_INT <= arr.min() and arr.max() <= MAX_INT:
        return
    i = next((i for i, v in enumerate(ids) if type(v) is int and not -MAX_INT <= v <= MAX_INT),
             None)
    if i is not None:
        raise RoadmapError(f"integer id {fmt(ids[i])} outside [-{MAX_INT}, {MAX_INT}]",
                           path=path, field=f"nodes[{i}].id")


def _node_ref(data, key, index, path):
    v = data[key]
    if type(v) not in (str, int):
        raise RoadmapError(f"must be a node id (string or integer), got {describe(v)}",
                           path=path, field=key)
    i = index.position(v)
    if i is None:
        raise RoadmapError(f"unknown node {fmt(v)}", path=path, field=key)
    return i


def _edge_specs(edges, keys, top, path):
    """Distinct stage-cost specs (deduplicated by value, in order of first use by the edges;
    just the roadmap's spec when there are no edges) and each edge's index into them."""
    specs = [top]
    canon = {(top.shape, top.tobytes()): 0}
    cost_index = np.zeros(len(edges), dtype=np.int64)
    if "stage_cost" in keys:
        vals = column_values(edges, "stage_cost")
        by_value: dict = {}
        for i in [i for i, v in enumerate(vals) if v is not None or has_key(edges, i, "stage_cost")]:
            v = vals[i]
            field = f"edges[{i}].stage_cost"
            if v is None:
                raise RoadmapError("must not be null (leave the key out instead)", path=path,
                                   field=field)
            try:   # a cache key only (1 and 1.0 parse apart, then dedupe by value below)
                key = repr(v) if type(v) is list else freeze(v)
            except RecursionError:
                raise RoadmapError("nested too deeply", path=path, field=field) from None
            j = by_value.get(key)
            if j is None:
                arr = parse_stage_cost(v, field, path)
                j = canon.setdefault((arr.shape, arr.tobytes()), len(specs))
                if j == len(specs):
                    specs.append(arr)
                by_value[key] = j
            cost_index[i] = j
        # canonical order: by first use in edge order (unused specs dropped), so that the
        # order does not depend on which spec the file put at the top level
        first = np.full(len(specs), len(edges), dtype=np.int64)
        np.minimum.at(first, cost_index, np.arange(len(edges)))
        used = np.flatnonzero(first < len(edges))
        order = used[np.argsort(first[used])]
        remap = np.empty(len(specs), dtype=np.int64)
        remap[order] = np.arange(len(order))
        specs = [specs[j] for j in order]
        cost_index = remap[cost_index]
    return tuple(specs), cost_index


def _edges(value, ids, index, geo, directed, top, stage_length, path):
    edges, keys = _records(value, "edges", path, EDGE_KEYS, nonempty=False)
    m, n = len(edges), len(ids)
    ends = []
    for end in ("from", "to"):
        kinds: list = []
        vals = id_column(edges, end, "edges", path, kinds) if edges else []
        idx = index.lookup(vals, kinds[0] if kinds else None)
        if (idx < 0).any():
            i = int(np.flatnonzero(idx < 0)[0])
            raise RoadmapError(f"unknown node {fmt(vals[i])}", path=path, field=f"edges[{i}].{end}")
        ends.append(idx)
    tail, head = ends
    loops = tail == head
    if loops.any():
        i = int(np.flatnonzero(loops)[0])
        raise RoadmapError(f"self-loop at node {fmt(ids[tail[i]])}", path=path, field=f"edges[{i}]")
    key = (tail * n + head) if directed else (np.minimum(tail, head) * n + np.maximum(tail, head))
    srt = np.sort(key)
    if (srt[1:] == srt[:-1]).any():
        order = np.argsort(key, kind="stable")
        dup = key[order[1:]] == key[order[:-1]]
        later = order[1:][dup]
        k = int(np.argmin(later))
        i, j = int(order[:-1][dup][k]), int(later[k])
        same = "same edge" if (tail[i], head[i]) == (tail[j], head[j]) else \
            "reverse of it; the roadmap is undirected"
        raise RoadmapError(f"duplicate of edges[{i}] ({same}: {fmt(ids[tail[j]])} - "
                           f"{fmt(ids[head[j]])})", path=path, field=f"edges[{j}]")
    d = [geo[c][head] - geo[c][tail] for c in ("east", "north", "up")]
    length = np.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
    specs, cost_index = _edge_specs(edges, keys, top, path)
    spec_k = np.array([a.shape[0] if a.ndim == 3 else 0 for a in specs], dtype=np.int64)
    tv_k = spec_k[cost_index]
    if "stages" in keys:
        stages, present = int_column(edges, "stages", "edges", path, maximum=MAX_STAGES)
        given = np.ones(m, bool) if present is None else present
    else:
        stages, given = np.zeros(m, np.int64), np.zeros(m, bool)
    clash = given & (tv_k > 0) & (stages != tv_k)
    if clash.any():
        i = int(np.flatnonzero(clash)[0])
        raise RoadmapError(f"{stages[i]} does not match the {tv_k[i]} matrices of its "
                           f"time-varying stage_cost", path=path, field=f"edges[{i}].stages")
    use_tv = ~given & (tv_k > 0)
    stages[use_tv] = tv_k[use_tv]
    by_len = ~given & (tv_k == 0)
    if by_len.any():
        i = int(np.flatnonzero(by_len)[0])
        if stage_length is None:
            raise RoadmapError("missing, and the roadmap has no stage_length to derive it",
                               path=path, field=f"edges[{i}].stages")
        k = np.maximum(1.0, np.ceil(length[by_len] / stage_length - STAGE_TOLERANCE))
        if (k > MAX_STAGES).any():
            i = int(np.flatnonzero(by_len)[int(np.argmax(k > MAX_STAGES))])
            raise RoadmapError(f"{length[i]:.6g} m at stage_length {stage_length:g} gives more "
                               f"than {MAX_STAGES} stages", path=path, field=f"edges[{i}]")
        stages[by_len] = k.astype(np.int64)
    return dict(tail=tail, head=head, stages=stages, length=length, cost_index=cost_index,
                stage_costs=specs)


def parse_roadmap(data, path: str | None = None, *, default_name: str = "roadmap") -> dict:
    """Validate a roadmap dictionary and return the fields of a Roadmap.

    Parameters
    ----------
    data : dict
        The parsed JSON object (see ``planner.roadmap`` for the format).
    path : str, optional
        File name used in error messages.
    default_name : str
        Name used when ``data`` has no ``name``.

    Returns
    -------
    dict
        Keyword arguments of :class:`planner.roadmap.Roadmap` (arrays not yet read-only).

    Raises
    ------
    RoadmapError
        One line naming the file, the field and the problem.
    """
    if type(data) is not dict:
        raise RoadmapError(f"top level must be a JSON object, got {_type_name(data)}", path=path)
    check_keys(data, TOP_KEYS, None, path)
    for key in _REQUIRED:
        if key not in data:
            raise RoadmapError("missing required key", path=path, field=key)
    name = data.get("name", default_name)
    if type(name) is not str:
        raise RoadmapError(f"must be a string, got {fmt(name)}", path=path, field="name")
    origin = _origin(data["origin"], path)
    altitude = number(data["altitude"], "altitude", path)
    _check_range(np.array([altitude]), *ALT_RANGE, "altitude", path)
    stage_length = None
    if "stage_length" in data:
        stage_length = number(data["stage_length"], "stage_length", path, positive=True)
    detections = integer(data.get("detections", 1), "detections", path, maximum=MAX_STAGES)
    attack_budget = integer(data.get("attack_budget", 1), "attack_budget", path)
    stop = data.get("stop", "zero")
    if stop not in STOP_MODES or type(stop) is not str:
        hint = difflib.get_close_matches(str(stop), STOP_MODES, n=1, cutoff=0.6)
        tip = f" (did you mean {hint[0]!r}?)" if hint else ""
        raise RoadmapError(f"must be 'zero' or 'mobility', got {fmt(stop)}{tip}", path=path,
                           field="stop")
    directed = data.get("directed", False)
    if type(directed) is not bool:
        raise RoadmapError(f"must be true or false, got {fmt(directed)}", path=path,
                           field="directed")
    top = parse_stage_cost(data.get("stage_cost", DEFAULT_STAGE_COST), "stage_cost", path)
    ids, index, geo = _nodes(data["nodes"], origin, altitude, path)
    if stage_length is not None:          # edge lengths give stages: the metres are needed now
        ll = geo["latlon_given"]
        _to_local(geo["lat"], geo["lon"], geo["alt"], geo["east"], geo["north"], ll, origin)
    start = _node_ref(data, "start", index, path)
    goal = _node_ref(data, "goal", index, path)
    if start == goal:
        raise RoadmapError(f"same node as start ({fmt(ids[start])})", path=path, field="goal")
    fields = _edges(data["edges"], ids, index, geo, directed, top, stage_length, path)
    world = None
    if "world" in data:                    # lazily: plain roadmaps never import shapely
        from .world.schema import parse_world

        world = parse_world(data["world"], path, altitude=altitude)
    return dict(name=name, origin=origin, altitude=altitude, stage_length=stage_length,
                node_ids=ids, **geo, **fields, detections=detections,
                attack_budget=attack_budget, stop=stop, directed=directed, start=start,
                goal=goal, source_path=path, world=world)
