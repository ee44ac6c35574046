"""The embedded simulated vehicle: a MAVLink multicopter on a loopback port.

``secure-route sim`` runs it (:func:`mission.vehicle.run.run_vehicle` /
:func:`~mission.vehicle.run.run_from_args`, also importable from here), ``fly`` starts
one when no ``--connect`` is given, and the tests fly against it::

    with Vehicle("udpin:127.0.0.1:0", autopilot="px4", speedup=20) as v:
        link = open_link(v.connect_url)          # udpout:127.0.0.1:<port>
        ...
        v.actuator_log, v.event_log              # what happened, with sim time and position

It *listens* (``udpin:`` or ``tcpin:``, loopback addresses only; default
``udpin:127.0.0.1:14560``, away from the ports a GCS or MAVSDK listens on, 14550/14540) and
answers every peer that has sent it a datagram (it cannot talk before that, as pymavlink's
``udpin``). Port 0 picks a free port (see :attr:`Vehicle.port`).

Pieces: :mod:`mission.vehicle.autopilot` (modes, arming, commands, mission store),
:mod:`mission.vehicle.execution` (flying the mission, attack hook),
:mod:`mission.vehicle.actuators` (relays, servos, actuators),
:mod:`mission.vehicle.kinematics` (straight ENU legs at ``cruise_speed`` / ``climb_speed``
m/s of simulated time; simulated time = wall time * ``speedup``),
:mod:`mission.vehicle.mission_server` / :mod:`~mission.vehicle.commands` / :mod:`~mission.vehicle.params`
(mission, command, parameter protocols; GPS glitch), :mod:`mission.vehicle.telemetry` (messages),
:mod:`mission.vehicle.streams` (what is sent unasked: ArduPilot nothing but HEARTBEAT,
TIMESYNC, HOME_POSITION / GPS_GLOBAL_ORIGIN and replies until a GCS asks; PX4 streams),
:mod:`mission.vehicle.prearm` (pre-arm refusals on simulated time),
:mod:`mission.vehicle.port` (the socket, its thread, the receive loop),
:mod:`mission.vehicle.access` (thread-safe accessors), :mod:`mission.vehicle.reports`
(what the autopilot reports, as MAVLink),
:mod:`mission.vehicle.personality` (personalities ``ardupilot`` / ``px4``, records).

TCP: a ``tcpin:`` listener serves one GCS at a time, like ArduPilot SITL's serial ports: a
second client's connection is accepted by the kernel but not served (nothing sent, nothing
read) until the first one disconnects; stream intervals belong to the port and stay.

Why pymavlink and not MAVSDK's server plugins: mavsdk 4.1 has ``MissionRawServer``,
``TelemetryServer``, ``ActionServer`` and ``MavlinkDirectServer`` for the autopilot side, but
MissionRawServer runs the whole upload itself and only reports the finished mission, so it
cannot answer NO_SPACE over a capacity or during boot, use ArduPilot's legacy
MISSION_REQUEST, replace item 0 by home or change frames on readback; its heartbeat is
generic (autopilot 0, no ArduPilot/PX4 personality); and the Python API has no MAVLink 2
signing setup, so it cannot ignore unsigned messages. pymavlink gives all of that.

Signing: with ``signing_key`` (32 bytes) everything sent is signed and every unsigned or
wrongly signed message is ignored (pymavlink ``setup_signing`` with an
``allow_unsigned_callback`` that returns False).

Reboot (ArduPilot, ``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN`` param1 = 1, :meth:`Vehicle.reboot`):
after the ACCEPTED ACK the vehicle goes quiet for ``reboot_seconds`` wall s (default 3 s of
simulated time, as ArduPilot SITL's ~3 s at x1, but at least 0.25 s wall so a ground station
sees the gap), ignoring everything it receives; ``tcpin`` drops its client and closes its
listening socket 0.2 s of simulated time after the ACK (ArduPilot's ``delay(200)`` before the
reboot; the real SITL process restarts and its TCP port closes) and listens again on the same
port when it is back; ``udpin`` keeps its socket and the peers it has heard from (as a UDP
output, or MAVProxy in front of a SITL, comes back to the same addresses). Parameters persist
(they are stored), the mission, fence and rally points too; the volatile state starts again:
stream rates back to the defaults, mode, current item, outputs, commanded speed, an unfinished
upload, MAV_STATE_BOOT for ``boot_seconds`` then STANDBY, the pre-arm timeline from the new boot
(:mod:`mission.vehicle.prearm`), GNSS receivers detected again (:meth:`mission.vehicle.gnss.Gnss.boot`).
The simulated clock (``time_boot_ms``) runs on through a reboot (a real one starts at 0 again);
home stays where it was and is reported again when the new timeline sets it.

Threading: one thread owns the socket and the simulation (``start()``/``stop()`` or a
context manager; ``run()`` uses the calling thread, Ctrl-C ends it cleanly); the public
read accessors take a lock and return copies.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported: MAVLink 2 dialect

import math
import socket
import sys
import threading
import time
from typing import Any

from pymavlink import mavutil

from mission.vehicle.access import VehicleAccessors
from mission.vehicle.address import DEFAULT_LISTEN, parse_listen
from mission.vehicle.autopilot import Autopilot, AttackHook
from mission.vehicle.commands import CommandServer
from mission.vehicle.gnss import make_gnss, second_receiver_refusal
from mission.vehicle.fence import FenceGuard, GeoStore
from mission.vehicle.kinematics import SpeedLimits
from mission.vehicle.mission_server import MissionServer
from mission.vehicle.params import ParamServer, float32
from mission.vehicle.port import VehiclePort
from mission.vehicle.prearm import PreArm
from mission.vehicle.reports import VehicleReports
from mission.vehicle.telemetry import MISSION_CURRENT, Telemetry
from mission.vehicle.personality import (
    PERSONALITIES, SEV_ERROR, SEV_INFO, ActuatorRecord, Countermeasure, VehicleEvent, VehicleState,
)
from planner.errors import VehicleError

__all__ = ["Vehicle", "run_vehicle", "add_arguments", "run_from_args", "main", "parse_listen",
           "DEFAULT_LISTEN", "Countermeasure", "ActuatorRecord", "VehicleEvent", "VehicleState"]

if not mavutil.mavlink20():  # pragma: no cover - only if mavutil was imported before us
    raise ImportError("pymavlink.mavutil was imported before MAVLINK20=1 was set")


#: the fastest simulated clock accepted (``mission.flight.options.MAX_SPEEDUP`` is the same)
MAX_SPEEDUP = 1e6


class Vehicle(VehiclePort, VehicleReports, VehicleAccessors):
    """A simulated ArduPilot or PX4 multicopter speaking MAVLink 2 (see the module docstring).

    Parameters
    ----------
    listen : str
        Where to listen (:func:`parse_listen`), default ``udpin:127.0.0.1:14560``.
    autopilot : {"ardupilot", "px4"}
        Personality: HEARTBEAT autopilot 3 / 12, modes, mission and command quirks.
    speedup : float
        Simulated time = wall time * speedup (> 0).
    home : (lat, lon, alt AMSL), optional
        Default: ArduPilot SITL's CMAC field or PX4 SITL's Zurich home.
    capacity : int, optional
        Mission items held (default 650 ArduPilot, 65534 PX4).
    boot_seconds : float
        Wall seconds of MAV_STATE_BOOT (missions refused with NO_SPACE, arming refused).
    prearm_seconds : float, optional
        *Simulated* seconds after boot until the pre-arm checks pass (arming refused with the
        autopilot's texts before; :mod:`mission.vehicle.prearm`). Default the real value:
        41.6 (ArduCopter 4.7 SITL), 5 (PX4 SITL); tests and ``fly`` shorten it.
    streams_by_default : bool, optional
        Send telemetry unasked (default: the personality's, PX4 yes, ArduPilot no: a GCS
        must ask with SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM, :mod:`mission.vehicle.streams`).
    cruise_speed, climb_speed : float
        m/s of simulated time, horizontal and vertical.
    upload_timeout, request_resend : float
        Wall seconds before an idle upload is cancelled / an item request is re-sent.
    signing_key : bytes, optional
        32-byte MAVLink 2 secret: sign output, ignore unsigned or wrongly signed input.
    attack : callable ``(seq, sim_time) -> bool``, optional
        Evaluated when each NAV leg starts (:mod:`mission.vehicle.execution`).
    countermeasure : Countermeasure, optional
        Default relay 0 (ArduPilot) / actuator 1 (PX4).
    relay_count : int, optional
        Configured relays (default 6 ArduPilot, 0 PX4, whose relay commands are unsupported).
    system_id, component_id : int
        Our MAVLink ids (default 1, 1).
    position_rate : float
        Minimum default GLOBAL_POSITION_INT rate in Hz when it streams unasked (scaled up with
        speedup, at most 50 Hz).
    legacy_glitch_names : bool
        ArduPilot GPS glitch parameters named SIM_GPS_GLITCH_* (pre-4.5), not SIM_GPS1_GLTCH_*.
    gnss : mission.vehicle.gnss.GnssOptions or dict, optional
        Simulate two receivers, the EKF-like estimate and a controller that flies it (the glitch
        then moves the estimate, and so the true track; :mod:`mission.vehicle.gnss`). None: fly
        on truth, a glitch only offsets the reported position.
    booked_detection : bool
        Report DETECTED the moment the countermeasure output is on while attacked (default, the
        relay model); False when a measured detector on the ground station reports detections.
    defend_speed_factor : float
        The countermeasure's mobility cost (the "defend" row of the stage cost S): while the
        countermeasure output is on, the horizontal speed is this factor (0, 1] times the
        commanded one (``cruise_speed`` or DO_CHANGE_SPEED), e.g. a sensor payload flown slowly
        while it works. 1 (default): defending costs no speed. What a calibration flight
        measures for it: :mod:`mission.flight.calibrate`.
    params : dict, optional
        Parameter values at boot, as a SITL defaults file sets them (e.g. ``{"FENCE_RADIUS":
        1000}``); an unknown name is a VehicleError.
    reboot_seconds : float, optional
        Wall seconds the vehicle is quiet after an accepted reboot (module docstring; default
        ``max(0.25, 3 / speedup)``).

    Raises
    ------
    VehicleError
        A bad option (personality, speedup, key length, listen URL).
    """

    def __init__(self, listen: str = DEFAULT_LISTEN, *, autopilot: str = "ardupilot",
                 speedup: float = 1.0, home: tuple[float, float, float] | None = None,
                 capacity: int | None = None, boot_seconds: float = 0.5,
                 prearm_seconds: float | None = None, streams_by_default: bool | None = None,
                 cruise_speed: float = 10.0, climb_speed: float = 3.0,
                 upload_timeout: float = 8.0, request_resend: float = 1.0,
                 signing_key: bytes | None = None, attack: AttackHook | None = None,
                 countermeasure: Countermeasure | None = None, relay_count: int | None = None,
                 system_id: int = 1, component_id: int = 1, position_rate: float = 10.0,
                 legacy_glitch_names: bool = False, gnss: Any = None,
                 booked_detection: bool = True, defend_speed_factor: float = 1.0,
                 params: dict | None = None, reboot_seconds: float | None = None):
        if autopilot not in PERSONALITIES:
            raise VehicleError(f"autopilot must be one of {', '.join(PERSONALITIES)}, not {autopilot!r}")
        if not 0 < speedup <= MAX_SPEEDUP:
            raise VehicleError(f"speedup must be in (0, {MAX_SPEEDUP:g}], got {speedup}")
        if signing_key is not None and len(signing_key) != 32:
            raise VehicleError(f"signing key must be 32 bytes, got {len(signing_key)}")
        if cruise_speed <= 0 or climb_speed <= 0:
            raise VehicleError(f"cruise_speed and climb_speed must be > 0, got {cruise_speed}, {climb_speed}")
        if not (isinstance(defend_speed_factor, (int, float)) and 0 < defend_speed_factor <= 1):
            raise VehicleError(f"defend_speed_factor must be in (0, 1], got {defend_speed_factor!r}")
        if home is not None and (len(home) != 3 or not all(map(math.isfinite, home))
                                 or not (-90 <= home[0] <= 90 and -180 <= home[1] <= 180)):
            raise VehicleError(f"home must be (lat, lon, alt AMSL) in range, got {home!r}")
        self.kind, self.host, self._requested_port = parse_listen(listen)
        self.personality = PERSONALITIES[autopilot]
        if capacity is not None and capacity < 1:
            raise VehicleError(f"capacity must be >= 1, got {capacity}")
        if prearm_seconds is not None and not (math.isfinite(prearm_seconds) and prearm_seconds >= 0):
            raise VehicleError(f"prearm_seconds must be >= 0 (simulated seconds), got {prearm_seconds}")
        if reboot_seconds is not None and not (math.isfinite(reboot_seconds) and reboot_seconds >= 0):
            raise VehicleError(f"reboot_seconds must be >= 0 (wall seconds), got {reboot_seconds}")
        self.speedup = float(speedup)
        self.system_id, self.component_id = int(system_id), int(component_id)
        self.signing_key = bytes(signing_key) if signing_key is not None else None
        self.autopilot = Autopilot(self.personality, self, home=home,
                                   limits=SpeedLimits(cruise_speed, climb_speed), attack=attack,
                                   countermeasure=countermeasure, relay_count=relay_count,
                                   boot_seconds=boot_seconds, prearm_seconds=prearm_seconds)
        self._mission = MissionServer(self, capacity=capacity or self.personality.capacity,
                                      upload_timeout=upload_timeout, request_resend=request_resend)
        self._commands = CommandServer(self)
        self.param_server = ParamServer(self, legacy_glitch_names=legacy_glitch_names)
        for name, value in (params or {}).items():     # boot defaults: not logged as changes
            if name not in self.param_server.values:
                raise VehicleError(f"params: no parameter {name!r} on {autopilot}")
            self.param_server.values[name] = float32(value)
        self.autopilot.booked_detection = bool(booked_detection)
        self.autopilot.defend_speed_factor = float(defend_speed_factor)
        try:                                    # mission.vehicle.gnss (None: fly on truth)
            self.gnss = make_gnss(gnss, self.param_server, self.autopilot.home[0])
        except (TypeError, ValueError) as exc:
            raise VehicleError(f"gnss: {exc}") from None
        self._telemetry_args = dict(speedup=self.speedup, position_rate=position_rate,
                                    streams_by_default=streams_by_default)
        self._telemetry = Telemetry(self, **self._telemetry_args)
        self.autopilot.prearm.checks.append(self._gnss_prearm)
        # reboot (module docstring): what a boot starts with, and the quiet period's state
        self.reboot_seconds = (max(0.25, 3.0 / self.speedup) if reboot_seconds is None
                               else float(reboot_seconds))
        self._boot = (float(boot_seconds), prearm_seconds, float(cruise_speed), float(climb_speed))
        self.reboots = 0
        self._down_until: float | None = None
        self._close_at = 0.0
        self._quiet_sock: socket.socket | None = None
        self.capacity = self._mission.capacity
        self.geo = GeoStore(self)                     # fence and rally points (mission types 1, 2)
        self.fence = self.autopilot.fence = FenceGuard(self, self.geo)
        self.errors: list[str] = []
        self.rejected_packets = 0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn: Any = None
        self.port: int | None = None
        self._t0 = 0.0
        self._mc_dirty = False
        self._ready_sent = False

    def _update(self, now: float) -> float:
        if self._down_until is not None and self._still_down(now):
            return now + 0.005
        ap = self.autopilot
        ap.wall_elapsed = now - self._t0
        dt = ap.wall_elapsed * self.speedup - ap.sim_time
        if dt > 0:
            ap.advance(dt)
            self.fence.tick()
        if self.gnss is not None:
            self.gnss.advance(ap.sim_time)
        if not self._ready_sent and not ap.booting:
            self._ready_sent = True
            name = "ArduCopter V4.7.0 (sim)" if self.personality.name == "ardupilot" else "PX4 v1.15.0 (sim)"
            self.statustext(SEV_INFO, f"{name} ready")
        self._mission.tick(now)
        if self._mc_dirty:  # a change is reported at once only where MISSION_CURRENT streams
            self._mc_dirty = False
            if self._telemetry.streams.enabled(MISSION_CURRENT):
                self.send_mission_current()
        return self._telemetry.tick(now)

    # ------------------------------------------------------------------ reboot
    def _gnss_prearm(self) -> tuple[str, ...]:
        """ArduPilot's pre-arm check of a second receiver set up but not found at boot."""
        if self.personality.name != "ardupilot":
            return ()
        found = self.gnss is not None and self.gnss.found
        return second_receiver_refusal(lambda n: self.param_server.values.get(n, 0.0), found)

    def _dispatch(self, m: Any, now: float) -> None:
        if self._down_until is None:       # rebooting: nobody listens
            super()._dispatch(m, now)

    def reboot(self) -> None:
        """``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN`` accepted (its ACK is out): quiet for
        :attr:`reboot_seconds`, then a new boot (module docstring). Vehicle thread, lock held."""
        now = time.monotonic()
        ap, quiet = self.autopilot, self.reboot_seconds
        self.reboots += 1
        self._down_until = now + quiet
        self._close_at = now + min(quiet, max(0.02, 0.2 / self.speedup))
        ap.event("REBOOT", None, f"MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: quiet {quiet:g} s")
        boot_len, prearm, cruise, climb = self._boot
        p = self.personality
        ap.mode = p.mode(p.initial_mode)
        ap.kin.stop()
        ap.current, ap.started, ap.complete, ap._jumps = 0, False, False, {}
        ap.last_reached, ap.detected = 65535, False
        out = ap.outputs
        out.relays = {i: 0.0 for i in out.relays}
        out.servos.clear()
        out.actuators.clear()
        ap.change_speed(1.0, cruise)
        ap.change_speed(2.0, climb)
        if self.gnss is not None:      # the EKF starts again where the vehicle really is
            e, n, _ = self.gnss.truth(ap.kin.position)
            ap.kin.position = (float(e), float(n), float(ap.kin.position[2]))
            self.gnss.boot()
        ap.boot_seconds = (self._down_until - self._t0) + boot_len   # MAV_STATE_BOOT after it
        ap.prearm = PreArm(p, prearm, home_alt=ap.home[2], checks=[self._gnss_prearm],
                           boot_at=ap.sim_time + quiet * self.speedup)
        old = self._mission
        self._mission = MissionServer(self, capacity=old.capacity, upload_timeout=old.upload_timeout,
                                      request_resend=old.request_resend)
        self._telemetry = Telemetry(self, **self._telemetry_args)
        self.fence = ap.fence = FenceGuard(self, self.geo)
        self._mc_dirty = self._ready_sent = False

    def _still_down(self, now: float) -> bool:
        """Rebooting at wall time ``now``: drop a TCP client when ArduPilot's delay is over, listen
        again when the quiet period is; False once the vehicle is back."""
        conn = self._conn
        if self.kind == "tcpin" and self._quiet_sock is None and now >= self._close_at:
            if conn.port is not None:
                try:                                # what the client sent: read (no RST on close)
                    while conn.port.recv(65536):
                        pass
                except OSError:
                    pass
                conn.port.close()
                conn.port = None
            conn.listen.close()
            self._quiet_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # never readable
            conn.fd = self._quiet_sock.fileno()
        if now < self._down_until:
            return True
        if self._quiet_sock is not None:
            try:
                conn.listen = _listener(self.host, self.port)
            except OSError as exc:              # the port taken meanwhile: try again soon
                self._down_until = now + 0.1
                self.errors.append(f"reboot: cannot listen on {self.address} again: {exc}")
                return True
            conn.fd = conn.listen.fileno()
            self._quiet_sock.close()
            self._quiet_sock = None
        self._down_until = None
        self.autopilot.event("BOOT", None, "rebooted")
        return False

    def _error(self, text: str) -> None:
        self.errors.append(text)
        self.autopilot.event("ERROR", None, text)
        try:
            self.statustext(SEV_ERROR, text)
        except Exception:
            pass


def _listener(host: str, port: int) -> socket.socket:
    """A listening TCP socket as pymavlink's ``mavtcpin`` opens one."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(1)
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_TCP, socket.TCP_NODELAY, 1)
    except OSError:
        sock.close()
        raise
    return sock


def __getattr__(name: str) -> Any:  # PEP 562: the CLI glue lives in mission.vehicle.run
    if name in ("run_vehicle", "add_arguments", "run_from_args", "main"):
        import mission.vehicle.run as vehicle_cli
        return getattr(vehicle_cli, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if __name__ == "__main__":
    from mission.vehicle.run import main as _main

    sys.exit(_main())
