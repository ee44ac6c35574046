"""``secure-route upload | download | export | sim``: the flight-stack link on the command line.

``upload`` plans the roadmap, draws the path (``--seed``: the same path as ``plan --seed`` and
``fly --seed``), builds the stage-by-stage mission for the vehicle's autopilot (ArduPilot: home as
item 0; PX4: no home item), uploads it with the MAVLink mission protocol and verifies it by
download. With no ``--connect`` it starts the embedded vehicle on a free loopback port for the
upload (a dry run of the whole link). A roadmap with a ``world`` also gets its geofence and rally
points (mission types 1 and 2, verified by download; ``--no-fence`` skips them).
"""

from __future__ import annotations

import argparse
import json
import secrets
import time
from pathlib import Path

from planner import SOLVERS
from planner.errors import MissionError

END_ACTIONS = ("land", "rtl", "loiter")


def _common_mission_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("roadmap", metavar="ROADMAP", help="roadmap file (JSON, see missions/)")
    p.add_argument("--seed", type=int, default=None,
                   help="sortie seed: draws the path (and --bake decisions); default random")
    p.add_argument("--solver", default="auto",
                   choices=SOLVERS)
    p.add_argument("--end", choices=END_ACTIONS, default="land", help="end action at the goal")
    p.add_argument("--bake", action="store_true",
                   help="write the per-stage defend decisions drawn from y_k* as DO items")
    p.add_argument("--actuator", default=None, metavar="SPEC",
                   help="countermeasure: relay:N | servo:CH:ON_PWM:OFF_PWM | actuator:N "
                   "(default: relay:0 on ArduPilot, actuator:1 on PX4)")


def register(sub: argparse._SubParsersAction) -> None:
    up = sub.add_parser("upload", help="upload a sampled secure route as a MAVLink mission",
                        description=__doc__.split("\n\n")[1].replace("\n", " "))
    _common_mission_args(up)
    up.add_argument("--connect", default=None, metavar="URL",
                    help="vehicle URL (udpin:127.0.0.1:14550, tcp:127.0.0.1:5760, udp://:14540, "
                    "serial:///dev/ttyACM0:57600); default: start the embedded vehicle")
    up.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    up.add_argument("--signing-key", default=None, metavar="FILE", help="MAVLink 2 signing key")
    up.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                    help="personality of the embedded vehicle (no --connect)")
    up.add_argument("--timeout", type=float, default=1.5, help="mission protocol timeout (s)")
    up.add_argument("--item-timeout", type=float, default=0.25, help="per-item timeout (s)")
    up.add_argument("--retries", type=int, default=5, help="re-sends before giving up")
    up.add_argument("--json", action="store_true", help="print one JSON object")
    up.add_argument("--no-fence", action="store_true",
                    help="do not upload the roadmap world's geofence and rally points")
    up.set_defaults(handler=run_upload)

    down = sub.add_parser("download", help="read the vehicle's mission",
                          description="Download the mission stored on the vehicle; write it as "
                          "a QGroundControl .plan (-o X.plan) or QGC WPL 110 file (-o X.waypoints).")
    down.add_argument("--connect", required=True, metavar="URL", help="vehicle URL")
    down.add_argument("-o", "--output", default=None, metavar="FILE",
                      help="write .plan (JSON) or .waypoints/.wpl/.txt (QGC WPL 110)")
    down.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    down.add_argument("--signing-key", default=None, metavar="FILE")
    down.add_argument("--json", action="store_true")
    down.set_defaults(handler=run_download)

    ex = sub.add_parser("export", help="write a sampled secure route as a .plan or WPL file",
                        description="Write the mission of a sampled path as a QGroundControl "
                        ".plan or a QGC WPL 110 waypoint file (QGroundControl, Mission Planner).")
    _common_mission_args(ex)
    ex.add_argument("--format", choices=("plan", "wpl"), default=None,
                    help="file format (default: from the -o extension)")
    ex.add_argument("-o", "--output", required=True, metavar="FILE")
    ex.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                    help="item layout: ArduPilot (home as item 0) or PX4")
    ex.add_argument("--json", action="store_true")
    ex.set_defaults(handler=run_export)

    from mission.vehicle.run import add_arguments, run_from_args

    sim = sub.add_parser("sim", help="run the embedded simulated vehicle",
                         description="A simulated multicopter speaking MAVLink on a loopback "
                         "port (mission protocol, commands, telemetry), for tests and demos.")
    add_arguments(sim)
    sim.set_defaults(handler=run_from_args)


def _plan_sample(args):
    """Roadmap -> secure route -> sampled path (and baked decisions) for a sortie seed."""
    import numpy as np

    from planner.roadmap import load_roadmap
    from planner.route import seed_streams, solve

    from mission.flight.stage_plan import bake_decisions, draw_uniforms

    roadmap = load_roadmap(args.roadmap)
    route = solve(roadmap, solver=args.solver)
    seed = args.seed if args.seed is not None else secrets.randbelow(2 ** 31)
    ss_path, ss_def, _ = seed_streams(seed)
    sample = route.sample(ss_path)
    baked = None
    if args.bake:
        uniforms = draw_uniforms(roadmap, sample.edges, np.random.default_rng(ss_def))
        baked = bake_decisions(route, sample.edges, uniforms)
    return roadmap, route, sample, baked, seed


def _mission_for(args, roadmap, sample, baked, autopilot: int):
    from mission.link.items import AUTOPILOT_PX4, build_mission, default_actuator, parse_actuator

    act = parse_actuator(args.actuator) or default_actuator(autopilot)
    return build_mission(roadmap, sample, end=args.end, actuator=act, bake=baked,
                         home_item=autopilot != AUTOPILOT_PX4, autopilot=autopilot)


def _autopilot_name(code: int) -> str:
    return {3: "ardupilot", 12: "px4"}.get(int(code), f"generic({int(code)})")


def run_upload(args) -> int:
    from mission.link.items import AUTOPILOT_ARDUPILOT, AUTOPILOT_PX4

    t0 = time.monotonic()
    roadmap, route, sample, baked, seed = _plan_sample(args)
    vehicle = None
    key = None
    if args.signing_key is not None:
        from mission.link.connection import load_signing_key

        key = load_signing_key(args.signing_key)
    try:
        url = args.connect
        if url is None:
            from mission.vehicle.sim import Vehicle

            ap = AUTOPILOT_PX4 if args.autopilot == "px4" else AUTOPILOT_ARDUPILOT
            home = _mission_for(args, roadmap, sample, baked, ap).home
            from mission.link.fence_params import embedded_world_params

            vehicle = Vehicle("udpin:127.0.0.1:0", autopilot=args.autopilot, home=home,
                              signing_key=key, boot_seconds=0.0,
                              params=embedded_world_params(roadmap, args.autopilot)).start()
            url = vehicle.mavsdk_url if args.backend == "mavsdk" else vehicle.connect_url
        if args.backend == "mavsdk":
            res, autopilot, fence = _upload_mavsdk(args, url, key, roadmap, sample, baked)
        else:
            res, autopilot, fence = _upload_pymavlink(args, url, key, vehicle is not None, roadmap,
                                                      sample, baked)
    finally:
        if vehicle is not None:
            vehicle.stop()
    out = {"path": list(sample.nodes), "items": int(res.items), "verified": bool(res.verified),
           "seconds": time.monotonic() - t0, "autopilot": _autopilot_name(autopilot),
           "seed": seed, "backend": res.backend, "transfer_seconds": float(res.seconds),
           "retries": int(res.retries), "message": res.message, "baked": bool(baked),
           "connect": args.connect or "embedded vehicle", "value": route.value}
    if fence is not None:
        out.update(fence_items=fence.fence_items, rally_items=fence.rally_items)
    if args.json:
        print(json.dumps(_plain(out)))
    else:
        print(f"path (seed {seed}): {' -> '.join(map(str, sample.nodes))}  "
              f"(P = {sample.probability:.4f}, W_NE = {route.value:.6g})")
        print(f"uploaded {res.items} items to {out['connect']} ({out['autopilot']}, "
              f"{res.backend}) in {res.seconds:.3f} s: "
              f"{'verified' if res.verified else 'NOT verified'}; {res.message}")
        if fence is not None:
            print(f"then {fence.message}")
    return 0 if res.verified else 1



def _upload_mavsdk(args, url: str, key, roadmap, sample, baked):
    """Build the mission for the vehicle at ``url`` and upload it with MAVSDK: (result, autopilot)."""
    from mission.link.items import AUTOPILOT_ARDUPILOT
    import mission.link.mission_transfer_mavsdk as transfer_mavsdk

    if key is not None:
        raise MissionError("--backend mavsdk cannot sign (MAVSDK's Python API has no "
                           "MAVLink 2 signing); use --backend pymavlink")
    with transfer_mavsdk.open_mavsdk(url, timeout=10.0) as ml:
        mission = _mission_for(args, roadmap, sample, baked,
                               ml.autopilot or AUTOPILOT_ARDUPILOT)
        res = transfer_mavsdk.upload(ml, mission, verify=True)
        autopilot = ml.autopilot
        fence = _upload_fence(args, ml, roadmap, mission, res, uploader=transfer_mavsdk.upload)
    return res, autopilot, fence


def _upload_pymavlink(args, url: str, key, poke: bool, roadmap, sample, baked):
    """Build the mission for the vehicle at ``url`` and upload it with pymavlink: (result,
    autopilot)."""
    from mission.flight.session import open_vehicle_link as _open
    from mission.link.mission_transfer import upload

    link = _open(url, key, None, poke=poke)
    try:
        link.wait_ready(30.0)
        mission = _mission_for(args, roadmap, sample, baked, link.autopilot)
        res = upload(link, mission, timeout=args.timeout, item_timeout=args.item_timeout,
                     retries=args.retries, verify=True,
                     progress=None if not args.json else False)
        autopilot = link.autopilot
        fence = _upload_fence(args, link, roadmap, mission, res)
    finally:
        link.close()
    return res, autopilot, fence


def _upload_fence(args, link, roadmap, mission, res, uploader=None):
    """The roadmap world's geofence and rally points after the mission (:func:`mission.link.fence.
    upload_world`); None without a world or with ``--no-fence``. A failure names the mission as
    uploaded (it stays on the vehicle)."""
    from planner.errors import TransferError
    from mission.link.fence import upload_world

    if getattr(roadmap, "world", None) is None or args.no_fence:
        return None
    kw = {} if uploader is not None else dict(timeout=args.timeout, item_timeout=args.item_timeout,
                                             retries=args.retries)
    try:
        return upload_world(link, roadmap.world, start=mission.home[:2], altitude=float(roadmap.altitude),
                            uploader=uploader, mission=mission, **kw)
    except TransferError as exc:
        raise TransferError(f"mission uploaded ({res.items} items, verified; it stays on the vehicle), "
                            f"but {exc}", result=exc.result, mission_type=exc.mission_type) from None

def _write_items(items, path: Path, fmt: str | None, *, home_item: bool | None = None) -> str:
    from mission.link.files import write_plan, write_wpl

    fmt = fmt or ("plan" if path.suffix.lower() == ".plan" else "wpl")
    if fmt == "plan":
        write_plan(items, path, home_item=home_item)
    else:
        write_wpl(items, path, home_item=home_item)
    return fmt


def run_download(args) -> int:
    t0 = time.monotonic()
    if args.backend == "mavsdk":
        import mission.link.mission_transfer_mavsdk as transfer_mavsdk

        items = transfer_mavsdk.download(args.connect)
        autopilot = 0
    else:
        from mission.link.connection import load_signing_key, open_link
        from mission.link.mission_transfer import download

        key = load_signing_key(args.signing_key) if args.signing_key else None
        link = open_link(args.connect, signing_key=key)
        try:
            items = download(link, progress=None if not args.json else False)
            autopilot = link.autopilot
        finally:
            link.close()
    fmt = None
    if args.output:
        fmt = _write_items(items, Path(args.output), None,
                           home_item=True if autopilot == 3 else None)
    if args.json:
        print(json.dumps(_plain({"items": [_item_dict(i) for i in items], "count": len(items),
                                 "autopilot": _autopilot_name(autopilot),
                                 "output": args.output, "format": fmt,
                                 "seconds": time.monotonic() - t0})))
        return 0
    print(f"{len(items)} items on the vehicle ({_autopilot_name(autopilot)})")
    for it in items:
        print(f"  {it.seq:>4} cmd {it.command:>4} frame {it.frame:>2}  "
              f"{it.x / 1e7:>12.7f} {it.y / 1e7:>12.7f} {it.z:>8.2f}  "
              f"p=({it.param1:g}, {it.param2:g}, {it.param3:g}, {it.param4:g})")
    if args.output:
        print(f"written to {args.output} ({fmt})")
    return 0


def run_export(args) -> int:
    from mission.link.items import AUTOPILOT_ARDUPILOT, AUTOPILOT_PX4

    roadmap, route, sample, baked, seed = _plan_sample(args)
    ap = AUTOPILOT_PX4 if args.autopilot == "px4" else AUTOPILOT_ARDUPILOT
    mission = _mission_for(args, roadmap, sample, baked, ap)
    fmt = _write_items(mission, Path(args.output), args.format)
    out = {"path": list(sample.nodes), "items": len(mission.items), "format": fmt,
           "output": args.output, "seed": seed}
    if args.json:
        print(json.dumps(_plain(out)))
    else:
        print(f"path (seed {seed}): {' -> '.join(map(str, sample.nodes))}; "
              f"{len(mission.items)} items written to {args.output} ({fmt})")
    return 0


def _item_dict(it) -> dict:
    return {"seq": it.seq, "frame": it.frame, "command": it.command, "current": it.current,
            "autocontinue": it.autocontinue, "params": [it.param1, it.param2, it.param3, it.param4],
            "x": it.x, "y": it.y, "z": it.z}


def _plain(obj):
    """JSON-safe: numpy scalars to Python, NaN to None."""
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj

