"""The steps of one sortie (:func:`mission.flight.fly.fly`), each a method of :class:`Sortie` that can
be read and tested alone: :meth:`~Sortie.plan` (solve, draw the path, the uniforms) ->
:meth:`~Sortie.open_link` (the embedded vehicle or ``connect``) -> :meth:`~Sortie.prepare`
(streams, output report, physical attack probe) -> :meth:`~Sortie.upload` ->
:meth:`~Sortie.start` (arm, take off, start the mission) -> :meth:`~Sortie.schedule` (the live
countermeasure scheduler) -> :meth:`~Sortie.close` (GPS glitch off, parameters and stream rates
restored, links closed) -> :meth:`~Sortie.result` (the :class:`~mission.flight.records.FlightResult`,
assembled by :mod:`mission.flight.sortie_result`). :meth:`Sortie.run` chains them, with the Ctrl-C
and error paths.
"""

from __future__ import annotations

import secrets
import time
from typing import Any

import numpy as np

from planner.errors import LinkError, MissionError

from mission.flight.records import Fanout, FlightEvent, FlightResult, notify
from mission.flight.live_attacker import attacker_model
from mission.flight.abort import ON_ABORT
from mission.flight.options import FlightOptions
from mission.link.items import AUTOPILOT_ARDUPILOT, AUTOPILOT_PX4, build_mission, default_actuator, parse_actuator
from mission.flight.session import open_vehicle_link, prepare_telemetry, reconnector, shutdown, switch_off_once
from mission.flight.physical_attack import PHYSICAL_ATTACKS, GpsGlitch, parse_offset
from mission.flight.stage_plan import DEFEND_POLICIES, bake_decisions, draw_uniforms
from mission.flight.sortie_result import (FlightInterrupted, actuator_spec, flight_interrupted,
                                          sortie_result)
from mission.flight.countermeasures import make_countermeasure

__all__ = ["Sortie", "FlightInterrupted", "DEFAULT_SPEEDUP", "actuator_spec"]

#: Speed-up of the embedded vehicle when none is given: the paper's network flies in ~10 s.
DEFAULT_SPEEDUP = 10.0
_PERSONALITY_ID = {"ardupilot": AUTOPILOT_ARDUPILOT, "px4": AUTOPILOT_PX4}


def _merged(plugin: dict, user: dict) -> dict:
    """The embedded vehicle's options: the countermeasure's, the user's on top; a dict option
    given by both (``gnss``) is merged key by key (the user's ``reject_timeout`` keeps the
    plugin's per-sortie noise ``seed``)."""
    out = {**plugin, **user}
    for k, v in user.items():
        if isinstance(v, dict) and isinstance(plugin.get(k), dict):
            out[k] = {**plugin[k], **v}
    return out


def _flight_timeout(roadmap: Any, edges: Any, speedup: float, altitude: float) -> float:
    """Generous wall-clock bound for an embedded flight (10 m/s cruise, 3 m/s climb)."""
    sim = float(np.sum(np.asarray(roadmap.length)[list(edges)])) / 10.0 + 2.0 * altitude / 3.0 + 60.0
    return 3.0 * sim / speedup + 30.0


class Sortie:
    """One sortie's state while it is flown (see the module docstring)."""

    def __init__(self, roadmap_or_path: Any, options: FlightOptions, *, fence: bool | None = None):
        self.o = options
        # the roadmap world's geofence and rally points after the mission (None: the option's, on)
        self.fence_on = bool(getattr(options, "fence", True) if fence is None else fence)
        self.fence_up = self.fence_watch = None
        self.t0 = time.monotonic()
        self.observer = options.recording.observer
        self.vehicle = self.fa = self.link = self.sched = self.glitch = self.tlog_w = None
        self.streams = self.out_change = self.watch = self.mission = self.upload_info = None
        self.told: list[tuple[str, str]] = []
        self._early: list = []          # scheduler messages before the scheduler exists
        self._early_sub = None
        self.pre_events: list[FlightEvent] = []
        self._check()
        self.roadmap_or_path = roadmap_or_path

    # ------------------------------------------------------------------ checks and plan
    def _check(self) -> None:
        o = self.o
        if o.link.backend not in ("pymavlink", "mavsdk"):
            raise MissionError(f"--backend {o.link.backend!r}: use pymavlink or mavsdk")
        if o.link.backend == "mavsdk" and o.link.signing_key is not None:
            raise LinkError("--backend mavsdk cannot sign (MAVSDK's Python API has no MAVLink 2 "
                            "signing); use --backend pymavlink with --signing-key")
        if o.link.connect is None and o.embedded.autopilot not in _PERSONALITY_ID:
            raise MissionError(f"autopilot {o.embedded.autopilot!r}: use ardupilot or px4")
        self.act = parse_actuator(o.actuator)
        if o.attack.physical_attack is not None and o.attack.physical_attack not in PHYSICAL_ATTACKS:
            raise MissionError(f"--physical-attack {o.attack.physical_attack!r}: use "
                               + " or ".join(PHYSICAL_ATTACKS))
        if o.on_abort not in ON_ABORT:
            raise MissionError(f"--on-abort {o.on_abort!r}: use " + " or ".join(ON_ABORT))
        if o.defend_policy not in (None,) + DEFEND_POLICIES:
            raise MissionError(f"--defend-policy {o.defend_policy!r}: use one of "
                               + ", ".join(DEFEND_POLICIES))
        self.offset = parse_offset(o.attack.glitch_offset)
        a = o.attack
        self.cm = make_countermeasure(o.countermeasure)   # the measured ones attack physically
        self.physical = a.physical_attack or (None if self.cm.booked else self.cm.physical_attack)
        self.gcs_attacker = o.link.connect is not None and (
            self.physical is not None or a.attack_edge is not None or a.attack_policy is not None)

    def plan(self) -> None:
        """Solve (unless a route is given), seed the streams, draw the path and the uniforms."""
        from planner.roadmap import Roadmap, load_roadmap
        from planner.route import seed_streams, solve

        o, r = self.o, self.roadmap_or_path
        self.roadmap = r if isinstance(r, Roadmap) else load_roadmap(r)
        self.route = o.route if o.route is not None else solve(self.roadmap, solver=o.solver)
        self.seed = int(o.seed) if o.seed is not None else secrets.randbelow(2 ** 31)
        ss_path, ss_def, ss_att = seed_streams(self.seed)
        if o.attack.attacker_seed is not None:
            ss_att = np.random.SeedSequence(int(o.attack.attacker_seed))
        self.model = attacker_model(self.route, o.attack.attack_edge, o.attack.attack_policy, ss_att)
        self.sample = self.route.sample(np.random.default_rng(ss_path))
        self.uniforms = draw_uniforms(self.roadmap, self.sample.edges, np.random.default_rng(ss_def))
        self.baked = (bake_decisions(self.route, self.sample.edges, self.uniforms,
                                     policy=o.defend_policy) if o.bake else None)
        self.key = None
        if o.link.signing_key is not None:
            from mission.link.connection import load_signing_key
            self.key = load_signing_key(o.link.signing_key)

    def build(self, ap_id: int) -> Any:
        """The stage-by-stage mission for autopilot ``ap_id``."""
        a = self.act or default_actuator(ap_id)
        return build_mission(self.roadmap, self.sample, end=self.o.end, actuator=a, bake=self.baked,
                             home_item=ap_id != AUTOPILOT_PX4, autopilot=ap_id)

    def early(self, kind: str, text: str = "") -> None:
        """An event before (or, once there, through) the scheduler."""
        if self.sched is not None:
            self.sched.event(kind, text)
        else:
            ev = FlightEvent(time.monotonic() - self.t0, kind, text)
            self.pre_events.append(ev)
            notify(self.observer, "on_event", ev)

    # ------------------------------------------------------------------ link
    def open_link(self) -> None:
        """Start the embedded vehicle (no ``connect``), upload with mavsdk if asked, open the
        pymavlink link and wait while the vehicle boots."""
        o = self.o
        self.speedup = o.timing.speedup
        self.timeout = o.timing.timeout
        if o.link.connect is None:
            self._start_embedded()
        else:
            self.url = self.mavsdk_url = o.link.connect
        if o.link.backend == "mavsdk":
            import mission.link.mission_transfer_mavsdk as transfer_mavsdk

            with transfer_mavsdk.open_mavsdk(self.mavsdk_url, timeout=10.0) as ml:
                if self.mission is None:
                    self.mission = self.build(ml.autopilot or AUTOPILOT_ARDUPILOT)
                notify(self.observer, "on_plan", self.route, self.sample, self.mission)
                self.up = transfer_mavsdk.upload(ml, self.mission, verify=True)
        if o.recording.tlog is not None:   # one writer for every (re)opened link: one ordered file
            from mission.link.io import Tlog

            self.tlog_w = Tlog(o.recording.tlog)
        self.link = open_vehicle_link(self.url, self.key, self.tlog_w, poke=o.link.connect is None)
        self.link.wait_ready(30.0)
        if self.mission is None:
            self.mission = self.build(self.link.autopilot)

    def _start_embedded(self) -> None:
        from mission.flight.live_attacker import FlightAttacker
        from mission.link.fence_params import embedded_world_params
        from mission.vehicle.sim import Countermeasure, Vehicle

        o = self.o
        self.speedup = float(DEFAULT_SPEEDUP if self.speedup is None else self.speedup)
        self.mission = m = self.build(_PERSONALITY_ID[o.embedded.autopilot])
        self.fa = FlightAttacker(self.route, m, self.model)
        self.vehicle = Vehicle("udpin:127.0.0.1:0", autopilot=o.embedded.autopilot,
                               speedup=self.speedup, home=m.home, attack=self.fa,
                               signing_key=self.key,
                               countermeasure=Countermeasure(m.actuator.kind, m.actuator.index),
                               **_merged({**self.cm.vehicle_options(self.seed),
                                          "params": embedded_world_params(self.roadmap,
                                                                          o.embedded.autopilot)},
                                         dict(o.embedded.vehicle_options or {})))
        # a measured detection: the attacker counts the detector's, not the vehicle's
        self.fa.bind(self.vehicle) if self.cm.booked else self.fa.bind_reports(self.cm.detected_seqs)
        self.vehicle.start()
        # out of MAV_STATE_BOOT first (a mission sent while booting is refused NO_SPACE): the
        # mavsdk backend uploads before any pymavlink link waits for it
        self.vehicle.wait(lambda st: st.system_status >= 3, 30.0)
        via = o.link.via
        self.url = via(self.vehicle) if via is not None else self.vehicle.connect_url
        self.mavsdk_url = self.vehicle.mavsdk_url if via is None else self.url
        if self.timeout is None:
            self.timeout = _flight_timeout(self.roadmap, self.sample.edges, self.speedup,
                                           m.altitude)

    def prepare(self) -> None:
        """Streams and the output report (before the upload: a refusal leaves the vehicle as it
        was), the physical attack's probe. First the countermeasure's boot-time parameters: when
        the autopilot must reboot for them (ArduPilot's second GNSS receiver) it is rebooted here,
        one REBOOT line, and everything after is asked of the link that comes back."""
        o = self.o
        self.cm.bind(lambda: self.sched.link if self.sched is not None else self.link, self.t0)
        why = self.cm.configure(self.link, reboot=not o.no_reboot)
        if why:
            from mission.link.reboot import reboot

            self.early("REBOOT", why)
            self.link = reboot(self.link, reopen=reconnector(self.url, self.key, self.tlog_w)).link
        self.streams, self.watch, self.out_change, notes = prepare_telemetry(
            self.link, self.mission.actuator, configure_output=o.link.configure_output)
        self.told = [("STREAMS", ", ".join(f"{s.name} {s.rate_hz:g} Hz ({s.method} {s.ack})"
                                           for s in self.streams.streams))]
        if self.out_change is not None:
            c = self.out_change
            self.told.append(("OUTPUT_CONFIGURED", f"{c.name} = {c.value:g} (was {c.previous:g}; "
                                                   "restored at the end)"))
        self.told += [("STREAM_WARNING", note) for note in notes]
        self.told += self.cm.prepare(self.link)
        if o.link.backend == "mavsdk":             # the observer has its plan already
            self._tell()
        if self.physical is not None:
            self.glitch = GpsGlitch(lambda: self.sched.link if self.sched is not None else self.link,
                                    *self.offset, latitude=float(self.mission.home[0]), t0=self.t0)
            self.glitch.probe()
            g = self.glitch
            self.early("PHYSICAL_ATTACK", f"gps-glitch via {g.names[0]}/{g.names[1][-1]}: "
                       f"{self.offset[0]:g} m north, {self.offset[1]:g} m east while attacked")
            self.observer = Fanout([x for x in (self.observer, g) if x is not None])
            self.cm.glitch = g

    def _tell(self) -> None:
        for kind, text in self.told:     # after on_plan: a live recorder logs from its plan on
            self.early(kind, text)
        self.told = []

    def upload(self) -> None:
        """Upload and verify the mission (pymavlink backend; mavsdk uploaded in open_link).
        What the scheduler reads is buffered from here on, so the flight's record starts right
        after the transfer, as the .tlog rebuild's does (:meth:`Scheduler.backfill`)."""
        from mission.flight.scheduler import TYPES

        if self.tlog_w is not None:
            self._early_sub = self.link.subscribe(TYPES, callback=self._early.append)
        if self.o.link.backend == "pymavlink":
            from mission.link.mission_transfer import upload

            notify(self.observer, "on_plan", self.route, self.sample, self.mission)
            self._tell()
            self.up = upload(self.link, self.mission, verify=True)
        up = self.up
        self.upload_info = {"items": up.items, "verified": up.verified, "seconds": up.seconds,
                            "backend": up.backend, "message": up.message}
        self.early("UPLOADED", up.message)
        self._upload_fence()

    def _upload_fence(self) -> None:
        """The roadmap world's geofence and rally points, after the mission and verified by download
        (:func:`mission.link.fence.upload_world`); a breach in flight becomes a FENCE_BREACH event."""
        world = getattr(self.roadmap, "world", None)
        if world is None or not self.fence_on:
            return
        from mission.link.fence import BreachWatch, upload_world

        self.fence_up = f = upload_world(self.link, world, start=self.mission.home[:2],
                                         altitude=float(self.roadmap.altitude), mission=self.mission)
        self.upload_info.update(fence_items=f.fence_items, rally_items=f.rally_items)
        self.early("FENCE_UPLOADED", f.message)
        self.fence_watch = BreachWatch(lambda: self.sched.link if self.sched is not None else self.link,
                                       lambda text: self.early("FENCE_BREACH", text))
        self.observer = Fanout([x for x in (self.observer, self.fence_watch) if x is not None])

    # ------------------------------------------------------------------ flight
    def _make_scheduler(self) -> None:
        from mission.flight.scheduler import Scheduler

        o, link = self.o, self.link
        reconnect = (reconnector(self.url, self.key, self.tlog_w, self.streams.specs)
                     if link.url.kind in ("tcp", "serial") else None)
        hook = None
        if self.gcs_attacker:
            from mission.flight.live_attacker import FlightAttacker

            self.fa = FlightAttacker(self.route, self.mission, self.model).bind_reports(
                lambda: {s for s, f in self.sched.flags.items() if "detected" in f})
            booked = self.cm.booked     # a measured countermeasure reports its own detections
            hook = lambda d, on: self.fa.stage_reports(d.seq, d.vehicle_time, on and booked)  # noqa: E731
        t = o.timing
        v = self.vehicle
        self.sched = Scheduler(
            link, self.route, self.mission, uniforms=self.uniforms, live=not o.bake, bake=self.baked,
            observer=self.observer, t0=self.t0, stage_hook=hook, command_timeout=t.command_timeout,
            command_retries=t.command_retries, silence=t.silence, release=t.release,
            reconnect=reconnect, clock_rate=self.speedup if o.link.connect is None else 1.0,
            vehicle_events=(lambda: v.event_log) if v is not None else None, watch=self.watch,
            countermeasure=self.cm, defend_policy=o.defend_policy)
        self.sched.events[:0] = self.pre_events
        if self._early_sub is not None:
            self._early_sub.close()
            self.sched.backfill(list(self._early), getattr(link, "transfer_n", 0))

    def start(self) -> None:
        """The scheduler (listening from now on), then ArduPilot: GUIDED -> arm -> takeoff ->
        AUTO; PX4 and others: arm -> ``MAV_CMD_MISSION_START``. Arming is retried while the
        pre-arm checks refuse (ArduCopter's EKF needs ~40 s after boot)."""
        from mission.flight.abort import take_off
        from mission.link.command import arm, mission_start, set_mode

        self._make_scheduler()
        link = self.link
        if link.autopilot == AUTOPILOT_ARDUPILOT:   # refusals after lost ACKs checked on the vehicle
            take_off(link, self.mission.altitude, self.early)
            self.early("TAKEOFF", f"to {self.mission.altitude:g} m")
            set_mode(link, "AUTO")
        else:
            arm(link, retry_interval=0.25, prearm_timeout=90.0)
            mission_start(link)
        self.early("MISSION_START", link.autopilot_name)

    def schedule(self) -> None:
        """Run the scheduler until the end action completes; the countermeasure off after."""
        out = self.sched.run(timeout=self.timeout)
        if out.cm_on:
            self.sched.switch_off()
        if not out.completed:            # still armed (a timeout): never just left in the air
            said = self._abandon()
            if said:
                self.sched.message = f"{self.sched.message}; {said}"

    def _abandon(self) -> str | None:
        """An armed vehicle told to RTL / LAND, countermeasure off first
        (:func:`mission.flight.abort.abandon_sortie`)."""
        from mission.flight.abort import abandon_sortie

        return abandon_sortie(self)

    def close(self) -> None:
        """The GPS glitch off first (never left behind), the output function and the stream
        rates restored, then every link, the .tlog and the embedded vehicle closed."""
        if self.glitch is not None:
            self.glitch.close()
        now_link = self.sched.link if self.sched is not None else self.link
        for why in self.cm.restore(now_link):      # every parameter the countermeasure changed
            self.early("COUNTERMEASURE_RESTORE_FAILED", why)
        if self.out_change is not None and now_link is not None:
            why = self.out_change.restore(now_link)
            if why:
                self.early("OUTPUT_RESTORE_FAILED", why)
        if self.streams is not None:
            self.streams.restore(now_link)
        if self.fence_watch is not None:
            self.fence_watch.close()
        shutdown((self.sched.link if self.sched is not None else None, self.link), self.vehicle,
                 self.tlog_w)

    # ------------------------------------------------------------------ the whole sortie
    def run(self) -> FlightResult:
        """plan -> open_link -> prepare -> upload -> start -> schedule -> close -> result."""
        self.plan()
        try:
            self.open_link()
            self.prepare()
            self.upload()
            self.start()
            self.schedule()
        except KeyboardInterrupt:
            raise self._interrupted() from None
        except BaseException as exc:
            said = self._abandon()      # countermeasure off; an armed vehicle told RTL / LAND
            if said is None and self.sched is not None:  # never leave the countermeasure on
                try:
                    self.sched.switch_off(0.5)
                except Exception:  # noqa: BLE001 - the original error is the one to report
                    pass
            if said and exc.args and isinstance(exc.args[0], str):
                exc.args = (f"{exc.args[0]}; {said}",) + exc.args[1:]
            self.close()
            raise
        self.close()
        result = self.result()
        rec = self.o.recording
        if rec.rrd is not None:
            from mission.flight import records

            recorder = rec.recorder or records.default_recorder
            if recorder is None:
                raise MissionError("rrd= needs a recorder: use mission.fly (replay's flight "
                                   "recorder) or import replay.flight first")
            recorder(result, rec.rrd)
        notify(self.observer, "on_finish", result)
        return result

    def _interrupted(self) -> FlightInterrupted:
        ack = "no link"
        if self.sched is not None:
            ack = self.sched.switch_off(0.5)
            self.sched.event("INTERRUPTED", f"Ctrl-C: countermeasure off ({ack})")
        elif self.link is not None and self.mission is not None:
            ack = switch_off_once(self.link, self.mission.actuator)
        self.close()
        return flight_interrupted(self, ack)

    def result(self, interrupted: bool = False) -> FlightResult:
        """The :class:`FlightResult` of the sortie so far
        (:func:`mission.flight.sortie_result.sortie_result`)."""
        return sortie_result(self, interrupted)
