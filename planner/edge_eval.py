"""Validation of edge-game inputs and evaluation of arbitrary behavioral policies.

:func:`expected_cost` (forward) and :func:`best_response_value` (backward) value any per-stage,
per-detection-count policies of an edge-game, so that equilibria from
:mod:`planner.edge_game` can be checked against unilateral deviations. Both are re-exported by
:mod:`planner.edge_game`.

References
----------
Banik & Bopardikar, Section II (Nash equilibrium of the edge-game), Eq. (J_e) with the correction
of ``/work/shared/field-notes.md`` (Eq. J_e is exact only for stationary policies).
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from .errors import GameError

__all__ = ["expected_cost", "best_response_value"]

_STOPS = ("zero", "mobility")


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _int(x: Any, name: str, minimum: int) -> int:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Integral):
        raise GameError(f"{name}: must be an integer >= {minimum}, got {x!r}")
    if int(x) < minimum:
        raise GameError(f"{name}: must be an integer >= {minimum}, got {int(x)}")
    return int(x)


def _costs(stage_cost: Any) -> np.ndarray:
    try:
        arr = np.asarray(stage_cost)
        if arr.dtype.kind == "c":
            raise TypeError("complex entries")
        arr = arr.astype(float)
    except (TypeError, ValueError) as exc:
        raise GameError(f"stage_cost: must contain real numbers ({exc})") from None
    if arr.ndim not in (2, 3):
        raise GameError(f"stage_cost: must be an m x n matrix or a K x m x n array, got shape "
                        f"{arr.shape}")
    if arr.size == 0:
        raise GameError(f"stage_cost: is empty (shape {arr.shape})")
    if not np.isfinite(arr).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise GameError(f"stage_cost: entry {idx} is {arr[idx]!r}; entries must be finite")
    return arr


def _cell(c: Any, m: int, n: int, name: str) -> tuple[int, int]:
    try:
        i, j = c
    except (TypeError, ValueError):
        raise GameError(f"{name}: must be a (row, column) pair, got {c!r}") from None
    i, j = _int(i, f"{name} row", 0), _int(j, f"{name} column", 0)
    if i >= m or j >= n:
        raise GameError(f"{name}: cell ({i}, {j}) is outside the {m} x {n} stage matrix")
    return i, j


def _options(S: np.ndarray, detections: Any, stop: Any, stop_cells: Any, nominal: Any):
    m, n = S.shape[-2:]
    L = _int(detections, "detections", 1)
    if stop not in _STOPS:
        raise GameError(f"stop: must be 'zero' or 'mobility', got {stop!r}")
    try:
        cells_in = list(stop_cells)
    except TypeError:
        raise GameError(f"stop_cells: must be a sequence of (row, column) pairs, got "
                        f"{stop_cells!r}") from None
    cells = tuple(sorted({_cell(c, m, n, "stop_cells") for c in cells_in}))
    nom = (m - 1, n - 1) if nominal is None else _cell(nominal, m, n, "nominal")
    mask = np.zeros((m, n), dtype=bool)
    for i, j in cells:
        mask[i, j] = True
    return L, cells, nom, mask


def _stopvals_varying(S: np.ndarray, stop: str, nominal: tuple[int, int]) -> list[float]:
    """``sigma_k`` for k = 1..K (list index k-1): the stopped state's worth after stage k."""
    K = S.shape[0]
    if stop == "zero":
        return [0.0] * K
    nom = S[:, nominal[0], nominal[1]]
    suffix = np.concatenate([np.cumsum(nom[::-1])[::-1], [0.0]])  # suffix[i] = sum nom[i:]
    return [float(suffix[k]) for k in range(1, K + 1)]


# --------------------------------------------------------------------------------------------
# evaluating arbitrary behavioral policies
# --------------------------------------------------------------------------------------------
def _policy(p: Any, K: int | None, L: int, width: int, name: str) -> np.ndarray:
    try:
        arr = np.asarray(p, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GameError(f"{name}: must be numeric ({exc})") from None
    if arr.ndim == 2:
        arr = np.repeat(arr[:, None, :], L, axis=1)
    if arr.ndim != 3 or arr.shape[1:] != (L, width) or arr.shape[0] < 1 or \
            (K is not None and arr.shape[0] != K):
        want = f"({'K' if K is None else K}, {width}) or ({'K' if K is None else K}, {L}, {width})"
        raise GameError(f"{name}: expected shape {want}, got {np.shape(p)}")
    if not np.isfinite(arr).all() or arr.min() < -1e-12 or \
            np.abs(arr.sum(axis=-1) - 1.0).max() > 1e-9:
        raise GameError(f"{name}: every row must be a probability vector")
    return arr


def _setup(stage_cost, detections, stop, stop_cells, nominal):
    S = _costs(stage_cost)
    L, cells, nom, mask = _options(S, detections, stop, stop_cells, nominal)
    return S, L, nom, mask


def _expand(S: np.ndarray, K: int, name: str) -> np.ndarray:
    if S.ndim == 2:
        return np.broadcast_to(S, (K,) + S.shape)
    if S.shape[0] != K:
        raise GameError(f"{name}: has {K} stages but stage_cost has {S.shape[0]}")
    return S


def expected_cost(stage_cost: Any, defender: Any, attacker: Any, *, detections: int = 1,
                  stop: str = "zero", stop_cells: Any = ((0, 0),), nominal: Any = None) -> float:
    """Expected payoff J to the attacker of arbitrary behavioral policies (forward recursion).

    For L = 1: ``J = sum_k prod_{b<k} (1 - P_b(stop)) * y_k' S^k z_k`` (+ the mobility tail
    ``P_k(stop) * sum_{k'>k} s^{k'}_nominal`` when ``stop="mobility"``), with
    ``P_b(stop) = sum_{(i,j) in M} y_b[i] z_b[j]``; for L > 1 the probability mass is carried
    over the detection counts.

    Parameters
    ----------
    stage_cost : array_like, shape (m, n) or (K, m, n)
    defender, attacker : array_like, shapes (K, m) / (K, n) or (K, L, m) / (K, L, n)
        Per-stage (and per-detection-count) mixes; (K, m) means the same mix for every count.
    detections, stop, stop_cells, nominal
        As in :func:`solve_edge_game`.

    Returns
    -------
    float

    Raises
    ------
    GameError
        Bad S, options or policies (shape, not probability vectors).

    References
    ----------
    Paper, Eq. (J_e) corrected (errata: Eq. J_e is exact only for stationary policies).
    """
    S, L, nom, mask = _setup(stage_cost, detections, stop, stop_cells, nominal)
    m, n = S.shape[-2:]
    Y = _policy(defender, S.shape[0] if S.ndim == 3 else None, L, m, "defender")
    K = Y.shape[0]
    Z = _policy(attacker, K, L, n, "attacker")
    Sk = _expand(S, K, "defender")
    sig = _stopvals_varying(np.ascontiguousarray(Sk), stop, nom)
    maskf = mask.astype(float)
    p = np.zeros(L)
    p[0] = 1.0
    J = 0.0
    for k in range(K):
        new = np.zeros(L)
        for l in range(L):
            if p[l] == 0.0:
                continue
            y, z = Y[k, l], Z[k, l]
            J += p[l] * float(y @ Sk[k] @ z)
            q = float(y @ maskf @ z)
            if l + 1 < L:
                new[l + 1] += p[l] * q
            else:
                J += p[l] * q * sig[k]
            new[l] += p[l] * (1.0 - q)
        p = new
    return J


def best_response_value(stage_cost: Any, fixed_policy: Any, player: str, *, detections: int = 1,
                        stop: str = "zero", stop_cells: Any = ((0, 0),),
                        nominal: Any = None) -> float:
    """Exact best-response value of ``player`` against the other's fixed behavioral policy.

    Backward induction on (stage, detections so far), the responder choosing a pure action per
    state: ``W_{k-1}^l = max_j (y_k^l' A_k^l)_j`` (attacker responds to the defender's y) or
    ``min_i (A_k^l z_k^l)_i`` (defender responds to z), ``A_k^l = S^k + C(W_k)``.

    Parameters
    ----------
    stage_cost : array_like, shape (m, n) or (K, m, n)
    fixed_policy : array_like
        The OTHER player's policy: the defender's (K, m)/(K, L, m) when ``player="attacker"``,
        the attacker's (K, n)/(K, L, n) when ``player="defender"``.
    player : {"attacker", "defender"}
        Who best-responds.
    detections, stop, stop_cells, nominal
        As in :func:`solve_edge_game`.

    Returns
    -------
    float
        The best responder's optimal expected payoff (to the attacker) from the start.

    Raises
    ------
    GameError
        Bad S, options, policy or ``player``.

    References
    ----------
    Paper, Nash equilibrium definition of Section II (unilateral deviations); Eq. (V_k - lvl1).
    """
    if player not in ("attacker", "defender"):
        raise GameError(f"player: must be 'attacker' or 'defender', got {player!r}")
    S, L, nom, mask = _setup(stage_cost, detections, stop, stop_cells, nominal)
    m, n = S.shape[-2:]
    width, name = (m, "defender policy") if player == "attacker" else (n, "attacker policy")
    P = _policy(fixed_policy, S.shape[0] if S.ndim == 3 else None, L, width, name)
    K = P.shape[0]
    Sk = _expand(S, K, name)
    sig = _stopvals_varying(np.ascontiguousarray(Sk), stop, nom)
    W = np.zeros(L)
    for k in range(K - 1, -1, -1):
        new = np.empty(L)
        for l in range(L):
            cs = W[l + 1] if l + 1 < L else sig[k]
            A = Sk[k] + np.where(mask, cs, W[l])
            new[l] = float(np.max(P[k, l] @ A)) if player == "attacker" else \
                float(np.min(A @ P[k, l]))
        W = new
    return float(W[0])
