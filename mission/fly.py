"""One sortie flown over MAVLink: plan -> sample -> mission -> vehicle -> upload -> start ->
scheduler -> summary (``secure-route fly``).

:func:`fly` solves the roadmap's secure mixed route (Eq. MGZS-sol), draws the path to fly from the
defender's mix (``SecureRoute.sample``), builds the stage-by-stage mission
(:func:`mission.items.build_mission`), starts the embedded vehicle when no ``connect`` URL is
given (with an in-flight attacker, :class:`mission.flight_attack.FlightAttacker`, on its attack
hook), uploads and verifies the mission, arms, takes off and starts it (ArduPilot: GUIDED -> arm
-> takeoff -> AUTO; PX4 and others: arm -> ``MAV_CMD_MISSION_START``), runs the live
countermeasure scheduler (:class:`mission.scheduler.Scheduler`) until the end action completes,
and returns a :class:`mission.flight.FlightResult`.

Seeds: ``seed`` gives, through :func:`planner.route.seed_streams` (``SeedSequence(seed).spawn(3)``),
the path draw (the same path as ``plan --seed``), the scheduler's per-stage uniforms and (unless
``attacker_seed`` is given) the attacker; the same seeds give the
same path, decisions and costs whatever the timing. With ``seed=None`` a fresh one is drawn and
reported.

Ctrl-C: the countermeasure is switched off (one command, short timeout), the embedded vehicle is
stopped and :class:`FlightInterrupted` (a KeyboardInterrupt carrying the partial result) is raised.
"""

from __future__ import annotations

import os
import secrets
import time
from typing import Any, Callable

import numpy as np

from planner.errors import LinkError, MissionError

from .attacker import Attacker
from .flight import Fanout, FlightEvent, FlightResult, notify
from .flight_attack import attacker_model
from .items import (AUTOPILOT_ARDUPILOT, AUTOPILOT_PX4, Actuator, build_mission,
                    default_actuator, parse_actuator)
from .link_session import (open_vehicle_link, prepare_telemetry, reconnector, shutdown,
                           switch_off_once)
from .physical_attack import PHYSICAL_ATTACKS, GpsGlitch, parse_offset
from .scheduler import Scheduler
from .stage_plan import bake_decisions, draw_uniforms, expected_field_cost

__all__ = ["fly", "attacker_model", "FlightInterrupted", "DEFAULT_SPEEDUP", "parse_actuator", "actuator_spec"]

#: Speed-up of the embedded vehicle when none is given: the paper's network flies in ~10 s.
DEFAULT_SPEEDUP = 10.0
_PERSONALITY_ID = {"ardupilot": AUTOPILOT_ARDUPILOT, "px4": AUTOPILOT_PX4}


class FlightInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`fly`: ``result`` is the record so far, ``message`` one line."""

    def __init__(self, message: str, result: FlightResult | None = None):
        super().__init__(message)
        self.message = message
        self.result = result


def actuator_spec(a: Actuator) -> str:
    """The ``--actuator`` text of ``a`` (inverse of :func:`parse_actuator`)."""
    if a.kind == "servo":
        return f"servo:{a.index}:{a.on:g}:{a.off:g}"
    return f"{a.kind}:{a.index}"


def _flight_timeout(roadmap: Any, edges: Any, speedup: float, altitude: float) -> float:
    """Generous wall-clock bound for an embedded flight (10 m/s cruise, 3 m/s climb)."""
    sim = float(np.sum(np.asarray(roadmap.length)[list(edges)])) / 10.0 + 2.0 * altitude / 3.0 + 60.0
    return 3.0 * sim / speedup + 30.0


def _start_flight(link: Any, mission: Any, event: Callable[[str, str], None]) -> None:
    from .command import arm, mission_start, set_mode, takeoff

    if link.autopilot == AUTOPILOT_ARDUPILOT:
        set_mode(link, "GUIDED")
        arm(link, retry_interval=0.25, prearm_timeout=90.0)  # EKF: ~40 s after boot
        takeoff(link, mission.altitude)
        event("TAKEOFF", f"to {mission.altitude:g} m")
        set_mode(link, "AUTO")
    else:
        arm(link, retry_interval=0.25, prearm_timeout=90.0)
        mission_start(link)
    event("MISSION_START", link.autopilot_name)


def fly(roadmap_or_path: Any, *, connect: str | None = None, seed: int | None = None,
        attacker_seed: int | None = None, speedup: float | None = None,
        rrd: str | os.PathLike | None = None, tlog: str | os.PathLike | None = None,
        observer: Any = None, bake: bool = False, end: str = "land",
        signing_key: str | os.PathLike | bytes | None = None, backend: str = "pymavlink",
        attack_edge: tuple | None = None, attack_policy: str | None = None,
        actuator: str | Actuator | None = None, autopilot: str = "ardupilot", solver: str = "auto",
        route: Any = None, timeout: float | None = None, silence: float = 2.0,
        command_timeout: float = 0.3, command_retries: int = 3, release: bool = True,
        via: Callable[[Any], str] | None = None, vehicle_options: dict | None = None,
        physical_attack: str | None = None, glitch_offset: Any = (30.0, 30.0),
        configure_output: int | None = None) -> FlightResult:
    """Fly one sortie of the secure mixed route with the live countermeasure scheduler.

    Parameters
    ----------
    roadmap_or_path : Roadmap or path of a roadmap file
    connect : MAVLink URL of the vehicle (:func:`mission.link.parse_url`); None starts the
        embedded vehicle (:class:`mission.vehicle.Vehicle`) on a free loopback port
    seed, attacker_seed : see the module docstring
    speedup : the embedded vehicle's sim time / wall time (default :data:`DEFAULT_SPEEDUP`)
    rrd : write a rerun recording of the flight (``replay.flight.record_flight`` if present,
        else the plan with ``replay.recorder.record_plan``)
    tlog : record all MAVLink traffic as a .tlog
    observer : a :class:`mission.flight.FlightObserver` (told as the flight goes)
    bake : bake the decisions into the mission as DO items (y_k*(0) with the same uniforms); no
        live switching, the record is built from the mission and the vehicle's reports
    end : "land" | "rtl" | "loiter" at the goal
    signing_key : MAVLink 2 signing key (file or 32 bytes), also given to the embedded vehicle
    backend : "pymavlink" | "mavsdk" for the upload
    attack_edge, attack_policy : the attacker model (:func:`attacker_model`): a fixed edge
        (u, v) and/or the per-stage policy "equilibrium" | "always" | "never"; default the
        meta-game's equilibrium attacker (Eq. MGZS-sol) playing z_k*, "always" on a fixed edge.
        It plays on the embedded vehicle's attack hook; with ``connect`` it plays on the GCS
        side (detection = countermeasure on while attacked) when any of these or
        ``physical_attack`` is given, else there is no attacker (the vehicle's own reports)
    physical_attack : "gps-glitch": make each attack physical on ArduPilot SITL (off by
        default, :mod:`mission.physical_attack`); glitch_offset : its (north, east) metres
    actuator : the countermeasure (``relay:0``, ``servo:9:1900:1100``, ``actuator:1``);
        default :func:`mission.items.default_actuator` of the autopilot
    autopilot : personality of the embedded vehicle, "ardupilot" | "px4"
    solver : meta-game solver (:func:`planner.route.solve`); route : an already solved route
    timeout : wall seconds for the flight (default: generous for the embedded vehicle, none for
        ``connect``); silence : seconds without telemetry before the link counts as lost
    command_timeout, command_retries, release : scheduler options (:class:`Scheduler`)
    via : tests: callable(vehicle) -> URL to reach the embedded vehicle (e.g. a loss proxy)
    vehicle_options : extra :class:`mission.vehicle.Vehicle` options (boot_seconds, ...)
    configure_output : PX4: map output channel N to the actuator set ("Offboard Actuator Set
        i", ``PWM_MAIN_FUNCN``) for the sortie and restore it at the end, so the vehicle's
        SERVO_OUTPUT_RAW can confirm each switch (:mod:`mission.output_config`)

    Telemetry: after connecting, the streams the scheduler reads are asked for and checked
    (:func:`mission.link_session.prepare_telemetry`: ArduPilot sends none unasked); every
    interval changed is set back to the default at the end, also on errors and Ctrl-C.

    Returns
    -------
    FlightResult

    Raises
    ------
    RoadmapError, MetaGameError
        Bad roadmap or unsolvable meta-game.
    MissionError
        Bad end action, actuator or attack policy.
    LinkError, TransferError, CommandError, VehicleError
        Connection, upload, arming or vehicle start failed.
    FlightInterrupted
        Ctrl-C (the countermeasure was switched off first).

    References
    ----------
    Eq. (MGZS-sol) (path and attack mixes), Eq. (V_k - lvl1) (per-stage policies y_k*(l), z_k*(l),
    stopping state after L detections), Eq. (edge_weight); field accounting of mission.sortie.
    """
    from planner.roadmap import Roadmap, load_roadmap
    from planner.route import seed_streams, solve

    t0 = time.monotonic()
    if backend not in ("pymavlink", "mavsdk"):
        raise MissionError(f"--backend {backend!r}: use pymavlink or mavsdk")
    if backend == "mavsdk" and signing_key is not None:
        raise LinkError("--backend mavsdk cannot sign (MAVSDK's Python API has no MAVLink 2 signing); "
                        "use --backend pymavlink with --signing-key")
    if connect is None and autopilot not in _PERSONALITY_ID:
        raise MissionError(f"autopilot {autopilot!r}: use ardupilot or px4")
    act = parse_actuator(actuator)
    if physical_attack is not None and physical_attack not in PHYSICAL_ATTACKS:
        raise MissionError(f"--physical-attack {physical_attack!r}: use "
                           + " or ".join(PHYSICAL_ATTACKS))
    offset = parse_offset(glitch_offset)
    gcs_attacker = connect is not None and (physical_attack is not None or attack_edge is not None
                                            or attack_policy is not None)
    roadmap = roadmap_or_path if isinstance(roadmap_or_path, Roadmap) else load_roadmap(roadmap_or_path)
    if route is None:
        route = solve(roadmap, solver=solver)
    if seed is None:
        seed = secrets.randbelow(2 ** 31)
    ss_path, ss_def, ss_att = seed_streams(int(seed))
    if attacker_seed is not None:
        ss_att = np.random.SeedSequence(int(attacker_seed))
    model = attacker_model(route, attack_edge, attack_policy, ss_att)
    sample = route.sample(np.random.default_rng(ss_path))
    uniforms = draw_uniforms(roadmap, sample.edges, np.random.default_rng(ss_def))
    baked = bake_decisions(route, sample.edges, uniforms) if bake else None
    key = None
    if signing_key is not None:
        from .link import load_signing_key
        key = load_signing_key(signing_key)

    def build(ap_id: int) -> Any:
        a = act or default_actuator(ap_id)
        return build_mission(roadmap, sample, end=end, actuator=a, bake=baked,
                             home_item=ap_id != AUTOPILOT_PX4, autopilot=ap_id)

    vehicle = fa = link = sched = glitch = tlog_w = streams = out_change = None
    mission = None
    pre_events: list[FlightEvent] = []
    upload_info: dict | None = None

    def teardown() -> None:   # the GPS glitch off first (never left behind), then close all
        if glitch is not None:
            glitch.close()
        now_link = sched.link if sched is not None else link
        if out_change is not None and now_link is not None:
            why = out_change.restore(now_link)
            if why:
                early("OUTPUT_RESTORE_FAILED", why)
        if streams is not None:
            streams.restore(now_link)
        shutdown((sched.link if sched is not None else None, link), vehicle, tlog_w)

    def early(kind: str, text: str = "") -> None:
        if sched is not None:
            sched.event(kind, text)
        else:
            ev = FlightEvent(time.monotonic() - t0, kind, text)
            pre_events.append(ev)
            notify(observer, "on_event", ev)

    try:
        if connect is None:
            from .flight_attack import FlightAttacker
            from .vehicle import Countermeasure, Vehicle

            speedup = float(DEFAULT_SPEEDUP if speedup is None else speedup)
            mission = build(_PERSONALITY_ID[autopilot])
            fa = FlightAttacker(route, mission, model)
            opts = dict(vehicle_options or {})
            vehicle = Vehicle("udpin:127.0.0.1:0", autopilot=autopilot, speedup=speedup,
                              home=mission.home, attack=fa, signing_key=key,
                              countermeasure=Countermeasure(mission.actuator.kind,
                                                            mission.actuator.index), **opts)
            fa.bind(vehicle)
            vehicle.start()
            url = via(vehicle) if via is not None else vehicle.connect_url
            mavsdk_url = vehicle.mavsdk_url if via is None else url
            if timeout is None:
                timeout = _flight_timeout(roadmap, sample.edges, speedup, mission.altitude)
        else:
            url = mavsdk_url = connect
        if backend == "mavsdk":
            from . import transfer_mavsdk

            with transfer_mavsdk.open_mavsdk(mavsdk_url, timeout=10.0) as ml:
                if mission is None:
                    mission = build(ml.autopilot or AUTOPILOT_ARDUPILOT)
                notify(observer, "on_plan", route, sample, mission)
                up = transfer_mavsdk.upload(ml, mission, verify=True)
        if tlog is not None:          # one writer for every (re)opened link: one ordered file
            from .link_io import Tlog

            tlog_w = Tlog(tlog)
        link = open_vehicle_link(url, key, tlog_w, poke=connect is None)
        link.wait_ready(30.0)
        if mission is None:
            mission = build(link.autopilot)
        streams, watch, out_change, notes = prepare_telemetry(link, mission.actuator,
                                                              configure_output=configure_output)
        told = [("STREAMS", ", ".join(f"{s.name} {s.rate_hz:g} Hz ({s.method} {s.ack})"
                                      for s in streams.streams))]
        if out_change is not None:
            told.append(("OUTPUT_CONFIGURED", f"{out_change.name} = {out_change.value:g} (was "
                         f"{out_change.previous:g}; restored at the end)"))
        told += [("STREAM_WARNING", note) for note in notes]
        if backend == "mavsdk":             # the observer has its plan already
            for kind, text in told:
                early(kind, text)
        if physical_attack is not None:  # before the upload: a refusal leaves the vehicle as it was
            glitch = GpsGlitch(lambda: sched.link if sched is not None else link, *offset,
                               latitude=float(mission.home[0]), t0=t0)
            glitch.probe()
            early("PHYSICAL_ATTACK", f"gps-glitch via {glitch.names[0]}/{glitch.names[1][-1]}: "
                  f"{offset[0]:g} m north, {offset[1]:g} m east while attacked")
            observer = Fanout([o for o in (observer, glitch) if o is not None])
        if backend == "pymavlink":
            notify(observer, "on_plan", route, sample, mission)
            for kind, text in told:       # after on_plan: a live recorder logs from its plan on
                early(kind, text)
            from .transfer import upload

            up = upload(link, mission, verify=True)
        upload_info = {"items": up.items, "verified": up.verified, "seconds": up.seconds,
                       "backend": up.backend, "message": up.message}
        early("UPLOADED", up.message)
        reconnect = (reconnector(url, key, tlog_w, streams.specs)
                     if link.url.kind in ("tcp", "serial") else None)
        hook = None
        if gcs_attacker:
            from .flight_attack import FlightAttacker

            fa = FlightAttacker(route, mission, model).bind_reports(
                lambda: {s for s, f in sched.flags.items() if "detected" in f})
            hook = lambda d, on: fa.stage_reports(d.seq, d.vehicle_time, on)  # noqa: E731
        sched = Scheduler(link, route, mission, uniforms=uniforms, live=not bake, bake=baked,
                          observer=observer, t0=t0, stage_hook=hook, command_timeout=command_timeout,
                          command_retries=command_retries, silence=silence, release=release,
                          reconnect=reconnect, clock_rate=speedup if connect is None else 1.0,
                          vehicle_events=(lambda: vehicle.event_log) if vehicle is not None else None,
                          watch=watch)
        sched.events[:0] = pre_events
        _start_flight(link, mission, early)
        out = sched.run(timeout=timeout)
        if out.cm_on:
            sched.switch_off()
    except KeyboardInterrupt:
        ack = "no link"
        if sched is not None:
            ack = sched.switch_off(0.5)
            sched.event("INTERRUPTED", f"Ctrl-C: countermeasure off ({ack})")
        elif link is not None and mission is not None:
            ack = switch_off_once(link, mission.actuator)
        teardown()
        result = _result(roadmap, route, sample, mission, sched, model, fa, vehicle, t0, seed,
                         attacker_seed, bake, end, link, connect, backend, upload_info, pre_events,
                         interrupted=True, glitch=glitch)
        flown = sum(1 for s in result.stages if not s.missed)
        raise FlightInterrupted(f"interrupted: countermeasure off ({ack}), {flown} of "
                                f"{sum(int(roadmap.stages[e]) for e in sample.edges)} stages flown, "
                                f"{'embedded vehicle stopped' if vehicle is not None else 'vehicle left flying'}",
                                result) from None
    except BaseException:
        if sched is not None:  # best effort: never leave the countermeasure on
            try:
                sched.switch_off(0.5)
            except Exception:  # noqa: BLE001 - the original error is the one to report
                pass
        teardown()
        raise
    teardown()
    result = _result(roadmap, route, sample, mission, sched, model, fa, vehicle, t0, seed,
                     attacker_seed, bake, end, link, connect, backend, upload_info, pre_events,
                     glitch=glitch)
    if rrd is not None:
        _record(result, rrd)
    notify(observer, "on_finish", result)
    return result


def _record(result: FlightResult, rrd: Any) -> None:
    try:
        from replay import flight as replay_flight  # the flight recorder, when present
    except ImportError:
        replay_flight = None
    if replay_flight is not None and hasattr(replay_flight, "record_flight"):
        replay_flight.record_flight(result, rrd=rrd)
    else:
        from replay.recorder import record_plan

        record_plan(result.route, rrd=rrd, sample=result.sample)


def _result(roadmap: Any, route: Any, sample: Any, mission: Any, sched: Any, model: Attacker,
            fa: Any, vehicle: Any, t0: float, seed: Any, attacker_seed: Any, bake: bool, end: str,
            link: Any, connect: Any, backend: str, upload_info: Any, pre_events: list,
            interrupted: bool = False, glitch: Any = None) -> FlightResult:
    out = sched.outcome() if sched is not None else None
    stages = out.stages if out is not None else ()
    edge_costs = [0.0] * len(sample.edges)
    for s in stages:
        edge_costs[s.path_index] += float(s.cost)
    marg = model.marginals(roadmap.n_edges)
    positions = np.asarray(out.positions if out is not None else [], dtype=float).reshape(-1, 4)
    events = out.events if out is not None else tuple(pre_events)
    message = out.message if out is not None else ""
    return FlightResult(
        roadmap=roadmap.name, path=tuple(sample.nodes), edges=tuple(sample.edges), stages=stages,
        cost=float(sum(edge_costs)), edge_costs=tuple(edge_costs), expected_cost=float(route.value),
        expected_field_cost=expected_field_cost(route, sample.edges, marg, model.policy),
        detections=int(out.detections) if out is not None else 0,
        seconds=time.monotonic() - t0, missed=out.missed if out is not None else (),
        link_losses=out.link_losses if out is not None else (), events=events,
        positions=positions, completed=bool(out.completed) if out is not None else False,
        interrupted=interrupted, seed=int(seed),
        attacker_seed=None if attacker_seed is None else int(attacker_seed),
        attacker=model.name if fa is not None else "external (the vehicle's own)",
        attack_set=fa.attack_set_nodes() if fa is not None else None, baked=bool(bake), end=end,
        autopilot=link.autopilot_name if link is not None else "",
        actuator=actuator_spec(mission.actuator) if mission is not None else "",
        connect=connect, backend=backend, upload=upload_info,
        message=message if not interrupted else "interrupted", route=route, sample=sample,
        mission=mission, vehicle_log=vehicle.logs() if vehicle is not None else None,
        physical_attack="gps-glitch" if glitch is not None else None,
        physical_changes=tuple(glitch.changes) if glitch is not None else ())
