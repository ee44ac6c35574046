"""Tests of planner.edge_game and planner.edge_eval: the edge-game recursion with stopping state."""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.edge_game import (EdgeGameResult, best_response_value, edge_game_table,
                               edge_game_values, expected_cost, solve_edge_game)
from planner.errors import GameError
from planner.stage_game import solve_lp, solve_matrix_game, theorem1_policy

PAPER_S = np.array([[30.0, 30.0], [70.0, 10.0]])


# ------------------------------------------------------------------------------------------
# independent references
# ------------------------------------------------------------------------------------------
def brute_expected(S, Y, Z, L, cells, stop, nominal):
    """Expected payoff by enumerating every joint action path (no memo, literal stopping rule).

    S: (K, m, n); Y: (K, L, m); Z: (K, L, n). A stop-cell play is charged S^k and adds one
    detection; the L-th ends the game (then 0 or the nominal cost of every later stage).
    """
    K, m, n = S.shape

    def rec(k, l):
        if k == K:
            return 0.0
        total = 0.0
        for i in range(m):
            for j in range(n):
                p = Y[k, l, i] * Z[k, l, j]
                if p == 0.0:
                    continue
                cost = S[k, i, j]
                if (i, j) in cells:
                    if l + 1 == L:
                        tail = sum(S[kk][nominal] for kk in range(k + 1, K)) \
                            if stop == "mobility" else 0.0
                        total += p * (cost + tail)
                    else:
                        total += p * (cost + rec(k + 1, l + 1))
                else:
                    total += p * (cost + rec(k + 1, l))
        return total

    return rec(0, 0)


def fraction_edge_value(S, K):
    """Exact rational V_0 for an integer 2x2 S, L = 1, stop 'zero' (brute-force 2x2 Val)."""
    V = Fraction(0)
    for _ in range(K):
        a, b, c, d = (Fraction(int(S[0][0])), Fraction(int(S[0][1])) + V,
                      Fraction(int(S[1][0])) + V, Fraction(int(S[1][1])) + V)
        M = [[a, b], [c, d]]
        sad = [M[i][j] for i in range(2) for j in range(2)
               if M[i][j] >= max(M[i]) and M[i][j] <= min(M[0][j], M[1][j])]
        V = sad[0] if sad else (a * d - b * c) / (a - b - c + d)
    return V


def _tol(S, K, value):
    return 1e-9 * max(1.0, abs(value), K * float(np.abs(S).max()))


def _full(S, K):
    S = np.asarray(S, dtype=float)
    return np.broadcast_to(S, (K,) + S.shape) if S.ndim == 2 else S


# ------------------------------------------------------------------------------------------
# the issue's reference values
# ------------------------------------------------------------------------------------------
def test_issue_reference_values():
    assert abs(solve_edge_game(PAPER_S, 3).value - 73.92156862745) < 1e-9
    assert abs(solve_edge_game(PAPER_S, 6).value - 127.75981735886) < 1e-9
    # and exactly, in rationals: V_0(3) = 3770/51
    assert fraction_edge_value(PAPER_S, 3) == Fraction(3770, 51)
    assert abs(solve_edge_game(PAPER_S, 3).value - 3770 / 51) < 1e-12
    tab = edge_game_table(PAPER_S, 6)
    assert abs(tab.value(3) - 73.92156862745) < 1e-9
    assert abs(tab.value(6) - 127.75981735886) < 1e-9


def test_paper_game_structure():
    r = solve_edge_game(PAPER_S, 3)
    assert r.values.shape == (4,) and r.values[-1] == 0.0
    assert r.values.tolist() == pytest.approx([3770 / 51, 160 / 3, 30.0, 0.0])
    # last stage: pure saddle (D, A); the attacker's P(A) lies in the optimal set [1/3, 1]
    y, z = r.policy(3)
    assert y.tolist() == [1.0, 0.0] and 1 / 3 - 1e-12 <= z[0] <= 1.0
    assert r.defend.shape == r.attack.shape == (3,)
    assert r.defend[1] == pytest.approx(2 / 3)  # stage 2: y0 = (40 - 100)/(-90)
    # Corollary 1: both players start more passively the longer the edge
    tab = edge_game_table(PAPER_S, 10000)
    d1 = [tab.result(K).defend[0] for K in (10, 100, 1000, 10000)]
    a1 = [tab.result(K).attack[0] for K in (10, 100, 1000, 10000)]
    assert all(np.diff(d1) < 0) and all(np.diff(a1) < 0)
    assert d1[-1] < 0.05 and a1[-1] < 0.05


# ------------------------------------------------------------------------------------------
# hypothesis: equilibrium properties
# ------------------------------------------------------------------------------------------
@st.composite
def games(draw, square2=None):
    two = draw(st.booleans()) if square2 is None else square2
    m, n = (2, 2) if two else (draw(st.integers(1, 3)), draw(st.integers(1, 3)))
    K = draw(st.integers(1, 8))
    varying = draw(st.booleans())
    shape = (K, m, n) if varying else (m, n)
    elems = draw(st.sampled_from(["float", "int"]))
    if elems == "float":
        S = draw(arrays(float, shape, elements=st.floats(-100, 100)))
    else:
        S = draw(arrays(np.int64, shape, elements=st.integers(0, 9))).astype(float)
    L = draw(st.integers(1, 3))
    stop = draw(st.sampled_from(["zero", "mobility"]))
    cells = ((0, 0),)
    if draw(st.booleans()):
        all_cells = list(itertools.product(range(m), range(n)))
        cells = tuple(draw(st.lists(st.sampled_from(all_cells), min_size=1, max_size=3,
                                    unique=True)))
    return S, K, L, stop, cells


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(games(square2=True), games()))
def test_no_unilateral_deviation_gains(game):
    S, K, L, stop, cells = game
    opts = dict(detections=L, stop=stop, stop_cells=cells)
    r = solve_edge_game(S, K, **opts)
    assert r.stages == K and r.detections == L and r.values_by_detections.shape == (K + 1, L)
    Y, Z = r.defender_by_detections, r.attacker_by_detections
    tol = _tol(S, K, r.value)
    assert abs(expected_cost(S, Y, Z, **opts) - r.value) <= tol
    assert best_response_value(S, Y, "attacker", **opts) <= r.value + tol
    assert best_response_value(S, Z, "defender", **opts) >= r.value - tol
    # every V_k^l is the value of the subgame that starts there
    assert np.all(r.values_by_detections[-1] == 0.0)
    for y in (Y, Z):
        assert y.min() >= 0.0 and np.allclose(y.sum(axis=-1), 1.0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(games(), st.data())
def test_expected_cost_and_best_response_match_brute_force(game, data):
    S, K, L, stop, cells = game
    K = min(K, 3)
    S = _full(S, K)[:K] if np.ndim(S) == 3 else S
    Sk = np.ascontiguousarray(_full(S, K))
    m, n = Sk.shape[1:]
    opts = dict(detections=L, stop=stop, stop_cells=cells)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    Y = rng.dirichlet(np.ones(m), size=(K, L))
    Z = rng.dirichlet(np.ones(n), size=(K, L))
    nominal = (m - 1, n - 1)
    ref = brute_expected(Sk, Y, Z, L, set(cells), stop, nominal)
    tol = _tol(Sk, K, ref)
    assert abs(expected_cost(S, Y, Z, **opts) - ref) <= tol
    # best response by enumerating the responder's pure policies over the states (k, l)
    states = [(k, l) for k in range(K) for l in range(min(k + 1, L))]
    if len(states) * max(m, n) > 12:
        states = states[:4]  # keep the enumeration small; the rest play a fixed pure action
    best_att, best_def = -np.inf, np.inf
    for acts in itertools.product(range(n), repeat=len(states)):
        Zp = np.zeros((K, L, n))
        Zp[..., 0] = 1.0
        for (k, l), a in zip(states, acts):
            Zp[k, l] = np.eye(n)[a]
        best_att = max(best_att, brute_expected(Sk, Y, Zp, L, set(cells), stop, nominal))
    for acts in itertools.product(range(m), repeat=len(states)):
        Yp = np.zeros((K, L, m))
        Yp[..., 0] = 1.0
        for (k, l), a in zip(states, acts):
            Yp[k, l] = np.eye(m)[a]
        best_def = min(best_def, brute_expected(Sk, Yp, Z, L, set(cells), stop, nominal))
    full_states = len(states) == sum(min(k + 1, L) for k in range(K))
    br_att = best_response_value(S, Y, "attacker", **opts)
    br_def = best_response_value(S, Z, "defender", **opts)
    assert br_att >= best_att - tol and br_def <= best_def + tol
    if full_states:
        assert abs(br_att - best_att) <= tol and abs(br_def - best_def) <= tol


# ------------------------------------------------------------------------------------------
# tables and values for every K
# ------------------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(st.sampled_from([(2, 2), (3, 2), (2, 3)]), st.integers(1, 3),
       st.sampled_from(["zero", "mobility"]), st.data())
def test_table_and_values_agree_with_solve_for_every_K(shape, L, stop, data):
    S = data.draw(arrays(float, shape, elements=st.floats(-50, 50)))
    Kmax = 10
    opts = dict(detections=L, stop=stop)
    tab = edge_game_table(S, Kmax, **opts)
    vals = edge_game_values(S, Kmax, **opts)
    assert vals.shape == (Kmax + 1,) and vals[0] == 0.0 and tab.value(0) == 0.0
    assert np.array_equal(vals, tab.values)
    for K in range(1, Kmax + 1):
        r, t = solve_edge_game(S, K, **opts), tab.result(K)
        assert isinstance(t, EdgeGameResult)
        assert r.value == t.value == vals[K] == tab.value(K)
        for f in ("values", "defend", "attack", "defender", "attacker", "values_by_detections",
                  "defender_by_detections", "attacker_by_detections"):
            assert np.array_equal(getattr(r, f), getattr(t, f)), f
        # a time-varying S made of K copies is the same game
        tv = solve_edge_game(np.repeat(np.asarray(S)[None], K, axis=0), **opts)
        assert abs(tv.value - r.value) <= _tol(S, K, r.value)


def test_closed_form_equals_lp_recursion():
    rng = np.random.default_rng(7)
    for trial in range(40):
        S = rng.integers(0, 10, size=(2, 2)) if trial % 2 else rng.normal(size=(2, 2)) * 20
        K = int(rng.integers(1, 12))
        V = 0.0
        for _ in range(K):  # Eq. (V_k - lvl2) with the LP at every stage
            V = solve_lp(S + V * np.array([[0.0, 1.0], [1.0, 1.0]])).value
        r = solve_edge_game(S, K)
        assert abs(r.value - V) <= _tol(S, K, V)
        if trial % 2:
            assert abs(r.value - float(fraction_edge_value(S, K))) <= 1e-12 * max(1, abs(V))


def test_theorem1_recursion_in_the_paper_range():
    # r1 >= 1 > r2: the last stage is a saddle (value s11), Theorem 1 holds at every other stage
    for r1, r2, K in [(7 / 3, 1 / 3, 6), (1.0, 0.0, 20), (4.0, 0.9, 15)]:
        S = np.array([[1.0, 1.0], [r1, r2]])
        r = solve_edge_game(S, K)
        V = 1.0
        for k in range(K - 1, 0, -1):
            y, z, V = theorem1_policy(S, V)
            assert np.allclose(y, r.defender[k - 1], atol=1e-12)
            assert np.allclose(z, r.attacker[k - 1], atol=1e-12)
        assert abs(V - r.value) < 1e-12 * max(1, V)


def test_mxn_path_equals_2x2_path_on_embedded_game():
    rng = np.random.default_rng(3)
    for _ in range(10):
        S2 = rng.uniform(0, 100, size=(2, 2))
        S3 = np.full((3, 3), 2000.0)
        S3[:2, :2] = S2
        S3[:2, 2] = -1000.0  # a column the attacker never plays
        S3[2, 2] = 1000.0  # row 2 stays dominated for the defender
        K = int(rng.integers(1, 20))
        a = solve_edge_game(S2, K)
        b = solve_edge_game(S3, K, stop_cells=[(0, 0)], nominal=(1, 1))
        assert abs(a.value - b.value) <= _tol(S2, K, a.value)
        assert np.allclose(b.defender[:, 2], 0.0) and np.allclose(b.attacker[:, 2], 0.0)


@settings(max_examples=40, deadline=None)
@given(st.one_of(games(square2=True), games()))
def test_no_stop_reachable_is_sum_of_stage_values(game):
    S, K, L, stop, cells = game
    Sk = _full(S, K)
    ref = sum(solve_matrix_game(Sk[k]).value for k in range(K))
    tol = _tol(S, K, ref)
    # L > K detections can never be reached, and an empty stop set never stops
    assert abs(solve_edge_game(S, K, detections=K + 1, stop=stop).value - ref) <= tol
    assert abs(solve_edge_game(S, K, stop_cells=(), stop=stop).value - ref) <= tol


@settings(max_examples=40, deadline=None)
@given(arrays(float, (2, 2), elements=st.floats(0, 100)), st.integers(1, 3),
       st.sampled_from(["zero", "mobility"]))
def test_values_nondecreasing_in_K_for_nonnegative_costs(S, L, stop):
    v = edge_game_values(S, 30, detections=L, stop=stop)
    assert np.all(np.diff(v) >= -1e-9 * max(1.0, v.max()))


def test_mobility_stop_semantics():
    # after a stop the remaining stages cost s_nominal: all entries equal to s => the value is K s
    S = np.full((2, 2), 4.0)
    assert solve_edge_game(S, 7, stop="mobility").value == pytest.approx(28.0)
    # zero stop: the defender can end the game, but the attacker avoids (D, A): still K s
    assert solve_edge_game(S, 7, stop="zero").value == pytest.approx(28.0)
    # mobility stop value at least the zero-stop value when the nominal cost is >= 0
    for K in (1, 5, 30):
        assert solve_edge_game(PAPER_S, K, stop="mobility").value >= \
            solve_edge_game(PAPER_S, K).value - 1e-9
    # time-varying nominal costs are summed over the later stages only
    Sv = np.array([PAPER_S, PAPER_S + 5.0, PAPER_S * 2])
    r = solve_edge_game(Sv, stop="mobility")
    Y, Z = r.defender_by_detections, r.attacker_by_detections
    ref = brute_expected(Sv, Y, Z, 1, {(0, 0)}, "mobility", (1, 1))
    assert abs(r.value - ref) < 1e-9 * max(1.0, ref)


def test_policy_accessor():
    r = solve_edge_game(PAPER_S, 4, detections=2)
    y, z = r.policy(2, 1)
    assert np.array_equal(y, r.defender_by_detections[1, 1])
    assert np.array_equal(z, r.attacker_by_detections[1, 1])
    assert np.array_equal(r.policy(1)[0], r.defender[0])
    for bad in [(0, 0), (5, 0), (1, 2), (1, -1), (1.0, 0)]:
        with pytest.raises(GameError):
            r.policy(*bad)
    with pytest.raises(ValueError):
        r.values[0] = 1.0  # frozen arrays


# ------------------------------------------------------------------------------------------
# bad input
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    (dict(stage_cost=[[1.0, float("nan")], [0.0, 1.0]], stages=2), "finite"),
    (dict(stage_cost=[[1.0, float("inf")], [0.0, 1.0]], stages=2), "finite"),
    (dict(stage_cost=PAPER_S, stages=0), "stages"),
    (dict(stage_cost=PAPER_S, stages=-1), "stages"),
    (dict(stage_cost=PAPER_S, stages=2.5), "stages"),
    (dict(stage_cost=PAPER_S, stages=3.0), "stages"),
    (dict(stage_cost=PAPER_S, stages="3"), "stages"),
    (dict(stage_cost=PAPER_S, stages=True), "stages"),
    (dict(stage_cost=PAPER_S, stages=None), "stages"),
    (dict(stage_cost=PAPER_S, stages=3, stop="never"), "stop"),
    (dict(stage_cost=[1.0, 2.0], stages=3), "shape"),
    (dict(stage_cost=np.zeros((1, 2, 2, 2)), stages=1), "shape"),
    (dict(stage_cost=np.zeros((0, 2)), stages=1), "empty"),
    (dict(stage_cost=[["a", "b"]], stages=1), "real"),
    (dict(stage_cost=np.zeros((3, 2, 2)), stages=4), "does not match"),
    (dict(stage_cost=PAPER_S, stages=3, detections=0), "detections"),
    (dict(stage_cost=PAPER_S, stages=3, detections=1.5), "detections"),
    (dict(stage_cost=PAPER_S, stages=3, stop_cells=[(2, 0)]), "outside"),
    (dict(stage_cost=PAPER_S, stages=3, stop_cells=[(0, -1)]), "stop_cells"),
    (dict(stage_cost=PAPER_S, stages=3, stop_cells=[(0,)]), "stop_cells"),
    (dict(stage_cost=PAPER_S, stages=3, stop_cells=5), "stop_cells"),
    (dict(stage_cost=PAPER_S, stages=3, nominal=(0, 2)), "nominal"),
])
def test_bad_input_raises(kwargs, match):
    with pytest.raises(GameError, match=match):
        solve_edge_game(**kwargs)


def test_bad_input_other_functions():
    with pytest.raises(GameError, match="constant"):
        edge_game_table(np.zeros((3, 2, 2)), 3)
    with pytest.raises(GameError, match="max_stages"):
        edge_game_values(PAPER_S, 0)
    tab = edge_game_table(PAPER_S, 5)
    with pytest.raises(GameError, match="table holds"):
        tab.result(6)
    with pytest.raises(GameError, match="stages"):
        tab.result(0)
    r = solve_edge_game(PAPER_S, 3)
    with pytest.raises(GameError, match="player"):
        best_response_value(PAPER_S, r.defender, "referee")
    with pytest.raises(GameError, match="shape"):
        expected_cost(PAPER_S, r.defender[:, :1], r.attacker)
    with pytest.raises(GameError, match=r"expected shape \(4, 2\)"):
        expected_cost(np.zeros((4, 2, 2)), r.defender, r.attacker)
    with pytest.raises(GameError, match="probability"):
        expected_cost(PAPER_S, r.defender * 2, r.attacker)
    with pytest.raises(GameError, match="shape"):
        expected_cost(PAPER_S, r.defender, r.attacker[:2])


# ------------------------------------------------------------------------------------------
# long games
# ------------------------------------------------------------------------------------------
def test_table_of_1e5_stages_is_consistent():
    tab = edge_game_table(PAPER_S, 100_000)  # one pass (~0.15 s here; see bench/)
    assert tab.values.shape == (100_001,)
    assert tab.value(6) == solve_edge_game(PAPER_S, 6).value
    r = tab.result(100_000)
    assert r.defender.shape == (100_000, 2) and r.values[0] == tab.value(100_000)
    # r2 = 1/3 > 0: V_0 grows about linearly, like s22 K (Prop. 1's r2 K + O(log K))
    assert 10.0 * 100_000 < tab.value(100_000) < 10.0 * 100_000 * 1.01


def test_mxn_table_uses_support_reuse():
    S3 = np.array([[30.0, 30.0, 35.0], [70.0, 10.0, 40.0], [50.0, 20.0, 15.0]])
    tab = edge_game_table(S3, 2000, detections=2)
    r = tab.result(2000)
    tol = _tol(S3, 2000, r.value)
    # spot-check equilibrium of the long game
    opts = dict(detections=2)
    assert best_response_value(S3, r.defender_by_detections, "attacker", **opts) <= r.value + tol
    assert best_response_value(S3, r.attacker_by_detections, "defender", **opts) >= r.value - tol
