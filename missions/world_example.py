"""Roadmaps from the world: build from a GeoJSON area and from a QGroundControl .plan, then plan.

    .venv/bin/python missions/world_example.py [OUT_DIR]

1. ``missions/area-cmac.geojson``: an area at ArduPilot's CMAC field with four no-fly zones
   (one a circle), five threat sites, a start and a goal -> a Voronoi roadmap of the threats
   and a grid, each planned (W_NE, the secure mixed route) and exported as GeoJSON for QGC /
   Google Earth / any GIS.
2. ``missions/area-cmac.plan``: the same field drawn in QGroundControl (inclusion fence,
   exclusion polygons and a circle, rally points, home and the last waypoint); a .plan has
   no threats, so the GeoJSON's threat points are added (``threats=``).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import planner
from planner import world

HERE = Path(__file__).resolve().parent


def plan_one(label: str, data: dict, out: Path) -> float:
    """Validate, solve and export one built roadmap; print a line; return W_NE."""
    roadmap = planner.roadmap_from_dict(data)
    route = planner.solve(roadmap)
    world.export_geojson(roadmap, out / f"{label}.geojson", route=route)
    best, p = route.routes[0]
    print(f"{label:>18}: {roadmap.n_nodes:4d} nodes {roadmap.n_edges:5d} edges  "
          f"W_NE = {route.value:8.3f}  L_SEA = {route.heuristic_value:8.3f}  "
          f"{len(route.routes)} paths (most likely {p:.3f}, {len(best)} nodes)")
    return route.value


def main(out_dir: str | None = None) -> int:
    out = Path(out_dir or tempfile.mkdtemp(prefix="secure-route-world-"))
    out.mkdir(parents=True, exist_ok=True)
    area = world.load_area(HERE / "area-cmac.geojson")
    print(f"{area.name}: {len(area.no_fly)} no-fly zones, {len(area.threats)} threats, "
          f"{area.start['name']} -> {area.goal['name']}")
    plan_one("geojson-voronoi", world.build_roadmap(area, method="voronoi"), out)
    plan_one("geojson-grid", world.build_roadmap(area, method="grid", spacing=80), out)

    qgc = world.load_area(HERE / "area-cmac.plan", threats=HERE / "area-cmac.geojson")
    print(f"{qgc.name}.plan: {len(qgc.no_fly)} no-fly zones from the geofence, "
          f"{len(qgc.rally)} rally points, home -> last waypoint")
    data = world.build_roadmap(qgc, method="visibility")
    plan_one("plan-visibility", data, out)
    planner.save_roadmap(data, out / "plan-visibility.json")
    print(f"written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:2]))
