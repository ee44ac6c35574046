"""ArduPilot's parameter fences against a mission, before the geofence is switched on.

``FENCE_ENABLE`` = 1 enforces every fence type of ``FENCE_TYPE`` (Copter's default 7), not only
the uploaded polygons: bit 1 the ceiling ``FENCE_ALT_MAX`` (default 100 m above home) and bit 2 the
circle ``FENCE_RADIUS`` (default 300 m) around home (``AC_Fence::check``: breached at
``altitude >= FENCE_ALT_MAX`` / ``home distance >= FENCE_RADIUS``, then ``FENCE_ACTION``, RTL by
default). A roadmap mission kilometres long would be turned home at 300 m. :func:`fence_conflict`
reads the three parameters from the vehicle and says, in one line, which of the mission's
waypoints a configured ceiling or circle would cut off and what to change; nothing is changed on
the vehicle (the circle and the ceiling are the operator's safety settings).

The embedded ArduCopter that ``fly`` / ``upload`` start themselves for a roadmap with a world is
booted as an operator would set up SITL for it (:func:`embedded_world_params`): ``FENCE_TYPE`` 4,
the uploaded polygons only.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from planner.geo import geodetic_to_local

from mission.link.items import MissionItem

__all__ = ["fence_conflict", "mission_extent", "embedded_world_params"]

ALT_MAX, CIRCLE = 1, 2                 # FENCE_TYPE bits (AC_Fence.h)
#: MAV_FRAME_GLOBAL_RELATIVE_ALT (and _INT): z is metres above home
_RELATIVE = frozenset({3, 6})


def mission_extent(items: Sequence[MissionItem], home: Sequence[float]) -> tuple[float, float]:
    """(farthest horizontal distance from ``home`` (lat, lon, alt), highest altitude above home)
    over the mission's positioned items (item 0, the home, excluded)."""
    pts = [it for it in items[1:] if int(it.x) != 0 or int(it.y) != 0]
    if not pts:
        return 0.0, 0.0
    lat = np.array([it.x / 1e7 for it in pts])
    lon = np.array([it.y / 1e7 for it in pts])
    e, n = geodetic_to_local(lat, lon, np.zeros(lat.size), (home[0], home[1], 0.0))
    up = [float(it.z) if int(it.frame) in _RELATIVE else float(it.z) - float(home[2]) for it in pts]
    return float(np.hypot(e, n).max()), float(max(up))


def fence_conflict(link: Any, items: Sequence[MissionItem], home: Sequence[float]) -> str | None:
    """One line naming the ArduPilot parameter fence the mission would breach once the fence is
    enabled (and how to change it), or None. Reads FENCE_TYPE, FENCE_RADIUS and FENCE_ALT_MAX
    (:func:`mission.link.param.read_param`; an unknown parameter counts as not configured)."""
    from planner.errors import CommandError

    from mission.link.param import read_param

    def value(name: str) -> float | None:
        try:
            return float(read_param(link, name).value)
        except CommandError:
            return None

    kind = value("FENCE_TYPE")
    if kind is None:
        return None
    far, high = mission_extent(items, home)
    bits = int(kind)
    radius = value("FENCE_RADIUS") if bits & CIRCLE else None
    if radius is not None and far >= radius:
        return (f"ArduPilot's circle fence (FENCE_TYPE {bits} has bit 2, FENCE_RADIUS {radius:g} m) "
                f"would stop the mission {far:.0f} m from home: set FENCE_RADIUS above {far:.0f} "
                f"or FENCE_TYPE {bits & ~CIRCLE}, or fly with --no-fence")
    ceiling = value("FENCE_ALT_MAX") if bits & ALT_MAX else None
    if ceiling is not None and high >= ceiling:
        return (f"ArduPilot's ceiling (FENCE_TYPE {bits} has bit 1, FENCE_ALT_MAX {ceiling:g} m) is "
                f"below the mission's {high:.0f} m: set FENCE_ALT_MAX above {high:.0f} or "
                f"FENCE_TYPE {bits & ~ALT_MAX}, or fly with --no-fence")
    return None


def embedded_world_params(roadmap: Any, autopilot: str) -> dict:
    """Boot parameters of an embedded vehicle for ``roadmap``: ArduPilot with a world fence gets
    ``FENCE_TYPE`` 4 (polygons and circles of the world only; no 300 m home circle, no 100 m
    ceiling), anything else none."""
    if autopilot == "ardupilot" and getattr(roadmap, "world", None) is not None:
        return {"FENCE_TYPE": 4.0}
    return {}
