"""The geofence and rally points as MAVLink mission items, as QGroundControl uploads them.

:func:`fence_items` (mission_type FENCE, ``GeoFenceManager::sendToVehicle``) and
:func:`rally_items` (mission_type RALLY, ``RallyPointManager::sendToVehicle``) of the
:class:`~mission.link.files.GeoFence` / :class:`~mission.link.files.RallyPoint` a ``.plan`` file
holds (:mod:`mission.link.plan_file`) or a roadmap world gives (:mod:`mission.link.fence`).
"""

from __future__ import annotations

from typing import Sequence

from mission.link.files import GeoFence, RallyPoint
from mission.link.items import FRAME_GLOBAL, MissionItem

__all__ = ["fence_items", "rally_items", "MISSION_TYPE_FENCE", "MISSION_TYPE_RALLY", "FENCE_RETURN_POINT",
           "FENCE_POLYGON_INCLUSION", "FENCE_POLYGON_EXCLUSION", "FENCE_CIRCLE_INCLUSION",
           "FENCE_CIRCLE_EXCLUSION", "RALLY_POINT"]

# MAV_CMD_NAV_FENCE_* / MAV_CMD_NAV_RALLY_POINT / MAV_MISSION_TYPE (common.xml)
FENCE_RETURN_POINT, FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION = 5000, 5001, 5002
FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION, RALLY_POINT = 5003, 5004, 5100
MISSION_TYPE_FENCE, MISSION_TYPE_RALLY = 1, 2
_FRAME_RELATIVE_ALT = 3


def _fence_item(seq: int, command: int, frame: int, p1: float, lat: float, lon: float, z: float,
                mission_type: int) -> MissionItem:
    return MissionItem(seq, frame, command, 0, 0, float(p1), 0.0, 0.0, 0.0, int(round(lat * 1e7)),
                       int(round(lon * 1e7)), float(z), mission_type)


def fence_items(geofence: GeoFence) -> list[MissionItem]:
    """The geofence as ``MISSION_ITEM_INT``s of mission_type FENCE (1), as QGroundControl uploads it.

    Per polygon vertex ``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION`` (5001) / ``_EXCLUSION`` (5002)
    with param1 = vertex count; per circle ``MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION`` (5003) /
    ``_EXCLUSION`` (5004) with param1 = radius (m); all ``MAV_FRAME_GLOBAL``; then the breach return
    point ``MAV_CMD_NAV_FENCE_RETURN_POINT`` (5000, ``MAV_FRAME_GLOBAL_RELATIVE_ALT``). ``autocontinue``
    and ``current`` are 0, seq from 0 (QGroundControl ``GeoFenceManager::sendToVehicle``).
    """
    out: list[MissionItem] = []
    for poly in geofence.polygons:
        cmd = FENCE_POLYGON_INCLUSION if poly.inclusion else FENCE_POLYGON_EXCLUSION
        for lat, lon in poly.vertices:
            out.append(_fence_item(len(out), cmd, FRAME_GLOBAL, len(poly.vertices), lat, lon, 0.0, MISSION_TYPE_FENCE))
    for c in geofence.circles:
        cmd = FENCE_CIRCLE_INCLUSION if c.inclusion else FENCE_CIRCLE_EXCLUSION
        out.append(_fence_item(len(out), cmd, FRAME_GLOBAL, c.radius, *c.center, 0.0, MISSION_TYPE_FENCE))
    if geofence.breach_return is not None:
        lat, lon, alt = geofence.breach_return
        out.append(_fence_item(len(out), FENCE_RETURN_POINT, _FRAME_RELATIVE_ALT, 0.0, lat, lon, alt,
                               MISSION_TYPE_FENCE))
    return out


def rally_items(points: Sequence[RallyPoint]) -> list[MissionItem]:
    """Rally points as ``MAV_CMD_NAV_RALLY_POINT`` (5100) items of mission_type RALLY (2),
    ``MAV_FRAME_GLOBAL_RELATIVE_ALT``, as QGroundControl's ``RallyPointManager::sendToVehicle``."""
    return [_fence_item(i, RALLY_POINT, _FRAME_RELATIVE_ALT, 0.0, r.lat, r.lon, r.alt, MISSION_TYPE_RALLY)
            for i, r in enumerate(points)]
