"""The simulated autopilot's brain: modes, arming, commands, mission store, outputs.

No network here: :class:`Autopilot` is driven by :mod:`mission.vehicle.sim` (which turns
MAVLink messages into calls and calls :meth:`Autopilot.advance`) and reports through a
:class:`Sink` (STATUSTEXT, NAMED_VALUE_INT, MISSION_ITEM_REACHED, MISSION_CURRENT, and,
when the sink has it, ``home_changed()``). Mission execution and the attack hook live in
:mod:`mission.vehicle.execution`, the pre-arm timeline in :mod:`mission.vehicle.prearm`.

Behaviour imitated (field notes, "Flight stacks"; ``/work/shared/flightlogs``): arming is
refused until the pre-arm checks pass, ``prearm_seconds`` of *simulated* time after boot
(ArduPilot: FAILED with its ``Arm: ...`` texts, 41.6 s; PX4: TEMPORARILY_REJECTED, 5 s);
ArduPilot takes off (NAV_TAKEOFF command) only in GUIDED with param7 above home, PX4 in any
mode with param7 AMSL (NaN or not above home: ``default_takeoff_alt``, PX4's
``MIS_TAKEOFF_ALT``) and switches to AUTO.TAKEOFF; ArduCopter refuses MISSION_START when
disarmed; a mission being flown cannot be cleared; the vehicle disarms by itself after a
landing, and ArduCopter then resets the mission to its first item (MISSION_CURRENT 1,
``Mission: 1 Takeoff`` while in AUTO, mission state ACTIVE), as recorded in
``arducopter-3-streams-requested.tlog``. An accepted arming is reported as recorded:
ArduPilot ``Arming motors``, PX4 ``Armed by external command`` (``px4-sih-simple-first3s.tlog``).
"""

from __future__ import annotations

import math
import time
from typing import Callable, Protocol

import pymap3d

from mission.vehicle.actuators import ActuatorBank
from mission.vehicle.execution import MissionExecution
from mission.vehicle.kinematics import Kinematics, SpeedLimits
from mission.vehicle.prearm import PreArm
from mission.vehicle.personality import (
    FRAMES_GLOBAL_AMSL, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED,
    MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE, MISSION_STATE_NO_MISSION,
    MISSION_STATE_NOT_STARTED, MISSION_STATE_PAUSED, SEV_INFO, ActuatorRecord, Countermeasure,
    ModeSpec, Personality, StoredItem, VehicleEvent, command_name,
)

AttackHook = Callable[[int, float], bool]
#: the texts of an accepted arming (recorded; PX4 ends the texts it also reports as events
#: with a tab, so a ground station with the events protocol can drop them)
ARDUPILOT_ARMED, PX4_ARMED = "Arming motors", "Armed by external command\t"


class Sink(Protocol):
    """Where the autopilot's reports go (implemented by :class:`mission.vehicle.sim.Vehicle`)."""

    def statustext(self, severity: int, text: str) -> None: ...
    def named_int(self, name: str, value: int) -> None: ...
    def item_reached(self, seq: int) -> None: ...
    def mission_current_changed(self) -> None: ...


class Autopilot(MissionExecution):
    """State machine of one simulated multicopter (see the module docstring)."""

    def __init__(self, personality: Personality, sink: Sink, *,
                 home: tuple[float, float, float] | None = None,
                 limits: SpeedLimits | None = None, attack: AttackHook | None = None,
                 countermeasure: Countermeasure | None = None, relay_count: int | None = None,
                 boot_seconds: float = 0.5, prearm_seconds: float | None = None,
                 default_takeoff_alt: float = 2.5):
        self.p = personality
        self.sink = sink
        self.home = tuple(float(v) for v in (home or personality.home))
        self.kin = Kinematics(limits=limits)
        self.mode: ModeSpec = personality.mode(personality.initial_mode)
        self.armed = False
        self.on_ground = True
        self.items: list[StoredItem] = []
        self.current = 0
        self.started = False
        self.complete = False
        self._jumps: dict[int, int] = {}
        self.outputs = ActuatorBank(personality, self._on_output, relay_count)
        self.countermeasure = countermeasure or personality.countermeasure
        self.attack = attack
        self.attack_seq: int | None = None
        self.detected = False
        self.boot_seconds = float(boot_seconds)
        self.prearm = PreArm(personality, prearm_seconds, home_alt=self.home[2])
        self.prearm_seconds = self.prearm.seconds  # simulated seconds
        self.last_reached = 65535  # MISSION_ITEM_REACHED seq streamed before any (ArduPilot)
        self.default_takeoff_alt = float(default_takeoff_alt)
        self.wall_elapsed = 0.0  # wall seconds since the vehicle started (set by the vehicle)
        self.actuator_log: list[ActuatorRecord] = []
        self.event_log: list[VehicleEvent] = []
        self.fence = None  # mission.vehicle.fence.FenceGuard, set by the vehicle (pre-arm texts)
        self.defend_speed_factor = 1.0  # horizontal speed x this while the countermeasure is on
        self._cruise = self.kin.limits.horizontal  # the commanded horizontal speed
        # ArduCopter disarms by itself when armed on the ground this long without taking off
        # (DISARM_DELAY, 10 s; flightlogs/arducopter-6: a lost takeoff command)
        self.disarm_delay = 10.0 if personality.name == "ardupilot" else math.inf
        self._idle_since: float | None = None    # armed on the ground since (simulated s)

    # ----------------------------------------------------------------- geometry / clock
    @property
    def sim_time(self) -> float:
        """Simulated seconds since start."""
        return self.kin.time

    def advance(self, dt: float) -> None:
        """Advance the simulation by ``dt`` simulated seconds (then report due pre-arm events)."""
        self.kin.step(dt, self._on_done)
        if self.armed and self.on_ground and self._idle_since is not None and \
                self.sim_time - self._idle_since >= self.disarm_delay:
            self._disarm("DISARM_DELAY")
        for ev in self.prearm.due(self.sim_time):
            if ev.kind == "text":
                self.sink.statustext(ev.severity, ev.text)
            else:
                self._home_changed()

    def _home_changed(self) -> None:
        notify = getattr(self.sink, "home_changed", None)
        if notify is not None:
            notify()

    def position(self) -> tuple[float, float, float, float]:
        """``(lat, lon, alt AMSL, alt above home)`` of the vehicle."""
        e, n, u = self.kin.position
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, *self.home)
        return float(lat), float(lon), float(alt), float(alt) - self.home[2]

    def _target(self, it: StoredItem) -> tuple[float, float, float]:
        alt = it.z if it.frame in FRAMES_GLOBAL_AMSL else self.home[2] + it.z
        e, n, _ = self.kin.position
        if it.x == 0 and it.y == 0:  # ArduPilot: lat = lon = 0 means "here"
            return e, n, alt - self.home[2]
        te, tn, tu = pymap3d.geodetic2enu(it.x / 1e7, it.y / 1e7, alt, *self.home)
        return float(te), float(tn), float(tu)

    def _goto(self, end: tuple[float, float, float], tag: tuple) -> None:
        if end[2] > 1e-9:
            self.on_ground = False
            self._idle_since = None
        self.kin.goto(end, tag)

    # ----------------------------------------------------------------- reporting
    def event(self, kind: str, seq: int | None = None, text: str = "") -> None:
        """Append a :class:`VehicleEvent` at the current time and place."""
        lat, lon, alt, rel = self.position()
        self.event_log.append(VehicleEvent(self.sim_time, time.time(), kind, seq, lat, lon,
                                           alt, rel, text))

    def _on_output(self, kind: str, index: int, value: float, previous: float | None,
                   source: str, item_seq: int | None) -> None:
        lat, lon, alt, rel = self.position()
        self.actuator_log.append(ActuatorRecord(self.sim_time, time.time(), lat, lon, alt, rel,
                                                kind, index, value, previous, source,
                                                self.current, item_seq))
        self._defend_speed()
        self._check_detection()

    def _defend_speed(self) -> None:
        """The countermeasure's mobility cost: while it is on the vehicle flies at
        ``defend_speed_factor`` x the commanded horizontal speed (the Vehicle option)."""
        on = self.outputs.is_on(self.countermeasure)
        h = self._cruise * (self.defend_speed_factor if on else 1.0)
        if h != self.kin.limits.horizontal:
            self.kin.set_limits(SpeedLimits(h, self.kin.limits.vertical))

    # ----------------------------------------------------------------- status
    @property
    def booting(self) -> bool:
        """True during the first ``boot_seconds`` (wall time): HEARTBEAT says MAV_STATE_BOOT."""
        return self.wall_elapsed < self.boot_seconds

    def has_mission(self) -> bool:
        """Whether there is at least one item to fly (ArduPilot: besides home)."""
        return len(self.items) > self.p.first_item

    def mission_running(self) -> bool:
        """Flying the mission right now (mission mode, armed, started, not complete)."""
        return (self.mode.behaviour == "mission" and self.armed and self.started
                and not self.complete)

    def mission_state(self) -> int:
        """``MISSION_STATE`` for MISSION_CURRENT."""
        if not self.has_mission():
            return MISSION_STATE_NO_MISSION
        if self.complete:
            return MISSION_STATE_COMPLETE
        if self.started:
            if self.mission_running():
                return MISSION_STATE_ACTIVE
            if self.p.name == "ardupilot" and self.mode.behaviour == "mission":
                return MISSION_STATE_ACTIVE  # AP_Mission RUNNING in AUTO, armed or not
            return MISSION_STATE_PAUSED
        return MISSION_STATE_NOT_STARTED

    def mission_total(self) -> int:
        """``MISSION_CURRENT.total``: item count without a stored home."""
        return max(0, len(self.items) - (1 if self.p.home_item else 0))

    def _set_current(self, seq: int) -> None:
        if seq != self.current:
            self.current = seq
            self.sink.mission_current_changed()

    # ----------------------------------------------------------------- commands
    def arm(self, arm: bool, force: bool = False) -> tuple[int, tuple[str, ...]]:
        """``MAV_CMD_COMPONENT_ARM_DISARM``; returns (MAV_RESULT, STATUSTEXTs: why not, or
        ArduPilot's ``Arming motors`` / PX4's ``Armed by external command``)."""
        ardupilot = self.p.name == "ardupilot"
        if arm:
            if self.armed:
                return MAV_RESULT_ACCEPTED, ()
            if not force:
                texts = (self.prearm.first_refusal() if self.booting
                         else self.prearm.refusal(self.sim_time))
                if not texts and self.fence is not None:
                    texts = self.fence.prearm_refusal()
                if texts:
                    return self.p.arm_refused_result, texts
                if not self.mode.armable:
                    return MAV_RESULT_FAILED, (("Arm: Mode not armable",) if ardupilot else
                                               (f"Arming denied: {self.mode.name} not armable",))
            self.armed = True
            self._idle_since = self.sim_time if self.on_ground else None
            self.event("ARMED")
            self._apply_mode()
            return MAV_RESULT_ACCEPTED, ((ARDUPILOT_ARMED,) if ardupilot else (PX4_ARMED,))
        if not self.armed:
            return MAV_RESULT_ACCEPTED, ()
        if not self.on_ground and not force:
            return MAV_RESULT_FAILED, ("Disarm: vehicle is flying",)
        self._disarm("command")
        return MAV_RESULT_ACCEPTED, ()

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._idle_since = None
        self.kin.stop()
        if not self.on_ground:  # forced disarm in the air: it falls
            e, n, _ = self.kin.position
            self.kin.position = (e, n, 0.0)
            self.on_ground = True
            self.event("CRASH", self.current, "disarmed in flight")
        self._end_attack()
        self.event("DISARMED", None, why)
        if self.p.name == "ardupilot":
            self.sink.statustext(SEV_INFO, "Disarming motors")
        if self.p.reset_mission_on_disarm:
            self._reset_mission()

    def _reset_mission(self) -> None:
        """ArduCopter disarmed: ``AP_Mission::reset()``; in AUTO the first item is loaded again."""
        if not self.has_mission():
            return
        first = self.p.first_item
        self.current, self.complete, self._jumps = first, False, {}
        if self.mode.behaviour == "mission":
            self.started = True
            self.sink.statustext(SEV_INFO, f"Mission: {first} {command_name(self.items[first].command)}")
        self.sink.mission_current_changed()

    def set_mode(self, spec: ModeSpec) -> bool:
        """Switch flight mode (no-op if already in it)."""
        if spec is self.mode:
            return True
        self.mode = spec
        self.event("MODE", None, spec.name)
        if spec.behaviour != "mission":
            self._end_attack()
        self._apply_mode()
        self.sink.mission_current_changed()
        return True

    def _rtl_point(self, e: float, n: float) -> tuple[float, float]:
        """RTL's destination from (e, n): the sink's rally logic, home without one."""
        where = getattr(self.sink, "rtl_destination", None)
        return where((float(e), float(n))) if where is not None else (0.0, 0.0)

    def _apply_mode(self) -> None:
        b = self.mode.behaviour
        if not self.armed:
            self.kin.stop()
            return
        e, n, u = self.kin.position
        if b == "mission":
            self._run_mission()
        elif b == "hold":
            self.kin.hold(None, ("hold",)) if not self.on_ground else self.kin.stop()
        elif b == "rtl":
            if self.p.name == "px4":
                self.sink.statustext(SEV_INFO, f"RTL: start return at {math.ceil(self.home[2] + u)}"
                                     f" m ({math.ceil(u)} m above destination)\t")
            self.kin.goto((*self._rtl_point(e, n), u), ("rtl_approach", None))
        elif b == "land":
            self.kin.goto((e, n, 0.0), ("touchdown", None))
        elif b == "takeoff":
            if self.on_ground:
                self._takeoff(self.default_takeoff_alt)
            else:
                self.kin.hold(None, ("hold",))

    def takeoff(self, param7: float) -> tuple[int, str | None]:
        """``MAV_CMD_NAV_TAKEOFF`` as a command (ArduPilot: GUIDED, param7 above home;
        PX4: any mode, param7 AMSL (NaN or not above home: ``default_takeoff_alt``),
        switches to AUTO.TAKEOFF, then AUTO.LOITER when there)."""
        if not self.armed:
            return MAV_RESULT_FAILED, "Takeoff: not armed"
        if self.p.takeoff_needs_guided and self.mode.name != "GUIDED":
            return MAV_RESULT_FAILED, "Takeoff: mode must be GUIDED"
        if not self.on_ground:
            return MAV_RESULT_FAILED, "Takeoff: already flying"
        if self.p.takeoff_alt_amsl:  # PX4: AMSL; NaN or not above home: the default altitude
            above = param7 - self.home[2] if math.isfinite(param7) else math.nan
            alt = above if above > 0 else self.default_takeoff_alt
        else:
            alt = param7
        if not math.isfinite(alt) or alt <= 0:
            return MAV_RESULT_DENIED, f"Takeoff: bad altitude {param7}"
        if not self.p.takeoff_needs_guided and self.mode.behaviour != "takeoff":
            self.mode = self.p.mode("TAKEOFF")  # PX4 switches to AUTO.TAKEOFF
            self.event("MODE", None, self.mode.name)
        self._takeoff(alt)
        return MAV_RESULT_ACCEPTED, None

    def _takeoff(self, alt: float) -> None:
        e, n, _ = self.kin.position
        self.event("TAKEOFF", None, f"to {alt:.1f} m")
        self._goto((e, n, alt), ("guided_takeoff",))

    def mission_start(self, first: float, last: float) -> tuple[int, str | None]:
        """``MAV_CMD_MISSION_START``: switch to the mission mode and fly from ``first``
        (0 / NaN: resume, or restart a finished or never started mission)."""
        if not self.has_mission():
            return MAV_RESULT_FAILED, "Mission: no mission loaded"
        if self.p.mission_start_needs_armed and not self.armed:
            return MAV_RESULT_FAILED, "Mission start: not armed"
        f = int(first) if math.isfinite(first) else 0
        if self.p.first_item <= f < len(self.items) and f > 0:
            self.current, self.started, self.complete, self._jumps = f, False, False, {}
        elif self.complete or not self.started:
            self.current, self.started, self.complete, self._jumps = 0, False, False, {}
        if self.mode.behaviour == "mission":
            self._apply_mode()
        else:
            self.set_mode(self.p.mode("AUTO"))
        self.sink.mission_current_changed()
        return MAV_RESULT_ACCEPTED, None

    def set_current(self, seq: int, reset_jumps: bool = False) -> bool:
        """MISSION_SET_CURRENT / ``MAV_CMD_DO_SET_MISSION_CURRENT``; False if out of range."""
        if seq == -1 and reset_jumps:
            self._jumps = {}
            return True
        if not 0 <= seq < len(self.items):
            return False
        seq = max(seq, self.p.first_item)
        if reset_jumps:
            self._jumps = {}
        self.complete = False
        if self.mission_running() or (self.mode.behaviour == "mission" and self.armed):
            self.started = True
            self._start_from(seq)
        else:
            self.current = seq
        self.sink.mission_current_changed()
        return True

    def change_speed(self, speed_type: float, speed: float) -> int:
        """``MAV_CMD_DO_CHANGE_SPEED`` (param1 type: 2/3 = climb/descent, else ground speed)."""
        if not math.isfinite(speed) or speed <= 0:
            return MAV_RESULT_DENIED  # -1 "no change" and 0 are not speeds we can fly
        lim = self.kin.limits
        if speed_type in (2.0, 3.0):  # NaN (unset) or anything else: ground speed
            lim = SpeedLimits(lim.horizontal, speed)
        else:
            self._cruise = float(speed)
            lim = SpeedLimits(speed, lim.vertical)
        self.kin.set_limits(lim)
        self._defend_speed()
        return MAV_RESULT_ACCEPTED

    # ----------------------------------------------------------------- mission store
    def replace_mission(self, items: list[StoredItem]) -> None:
        """A new mission arrived (upload accepted). A running mission continues at the
        same index of the new one (ArduPilot); otherwise it restarts from the beginning."""
        running = self.mission_running()
        self.items = list(items)
        self._jumps = {}
        self.complete = False
        self.event("MISSION_UPLOADED", None, f"{len(items)} items")
        if running and self.has_mission():
            self._start_from(min(max(self.current, self.p.first_item), len(self.items) - 1))
        else:
            self.started = False
            self.current = 0
            if running:
                self.kin.hold(None, ("hold",))
        self.sink.mission_current_changed()

    def clear_mission(self) -> bool:
        """MISSION_CLEAR_ALL; refused (False) while the mission is being flown."""
        if self.mission_running():
            return False
        self.items, self.current, self.started, self.complete = [], 0, False, False
        self._jumps = {}
        self.event("MISSION_CLEARED")
        self.sink.mission_current_changed()
        return True
