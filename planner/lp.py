"""Small dense zero-sum matrix-game LPs through HiGHS directly (highspy).

The meta-game solvers solve many small games (the enumerated W of Eq. meta-game_W_matrix, the
restricted games of the double oracle). ``scipy.optimize.linprog`` spends ~1.5 ms a call in
input checks and conversions around a HiGHS run of ~0.1 ms; passing the model to ``highspy``
directly costs a fraction of that, so a whole small roadmap solves in under a millisecond.
"""

from __future__ import annotations

import threading

import numpy as np

from ._lazy import optional_module
from .errors import MetaGameError

__all__ = ["solve_game_highs"]



def _highspy():
    """highspy (a dependency; ~15 ms to import, so at the first LP), or None if missing:
    scipy's linprog is then the fallback."""
    return optional_module("highspy")


_LOCAL = threading.local()  # one Highs object per thread: a Highs instance is not thread-safe
_BANNER_LOCK = threading.Lock()


def _solver():
    h = getattr(_LOCAL, "highs", None)
    if h is None:
        # HiGHS prints a banner on stdout when constructed: keep it out of `--json` output
        import os
        import sys

        with _BANNER_LOCK:
            sys.stdout.flush()
            saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, 1)
                h = _highspy().Highs()
            finally:
                os.dup2(saved, 1)
                os.close(saved)
                os.close(null)
        h.setOptionValue("output_flag", False)
        h.setOptionValue("log_to_console", False)
        h.setOptionValue("primal_feasibility_tolerance", 1e-10)
        h.setOptionValue("dual_feasibility_tolerance", 1e-10)
        # presolve costs more than it saves on these small dense games (~30-45% per call)
        h.setOptionValue("presolve", "off")
        _LOCAL.highs = h
    return h


def solve_game_highs(W: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``min_y max_z y'Wz`` (rows minimize) by one LP; ``z`` from its duals.

    The LP is ``min v s.t. W'y <= v 1, 1'y = 1, y >= 0`` (Eq. MGZS-sol); entries are rescaled
    to [0, 1] first for conditioning.

    Returns
    -------
    y, z, value
        Optimal mixed strategies (clipped to >= 0 and normalized) and the game's value.

    Raises
    ------
    MetaGameError
        If HiGHS does not report an optimal solution.
    """
    W = np.asarray(W, dtype=float)
    nP, nA = W.shape
    lo, hi = float(W.min()), float(W.max())
    scale = hi - lo if hi > lo else 1.0
    Ws = (W - lo) / scale
    _hs = _highspy()
    if _hs is None:  # pragma: no cover
        from scipy.optimize import linprog

        c = np.zeros(nP + 1)
        c[-1] = 1.0
        res = linprog(c, A_ub=np.hstack([Ws.T, -np.ones((nA, 1))]), b_ub=np.zeros(nA),
                      A_eq=np.r_[np.ones(nP), 0.0][None], b_eq=[1.0],
                      bounds=[(0, None)] * nP + [(None, None)], method="highs")
        if res.status != 0:
            raise MetaGameError(f"meta-game LP failed: {res.message}")
        y, z, v = res.x[:nP], -np.asarray(res.ineqlin.marginals), float(res.fun)
    else:
        inf = _hs.kHighsInf
        lp = _hs.HighsLp()
        lp.num_col_ = nP + 1
        lp.num_row_ = nA + 1
        cost = np.zeros(nP + 1)
        cost[-1] = 1.0
        lp.col_cost_ = cost
        lp.col_lower_ = np.r_[np.zeros(nP), -inf]
        lp.col_upper_ = np.full(nP + 1, inf)
        lp.row_lower_ = np.r_[np.full(nA, -inf), 1.0]
        lp.row_upper_ = np.r_[np.zeros(nA), 1.0]
        # column-wise dense matrix: column i (path) holds W[i, :] then a 1; column v holds -1s
        M = np.vstack([np.hstack([Ws.T, -np.ones((nA, 1))]), np.r_[np.ones(nP), 0.0][None]])
        lp.a_matrix_.format_ = _hs.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.arange(0, (nP + 2) * (nA + 1), nA + 1, dtype=np.int32)
        lp.a_matrix_.index_ = np.tile(np.arange(nA + 1, dtype=np.int32), nP + 1)
        lp.a_matrix_.value_ = M.T.ravel()
        h = _solver()
        h.clearModel()
        h.passModel(lp)
        h.run()
        if h.getModelStatus() != _hs.HighsModelStatus.kOptimal:
            raise MetaGameError(f"meta-game LP failed: {h.modelStatusToString(h.getModelStatus())}")
        sol = h.getSolution()
        y = np.asarray(sol.col_value[:nP])
        z = -np.asarray(sol.row_dual[:nA])
        v = float(h.getInfo().objective_function_value)
    y = np.clip(y, 0.0, None)
    z = np.clip(z, 0.0, None)
    if y.sum() <= 0 or z.sum() <= 0:
        raise MetaGameError("meta-game LP returned no strategy")
    return y / y.sum(), z / z.sum(), v * scale + lo
