"""The sortie: plan -> mission -> link -> upload -> start -> schedule -> close.

- :mod:`~mission.flight.fly` (front door), :mod:`~mission.flight.options` (FlightOptions),
  :mod:`~mission.flight.steps` (the steps), :mod:`~mission.flight.session` (the link as a
  sortie uses it);
- :mod:`~mission.flight.scheduler` (+ :mod:`~mission.flight.switching`: its commands),
  :mod:`~mission.flight.stages`, :mod:`~mission.flight.progress`
  (the rules shared with the .tlog rebuild), :mod:`~mission.flight.stage_plan`: the live
  countermeasure scheduler;
- :mod:`~mission.flight.attacker`, :mod:`~mission.flight.live_attacker`,
  :mod:`~mission.flight.physical_attack`, :mod:`~mission.flight.edge_play`: attacker models;
- :mod:`~mission.flight.simulate`: sorties without flying (vectorised Monte Carlo);
- :mod:`~mission.flight.calibrate`: the stage-cost matrix S measured in flight
  (``secure-route calibrate``);
- :mod:`~mission.flight.records`: what a flight leaves behind (FlightResult, StageDecision,
  FlightEvent, the observer protocol), the record types :mod:`replay` reads.

May import: :mod:`planner`, :mod:`mission.link`, :mod:`mission.vehicle` (the embedded vehicle is
started when no ``connect`` is given). Not: batches, the CLI, replay (a recording is written by
the recorder the caller passes: :func:`mission.fly` gives replay's).
"""

from mission._lazy import lazy

_EXPORTS = {name: ".records" for name in ("StageDecision", "FlightEvent", "FlightResult",
                                          "FlightObserver", "NullObserver", "notify", "Fanout")}
_EXPORTS.update({"fly": ".fly", "FlightOptions": ".options", "FlightInterrupted": ".steps",
                 "Sortie": ".steps", "simulate": ".simulate"})
__getattr__, __dir__ = lazy(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
