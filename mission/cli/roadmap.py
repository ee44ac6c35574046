"""``secure-route roadmap build|export|import|show``: roadmaps from areas, threats and no-fly zones.

``build AREA_FILE -o ROADMAP.json`` reads a GeoJSON / KML / QGroundControl ``.plan`` area
(:func:`planner.world.load_area`) and builds a roadmap whose stage costs come from the threats
(:func:`planner.world.build_roadmap`); ``export`` writes a roadmap as GeoJSON / KML (``--route``:
solved, edges styled by P(use) / P(attack)); ``import`` reads a drawn waypoint network;
``show`` records a roadmap with its world in rerun (:func:`replay.show_roadmap`).
Bad input is one line and exit code 2; files are written through a temporary file and a
rename, so nothing is written on error.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from planner.errors import RoadmapError

__all__ = ["register"]

_METHODS = ("voronoi", "grid", "prm", "visibility")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("roadmap", help="build, export, import or show roadmaps from the world",
                       description="Roadmaps from an operator's world: area, no-fly zones, "
                       "threat sites, start and goal (GeoJSON, KML, QGroundControl .plan).")
    rs = p.add_subparsers(dest="roadmap_command", metavar="ACTION", required=True)
    _register_build(rs)
    _register_files(rs)


def _register_build(rs) -> None:
    b = rs.add_parser("build", help="build a roadmap from an area file",
                      description="Build a roadmap over AREA_FILE; every edge's stages are priced "
                      "by the threats' exposure (see the README's 'Roadmaps from the world').")
    b.add_argument("area", metavar="AREA_FILE", help="area file (.geojson, .kml or .plan)")
    b.add_argument("-o", "--output", metavar="ROADMAP.json", required=True)
    b.add_argument("--method", choices=_METHODS, default="voronoi",
                   help="roadmap construction (default: voronoi of the threat sites)")
    b.add_argument("--spacing", type=float, default=None, metavar="M",
                   help="grid spacing in metres (default: about --nodes lattice points)")
    b.add_argument("--lattice", choices=("square", "hex"), default="square",
                   help="grid lattice (default: square with diagonals)")
    b.add_argument("--nodes", type=int, default=None, metavar="N",
                   help="prm samples / grid size aimed at (default 400)")
    b.add_argument("--seed", type=int, default=0, metavar="S", help="prm seed (default 0)")
    b.add_argument("--stage-length", type=float, default=None, metavar="M",
                   help="metres per stage (default: the file's exposure.stage_length, else 100)")
    b.add_argument("--exposure-power", type=float, default=None, metavar="P",
                   help="p in strength*(r/d)^p (default: the file's, else 2)")
    b.add_argument("--base-stage-cost", default=None, metavar="MATRIX",
                   help='base stage cost, e.g. "30,30;70,10" (default: the file\'s, else that)')
    b.add_argument("--exposure-resolution", type=float, default=None, metavar="R",
                   help="round exposures to powers of (1 + R) (default 0.05; 0 = exact)")
    b.add_argument("--threats", metavar="FILE", default=None,
                   help="add the threat points of this GeoJSON/KML file (e.g. to a .plan)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(handler=run_build)


def _register_files(rs) -> None:
    e = rs.add_parser("export", help="write a roadmap as GeoJSON or KML",
                      description="Write ROADMAP as GeoJSON or KML (by the output's extension).")
    e.add_argument("roadmap", metavar="ROADMAP.json")
    e.add_argument("-o", "--output", metavar="FILE.geojson|FILE.kml", required=True)
    e.add_argument("--route", action="store_true",
                   help="solve it and style the edges by P(use) and P(attack)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(handler=run_export)

    i = rs.add_parser("import", help="read a drawn waypoint network into a roadmap",
                      description="Read FILE (.plan, .geojson, .kml): waypoints/Points -> "
                      "nodes, polylines -> edges (vertices snapped to nodes).")
    i.add_argument("file", metavar="FILE.plan|.geojson|.kml")
    i.add_argument("-o", "--output", metavar="ROADMAP.json", required=True)
    i.add_argument("--tolerance", type=float, default=5.0, metavar="M",
                   help="snap polyline vertices to nodes within M metres (default 5)")
    i.add_argument("--stage-length", type=float, default=None, metavar="M",
                   help="metres per stage for edges without stages (default: file's, else 100)")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(handler=run_import)

    s = rs.add_parser("show", help="record a roadmap with its world in rerun",
                      description="Draw ROADMAP, its area, no-fly zones and threats (and its "
                      "secure mixed route when cheap) in a rerun recording or a live viewer.")
    s.add_argument("roadmap", metavar="ROADMAP.json")
    where = s.add_mutually_exclusive_group(required=True)
    where.add_argument("--rrd", metavar="FILE", default=None, help="write a rerun recording")
    where.add_argument("--spawn", action="store_true", help="open the rerun viewer live")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(handler=run_show)


def _matrix(text: str | None):
    if text is None:
        return None
    from .plan import parse_matrix

    try:
        S = parse_matrix(text, name="--base-stage-cost")
    except Exception as exc:                       # GameError: a bad option value, exit 2
        raise RoadmapError(" ".join(str(exc).split())) from None
    if S.ndim != 2:
        raise RoadmapError("must be one m x n matrix", field="--base-stage-cost")
    return S.tolist()


def _save(data: dict, out: str, source: str):
    """Validate ``data`` (errors name ``source``) and write it to ``out`` atomically."""
    from planner.roadmap import roadmap_from_dict, save_roadmap

    roadmap = roadmap_from_dict(data, path=source)
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise RoadmapError("cannot write: no such directory", path=out)
    try:
        save_roadmap(data, out, validate=False)
    except OSError as err:
        raise RoadmapError(f"cannot write: {err.strerror or err}", path=out) from None
    return roadmap


def _report(args, summary: dict, line: str) -> int:
    if args.json:
        print(json.dumps(summary))
    else:
        print(line)
    return 0


def run_build(args) -> int:
    from planner import world as pw

    t0 = time.perf_counter()
    w = pw.load_area(args.area, threats=args.threats)
    data = pw.build_roadmap(w, method=args.method, spacing=args.spacing, nodes=args.nodes,
                            seed=args.seed, stage_length=args.stage_length, lattice=args.lattice,
                            power=args.exposure_power, base_stage_cost=_matrix(args.base_stage_cost),
                            resolution=args.exposure_resolution)
    rm = _save(data, args.output, args.area)
    exposed = sum(1 for e in data["edges"] if "stage_cost" in e)
    summary = {"roadmap": args.output, "method": args.method, "nodes": rm.n_nodes,
               "edges": rm.n_edges, "stages": int(rm.stages.sum()), "exposed_edges": exposed,
               "no_fly": len(w.no_fly), "threats": len(w.threats),
               "seconds": round(time.perf_counter() - t0, 3)}
    return _report(args, summary, f"wrote {args.output}: {rm.n_nodes} nodes, {rm.n_edges} edges, "
                   f"{summary['stages']} stages ({exposed} edges exposed to {len(w.threats)} "
                   f"threats, {len(w.no_fly)} no-fly zones avoided), method {args.method}")


def run_export(args) -> int:
    from planner import world as pw
    from planner.roadmap import load_roadmap

    ext = os.path.splitext(args.output)[1].lower()
    if ext not in (".geojson", ".json", ".kml"):
        raise RoadmapError(f"unknown output type {ext or '(none)'!r} (use .geojson or .kml)",
                           path=args.output)
    rm = load_roadmap(args.roadmap)
    route = None
    if args.route:
        from planner.route import solve

        route = solve(rm)
    (pw.export_kml if ext == ".kml" else pw.export_geojson)(rm, args.output, route=route)
    summary = {"output": args.output, "nodes": rm.n_nodes, "edges": rm.n_edges,
               "route": route is not None}
    return _report(args, summary, f"wrote {args.output}: {rm.n_nodes} nodes, {rm.n_edges} edges"
                   + (f", secure mixed route W_NE = {route.value:.6g}" if route else ""))


def run_import(args) -> int:
    from planner import world as pw

    data = pw.import_network(args.file, tolerance=args.tolerance, stage_length=args.stage_length)
    rm = _save(data, args.output, args.file)
    summary = {"roadmap": args.output, "nodes": rm.n_nodes, "edges": rm.n_edges,
               "world": rm.world is not None}
    return _report(args, summary, f"wrote {args.output}: {rm.n_nodes} nodes, {rm.n_edges} edges"
                   f"{' with its world' if rm.world else ''}")


def run_show(args) -> int:
    from planner.roadmap import load_roadmap
    from replay import show_roadmap

    rm = load_roadmap(args.roadmap)
    rec = show_roadmap(rm, rrd=args.rrd, spawn=args.spawn)
    summary = {"rrd": args.rrd, "spawn": bool(args.spawn),
               "route": getattr(rec, "route", None) is not None}
    return _report(args, summary, f"recorded {args.roadmap}" +
                   (f" to {args.rrd}" if args.rrd else " to the viewer"))
