"""Benchmark: a roadmap from the world (10^4 nodes, 20 no-fly polygons, 50 threats) and its plan.

    .venv/bin/python bench/bench_world.py [--nodes 10000] [--methods grid prm] [--repeat 3]

A synthetic 8 km x 8 km area near CMAC with 20 random convex no-fly polygons and 50 threats
(reach ``--reach``, default 300-900 m) is built in memory; for each method we time (best of
``--repeat``)

- build: ``planner.world.build_roadmap`` (candidates, shapely filters, component, exposure);
- plan: ``planner.roadmap_from_dict`` + the edge-games + the meta-game of the result (what
  `plan` does after reading the file), split into its three parts;
- plain: the same plan on the same graph with one constant stage cost (no world);

and print them with the ratios plan / plain and build / plan (targets: build <= 2 s, plan
<= 1 s more).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import planner  # noqa: E402
from planner.geo import local_to_geodetic  # noqa: E402
from planner.world.areas import World  # noqa: E402

ORIGIN = (-35.363262, 149.165237, 584.0)


def _ll(xy) -> list:
    xy = np.asarray(xy, float).reshape(-1, 2)
    la, lo = local_to_geodetic(xy[:, 0], xy[:, 1], np.zeros(len(xy)), ORIGIN)
    return [[a, b] for a, b in zip(la.tolist(), lo.tolist())]


def synthetic_world(side: float = 8000.0, n_zones: int = 20, n_threats: int = 50,
                    seed: int = 0, reach=(300.0, 900.0)) -> World:
    """A square area with ``n_zones`` convex no-fly polygons and ``n_threats`` threats."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(seed)
    h = side / 2
    start, goal = np.array([-0.45 * side, -0.45 * side]), np.array([0.45 * side, 0.45 * side])
    zones = []
    while len(zones) < n_zones:
        c = rng.uniform(-0.4 * side, 0.4 * side, 2)
        if min(np.linalg.norm(c - start), np.linalg.norm(c - goal)) < 600:
            continue
        pts = c + rng.normal(0, side / 60, size=(9, 2))
        ring = pts[ConvexHull(pts).vertices]
        zones.append({"name": f"nfz-{len(zones) + 1}", "polygon": _ll(ring)})
    threats = []
    for i, (x, y) in enumerate(rng.uniform(-h, h, size=(n_threats, 2))):
        la, lo = _ll([x, y])[0]
        threats.append({"name": f"threat-{i + 1}", "lat": la, "lon": lo,
                        "radius_m": float(rng.uniform(*reach)),
                        "strength": float(rng.uniform(0.5, 2.0))})
    (sla, slo), (gla, glo) = _ll([start, goal])
    area = _ll([[-h, -h], [h, -h], [h, h], [-h, h]])
    return World(None, "bench-world", ORIGIN, 50.0, {"name": "S", "lat": sla, "lon": slo,
                                                      "label": "start"},
                 {"name": "T", "lat": gla, "lon": glo, "label": "goal"}, area, zones, threats,
                 [], {}, {})


def _best(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _plan(data: dict, repeat: int):
    """Best-of times of parse, edge-games and meta-game (what `plan` does after reading)."""
    from planner.costgraph import CostGraph
    from planner.meta_game import solve_meta_game
    from planner.route import edge_costs

    tr, rm = _best(lambda: planner.roadmap_from_dict(data), repeat)
    te, costs = _best(lambda: edge_costs(rm), repeat)
    graph = CostGraph(n_nodes=rm.n_nodes, tail=np.asarray(rm.tail), head=np.asarray(rm.head),
                      nominal=costs.nominal, attacked=costs.attacked, directed=False,
                      source=int(rm.start), target=int(rm.goal))
    tm, meta = _best(lambda: solve_meta_game(graph, solver="auto", budget=1), repeat)
    return (tr, te, tm), rm, meta


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=10_000)
    ap.add_argument("--methods", nargs="+", default=["grid", "prm"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--stage-length", type=float, default=100.0)
    ap.add_argument("--reach", type=float, nargs=2, default=(300.0, 900.0), metavar=("MIN", "MAX"))
    args = ap.parse_args(argv)
    world = synthetic_world(reach=tuple(args.reach))
    from planner import world as pw

    pw.build_roadmap(world, method="grid", nodes=200)                 # warm imports
    print(f"area 8 km x 8 km, 20 no-fly polygons, 50 threats (reach {args.reach[0]:g}-"
          f"{args.reach[1]:g} m), stage length {args.stage_length:g} m; best of {args.repeat}")
    print("plan = parse + edge-games + meta-game; plain = the same graph with one constant S")
    print(f"{'method':<6} {'nodes':>6} {'edges':>6} {'specs':>6} {'build':>6} {'parse':>6} "
          f"{'games':>6} {'meta':>6} {'plan':>6} {'plain':>6} {'plan/plain':>10} "
          f"{'build/plan':>10} {'paths':>6}")
    for method in args.methods:
        tb, data = _best(lambda: pw.build_roadmap(world, method=method, nodes=args.nodes,
                                                  stage_length=args.stage_length), args.repeat)
        (tr, te, tm), rm, meta = _plan(data, args.repeat)
        plain = {k: v for k, v in data.items() if k not in ("world", "edges")}
        plain["edges"] = [{"from": e["from"], "to": e["to"], "stages": e["stages"]}
                          for e in data["edges"]]
        plain["stage_cost"] = [[30, 30], [70, 10]]
        (pr, pe, pm), _, _ = _plan(plain, args.repeat)
        tp, tq = tr + te + tm, pr + pe + pm
        print(f"{method:<6} {rm.n_nodes:>6} {rm.n_edges:>6} {len(rm.stage_costs):>6} {tb:>6.2f} "
              f"{tr:>6.2f} {te:>6.2f} {tm:>6.2f} {tp:>6.2f} {tq:>6.2f} {tp / tq:>10.1f} "
              f"{tb / tp:>10.2f} {len(meta.paths):>6}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
