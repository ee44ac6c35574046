"""The ground-station side of MAVLink, one module per microservice (as MAVSDK's plugins):

- :mod:`~mission.link.connection` (+ :mod:`~mission.link.io`, :mod:`~mission.link.url`): one
  connection, GCS heartbeat, discovery, signing, .tlog;
- :mod:`~mission.link.streams`: telemetry streams asked for and checked (message interval);
- :mod:`~mission.link.mission_transfer` (+ :mod:`~mission.link.mission_protocol`, the mavsdk
  backend :mod:`~mission.link.mission_transfer_mavsdk`): the mission protocol, verify by download
  against :mod:`~mission.link.storage` (what each autopilot stores);
- :mod:`~mission.link.command`, :mod:`~mission.link.param`: command and parameter protocols;
  :mod:`~mission.link.results`: their typed results;
- :mod:`~mission.link.output_watch`, :mod:`~mission.link.output_config`: the vehicle's report of a
  countermeasure output, PX4 output mapping;
- the mission model: :mod:`~mission.link.items` (items from a sampled path) and the files
  planners have, :mod:`~mission.link.plan_file` (QGroundControl ``.plan``), :mod:`~mission.link.files`
  (``QGC WPL 110``).

May import: :mod:`planner` (errors, roadmap types), pymavlink, mavsdk. Not: the vehicle, the
flight, batches, the CLI, replay.
"""

from mission._lazy import lazy

_EXPORTS = {name: ".connection" for name in (
    "LinkURL", "parse_url", "open_link", "Link", "Subscription", "load_signing_key", "mavlink",
    "mavutil", "MAV_STATE_NAMES", "AUTOPILOT_NAMES")}
__getattr__, __dir__ = lazy(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
