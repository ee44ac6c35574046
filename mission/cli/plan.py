"""``secure-route plan`` and ``secure-route edge-game``: the planner on the command line."""

from __future__ import annotations

import argparse
import json

from planner import SOLVERS
from planner.errors import GameError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="solve a roadmap for its secure mixed route",
                       description="Solve ROADMAP (JSON) for the secure mixed route: the "
                       "meta-game equilibrium over paths and attacked edges, with Algorithm 1 "
                       "(L_SEA) as the baseline.")
    p.add_argument("roadmap", metavar="ROADMAP", help="roadmap file (JSON, see missions/)")
    p.add_argument("--solver", choices=SOLVERS, default="auto",
                   help="meta-game solver (default: auto = an exact solver picked by size)")
    p.add_argument("--budget", type=int, default=None,
                   help="attack budget B (default: the roadmap's attack_budget)")
    p.add_argument("--seed", type=int, default=None, help="draw the path to fly with this seed")
    p.add_argument("--rrd", metavar="FILE", default=None, help="write a rerun recording")
    p.add_argument("--spawn", action="store_true", help="open the rerun viewer live")
    p.add_argument("--geojson", metavar="FILE", default=None,
                   help="write the roadmap and the secure mixed route (edges styled by P(use), "
                   "P(attack)) as GeoJSON")
    p.add_argument("--stage-cost-from", metavar="COSTS", default=None,
                   help="costs.json of secure-route calibrate: its measured stage_cost replaces "
                   "the roadmap's for the edges without their own")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run_plan)

    e = sub.add_parser("edge-game", help="solve one edge-game",
                       description="Solve the multi-stage edge-game with a stopping state "
                       "(Eq. V_k - lvl1): V_0 and the per-stage equilibrium policies.")
    e.add_argument("--stage-cost", required=True, metavar="MATRIX",
                   help='stage cost matrix, rows ";"-separated, e.g. "30,30;70,10" (rows = '
                   'defend, no-defend; cols = attack, no-attack); time-varying: matrices '
                   'separated by "|" (one per stage)')
    e.add_argument("--stages", type=int, default=None, help="number of stages K")
    e.add_argument("--detections", type=int, default=1, help="detections L that disable the attack")
    e.add_argument("--stop", choices=("zero", "mobility"), default="zero",
                   help="worth of the game after the stop (default: zero, the paper)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(handler=run_edge_game)


def parse_matrix(text: str, *, name: str = "--stage-cost"):
    """'30,30;70,10' -> [[30, 30], [70, 10]]; 'A|B|C' -> a list of matrices."""
    import numpy as np

    def one(block: str):
        rows = [r for r in block.strip().split(";") if r.strip()]
        try:
            mat = [[float(x) for x in r.replace(" ", "").split(",")] for r in rows]
        except ValueError:
            raise GameError(f"{name}: not a matrix of numbers: {block!r}") from None
        if not mat or len({len(r) for r in mat}) != 1:
            raise GameError(f"{name}: every row needs the same number of entries: {block!r}")
        return mat

    blocks = [b for b in text.split("|") if b.strip()]
    if not blocks:
        raise GameError(f"{name}: empty matrix")
    mats = [one(b) for b in blocks]
    arr = np.asarray(mats, dtype=float)
    if arr.ndim != 3:
        raise GameError(f"{name}: all stage matrices must have the same shape")
    return arr[0] if len(mats) == 1 else arr


def run_edge_game(args) -> int:
    from planner.edge_game import solve_edge_game

    S = parse_matrix(args.stage_cost)
    stages = args.stages
    if S.ndim == 2 and stages is None:
        raise GameError("--stages: required for a constant stage cost")
    res = solve_edge_game(S, stages, detections=args.detections, stop=args.stop)
    if args.json:
        print(json.dumps({"value": res.value, "values": res.values.tolist(),
                          "defend": res.defend.tolist(), "attack": res.attack.tolist(),
                          "stages": res.stages, "detections": res.detections,
                          "stop": res.stop}))
        return 0
    print(f"edge-game: K = {res.stages} stages, L = {res.detections} detection(s), "
          f"stop = {res.stop}")
    print(f"V_0 = {res.value:.10g}")
    print(f"{'stage':>5}  {'V_k':>14}  {'P(defend)':>10}  {'P(attack)':>10}")
    for k in range(res.stages):
        print(f"{k + 1:>5}  {res.values[k + 1]:>14.8g}  {res.defend[k]:>10.6f}  "
              f"{res.attack[k]:>10.6f}")
    return 0


def _fmt_path(nodes) -> str:
    return " -> ".join(str(n) for n in nodes)


def load_roadmap_with_costs(path, costs=None):
    """The roadmap file, its top-level stage cost replaced by a ``costs.json``'s (when given;
    :func:`planner.calibrate.with_stage_cost`)."""
    from planner.roadmap import load_roadmap

    if costs is None:
        return load_roadmap(path)
    from planner.calibrate import load_costs, with_stage_cost

    return with_stage_cost(path, load_costs(costs))


def run_plan(args) -> int:
    from planner.jsonio import write_json
    from planner.route import solve

    roadmap = load_roadmap_with_costs(args.roadmap, getattr(args, "stage_cost_from", None))
    route = solve(roadmap, solver=args.solver, budget=args.budget)
    sample = route.sample(args.seed) if args.seed is not None else None
    if getattr(args, "geojson", None):
        from planner.world.export import export_geojson

        export_geojson(roadmap, args.geojson, route=route)
    if args.rrd or args.spawn:
        from replay.recorder import record_plan

        record_plan(route, rrd=args.rrd, spawn=args.spawn, sample=sample)
    if args.json:
        write_json(route.iter_json(sample))
        return 0
    print(render_plan(route, sample, args.seed))
    return 0


def render_plan(route, sample=None, seed=None, *, max_rows: int = 40) -> str:
    """The readable table printed by ``secure-route plan``."""
    rm = route.roadmap
    meta = route.meta
    lines = [f"secure route of '{rm.name}': {rm.n_nodes} nodes, {rm.n_edges} edges, "
             f"{rm.node_ids[rm.start]} -> {rm.node_ids[rm.goal]}",
             f"solver {meta.solver} ({meta.rounds} round{'s' if meta.rounds != 1 else ''}, "
             f"{meta.seconds * 1e3:.1f} ms), attack budget {meta.budget}",
             "",
             f"  W_NE  (secure mixed route)  = {route.value:.10g}",
             f"  L_SEA (Algorithm 1)         = {route.heuristic_value:.10g}"]
    if route.heuristic_value:
        lines[-1] += f"   W_NE/L_SEA = {route.value / route.heuristic_value:.4f}"
    lines += ["", "defender: paths"]
    routes = route.routes
    for path, q in routes[:max_rows]:
        lines.append(f"  {q:8.4f}  {_fmt_path(path)}")
    if len(routes) > max_rows:
        lines.append(f"  ... {len(routes) - max_rows} more")
    lines += ["", "attacker: edges"]
    attacks = route.attacks
    for edges, q in attacks[:max_rows]:
        lines.append(f"  {q:8.4f}  " + ", ".join(f"{u}-{v}" for u, v in edges))
    if len(attacks) > max_rows:
        lines.append(f"  ... {len(attacks) - max_rows} more")
    # edges the equilibrium touches (all of them on small roadmaps)
    import numpy as np

    used = np.asarray(meta.edge_usage) > 1e-12
    hit = np.asarray(meta.attack_marginals) > 1e-12
    show = np.flatnonzero(used | hit) if rm.n_edges > max_rows else np.arange(rm.n_edges)
    lines += ["", f"edges{' (used or attacked)' if rm.n_edges > max_rows else ''}",
              f"  {'edge':<16} {'K_e':>5} {'w_e (attacked)':>15} {'m_e (nominal)':>14} "
              f"{'P(use)':>8} {'P(attack)':>9}"]
    for e in show[:max_rows]:
        u, v = rm.edge_nodes(int(e))
        lines.append(f"  {f'{u}-{v}':<16} {int(rm.stages[e]):>5} "
                     f"{route.costs.attacked[e]:>15.6f} {route.costs.nominal[e]:>14.6f} "
                     f"{meta.edge_usage[e]:>8.4f} {meta.attack_marginals[e]:>9.4f}")
    if len(show) > max_rows:
        lines.append(f"  ... {len(show) - max_rows} more")
    lines += ["", f"Algorithm 1 path: {_fmt_path(route.heuristic_path)}"]
    if sample is not None:
        lines.append(f"sample (seed {seed}): {_fmt_path(sample.nodes)}  "
                     f"(P = {sample.probability:.4f})")
    return "\n".join(lines)
