"""The paper's Tables I and II, measured: W_NE/L_SEA and solver times relative to Algorithm 1.

For N = 4..14 and ``--runs`` random roadmaps each (sparse degree 2-3, and complete DAGs), stages
proportional to distance, the paper's S = [[30,30],[70,10]]. Every timing covers
"roadmap with stages -> answer": the edge-game values (one recursion pass) plus the solver.
Prints, side by side in one run: mean W_NE/L_SEA, Time(enumerate)/Time(Algorithm 1),
Time(exact)/Time(Algorithm 1), the median time per exact answer (edge-games + cost graph +
solver) and per solver call alone, and checks enumerate == exact.

    .venv/bin/python bench/bench_tables.py --runs 100
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from planner.costgraph import CostGraph
from planner.generate import complete_dag, sparse_roadmap
from planner.meta_game import solve_meta_game
from planner.roadmap import roadmap_from_dict
from planner.route import edge_costs


def timed(fn, repeat=3):
    best = float("inf")
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def cost_graph(roadmap):
    costs = edge_costs(roadmap)
    return CostGraph(n_nodes=roadmap.n_nodes, tail=roadmap.tail, head=roadmap.head,
                     nominal=costs.nominal, attacked=costs.attacked, directed=roadmap.directed,
                     source=roadmap.start, target=roadmap.goal)


def answer(roadmap, solver):
    return solve_meta_game(cost_graph(roadmap), solver=solver)


def table(kind, sizes, runs, exact):
    gen = sparse_roadmap if kind == "sparse" else complete_dag
    print(f"\n{kind}: {runs} roadmaps per N; exact solver = {exact}")
    print(f"{'N':>3} {'W_NE/L_SEA':>11} {'T(enum)/T(A1)':>14} {'T(exact)/T(A1)':>15} "
          f"{'median exact ms':>16} {'(solver only)':>14} {'max |enum-exact|':>17}")
    for n in sizes:
        ratios, r_enum, r_exact, t_exact, t_solve, diffs = [], [], [], [], [], []
        for seed in range(runs):
            rm = roadmap_from_dict(gen(n, seed=seed))
            ta, a1 = timed(lambda: answer(rm, "algorithm1"))
            te, en = timed(lambda: answer(rm, "enumerate"))
            tx, ex = timed(lambda: answer(rm, exact))
            ts = min(timed(lambda g=cost_graph(rm): solve_meta_game(g, solver=exact), 1)[0]
                     for _ in range(3))          # a fresh CostGraph (no cached oracles) each
            ratios.append(ex.value / a1.value)
            r_enum.append(te / ta)
            r_exact.append(tx / ta)
            t_exact.append(tx)
            t_solve.append(ts)
            diffs.append(abs(en.value - ex.value) / max(1.0, abs(en.value)))
        print(f"{n:>3} {np.mean(ratios):>11.3f} {np.mean(r_enum):>14.2f} {np.mean(r_exact):>15.2f} "
              f"{statistics.median(t_exact) * 1e3:>16.3f} {statistics.median(t_solve) * 1e3:>14.3f} "
              f"{max(diffs):>17.2e}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--sizes", default="4,6,8,10,12,14")
    ap.add_argument("--exact", default="auto", help="exact solver to time (auto|flow|double-oracle)")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    table("sparse", sizes, args.runs, args.exact)
    table("complete-dag", sizes, args.runs, args.exact)


if __name__ == "__main__":
    main()
