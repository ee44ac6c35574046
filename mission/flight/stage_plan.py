"""The defender's side of a flown sortie, without any I/O: draws, decisions and stage costs.

Shared by the live scheduler (:mod:`mission.flight.scheduler`), baked missions (:mod:`mission.flight.fly`) and
the tests. Decisions are deterministic for a seed regardless of timing: one uniform per
(path_index, stage) is drawn up front, in flight order (:func:`draw_uniforms`), and stage k of an
edge with l detections so far defends iff that uniform picks a defend action of y_k*(l)
(:func:`decide`, inverse-CDF as :func:`mission.flight.attacker.sample_actions`), so a missed stage never
shifts the later draws.

Costs (:func:`flown_costs`) are the "field" accounting of :mod:`mission.flight.simulate`, replayed on what
actually happened: S^k[i, j] with i the countermeasure row played and j the attacker's column,
after L detections on an edge the stopping state (0 or S^k[ND, NA], Eq. V_k - lvl1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from mission.flight.attacker import nominal_cell, sample_actions
from mission.flight.edge_play import expected_edge_cost, stage_cost_of, stage_matrices

__all__ = ["DEFEND_POLICIES", "Decision", "stage_keys", "draw_uniforms", "decide", "bake_decisions", "stage_costs",
           "flown_costs", "expected_field_cost"]


#: the defender's per-stage policy: the equilibrium y_k* or a fixed one (``fly --defend-policy``)
DEFEND_POLICIES = ("equilibrium", "always", "never")


@dataclass(frozen=True)
class Decision:
    """y_k*(l) applied to one uniform: whether to defend, and with which probability."""

    defend: bool
    defend_probability: float
    action: int            # defender row (0 = defend ... m-1 = no defend)


def stage_keys(roadmap: Any, edges: Sequence[int]) -> list[tuple[int, int]]:
    """(path_index, stage) for every stage of the path ``edges``, in flight order."""
    return [(p, k) for p, e in enumerate(edges) for k in range(1, int(roadmap.stages[e]) + 1)]


def draw_uniforms(roadmap: Any, edges: Sequence[int],
                  rng: np.random.Generator | np.random.SeedSequence | int | None
                  ) -> dict[tuple[int, int], float]:
    """One uniform in [0, 1) per (path_index, stage), drawn up front in flight order."""
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    keys = stage_keys(roadmap, edges)
    u = gen.random(len(keys))
    return {key: float(x) for key, x in zip(keys, u)}


def decide(game: Any, stage: int, detections: int, u: float, *, stopped: bool = False,
           policy: str | None = None) -> Decision:
    """The defender's action at ``stage`` with ``detections`` so far, chosen by the uniform ``u``.

    Parameters
    ----------
    game : EdgeGameResult (``defender_by_detections`` = y_k*(l), shape (K, L, m))
    stage : k in 1..K; detections : l (clipped to L - 1)
    u : the stage's uniform (:func:`draw_uniforms`)
    stopped : the edge-game is over (L detections): never defend
    policy : None / "equilibrium" (y_k*), or a fixed policy "always" / "never" (calibration
        flights, :mod:`mission.flight.calibrate`: the stage condition is forced; the
        stopping state still switches off)

    Returns
    -------
    Decision

    References
    ----------
    Eq. (V_k - lvl1): y_k*(l), the equilibrium of the stage game with the continuation values.
    """
    Y = np.asarray(game.defender_by_detections, dtype=float)
    m = Y.shape[2]
    if stopped:
        return Decision(False, 0.0, m - 1)
    if policy in DEFEND_POLICIES[1:]:
        return Decision(True, 1.0, 0) if policy == "always" else Decision(False, 0.0, m - 1)
    y = Y[int(stage) - 1, min(int(detections), Y.shape[1] - 1)]
    i = int(sample_actions(y, np.asarray(float(u))))
    return Decision(i != m - 1, float(1.0 - y[-1]), i)


def bake_decisions(route: Any, edges: Sequence[int], uniforms: dict,
                   policy: str | None = None) -> list[list[bool]]:
    """Per path edge, the K_e defend booleans of a baked mission: y_k*(0) with the same uniforms
    as the live scheduler (a baked mission cannot react to detections), or a fixed ``policy``."""
    rm = route.roadmap
    return [[decide(route.edge_game(e), k, 0, uniforms[(p, k)], policy=policy).defend
             for k in range(1, int(rm.stages[e]) + 1)] for p, e in enumerate(edges)]


def stage_costs(roadmap: Any, edge: int) -> np.ndarray:
    """S^1..S^K of ``edge`` as a (K, m, n) array."""
    spec = roadmap.stage_costs[int(roadmap.cost_index[edge])]
    return np.asarray(stage_matrices(spec, int(roadmap.stages[edge])), dtype=float)


def _cell_cost(S: np.ndarray, k: int, defend: bool, attack: bool) -> float:
    if S.shape[1:] == (2, 2):
        return stage_cost_of(S, k, defend, attack)
    m, n = S.shape[1:]
    return float(S[k - 1, 0 if defend else m - 1, 0 if attack else n - 1])


def flown_costs(route: Any, edges: Sequence[int], outcomes: Sequence[tuple]) -> list[tuple]:
    """Stage costs actually incurred on a flown path (field accounting).

    Parameters
    ----------
    route : SecureRoute
    edges : roadmap edge indices of the path, in flight order
    outcomes : (path_index, stage, defend, attack, detected) per flown stage, in flight order;
        ``defend`` is the countermeasure state during the leg (a detection implies it was on)

    Returns
    -------
    list of (cost, stopped)
        ``stopped``: the edge-game was already over at that stage (L detections before it).

    References
    ----------
    Eq. (V_k - lvl1) (stopping state after L detections; ``stop`` zero or mobility), Section II
    (stage cost S^k_{ij}).
    """
    rm = route.roadmap
    count: dict[int, int] = {}
    out: list[tuple] = []
    for p, k, defend, attack, detected in outcomes:
        e = int(edges[p])
        game = route.edge_game(e)
        S = stage_costs(rm, e)
        l = count.get(p, 0)
        if l >= int(game.detections):
            after = 0.0 if game.stop == "zero" else float(S[k - 1][nominal_cell(game, S.shape[1:])])
            out.append((after, True))
            continue
        out.append((_cell_cost(S, k, bool(defend or detected), bool(attack)), False))
        if detected:
            count[p] = l + 1
    return out


def expected_field_cost(route: Any, edges: Sequence[int], attack_probability: Sequence[float],
                        attack_policy: str = "equilibrium") -> float:
    """Exact expected cost of flying ``edges`` with the field accounting.

    Each edge is attacked with probability ``attack_probability[e]`` (the attacker's marginal),
    then costs :func:`~mission.flight.edge_play.expected_edge_cost` attacked (its policy) or unattacked
    (``accounting="field"``: the defender still plays y_k*(0)).

    References
    ----------
    Eq. (J_e) as corrected in the errata (non-stationary policies), Eq. (edge_weight).
    """
    rm = route.roadmap
    total = 0.0
    for e in edges:
        game, S = route.edge_game(int(e)), stage_costs(rm, int(e))
        q = float(attack_probability[int(e)])
        hit = expected_edge_cost(game, S, attacked=True, attack_policy=attack_policy) if q > 0 else 0.0
        free = expected_edge_cost(game, S, attacked=False, accounting="field") if q < 1 else 0.0
        total += q * hit + (1.0 - q) * free
    return float(total)
