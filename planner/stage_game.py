"""Zero-sum matrix (stage) games: the ``Val`` operator of the paper.

A stage game is a matrix ``A`` (m x n) of payoffs to the attacker (column player, maximizer); the
defender (row player) minimizes. Its value is ``Val(A) = min_y max_z y'Az`` over probability
vectors ``y`` (shape (m,)) and ``z`` (shape (n,)).

Three solvers, all returning a :class:`StageGameResult`:

- :func:`solve_2x2` -- exact for every 2 x 2 game in plain Python floats (pure saddle point first,
  then the equalizer / closed form). Used at every stage of the 2 x 2 edge-game recursion.
- :func:`solve_lp` -- any m x n game by linear programming (HiGHS, both players' LPs).
- :func:`solve_on_support` -- the equalizer on a given square support (Shapley-Snow kernel),
  verified against the whole matrix; the edge-game recursion uses it to reuse the previous
  stage's support and falls back to the LP when it fails.

:func:`theorem1_policy` evaluates the paper's Theorem 1 formulas literally (and refuses where they
are wrong, see the errata in ``/work/shared/field-notes.md``).

References
----------
S. Banik, S. D. Bopardikar, "Secure Route Planning Using Dynamic Games with Stopping States",
Eqs. (V_k - lvl1), (V_k - lvl2), Theorem 1 (Eqs. policy_def_L1, policy_att_L1, V_k_recur_th1).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._lazy import optimize
from .errors import GameError

__all__ = [
    "StageGameResult", "solve_matrix_game", "solve_lp", "solve_2x2", "solve_on_support",
    "theorem1_policy", "SADDLE_RTOL",
]

#: Relative tolerance (times ``max(1, max|A|)``) under which a 2 x 2 cell counts as a pure saddle.
SADDLE_RTOL = 1e-12
#: Relative tolerance (times ``max(1, max|A|)``) accepted for an equilibrium's exploitability.
_ACCEPT_RTOL = 1e-11
#: Most equalizer solves :func:`solve_lp` spends polishing an imprecise LP solution.
_POLISH_BUDGET = 4000


@dataclass(frozen=True)
class StageGameResult:
    """Equilibrium of a zero-sum matrix game ``A`` (payoff to the column player).

    Attributes
    ----------
    value : float
        ``Val(A) = min_y max_z y'Az``.
    defender : numpy.ndarray
        ``y``, shape (m,), an optimal (minimax) probability vector of the row player.
    attacker : numpy.ndarray
        ``z``, shape (n,), an optimal (maximin) probability vector of the column player.
    method : str
        ``"saddle"`` (pure saddle point), ``"closed-form"`` (equalizer formula) or ``"lp"``.
    """

    value: float
    defender: np.ndarray
    attacker: np.ndarray
    method: str


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _result(value: float, y: Any, z: Any, method: str) -> StageGameResult:
    return StageGameResult(float(value), _frozen(np.array(y, dtype=float)),
                           _frozen(np.array(z, dtype=float)), method)


def as_matrix(A: Any, name: str = "stage game") -> np.ndarray:
    """Validate and convert ``A`` to a finite, non-empty 2-D float array.

    Raises
    ------
    GameError
        If ``A`` is not numeric, not 2-D, empty or contains NaN/inf.
    """
    try:
        arr = np.asarray(A)
        if arr.dtype.kind == "c":
            raise TypeError("complex entries")
        arr = arr.astype(float, copy=False)
    except (TypeError, ValueError) as exc:
        raise GameError(f"{name}: matrix must contain real numbers ({exc})") from None
    if arr.ndim != 2:
        raise GameError(f"{name}: matrix must be 2-D, got {arr.ndim}-D with shape {arr.shape}")
    if arr.size == 0:
        raise GameError(f"{name}: matrix is empty (shape {arr.shape})")
    if not np.isfinite(arr).all():
        i, j = map(int, np.argwhere(~np.isfinite(arr))[0])
        raise GameError(f"{name}: entry ({i}, {j}) is {arr[i, j]!r}; entries must be finite")
    return arr


# --------------------------------------------------------------------------------------------
# 2 x 2: plain floats
# --------------------------------------------------------------------------------------------
def _solve2(a: float, b: float, c: float, d: float) -> tuple[float, float, float, int]:
    """Val of [[a, b], [c, d]] in plain floats.

    Returns ``(value, y0, z0, kind)`` with ``y = (y0, 1 - y0)``, ``z = (z0, 1 - z0)`` and
    ``kind`` 1 for a pure saddle point, 2 for the mixed (equalizer) solution.
    """
    m = abs(a)
    if abs(b) > m:
        m = abs(b)
    if abs(c) > m:
        m = abs(c)
    if abs(d) > m:
        m = abs(d)
    tol = SADDLE_RTOL * (m if m > 1.0 else 1.0)
    # pure saddle (i, j): the attacker cannot gain in row i, the defender cannot gain in column j
    if a >= b - tol and a <= c + tol:
        return a, 1.0, 1.0, 1
    if b >= a - tol and b <= d + tol:
        return b, 1.0, 0.0, 1
    if c >= d - tol and c <= a + tol:
        return c, 0.0, 1.0, 1
    if d >= c - tol and d <= b + tol:
        return d, 0.0, 0.0, 1
    # no saddle => a strict best-response cycle, so |den| > 2 tol and both mixes are interior
    den = a - b - c + d
    y0 = (d - c) / den
    z0 = (d - b) / den
    y0 = 0.0 if y0 < 0.0 else (1.0 if y0 > 1.0 else y0)
    z0 = 0.0 if z0 < 0.0 else (1.0 if z0 > 1.0 else z0)
    return c + y0 * (a - c), y0, z0, 2


def _entries2(A: Any) -> tuple[float, float, float, float]:
    if isinstance(A, np.ndarray) and A.shape == (2, 2) and A.dtype.kind in "fiu":
        (a, b), (c, d) = A.tolist()
    else:
        arr = as_matrix(A, "2x2 stage game")
        if arr.shape != (2, 2):
            raise GameError(f"2x2 stage game: expected shape (2, 2), got {arr.shape}")
        (a, b), (c, d) = arr.tolist()
    a, b, c, d = float(a), float(b), float(c), float(d)
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c) and math.isfinite(d)):
        raise GameError("2x2 stage game: entries must be finite")
    return a, b, c, d


def solve_2x2(A: Any) -> StageGameResult:
    """Exact equilibrium of a 2 x 2 zero-sum game in plain float arithmetic.

    A pure saddle point is looked for first (ties within ``SADDLE_RTOL * max(1, max|A|)`` count);
    otherwise the game has a strict best-response cycle and the unique equilibrium is the
    equalizer (closed form): ``y0 = (a22 - a21)/den``, ``z0 = (a22 - a12)/den``,
    ``den = a11 - a12 - a21 + a22`` (never zero there).

    Parameters
    ----------
    A : array_like, shape (2, 2)
        Payoffs to the column player (attacker, maximizer).

    Returns
    -------
    StageGameResult
        ``method`` is ``"saddle"`` or ``"closed-form"``.

    Raises
    ------
    GameError
        If ``A`` is not a finite 2 x 2 matrix.

    References
    ----------
    Paper, appendix "Proof of Theorem 1" (the equalizer); Eq. (V_k - lvl2) for the stage matrix.
    """
    v, y0, z0, kind = _solve2(*_entries2(A))
    return _result(v, (y0, 1.0 - y0), (z0, 1.0 - z0), "saddle" if kind == 1 else "closed-form")


# --------------------------------------------------------------------------------------------
# m x n: linear programming
# --------------------------------------------------------------------------------------------
def _lp_strategy(B: np.ndarray) -> np.ndarray:
    """Minimax strategy of the row (minimizing) player of ``B`` by HiGHS dual simplex."""
    m, n = B.shape
    # variables (y_1..y_m, v): min v  s.t.  B' y - v <= 0,  sum y = 1,  y >= 0
    c = np.zeros(m + 1)
    c[-1] = 1.0
    A_ub = np.hstack([B.T, -np.ones((n, 1))])
    A_eq = np.ones((1, m + 1))
    A_eq[0, -1] = 0.0
    bounds = [(0.0, None)] * m + [(None, None)]
    res = optimize.linprog(c, A_ub=A_ub, b_ub=np.zeros(n), A_eq=A_eq, b_eq=[1.0], bounds=bounds,
                  method="highs-ds")
    if res.status != 0 or res.x is None:  # pragma: no cover - a bounded feasible LP
        raise GameError(f"stage game LP failed: {res.message}")
    y = np.clip(res.x[:m], 0.0, None)
    return y / y.sum()


def solve_lp(A: Any) -> StageGameResult:
    """Equilibrium of an m x n zero-sum game by linear programming (HiGHS).

    Both players' LPs are solved (``min v s.t. A'y <= v``; ``max w s.t. Az >= w``) on a shifted and
    scaled copy of ``A`` (the strategies do not change), so both returned strategies are optimal;
    the value is the midpoint of ``max_j (y'A)_j`` and ``min_i (Az)_i`` (they agree to rounding).

    Parameters
    ----------
    A : array_like, shape (m, n)
        Payoffs to the column player (attacker, maximizer).

    Returns
    -------
    StageGameResult
        ``method == "lp"``.

    Raises
    ------
    GameError
        If ``A`` is not a finite non-empty 2-D matrix.

    References
    ----------
    Paper, Eq. (V_k - lvl1) (``Val``) and Eq. (MGZS-sol); the standard LP of a matrix game.
    """
    A = as_matrix(A)
    lo, hi = float(A.min()), float(A.max())
    scale = hi - lo if hi > lo else 1.0
    B = (A - lo) / scale
    y = _lp_strategy(B)
    z = _lp_strategy(-B.T)  # the column player minimizes -B'
    upper = float(np.max(y @ A))
    lower = float(np.min(A @ z))
    if upper - lower > _ACCEPT_RTOL * max(1.0, float(np.abs(A).max())):
        polished = _polish(A, y, z, upper, lower)
        if polished is not None:
            return _result(polished.value, polished.defender, polished.attacker, "lp")
    return _result(0.5 * (upper + lower), y, z, "lp")


def _polish(A: np.ndarray, y: np.ndarray, z: np.ndarray, upper: float,
            lower: float) -> StageGameResult | None:
    """Exact equalizer near an LP solution whose HiGHS tolerances (1e-7) were too coarse.

    Tries the LP's own supports, then all square supports (at most ``_POLISH_BUDGET`` linear
    solves, enough for every game up to 7 x 7). ``None`` if nothing verifies.
    """
    R0 = np.flatnonzero(y > 1e-9)
    C0 = np.flatnonzero(z > 1e-9)
    got = solve_on_support(A, R0, C0)
    if got is not None:
        return got
    # Shapley-Snow: some optimal pair is the equalizer of a square kernel, so enumerating square
    # supports is complete; rows/columns closest to being best responses come first.
    Rb = np.argsort(A @ z - lower, kind="stable")
    Cb = np.argsort(upper - y @ A, kind="stable")
    budget = _POLISH_BUDGET
    for size in range(1, min(Rb.size, Cb.size) + 1):
        for R in itertools.combinations(Rb.tolist(), size):
            for C in itertools.combinations(Cb.tolist(), size):
                budget -= 1
                if budget < 0:
                    return None
                got = solve_on_support(A, R, C)
                if got is not None:
                    return got
    return None


def solve_matrix_game(A: Any, *, method: str = "auto") -> StageGameResult:
    """Value and optimal strategies of a zero-sum matrix game, ``Val(A)``.

    Parameters
    ----------
    A : array_like, shape (m, n)
        Payoffs to the column player (attacker, maximizer); the row player (defender) minimizes.
    method : {"auto", "2x2", "lp"}
        ``"auto"``: :func:`solve_2x2` for 2 x 2 matrices, else :func:`solve_lp`.

    Returns
    -------
    StageGameResult

    Raises
    ------
    GameError
        Bad matrix, unknown ``method`` or ``"2x2"`` for a matrix of another shape.

    References
    ----------
    Paper, Eq. (V_k - lvl1) (the ``Val`` operator).
    """
    if method not in ("auto", "2x2", "lp"):
        raise GameError(f"solve_matrix_game: method must be 'auto', '2x2' or 'lp', got {method!r}")
    A = as_matrix(A)
    if method == "lp" or (method == "auto" and A.shape != (2, 2)):
        return solve_lp(A)
    if A.shape != (2, 2):
        raise GameError(f"solve_matrix_game: method '2x2' needs a 2x2 matrix, got {A.shape}")
    return solve_2x2(A)


def solve_on_support(A: Any, rows: Any, cols: Any, *,
                     rtol: float = _ACCEPT_RTOL) -> StageGameResult | None:
    """Equalizer solution of ``A`` on a square support, if it is an equilibrium of all of ``A``.

    Solves ``A[R, C]' y_R = v 1``, ``A[R, C] z_C = v 1`` with ``sum y_R = sum z_C = 1`` and accepts
    the result only if ``y, z >= 0`` and neither player gains more than
    ``rtol * max(1, max|A|)`` by any pure deviation on the whole matrix.

    Parameters
    ----------
    A : array_like, shape (m, n)
    rows, cols : sequence of int
        The supports ``R`` and ``C``; must have the same length.
    rtol : float
        Acceptance tolerance relative to ``max(1, max|A|)``.

    Returns
    -------
    StageGameResult or None
        ``None`` if the support is not square, the system is singular or the candidate is not an
        equilibrium. ``method`` is ``"saddle"`` for a 1 x 1 support, else ``"closed-form"``.

    References
    ----------
    Shapley & Snow (1950) kernels; used for Eq. (V_k - lvl1) in the m x n edge-game recursion.
    """
    A = np.asarray(A, dtype=float)
    R = np.asarray(rows, dtype=np.intp)
    C = np.asarray(cols, dtype=np.intp)
    s = R.size
    if s == 0 or s != C.size:
        return None
    K = A[np.ix_(R, C)]
    M = np.empty((s + 1, s + 1))
    rhs = np.zeros(s + 1)
    rhs[-1] = 1.0
    M[:s, s] = -1.0
    M[s, :s] = 1.0
    M[s, s] = 0.0
    try:
        M[:s, :s] = K.T
        yv = np.linalg.solve(M, rhs)
        M[:s, :s] = K
        zv = np.linalg.solve(M, rhs)
    except np.linalg.LinAlgError:
        return None
    scale = max(1.0, float(np.abs(A).max()))
    tol = rtol * scale
    if not (np.isfinite(yv).all() and np.isfinite(zv).all()):
        return None
    if yv[:s].min() < -1e-12 or zv[:s].min() < -1e-12:
        return None
    y = np.zeros(A.shape[0])
    z = np.zeros(A.shape[1])
    y[R] = np.clip(yv[:s], 0.0, None)
    z[C] = np.clip(zv[:s], 0.0, None)
    y /= y.sum()
    z /= z.sum()
    upper = float(np.max(y @ A))
    lower = float(np.min(A @ z))
    if upper - lower > tol:
        return None
    return _result(0.5 * (upper + lower), y, z, "saddle" if s == 1 else "closed-form")


from .theorem1 import theorem1_policy  # noqa: E402  (re-exported: it uses the 2 x 2 solver)
