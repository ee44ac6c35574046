"""The in-flight attacker: the attack model of :mod:`mission.flight.attacker` bound to the embedded
vehicle's attack hook.

The embedded vehicle (:class:`mission.vehicle.sim.Vehicle`) evaluates ``attack(seq, sim_time)`` once
when the leg towards NAV item ``seq`` starts; when the leg is stage k of a flown edge e
(:attr:`mission.link.items.Mission.stage_of_seq`), :class:`FlightAttacker` answers from its own
randomness, as the equilibrium attacker of the paper plays:

- the attack set (which edge(s) are attacked) is drawn once, first, from the attacker's
  distribution (the meta-game's z-hat*, Eq. MGZS-sol, or a fixed edge);
- then one uniform per stage of the flown path is drawn up front, in flight order, so the
  decisions do not depend on timing (a stage the vehicle never flies does not shift the others);
- on an attacked edge with l detections so far (counted from the vehicle's own DETECTED events),
  stage k is attacked iff the uniform picks a non-"no attack" action of z_k*(l)
  (``attack_distribution``: equilibrium, always or never); once l = L the attack is disabled
  (the stopping state of Eq. V_k - lvl1).

The vehicle then reports ``ATTACK seq=n`` and, if the countermeasure is on while the attack is
active, ``DETECTED seq=n`` over MAVLink: the scheduler learns of them as from a real
countermeasure.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from planner.errors import MissionError

from mission.flight.attacker import (ATTACK_POLICIES, Attacker, attack_distribution, equilibrium_attacker,
                       fixed_attacker, sample_actions)

__all__ = ["AttackDecision", "FlightAttacker", "attacker_model"]


@dataclass(frozen=True)
class AttackDecision:
    """One evaluation of the attack hook on a stage leg."""

    path_index: int
    edge: int
    stage: int
    seq: int
    sim_time: float
    attacked_edge: bool       # the edge is in the attack set
    detections: int           # detections on the edge before this stage
    attack_probability: float
    draw: float
    attack: bool


class FlightAttacker:
    """An attacker for one sortie, callable as the vehicle's attack hook ``(seq, sim_time) -> bool``.

    Parameters
    ----------
    route : planner.route.SecureRoute
        For the per-edge equilibria (``route.edge_game(e)``: z_k*(l), L).
    mission : mission.link.items.Mission
        The flown mission: its seq -> (edge, stage) map and path edges.
    attacker : mission.flight.attacker.Attacker
        Attack sets, their distribution, the per-stage policy and the attacker's own generator
        (``equilibrium_attacker(route, seed)`` or ``fixed_attacker(route, (u, v), policy, seed)``).
        Its generator draws, in this order: the attack set, then one uniform per stage of the
        path in flight order.

    Attributes
    ----------
    attack_set : edge indices attacked in this sortie.
    decisions : every :class:`AttackDecision` taken so far (a copy via :meth:`history`).

    References
    ----------
    Eq. (MGZS-sol) (attack mix), Eq. (V_k - lvl1) (per-stage play z_k*(l), stopping state).
    """

    def __init__(self, route: Any, mission: Any, attacker: Attacker):
        self.route = route
        self.mission = mission
        self.attacker = attacker
        self.attack_set: tuple[int, ...] = tuple(int(e) for e in attacker.draw_set())
        self._draws: dict[tuple[int, int], float] = {}
        for p, e in enumerate(mission.edges):
            for k in range(1, int(route.roadmap.stages[e]) + 1):
                self._draws[(p, k)] = float(attacker.rng.random())
        self._seqs_of_path: dict[int, set[int]] = {}
        for seq, ref in mission.stage_of_seq.items():
            self._seqs_of_path.setdefault(ref.path_index, set()).add(int(seq))
        self._detected_seqs: Callable[[], set[int]] = lambda: set()
        self._lock = threading.Lock()
        self.decisions: list[AttackDecision] = []

    @property
    def name(self) -> str:
        return self.attacker.name

    def attack_set_nodes(self) -> tuple[tuple, ...]:
        """The attacked edges as (from, to) node-id pairs (as in the roadmap file)."""
        return tuple(self.route.roadmap.edge_nodes(e) for e in self.attack_set)

    def bind(self, vehicle: Any) -> "FlightAttacker":
        """Count detections from ``vehicle``'s own event log (DETECTED events); returns self.

        The hook runs on the vehicle's thread, which holds the vehicle's lock: the autopilot's
        log is read directly.
        """
        ap = vehicle.autopilot
        self._detected_seqs = lambda: {int(ev.seq) for ev in ap.event_log
                                       if ev.kind == "DETECTED" and ev.seq is not None}
        return self

    def bind_reports(self, detected_seqs: Callable[[], set[int]]) -> "FlightAttacker":
        """Count detections from ``detected_seqs()`` instead (the GCS-side attacker of a
        ``--connect`` flight: the scheduler's own record); returns self."""
        self._detected_seqs = detected_seqs
        return self

    def stage_reports(self, seq: int, vehicle_time: float, countermeasure_on: bool
                      ) -> list[tuple[str, int]]:
        """Play the stage starting at item ``seq`` on the GCS side (no attacker on the vehicle):
        ``[("ATTACK", seq)]`` if attacked, plus ``("DETECTED", seq)`` if the countermeasure is
        on meanwhile ((D, A): the stopping state of Eq. V_k - lvl1)."""
        if not self(seq, vehicle_time):
            return []
        return [("ATTACK", seq)] + ([("DETECTED", seq)] if countermeasure_on else [])

    def detections_before(self, path_index: int) -> int:
        """Detections so far on the ``path_index``-th flown edge (from the bound vehicle)."""
        return len(self._seqs_of_path.get(int(path_index), set()) & self._detected_seqs())

    def __call__(self, seq: int, sim_time: float) -> bool:
        """The attack hook: is the leg towards item ``seq`` attacked?"""
        ref = self.mission.stage_of_seq.get(int(seq))
        if ref is None:
            return False
        e, k, p = int(ref.edge), int(ref.stage), int(ref.path_index)
        attacked = e in self.attack_set
        u = self._draws[(p, k)]
        l = self.detections_before(p) if attacked else 0
        game = self.route.edge_game(e)
        pa, attack = 0.0, False
        if attacked and l < int(game.detections):
            z = attack_distribution(game, k, self.attacker.policy)[l]
            pa = float(1.0 - z[-1])
            attack = int(sample_actions(z, np.asarray(u))) != len(z) - 1
        with self._lock:
            self.decisions.append(AttackDecision(p, e, k, int(seq), float(sim_time), attacked, l,
                                                 pa, u, attack))
        return attack

    def history(self) -> list[AttackDecision]:
        """A copy of the decisions taken so far."""
        with self._lock:
            return list(self.decisions)


def attacker_model(route: Any, attack_edge: Any = None, policy: str | None = None,
                   seed: Any = None) -> Attacker:
    """The attacker of a sortie: the equilibrium attacker (Eq. MGZS-sol, z_k*), its attack sets
    with another per-stage ``policy``, or a fixed ``attack_edge`` (u, v) (node ids or their text).
    ``policy`` None: "always" on a fixed edge (as :func:`mission.flight.simulate.simulate`), else
    "equilibrium".

    Raises
    ------
    MissionError
        Unknown policy or not a pair; RoadmapError: no such edge.
    """
    if policy is None:
        policy = "always" if attack_edge is not None else "equilibrium"
    if policy not in ATTACK_POLICIES:
        raise MissionError(f"--attack-policy {policy!r}: use one of {', '.join(ATTACK_POLICIES)}")
    if attack_edge is not None:
        ends = tuple(attack_edge)
        if len(ends) != 2:
            raise MissionError(f"--attack-edge {attack_edge!r}: give two node ids, from,to")
        return fixed_attacker(route, tuple(_node_id(route.roadmap, n) for n in ends), policy, seed=seed)
    base = equilibrium_attacker(route, seed=seed)
    if policy == "equilibrium":
        return base
    return Attacker(base.attacks, base.probabilities, policy, base.rng, f"equilibrium sets, {policy}")


def _node_id(roadmap: Any, text: Any) -> Any:
    """A node id of ``roadmap`` from itself or its text (``"1"`` names node ``1``)."""
    if text in roadmap.node_ids:
        return text
    for n in roadmap.node_ids:
        if str(n) == str(text).strip():
            return n
    return text  # fixed_attacker names the unknown node
