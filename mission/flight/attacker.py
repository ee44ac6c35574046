"""The attack model of a sortie: who attacks which edge, and what the attacker plays per stage.

An :class:`Attacker` owns its own :class:`numpy.random.Generator` (independent of the defender's)
and draws, for each sortie, one attack set (a tuple of edge indices) from a distribution, then, at
every stage of every attacked edge still under attack, one attacker action from a per-stage policy:

- ``policy="equilibrium"``: the edge-game's equilibrium strategy z_k*(l) for stage k and l
  detections so far (Eq. V_k - lvl1 / Theorem 1; ``EdgeGameResult.attacker_by_detections``);
- ``policy="always"``: the attack action (column 0, ``A``) at every stage;
- ``policy="never"``: the no-attack action (last column, ``NA``) at every stage.

:func:`equilibrium_attacker` draws attack sets from the meta-game's equilibrium mix z-hat*
(Eq. MGZS-sol); :func:`fixed_attacker` always targets one edge, with any of the three policies:
against it the defender's equilibrium mix guarantees an expected cost <= W_NE.

The generator advances as the attacker draws; build a new attacker with the same seed to replay a
simulation exactly.

References
----------
S. Banik, S. D. Bopardikar, "Secure Route Planning Using Dynamic Games with Stopping States",
Section II (edge-game, meta-game), Eq. (meta-game_W_matrix), Eq. (MGZS-sol), Eq. (V_k - lvl1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import GameError

__all__ = [
    "ATTACK_POLICIES", "Attacker", "equilibrium_attacker", "fixed_attacker",
    "attack_distribution", "sample_actions", "stop_mask", "nominal_cell",
]

#: The per-stage attack policies an :class:`Attacker` can follow.
ATTACK_POLICIES = ("equilibrium", "always", "never")

SeedLike = int | np.random.SeedSequence | np.random.Generator | None


def _generator(seed: SeedLike) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _check_policy(policy: str) -> str:
    if policy not in ATTACK_POLICIES:
        raise GameError(f"attack policy: must be one of {', '.join(ATTACK_POLICIES)}, "
                        f"got {policy!r}")
    return policy


def attack_distribution(game: Any, stage: int, policy: str = "equilibrium") -> np.ndarray:
    """The attacker's mixed action at ``stage`` for every detection count so far.

    Parameters
    ----------
    game : EdgeGameResult
        The edge's equilibrium (``attacker_by_detections`` of shape (K, L, n)).
    stage : int
        k in 1..K.
    policy : {"equilibrium", "always", "never"}
        z_k*(l) of Eq. (V_k - lvl1), the attack column 0 surely, or the no-attack (last) column.

    Returns
    -------
    numpy.ndarray
        Shape (L, n): row l is the attacker's distribution with l detections so far.

    Raises
    ------
    GameError
        Unknown policy or a stage outside 1..K.
    """
    _check_policy(policy)
    Z = np.asarray(game.attacker_by_detections, dtype=float)
    K = Z.shape[0]
    if not 1 <= int(stage) <= K:
        raise GameError(f"stage: must be in 1..{K}, got {stage}")
    if policy == "equilibrium":
        return Z[int(stage) - 1]
    out = np.zeros(Z.shape[1:], dtype=float)
    out[:, 0 if policy == "always" else -1] = 1.0
    return out


def sample_actions(probabilities: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """Inverse-CDF sampling of one action per row: the action i with cdf[i-1] <= u < cdf[i].

    Parameters
    ----------
    probabilities : (R, a) or (a,) mixed actions (rows need not be renormalised: the last action
        takes whatever mass the others leave).
    draws : (R,) uniforms in [0, 1).

    Returns
    -------
    numpy.ndarray
        int64 (R,) action indices in 0..a-1. For two actions, action 0 iff u < p[0].
    """
    P = np.asarray(probabilities, dtype=float)
    u = np.asarray(draws, dtype=float)
    cdf = np.cumsum(P, axis=-1)[..., :-1]
    if P.ndim == 1:
        return (u[..., None] >= cdf).sum(axis=-1).astype(np.int64)
    return (u[:, None] >= cdf).sum(axis=1).astype(np.int64)


def stop_mask(game: Any, shape: tuple[int, int]) -> np.ndarray:
    """Boolean (m, n) mask of the edge-game's stop cells (default: (D, A) = (0, 0))."""
    mask = np.zeros(shape, dtype=bool)
    for i, j in getattr(game, "stop_cells", None) or ((0, 0),):
        mask[int(i), int(j)] = True
    return mask


def nominal_cell(game: Any, shape: tuple[int, int]) -> tuple[int, int]:
    """The mobility cell (ND, NA) of the edge-game (default: last row, last column)."""
    cell = getattr(game, "nominal", None)
    if cell is None or np.ndim(cell) != 1 or len(cell) != 2:
        return shape[0] - 1, shape[1] - 1
    return int(cell[0]), int(cell[1])


@dataclass(frozen=True, eq=False)
class Attacker:
    """An attacker: a distribution over attack sets and a per-stage policy, with its own RNG.

    Attributes
    ----------
    attacks : tuple of tuples of edge indices, the attack sets it may pick.
    probabilities : (len(attacks),) probability of each set (sums to 1).
    policy : {"equilibrium", "always", "never"} per-stage play on an attacked edge.
    rng : the attacker's own generator (advances as it draws).
    name : short description, e.g. ``"equilibrium"`` or ``"fixed S-T always"``.
    """

    attacks: tuple[tuple[int, ...], ...]
    probabilities: np.ndarray
    policy: str
    rng: np.random.Generator = field(repr=False)
    name: str = "equilibrium"

    def __post_init__(self) -> None:
        _check_policy(self.policy)
        p = np.asarray(self.probabilities, dtype=float)
        if len(self.attacks) == 0 or p.shape != (len(self.attacks),):
            raise GameError(f"attacker: needs one probability per attack set, got shape "
                            f"{p.shape} for {len(self.attacks)} sets")
        if not np.all(np.isfinite(p)) or p.sum() <= 0:
            raise GameError("attacker: attack probabilities must be finite with a positive sum")
        p = np.clip(p, 0.0, None)
        p = p / p.sum()
        p.flags.writeable = False
        object.__setattr__(self, "probabilities", p)

    # -- attack sets ---------------------------------------------------------------------
    def draw_sets(self, runs: int) -> np.ndarray:
        """Indices into ``attacks`` for ``runs`` sorties (one draw each from ``rng``)."""
        return self.rng.choice(len(self.attacks), size=int(runs), p=self.probabilities)

    def draw_set(self) -> tuple[int, ...]:
        """The attack set of one sortie (edge indices)."""
        return self.attacks[int(self.rng.choice(len(self.attacks), p=self.probabilities))]

    def sets_containing(self, edge: int) -> np.ndarray:
        """Boolean (len(attacks),): which attack sets contain ``edge``."""
        return np.fromiter((int(edge) in a for a in self.attacks), dtype=bool,
                           count=len(self.attacks))

    def marginals(self, n_edges: int) -> np.ndarray:
        """P(edge e is attacked), shape (n_edges,)."""
        out = np.zeros(int(n_edges), dtype=float)
        for a, q in zip(self.attacks, self.probabilities):
            for e in set(a):
                out[int(e)] += q
        return out

    # -- per-stage play ------------------------------------------------------------------
    def stage_policy(self, game: Any, stage: int) -> np.ndarray:
        """(L, n) mixed action per detection count at ``stage`` (:func:`attack_distribution`)."""
        return attack_distribution(game, stage, self.policy)

    def draw_actions(self, game: Any, stage: int, detections: np.ndarray) -> np.ndarray:
        """One action per sortie at ``stage`` given each sortie's detections so far.

        Parameters
        ----------
        game : EdgeGameResult of the attacked edge.
        stage : k in 1..K.
        detections : int (R,) detections so far (clipped to L - 1 for the lookup).

        Returns
        -------
        numpy.ndarray
            int64 (R,) attacker action indices (0 = attack, last = no attack); consumes R
            uniforms from ``rng``.
        """
        Z = self.stage_policy(game, stage)
        l = np.minimum(np.asarray(detections, dtype=np.int64), Z.shape[0] - 1)
        return sample_actions(Z[l], self.rng.random(l.shape[0]))

    def draw_action(self, game: Any, stage: int, detections: int = 0) -> tuple[int, float, float]:
        """Scalar version: ``(action, P(attack), draw)`` at ``stage`` with ``detections`` so far.

        P(attack) is the probability of any non-"no attack" action (z_k[A] for 2 actions).
        """
        Z = self.stage_policy(game, stage)
        z = Z[min(int(detections), Z.shape[0] - 1)]
        u = float(self.rng.random())
        return int(sample_actions(z, np.asarray(u))), float(1.0 - z[-1]), u

    def to_dict(self, roadmap: Any = None) -> dict:
        """JSON-ready description (attack sets as [from, to] node-id pairs when ``roadmap``)."""
        def edge(e: int):
            if roadmap is None:
                return int(e)
            return [_plain(x) for x in roadmap.edge_nodes(int(e))]

        return {"name": self.name, "policy": self.policy,
                "attacks": [{"edges": [edge(e) for e in a], "probability": float(q)}
                            for a, q in zip(self.attacks, self.probabilities)]}


def _plain(x):
    return x.item() if isinstance(x, np.generic) else x


def equilibrium_attacker(route: Any, seed: SeedLike = None) -> Attacker:
    """The meta-game's equilibrium attacker: attack sets ~ z-hat* and z_k* on attacked edges.

    Parameters
    ----------
    route : SecureRoute
        Its ``meta.attacks`` / ``meta.attack_probabilities`` (Eq. MGZS-sol) are the attack mix.
    seed : int, SeedSequence, Generator or None
        The attacker's own randomness (keep it independent of the defender's).

    Returns
    -------
    Attacker
        ``policy="equilibrium"``.

    References
    ----------
    Eq. (MGZS-sol) (attack mix), Eq. (V_k - lvl1) (per-stage play z_k*).
    """
    attacks = tuple(tuple(int(e) for e in a) for a in route.meta.attacks)
    return Attacker(attacks=attacks, probabilities=np.asarray(route.meta.attack_probabilities,
                                                              dtype=float),
                    policy="equilibrium", rng=_generator(seed), name="equilibrium")


def fixed_attacker(route: Any, edge: tuple, policy: str = "always",
                   seed: SeedLike = None) -> Attacker:
    """An attacker that always targets one edge (a non-equilibrium attack set).

    Parameters
    ----------
    route : SecureRoute
    edge : (u, v)
        Node ids as in the roadmap file (either order for undirected roadmaps).
    policy : {"always", "never", "equilibrium"}
        Attack at every stage, never attack, or play z_k*.
    seed : the attacker's randomness.

    Returns
    -------
    Attacker

    Raises
    ------
    RoadmapError
        If the roadmap has no edge (u, v).
    GameError
        Unknown policy or an edge that is not a pair.

    References
    ----------
    Eq. (MGZS-sol): against any attacker the defender's equilibrium mix costs at most W_NE in
    expectation (the edge-game equilibrium bounds every per-edge deviation by w_e).
    """
    _check_policy(policy)
    if not isinstance(edge, (tuple, list)) or len(edge) != 2:
        raise GameError(f"attack edge: must be a (from, to) pair of node ids, got {edge!r}")
    u, v = edge
    e = int(route.roadmap.edge_index(u, v))
    return Attacker(attacks=((e,),), probabilities=np.ones(1), policy=policy,
                    rng=_generator(seed), name=f"fixed {u}-{v} {policy}")
