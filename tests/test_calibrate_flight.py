"""``secure-route calibrate`` on the embedded vehicle: S measured from flights recovers the S its
physics sets, and the game's value holds in flight (mission.flight.calibrate, the CLI, batches).

The physics (the calibration fixture): a 100 m level leg at 10 m/s; defending flies at
``defend_speed_factor`` 0.5 (the countermeasure's mobility cost); the attack is a 30 m GPS glitch
across the leg on receiver 1, which the EKF takes at its first fix (``reject_timeout`` 0) and
the controller follows with ``settle_tau`` 1 s; noiseless receivers (as SITL's); the
gnss-crosscheck detector's 1 s dwell. The link adds latencies the physics does not set: the
stage start -> countermeasure on / glitch set (a vehicle loop step and a round trip: up to
10 ms of wall time, i.e. 0.01 x speed-up vehicle s) and the detector's sampling.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from scipy.stats import t as student_t

from mission.flight.calibrate import (calibration_flights, expected_stage_cost, flight_cost,
                                      latency_fraction, leg_roadmap)
from mission.flight.countermeasures.gnss_crosscheck import DEFAULT_DWELL
from mission.flight.stage_plan import decide
from planner.calibrate import latency_adjusted, stage_cost_of
from planner.errors import MissionError

SPEEDUP, LEG, F, GLITCH = 20.0, 100.0, 0.5, (30.0, 0.0)      # glitch (north, east): across
GNSS = {"reject_timeout": 0.0, "settle_tau": 1.0, "noise": 0.0}
VEHICLE = {"defend_speed_factor": F, "gnss": GNSS}
#: weights for the game: an undetected second costs 2, a metre off track 1 (a mixed game)
GAME_WEIGHTS = {"time_s": 1.0, "energy": 0.01, "cross_track_m": 1.0, "undetected_s": 2.0}


@pytest.fixture(scope="module")
def flights():
    return calibration_flights(LEG, countermeasure="gnss-crosscheck", runs=4, seed=1,
                               speedup=SPEEDUP, glitch_offset=GLITCH, vehicle_options=VEHICLE,
                               altitude=5.0)


def _known_band(tau: float, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """S from the physics for link latencies anywhere in [0, 10 ms wall] (the band's ends),
    widened by the ground station's time resolution: it times a stage by the arrival of
    MISSION_CURRENT and MISSION_ITEM_REACHED (one vehicle loop step, 5 ms wall, at each end),
    which moves the time, the energy (distance^2 / time) and the undetected time."""
    from planner.calibrate import _weights

    d, w = 0.01 * SPEEDUP, _weights(weights)
    runs = [expected_stage_cost(LEG, cruise=10.0, defend_speed_factor=F, glitch=(0.0, 30.0),
                                gnss=GNSS, detection_latency=tau, switch_latency=a,
                                attack_latency=b, weights=weights)
            for a in (0.0, d) for b in (0.0, d)]
    ks = [S for S, _ in runs]
    res = np.zeros((2, 2))
    for (i, j), cell in zip(((0, 0), (0, 1), (1, 0), (1, 1)), ("D,A", "D,NA", "ND,A", "ND,NA")):
        c = runs[0][1][cell]
        res[i, j] = 0.005 * SPEEDUP * (w["time_s"] + w["energy"] * c["energy"] / c["time_s"]
                                       + w["undetected_s"] * (cell == "ND,A"))
    return np.min(ks, axis=0) - res, np.max(ks, axis=0) + res


def test_calibrate_recovers_the_vehicles_known_stage_cost(flights):
    cal = flights.fit()
    assert cal.runs.tolist() == [[4, 4], [4, 4]]
    assert all(f["completed"] for f in flights.flights) and len(flights.flights) == 16
    # the detector's latency: its dwell plus its sampling (a glitched sample comes at most one
    # stream interval after the glitch, the dwell ends on a sample: the streams are capped at
    # 50 Hz wall, so at x20 a sample is 0.4 vehicle s)
    h = max(1 / 10.0, 0.02 * SPEEDUP)
    tau = cal.detection_latency_s
    assert DEFAULT_DWELL <= tau <= DEFAULT_DWELL + 2 * h + 0.01 * SPEEDUP
    for weights in (None, GAME_WEIGHTS):
        cal = flights.fit(weights)
        lo, hi = _known_band(tau, weights)
        assert np.all(lo <= cal.high) and np.all(hi >= cal.low), (cal.stage_cost, lo, hi)
        # a sharp check: 4 sorties a cell; under CPU load the detection time jitters (12 % seen)
        assert np.all((cal.high - cal.low) / 2 < 0.2 * cal.stage_cost)
    c = cal.components                     # each component where the physics puts it
    wall = 0.02 * SPEEDUP               # 20 ms of wall-clock jitter (CPU load), in vehicle s
    assert c["D,NA"]["time_s"] == pytest.approx(LEG / (F * 10.0), rel=0.02, abs=wall)
    assert c["ND,A"]["cross_track_m"] == pytest.approx(30.0 * (1 - 1.2 / 10.0), abs=1.0)
    assert c["ND,A"]["undetected_s"] == pytest.approx(10.0, abs=0.3 + wall)
    assert c["D,A"]["undetected_s"] == pytest.approx(tau) and c["ND,NA"]["cross_track_m"] < 0.05


def test_the_games_value_holds_in_flight(flights):
    """N sorties of the equilibrium on a two-stage edge whose S is the calibrated one: the mean
    measured cost (the same cost model over every flown stage) agrees with W_NE."""
    import mission
    from planner.roadmap import roadmap_from_dict
    from planner.route import solve

    cal = flights.fit(GAME_WEIGHTS)
    rm = roadmap_from_dict({
        "name": "game", "origin": {"lat": -35.363262, "lon": 149.165237, "alt": 584.0},
        "altitude": 5, "stage_cost": cal.stage_cost.tolist(), "stop": "mobility",
        "start": "A", "goal": "B", "directed": True,
        "nodes": [{"id": "A", "east": 0, "north": 0}, {"id": "B", "east": 2 * LEG, "north": 0}],
        "edges": [{"from": "A", "to": "B", "stages": 2}]})
    route = solve(rm)
    n = 6
    costs, cells = [], set()
    for i in range(n):
        r = mission.fly(rm, route=route, seed=100 + i, speedup=SPEEDUP,
                        countermeasure="gnss-crosscheck", glitch_offset=GLITCH,
                        vehicle_options={**VEHICLE, "prearm_seconds": 1.0, "boot_seconds": 0.1})
        assert r.completed
        costs.append(flight_cost(r, GAME_WEIGHTS))
        cells |= {(s.defend, s.attack) for s in r.stages if not s.stopped}
    assert (True, True) in cells                   # the equilibrium attacked and was detected
    costs = np.asarray(costs)
    tq = student_t.ppf(0.975, n - 1)
    se = costs.std(ddof=1) / math.sqrt(n)
    se_w = _value_stderr(rm, cal)                  # W_NE's own error, from S's interval
    half = tq * math.hypot(se, se_w)
    if abs(costs.mean() - route.value) <= half:
        return
    # else the detector's latency: the model with a stage attacked for its first tau seconds
    f = latency_fraction(cal)
    adj = solve(roadmap_from_dict({**rm.to_dict(), "stage_cost":
                                   latency_adjusted(cal.stage_cost, f).tolist()})).value
    assert abs(costs.mean() - adj) <= half, (costs.mean(), route.value, adj, half)


def _value_stderr(rm, cal) -> float:
    """Standard error of W_NE from the cells' (finite differences of the edge-game value)."""
    from planner.edge_game import solve_edge_game

    S = cal.stage_cost
    se = (cal.high - cal.low) / 2 / np.maximum(
        [[student_t.ppf(0.975, max(int(k) - 1, 1)) for k in row] for row in cal.runs], 1e-9)
    base = solve_edge_game(S, 2, stop="mobility").value
    var = 0.0
    for i in range(2):
        for j in range(2):
            dS = np.zeros((2, 2))
            dS[i, j] = 1e-3 * max(1.0, abs(S[i, j]))
            d = (solve_edge_game(S + dS, 2, stop="mobility").value - base) / dS[i, j]
            var += (d * se[i, j]) ** 2
    return math.sqrt(var)


def test_forced_defend_policy_and_bad_calibration_input():
    class Game:  # y_k*(l) of a 2-stage game that never defends
        defender_by_detections = np.array([[[0.0, 1.0]], [[0.0, 1.0]]])

    assert decide(Game, 1, 0, 0.5).defend is False
    assert decide(Game, 1, 0, 0.5, policy="always").defend is True
    assert decide(Game, 1, 0, 0.5, policy="equilibrium").defend is False
    assert decide(Game, 1, 0, 0.5, policy="always", stopped=True).defend is False
    with pytest.raises(MissionError, match="--runs 1: give at least 2"):
        calibration_flights(50.0, runs=1)
    with pytest.raises(MissionError, match="--attack none: gnss-crosscheck measures"):
        calibration_flights(50.0, countermeasure="gnss-crosscheck", attack="none")
    with pytest.raises(MissionError, match="--defend-policy 'sometimes'"):
        import mission

        mission.fly(leg_roadmap(50.0), defend_policy="sometimes")
    leg = leg_roadmap(120.0, heading_deg=0.0, altitude=7.0, climb_m=3.0)
    assert leg.length[0] == pytest.approx(math.hypot(120.0, 3.0))
    assert (leg.north[1], leg.alt[1] - leg.alt[0]) == (pytest.approx(120.0), 3.0)


def test_expected_stage_cost_follows_the_physics():
    """The model's cells move as the physics says: defend costs (1/f - 1) L / v of time, the
    attack the cross-leg glitch, the detector's latency a share of the attacked stage."""
    base = dict(cruise=10.0, defend_speed_factor=0.5, glitch=(0.0, 20.0), detection_latency=1.0,
                gnss={"reject_timeout": 0.0, "settle_tau": 1.0})
    S, c = expected_stage_cost(200.0, **base, weights={"time_s": 1.0, "energy": 0.0,
                                                       "cross_track_m": 0.0, "undetected_s": 0.0})
    assert S[1, 1] == pytest.approx(20.0, rel=1e-3) and S[0, 1] == pytest.approx(40.0, rel=1e-3)
    assert S[0, 0] == pytest.approx(20.0 + 0.5 * 1.0, rel=1e-3)    # defended until detected
    assert c["ND,A"]["cross_track_m"] == pytest.approx(20.0 * (20 - 0.1 - 1) / 20, rel=1e-2)
    assert c["D,A"]["cross_track_m"] * c["D,A"]["time_s"] == pytest.approx(20.0 * 1.0, rel=1e-2)
    late = expected_stage_cost(200.0, **{**base, "gnss": {"reject_timeout": 7.0}})[1]
    assert late["D,A"]["cross_track_m"] == 0.0                      # detected before the EKF took it
    assert stage_cost_of(c["ND,NA"]) == pytest.approx(20.0 + 0.01 * 2000.0, rel=1e-3)


# ----------------------------------------------------------------------------- CLI and batch
def _cli(argv, capsys):
    from mission.cli.app import main

    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_calibrate_writes_costs_json_and_plan_uses_it(tmp_path, capsys):
    out = tmp_path / "costs.json"
    rc, text, _ = _cli(["calibrate", "--leg", "30", "--runs", "2", "--speedup", "60",
                        "--altitude", "5", "--seed", "3", "--weights", "time_s=2,energy=0",
                        "-o", str(out), "--json"], capsys)
    assert rc == 0
    doc = json.loads(text)
    costs = json.loads(out.read_text())
    assert costs == doc["costs"] and costs["weights"]["time_s"] == 2.0
    S = np.asarray(costs["stage_cost"])
    c, T = costs["components"], costs["components"]["ND,NA"]["time_s"]   # 3 s, time weight 2
    wall = 0.02 * 60                    # 20 ms of wall-clock jitter (CPU load), in vehicle s
    assert S[1, 1] == pytest.approx(2 * T) and S[1, 0] - S[1, 1] == pytest.approx(10 * T, rel=0.15,
                                                                                   abs=10 * wall)
    assert c["ND,A"]["undetected_s"] == pytest.approx(c["ND,A"]["time_s"], rel=0.05, abs=wall)
    # relay: booked, detected at once (but for the link's latency)
    assert c["D,A"]["undetected_s"] < 0.1 * T + wall
    assert [f["cell"] for f in doc["flights"][:4]] == ["D,A", "D,NA", "ND,A", "ND,NA"]
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".costs-")]   # atomic, no debris
    rc, text, _ = _cli(["plan", "missions/simple.json", "--stage-cost-from", str(out), "--json"],
                       capsys)
    assert rc == 0
    from planner.calibrate import with_stage_cost
    from planner.route import solve

    assert json.loads(text)["value"] == pytest.approx(
        solve(with_stage_cost("missions/simple.json", S)).value)


@pytest.mark.parametrize("argv, message", [
    (["--leg", "30", "--weights", "fuel=1"], "unknown cost component 'fuel'"),
    (["--leg", "30", "--weights", "time_s"], "is not COMPONENT=NUMBER"),
    (["--leg", "30", "--runs", "1"], "--runs 1: give at least 2"),
    (["--leg", "-5"], "leg: must be a length in metres > 0"),
    (["--leg", "30", "--attack", "jam"], "--attack 'jam'"),
    (["missions/nope.json"], "file not found"),
])
def test_cli_calibrate_bad_input_is_one_line_and_writes_nothing(argv, message, tmp_path, capsys):
    out = tmp_path / "costs.json"
    rc, _, err = _cli(["calibrate", *argv, "-o", str(out)], capsys)
    assert rc == 2 and message in err and err.count("\n") == 1
    assert not out.exists() and not os.listdir(tmp_path)
    rc, _, err = _cli(["calibrate", "--leg", "30", "-o", str(tmp_path / "no" / "c.json")], capsys)
    assert rc == 2 and "no folder" in err
    rc, _, err = _cli(["plan", "missions/simple.json", "--stage-cost-from", str(out)], capsys)
    assert rc == 2 and "costs file not found" in err


def test_batch_calibrates_then_plans_with_the_measured_cost(tmp_path, monkeypatch):
    """A calibrate job runs before the others, writes its costs.json; a plan job reads it."""
    from mission.batch.files import load_batch, parse_batch
    from mission.batch.runner import run_batch

    shipped = load_batch("missions/batch-calibrate.toml")
    assert [j.action for j in shipped][:2] == ["calibrate", "plan"]
    assert {j.params.get("stage_cost_from") for j in shipped[1:]} == {shipped[0].params["costs"]}
    monkeypatch.chdir(tmp_path)
    batch = {"job": [
        {"name": "plan", "action": "plan", "roadmap": str(_MISSIONS / "simple.json"),
         "stage_cost_from": "c/costs.json"},
        # a 120 m leg: 12 s of flight, 0.2 s wall at x60, so that a relay switch slowed by CPU
        # load (tens of ms) leaves most of a defended leg defended
        {"name": "cal", "action": "calibrate", "leg": 120.0, "runs": 2, "speedup": 60.0,
         "costs": "c/costs.json", "vehicle": {"defend_speed_factor": 0.5}}]}
    os.makedirs("c")
    res = run_batch(parse_batch(batch, base_dir=str(tmp_path)), workers=0, out=str(tmp_path / "o"))
    plan, cal = res.rows
    assert (cal["status"], plan["status"]) == ("ok", "ok"), res.failures
    S = json.loads((tmp_path / "c" / "costs.json").read_text())["stage_cost"]
    assert cal["stage_cost"] == S and cal["S_D_NA"] > cal["S_ND_NA"]   # defending is slower
    from planner.calibrate import with_stage_cost
    from planner.route import solve

    assert plan["value"] == pytest.approx(solve(with_stage_cost(_MISSIONS / "simple.json", S)).value)


_MISSIONS = __import__("pathlib").Path(__file__).resolve().parent.parent / "missions"
