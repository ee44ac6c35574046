"""planner.lp: the direct-HiGHS matrix-game LP used by the meta-game solvers."""

from __future__ import annotations

import threading

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.lp import solve_game_highs
from planner.stage_game import solve_lp


@settings(max_examples=150, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 9), st.integers(1, 9)),
              elements=st.floats(-1e3, 1e3, allow_nan=False)))
def test_equilibrium_and_agrees_with_the_stage_game_lp(W):
    y, z, v = solve_game_highs(W)
    tol = 1e-9 * max(1.0, abs(v), float(np.abs(W).max()))
    assert abs(y.sum() - 1) < 1e-12 and abs(z.sum() - 1) < 1e-12
    assert (y @ W).max() <= v + tol       # the attacker cannot gain against y
    assert (W @ z).min() >= v - tol       # the defender cannot gain against z
    assert abs(v - solve_lp(W).value) <= tol


def test_threads_each_get_their_own_solver_and_nothing_is_printed(capfd):
    out = []

    def work(seed):
        rng = np.random.default_rng(seed)
        for _ in range(200):
            W = rng.random((6, 5))
            y, z, v = solve_game_highs(W)
            out.append((y @ W).max() - v)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 800 and max(out) < 1e-8
    assert capfd.readouterr().out == ""
