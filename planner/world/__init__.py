"""Roadmaps from the world: areas, no-fly zones and threats (GeoJSON, KML, QGC ``.plan``).

Pure geometry and file reading, no network or vehicle I/O; shapely, fastkml and scipy.spatial
are imported only when a function here is used (plain roadmaps never load them).

>>> from planner import world
>>> w = world.load_area("missions/area-cmac.geojson")
>>> data = world.build_roadmap(w, method="voronoi")        # a roadmap dict with a "world" key
>>> roadmap = planner.roadmap_from_dict(data)
>>> world.export_geojson(roadmap, "out.geojson", route=planner.solve(roadmap))

Modules: :mod:`.features` (GeoJSON), :mod:`.kml_file`, :mod:`.qgc_plan` (readers),
:mod:`.areas` (World, validation), :mod:`.frame` (ENU metres), :mod:`.methods` +
:mod:`.build` (roadmaps), :mod:`.exposure` (stage costs from threats), :mod:`.schema` (the
roadmap's ``world`` key), :mod:`.export` (GeoJSON / KML out), :mod:`.network` (drawn waypoint
networks in).
"""

from __future__ import annotations

__all__ = ["load_area", "build_roadmap", "export_geojson", "export_kml", "import_network",
           "parse_world", "World", "METHODS"]

_LAZY = {"load_area": "areas", "World": "areas", "build_roadmap": "build", "METHODS": "build",
         "export_geojson": "export", "export_kml": "export", "import_network": "network",
         "parse_world": "schema"}


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'planner.world' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f".{mod}", __name__), name)
