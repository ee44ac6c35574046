"""Sorties without flying: the game of the paper played by Monte Carlo, and its cost accounting.

One sortie: the defender draws a path from the secure mixed route (``SecureRoute.sample``
semantics: the meta-game's path mix y-hat*), the attacker draws an attack set from its own
distribution (:mod:`mission.flight.attacker`, independent generator). Each flown edge e is then played
stage by stage, k = 1..K_e, with ``l`` = detections so far on that edge:

- the defender plays y_k*(l) (``EdgeGameResult.defender_by_detections``), the attacker, if e is
  in the attack set and the attack is not yet disabled, plays its policy (z_k*(l) at equilibrium);
  otherwise it plays the "no attack" column (the last one);
- the stage cost S^k[i, j] is charged (rows = defender actions, columns = attacker actions);
- a detection is a play of a stop cell (default (D, A) = (0, 0)); it moves l to l + 1, and at
  l = L the attack is disabled (the stopped state of Eq. V_k - lvl1): every later stage on the edge
  costs 0 with ``stop="zero"`` (the paper's recursion) or its nominal cell S^k[ND, NA] with
  ``stop="mobility"``. This is exactly the edge-game recursion's accounting, so that
  E[cost of an attacked edge] = V_0 = w_e (Eq. edge_weight).

Two accountings of the edges that are flown but not attacked:

- ``accounting="paper"`` (default): an unattacked edge costs m_e = sum_k S^k[ND, NA]. This is what
  the meta-game matrix W of Eq. (meta-game_W_matrix) charges, i.e. W assumes the countermeasure is
  played only on the attacked edge (the defender "knows" where the attack is). The mean cost then
  estimates W_NE (Eq. MGZS-sol) against the equilibrium attacker, and is <= W_NE in expectation
  against any other attacker.
- ``accounting="field"``: the defender does not know which edge is attacked and plays y_k*(0) on
  every flown edge; defending an unattacked edge is charged S^k[D, NA] (generally S^k[i, NA] for
  defender action i). Attacked edges are played as above. Expected cost >= the paper's whenever
  S[D, NA] >= S[ND, NA].

:func:`play_edge` / :func:`play_stage` are the scalar versions (one edge, one stage) shared with
the live scheduler; :func:`simulate` is the vectorized Monte Carlo (per (edge, stage) over all the
sorties flying that edge, detection counts as arrays).

References
----------
S. Banik, S. D. Bopardikar, "Secure Route Planning Using Dynamic Games with Stopping States",
Section II (stopping state, Eq. J_e, Eq. edge_weight), Eq. (V_k - lvl1), Eq. (meta-game_W_matrix),
Eq. (MGZS-sol); the forward formula for non-stationary policies from the errata
(``/work/shared/field-notes.md``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import GameError

from mission.flight.attacker import (Attacker, _generator, equilibrium_attacker, fixed_attacker, nominal_cell,
                       sample_actions, stop_mask)
from mission.flight.edge_play import (ACCOUNTINGS, StageRecord, _check_accounting, expected_edge_cost,
                        play_edge, play_stage, stage_cost_of, stage_matrices)

_CHUNK = 1 << 22  # elements per vectorized block (runs x stages)

__all__ = [
    "ACCOUNTINGS", "StageRecord", "EdgeStats", "SimulationResult", "stage_cost_of",
    "stage_matrices", "play_stage", "play_edge", "expected_edge_cost", "simulate",
]

@dataclass(frozen=True)
class EdgeStats:
    """Per-edge outcome of a simulation.

    ``attacked_runs`` counts the sorties that flew the edge while it was attacked;
    ``mean_attacked_cost`` (NaN if none) and ``stderr`` are over those sorties; ``attacked_cost``
    is w_e (Eq. edge_weight), ``predicted_attacked_cost`` the exact expectation under the
    simulated attacker's policy (= w_e at equilibrium).
    """

    edge: int
    from_: Any
    to: Any
    flown_runs: int
    attacked_runs: int
    mean_attacked_cost: float
    stderr: float
    attacked_cost: float
    nominal_cost: float
    predicted_attacked_cost: float

    def to_dict(self) -> dict:
        return {"from": _plain(self.from_), "to": _plain(self.to),
                "flown_runs": self.flown_runs, "attacked_runs": self.attacked_runs,
                "mean_attacked_cost": _num(self.mean_attacked_cost), "stderr": _num(self.stderr),
                "attacked_cost": float(self.attacked_cost),
                "nominal_cost": float(self.nominal_cost),
                "predicted_attacked_cost": float(self.predicted_attacked_cost)}


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Outcome of :func:`simulate`.

    Attributes
    ----------
    runs, mean_cost, stderr : sorties, their mean total cost and its standard error.
    expected_cost : W_NE of the route (Eq. MGZS-sol).
    predicted_cost : the exact expectation of this simulation (attacker, accounting); equals W_NE
        for the equilibrium attacker with the paper accounting.
    costs : (runs,) per-sortie total cost.
    path_index : (runs,) index into ``route.meta.paths`` of each sortie's path.
    attack_index : (runs,) index into ``attacker.attacks`` of each sortie's attack set.
    edges : per-edge statistics for every edge on a path or in an attack set of the supports.
    accounting : "paper" | "field"; attacker : the attacker's name; seconds : wall time.
    """

    runs: int
    mean_cost: float
    stderr: float
    expected_cost: float
    predicted_cost: float
    costs: np.ndarray
    path_index: np.ndarray
    attack_index: np.ndarray
    edges: list[EdgeStats]
    accounting: str
    attacker: str
    seconds: float

    def to_dict(self) -> dict:
        """JSON-ready summary (keys: runs, mean_cost, stderr, expected_cost, edges [...], ...)."""
        return {"runs": self.runs, "mean_cost": self.mean_cost, "stderr": _num(self.stderr),
                "expected_cost": self.expected_cost, "predicted_cost": self.predicted_cost,
                "accounting": self.accounting, "attacker": self.attacker,
                "seconds": self.seconds, "edges": [e.to_dict() for e in self.edges]}


def _plain(x):
    return x.item() if isinstance(x, np.generic) else x


def _num(x: float):
    return None if not math.isfinite(x) else float(x)


def _stderr(x: np.ndarray) -> float:
    return float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan


def _play_attacked(game: Any, S: np.ndarray, rng_def: np.random.Generator, attacker: Attacker,
                   R: int) -> np.ndarray:
    """R independent plays of an attacked edge, vectorized per stage (detections as arrays)."""
    Y = np.asarray(game.defender_by_detections, dtype=float)
    K, L = Y.shape[0], Y.shape[1]
    mask = stop_mask(game, S.shape[1:])
    nom = nominal_cell(game, S.shape[1:])
    zero = game.stop == "zero"
    l = np.zeros(R, dtype=np.int64)
    active = np.ones(R, dtype=bool)
    cost = np.zeros(R)
    for k in range(K):
        i = sample_actions(Y[k][np.minimum(l, L - 1)], rng_def.random(R))
        j = attacker.draw_actions(game, k + 1, l)
        cost += np.where(active, S[k][i, j], 0.0 if zero else S[k][nom])
        l += active & mask[i, j]
        active &= l < L
    return cost


def _play_field(game: Any, S: np.ndarray, rng_def: np.random.Generator, R: int) -> np.ndarray:
    """R plays of an unattacked edge where the defender still plays y_k*(0) (field accounting)."""
    Y0 = np.asarray(game.defender_by_detections, dtype=float)[:, 0, :]
    K = Y0.shape[0]
    cdf = np.cumsum(Y0, axis=1)[:, :-1]
    col = S[:, :, -1]
    out = np.empty(R)
    step = max(1, _CHUNK // (K * max(1, cdf.shape[1])))
    for a in range(0, R, step):
        u = rng_def.random((min(step, R - a), K))
        i = (u[:, :, None] >= cdf[None]).sum(axis=2)
        out[a:a + u.shape[0]] = col[np.arange(K)[None, :], i].sum(axis=1)
    return out


def simulate(route: Any, runs: int, *, seed: Any = 0, attacker: Attacker | None = None,
             accounting: str = "paper", attack_edge: tuple | None = None,
             attack_policy: str = "always") -> SimulationResult:
    """Monte Carlo of ``runs`` sorties of the secure mixed route against an attacker.

    Parameters
    ----------
    route : SecureRoute
        Paths and their probabilities (Eq. MGZS-sol), per-edge games (Eq. V_k - lvl1).
    runs : number of sorties (>= 1).
    seed : int, SeedSequence, Generator or None. ``spawn(2)`` of it (of ``SeedSequence(seed)``
        for an int) seeds the defender (first) and, when ``attacker`` is not given, the attacker
        (second), independently. Same seed -> identical result.
    attacker : an :class:`Attacker` (its own generator, which advances); default: the
        equilibrium attacker (:func:`equilibrium_attacker`).
    accounting : "paper" (unattacked edges cost m_e, the W matrix) or "field" (the defender plays
        y* on every flown edge); see the module docstring.
    attack_edge, attack_policy : shorthand for ``attacker=fixed_attacker(route, attack_edge,
        attack_policy)`` seeded from ``seed``.

    Returns
    -------
    SimulationResult
        ``mean_cost`` estimates ``predicted_cost``; with the equilibrium attacker and the paper
        accounting that is W_NE (``expected_cost``); against any attacker it is <= W_NE.

    Raises
    ------
    GameError
        Bad ``runs``, ``seed``, ``accounting`` or ``attack_policy``, or both ``attacker`` and
        ``attack_edge`` given.
    RoadmapError
        ``attack_edge`` is not an edge of the roadmap.

    References
    ----------
    Eq. (meta-game_W_matrix), Eq. (MGZS-sol), Eq. (V_k - lvl1), Eq. (edge_weight).
    """
    t0 = time.perf_counter()
    _check_accounting(accounting)
    R, ss_def, ss_att = _runs_and_seeds(runs, seed)
    rng_def = _generator(ss_def)
    attacker = _the_attacker(route, attacker, attack_edge, attack_policy, ss_att)
    rm, meta = route.roadmap, route.meta

    probs = np.clip(np.asarray(meta.path_probabilities, dtype=float), 0.0, None)
    probs = probs / probs.sum()
    path_index = rng_def.choice(len(probs), size=R, p=probs)
    attack_index = attacker.draw_sets(R)

    on_path: dict[int, np.ndarray] = {}
    for p, edges in enumerate(meta.path_edges):
        for e in edges:
            on_path.setdefault(int(e), np.zeros(len(probs), dtype=bool))[p] = True
    usage = {e: float(probs[m].sum()) for e, m in on_path.items()}
    hit = attacker.marginals(rm.n_edges)
    support = sorted(set(on_path) | {int(e) for a in attacker.attacks for e in a})

    costs = np.zeros(R)
    stats: list[EdgeStats] = []
    predicted = 0.0
    games: dict[tuple[int, int], Any] = {}
    for e in support:
        key = (int(rm.cost_index[e]), int(rm.stages[e]))
        if key not in games:
            games[key] = route.edge_game(e)
        flown = np.flatnonzero(on_path[e][path_index]) if e in on_path else np.zeros(0, int)
        expected, edge_stats = _play_edge(route, e, games[key], key, attacker, accounting, hit[e],
                                          flown, attack_index, rng_def, costs)
        predicted += usage.get(e, 0.0) * expected
        stats.append(edge_stats)
    return SimulationResult(runs=R, mean_cost=float(costs.mean()), stderr=_stderr(costs),
                            expected_cost=float(route.value), predicted_cost=float(predicted),
                            costs=costs, path_index=path_index, attack_index=attack_index,
                            edges=stats, accounting=accounting, attacker=attacker.name,
                            seconds=time.perf_counter() - t0)


def _runs_and_seeds(runs: Any, seed: Any) -> tuple[int, Any, Any]:
    """The checked number of runs, and the defender's and attacker's seeds (``spawn(2)``)."""
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise GameError(f"runs: must be a positive integer, got {runs!r}")
    try:
        ss_def, ss_att = (seed.spawn(2) if isinstance(seed, (np.random.SeedSequence,
                                                             np.random.Generator))
                          else np.random.SeedSequence(seed).spawn(2))
    except (TypeError, ValueError) as exc:
        raise GameError(f"seed: must be a non-negative integer, SeedSequence, Generator or "
                        f"None, got {seed!r} ({exc})") from None
    return int(runs), ss_def, ss_att


def _the_attacker(route: Any, attacker: Attacker | None, attack_edge: tuple | None,
                  attack_policy: str, ss_att: Any) -> Attacker:
    """The given attacker, a fixed one on ``attack_edge``, or (default) the equilibrium one."""
    if attack_edge is not None:
        if attacker is not None:
            raise GameError("attacker: give either attacker or attack_edge, not both")
        attacker = fixed_attacker(route, attack_edge, attack_policy, seed=ss_att)
    elif attacker is None:
        attacker = equilibrium_attacker(route, seed=ss_att)
    return attacker


def _play_edge(route: Any, e: int, game: Any, key: tuple[int, int], attacker: Attacker,
               accounting: str, hit_e: float, flown: np.ndarray, attack_index: np.ndarray,
               rng_def: np.random.Generator, costs: np.ndarray) -> tuple[float, EdgeStats]:
    """Play edge ``e`` in the runs that fly it (adding to ``costs``).

    Returns its expected cost when flown (attacked with probability ``hit_e``) and its stats.
    """
    rm = route.roadmap
    S = stage_matrices(rm.stage_costs[key[0]], key[1])
    w_e, m_e = float(route.costs.attacked[e]), float(route.costs.nominal[e])
    j_att = expected_edge_cost(game, S, attack_policy=attacker.policy)
    j_free = (m_e if accounting == "paper"
              else expected_edge_cost(game, S, attacked=False, accounting="field"))
    expected = hit_e * j_att + (1.0 - hit_e) * j_free
    under = attacker.sets_containing(e)[attack_index[flown]]
    att_runs, free_runs = flown[under], flown[~under]
    c_att = _play_attacked(game, S, rng_def, attacker, att_runs.size)
    costs[att_runs] += c_att
    if accounting == "paper":
        costs[free_runs] += m_e
    else:
        costs[free_runs] += _play_field(game, S, rng_def, free_runs.size)
    u, v = rm.edge_nodes(e)
    return expected, EdgeStats(edge=e, from_=u, to=v, flown_runs=int(flown.size),
                               attacked_runs=int(att_runs.size),
                               mean_attacked_cost=float(c_att.mean()) if c_att.size else math.nan,
                               stderr=_stderr(c_att), attacked_cost=w_e, nominal_cost=m_e,
                               predicted_attacked_cost=float(j_att))
