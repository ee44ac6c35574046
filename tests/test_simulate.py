"""Tests of mission.flight.simulate: sorties simulated without flying, and their cost accounting.

Reference values: the issue's numbers for the paper's simple network (W_NE, w_e for K = 3 and 6),
and otherwise quantities computed independently of mission.flight.simulate: the meta-game LP value
(route.value), the edge-game backward recursion (route.costs.attacked, solve_edge_game) and the
edge-game module's own forward evaluator (planner.edge_game.expected_cost).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner
from mission.flight.attacker import attack_distribution, equilibrium_attacker, fixed_attacker
from mission.flight.simulate import (expected_edge_cost, play_edge, play_stage, simulate,
                            stage_cost_of, stage_matrices)
from planner.edge_game import best_response_value, expected_cost, solve_edge_game
from planner.errors import GameError, RoadmapError

ROOT = Path(__file__).resolve().parents[1]
RUNS = 100_000
S_PAPER = [[30.0, 30.0], [70.0, 10.0]]
# the reference numbers (simple network, S = [[30, 30], [70, 10]])
W_NE_SIMPLE = 86.648285585169
W_K = {3: 73.92156862745, 6: 127.75981735886}


def _load(name: str):
    return planner.load_roadmap(ROOT / "missions" / name)


@pytest.fixture(scope="module")
def simple():
    return planner.solve(_load("simple.json"))


@pytest.fixture(scope="module")
def sparse():
    return planner.solve(_load("sparse10.json"))


def _close(mean: float, ref: float, stderr: float, sigmas: float = 3.0) -> bool:
    return abs(mean - ref) <= sigmas * stderr


def _usage(route) -> np.ndarray:
    """P(edge on the flown path), from the path mix alone."""
    p = np.clip(np.asarray(route.meta.path_probabilities, dtype=float), 0, None)
    p = p / p.sum()
    x = np.zeros(route.roadmap.n_edges)
    for q, edges in zip(p, route.meta.path_edges):
        x[list(edges)] += q
    return x


def _S(route, e: int) -> np.ndarray:
    rm = route.roadmap
    return np.asarray(rm.stage_costs[int(rm.cost_index[e])], dtype=float)


def _policy(game, policy: str) -> np.ndarray:
    """The attacker's (K, L, n) behavioral policy, built here from the game's arrays."""
    Z = np.array(game.attacker_by_detections, dtype=float)
    if policy != "equilibrium":
        Z[:] = 0.0
        Z[..., 0 if policy == "always" else -1] = 1.0
    return Z


def _fixed_reference(route, e: int, policy: str) -> float:
    """E[cost] against an attacker on edge e with ``policy``: W-matrix column e with w_e replaced
    by the edge-game module's forward evaluation of (y*, policy)."""
    g = route.edge_game(e)
    J = expected_cost(_S(route, e), g.defender_by_detections, _policy(g, policy),
                      detections=g.detections, stop=g.stop)
    x = _usage(route)
    m = np.asarray(route.costs.nominal, dtype=float)
    return float(x @ m + x[e] * (J - m[e]))


# -- the paper's accounting against the equilibrium attacker --------------------------------------
def test_simple_network_mean_is_w_ne(simple):
    assert simple.value == pytest.approx(W_NE_SIMPLE, rel=1e-9)
    res = simulate(simple, RUNS, seed=1)
    assert res.runs == RUNS and res.costs.shape == (RUNS,) and res.accounting == "paper"
    assert res.expected_cost == pytest.approx(W_NE_SIMPLE, rel=1e-9)
    assert _close(res.mean_cost, W_NE_SIMPLE, res.stderr)
    assert res.stderr == pytest.approx(res.costs.std(ddof=1) / math.sqrt(RUNS))
    assert res.predicted_cost == pytest.approx(W_NE_SIMPLE, rel=1e-9)
    rm = simple.roadmap
    checked = 0
    for es in res.edges:
        K = int(rm.stages[es.edge])
        assert es.attacked_cost == pytest.approx(W_K[K], rel=1e-9)
        assert es.nominal_cost == pytest.approx(10.0 * K)
        if es.attacked_runs >= 2000:
            checked += 1
            assert _close(es.mean_attacked_cost, W_K[K], es.stderr), es
    assert checked >= 2


@pytest.mark.parametrize("name", ["sparse10", "timevarying", "two-detections"])
def test_mission_mean_and_edges(name, request):
    """sparse10 (the paper's Fig. large_network), a time-varying S^k, and L = 2 with B = 2."""
    route = request.getfixturevalue("sparse") if name == "sparse10" else \
        planner.solve(_load(f"{name}.json"))
    res = simulate(route, RUNS, seed=2)
    assert _close(res.mean_cost, route.value, res.stderr)
    assert res.predicted_cost == pytest.approx(route.value, rel=1e-9)
    x = _usage(route)
    checked = 0
    for es in res.edges:
        assert es.flown_runs == pytest.approx(RUNS * x[es.edge], abs=5 * math.sqrt(RUNS) + 1)
        assert es.attacked_cost == pytest.approx(float(route.costs.attacked[es.edge]))
        if es.attacked_runs >= 1000:
            checked += 1
            assert _close(es.mean_attacked_cost, es.attacked_cost, es.stderr), es
        if es.attacked_runs == 0:
            assert math.isnan(es.mean_attacked_cost)
    assert checked >= 2
    # edges on no path of the mix and in no attack set are not reported
    listed = {es.edge for es in res.edges}
    assert listed == {e for p in route.meta.path_edges for e in p} | \
        {e for a in route.meta.attacks for e in a}


def test_paths_are_drawn_like_route_sample(sparse):
    res = simulate(sparse, RUNS, seed=4)
    p = np.asarray(sparse.meta.path_probabilities, dtype=float)
    p = np.clip(p, 0, None) / np.clip(p, 0, None).sum()
    counts = np.bincount(res.path_index, minlength=p.size)
    assert np.all(np.abs(counts - RUNS * p) <= 4.5 * np.sqrt(RUNS * p * (1 - p)) + 1e-9)
    q = np.asarray(sparse.meta.attack_probabilities, dtype=float)
    q = np.clip(q, 0, None) / np.clip(q, 0, None).sum()
    counts = np.bincount(res.attack_index, minlength=q.size)
    assert np.all(np.abs(counts - RUNS * q) <= 4.5 * np.sqrt(RUNS * q * (1 - q)) + 1e-9)
    # a sortie whose path is not attacked costs exactly the nominal cost of its path
    m = np.asarray(sparse.costs.nominal)
    nominal = np.array([m[list(e)].sum() for e in sparse.meta.path_edges])
    hit = np.array([[bool(set(a) & set(p)) for a in sparse.meta.attacks]
                    for p in sparse.meta.path_edges])[res.path_index, res.attack_index]
    assert (~hit).sum() > 0
    np.testing.assert_allclose(res.costs[~hit], nominal[res.path_index[~hit]], rtol=1e-12)


# -- fixed (non-equilibrium) attackers ------------------------------------------------------------
@pytest.mark.parametrize("name", ["simple", "sparse"])
@pytest.mark.parametrize("policy", ["always", "never", "equilibrium"])
def test_fixed_attackers_cannot_beat_w_ne(name, policy, request):
    route = request.getfixturevalue(name)
    rm = route.roadmap
    w_ne = route.value
    strict = 0
    for e in range(rm.n_edges):
        u, v = rm.edge_nodes(e)
        res = simulate(route, RUNS // 4, seed=10 + e, attack_edge=(u, v), attack_policy=policy)
        assert res.attacker == f"fixed {u}-{v} {policy}"
        ref = _fixed_reference(route, e, policy)
        assert ref <= w_ne * (1 + 1e-9)                  # the equilibrium guarantee
        assert res.predicted_cost == pytest.approx(ref, rel=1e-9, abs=1e-9)
        assert res.mean_cost <= w_ne + 3 * res.stderr
        assert _close(res.mean_cost, ref, res.stderr, 3.5), (e, policy, res.mean_cost, ref)
        strict += ref < w_ne - 1e-6
    if name == "sparse":
        assert strict >= 1  # some deviations really lose (not all edges are indifferent)


def test_fixed_attacker_object_equals_shorthand(simple):
    a = simulate(simple, 5000, seed=3, attack_edge=("S", "T"), attack_policy="always")
    ss_att = np.random.SeedSequence(3).spawn(2)[1]
    b = simulate(simple, 5000, seed=3,
                 attacker=fixed_attacker(simple, ("S", "T"), "always", seed=ss_att))
    assert np.array_equal(a.costs, b.costs)


# -- detections and stop modes --------------------------------------------------------------------
@pytest.mark.parametrize("detections,stop", [(2, "zero"), (1, "mobility"), (2, "mobility"),
                                             (3, "zero")])
def test_detection_and_stop_variants_match_the_edge_game(detections, stop):
    rm = _load("simple.json")
    route = planner.solve(rm, detections=detections, stop=stop)
    for e in range(rm.n_edges):
        g = route.edge_game(e)
        assert (g.detections, g.stop) == (detections, stop)
        ref = solve_edge_game(S_PAPER, int(rm.stages[e]), detections=detections, stop=stop).value
        assert route.costs.attacked[e] == pytest.approx(ref, rel=1e-9)
    res = simulate(route, RUNS, seed=15)
    assert _close(res.mean_cost, route.value, res.stderr)
    checked = 0
    for es in res.edges:
        assert es.predicted_attacked_cost == pytest.approx(es.attacked_cost, rel=1e-9)
        if es.attacked_runs >= 2000:
            checked += 1
            assert _close(es.mean_attacked_cost, es.attacked_cost, es.stderr), es
    assert checked >= 1
    # against z* the defender is indifferent; "always" exposes which y_k*(l) it plays after l
    # detections (a defender stuck at y_k*(0) would average ~108 on S-T here, not ~162)
    e = rm.edge_index("S", "T")
    res = simulate(route, RUNS // 2, seed=16, attack_edge=rm.edge_nodes(e),
                   attack_policy="always")
    ref = _fixed_reference(route, e, "always")
    assert ref <= route.value * (1 + 1e-9)
    assert _close(res.mean_cost, ref, res.stderr)


def test_mobility_tail_is_charged_after_the_stop():
    rm = _load("simple.json")
    e = rm.edge_index("S", "T")
    u, v = rm.edge_nodes(e)
    J = {}
    for stop in ("zero", "mobility"):
        route = planner.solve(rm, stop=stop)
        res = simulate(route, 20000, seed=6, attack_edge=(u, v), attack_policy="always")
        es = next(s for s in res.edges if s.edge == e)
        g = route.edge_game(e)
        J[stop] = expected_cost(_S(route, e), g.defender_by_detections, _policy(g, "always"),
                                detections=1, stop=stop)
        assert es.predicted_attacked_cost == pytest.approx(J[stop], rel=1e-9)
        assert _close(es.mean_attacked_cost, J[stop], es.stderr, 3.5)
    # always attacking, the stop comes early: the zero mode then pays nothing, mobility 10/stage
    assert J["mobility"] > J["zero"] + 1.0


# -- the field accounting -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["simple", "sparse"])
def test_field_accounting(name, request):
    route = request.getfixturevalue(name)
    res = simulate(route, RUNS, seed=7, accounting="field")
    paper = simulate(route, RUNS, seed=7)
    assert res.accounting == "field" and res.to_dict()["accounting"] == "field"
    x = _usage(route)
    a = np.asarray(route.meta.attack_marginals, dtype=float)
    ref = 0.0
    for e in np.flatnonzero(x):
        g = route.edge_game(int(e))
        free = expected_cost(_S(route, e), g.defender_by_detections, _policy(g, "never"),
                             detections=g.detections, stop=g.stop)  # y* against no attack
        ref += x[e] * (a[e] * route.costs.attacked[e] + (1 - a[e]) * free)
    assert res.predicted_cost == pytest.approx(ref, rel=1e-9)
    assert _close(res.mean_cost, ref, res.stderr)
    assert ref > route.value  # defending where nobody attacks costs S[D, NA] > S[ND, NA]
    assert res.mean_cost > paper.mean_cost


# -- reproducibility ------------------------------------------------------------------------------
def test_same_seed_same_result_different_seed_differs(sparse):
    a = simulate(sparse, 20000, seed=8)
    b = simulate(sparse, 20000, seed=8)
    c = simulate(sparse, 20000, seed=9)
    for f in ("costs", "path_index", "attack_index"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert a.mean_cost == b.mean_cost and a.to_dict()["edges"] == b.to_dict()["edges"]
    assert not np.array_equal(a.costs, c.costs)
    d = simulate(sparse, 20000, seed=8, attacker=equilibrium_attacker(sparse, 99))
    e = simulate(sparse, 20000, seed=8, attacker=equilibrium_attacker(sparse, 99))
    assert np.array_equal(d.costs, e.costs) and np.array_equal(d.path_index, a.path_index)
    assert not np.array_equal(d.attack_index, a.attack_index)
    g1, g2 = (simulate(sparse, 2000, seed=np.random.default_rng(5)) for _ in range(2))
    assert np.array_equal(g1.costs, g2.costs)  # a Generator seed is spawned, not shared


# -- the scalar version ---------------------------------------------------------------------------
def test_play_edge_scalar_matches_w_e():
    g = solve_edge_game(S_PAPER, 3)
    rng_d, rng_a = np.random.default_rng(1), np.random.default_rng(2)
    totals = np.array([sum(r.cost for r in play_edge(rng_d, rng_a, g, S_PAPER, True))
                       for _ in range(8000)])
    se = totals.std(ddof=1) / math.sqrt(totals.size)
    assert _close(totals.mean(), W_K[3], se)


@pytest.mark.parametrize("stop", ["zero", "mobility"])
def test_play_edge_records(stop):
    S = np.array(S_PAPER)
    g = solve_edge_game(S, 6, detections=2, stop=stop)
    rng_d, rng_a = np.random.default_rng(3), np.random.default_rng(4)
    saw_stop = False
    for _ in range(300):
        recs = play_edge(rng_d, rng_a, g, S, True, attack_policy="always")
        assert [r.stage for r in recs] == list(range(1, 7))
        l = 0
        for k, r in enumerate(recs):
            y = g.defender_by_detections[k, min(l, 1)]
            assert r.detections == l and r.attacked
            if r.active:
                assert r.defend_probability == pytest.approx(y[0])
                assert r.defend == (r.draw < y[0]) and r.attack  # "always" attacks
                assert r.cost == stage_cost_of(S, k + 1, r.defend, r.attack)
                assert r.detected == (r.defend and r.attack)
            else:
                saw_stop = True
                assert l == 2 and not r.detected and math.isnan(r.draw)
                assert r.cost == (0.0 if stop == "zero" else 10.0)
            l += r.detected
        assert l <= 2
    assert saw_stop


def test_play_edge_unattacked_paper_and_field():
    S = np.array(S_PAPER)
    g = solve_edge_game(S, 4)
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    recs = play_edge(rng, None, g, S, False)
    assert [r.cost for r in recs] == [10.0] * 4 and not any(r.defend for r in recs)
    assert rng.bit_generator.state == state  # the paper's accounting draws nothing
    totals = [sum(r.cost for r in play_edge(rng, None, g, S, False, accounting="field"))
              for _ in range(4000)]
    ref = float(np.sum(g.defender[:, 0] * 30 + g.defender[:, 1] * 10))
    se = np.std(totals, ddof=1) / math.sqrt(len(totals))
    assert _close(float(np.mean(totals)), ref, se, 3.5)
    r = play_stage(rng, None, g, S, 4, attacked=False, accounting="field")
    assert r.defend and r.cost == 30.0  # last stage: y_K* = (1, 0), defend surely


def test_stage_cost_of():
    S = np.array(S_PAPER)
    assert stage_cost_of(S, 1, True, True) == 30.0
    assert stage_cost_of(S, 9, True, False) == 30.0
    assert stage_cost_of(S, 2, False, True) == 70.0
    assert stage_cost_of(S, 3, False, False) == 10.0
    T = np.stack([S, S + 1, S + 2])
    assert stage_cost_of(T, 3, False, True) == 72.0
    with pytest.raises(GameError, match=r"stage k must be in 1\.\.3"):
        stage_cost_of(T, 4, True, True)
    with pytest.raises(GameError, match="2 x 2"):
        stage_cost_of(np.ones((3, 2)), 1, True, True)
    assert stage_matrices(S, 5).shape == (5, 2, 2)
    with pytest.raises(GameError, match="expected an"):
        stage_matrices(T, 4)


# -- equilibrium properties of the accounting (hypothesis) ----------------------------------------
_entry = st.integers(0, 100).map(float)


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 3), st.integers(2, 3), st.integers(1, 7), st.integers(1, 3),
       st.sampled_from(["zero", "mobility"]), st.booleans(), st.data())
def test_accounting_is_the_edge_game_value(m, n, K, L, stop, varying, data):
    shape = (K, m, n) if varying else (m, n)
    S = np.array(data.draw(st.lists(_entry, min_size=int(np.prod(shape)),
                                    max_size=int(np.prod(shape))))).reshape(shape)
    g = solve_edge_game(S, K, detections=L, stop=stop)
    tol = 1e-9 * max(1.0, abs(g.value), float(np.abs(S).max()))
    # the simulated accounting's expectation is exactly V_0 (Eq. V_k - lvl1)
    assert abs(expected_edge_cost(g, S) - g.value) <= tol
    for policy in ("always", "never"):
        J = expected_edge_cost(g, S, attack_policy=policy)
        ref = expected_cost(S, g.defender_by_detections, _policy(g, policy),
                            detections=L, stop=stop)
        assert abs(J - ref) <= tol
        assert J <= g.value + tol  # no unilateral deviation of the attacker gains
    assert best_response_value(S, g.defender_by_detections, "attacker", detections=L,
                               stop=stop) <= g.value + tol
    nominal = S[..., -1, -1]
    assert expected_edge_cost(g, S, attacked=False) == pytest.approx(
        float(nominal.sum() if varying else K * nominal))


def test_play_edge_time_varying_and_mxn():
    S = np.array([[[5.0, 9.0, 4.0], [6.0, 8.0, 3.0], [9.0, 7.0, 1.0]]] * 2
                 + [[[2.0, 9.0, 4.0], [6.0, 3.0, 3.0], [9.0, 9.0, 1.0]]])
    g = solve_edge_game(S, detections=1)
    rng_d, rng_a = np.random.default_rng(8), np.random.default_rng(9)
    totals = np.array([sum(r.cost for r in play_edge(rng_d, rng_a, g, S, True))
                       for _ in range(6000)])
    se = totals.std(ddof=1) / math.sqrt(totals.size)
    assert _close(totals.mean(), g.value, se, 3.5)
    assert attack_distribution(g, 3).shape == (1, 3)


# -- API contract and errors ----------------------------------------------------------------------
def test_to_dict_contract(simple):
    res = simulate(simple, 2000, seed=11)
    d = res.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text) == d
    assert {"runs", "mean_cost", "stderr", "expected_cost", "edges"} <= set(d)
    assert d["runs"] == 2000 and d["mean_cost"] == res.mean_cost
    for row, es in zip(d["edges"], res.edges):
        assert {"from", "to", "attacked_runs", "mean_attacked_cost", "attacked_cost"} <= set(row)
        assert (row["from"], row["to"]) == simple.roadmap.edge_nodes(es.edge)
    assert res.seconds > 0


def test_errors(simple):
    with pytest.raises(GameError, match="runs: must be a positive integer"):
        simulate(simple, 0)
    with pytest.raises(GameError, match="runs"):
        simulate(simple, 2.5)
    with pytest.raises(GameError, match="seed: must be"):
        simulate(simple, 10, seed=-1)
    with pytest.raises(GameError, match="accounting: must be 'paper' or 'field'"):
        simulate(simple, 10, accounting="both")
    with pytest.raises(GameError, match="either attacker or attack_edge"):
        simulate(simple, 10, attacker=equilibrium_attacker(simple, 1), attack_edge=("S", "T"))
    with pytest.raises(RoadmapError):
        simulate(simple, 10, attack_edge=("S", "nowhere"))
    with pytest.raises(GameError, match="attack policy"):
        simulate(simple, 10, attack_edge=("S", "T"), attack_policy="sometimes")
    g = solve_edge_game(S_PAPER, 3)
    with pytest.raises(GameError, match=r"stage: must be in 1\.\.3"):
        play_stage(np.random.default_rng(), None, g, S_PAPER, 4)
