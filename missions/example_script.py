"""The secure-route Python API in one page (run: ``.venv/bin/python missions/example_script.py``).

Loads the paper's simple network, solves the meta-game (W_NE against Algorithm 1's L_SEA), draws
the path to fly, plays 10^4 simulated sorties, and sweeps r1 (S = s11 [[1, 1], [r1, r2]]) with a
batch. ``run_batch`` starts worker processes, so a script that calls it keeps its top-level code
under ``if __name__ == "__main__":`` (the workers import the script).
"""

from __future__ import annotations

from pathlib import Path

import planner
from mission import run_batch, simulate

HERE = Path(__file__).resolve().parent


def main() -> None:
    roadmap = planner.load_roadmap(HERE / "simple.json")
    route = planner.solve(roadmap)                      # Eq. (MGZS-sol) + Algorithm 1
    print(f"W_NE = {route.value:.4f}   L_SEA = {route.heuristic_value:.4f}   "
          f"W_NE/L_SEA = {route.value / route.heuristic_value:.4f}   ({route.solver})")
    for path, p in route.routes:
        print(f"  defender flies {' -> '.join(map(str, path)):<12} with P = {p:.4f}")
    for edges, p in route.attacks:
        print(f"  attacker hits  {', '.join(f'{u}-{v}' for u, v in edges):<12} with P = {p:.4f}")

    sample = route.sample(7)                            # the path to fly, seed 7
    print(f"sampled path: {' -> '.join(map(str, sample.nodes))} (P = {sample.probability:.4f})")

    sim = simulate(route, 10_000, seed=1)               # Monte Carlo of the equilibrium play
    print(f"10^4 sorties: mean cost {sim.mean_cost:.3f} +- {1.96 * sim.stderr:.3f} "
          f"(95%), W_NE = {sim.expected_cost:.3f}")

    sweep = run_batch([{"name": "r1", "roadmap": str(HERE / "simple.json"), "action": "plan",
                        "track": ["S", "T"],
                        "sweep": {"r1": [1.5, 2.0, 7 / 3, 3.0, 4.0]}}], workers=2)
    print("r1      W_NE      W_NE/L_SEA  P(fly S->T)  P(attack S-T)")
    for row in sweep.rows:
        print(f"{row['r1']:<6.3f}  {row['value']:<8.4f}  {row['ratio']:<10.4f}  "
              f"{row['p_track']:<11.4f}  {row['p_attack_track']:.4f}")


if __name__ == "__main__":
    main()
