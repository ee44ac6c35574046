"""The embedded vehicle's geofence and rally points: stored per mission_type, checked before
arming and in flight, as ArduPilot and PX4 do.

Storage (:class:`GeoStore`, used by :mod:`mission.vehicle.mission_server` for mission types 1 and
2, separate from the mission): items are refused and stored as :mod:`mission.link.fence`'s model
says (one table for the vehicle and the GCS's verify). A finished upload replaces the stored set
only if it is valid, so a refused fence leaves the old one (ArduPilot ``AC_PolyFence_loader::
write_fence`` validates first: ``Invalid vertex count (%u)``, ``Unexpected vertex count want=%u
got=%u``, ``Non-positive circle radius``, ``Multiple return points``, ``Incorrect item count``,
then ``Fence validation failed`` and ``MAV_MISSION_ERROR``; PX4 writes a new dataman set and
switches at the end). ArduPilot says ``Rally points received`` after a rally upload (here too
stored at the end, where ArduPilot writes each point as it arrives).

Enforcement (:class:`FenceGuard`, ticked by the vehicle after each simulation step): the
stored polygons and circles are projected to ENU metres at home (pymap3d) and tested with
shapely, on the segment flown since the last tick (a zone crossed between two ticks counts).
ArduPilot enforces nothing until ``FENCE_ENABLE`` = 1; then every fence type of ``FENCE_TYPE``
(Copter's default 7) that is present: bit 1 the ceiling ``FENCE_ALT_MAX`` (100 m above home),
bit 2 the circle ``FENCE_RADIUS`` (300 m) around home, bit 4 the stored polygons and circles
(``AC_Fence::check``; a breached ceiling or circle re-breaches 20 m further out, its backup
fence). A new breach sends ``FENCE_STATUS`` at once (``record_breach``: the count goes up per
fence type; type MAXALT or BOUNDARY), and when armed and flying the STATUSTEXT of
``print_fence_message`` (NOTICE: ``Polygon fence breached``, ``Max Alt and Circle fences
breached``, ...) and the ``FENCE_ACTION`` (0 report only, 3 LAND, otherwise RTL: Copter's
default 1 "RTL or land"); arming is refused with ``Arm: Fence requires position`` (a horizontal
fence and no home yet) or ``Arm: Vehicle breaching Polygon fence`` (``AC_Fence::pre_arm_check``). PX4 enforces any
stored fence unless ``GF_ACTION`` = 0 (1 warning, 2 HOLD, the default, 3 RTL, 4 terminate, 5
LAND): arming and a breach in flight give ``Geofence: approaching or outside geofence``
(CRITICAL, ``HealthAndArmingChecks/checks/geofenceCheck.cpp``). The checks use the true
position (a GPS glitch offsets only what is reported).

Rally points (:func:`rtl_destination`): ArduCopter's RTL (the mode, a fence action, or a mission's
RETURN_TO_LAUNCH) flies to the closest stored rally point, or home when it is closer and
``RALLY_INCL_HOME`` = 1 (default) or no rally point is within ``RALLY_LIMIT_KM`` (0.3 km) of the
vehicle, and lands there (``AP_Rally::calc_best_rally_or_home_location``). PX4's RTL mode
(``RTL_TYPE``, default 0 on a multicopter: the closest of home and the rally points, no distance
limit; 1 or 5 the closest rally point, never home; 2 and 4 follow the mission, here home,
ignoring rally points; ``RTL::findRtlDestination``) says ``RTL: start return at A m (B m above
destination)`` and, over the destination, ``RTL: land at destination`` (INFO). Both return at
the altitude they are at (no climb to ``RTL_ALT`` / ``RTL_RETURN_ALT`` is simulated).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pymap3d
import shapely
from shapely.geometry import LineString, Point, Polygon

import mission.link.storage as storage
from mission.link.fence import (CIRCLE_IN, CIRCLE_OUT, FENCE, HOME_CIRCLE_IN, POLY_IN, POLY_OUT, RALLY,
                                RETURN_POINT)
from mission.vehicle.personality import SEV_CRITICAL, SEV_INFO, SEV_NOTICE, SEV_WARNING, StoredItem

if TYPE_CHECKING:
    from mission.vehicle.sim import Vehicle

__all__ = ["GeoStore", "FenceGuard", "rtl_destination", "FENCE_STATUS", "ARDUPILOT_BREACH", "PX4_BREACH", "fence_names",
           "ALT_MAX", "CIRCLE", "POLYGON"]

FENCE_STATUS = 162                   # message id (ardupilotmega.xml, also common)
MAV_MISSION_ACCEPTED, MAV_MISSION_ERROR = 0, 1
FENCE_BREACH_NONE, FENCE_BREACH_MAXALT, FENCE_BREACH_BOUNDARY = 0, 2, 3
#: ArduPilot's fence types (FENCE_TYPE bits, AC_Fence.h)
ALT_MAX, CIRCLE, POLYGON = 1, 2, 4
ARDUPILOT_BREACH = "Polygon fence breached"
ARDUPILOT_PREARM = ("Arm: Fence requires position", "Arm: Vehicle breaching Polygon fence")
_BACKUP = 20.0                       # AC_FENCE_*_BACKUP_DISTANCE (Copter), m


def fence_names(bits: int) -> str:
    """``AC_Fence::get_fence_names``: "Polygon fence", "Max Alt and Circle fences", ..."""
    names = [n for b, n in ((ALT_MAX, "Max Alt"), (CIRCLE, "Circle"), (POLYGON, "Polygon")) if bits & b]
    text = names[-1] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")
PX4_BREACH = "Geofence: approaching or outside geofence"


def _ap_validation(items: list[StoredItem]) -> str | None:
    """``AC_PolyFence_loader::validate_fence``: the warning of the first problem, None if valid."""
    left, want, kind, returns = 0, 0, None, 0
    for it in items:
        cmd = it.command
        if cmd in (POLY_IN, POLY_OUT):
            n = int(it.param1)
            if n < 3:
                return f"Invalid vertex count ({n})"
            if left == 0:
                left, want, kind = n, n, cmd
            elif cmd != kind:
                return f"Received incorrect vertex type (want={kind} got={cmd})"
            elif n != want:
                return f"Unexpected vertex count want={want} got={n}"
            left -= 1
            continue
        if left:
            return f"Received incorrect type (want={kind} got={cmd})"
        if cmd in (CIRCLE_IN, CIRCLE_OUT, HOME_CIRCLE_IN) and not it.param1 > 0:
            return "Non-positive circle radius"
        if cmd == RETURN_POINT:
            returns += 1
            if returns > 1:
                return "Multiple return points"
    return "Incorrect item count" if left else None


class GeoStore:
    """Fence (mission_type 1) and rally points (2) of one vehicle (module docstring)."""

    def __init__(self, vehicle: Vehicle):
        self.v = vehicle
        self.name = vehicle.personality.name
        self.items: dict[int, list[StoredItem]] = {FENCE: [], RALLY: []}
        self.version = 0  # bumped on every change of the fence (FenceGuard rebuilds its zones)

    def count(self, mission_type: int) -> int:
        """Items of ``mission_type`` a download shows."""
        return len(self.items[int(mission_type)])

    def item(self, mission_type: int, seq: int) -> StoredItem:
        """Item ``seq`` as a download shows it."""
        return self.items[int(mission_type)][seq]

    def refusal(self, it: StoredItem, is_int: bool) -> int | None:
        """The MAV_MISSION_RESULT for one received item (None: taken)."""
        return storage.refusal(it, self.name, int_mode=is_int)

    def stored(self, it: StoredItem, is_int: bool) -> StoredItem:
        """What this autopilot keeps of an accepted item."""
        return storage.stored_form(it, self.name, int_mode=is_int)

    def complete(self, mission_type: int, items: list[StoredItem]) -> int:
        """A finished upload (or a MISSION_COUNT of 0): store it if valid; the MAV_MISSION_RESULT."""
        mt = int(mission_type)
        if mt == FENCE and self.name == "ardupilot":
            why = _ap_validation(items)
            if why is not None:
                self.v.statustext(SEV_WARNING, why)
                self.v.statustext(SEV_WARNING, "Fence validation failed")
                return MAV_MISSION_ERROR
        self.items[mt] = list(items)
        if mt == FENCE:
            self.version += 1
        elif self.name == "ardupilot":
            self.v.statustext(SEV_INFO, "Rally points received")
        self.v.autopilot.event("FENCE_UPLOADED" if mt == FENCE else "RALLY_UPLOADED", None, f"{len(items)} items")
        return MAV_MISSION_ACCEPTED

    def clear(self, mission_type: int) -> None:
        """MISSION_CLEAR_ALL of one type."""
        self.items[int(mission_type)] = []
        if int(mission_type) == FENCE:
            self.version += 1


class _Zones:
    """The stored fence in ENU metres at home: shapely polygons and (centre, radius) circles."""

    def __init__(self, items: list[StoredItem], home: tuple[float, float, float]):
        self.inc: list[Polygon] = []
        self.exc: list[Polygon] = []
        self.inc_circles: list[tuple[Point, float]] = []
        self.exc_circles: list[tuple[Point, float]] = []
        if not items:
            return
        lat = np.array([it.x / 1e7 for it in items])
        lon = np.array([it.y / 1e7 for it in items])
        e, n, _ = pymap3d.geodetic2enu(lat, lon, np.full(lat.shape, home[2]), *home)
        i = 0
        while i < len(items):
            it = items[i]
            if it.command in (POLY_IN, POLY_OUT):
                k = max(3, int(it.param1))
                ring = Polygon(list(zip(e[i:i + k], n[i:i + k])))
                (self.inc if it.command == POLY_IN else self.exc).append(shapely.make_valid(ring))
                i += k
                continue
            if it.command in (CIRCLE_IN, CIRCLE_OUT, HOME_CIRCLE_IN):
                centre = Point(0.0, 0.0) if it.command == HOME_CIRCLE_IN else Point(e[i], n[i])
                (self.exc_circles if it.command == CIRCLE_OUT else self.inc_circles).append((centre, it.param1))
            i += 1

    @property
    def empty(self) -> bool:
        return not (self.inc or self.exc or self.inc_circles or self.exc_circles)

    def violated(self, a: tuple[float, float], b: tuple[float, float] | None = None) -> bool:
        """Whether point ``a`` (or the leg ``b`` -> ``a``) is outside an inclusion zone or
        enters an exclusion zone (ArduPilot ``AC_PolyFence_loader::breached``, intersection of
        the inclusion zones)."""
        geom = Point(a) if b is None or b == a else LineString([b, a])
        if any(not p.covers(geom) for p in self.inc):
            return True
        if any(p.intersects(geom) and not p.touches(geom) for p in self.exc):
            return True
        if any(geom.distance(c) < r for c, r in self.exc_circles):
            return True
        return any(max(Point(q).distance(c) for q in geom.coords) > r for c, r in self.inc_circles)


class FenceGuard:
    """Checks the stored fence (and ArduPilot's ceiling and home circle) before arming and in
    flight (module docstring)."""

    def __init__(self, vehicle: Vehicle, store: GeoStore):
        self.v, self.store = vehicle, store
        self.ardupilot = vehicle.personality.name == "ardupilot"
        self._zones: _Zones | None = None
        self._built = -1
        self._prev: tuple[float, float] | None = None
        self.breaches = 0                  # fence types breached now (bits)
        self.breach_count = 0
        self.breach_time_ms = 0
        self._backup = {ALT_MAX: 0.0, CIRCLE: 0.0}

    @property
    def breached(self) -> bool:
        return self.breaches != 0

    def zones(self) -> _Zones:
        if self._built != self.store.version or self._zones is None:
            self._zones = _Zones(self.store.items[FENCE], self.v.autopilot.home)
            self._built = self.store.version
        return self._zones

    def _param(self, name: str, default: float) -> float:
        return float(self.v.param_server.values.get(name, default))

    def enabled_fences(self) -> int:
        """The fence types enforced now: ArduPilot ``get_enabled_fences`` (FENCE_ENABLE, then
        FENCE_TYPE's ceiling and circle, and its polygon bit when a fence is stored); PX4 the
        stored fence unless GF_ACTION = 0."""
        stored = not self.zones().empty
        if not self.ardupilot:
            return POLYGON if stored and self._param("GF_ACTION", 2) != 0 else 0
        if self._param("FENCE_ENABLE", 0) != 1:
            return 0
        return int(self._param("FENCE_TYPE", 7)) & (ALT_MAX | CIRCLE | (POLYGON if stored else 0))

    @property
    def active(self) -> bool:
        """Some fence is enforced now."""
        return self.enabled_fences() != 0

    def _here(self) -> tuple[float, float, float]:
        e, n, u = self.v.autopilot.kin.position
        return (float(e), float(n), float(u))

    def _outside(self, fences: int, here: tuple, prev: tuple | None) -> dict[int, float]:
        """Per enforced type breached at ``here`` (the leg from ``prev``): how far out it is
        measured (altitude, home distance; 0 for the polygon)."""
        out: dict[int, float] = {}
        if fences & ALT_MAX and here[2] >= self._param("FENCE_ALT_MAX", 100.0):
            out[ALT_MAX] = here[2]
        if fences & CIRCLE and float(np.hypot(here[0], here[1])) >= self._param("FENCE_RADIUS", 300.0):
            out[CIRCLE] = float(np.hypot(here[0], here[1]))
        if fences & POLYGON and self.zones().violated(here[:2], None if prev is None else prev[:2]):
            out[POLYGON] = 0.0
        return out

    def prearm_refusal(self) -> tuple[str, ...]:
        """The arming refusal texts of the fence (empty: it allows arming)."""
        fences = self.enabled_fences()
        if not fences:
            return ()
        if self.ardupilot and fences & (CIRCLE | POLYGON) and not self.v.autopilot.prearm.home_set:
            return (ARDUPILOT_PREARM[0],)
        now = self._outside(fences, self._here(), None)
        if now:
            return (f"Arm: Vehicle breaching {fence_names(sum(now))}",) if self.ardupilot else (PX4_BREACH,)
        return ()

    def tick(self) -> None:
        """After a simulation step: new breaches (a type newly out, or a ceiling or circle past
        its backup fence) are reported and acted on; cleared ones forgotten."""
        here, prev = self._here(), self._prev
        self._prev = here
        now = self._outside(self.enabled_fences(), here, prev)
        new = 0
        for kind, far in now.items():
            backup = self._backup.get(kind, 0.0)
            if not self.breaches & kind or (backup and far >= backup):
                new |= kind
                if kind in self._backup:
                    self._backup[kind] = far + _BACKUP
        for kind in self._backup:
            if kind not in now:
                self._backup[kind] = 0.0
        was = self.breaches
        self.breaches = sum(now)
        if new:
            if not was:
                self.breach_time_ms = int(self.v.autopilot.sim_time * 1000) & 0xFFFFFFFF
            self.breach_count += bin(new).count("1")
            self._on_breach(new)

    def _on_breach(self, new: int) -> None:
        ap = self.v.autopilot
        if self.ardupilot:
            self.send_status()
        flying = ap.armed and not ap.on_ground
        if not flying:
            return
        text = f"{fence_names(new)} breached" if self.ardupilot else PX4_BREACH
        ap.event("FENCE_BREACH", ap.current, text)
        if self.ardupilot:
            self.v.statustext(SEV_NOTICE, text)
            action = int(self._param("FENCE_ACTION", 1))
            mode = None if action == 0 else ("LAND" if action == 3 else "RTL")
        else:
            self.v.statustext(SEV_CRITICAL, PX4_BREACH)
            mode = {2: "HOLD", 3: "RTL", 5: "LAND"}.get(int(self._param("GF_ACTION", 2)))
            if int(self._param("GF_ACTION", 2)) == 4:
                ap._disarm("geofence: flight termination")
        if mode is not None and ap.armed:
            ap.set_mode(ap.p.mode(mode))

    def send_status(self) -> None:
        """ArduPilot's FENCE_STATUS (only while a fence is enforced): type MAXALT for the
        ceiling, BOUNDARY for the circle or polygon (``GCS_MAVLINK::send_fence_status``)."""
        if not self.active:
            return
        kind = FENCE_BREACH_NONE
        if self.breaches & ALT_MAX:
            kind = FENCE_BREACH_MAXALT
        if self.breaches & (CIRCLE | POLYGON):
            kind = FENCE_BREACH_BOUNDARY
        self.v.mav.fence_status_send(int(self.breached), min(self.breach_count, 65535), kind,
                                     self.breach_time_ms)

    def health_ok(self) -> bool:
        """SYS_STATUS geofence health: False while breached."""
        return not (self.active and self.breached)


def rtl_destination(vehicle: Vehicle, here: tuple[float, float]) -> tuple[float, float]:
    """Where RTL goes from ``here`` (east, north m from home): the closest stored rally point,
    by each stack's rule (module docstring), or home (``(0, 0)``)."""
    items = vehicle.geo.items[RALLY]
    values = vehicle.param_server.values
    px4 = vehicle.personality.name == "px4"
    rtl_type = int(values.get("RTL_TYPE", 0)) if px4 else None
    if not items:
        return (float(here[0]), float(here[1])) if rtl_type == 5 else (0.0, 0.0)
    if rtl_type in (2, 4):             # PX4's mission-path returns: rally points ignored
        return (0.0, 0.0)
    home = vehicle.autopilot.home
    lat = np.array([it.x / 1e7 for it in items])
    lon = np.array([it.y / 1e7 for it in items])
    e, n, _ = pymap3d.geodetic2enu(lat, lon, np.full(lat.shape, home[2]), *home)
    d = np.hypot(e - here[0], n - here[1])
    k = int(np.argmin(d))
    from_home = float(np.hypot(*here))
    if px4:                            # 1, 5: a rally point, never home; 0, 3: the closest
        closer = rtl_type in (1, 5) or float(d[k]) < from_home
        return (float(e[k]), float(n[k])) if closer else (0.0, 0.0)
    limit = float(values.get("RALLY_LIMIT_KM", 0.3)) * 1000.0
    if limit > 0 and float(d[k]) > limit:
        return (0.0, 0.0)              # every rally point beyond RALLY_LIMIT_KM from here
    if float(values.get("RALLY_INCL_HOME", 1)) == 1 and not float(d[k]) < from_home:
        return (0.0, 0.0)
    return (float(e[k]), float(n[k]))
