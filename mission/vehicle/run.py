"""``secure-route sim``: run the embedded simulated vehicle from the command line.

The lead's CLI calls :func:`add_arguments` on its ``sim`` sub-parser and :func:`run_from_args`;
``python -m mission.vehicle.run`` (or ``python -m mission.vehicle.sim``) runs it stand-alone.
These names are also importable from :mod:`mission.vehicle.sim`.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mission.vehicle.sim import Vehicle

from mission.vehicle.address import DEFAULT_LISTEN, LISTEN_HELP
from planner.errors import SecureRouteError, VehicleError

__all__ = ["run_vehicle", "add_arguments", "run_from_args", "main"]


def run_vehicle(listen: str = DEFAULT_LISTEN, *, speedup: float = 1.0,
                signing_key: str | os.PathLike | bytes | None = None,
                log: str | os.PathLike | None = None, announce: bool = True,
                **options: Any) -> Vehicle:
    """Run a :class:`Vehicle` in this thread until Ctrl-C or SIGTERM (``secure-route sim``).

    Parameters
    ----------
    listen, speedup, **options
        As :class:`Vehicle`.
    signing_key : path or bytes, optional
        A key file (:func:`mission.link.connection.load_signing_key`: 32 raw bytes or a passphrase line).
    log : path, optional
        Write the actuator and event logs there (JSON) when it stops.
    announce : bool
        Print one line to stderr with the URL to connect to.

    Returns
    -------
    Vehicle
        The stopped vehicle (its logs are still readable).
    """
    key = None
    if signing_key is not None:
        from mission.link.connection import load_signing_key
        key = load_signing_key(signing_key)
    from mission.vehicle.sim import Vehicle

    v = Vehicle(listen, speedup=speedup, signing_key=key, **options)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda *_: v.stop())
    def ready(vehicle: Vehicle) -> None:
        if announce:
            print(f"sim: {vehicle.personality.name} vehicle on {vehicle.address} "
                  f"x{vehicle.speedup:g}{' (signed)' if key else ''}; connect with "
                  f"{vehicle.connect_url}", file=sys.stderr, flush=True)
    try:
        v.run(ready)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if log is not None:
            v.dump_logs(log)
    return v


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``secure-route sim`` options to ``parser``."""
    parser.add_argument("--listen", default=DEFAULT_LISTEN, help=f"where to listen ({LISTEN_HELP}); "
                        f"default {DEFAULT_LISTEN}")
    parser.add_argument("--speedup", type=float, default=1.0, help="sim time / wall time (default 1)")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="MAVLink 2 signing key file (32 raw bytes or a passphrase line)")
    parser.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")  # PERSONALITIES
    parser.add_argument("--home", default=None, metavar="LAT,LON,ALT", help="home (alt AMSL, m)")
    parser.add_argument("--capacity", type=int, default=None, help="mission items held")
    parser.add_argument("--boot-seconds", type=float, default=0.5, help="wall seconds of "
                        "MAV_STATE_BOOT (default 0.5)")
    parser.add_argument("--prearm-seconds", type=float, default=None, help="simulated seconds "
                        "until arming is accepted (default the real one: ArduPilot 41.6, PX4 5)")
    parser.add_argument("--streams", action=argparse.BooleanOptionalAction, default=None,
                        help="send telemetry unasked (default: PX4 yes, ArduPilot no, as the "
                        "real ones: a GCS asks with SET_MESSAGE_INTERVAL)")
    parser.add_argument("--reboot-seconds", type=float, default=None, help="wall seconds the "
                        "vehicle is quiet after MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (ArduPilot; "
                        "default 3 s of simulated time, at least 0.25 s)")
    parser.add_argument("--cruise-speed", type=float, default=10.0, help="m/s (sim time)")
    parser.add_argument("--climb-speed", type=float, default=3.0, help="m/s (sim time)")
    parser.add_argument("--log", default=None, metavar="FILE", help="write actuator/event logs (JSON)")
    return parser


def run_from_args(args: argparse.Namespace) -> int:
    """Run ``secure-route sim`` from parsed :func:`add_arguments` options; returns exit code 0."""
    home = None
    if args.home:
        try:
            home = tuple(float(x) for x in args.home.split(","))
        except ValueError:
            home = ()
        if len(home) != 3:
            raise VehicleError(f"--home {args.home!r}: expected LAT,LON,ALT")
    run_vehicle(args.listen, speedup=args.speedup, signing_key=args.signing_key, log=args.log,
                autopilot=args.autopilot, home=home, capacity=args.capacity,
                boot_seconds=args.boot_seconds, prearm_seconds=args.prearm_seconds,
                streams_by_default=getattr(args, "streams", None),
                cruise_speed=args.cruise_speed, climb_speed=args.climb_speed,
                reboot_seconds=getattr(args, "reboot_seconds", None))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m mission.vehicle.run [options]``: run the simulated vehicle; returns the exit
    code (0, or the error's ``exit_code`` after one line on stderr)."""
    parser = add_arguments(argparse.ArgumentParser(prog="secure-route sim",
                                                   description="Run the simulated MAVLink vehicle."))
    args = parser.parse_args(argv)
    try:
        return run_from_args(args)
    except SecureRouteError as exc:  # bad URL, option or key file: one line
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())
