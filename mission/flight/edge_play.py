"""Playing one edge of a sortie, stage by stage: scalar play and exact expected cost.

Shared by the vectorized Monte Carlo (:mod:`mission.flight.simulate`) and the live countermeasure
scheduler: :func:`play_stage` / :func:`play_edge` draw the defender's and the attacker's actions
from the edge-game equilibrium (Eq. V_k - lvl1) and charge S^k; :func:`expected_edge_cost` is the
exact expectation of that play (the errata's corrected Eq. J_e). The accounting rules are those of
:mod:`mission.flight.simulate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import GameError

from mission.flight.attacker import Attacker, attack_distribution, nominal_cell, sample_actions, stop_mask

__all__ = ["ACCOUNTINGS", "StageRecord", "stage_cost_of", "stage_matrices", "play_stage",
           "play_edge", "expected_edge_cost"]

#: Ways to charge flown edges that are not attacked (see the module docstring).
ACCOUNTINGS = ("paper", "field")


def _check_accounting(accounting: str) -> str:
    if accounting not in ACCOUNTINGS:
        raise GameError(f"accounting: must be 'paper' or 'field', got {accounting!r}")
    return accounting


def stage_matrices(stage_cost: Any, stages: int) -> np.ndarray:
    """S^1..S^K as one (K, m, n) array (a constant (m, n) S is repeated); GameError if the
    shape is neither (m, n) nor (``stages``, m, n)."""
    S = np.asarray(stage_cost, dtype=float)
    K = int(stages)
    if S.ndim == 2:
        return np.broadcast_to(S, (K,) + S.shape)
    if S.ndim != 3 or S.shape[0] != K:
        raise GameError(f"stage_cost: expected an (m, n) matrix or {K} matrices, "
                        f"got shape {S.shape}")
    return S


def stage_cost_of(S: Any, k: int, defend: bool, attack: bool) -> float:
    """The stage cost S^k[i, j] of a 2-action stage game (Section II).

    Parameters
    ----------
    S : (2, 2) constant stage cost or (K, 2, 2) time-varying S^1..S^K.
    k : stage, 1-based (any k >= 1 for a constant S).
    defend, attack : row D (0) vs ND (1); column A (0) vs NA (1).

    Returns
    -------
    float

    Raises
    ------
    GameError
        S is not 2 x 2 per stage, or k is outside 1..K.

    References
    ----------
    Section II: the attacker's payoff S^k_{ij} at stage k.
    """
    A = np.asarray(S, dtype=float)
    if A.shape[-2:] != (2, 2) or A.ndim not in (2, 3):
        raise GameError(f"stage_cost_of: needs 2 x 2 stage matrices, got shape {A.shape}")
    if int(k) < 1 or (A.ndim == 3 and int(k) > A.shape[0]):
        top = A.shape[0] if A.ndim == 3 else "K"
        raise GameError(f"stage_cost_of: stage k must be in 1..{top}, got {k}")
    M = A if A.ndim == 2 else A[int(k) - 1]
    return float(M[0 if defend else 1, 0 if attack else 1])


@dataclass(frozen=True)
class StageRecord:
    """What happened at one stage of one edge (the scheduler logs these).

    ``defend_probability`` = P(defender plays a defend action) = 1 - y_k[ND]; ``draw`` = the
    uniform that chose the defender's action (NaN when it does not act: paper accounting on an
    unattacked edge, or after the stop); likewise ``attack_probability`` / ``attack_draw``.
    """

    stage: int
    detections: int          # detections so far, before this stage
    attacked: bool           # the edge is in the attack set
    active: bool             # the attack is still enabled at this stage
    defend_probability: float
    draw: float
    defend: bool
    attack_probability: float
    attack_draw: float
    attack: bool
    detected: bool
    cost: float
    defender_action: int
    attacker_action: int


def play_stage(rng_def: np.random.Generator, rng_att: Any, game: Any, stage_cost: Any,
               stage: int, detections: int = 0, *, attacked: bool = True,
               attack_policy: str | None = None, accounting: str = "paper") -> StageRecord:
    """Play stage k of one edge (scalar): draw both actions, charge S^k, flag a detection.

    Parameters
    ----------
    rng_def : the defender's generator.
    rng_att : the attacker's generator, or an :class:`Attacker` (its rng and policy); unused
        when the edge is not attacked.
    game : EdgeGameResult of the edge (y_k*(l), z_k*(l), detections L, stop).
    stage_cost : (m, n) or (K, m, n) stage costs of the edge.
    stage : k in 1..K; detections : l, detections so far on this edge.
    attacked : the edge is in the attack set.
    attack_policy : "equilibrium" | "always" | "never" (default: the Attacker's, else equilibrium).
    accounting : "paper" | "field" (how an unattacked edge is charged, see the module docstring).

    Returns
    -------
    StageRecord

    References
    ----------
    Eq. (V_k - lvl1): stage cost S^k plus the stopping state (0 or mobility) after L detections.
    """
    _check_accounting(accounting)
    Y = np.asarray(game.defender_by_detections, dtype=float)
    K, L = Y.shape[0], Y.shape[1]
    if not 1 <= int(stage) <= K:
        raise GameError(f"stage: must be in 1..{K}, got {stage}")
    S = stage_matrices(stage_cost, K)[int(stage) - 1]
    m, n = S.shape
    k, l = int(stage), int(detections)
    nan = math.nan
    if attacked and l >= L:  # stopped state: the attack is disabled
        after = 0.0 if game.stop == "zero" else float(S[nominal_cell(game, S.shape)])
        return StageRecord(k, l, True, False, 0.0, nan, False, 0.0, nan, False, False, after,
                           m - 1, n - 1)
    if not attacked and accounting == "paper":
        i, j = nominal_cell(game, S.shape)
        return StageRecord(k, l, False, False, 0.0, nan, i != m - 1, 0.0, nan, j != n - 1,
                           False, float(S[i, j]), i, j)
    y = Y[k - 1, min(l, L - 1)] if attacked else Y[k - 1, 0]
    u = float(rng_def.random())
    i = int(sample_actions(y, np.asarray(u)))
    pa, ua, j = 0.0, nan, n - 1
    if attacked:
        rng, policy = ((rng_att.rng, attack_policy or rng_att.policy)
                       if isinstance(rng_att, Attacker) else (rng_att, attack_policy or
                                                               "equilibrium"))
        z = attack_distribution(game, k, policy)[l]
        ua = float(rng.random())
        j = int(sample_actions(z, np.asarray(ua)))
        pa = float(1.0 - z[-1])
    detected = bool(attacked and stop_mask(game, S.shape)[i, j])
    return StageRecord(k, l, bool(attacked), bool(attacked), float(1.0 - y[-1]), u, i != m - 1,
                       pa, ua, j != n - 1, detected, float(S[i, j]), i, j)


def play_edge(rng_def: np.random.Generator, rng_att: Any, game: Any, stage_cost: Any,
              attacked: bool, *, attack_policy: str | None = None,
              accounting: str = "paper") -> list[StageRecord]:
    """Play one edge's K stages (scalar): :func:`play_stage` with the detection count carried.

    Returns
    -------
    list of StageRecord, one per stage; ``sum(r.cost for r in records)`` is the edge's cost,
    whose expectation is w_e (attacked, equilibrium) or m_e (unattacked, paper accounting).

    References
    ----------
    Eq. (V_k - lvl1), Eq. (edge_weight).
    """
    K = int(np.asarray(game.defender_by_detections).shape[0])
    out: list[StageRecord] = []
    l = 0
    for k in range(1, K + 1):
        rec = play_stage(rng_def, rng_att, game, stage_cost, k, l, attacked=attacked,
                         attack_policy=attack_policy, accounting=accounting)
        l += int(rec.detected)
        out.append(rec)
    return out


def expected_edge_cost(game: Any, stage_cost: Any, *, attacked: bool = True,
                       attack_policy: str = "equilibrium", accounting: str = "paper") -> float:
    """Exact expected cost of one edge under the simulated play (what :func:`play_edge` averages).

    Forward recursion over the detection-count distribution (the errata's corrected Eq. J_e for
    non-stationary policies, extended to L detections and both stop modes):
    J = sum_k [ sum_l P(k, l) y_k(l)' S^k z_k(l) + P(stopped before k) * after_k ].

    Returns
    -------
    float
        w_e = V_0 for an attacked edge at equilibrium; m_e for an unattacked edge with the paper
        accounting; sum_k y_k(0)' S^k[:, NA] with the field accounting.

    References
    ----------
    Eq. (J_e) (corrected), Eq. (V_k - lvl1), Eq. (edge_weight).
    """
    _check_accounting(accounting)
    Y = np.asarray(game.defender_by_detections, dtype=float)
    K, L = Y.shape[0], Y.shape[1]
    S = stage_matrices(stage_cost, K)
    m, n = S.shape[1:]
    if not attacked:
        if accounting == "paper":
            return float(S[(slice(None),) + nominal_cell(game, (m, n))].sum())
        return float(np.einsum("km,km->", Y[:, 0, :], S[:, :, -1]))
    mask = stop_mask(game, (m, n)).astype(float)
    nom = S[(slice(None),) + nominal_cell(game, (m, n))]
    p = np.zeros(L)
    p[0] = 1.0
    stopped, total = 0.0, 0.0
    for k in range(K):
        Z = attack_distribution(game, k + 1, attack_policy)
        stage = np.einsum("lm,mn,ln->l", Y[k], S[k], Z)
        det = np.einsum("lm,mn,ln->l", Y[k], mask, Z)
        total += float(p @ stage) + stopped * (0.0 if game.stop == "zero" else float(nom[k]))
        moved = p * det
        p = p - moved
        p[1:] += moved[:-1]
        stopped += float(moved[-1])
    return total
