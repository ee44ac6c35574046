"""Tests of mission.flight.attacker: attack sets and per-stage attack actions drawn by the attacker."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner
from mission.flight.attacker import (ATTACK_POLICIES, Attacker, attack_distribution,
                              equilibrium_attacker, fixed_attacker, nominal_cell, sample_actions,
                              stop_mask)
from planner.edge_game import solve_edge_game
from planner.errors import GameError, RoadmapError

ROOT = Path(__file__).resolve().parents[1]
S_PAPER = [[30.0, 30.0], [70.0, 10.0]]


@pytest.fixture(scope="module")
def simple():
    return planner.solve(planner.load_roadmap(ROOT / "missions" / "simple.json"))


@pytest.fixture(scope="module")
def sparse():
    return planner.solve(planner.load_roadmap(ROOT / "missions" / "sparse10.json"))


def _within_binomial(counts: np.ndarray, probs: np.ndarray, n: int, sigmas: float = 4.5) -> bool:
    sd = np.sqrt(n * probs * (1 - probs))
    return bool(np.all(np.abs(counts - n * probs) <= sigmas * sd + 1e-12))


# -- attack sets --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["simple", "sparse"])
def test_equilibrium_attacker_draws_the_meta_game_mix(name, request):
    route = request.getfixturevalue(name)
    att = equilibrium_attacker(route, seed=3)
    assert att.policy == "equilibrium"
    assert att.attacks == tuple(tuple(int(e) for e in a) for a in route.meta.attacks)
    n = 100_000
    idx = att.draw_sets(n)
    counts = np.bincount(idx, minlength=len(att.attacks))
    assert _within_binomial(counts, att.probabilities, n)
    # marginals P(e attacked) agree with the meta-game's own attack marginals
    np.testing.assert_allclose(att.marginals(route.roadmap.n_edges),
                               np.asarray(route.meta.attack_marginals), atol=1e-9)


def test_attacker_probabilities_are_normalised_and_validated():
    rng = np.random.default_rng(0)
    att = Attacker(attacks=((0,), (1,)), probabilities=np.array([1.0, 3.0 - 1e-13]),
                   policy="always", rng=rng)
    assert att.probabilities.sum() == pytest.approx(1.0, abs=1e-15)
    with pytest.raises(GameError, match="one probability per attack set"):
        Attacker(attacks=((0,),), probabilities=np.array([0.5, 0.5]), policy="always", rng=rng)
    with pytest.raises(GameError, match="positive sum"):
        Attacker(attacks=((0,),), probabilities=np.array([np.nan]), policy="always", rng=rng)
    with pytest.raises(GameError, match="attack policy"):
        Attacker(attacks=((0,),), probabilities=np.ones(1), policy="sometimes", rng=rng)


def test_fixed_attacker_targets_one_edge(simple):
    rm = simple.roadmap
    e = rm.edge_index("S", "T")
    for u, v in (("S", "T"), ("T", "S")):  # undirected roadmap: either order
        att = fixed_attacker(simple, (u, v), "never", seed=1)
        assert att.attacks == ((e,),)
        assert att.policy == "never"
        assert np.all(att.draw_sets(50) == 0)
        assert att.draw_set() == (e,)
    assert np.array_equal(att.sets_containing(e), [True])
    assert not att.sets_containing(rm.edge_index("S", 1)).any()
    assert att.marginals(rm.n_edges)[e] == 1.0
    assert "S-T" in fixed_attacker(simple, ("S", "T"), "always").name


def test_fixed_attacker_errors_name_the_problem(simple):
    with pytest.raises(RoadmapError) as exc:
        fixed_attacker(simple, ("S", "Q"))
    assert "Q" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(GameError, match="attack policy: must be one of"):
        fixed_attacker(simple, ("S", "T"), "sometimes")
    with pytest.raises(GameError, match="pair of node ids"):
        fixed_attacker(simple, "S")


# -- per-stage play -----------------------------------------------------------------------------
def test_attack_distribution_per_policy():
    g = solve_edge_game(S_PAPER, 6, detections=2)
    for k in range(1, 7):
        eq = attack_distribution(g, k, "equilibrium")
        np.testing.assert_array_equal(eq, g.attacker_by_detections[k - 1])
        assert eq.shape == (2, 2)
        np.testing.assert_array_equal(attack_distribution(g, k, "always"), [[1, 0], [1, 0]])
        np.testing.assert_array_equal(attack_distribution(g, k, "never"), [[0, 1], [0, 1]])
    for bad in (0, 7):
        with pytest.raises(GameError, match=r"stage: must be in 1\.\.6"):
            attack_distribution(g, bad)
    with pytest.raises(GameError, match="attack policy"):
        attack_distribution(g, 1, "random")


def test_draw_actions_follow_the_policy_per_detection_count():
    g = solve_edge_game(S_PAPER, 6, detections=2)
    k = 3
    z = g.attacker_by_detections[k - 1, :, 0]  # P(A) with 0 and 1 detections so far
    assert abs(z[0] - z[1]) > 0.01  # the two counts really play differently
    att = Attacker(attacks=((0,),), probabilities=np.ones(1), policy="equilibrium",
                   rng=np.random.default_rng(7))
    n = 200_000
    l = np.repeat([0, 1], n // 2)
    j = att.draw_actions(g, k, l)
    for c in (0, 1):
        freq = np.mean(j[l == c] == 0)
        assert abs(freq - z[c]) <= 4.5 * np.sqrt(z[c] * (1 - z[c]) / (n // 2))
    # detections >= L are clipped to the last count (the attack is disabled there anyway)
    assert att.draw_actions(g, k, np.array([5, 9])).shape == (2,)
    # scalar version: (action, P(attack), draw) and consistent with the draw
    a, p, u = att.draw_action(g, k, 1)
    assert p == pytest.approx(z[1]) and (a == 0) == (u < z[1])
    always = Attacker(attacks=((0,),), probabilities=np.ones(1), policy="always",
                      rng=np.random.default_rng(7))
    assert np.all(always.draw_actions(g, k, np.zeros(100, dtype=int)) == 0)
    never = Attacker(attacks=((0,),), probabilities=np.ones(1), policy="never",
                     rng=np.random.default_rng(7))
    assert np.all(never.draw_actions(g, k, np.zeros(100, dtype=int)) == 1)


def test_attacker_reproducible_per_seed(simple):
    a1, a2, a3 = (equilibrium_attacker(simple, s) for s in (11, 11, 12))
    d1, d2, d3 = (a.draw_sets(1000) for a in (a1, a2, a3))
    assert np.array_equal(d1, d2)
    g = simple.edge_game(0)
    l = np.zeros(1000, dtype=int)
    x1, x2, x3 = (a.draw_actions(g, 1, l) for a in (a1, a2, a3))
    assert np.array_equal(x1, x2)
    assert not (np.array_equal(d1, d3) and np.array_equal(x1, x3))


def test_sample_actions_inverse_cdf():
    p = np.array([0.2, 0.5, 0.3])
    assert sample_actions(p, np.array(0.0)) == 0
    assert sample_actions(p, np.array(0.1999)) == 0
    assert sample_actions(p, np.array(0.2)) == 1
    assert sample_actions(p, np.array(0.7)) == 2
    assert sample_actions(p, np.array(0.99999)) == 2
    rows = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    np.testing.assert_array_equal(sample_actions(rows, np.array([0.9, 0.0, 0.49])), [0, 1, 0])
    u = np.random.default_rng(0).random(300_000)
    counts = np.bincount(sample_actions(np.broadcast_to(p, (u.size, 3)), u), minlength=3)
    assert _within_binomial(counts, p, u.size)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=1, max_size=6).filter(lambda w: sum(w) > 0.1),
       st.lists(st.floats(0, 1, exclude_max=True), min_size=1, max_size=50))
def test_sample_actions_never_picks_impossible_actions(weights, draws):
    p = np.asarray(weights) / sum(weights)
    a = sample_actions(np.broadcast_to(p, (len(draws), p.size)), np.asarray(draws))
    assert a.min() >= 0 and a.max() < p.size
    assert np.all(p[a] > 0)


def test_stop_mask_and_nominal_cell_defaults_and_overrides():
    g = solve_edge_game(S_PAPER, 3)
    np.testing.assert_array_equal(stop_mask(g, (2, 2)), [[True, False], [False, False]])
    assert nominal_cell(g, (2, 2)) == (1, 1)
    S3 = [[5.0, 9.0, 4.0], [6.0, 8.0, 3.0], [9.0, 9.0, 1.0]]
    g3 = solve_edge_game(S3, 4, stop_cells=((0, 0), (1, 1)), nominal=(2, 2))
    np.testing.assert_array_equal(np.argwhere(stop_mask(g3, (3, 3))), [[0, 0], [1, 1]])
    assert nominal_cell(g3, (3, 3)) == (2, 2)

    class Bare:  # an object without the optional attributes gets the paper's defaults
        pass
    assert nominal_cell(Bare(), (3, 2)) == (2, 1)
    assert stop_mask(Bare(), (3, 2)).sum() == 1


def test_attacker_to_dict_names_edges(simple):
    att = fixed_attacker(simple, ("S", "T"), "always")
    d = att.to_dict(simple.roadmap)
    assert d["policy"] == "always"
    assert d["attacks"] == [{"edges": [["S", "T"]], "probability": 1.0}]
    assert set(ATTACK_POLICIES) == {"equilibrium", "always", "never"}
