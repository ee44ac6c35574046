"""Tests of planner.stage_game: m x n LP, exact 2 x 2 solver, Theorem 1 (and its errata)."""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.errors import GameError
from planner.stage_game import (StageGameResult, solve_2x2, solve_lp, solve_matrix_game,
                                solve_on_support, theorem1_policy)

SET = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _tol(A, value):
    return 1e-9 * max(1.0, abs(value), float(np.abs(A).max()))


def assert_equilibrium(A, res: StageGameResult):
    """(y, z) is an equilibrium of A with value res.value (to 1e-9 relative)."""
    A = np.asarray(A, dtype=float)
    y, z = res.defender, res.attacker
    assert y.shape == (A.shape[0],) and z.shape == (A.shape[1],)
    for p in (y, z):
        assert p.min() >= 0.0 and abs(p.sum() - 1.0) <= 1e-12
    tol = _tol(A, res.value)
    assert np.max(y @ A) <= res.value + tol  # the attacker cannot gain against y
    assert np.min(A @ z) >= res.value - tol  # the defender cannot gain against z


def _brute_pure_saddle(A):
    """Independent: is there a cell that is a row max and a column min (ties count)?"""
    A = np.asarray(A)
    return any(A[i, j] >= A[i].max() and A[i, j] <= A[:, j].min()
               for i in range(A.shape[0]) for j in range(A.shape[1]))


shapes = st.tuples(st.integers(1, 6), st.integers(1, 6))
real_matrices = shapes.flatmap(lambda s: arrays(float, s, elements=st.floats(-1e3, 1e3)))
int_matrices = shapes.flatmap(lambda s: arrays(np.int64, s, elements=st.integers(-3, 3)))


@st.composite
def two_scale_matrices(draw):
    """Entries 0 or 1e6 plus O(1) noise: the LP's 1e-7 tolerances are too coarse here."""
    s = draw(shapes)
    big = draw(arrays(np.int64, s, elements=st.integers(0, 1)))
    noise = draw(arrays(float, s, elements=st.floats(-1.0, 1.0)))
    return big * 1e6 + noise


any_matrix = st.one_of(real_matrices, int_matrices, two_scale_matrices())


# ------------------------------------------------------------------------------------------
# equilibrium properties
# ------------------------------------------------------------------------------------------
@SET
@given(any_matrix)
def test_matrix_game_is_equilibrium(A):
    assert_equilibrium(A, solve_matrix_game(A))


@settings(max_examples=80, deadline=None)
@given(any_matrix)
def test_lp_is_equilibrium_for_any_shape(A):
    res = solve_lp(A)
    assert res.method == "lp"
    assert_equilibrium(A, res)


two_by_two = st.one_of(arrays(float, (2, 2), elements=st.floats(-1e4, 1e4)),
                       arrays(np.int64, (2, 2), elements=st.integers(-2, 2)))


@settings(max_examples=300, deadline=None)
@given(two_by_two)
def test_2x2_matches_lp_and_is_equilibrium(A):
    fast, lp = solve_2x2(A), solve_lp(A)
    assert_equilibrium(A, fast)
    assert abs(fast.value - lp.value) <= _tol(A, lp.value)
    if _brute_pure_saddle(A):  # (near-ties within 1e-12 relative may also count as saddles)
        assert fast.method == "saddle"
    if fast.method == "closed-form":
        assert 0.0 < fast.defender[0] < 1.0 and 0.0 < fast.attacker[0] < 1.0


def test_2x2_reference_games():
    # matching pennies (payoff to the column player): value 0, both mix 1/2
    r = solve_2x2([[1, -1], [-1, 1]])
    assert r.method == "closed-form" and r.value == 0.0
    assert np.allclose(r.defender, 0.5) and np.allclose(r.attacker, 0.5)
    # [[3, 1], [2, 4]]: y0 = (4-2)/4 = 1/2, z0 = (4-1)/4 = 3/4, value = 5/2
    r = solve_2x2(np.array([[3.0, 1.0], [2.0, 4.0]]))
    assert r.value == pytest.approx(2.5, abs=1e-15)
    assert r.defender.tolist() == pytest.approx([0.5, 0.5]) and r.attacker[0] == 0.75
    # all entries equal: every pair is optimal; a pure saddle is returned
    r = solve_2x2([[7, 7], [7, 7]])
    assert r.method == "saddle" and r.value == 7.0
    # zero denominator a - b - c + d = 0 => a saddle exists
    A = [[1, 2], [3, 4]]
    assert 1 - 2 - 3 + 4 == 0
    r = solve_2x2(A)
    assert r.method == "saddle" and r.value == 2.0  # row 0 (min), column 1 (max)
    assert_equilibrium(A, r)


def test_rock_paper_scissors_lp():
    A = np.array([[0, 1, -1], [-1, 0, 1], [1, -1, 0]], dtype=float)
    r = solve_matrix_game(A)
    assert r.method == "lp" and abs(r.value) < 1e-12
    assert np.allclose(r.defender, 1 / 3, atol=1e-12) and np.allclose(r.attacker, 1 / 3, atol=1e-12)


def test_lp_polish_on_ill_scaled_game():
    # found by search: HiGHS alone returns an 1.7e-8-relative (17 ms absolute) wrong value here
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(300):
        m, n = rng.integers(2, 7, 2)
        A = rng.integers(0, 2, size=(m, n)) * 1e6 + rng.normal(size=(m, n))
        r = solve_lp(A)
        assert_equilibrium(A, r)
        tol = max(1.0, float(np.abs(A).max()))
        worst = max(worst, (np.max(r.defender @ A) - np.min(A @ r.attacker)) / tol)
    assert worst < 1e-10


def test_solve_on_support():
    A = np.array([[3.0, 1.0, 9.0], [2.0, 4.0, 9.0], [5.0, 5.0, 0.0]])
    # every square support whose equalizer verifies must be an equilibrium with the LP's value
    subsets = [c for s in (1, 2, 3) for c in itertools.combinations(range(3), s)]
    found = [solve_on_support(A, R, C) for R in subsets for C in subsets if len(R) == len(C)]
    found = [f for f in found if f is not None]
    assert found, "Shapley-Snow: some square kernel gives an equilibrium"
    lp = solve_lp(A)
    for f in found:
        assert_equilibrium(A, f)
        assert abs(f.value - lp.value) <= _tol(A, lp.value)
    assert solve_on_support(A, [0, 1], [0]) is None  # not square
    assert solve_on_support(A, [2], [2]) is None  # (2, 2) is not a saddle


# ------------------------------------------------------------------------------------------
# Theorem 1
# ------------------------------------------------------------------------------------------
def _fraction_val2(a, b, c, d):
    """Independent exact 2x2 value in rationals (pure saddle by brute force, else equalizer)."""
    M = [[a, b], [c, d]]
    for i, j in itertools.product(range(2), range(2)):
        if M[i][j] >= max(M[i]) and M[i][j] <= min(M[0][j], M[1][j]):
            return M[i][j]
    return (a * d - b * c) / (a - b - c + d)


@settings(max_examples=300, deadline=None)
@given(arrays(np.int64, (2, 2), elements=st.integers(-20, 20)), st.integers(0, 60))
def test_theorem1_equals_lp_where_it_applies(S, V):
    A = S.astype(float) + V * np.array([[0.0, 1.0], [1.0, 1.0]])
    try:
        y, z, value = theorem1_policy(S, V)
    except GameError:
        # it may only refuse where the stage matrix has a saddle point (Theorem 1's errata)
        assert _brute_pure_saddle(A)
        return
    assert not _brute_pure_saddle(A)
    lp = solve_lp(A)
    assert abs(value - lp.value) <= _tol(A, lp.value)
    assert_equilibrium(A, StageGameResult(value, y, z, "closed-form"))
    exact = _fraction_val2(*(Fraction(int(x)) for x in A.ravel()))
    assert abs(value - float(exact)) <= _tol(A, value)


def test_theorem1_paper_range_applies_after_last_stage():
    # S = s11 [[1, 1], [r1, r2]] with r1 >= 1 > r2: no saddle once V_k > 0
    for r1, r2, V in [(7 / 3, 1 / 3, 30 / 30), (1.0, 0.0, 0.5), (5.0, 0.9, 3.0)]:
        S = np.array([[1.0, 1.0], [r1, r2]])
        y, z, v = theorem1_policy(S, V)
        A = S + V * np.array([[0.0, 1.0], [1.0, 1.0]])
        assert abs(v - solve_2x2(A).value) < 1e-12
        assert np.allclose(y, solve_2x2(A).defender, atol=1e-12)


def test_theorem1_refuses_at_saddle_point_and_final_stage_errata():
    S = np.array([[30.0, 30.0], [70.0, 10.0]])
    # final stage V_K = 0: (D, A) is a saddle point, Theorem 1 does not apply
    with pytest.raises(GameError, match="saddle"):
        theorem1_policy(S, 0.0)
    r = solve_2x2(S)
    assert r.method == "saddle" and r.value == 30.0 and r.defender.tolist() == [1.0, 0.0]
    # errata: the attacker's optimal P(A) is any value in [(1 - r2)/(r1 - r2), 1] = [1/3, 1]
    r1, r2 = 70 / 30, 10 / 30
    lo = (1 - r2) / (r1 - r2)
    assert lo == pytest.approx(1 / 3)
    for pA in (lo, 0.5, 0.9, 1.0):
        z = np.array([pA, 1 - pA])
        assert np.min(S @ z) >= 30.0 - 1e-12  # still guarantees the value: optimal
    z = np.array([lo - 0.01, 1 - lo + 0.01])
    assert np.min(S @ z) < 30.0 - 1e-6  # below the interval it is not optimal
    # a saddle with a nonzero denominator: Theorem 1's formula gives a wrong value there
    S2 = np.array([[1.0, 5.0], [2.0, 3.0]])
    with pytest.raises(GameError, match="saddle"):
        theorem1_policy(S2, 0.0)
    den = 1 - 5 - 2 + 3
    assert solve_2x2(S2).value == 3.0  # saddle at (ND, NA)
    assert den == -3 and (1 * 3 - 5 * 2) / den == pytest.approx(7 / 3)  # the formula: wrong


def test_theorem1_input_errors():
    with pytest.raises(GameError):
        theorem1_policy([[1, 2, 3], [4, 5, 6]], 0.0)
    with pytest.raises(GameError):
        theorem1_policy([[1, 2], [3, 4]], float("nan"))


# ------------------------------------------------------------------------------------------
# validation and speed
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [
    [[1.0, float("nan")], [0.0, 1.0]], [[1.0, float("inf")]], [1.0, 2.0], [[[1.0]]], [[]],
    np.zeros((0, 3)), [["a", "b"]], [[1 + 2j, 0], [0, 1]], "text",
])
def test_bad_matrices_raise(bad):
    for fn in (solve_matrix_game, solve_lp):
        with pytest.raises(GameError):
            fn(bad)


def test_bad_method_and_2x2_shape():
    with pytest.raises(GameError, match="method"):
        solve_matrix_game([[1.0]], method="simplex")
    with pytest.raises(GameError, match="2x2"):
        solve_matrix_game([[1.0, 2.0, 3.0]], method="2x2")
    with pytest.raises(GameError):
        solve_2x2([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    with pytest.raises(GameError):
        solve_2x2([[1.0, float("nan")], [1.0, 2.0]])


def test_results_are_frozen():
    r = solve_2x2([[3.0, 1.0], [2.0, 4.0]])
    with pytest.raises(ValueError):
        r.defender[0] = 0.0
    with pytest.raises(AttributeError):
        r.value = 1.0  # type: ignore[misc]
