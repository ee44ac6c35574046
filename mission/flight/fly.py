"""One sortie flown over MAVLink: plan -> sample -> mission -> vehicle -> upload -> start ->
scheduler -> summary (``secure-route fly``).

:func:`fly` solves the roadmap's secure mixed route (Eq. MGZS-sol), draws the path to fly from the
defender's mix (``SecureRoute.sample``), builds the stage-by-stage mission
(:func:`mission.link.items.build_mission`), starts the embedded vehicle when no ``connect`` URL is
given (with an in-flight attacker, :class:`mission.flight.live_attacker.FlightAttacker`, on its attack
hook), uploads and verifies the mission, arms, takes off and starts it (ArduPilot: GUIDED -> arm
-> takeoff -> AUTO; PX4 and others: arm -> ``MAV_CMD_MISSION_START``), runs the live
countermeasure scheduler (:class:`mission.flight.scheduler.Scheduler`) until the end action completes,
and returns a :class:`mission.flight.records.FlightResult`.

Seeds: ``seed`` gives, through :func:`planner.route.seed_streams` (``SeedSequence(seed).spawn(3)``),
the path draw (the same path as ``plan --seed``), the scheduler's per-stage uniforms and (unless
``attacker_seed`` is given) the attacker; the same seeds give the
same path, decisions and costs whatever the timing. With ``seed=None`` a fresh one is drawn and
reported.

Ctrl-C: the countermeasure is switched off (one command, short timeout), the embedded vehicle is
stopped and :class:`FlightInterrupted` (a KeyboardInterrupt carrying the partial result) is raised.
"""

from __future__ import annotations

from typing import Any

from mission.flight.records import FlightResult
from mission.flight.live_attacker import attacker_model
from mission.flight.options import FlightOptions
from mission.flight.steps import DEFAULT_SPEEDUP, FlightInterrupted, Sortie, actuator_spec
from mission.link.items import parse_actuator

__all__ = ["fly", "Sortie", "FlightOptions", "attacker_model", "FlightInterrupted", "DEFAULT_SPEEDUP",
           "parse_actuator", "actuator_spec"]


def fly(roadmap_or_path: Any, options: FlightOptions | None = None, **kwargs: Any) -> FlightResult:
    """Fly one sortie of the secure mixed route with the live countermeasure scheduler.

    Parameters
    ----------
    roadmap_or_path : Roadmap or path of a roadmap file
    options : :class:`mission.flight.options.FlightOptions` (grouped: link, attack, recording,
        timing, embedded); the flat keywords of :data:`mission.flight.options.KEYWORDS` (``seed``,
        ``connect``, ``speedup``, ``rrd``, ``tlog``, ``attack_edge``, ``physical_attack``, ...)
        are applied on top, so ``fly(roadmap, seed=7, connect=URL)`` works as before
    connect : MAVLink URL of the vehicle (:func:`mission.link.connection.parse_url`); None starts the
        embedded vehicle (:class:`mission.vehicle.sim.Vehicle`) on a free loopback port
    seed, attacker_seed : see the module docstring; speedup : the embedded vehicle's sim time /
        wall time (default :data:`DEFAULT_SPEEDUP`)
    rrd : write a rerun recording of the flight with ``recorder(result, rrd)``
        (:func:`mission.flight.fly` passes replay's flight recorder); tlog : all MAVLink traffic
    observer : a :class:`mission.flight.records.FlightObserver` (told as the flight goes)
    bake : bake the decisions into the mission as DO items (y_k*(0) with the same uniforms)
    end : "land" | "rtl" | "loiter" at the goal; actuator : the countermeasure (``relay:0``,
        ``servo:9:1900:1100``, ``actuator:1``; default of the autopilot)
    attack_edge, attack_policy, physical_attack, glitch_offset : the attacker model: a fixed edge
        and/or the per-stage policy; it plays on the embedded vehicle's attack hook, with
        ``connect`` on the GCS side (detection = countermeasure on while attacked) when any of
        these is given; "gps-glitch" makes each attack physical on ArduPilot SITL
    configure_output : PX4: map output channel N to the actuator set for the sortie (restored
        at the end), so the vehicle's SERVO_OUTPUT_RAW confirms each switch

    Telemetry: after connecting, the streams the scheduler reads are asked for and checked
    (:func:`mission.flight.session.prepare_telemetry`: ArduPilot sends none unasked); every
    interval changed is set back at the end to what it was before (read first with
    MAV_CMD_GET_MESSAGE_INTERVAL, so a ground station sharing the channel keeps its rates; the
    default only where nothing could be read), also on errors and Ctrl-C.
    The steps are the methods of :class:`Sortie`: plan -> open_link -> prepare -> upload ->
    start -> schedule -> close -> result.

    Returns
    -------
    FlightResult

    Raises
    ------
    RoadmapError, MetaGameError
        Bad roadmap or unsolvable meta-game.
    MissionError
        Bad end action, actuator, attack policy or option.
    LinkError, TransferError, CommandError, VehicleError
        Connection, streams, upload, arming or vehicle start failed.
    FlightInterrupted
        Ctrl-C (the countermeasure was switched off first).

    References
    ----------
    Eq. (MGZS-sol) (path and attack mixes), Eq. (V_k - lvl1) (per-stage policies y_k*(l), z_k*(l),
    stopping state after L detections), Eq. (edge_weight); field accounting of mission.flight.simulate.
    """
    return Sortie(roadmap_or_path, FlightOptions.from_kwargs(options, **kwargs)).run()
