"""Tests of planner.approximations: Props. 1-2 against the exact edge-game recursion.

Measured relative errors (approx / exact - 1) that the assertions below pin down, for
S = [[1, 1], [r1, r2]], r1 in {1, 2, 5, 10}, r2 in {0, 0.1, 0.3, 0.5, 0.8}:

- Prop. 1 (sign-corrected, the paper's boundary V(K_e) = 1): +45..+99 % at K = 1, +1..+10 % at
  K = 10, below 1 % for K >= 100 and 0.1 % for K >= 1000 (small negative errors for r2 = 0 at
  K >= 100).
- Prop. 1 with the recursion's boundary V(K_e - 1) = 1: a lower bound, within 4 % for every K.
- Prop. 2: identical to Prop. 1 for r2 = 0; for r2 > 0 it over-estimates by 12..69 % for
  10 <= K <= 100 and still by 1.7..17 % at K = 10^4 (error ~ sqrt(2 r1 / K) / r2).
- Prop. 1 as printed (form="paper"): no root V >= 1; nonsense (negative) values for K >= 5.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.approximations import (approximation_errors, prop1_value, prop2_value,
                                    recursion_value)
from planner.edge_game import solve_edge_game
from planner.errors import GameError

R1 = (1.0, 2.0, 5.0, 10.0)
R2 = (0.0, 0.1, 0.3, 0.5, 0.8)
KS = (1, 2, 5, 10, 20, 50, 100, 1000, 10000)


@pytest.fixture(scope="module")
def table():
    return {(r1, r2): approximation_errors(r1, r2, KS) for r1 in R1 for r2 in R2}


def _exact_direct(r1, r2, K):
    """Independent: iterate Eq. (V_rec_s22_0) in plain Python."""
    V = 0.0
    for _ in range(K):
        V = V + (r2 - r1 - r2 * V) / (r2 - r1 - V)
    return V


# ------------------------------------------------------------------------------------------
# the exact value
# ------------------------------------------------------------------------------------------
def test_recursion_formula_equals_edge_game():
    for r1 in (1.0, 1.3, 7 / 3, 6.0):
        for r2 in (-0.5, 0.0, 1 / 3, 0.9):
            for K in (1, 2, 7, 40):
                a = recursion_value(r1, r2, K, method="formula")
                b = recursion_value(r1, r2, K, method="game")
                assert abs(a - b) <= 1e-12 * max(1.0, abs(b))
                assert abs(a - _exact_direct(r1, r2, K)) <= 1e-12 * max(1.0, abs(a))


def test_recursion_scales_with_s11_and_matches_issue_values():
    # values for s11 = 30 are 30 times the normalised ones (Eq. V_rec_s22_0 only holds for s11=1)
    assert abs(30 * recursion_value(70 / 30, 10 / 30, 3) - 73.92156862745) < 1e-9
    assert abs(30 * recursion_value(70 / 30, 10 / 30, 6) - 127.75981735886) < 1e-9
    S = np.array([[30.0, 30.0], [70.0, 10.0]])
    printed = 30 * 1.0  # Eq. (V_rec_s22_0) as printed, one step from V_K = 0 with s11 = 30
    assert printed == solve_edge_game(S, 1).value  # consistent for one stage ...
    V1 = 30 * (1.0 + (1 / 3 - 7 / 3 - (1 / 3) * 1.0) / (1 / 3 - 7 / 3 - 1.0))
    printed2 = 30 * (30.0 + (1 / 3 - 7 / 3 - (1 / 3) * 30.0) / (1 / 3 - 7 / 3 - 30.0))
    assert abs(V1 - solve_edge_game(S, 2).value) < 1e-9  # normalised then scaled: right
    assert abs(printed2 - solve_edge_game(S, 2).value) > 1.0  # the printed s11 factor: wrong


def test_recursion_outside_the_paper_range_uses_the_game():
    # r1 < 1: stage matrices have saddle points; "auto" falls back to the exact game
    v = recursion_value(0.5, 0.2, 10)
    assert v == pytest.approx(solve_edge_game([[1.0, 1.0], [0.5, 0.2]], 10).value, rel=1e-12)
    with pytest.raises(GameError, match="formula"):
        recursion_value(0.5, 0.2, 10, method="formula")


# ------------------------------------------------------------------------------------------
# Proposition 1
# ------------------------------------------------------------------------------------------
def test_prop1_r2_zero_closed_form_and_boundary():
    for r1 in R1:
        for K in (0, 1, 10, 1000):
            v = prop1_value(r1, 0.0, K)
            assert v == pytest.approx(-r1 + math.sqrt(r1 ** 2 + 2 * r1 * K + 2 * r1 + 1), rel=1e-15)
            # it solves V^2/2 + r1 V = 1/2 + r1 + r1 K (Eq. V_k_cf_eq with k = 0)
            assert v * v / 2 + r1 * v == pytest.approx(0.5 + r1 + r1 * K, rel=1e-12)
        assert prop1_value(r1, 0.3, 10, 10) == 1.0  # V(K_e) = 1, the proof's normalisation


def test_prop1_corrected_solves_the_appendix_ode():
    # dV/dk = (c - r2 V)/(V - c), c = r2 - r1 (Eq. V_k_cont_form), checked by central differences
    for r1, r2, K in [(3.0, 0.4, 50), (1.0, 0.1, 20), (10.0, 0.8, 200)]:
        c = r2 - r1
        for k in (1.0, K / 3, K - 1.0):
            h = 1e-4
            d = (prop1_value(r1, r2, K, k + h) - prop1_value(r1, r2, K, k - h)) / (2 * h)
            V = prop1_value(r1, r2, K, k)
            assert d == pytest.approx((c - r2 * V) / (V - c), rel=1e-6)


def test_prop1_corrected_is_continuous_at_r2_zero():
    # the sign-corrected implicit solution tends to the r2 = 0 formula; error O(r2)
    for r1 in (1.0, 2.0, 10.0):
        for K in (1, 10, 100):
            base = prop1_value(r1, 0.0, K)
            errs = [abs(prop1_value(r1, r2, K) / base - 1) for r2 in (1e-3, 1e-4, 1e-5)]
            assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-4


def test_prop1_as_printed_is_wrong():
    for r1 in (1.0, 2.0, 5.0):
        for r2 in (0.1, 0.5, 0.8):
            for K in (1, 5, 20, 100):
                lit = prop1_value(r1, r2, K, form="paper")
                cor = prop1_value(r1, r2, K)
                assert lit < 1.0 < cor  # no root above the terminal value
                c = r2 - r1
                H = (r2 - 1) * c * math.log(abs(r2 * lit - c) / r1) / r2 ** 2 - (lit - 1) / r2
                assert H == pytest.approx(K, rel=1e-8, abs=1e-8)  # it solves the printed eq.
            # and it decreases with K, while the exact value grows
            lits = [prop1_value(r1, r2, K, form="paper") for K in (5, 20, 100)]
            assert lits[0] > lits[1] > lits[2]


def test_prop1_error_table(table):
    for (r1, r2), e in table.items():
        err = dict(zip(KS, e.prop1_error))
        assert 0.44 < err[1] < 1.0  # the paper's boundary V(K_e) = 1: one stage too many
        assert all(np.diff(e.prop1_error[:7]) < 0)  # decreasing up to K = 100
        assert abs(err[100]) < 0.01 and abs(err[1000]) < 0.0015 and abs(err[10000]) < 2e-4
        if r2 == 0.0:
            assert err[1000] < 0.0  # crosses zero: slightly below the recursion for large K
        else:
            assert min(e.prop1_error[:8]) > 0.0  # over-estimate up to K = 1000


def test_prop1_recursion_boundary_is_a_tight_lower_bound():
    for r1 in R1:
        for r2 in R2:
            for K in KS:
                exact = recursion_value(r1, r2, K)
                lb = prop1_value(r1, r2, K, boundary="recursion")
                assert lb <= exact * (1 + 1e-12) and lb >= 0.96 * exact
    assert prop1_value(2.0, 0.3, 1, boundary="recursion") == 1.0 == recursion_value(2.0, 0.3, 1)
    with pytest.raises(GameError, match="boundary"):
        prop1_value(2.0, 0.3, 5, 4.5, boundary="recursion")


# ------------------------------------------------------------------------------------------
# Proposition 2
# ------------------------------------------------------------------------------------------
def test_prop2_formula():
    assert prop2_value(2.0, 0.5, 10, 3) == pytest.approx(-2 + math.sqrt(4 + 40 - 8 + 1) + 3.5)
    for r1 in R1:
        assert prop2_value(r1, 0.0, 37) == prop1_value(r1, 0.0, 37)


def test_prop2_error_table(table):
    for (r1, r2), e in table.items():
        err = dict(zip(KS, e.prop2_error))
        if r2 == 0.0:
            assert np.array_equal(e.prop2_error, e.prop1_error)
            assert all(np.diff(e.prop2_error[:7]) < 0)  # error decreasing in K up to K = 100
            assert all(abs(err[K]) < 0.006 for K in (50, 100, 1000, 10000))
            continue
        assert min(e.prop2_error) > 0.0  # always an over-estimate for r2 > 0
        assert all(0.12 < err[K] < 0.7 for K in (10, 20, 50, 100))  # cf. "20-35 %" in the notes
        assert 0.017 < err[10000] < 0.17
        assert err[10000] < err[1000]  # it does vanish, slowly
        # and Prop. 1 (corrected) is much better there
        assert all(abs(e.prop1_error[i]) < e.prop2_error[i] for i in range(len(KS)))


def test_bad_parameters():
    for fn in (prop1_value, prop2_value):
        for args in [(0.5, 0.1, 10), (2.0, 1.0, 10), (2.0, -0.1, 10), (2.0, 0.1, -1),
                     (float("nan"), 0.1, 3), ("x", 0.1, 3)]:
            with pytest.raises(GameError):
                fn(*args)
        with pytest.raises(GameError, match="k"):
            fn(2.0, 0.1, 5, 6)
    with pytest.raises(GameError, match="form"):
        prop1_value(2.0, 0.1, 5, form="literal")
    for bad in (0, -3, 2.5, True):
        with pytest.raises(GameError, match="stages"):
            recursion_value(2.0, 0.1, bad)
    with pytest.raises(GameError, match="method"):
        recursion_value(2.0, 0.1, 3, method="ode")
    with pytest.raises(GameError, match="stages"):
        approximation_errors(2.0, 0.1, [0, 3])
