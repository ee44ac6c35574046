"""KML (Google Earth, most GIS tools) read with fastkml into :class:`~planner.world.features.Feature`.

Every Placemark with a Point, LineString, LinearRing or Polygon (also inside a MultiGeometry,
in any Folder) is a feature. Its role comes from the ExtendedData ``role`` value, else from a
role word in its name, else in its description (``"No-fly tower"``, ``"role: threat"``,
``"Jammer 2"``, ``"Home"``). ExtendedData values are read as JSON where they parse (``300``,
``[[30, 30], [70, 10]]``), else as text; the Document's ExtendedData carries the roadmap settings
as the GeoJSON collection's ``properties`` do. Placemarks without geometry are skipped; a file
with none left is refused.
"""

from __future__ import annotations

import json
import logging
import os
import re

from ..errors import RoadmapError
from .features import Feature, label, role_of

__all__ = ["read_kml"]

_WORD = re.compile(r"[A-Za-z][A-Za-z_-]*")


def _value(text):
    if text is None:
        return None
    try:
        return json.loads(text)
    except (ValueError, TypeError):
        return text.strip()


def _extended(obj) -> dict:
    ext = getattr(obj, "extended_data", None)
    out: dict = {}
    for el in (ext.elements if ext is not None else []):
        if getattr(el, "name", None) is not None and hasattr(el, "value"):
            out[el.name] = _value(el.value)
        for sd in getattr(el, "data", None) or []:          # SchemaData / SimpleData
            if getattr(sd, "name", None) is not None:
                out[sd.name] = _value(sd.value)
    return out


def _role_from_text(*texts) -> str | None:
    for text in texts:
        if not text:
            continue
        words = [w.lower() for w in _WORD.findall(str(text))]
        joined = [a + "-" + b for a, b in zip(words, words[1:])]     # "no fly" -> "no-fly"
        for w in joined + words:
            r = role_of(w, "", None, strict=False)
            if r is not None:
                return r
    return None


def _position(c, where: str, path: str) -> tuple:
    lon, lat = float(c[0]), float(c[1])
    if not -90.0 <= lat <= 90.0:
        raise RoadmapError(f"latitude {lat:g} outside [-90, 90] (KML coordinates are "
                           f"lon,lat[,alt])", path=path, field=f"{where}: coordinates")
    if not -180.0 <= lon <= 180.0:
        raise RoadmapError(f"longitude {lon:g} outside [-180, 180]", path=path,
                           field=f"{where}: coordinates")
    return (lat, lon, float(c[2]) if len(c) > 2 else None)


def _geometries(g):
    """Flatten a pygeoif geometry into its Points, LineStrings and Polygons."""
    if g is None:
        return
    if type(g).__name__.startswith(("Multi", "GeometryCollection")):
        for part in g.geoms:
            yield from _geometries(part)
    else:
        yield g


def _features_of(pm, index: int, path: str) -> list[Feature]:
    name = pm.name
    where = label("Placemark", index, name)
    props = _extended(pm)
    role = role_of(props["role"], where, path) if "role" in props else \
        _role_from_text(name, pm.description)
    out = []
    for k, g in enumerate(_geometries(pm.geometry)):
        kind = type(g).__name__
        lab = where if k == 0 else f"{where} part {k}"
        if kind == "Point":
            out.append(Feature(lab, "point", [_position(g.coords[0], lab, path)], role, name, props))
        elif kind in ("LineString", "LinearRing"):
            pts = [_position(c, lab, path) for c in g.coords]
            if kind == "LinearRing":
                out.append(Feature(lab, "polygon", pts, role, name, props))
            else:
                out.append(Feature(lab, "line", pts, role, name, props))
        elif kind == "Polygon":
            ext = [_position(c, lab, path) for c in g.exterior.coords]
            holes = [[_position(c, lab, path) for c in r.coords] for r in g.interiors]
            out.append(Feature(lab, "polygon", ext, role, name, props, holes))
        else:
            raise RoadmapError(f"unsupported geometry {kind}", path=path, field=lab)
    return out


def _placemarks(container):
    for f in getattr(container, "features", None) or []:
        if type(f).__name__ == "Placemark":
            yield f
        else:
            yield from _placemarks(f)


def read_kml(path: str | os.PathLike) -> tuple[list[Feature], dict]:
    """Features and Document-level settings of a KML file (parsed with fastkml 1.x).

    Raises
    ------
    RoadmapError
        Unreadable or malformed KML (fastkml's reason), coordinates out of range, an unknown
        ExtendedData role, or no usable geometry at all.
    """
    name = os.fspath(path)
    if not os.path.exists(name):
        raise RoadmapError("file not found", path=name)
    from fastkml import kml

    log = logging.getLogger("fastkml")
    was = log.level
    log.setLevel(logging.CRITICAL + 1)   # fastkml also logs what it raises: keep errors one line
    try:
        doc = kml.KML.parse(name, strict=True)
    except Exception as err:       # lxml / fastkml raise many types; all mean "bad KML"
        text = " ".join(str(err).split())[:200] or type(err).__name__
        raise RoadmapError(f"not a readable KML file: {text}", path=name) from None
    finally:
        log.setLevel(was)
    settings: dict = {}
    for top in getattr(doc, "features", None) or []:
        settings.update(_extended(top))
        if getattr(top, "name", None) and type(top).__name__ == "Document":
            settings.setdefault("name", top.name)
    out: list[Feature] = []
    for i, pm in enumerate(_placemarks(doc)):
        out.extend(_features_of(pm, i, name))
    if not out:
        raise RoadmapError("no usable geometry (no Placemark with a Point, LineString or "
                           "Polygon)", path=name)
    return out, settings
