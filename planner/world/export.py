"""A roadmap (and its secure mixed route) as GeoJSON or KML, for QGroundControl / Google Earth / GIS.

Features: the world (area Polygon, no-fly Polygons and circles as Points with ``radius_m``,
threat Points with ``radius_m``/``strength``, rally Points), the nodes (Points, ``role``
start/goal/node, ``id``) and the edges (LineStrings with ``from``, ``to``, ``stages``,
``length_m`` and their own ``stage_cost`` where it differs from the roadmap's). The collection's
``properties`` (KML: the Document's ExtendedData) carry the roadmap settings, so
:func:`planner.world.network.import_network` reads the file back into the same roadmap.

With a solved route each edge also gets ``p_use`` (P(edge on the flown path)), ``p_attack``
(the attacker's marginal), ``w_e`` and ``m_e``, styled (GeoJSON: Mapbox simplestyle
``stroke``/``stroke-width``/``stroke-opacity``; KML: one Style per look): red where attacked
with positive probability, blue where used, grey otherwise; width ``1 + 6 max(p_use,
p_attack)`` pixels, opacity ``0.35 + 0.65 max(p_use, p_attack)``.
"""

from __future__ import annotations

import json
import os

import numpy as np

from ..errors import RoadmapError

__all__ = ["geojson_dict", "export_geojson", "export_kml", "edge_style", "write_atomic"]

_RED, _BLUE, _GREY = "#d62728", "#1f77b4", "#9e9e9e"
_ICON = "https://maps.google.com/mapfiles/kml/shapes/placemark_circle.png"   # Google Earth's own


def write_atomic(path: str, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (nothing on error)."""
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as err:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise RoadmapError(f"cannot write file: {err.strerror or err}", path=path) from None


def edge_style(p_use: float, p_attack: float) -> dict:
    """Simplestyle stroke of an edge from its P(use) and P(attack) (module docstring)."""
    w = max(p_use, p_attack)
    color = _RED if p_attack > 1e-9 else (_BLUE if p_use > 1e-9 else _GREY)
    return {"stroke": color, "stroke-width": round(1 + 6 * w, 2),
            "stroke-opacity": round(0.35 + 0.65 * w, 2)}


def _plain(x):
    return x.item() if isinstance(x, np.generic) else x


def _spec(a: np.ndarray):
    a = np.asarray(a)
    return a.astype(np.int64).tolist() if np.all(a == np.round(a)) else a.tolist()


def _settings(rm, route) -> dict:
    counts = np.bincount(rm.cost_index, minlength=len(rm.stage_costs))
    out = {"name": rm.name, "origin": {"lat": rm.origin[0], "lon": rm.origin[1],
                                       "alt": rm.origin[2]},
           "altitude": rm.altitude, "stage_cost": _spec(rm.stage_costs[int(np.argmax(counts))]),
           "detections": rm.detections, "attack_budget": rm.attack_budget, "stop": rm.stop,
           "directed": rm.directed}
    if rm.stage_length is not None:
        out["stage_length"] = rm.stage_length
    if route is not None:
        out["value"] = float(route.value)
    return out


def _world_features(world: dict | None) -> list:
    if not world:
        return []
    out = []
    if world.get("area"):
        ring = [[lo, la] for la, lo in world["area"]]
        out.append(("polygon", ring + ring[:1], {"name": "area", "role": "area",
                                                  "stroke": "#000000", "fill-opacity": 0.0}))
    for z in world["no_fly"]:
        style = {"stroke": "#7f7f7f", "fill": "#7f7f7f", "fill-opacity": 0.4}
        if "polygon" in z:
            ring = [[lo, la] for la, lo in z["polygon"]]
            out.append(("polygon", ring + ring[:1], {"name": z["name"], "role": "no-fly", **style}))
        else:
            c = z["circle"]
            out.append(("point", [c["lon"], c["lat"]], {"name": z["name"], "role": "no-fly",
                                                        "radius_m": c["radius_m"],
                                                        "marker-color": "#7f7f7f"}))
    for t in world["threats"]:
        props = {k: v for k, v in t.items() if k not in ("lat", "lon")}
        out.append(("point", [t["lon"], t["lat"]], {**props, "role": "threat",
                                                    "marker-color": _RED,
                                                    "marker-symbol": "danger"}))
    for r in world["rally"]:
        out.append(("point", [r["lon"], r["lat"]], {"role": "rally", "alt": r["alt"],
                                                    "marker-color": "#2ca02c"}))
    return out


def _features(rm, route) -> list:
    """(kind, coordinates, properties) of everything exported (GeoJSON coordinate order)."""
    out = _world_features(getattr(rm, "world", None))
    ids = [_plain(i) for i in rm.node_ids]
    lat, lon, alt = rm.lat.tolist(), rm.lon.tolist(), rm.alt.tolist()
    for i, nid in enumerate(ids):
        role = "start" if i == rm.start else "goal" if i == rm.goal else "node"
        props = {"id": nid, "name": str(nid), "role": role}
        if alt[i] != rm.altitude:
            props["alt"] = alt[i]
        if role != "node":
            props["marker-color"] = "#2ca02c" if role == "start" else "#9467bd"
        out.append(("point", [lon[i], lat[i]], props))
    counts = np.bincount(rm.cost_index, minlength=len(rm.stage_costs))
    top = int(np.argmax(counts))
    specs = [_spec(s) for s in rm.stage_costs]
    use = att = None
    if route is not None:
        use = np.asarray(route.meta.edge_usage, float).tolist()
        att = np.asarray(route.meta.attack_marginals, float).tolist()
        w, m = route.costs.attacked.tolist(), route.costs.nominal.tolist()
    for e, (t, h) in enumerate(zip(rm.tail.tolist(), rm.head.tolist())):
        props = {"from": ids[t], "to": ids[h], "stages": int(rm.stages[e]),
                 "length_m": round(float(rm.length[e]), 3)}
        if rm.cost_index[e] != top:
            props["stage_cost"] = specs[int(rm.cost_index[e])]
        if route is not None:
            props.update(p_use=use[e], p_attack=att[e], w_e=w[e], m_e=m[e],
                         **edge_style(use[e], att[e]))
        out.append(("line", [[lon[t], lat[t]], [lon[h], lat[h]]], props))
    return out


def _as_roadmap(roadmap):
    if isinstance(roadmap, dict):
        from ..roadmap import roadmap_from_dict

        return roadmap_from_dict(roadmap)
    return roadmap


def geojson_dict(roadmap, *, route=None) -> dict:
    """The GeoJSON FeatureCollection of ``roadmap`` (a Roadmap or a roadmap dict)."""
    rm = _as_roadmap(roadmap)
    gtype = {"point": "Point", "line": "LineString", "polygon": "Polygon"}
    feats = []
    for kind, coords, props in _features(rm, route):
        geom = {"type": gtype[kind], "coordinates": [coords] if kind == "polygon" else coords}
        feats.append({"type": "Feature", "properties": props, "geometry": geom})
    return {"type": "FeatureCollection", "properties": _settings(rm, route), "features": feats}


def export_geojson(roadmap, path, *, route=None) -> None:
    """Write ``roadmap`` (with ``route``'s P(use)/P(attack) when given) as GeoJSON.

    Written through a temporary file: nothing is left behind on error.
    """
    text = json.dumps(geojson_dict(roadmap, route=route), allow_nan=False)
    write_atomic(os.fspath(path), text.replace('{"type": "Feature",', '\n{"type": "Feature",')
                 + "\n")


def _kml_color(hex_rgb: str, opacity: float) -> str:
    r, g, b = hex_rgb[1:3], hex_rgb[3:5], hex_rgb[5:7]
    return f"{int(round(opacity * 255)):02x}{b}{g}{r}"


def _kml_style(props: dict, kind: str, cache: dict):
    from fastkml import styles

    if kind == "line":
        key = ("l", props.get("stroke", _GREY), props.get("stroke-width", 1.5),
               props.get("stroke-opacity", 1.0))
        make = lambda sid: styles.Style(id=sid, styles=[styles.LineStyle(  # noqa: E731
            color=_kml_color(key[1], key[3]), width=key[2])])
    elif kind == "polygon":
        key = ("p", props.get("stroke", "#000000"), props.get("fill", "#000000"),
               props.get("fill-opacity", 0.0))
        make = lambda sid: styles.Style(id=sid, styles=[  # noqa: E731
            styles.LineStyle(color=_kml_color(key[1], 1.0), width=2.0),
            styles.PolyStyle(color=_kml_color(key[2], key[3]))])
    else:
        key = ("m", props.get("marker-color", "#1f77b4"))
        make = lambda sid: styles.Style(id=sid, styles=[  # noqa: E731
            styles.IconStyle(color=_kml_color(key[1], 1.0), scale=0.8,
                             icon=styles.Icon(href=_ICON))])
    if key not in cache:
        cache[key] = make(f"s{len(cache)}")
    return styles.StyleUrl(url=f"#{cache[key].id}")


_STYLE_KEYS = ("stroke", "stroke-width", "stroke-opacity", "fill", "fill-opacity",
               "marker-color", "marker-symbol")


def _ext(props: dict):
    from fastkml import data

    return data.ExtendedData(elements=[data.Data(name=k, value=json.dumps(v))
                                       for k, v in props.items()
                                       if k not in _STYLE_KEYS and k != "name"])


def export_kml(roadmap, path, *, route=None) -> None:
    """Write ``roadmap`` (with ``route``'s P(use)/P(attack) when given) as KML (fastkml).

    Values in ExtendedData are JSON (``"S"``, ``3``, ``[[30, 30], [70, 10]]``); edges are
    styled as in GeoJSON with one KML Style per distinct look.
    """
    import pygeoif
    from fastkml import containers, features, kml

    rm = _as_roadmap(roadmap)
    cache: dict = {}
    pms = []
    alt = rm.altitude
    for kind, coords, props in _features(rm, route):
        if kind == "point":
            geom = pygeoif.Point(coords[0], coords[1])
        elif kind == "line":
            geom = pygeoif.LineString([(x, y, alt) for x, y in coords])
        else:
            geom = pygeoif.Polygon([tuple(c) for c in coords])
        name = str(props.get("name", f"{props.get('from')}-{props.get('to')}"))
        pms.append(features.Placemark(name=name, geometry=geom, extended_data=_ext(props),
                                      style_url=_kml_style(props, kind, cache)))
    doc = containers.Document(name=rm.name, styles=list(cache.values()), features=pms,
                              extended_data=_ext(_settings(rm, route)))
    text = kml.KML(features=[doc]).to_string(prettyprint=True)
    write_atomic(os.fspath(path), '<?xml version="1.0" encoding="UTF-8"?>\n' + text)
