"""What a sortie leaves behind: :func:`sortie_result`, the
:class:`~mission.flight.records.FlightResult` of a :class:`~mission.flight.steps.Sortie` so far
(what ``Sortie.result`` returns); :class:`FlightInterrupted` (Ctrl-C, carrying that partial record,
made by :func:`flight_interrupted`); :func:`actuator_spec`, the ``--actuator`` text of the
countermeasure output a record names.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from mission.flight.records import FlightResult
from mission.flight.stage_plan import expected_field_cost

if TYPE_CHECKING:
    from mission.flight.steps import Sortie

__all__ = ["sortie_result", "FlightInterrupted", "flight_interrupted", "actuator_spec"]


class FlightInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`fly`: ``result`` is the record so far, ``message`` one line."""

    def __init__(self, message: str, result: FlightResult | None = None):
        super().__init__(message)
        self.message = message
        self.result = result


def actuator_spec(a: Any) -> str:
    """The ``--actuator`` text of ``a`` (inverse of :func:`parse_actuator`)."""
    if a.kind == "servo":
        return f"servo:{a.index}:{a.on:g}:{a.off:g}"
    return f"{a.kind}:{a.index}"


def sortie_result(s: Sortie, interrupted: bool = False) -> FlightResult:
    """The :class:`FlightResult` of sortie ``s`` so far (its scheduler's outcome, if any)."""
    o, sched, roadmap, sample = s.o, s.sched, s.roadmap, s.sample
    out = sched.outcome() if sched is not None else None
    stages = out.stages if out is not None else ()
    edge_costs = [0.0] * len(sample.edges)
    for st in stages:
        edge_costs[st.path_index] += float(st.cost)
    marg = s.model.marginals(roadmap.n_edges)
    positions = np.asarray(out.positions if out is not None else [], dtype=float).reshape(-1, 4)
    fa, v, link, m, g = s.fa, s.vehicle, s.link, s.mission, s.glitch
    return FlightResult(
        roadmap=roadmap.name, path=tuple(sample.nodes), edges=tuple(sample.edges),
        stages=stages, cost=float(sum(edge_costs)), edge_costs=tuple(edge_costs),
        expected_cost=float(s.route.value),
        expected_field_cost=expected_field_cost(s.route, sample.edges, marg, s.model.policy),
        detections=int(out.detections) if out is not None else 0,
        seconds=time.monotonic() - s.t0, missed=out.missed if out is not None else (),
        link_losses=out.link_losses if out is not None else (),
        events=out.events if out is not None else tuple(s.pre_events), positions=positions,
        completed=bool(out.completed) if out is not None else False, interrupted=interrupted,
        seed=s.seed, attacker_seed=(None if o.attack.attacker_seed is None
                                    else int(o.attack.attacker_seed)),
        attacker=s.model.name if fa is not None else "external (the vehicle's own)",
        attack_set=fa.attack_set_nodes() if fa is not None else None, baked=bool(o.bake),
        end=o.end, autopilot=link.autopilot_name if link is not None else "",
        actuator=actuator_spec(m.actuator) if m is not None else "", connect=o.link.connect,
        backend=o.link.backend, upload=s.upload_info,
        message=(out.message if out is not None else "") if not interrupted else "interrupted",
        route=s.route, sample=sample, mission=m,
        vehicle_log=v.logs() if v is not None else None,
        physical_attack="gps-glitch" if g is not None else None,
        physical_changes=tuple(g.changes) if g is not None else (),
        countermeasure=s.cm.name, countermeasure_changes=tuple(s.cm.changes),
        truth=np.asarray(s.cm.truth, dtype=float).reshape(-1, 3))


def flight_interrupted(s: Sortie, ack: str) -> FlightInterrupted:
    """Ctrl-C's :class:`FlightInterrupted` for sortie ``s`` (already closed): the record so far
    and one line (the countermeasure switch-off's ``ack``, the stages flown, the vehicle)."""
    result = s.result(interrupted=True)
    flown = sum(1 for st in result.stages if not st.missed)
    total = sum(int(s.roadmap.stages[e]) for e in s.sample.edges)
    left = "embedded vehicle stopped" if s.vehicle is not None else "vehicle left flying"
    return FlightInterrupted(f"interrupted: countermeasure off ({ack}), {flown} of {total} "
                             f"stages flown, {left}", result)
