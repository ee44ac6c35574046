"""Scaling benchmark of the meta-game solvers on random geometric roadmaps (not a test).

Graph: N points uniform in a square of side sqrt(N) * 100 m, each node linked to its k nearest
neighbours (k drawn from 3..6 per node), undirected, duplicates merged; start/goal = the nodes of
the largest component nearest two opposite corners. Costs: S = [[30, 30], [70, 10]] on every
edge, K_e = ceil(length / stage_length) with stage_length = 40 m, m_e = 10 K_e and w_e = V_0 of
the 2x2 edge-game recursion V_{k-1} = Val(V_k D + S) (concave in K).

Usage::

    .venv/bin/python bench/bench_scaling.py [--sizes 1000 10000 100000 1000000]
        [--solvers flow double-oracle algorithm1] [--budget 1] [--seed 0] [--flow-max N]
        [--flow-time-limit SECONDS] [--repeat R]

Prints one line per (size, solver): build time, solve time (best of ``--repeat``), value,
rounds, gap, peak RSS; then each solver's time / Algorithm 1's, measured side by side, and how
closely the exact solvers agree.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.costgraph import CostGraph  # noqa: E402
from planner.errors import SolverLimitError  # noqa: E402
from planner.flow import flow_meta_game  # noqa: E402
from planner.meta_game import solve_meta_game  # noqa: E402

S_PAPER = np.array([[30.0, 30.0], [70.0, 10.0]])
D = np.array([[0.0, 1.0], [1.0, 1.0]])


def val2x2(A: np.ndarray) -> float:
    """Value of a 2x2 zero-sum game, rows minimize (pure saddle first, else equalizer)."""
    rowmax = A.max(axis=1)
    colmin = A.min(axis=0)
    if rowmax.min() <= colmin.max():
        return float(rowmax.min())
    a, b, c, d = A.ravel()
    return float((a * d - b * c) / (a + d - b - c))


def edge_game_values(S: np.ndarray, kmax: int) -> np.ndarray:
    """V_0 for K = 0..kmax of V_{k-1} = Val(V_k D + S), V_K = 0."""
    out = np.zeros(kmax + 1)
    v = 0.0
    for k in range(1, kmax + 1):
        v = val2x2(S + v * D)
        out[k] = v
    return out


def geometric_cost_graph(n: int, seed: int = 0, stage_length: float = 40.0,
                         S: np.ndarray = S_PAPER) -> CostGraph:
    rng = np.random.default_rng(seed)
    side = np.sqrt(n) * 100.0
    pts = rng.uniform(0.0, side, size=(n, 2))
    k = rng.integers(3, 7, size=n)
    _, nbr = cKDTree(pts).query(pts, k=7)
    cols = np.arange(1, 7)
    mask = cols[None, :] <= k[:, None]
    u = np.repeat(np.arange(n), 6).reshape(n, 6)[mask]
    v = nbr[:, 1:][mask]
    a, b = np.minimum(u, v), np.maximum(u, v)
    key = np.unique(a.astype(np.int64) * n + b)
    tail, head = key // n, key % n
    _, lab = connected_components(coo_array((np.ones(tail.size), (tail, head)), shape=(n, n)),
                                  directed=False)
    big = np.flatnonzero(lab == np.bincount(lab).argmax())
    s = int(big[np.argmin(np.hypot(*pts[big].T))])
    t = int(big[np.argmin(np.hypot(*(side - pts[big]).T))])
    length = np.hypot(*(pts[tail] - pts[head]).T)
    K = np.maximum(1, np.ceil(length / stage_length)).astype(np.int64)
    vals = edge_game_values(S, int(K.max()))
    return CostGraph(n_nodes=n, tail=tail, head=head, nominal=K * S[-1, -1], attacked=vals[K],
                     directed=False, source=s, target=t)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000, 1000000])
    ap.add_argument("--solvers", nargs="+",
                    default=["parametric", "double-oracle", "flow", "algorithm1"])
    ap.add_argument("--budget", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--flow-max", type=int, default=10**6, help="skip flow above this size")
    ap.add_argument("--flow-time-limit", type=float, default=600.0,
                    help="HiGHS time limit of the flow LP (s)")
    ap.add_argument("--repeat", type=int, default=None,
                    help="best of R timed solves (default 5 up to 10^4 nodes, else 1)")
    args = ap.parse_args(argv)
    for n in args.sizes:
        t0 = time.perf_counter()
        g = geometric_cost_graph(n, args.seed)
        tb = time.perf_counter() - t0
        print(f"N={n} E={g.n_edges} build {tb:.2f} s", flush=True)
        vals, times = {}, {}
        reps = args.repeat if args.repeat is not None else (5 if n <= 10000 else 1)
        for solver in args.solvers:
            if solver == "flow" and n > args.flow_max:
                print(f"  {solver:14s} skipped (> --flow-max)")
                continue
            best, r = float("inf"), None
            for _ in range(reps):
                gg = CostGraph(n_nodes=g.n_nodes, tail=g.tail, head=g.head, nominal=g.nominal,
                               attacked=g.attacked, directed=False, source=g.source,
                               target=g.target)            # fresh caches: count the CSR build
                t0 = time.perf_counter()
                try:
                    if solver == "flow":
                        r = flow_meta_game(gg, budget=args.budget,
                                           time_limit=args.flow_time_limit)
                    else:
                        r = solve_meta_game(gg, solver=solver, budget=args.budget)
                except SolverLimitError as exc:
                    print(f"  {solver:14s} {time.perf_counter() - t0:8.3f} s  gave up: {exc}")
                    r = None
                    break
                best = min(best, time.perf_counter() - t0)
            if r is None:
                continue
            ts = times[solver] = best
            vals[solver] = r.value
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"  {solver:14s} {ts:8.4f} s  value {r.value:.10f}  rounds {r.rounds:4d}  "
                  f"paths {len(r.paths):3d} attacks {len(r.attacks):3d}  gap {r.gap:.2e}  "
                  f"peak RSS {rss:.0f} MB", flush=True)
        if "algorithm1" in times:
            print("  time / Algorithm 1: " + ", ".join(
                f"{s} {t / times['algorithm1']:.2f}" for s, t in times.items() if s != "algorithm1"))
        exact = [vals[s] for s in vals if s != "algorithm1"]
        if len(exact) > 1:
            spread = (max(exact) - min(exact)) / max(1.0, abs(exact[0]))
            print(f"  exact solvers agree to {spread:.2e} (relative)")


if __name__ == "__main__":
    main()
