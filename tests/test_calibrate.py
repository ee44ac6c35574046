"""The measured stage-cost model (planner.calibrate): fit, confidence, latency correction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from planner.calibrate import (CELLS, DEFAULT_WEIGHTS, StageSample, calibration_from_dict,
                               fit_stage_cost, latency_adjusted, stage_cost_of)
from planner.edge_game import solve_edge_game
from planner.errors import RoadmapError


def _samples(S, n, rng, noise=1.0):
    """Stages whose only component is time, so that their cost is S[cell] + noise."""
    out = []
    for d, a in CELLS:
        mean = S[0 if d else 1][0 if a else 1]
        for x in rng.normal(mean, noise, n):
            out.append(StageSample(d, a, {"time_s": float(x)}))
    return out


def test_fit_recovers_a_known_matrix_within_its_interval():
    S = np.array([[30.0, 30.0], [70.0, 10.0]])
    rng = np.random.default_rng(3)
    inside = 0
    for _ in range(200):
        cal = fit_stage_cost(_samples(S, 12, rng, noise=2.0), weights={"time_s": 1.0})
        inside += int(np.all((cal.low <= S) & (S <= cal.high)))
    # four independent 95 % intervals: all four hold with probability 0.95^4 = 0.81
    assert 0.72 <= inside / 200 <= 0.90
    assert cal.runs.tolist() == [[12, 12], [12, 12]]


def test_interval_shrinks_with_more_runs_and_cost_model_weights():
    S = np.array([[30.0, 30.0], [70.0, 10.0]])
    few = fit_stage_cost(_samples(S, 4, np.random.default_rng(1)))
    many = fit_stage_cost(_samples(S, 400, np.random.default_rng(1)))
    assert np.all(many.high - many.low < few.high - few.low)
    c = {"time_s": 2.0, "energy": 100.0, "cross_track_m": 1.5, "undetected_s": 0.5}
    assert stage_cost_of(c) == pytest.approx(2.0 + 1.0 + 3.0 + 5.0)
    assert stage_cost_of(c, {"energy": 0.0}) == pytest.approx(2.0 + 3.0 + 5.0)
    assert DEFAULT_WEIGHTS["undetected_s"] > DEFAULT_WEIGHTS["time_s"]


def test_bad_calibration_input_is_one_line():
    with pytest.raises(RoadmapError, match="cell D,A: needs at least 2 flown stages, got 1"):
        fit_stage_cost([StageSample(True, True, {"time_s": 1.0})] +
                       [StageSample(d, a, {"time_s": 1.0}) for d, a in CELLS[1:] for _ in "ab"])
    with pytest.raises(RoadmapError, match="unknown cost component 'fuel'"):
        stage_cost_of({}, {"fuel": 1.0})
    with pytest.raises(RoadmapError, match="costs.json object"):
        calibration_from_dict({"S": 1}, "c.json")
    with pytest.raises(RoadmapError, match="latency fraction: must be in"):
        latency_adjusted([[30, 30], [70, 10]], 1.5)


def test_costs_json_plugs_into_the_planner():
    S = np.array([[30.0, 30.0], [70.0, 10.0]])
    cal = fit_stage_cost(_samples(S, 50, np.random.default_rng(0), noise=0.5))
    back = calibration_from_dict(cal.to_dict())
    assert np.allclose(back, cal.stage_cost)
    assert solve_edge_game(back, 4).value == pytest.approx(solve_edge_game(S, 4).value, rel=0.05)


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 1), st.floats(0, 100), st.floats(0, 100), st.floats(0, 100),
       st.integers(1, 6))
def test_latency_makes_defending_worth_less(f, da, nda, ndna, K):
    """Detection latency raises the defended attacked cell towards the undefended one, so the
    attacker's value can only grow with it (and f = 0 is the paper's instantaneous detection)."""
    S = np.array([[da, 30.0], [max(nda, da), ndna]])
    adj = latency_adjusted(S, f)
    assert adj[0, 0] == pytest.approx(da + f * (S[1, 0] - da))
    assert np.array_equal(latency_adjusted(S, 0.0), S)
    assert solve_edge_game(adj, K).value >= solve_edge_game(S, K).value - 1e-9


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 500.0), st.floats(1.0, 100.0), st.floats(0.0, 50.0))
def test_energy_proxy_is_v2_t_plus_climb(distance, duration, climb):
    """At constant speed v = d / T the proxy is v^2 T + g * climb; slower costs less kinetic
    work over the same distance, descending costs nothing."""
    from planner.calibrate import GRAVITY, energy_proxy

    v = distance / duration
    assert energy_proxy(distance, duration, climb) == pytest.approx(v * v * duration
                                                                    + GRAVITY * climb)
    assert energy_proxy(distance, 2 * duration) < energy_proxy(distance, duration)
    assert energy_proxy(distance, duration, -climb) == energy_proxy(distance, duration)
    assert np.isnan(energy_proxy(float("nan"), duration))


def test_costs_json_replaces_the_top_level_stage_cost_only(tmp_path):
    """``--stage-cost-from``: the edges without their own stage_cost get the measured S."""
    import json

    from planner.calibrate import load_costs, with_stage_cost

    rm = {"name": "r", "origin": {"lat": 0, "lon": 0, "alt": 0}, "altitude": 10,
          "stage_cost": [[1, 1], [2, 0]], "start": "A", "goal": "C",
          "nodes": [{"id": "A", "east": 0, "north": 0}, {"id": "B", "east": 100, "north": 0},
                    {"id": "C", "east": 200, "north": 0}],
          "edges": [{"from": "A", "to": "B", "stages": 2},
                    {"from": "B", "to": "C", "stages": 2, "stage_cost": [[1, 1], [2, 0]]}]}
    (tmp_path / "r.json").write_text(json.dumps(rm))
    (tmp_path / "c.json").write_text(json.dumps({"stage_cost": [[30, 30], [70, 10]]}))
    out = with_stage_cost(tmp_path / "r.json", load_costs(tmp_path / "c.json"))
    S = [np.asarray(out.stage_costs[i]).tolist() for i in out.cost_index]
    assert S == [[[30, 30], [70, 10]], [[1, 1], [2, 0]]]        # B-C keeps its own
    (tmp_path / "bad.json").write_text('{"stage_cost": [[1, 2], [3]]}')
    with pytest.raises(RoadmapError, match="bad.json: stage_cost"):
        load_costs(tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(RoadmapError, match="broken.json: malformed JSON at line 1"):
        load_costs(tmp_path / "broken.json")
