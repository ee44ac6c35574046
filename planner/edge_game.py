"""The edge-game: a multi-stage zero-sum game on one edge with a stopping state.

Backward recursion, Eq. (V_k - lvl1) generalised::

    V_{k-1}^l = Val( S^k + C_k^l ),   V_K^l = 0,
    C_k^l[i, j] = V_k^l           for a cell (i, j) outside the stop set M,
                = V_k^{l+1}       for a stop cell when l + 1 < L (one more detection),
                = sigma_k         for a stop cell when l + 1 = L (the stopped state),

with ``sigma_k = 0`` (``stop="zero"``, the paper's recursion) or ``sigma_k = sum_{k' > k}
s^{k'}_nominal`` (``stop="mobility"``: the rest of the edge is still flown at the nominal cost).
Rows of S are defender actions (row 0 = D ... last row = ND), columns attacker actions (column 0 =
A ... last column = NA); by default M = {(D, A)} = {(0, 0)} and the nominal cell is (last, last).

With a constant S the recursion is stationary in "stages remaining" ``j = K - k``:
``U_0 = 0``, ``U_j = Val(S + C(U_{j-1}))`` and ``V_k(K) = U_{K-k}``, so one backward pass gives the
value and the policies of every edge length at once (:func:`edge_game_table`).

References
----------
Banik & Bopardikar, Section III: Eqs. (V_k - lvl1), (V_k - lvl2), (V_k - final form), Theorem 1;
errata in ``/work/shared/field-notes.md`` (Eq. J_e only holds for stationary policies).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .edge_eval import (_costs, _int, _options, _stopvals_varying, best_response_value,
                        expected_cost)
from .errors import GameError, SolverLimitError

#: largest edge-game table (values and both policies for every K <= max_stages, l <= L): 8 GB
MAX_TABLE_CELLS = 1_000_000_000
from .stage_game import _solve2, solve_lp, solve_on_support

__all__ = [
    "EdgeGameResult", "EdgeGameTable", "solve_edge_game", "edge_game_values", "edge_game_table",
    "expected_cost", "best_response_value",
]

def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.flags.writeable = False
    return a


# --------------------------------------------------------------------------------------------
# result types
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EdgeGameResult:
    """Equilibrium of one edge-game with K stages (Eq. V_k - lvl1).

    Attributes
    ----------
    value : float
        ``V_0``: the edge-game value at the start with no detection so far.
    values : numpy.ndarray, shape (K+1,)
        ``V_0 .. V_K`` with 0 detections so far (``V_K = 0``).
    defend, attack : numpy.ndarray, shape (K,)
        ``P(D) = y_k*[0]`` and ``P(A) = z_k*[0]`` at stages ``k = 1..K`` (0 detections so far).
    defender, attacker : numpy.ndarray, shapes (K, m) and (K, n)
        ``y_k*`` and ``z_k*`` (0 detections so far); row ``k-1`` is stage ``k``.
    values_by_detections : numpy.ndarray, shape (K+1, L)
        ``V_k^l``.
    defender_by_detections, attacker_by_detections : numpy.ndarray, shapes (K, L, m), (K, L, n)
        ``y_k^{l*}``, ``z_k^{l*}``.
    stages, detections : int
        ``K`` and ``L``.
    stop : str
        ``"zero"`` or ``"mobility"``.
    stop_cells : tuple of (int, int)
        The stop set M.
    nominal : (int, int)
        The nominal (mobility) cell.
    """

    value: float
    values: np.ndarray
    defend: np.ndarray
    attack: np.ndarray
    defender: np.ndarray
    attacker: np.ndarray
    values_by_detections: np.ndarray
    defender_by_detections: np.ndarray
    attacker_by_detections: np.ndarray
    stages: int
    detections: int
    stop: str
    stop_cells: tuple = ((0, 0),)
    nominal: tuple = (1, 1)

    def policy(self, stage: int, detections_so_far: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Equilibrium mixes ``(y_k*, z_k*)`` at ``stage`` (1..K) after ``detections_so_far``.

        Raises
        ------
        GameError
            If ``stage`` is not in 1..K or ``detections_so_far`` not in 0..L-1.
        """
        k = _int(stage, "stage", 1)
        l = _int(detections_so_far, "detections_so_far", 0)
        if k > self.stages:
            raise GameError(f"stage: must be in 1..{self.stages}, got {k}")
        if l >= self.detections:
            raise GameError(f"detections_so_far: must be in 0..{self.detections - 1}, got {l}")
        return self.defender_by_detections[k - 1, l], self.attacker_by_detections[k - 1, l]


@dataclass(frozen=True)
class EdgeGameTable:
    """Edge-games of every length ``K = 0..max_stages`` for one constant S, from one pass.

    Attributes
    ----------
    stage_cost : numpy.ndarray, shape (m, n)
    max_stages, detections : int
    stop : str
    stop_cells : tuple of (int, int)
    nominal : (int, int)
    values_by_remaining : numpy.ndarray, shape (max_stages+1, L)
        ``U_j^l``: value with ``j`` stages remaining and ``l`` detections so far.
    defender_by_remaining, attacker_by_remaining : numpy.ndarray, shapes (max_stages, L, m|n)
        Row ``j-1``: the equilibrium mixes with ``j`` stages remaining (stage ``k = K - j + 1``).
    """

    stage_cost: np.ndarray
    max_stages: int
    detections: int
    stop: str
    stop_cells: tuple
    nominal: tuple
    values_by_remaining: np.ndarray
    defender_by_remaining: np.ndarray
    attacker_by_remaining: np.ndarray

    @property
    def values(self) -> np.ndarray:
        """``V_0`` of the K-stage edge-game for ``K = 0..max_stages``, shape (max_stages+1,)."""
        return self.values_by_remaining[:, 0]

    def _k(self, stages: Any, minimum: int) -> int:
        K = _int(stages, "stages", minimum)
        if K > self.max_stages:
            raise GameError(f"stages: table holds K <= {self.max_stages}, got {K}")
        return K

    def value(self, stages: int) -> float:
        """``V_0`` of the edge-game with ``stages`` stages (0 gives 0)."""
        return float(self.values_by_remaining[self._k(stages, 0), 0])

    def result(self, stages: int) -> EdgeGameResult:
        """The full :class:`EdgeGameResult` of the ``stages``-stage game, read off the table.

        Identical to ``solve_edge_game(stage_cost, stages, ...)`` (same arithmetic); stage ``k``
        uses the row with ``j = K - k + 1`` stages remaining.
        """
        K = self._k(stages, 1)
        vals = self.values_by_remaining[K::-1]
        ys = self.defender_by_remaining[K - 1::-1]
        zs = self.attacker_by_remaining[K - 1::-1]
        return _make_result(vals, ys, zs, K, self.detections, self.stop, self.stop_cells,
                            self.nominal)


def _make_result(vals, ys, zs, K, L, stop, cells, nominal) -> EdgeGameResult:
    vals, ys, zs = _frozen(vals), _frozen(ys), _frozen(zs)
    return EdgeGameResult(
        value=float(vals[0, 0]), values=_frozen(vals[:, 0]), defend=_frozen(ys[:, 0, 0]),
        attack=_frozen(zs[:, 0, 0]), defender=_frozen(ys[:, 0, :]), attacker=_frozen(zs[:, 0, :]),
        values_by_detections=vals, defender_by_detections=ys, attacker_by_detections=zs,
        stages=K, detections=L, stop=stop, stop_cells=cells, nominal=nominal)


# --------------------------------------------------------------------------------------------
# the backward pass, indexed by stages remaining j = 1..J
# --------------------------------------------------------------------------------------------
def _backward(mats: np.ndarray, J: int, L: int, mask: np.ndarray, stopvals: Sequence[float]):
    """``U (J+1, L)``, ``Y (J, L, m)``, ``Z (J, L, n)``; ``mats`` is (m, n) or (J, m, n) in j order.

    ``stopvals[j]`` is the stopped state's worth after the stage played with j stages remaining.
    """
    const = mats.ndim == 2
    m, n = mats.shape[-2:]
    if (m, n) == (2, 2):
        return _backward_2x2(mats, J, L, mask, stopvals)
    U = np.zeros((J + 1, L))
    Y = np.empty((J, L, m))
    Z = np.empty((J, L, n))
    hints: list = [None] * L
    for j in range(1, J + 1):
        S = mats if const else mats[j - 1]
        for l in range(L):
            cs = U[j - 1, l + 1] if l + 1 < L else stopvals[j]
            A = S + np.where(mask, cs, U[j - 1, l])
            res = solve_on_support(A, *hints[l]) if hints[l] is not None else None
            if res is None:
                res = solve_lp(A)
            hints[l] = (np.flatnonzero(res.defender > 1e-12), np.flatnonzero(res.attacker > 1e-12))
            U[j, l] = res.value
            Y[j - 1, l] = res.defender
            Z[j - 1, l] = res.attacker
    return U, Y, Z


def _backward_2x2(mats: np.ndarray, J: int, L: int, mask: np.ndarray, stopvals: Sequence[float]):
    """Plain-float version of :func:`_backward` for 2 x 2 stage matrices (``_solve2`` per stage)."""
    f00, f01, f10, f11 = (bool(x) for x in mask.ravel())
    const = mats.ndim == 2
    if const:
        (s00, s01), (s10, s11) = mats.tolist()
    else:
        flat = mats.reshape(J, 4).tolist()
    rows = [[0.0] * L]
    ys: list[float] = []
    zs: list[float] = []
    prev = rows[0]
    solve2 = _solve2
    for j in range(1, J + 1):
        if not const:
            s00, s01, s10, s11 = flat[j - 1]
        cur = [0.0] * L
        for l in range(L):
            cn = prev[l]
            cs = prev[l + 1] if l + 1 < L else stopvals[j]
            v, y0, z0, _ = solve2(s00 + (cs if f00 else cn), s01 + (cs if f01 else cn),
                                  s10 + (cs if f10 else cn), s11 + (cs if f11 else cn))
            cur[l] = v
            ys.append(y0)
            zs.append(z0)
        rows.append(cur)
        prev = cur
    U = np.array(rows, dtype=float)
    y0 = np.array(ys, dtype=float).reshape(J, L)
    z0 = np.array(zs, dtype=float).reshape(J, L)
    return U, np.stack([y0, 1.0 - y0], axis=-1), np.stack([z0, 1.0 - z0], axis=-1)


def _stopvals_constant(S: np.ndarray, J: int, stop: str, nominal: tuple[int, int]) -> list[float]:
    if stop == "zero":
        return [0.0] * (J + 1)
    s = float(S[nominal])
    return [0.0] + [float(j - 1) * s for j in range(1, J + 1)]


# --------------------------------------------------------------------------------------------
# public solvers
# --------------------------------------------------------------------------------------------
def edge_game_table(stage_cost: Any, max_stages: int, *, detections: int = 1, stop: str = "zero",
                    stop_cells: Any = ((0, 0),), nominal: Any = None) -> EdgeGameTable:
    """Edge-games of every length ``K = 0..max_stages`` for a constant S in one backward pass.

    ``U_0 = 0``, ``U_j^l = Val(S + C(U_{j-1}))`` (Eq. V_k - lvl1 in "stages remaining"); the
    K-stage game has ``V_k = U_{K-k}`` and plays the policy of row ``j = K - k + 1`` at stage k.

    Parameters
    ----------
    stage_cost : array_like, shape (m, n)
        Constant stage cost S (payoff to the attacker).
    max_stages : int
        Largest K kept (>= 1). Memory is O(max_stages * L * (m + n)).
    detections, stop, stop_cells, nominal
        As in :func:`solve_edge_game`.

    Returns
    -------
    EdgeGameTable

    Raises
    ------
    GameError
        Bad S (NaN, shape, time-varying), ``max_stages`` or options.

    References
    ----------
    Paper, Eq. (V_k - lvl1), Theorem 1 (2 x 2), Eq. (edge_weight) (w_e = V_0 for K_e).
    """
    S = _costs(stage_cost)
    if S.ndim != 2:
        raise GameError(f"stage_cost: a table needs a constant m x n matrix, got shape {S.shape}")
    J = _int(max_stages, "max_stages", 1)
    L, cells, nom, mask = _options(S, detections, stop, stop_cells, nominal)
    size = (J + 1) * (L + 1) * (1 + sum(S.shape))
    if size > MAX_TABLE_CELLS:
        raise SolverLimitError(f"edge-game table of {J} stages x {L} detections needs {size:.3g} "
                               f"cells (at most {MAX_TABLE_CELLS:.0e}): fewer stages per edge "
                               f"(a longer stage_length) or fewer detections")
    U, Y, Z = _backward(S, J, L, mask, _stopvals_constant(S, J, stop, nom))
    S = S.copy()
    S.flags.writeable = False
    return EdgeGameTable(stage_cost=S, max_stages=J, detections=L, stop=stop, stop_cells=cells,
                         nominal=nom, values_by_remaining=_frozen(U),
                         defender_by_remaining=_frozen(Y), attacker_by_remaining=_frozen(Z))


def edge_game_values(stage_cost: Any, max_stages: int, *, detections: int = 1, stop: str = "zero",
                     stop_cells: Any = ((0, 0),), nominal: Any = None) -> np.ndarray:
    """``V_0`` of the K-stage edge-game for every ``K = 0..max_stages`` (constant S, one pass).

    Parameters
    ----------
    stage_cost : array_like, shape (m, n)
    max_stages : int
    detections, stop, stop_cells, nominal
        As in :func:`solve_edge_game`.

    Returns
    -------
    numpy.ndarray, shape (max_stages + 1,)
        Entry K is ``V_0`` of the K-stage game (entry 0 is 0).

    Raises
    ------
    GameError
        As :func:`edge_game_table`.

    References
    ----------
    Paper, Eq. (V_k - lvl1); Eq. (edge_weight).
    """
    table = edge_game_table(stage_cost, max_stages, detections=detections, stop=stop,
                            stop_cells=stop_cells, nominal=nominal)
    return np.array(table.values)


def solve_edge_game(stage_cost: Any, stages: int | None = None, *, detections: int = 1,
                    stop: str = "zero", stop_cells: Any = ((0, 0),),
                    nominal: Any = None) -> EdgeGameResult:
    """Value and equilibrium behavioral policies of an edge-game (Eq. V_k - lvl1).

    Parameters
    ----------
    stage_cost : array_like, shape (m, n) or (K, m, n)
        Constant S or time-varying ``S^1..S^K`` (payoff to the attacker). Rows: defender actions
        (row 0 = D, last = ND); columns: attacker actions (column 0 = A, last = NA).
    stages : int, optional
        K >= 1; required for a constant S; must equal ``len(stage_cost)`` if both are given.
    detections : int
        L >= 1: the game stops at the L-th stop-cell play (L = 1 is the paper).
    stop : {"zero", "mobility"}
        Worth of the stopped state: 0 (the paper's recursion) or the nominal cost of the stages
        left.
    stop_cells : sequence of (row, column)
        The stop set M (default ``{(D, A)}``).
    nominal : (row, column), optional
        The nominal (mobility) cell; default (last row, last column) = (ND, NA).

    Returns
    -------
    EdgeGameResult

    Raises
    ------
    GameError
        NaN/inf or badly shaped S, ``stages`` not an integer >= 1 or inconsistent with S, bad
        ``stop``, ``detections`` or cells outside the matrix.

    References
    ----------
    Paper, Eqs. (V_k - lvl1), (V_k - lvl2), (V_k - final form); Theorem 1 for 2 x 2 (computed
    with the exact 2 x 2 solver, which also covers the saddle points where Theorem 1 fails).
    """
    S = _costs(stage_cost)
    if S.ndim == 2:
        if stages is None:
            raise GameError("stages: required for a constant stage_cost")
        K = _int(stages, "stages", 1)
        return edge_game_table(S, K, detections=detections, stop=stop, stop_cells=stop_cells,
                               nominal=nominal).result(K)
    K = S.shape[0]
    if stages is not None and _int(stages, "stages", 1) != K:
        raise GameError(f"stages: {stages} does not match the {K} stage matrices of stage_cost")
    L, cells, nom, mask = _options(S, detections, stop, stop_cells, nominal)
    stopvals = _stopvals_varying(S, stop, nom)  # indexed by stage k = 1..K
    # j-order: j stages remaining <=> stage k = K - j + 1
    U, Y, Z = _backward(S[::-1], K, L, mask, [0.0] + stopvals[::-1])
    return _make_result(U[::-1], Y[::-1], Z[::-1], K, L, stop, cells, nom)
