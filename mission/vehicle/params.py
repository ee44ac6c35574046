"""Vehicle side of the MAVLink parameter protocol, and a simulated GPS glitch.

Protocol (mavlink.io/en/services/parameter.html): ``PARAM_REQUEST_LIST`` -> every parameter
as ``PARAM_VALUE`` (``param_index`` 0..``param_count``-1, table order); ``PARAM_REQUEST_READ``
by name (``param_index = -1``) or by index -> one ``PARAM_VALUE``; ``PARAM_SET`` of a known
name stores the value and answers ``PARAM_VALUE`` with it (the echo is the acknowledgement).
An unknown name or index, or a non-finite value, gets no answer, as ArduPilot does; names are
up to 16 characters. ArduPilot's values are float32 (``MAV_PARAM_TYPE_REAL32`` = 9) and it takes
a PARAM_SET of any type. PX4 has INT32 parameters too (``MAV_PARAM_TYPE_INT32`` = 6): their
value travels *byte-wise* in the float field (the int32's four bytes reinterpreted as a float,
as PX4 sends and expects them; :func:`encode_value` / :func:`decode_value`), and a PARAM_SET whose
type is not the parameter's is ignored, as PX4's ``param types mismatch``.

Tables (:func:`param_table`): ArduPilot has ArduPilot SITL's GPS glitch parameters
``SIM_GPS1_GLTCH_X`` / ``_Y`` / ``_Z`` (4.5 and later; ``legacy_glitch_names`` gives the older
``SIM_GPS_GLITCH_X`` / ``_Y`` / ``_Z``), plus ``SIM_SPEEDUP``, ``WPNAV_SPEED`` (cm/s) and
``WPNAV_SPEED_UP`` (cm/s). PX4 has no glitch parameters (PX4 SITL has none, so a GCS can tell
the stacks apart), only ``MPC_XY_CRUISE`` and ``MPC_Z_VEL_MAX_UP`` (m/s), ``MIS_TAKEOFF_ALT``
(m, default 2.5: the takeoff altitude when NAV_TAKEOFF gives none, what MAVSDK's
``set_takeoff_altitude`` sets) and ``PWM_MAIN_FUNC1..8`` (INT32 output functions: motors
101..104 on 1..4, 0 = disabled elsewhere; 301..306 = "Offboard Actuator Set 1..6" makes that
output follow DO_SET_ACTUATOR, :func:`mission.vehicle.actuators.px4_outputs`). The speed
parameters are reported and stored, not applied (``MAV_CMD_DO_CHANGE_SPEED`` changes speed).

GPS glitch: while any glitch parameter is non-zero, every *reported* position
(``GLOBAL_POSITION_INT``: latitude + X degrees, longitude + Y degrees, altitude and relative
altitude + Z m; :meth:`ParamServer.reported`) is offset. The true (simulated) position and the
mission execution are NOT changed: our vehicle flies on truth and only reports the spoofed fix,
whereas ArduPilot's EKF would fuse the glitched GPS and be pulled off course.

Every change of a value is logged (:attr:`ParamServer.log`, ``(sim_time, name, value)``) and
recorded as a ``VehicleEvent`` of kind ``"PARAM"``, text ``"NAME=value"``.

References
----------
MAVLink parameter protocol; ``PARAM_VALUE`` / ``PARAM_SET`` / ``PARAM_REQUEST_READ`` /
``PARAM_REQUEST_LIST`` (common.xml); ArduPilot SITL ``SIM_GPS1_GLTCH_*`` (libraries/SITL).
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING, Any

from mission.link.param import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, param_name
from mission.link.param import GLITCH_NAMES, LEGACY_GLITCH_NAMES
from mission.vehicle.gnss import GNSS_PARAMS

if TYPE_CHECKING:
    from mission.vehicle.sim import Vehicle

_ALT_LIMIT = 2.0e6  # m: GLOBAL_POSITION_INT alt (mm) must fit an int32


#: PX4's INT32 parameters and their defaults (the rest of its table is REAL32)
PX4_INT_PARAMS = {**{f"PWM_MAIN_FUNC{n}": 100 + n for n in range(1, 5)},
                  **{f"PWM_MAIN_FUNC{n}": 0 for n in range(5, 9)}, "GF_ACTION": 2,
                  "RTL_TYPE": 0}


def float32(value: float) -> float:
    """``value`` rounded to the nearest float32 (what a ``PARAM_VALUE`` can carry)."""
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


def encode_value(value: float, param_type: int) -> float:
    """The float field of a PARAM_VALUE / PARAM_SET for ``value``: INT32 byte-wise."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float32(value)


def decode_value(wire: float, param_type: int) -> float:
    """The value a PARAM_SET's float field carries for a parameter of ``param_type``."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", float(wire)))[0])
    return float(wire)


def param_types(autopilot: str) -> dict[str, int]:
    """MAV_PARAM_TYPE of the parameters that are not REAL32 (PX4's INT32 ones)."""
    return {n: MAV_PARAM_TYPE_INT32 for n in PX4_INT_PARAMS} if autopilot == "px4" else {}


def param_table(autopilot: str, *, speedup: float = 1.0, cruise_speed: float = 10.0,
                climb_speed: float = 3.0, legacy_glitch_names: bool = False) -> dict[str, float]:
    """The parameters a personality starts with, in ``param_index`` order.

    Parameters
    ----------
    autopilot : {"ardupilot", "px4"}
        Personality name.
    speedup, cruise_speed, climb_speed : float
        The vehicle's options (``SIM_SPEEDUP``, ``WPNAV_SPEED`` / ``MPC_XY_CRUISE``, ...).
    legacy_glitch_names : bool
        ArduPilot before 4.5: ``SIM_GPS_GLITCH_*`` instead of ``SIM_GPS1_GLTCH_*``.

    Returns
    -------
    dict
        Name -> float32 value (glitch offsets 0.0).

    Raises
    ------
    KeyError
        An unknown personality.

    References
    ----------
    ArduPilot SITL and PX4 parameter names (not a paper equation: vehicle I/O).
    """
    if autopilot == "ardupilot":
        names = LEGACY_GLITCH_NAMES if legacy_glitch_names else GLITCH_NAMES
        table = {n: 0.0 for n in names}
        table.update(SIM_SPEEDUP=speedup, WPNAV_SPEED=cruise_speed * 100.0,
                     WPNAV_SPEED_UP=climb_speed * 100.0, FENCE_ENABLE=0.0, FENCE_TYPE=7.0,
                     FENCE_ACTION=1.0, FENCE_ALT_MAX=100.0, FENCE_RADIUS=300.0,
                     FENCE_MARGIN=2.0, RALLY_INCL_HOME=1.0,
                     RALLY_LIMIT_KM=0.3)  # Copter defaults (mission.vehicle.fence)
        table.update(GNSS_PARAMS)   # second receiver, source selection (mission.vehicle.gnss)
    elif autopilot == "px4":
        table = {"MPC_XY_CRUISE": cruise_speed, "MPC_Z_VEL_MAX_UP": climb_speed,
                 "MIS_TAKEOFF_ALT": 2.5, **PX4_INT_PARAMS}
    else:
        raise KeyError(f"no parameter table for autopilot {autopilot!r}")
    return {name: float32(value) for name, value in table.items()}


class ParamServer:
    """Answers the parameter protocol for one :class:`~mission.vehicle.sim.Vehicle`.

    ``values`` holds the table (name -> float32, insertion order = ``param_index``),
    ``log`` every change as ``(sim_time, name, value)``.
    """

    HANDLED = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})

    def __init__(self, vehicle: Vehicle, *, legacy_glitch_names: bool = False):
        self.v = vehicle
        self.ap = vehicle.autopilot
        lim = self.ap.kin.limits
        self.values = param_table(self.ap.p.name, speedup=vehicle.speedup,
                                  cruise_speed=lim.horizontal, climb_speed=lim.vertical,
                                  legacy_glitch_names=legacy_glitch_names)
        self.types = param_types(self.ap.p.name)
        self.strict_types = self.ap.p.name == "px4"
        self.glitch_names = tuple(n for n in (LEGACY_GLITCH_NAMES if legacy_glitch_names
                                              else GLITCH_NAMES) if n in self.values)
        self.log: list[tuple[float, str, float]] = []
        self._apply("MIS_TAKEOFF_ALT")

    def type_of(self, name: str) -> int:
        """MAV_PARAM_TYPE of parameter ``name``."""
        return self.types.get(name, MAV_PARAM_TYPE_REAL32)

    def output_functions(self) -> list[int]:
        """PX4's ``PWM_MAIN_FUNC1..8`` (output functions), [] on ArduPilot."""
        return [int(self.values[f"PWM_MAIN_FUNC{n}"]) for n in range(1, 9)
                if f"PWM_MAIN_FUNC{n}" in self.values]

    def _apply(self, name: str) -> None:
        if name == "MIS_TAKEOFF_ALT" and name in self.values:  # PX4: the default takeoff altitude
            self.ap.default_takeoff_alt = float(self.values[name])

    # ------------------------------------------------------------------ protocol
    def handle(self, m: Any, peer: tuple[int, int], now: float) -> None:
        """Answer one PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (unknown: silence)."""
        t = m.get_type()
        if t == "PARAM_REQUEST_LIST":
            for index in range(len(self.values)):
                self._send(index)
        elif t == "PARAM_REQUEST_READ":
            index = int(m.param_index)
            if index < 0:
                index = self.index(param_name(m.param_id))
            if 0 <= index < len(self.values):
                self._send(index)
        elif t == "PARAM_SET":
            name = param_name(m.param_id)
            if name not in self.values:
                return
            ptype = self.type_of(name)
            if self.strict_types and int(m.param_type) != ptype:
                return  # PX4: "param types mismatch", no answer
            value = decode_value(m.param_value, ptype)
            if math.isfinite(value):
                self.set(name, value)
                self._send(self.index(name))

    def index(self, name: str) -> int:
        """``param_index`` of ``name``, -1 if there is no such parameter."""
        for i, n in enumerate(self.values):
            if n == name:
                return i
        return -1

    def set(self, name: str, value: float) -> float:
        """Store ``value`` (as float32) under an existing ``name``; log and record a change."""
        if name not in self.values:
            raise KeyError(f"no parameter {name!r}")
        value = float(int(value)) if self.type_of(name) == MAV_PARAM_TYPE_INT32 else float32(value)
        if value != self.values[name]:
            self.values[name] = value
            self.log.append((self.ap.sim_time, name, value))
            self.ap.event("PARAM", None, f"{name}={value:g}")
            self._apply(name)
        return value

    def announce(self, name: str, value: float, param_type: int) -> None:
        """An unsolicited PARAM_VALUE (``param_index`` 65535) for a value the autopilot changed
        itself, e.g. ArduPilot's MIS_TOTAL during an upload (:mod:`mission.vehicle.mission_server`;
        announced only, not in the table)."""
        self.v.mav.param_value_send(name.encode("ascii"), float32(value), param_type,
                                    len(self.values), 65535)

    def _send(self, index: int) -> None:
        name = list(self.values)[index]
        ptype = self.type_of(name)
        self.v.mav.param_value_send(name.encode("ascii"), encode_value(self.values[name], ptype),
                                    ptype, len(self.values), index)

    # ------------------------------------------------------------------ GPS glitch
    def glitch(self) -> tuple[float, float, float]:
        """The glitch offsets ``(deg lat, deg lon, m alt)``; zeros without glitch parameters."""
        if not self.glitch_names:
            return 0.0, 0.0, 0.0
        x, y, z = (self.values[n] for n in self.glitch_names)
        return x, y, z

    def reported(self, lat: float, lon: float, alt: float,
                 rel: float) -> tuple[float, float, float, float]:
        """The position to report for the true ``(lat, lon, alt AMSL, alt above home)``:
        offset by :meth:`glitch` (latitude clamped to +-90, longitude wrapped to +-180,
        altitudes clamped so the MAVLink int32 fields cannot overflow)."""
        x, y, z = self.glitch()
        if x == 0.0 and y == 0.0 and z == 0.0:
            return lat, lon, alt, rel
        lat = min(90.0, max(-90.0, lat + x))
        lon = (lon + y + 180.0) % 360.0 - 180.0
        alt = min(_ALT_LIMIT, max(-_ALT_LIMIT, alt + z))
        rel = min(_ALT_LIMIT, max(-_ALT_LIMIT, rel + z))
        return lat, lon, alt, rel
