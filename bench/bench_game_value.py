"""Does the game's value hold in flight? Calibrate S on the embedded vehicle, fly N sorties of the
equilibrium against the equilibrium attacker, and print the gap between the mean measured cost
and the model in standard errors.

    .venv/bin/python bench/bench_game_value.py --sorties 200

The physics is tests/test_calibrate_flight.py's: a level leg of 100 m per stage at 10 m/s,
defending at half speed, a 30 m GPS glitch across the leg that the EKF takes at its first fix,
the controller's 1 s settling, noiseless receivers, gnss-crosscheck's 1 s dwell; the cost model
weighs time 1, energy 0.01, cross-track 1 per m, undetected 2 per s. Two models of S:

- ``calibrated``: S measured with the countermeasure's own (latent) detection;
- ``instant``: the paper's model, detection the moment a defended stage is attacked: its D,A
  cell is the measured ND,NA one (the stage is then flown undefended and unattacked).

For each, the planner's equilibrium on a K-stage edge (stop = mobility) is flown N times; the
gap is (mean measured - predicted) / sqrt(SE_mean^2 + SE_model^2), for the plain model
(W_NE) and the latency-adjusted one (planner.calibrate.latency_adjusted with f = mean tau /
T_stage, the played policies' value under it). SE_model comes from the calibrated cells'
intervals (finite differences of the value).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scipy.stats import t as student_t  # noqa: E402

GNSS = {"reject_timeout": 0.0, "settle_tau": 1.0, "noise": 0.0}
VEHICLE = {"defend_speed_factor": 0.5, "gnss": GNSS, "prearm_seconds": 1.0, "boot_seconds": 0.1}
WEIGHTS = {"time_s": 1.0, "energy": 0.01, "cross_track_m": 1.0, "undetected_s": 2.0}
GLITCH, LEG = (30.0, 0.0), 100.0


def edge_roadmap(S, K: int):
    """A single edge A -> B of K stages of LEG m (east), stop = mobility."""
    from planner.roadmap import roadmap_from_dict

    return roadmap_from_dict({
        "name": "game", "origin": {"lat": -35.363262, "lon": 149.165237, "alt": 584.0},
        "altitude": 5, "stage_cost": np.asarray(S).tolist(), "stop": "mobility",
        "start": "A", "goal": "B", "directed": True,
        "nodes": [{"id": "A", "east": 0, "north": 0}, {"id": "B", "east": K * LEG, "north": 0}],
        "edges": [{"from": "A", "to": "B", "stages": K}]})


def value_of(route, S) -> float:
    """The value of the route's played policies (one attacked edge) under stage cost S."""
    from mission.flight.edge_play import expected_edge_cost

    return expected_edge_cost(route.edge_game(0), np.asarray(S), attacked=True)


def model_stderr(S, se, K: int) -> float:
    """SE of the equilibrium value from the cells' standard errors (finite differences)."""
    from planner.edge_game import solve_edge_game

    base, var = solve_edge_game(S, K, stop="mobility").value, 0.0
    for i in range(2):
        for j in range(2):
            dS = np.zeros((2, 2))
            dS[i, j] = 1e-3 * max(1.0, abs(S[i, j]))
            d = (solve_edge_game(S + dS, K, stop="mobility").value - base) / dS[i, j]
            var += (d * se[i, j]) ** 2
    return math.sqrt(var)


def fly_many(rm, route, n: int, speedup: float, seed: int) -> np.ndarray:
    """N sorties of the route's equilibrium; their measured costs."""
    import mission
    from mission.flight.calibrate import flight_cost

    costs = []
    for i in range(n):
        r = mission.fly(rm, route=route, seed=seed + i, speedup=speedup,
                        countermeasure="gnss-crosscheck", glitch_offset=GLITCH,
                        vehicle_options=VEHICLE)
        if not r.completed:
            raise SystemExit(f"sortie {i} did not complete: {r.message}")
        costs.append(flight_cost(r, WEIGHTS))
    return np.asarray(costs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sorties", type=int, default=200, help="sorties per model (default 200)")
    ap.add_argument("--stages", type=int, default=2, help="stages K of the edge (default 2)")
    ap.add_argument("--runs", type=int, default=6, help="calibration sorties per condition")
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--models", default="calibrated,instant")
    a = ap.parse_args(argv)
    from mission.flight.calibrate import calibration_flights, latency_fraction
    from planner.calibrate import latency_adjusted
    from planner.route import solve

    t0 = time.perf_counter()
    flights = calibration_flights(LEG, countermeasure="gnss-crosscheck", runs=a.runs,
                                  seed=a.seed, speedup=a.speedup, glitch_offset=GLITCH,
                                  vehicle_options=VEHICLE, altitude=5.0)
    cal = flights.fit(WEIGHTS)
    tq = np.array([[student_t.ppf(0.5 + cal.confidence / 2, max(int(k) - 1, 1)) for k in row]
                   for row in cal.runs])
    se_cells = (cal.high - cal.low) / 2 / tq
    f = latency_fraction(cal)
    print(f"calibration: {len(flights.flights)} sorties, {time.perf_counter() - t0:.0f} s; "
          f"S = {np.round(cal.stage_cost, 2).tolist()} (+- {np.round((cal.high - cal.low) / 2, 2).tolist()}); "
          f"tau = {cal.detection_latency_s:.3f} s, T_stage = {cal.stage_time_s:.2f} s, f = {f:.4f}")
    S_inst = cal.stage_cost.copy()
    S_inst[0, 0] = cal.stage_cost[1, 1]
    se_inst = se_cells.copy()
    se_inst[0, 0] = se_cells[1, 1]
    models = {"calibrated": (cal.stage_cost, se_cells), "instant": (S_inst, se_inst)}
    rows = []
    for k, name in enumerate(m for m in a.models.split(",") if m):
        S, se = models[name]
        rm = edge_roadmap(S, a.stages)
        route = solve(rm)
        t1 = time.perf_counter()
        costs = fly_many(rm, route, a.sorties, a.speedup, 1000 * (k + 1) + a.seed)
        mean, se_mean = costs.mean(), costs.std(ddof=1) / math.sqrt(len(costs))
        se_model = model_stderr(S, se, a.stages)
        for label, predicted in (("plain W_NE", route.value),
                                 ("latency-adjusted", value_of(route, latency_adjusted(S, f)))):
            gap = (mean - predicted) / math.hypot(se_mean, se_model)
            rows.append((name, label, predicted, mean, se_mean, se_model, gap))
        print(f"  {name}: {len(costs)} sorties in {time.perf_counter() - t1:.0f} s")
    print(f"\n{'S model':<11} {'prediction':<17} {'predicted':>10} {'measured':>10} "
          f"{'SE mean':>8} {'SE model':>8} {'gap (SE)':>9}")
    for name, label, pred, mean, se_mean, se_model, gap in rows:
        print(f"{name:<11} {label:<17} {pred:>10.3f} {mean:>10.3f} {se_mean:>8.3f} "
              f"{se_model:>8.3f} {gap:>+9.2f}")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s wall, K = {a.stages}, x{a.speedup:g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
