"""Mission execution and the attack hook of the simulated autopilot (a mixin of
:class:`mission.vehicle.autopilot.Autopilot`).

NAV items are flown one after another in straight ENU lines; the DO items between two NAV
items run when the first is reached (MISSION_CURRENT already shows the next NAV item, as
ArduPilot and PX4 report it); MISSION_ITEM_REACHED is sent once per NAV item and never for
DO items; NAV_LAND / NAV_RETURN_TO_LAUNCH end with a touchdown and an automatic disarm;
NAV_LOITER_UNLIM holds for ever and completes the mission; DO_JUMP repeats (param2, -1 =
for ever); NAV_WAYPOINT param1 / NAV_LOITER_TIME hold before the item counts as reached.

Texts, as recorded (``tests/data/flightlogs``): ArduPilot announces every item it starts
(``Mission: 2 WP``, AP_Mission ``start_command``) and every NAV_WAYPOINT reached
(``Reached command #2``); PX4 says ``Executing Mission`` when it starts flying the mission and
``Climb to 50.0 meters above home`` when a takeoff item starts on the ground (PX4's texts end
with a tab: they are also events).

Attack hook (paper Sec. II, the edge-game's stopping state: detection happens when the
action pair {Defend, Attack} is played): ``attack(seq, sim_time)`` is evaluated once when
the leg to NAV item ``seq`` starts; if it is true, the vehicle reports
``STATUSTEXT "ATTACK seq=<n>"`` + ``NAMED_VALUE_INT ATTACK=<n>``; when the countermeasure
is on at that moment or is switched on before the leg ends, it reports (once per leg)
``STATUSTEXT "DETECTED seq=<n>"`` + ``NAMED_VALUE_INT DETECT=<n>``. Everything is also
appended to ``event_log``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from mission.vehicle.personality import (
    DO_CHANGE_SPEED, DO_JUMP, DO_SET_ACTUATOR, DO_SET_RELAY, DO_SET_SERVO, MAV_RESULT_ACCEPTED,
    NAV_DELAY, NAV_LAND, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF,
    NAV_WAYPOINT, SEV_CRITICAL, SEV_INFO, SEV_WARNING, StoredItem, command_name, is_nav_command,
)

if TYPE_CHECKING:
    from mission.vehicle.autopilot import Autopilot

    _Base = Autopilot
else:
    _Base = object


class MissionExecution(_Base):
    """Flies ``self.items``; needs the state of :class:`~mission.vehicle.autopilot.Autopilot`."""

    # ----------------------------------------------------------------- mission execution
    def _run_mission(self) -> None:
        if not self.has_mission() or self.complete:
            self.kin.hold(None, ("hold",)) if not self.on_ground else self.kin.stop()
            return
        self.started = True
        if self.p.name == "px4" and self.armed:
            self.sink.statustext(SEV_INFO, "Executing Mission\t")
        self._start_from(max(self.current, self.p.first_item))

    def _nav_at_or_after(self, seq: int) -> int | None:
        for s in range(seq, len(self.items)):
            if is_nav_command(self.items[s].command):
                return s
        return None

    def _start_from(self, seq: int) -> None:
        guard = 10 * len(self.items) + 100
        while seq < len(self.items):
            guard -= 1
            if guard < 0:
                self.sink.statustext(SEV_WARNING, "Mission: DO_JUMP loop without NAV items")
                self._finish_mission()
                return
            it = self.items[seq]
            self._announce(it)
            if is_nav_command(it.command):
                self._set_current(seq)
                self._start_nav(it)
                return
            ahead = self._nav_at_or_after(seq)
            if ahead is not None:
                self._set_current(ahead)
            seq = self._do_item(it)
        self._finish_mission()

    def _announce(self, it: StoredItem) -> None:
        """The text an item's start gets (module docstring)."""
        if self.p.name == "ardupilot":
            self.sink.statustext(SEV_INFO, f"Mission: {it.seq} {command_name(it.command)}")
        elif it.command == NAV_TAKEOFF and self.on_ground:
            _, _, up = self._target(it)
            self.sink.statustext(SEV_INFO, f"Climb to {up:.1f} meters above home\t")

    def _do_item(self, it: StoredItem) -> int:
        seq, c = it.seq, it.command
        result = MAV_RESULT_ACCEPTED
        if c == DO_JUMP:
            count = self._jumps.get(seq, 0)
            repeat = int(it.param2) if math.isfinite(it.param2) else 0
            target = int(it.param1) if math.isfinite(it.param1) else -1
            if 0 <= target < len(self.items) and (repeat < 0 or count < repeat):
                self._jumps[seq] = count + 1
                return max(target, self.p.first_item)
        elif c == DO_CHANGE_SPEED:
            result = self.change_speed(it.param1, it.param2)
        elif c == DO_SET_RELAY:
            result = self.outputs.set_relay(it.param1, it.param2, "mission", seq)
        elif c == DO_SET_SERVO:
            result = self.outputs.set_servo(it.param1, it.param2, "mission", seq)
        elif c == DO_SET_ACTUATOR:
            # params 5/6 travel as int32 x/y: 0 there means "not used" (else 5 and 6 would
            # be reset by every item that only sets actuator 1)
            vals = (it.param1, it.param2, it.param3, it.param4,
                    float(it.x) if it.x else math.nan, float(it.y) if it.y else math.nan)
            result = self.outputs.set_actuators(vals, it.z, "mission", seq)
        if result != MAV_RESULT_ACCEPTED:
            self.sink.statustext(SEV_WARNING, f"Mission: item {seq} (cmd {c}) failed")
            self.event("ERROR", seq, f"DO item command {c} result {result}")
        return seq + 1

    def _start_nav(self, it: StoredItem) -> None:
        self._begin_leg_attack(it.seq)
        seq, c = it.seq, it.command
        e, n, u = self.kin.position
        if c == NAV_TAKEOFF:
            _, _, tu = self._target(it)
            self._goto((e, n, max(u, tu)), ("nav", seq))
        elif c == NAV_LAND:
            if it.x == 0 and it.y == 0:
                self.kin.goto((e, n, 0.0), ("touchdown", seq))
            else:
                te, tn, _ = self._target(it)
                self._goto((te, tn, u), ("land_approach", seq))
        elif c == NAV_RETURN_TO_LAUNCH:
            self._goto((*self._rtl_point(e, n), u), ("rtl_approach", seq))
        elif c == NAV_DELAY:
            self.kin.hold(it.param1 if it.param1 > 0 else 0.0, ("nav", seq))
        elif c == NAV_LOITER_UNLIM:
            self._goto(self._target(it), ("loiter_unlim", seq))
        elif c == NAV_LOITER_TIME or (c == NAV_WAYPOINT and it.param1 > 0):
            self._goto(self._target(it), ("nav_then_hold", seq))
        else:
            self._goto(self._target(it), ("nav", seq))

    def _on_done(self, tag: tuple) -> None:
        kind, seq = tag[0], (tag[1] if len(tag) > 1 else None)
        e, n, u = self.kin.position
        if kind == "nav":
            self._reached(seq)
            if self.mission_running():
                self._start_from(seq + 1)
        elif kind == "nav_then_hold":
            self.kin.hold(max(0.0, self.items[seq].param1), ("nav", seq))
        elif kind == "loiter_unlim":
            self._reached(seq)
            self._finish_mission()
        elif kind in ("land_approach", "rtl_approach"):
            if kind == "rtl_approach" and seq is None and self.p.name == "px4":
                self.sink.statustext(SEV_INFO, "RTL: land at destination\t")
            self.kin.goto((e, n, 0.0), ("touchdown", seq))
        elif kind == "touchdown":
            self.on_ground = True
            self.event("LANDED", seq)
            if seq is not None:
                self._reached(seq)
                self._finish_mission()
            self._disarm("landed")
        elif kind == "guided_takeoff":
            self.event("TAKEOFF_DONE", None, f"{u:.1f} m")
            if self.mode.behaviour == "takeoff":
                self.set_mode(self.p.mode("HOLD"))
            self.kin.hold(None, ("hold",))

    def _reached(self, seq: int) -> None:
        self.last_reached = seq
        self.event("REACHED", seq)
        self.sink.item_reached(seq)
        if self.p.name == "ardupilot" and self.items[seq].command == NAV_WAYPOINT:
            self.sink.statustext(SEV_INFO, f"Reached command #{seq}")
        self._end_attack()

    def _finish_mission(self) -> None:
        self.complete = True
        self._end_attack()
        self.event("MISSION_COMPLETE", self.current)
        self.sink.statustext(SEV_INFO, "Mission complete")
        if self.armed and not self.on_ground:
            self.kin.hold(None, ("hold",))
        self.sink.mission_current_changed()

    # ----------------------------------------------------------------- attack hook
    def _begin_leg_attack(self, seq: int) -> None:
        self._end_attack()
        if self.attack is None:
            return
        try:
            active = bool(self.attack(seq, self.sim_time))
        except Exception as exc:  # a broken hook must not crash the vehicle
            self.event("ERROR", seq, f"attack hook raised {type(exc).__name__}: {exc}")
            return
        if active:
            self.attack_seq, self.detected = seq, False
            self.sink.statustext(SEV_CRITICAL, f"ATTACK seq={seq}")
            self.sink.named_int("ATTACK", seq)
            self.event("ATTACK", seq)
            self._check_detection()

    def _check_detection(self) -> None:
        if self.attack_seq is None or self.detected or not self.outputs.is_on(self.countermeasure):
            return
        if not getattr(self, "booked_detection", True):   # a measured detector reports instead
            return
        self.detected = True
        self.sink.statustext(SEV_WARNING, f"DETECTED seq={self.attack_seq}")
        self.sink.named_int("DETECT", self.attack_seq)
        self.event("DETECTED", self.attack_seq)

    def _end_attack(self) -> None:
        if self.attack_seq is not None:
            self.event("ATTACK_END", self.attack_seq, "detected" if self.detected else "undetected")
            self.attack_seq, self.detected = None, False
