"""The embedded simulated vehicle (server side of MAVLink), one module per subsystem as
ArduPilot's SITL is laid out:

- :mod:`~mission.vehicle.sim`: :class:`Vehicle`, the socket, the loop and the public accessors
  (+ :mod:`~mission.vehicle.address`, :mod:`~mission.vehicle.access`, :mod:`~mission.vehicle.reports`);
- :mod:`~mission.vehicle.mission_server`, :mod:`~mission.vehicle.commands`,
  :mod:`~mission.vehicle.params`: the mission, command and parameter protocols;
- :mod:`~mission.vehicle.telemetry`, :mod:`~mission.vehicle.streams`: what it sends, when asked;
- :mod:`~mission.vehicle.autopilot`, :mod:`~mission.vehicle.execution`,
  :mod:`~mission.vehicle.prearm`: modes, arming, flying the mission;
- :mod:`~mission.vehicle.kinematics`, :mod:`~mission.vehicle.actuators`: motion and outputs;
- :mod:`~mission.vehicle.personality`: the ArduPilot / PX4 personalities and the records;
- :mod:`~mission.vehicle.run`: ``secure-route sim``.

May import: :mod:`planner` (errors), the mission model of :mod:`mission.link` (items,
storage: the vehicle stores what a real autopilot stores), pymavlink. Not: the flight, batches,
the CLI, replay.
"""

from mission._lazy import lazy

_EXPORTS = {name: ".sim" for name in ("Vehicle", "parse_listen", "DEFAULT_LISTEN",
                                      "Countermeasure", "ActuatorRecord", "VehicleEvent",
                                      "VehicleState")}
_EXPORTS.update({name: ".run" for name in ("run_vehicle", "add_arguments", "run_from_args", "main")})
__getattr__, __dir__ = lazy(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
