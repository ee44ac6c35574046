"""``secure-route``: the command-line front end.

Each command family lives in its own module (``mission/cmd_*.py``) exposing ``register(sub)``;
this module builds the parser, dispatches, and turns every :class:`SecureRouteError` into one line
on stderr (or a JSON object with ``--json``) and a documented exit code:

====  =====================================================
0     success
1     operation failed (vehicle refused, transfer/link error)
2     bad input (roadmap file, option values)
3     the meta-game could not be solved as asked
130   interrupted (Ctrl-C)
====  =====================================================
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Sequence

from planner.errors import SecureRouteError

COMMAND_MODULES = ("mission.cli.plan", "mission.cli.link", "mission.cli.fly", "mission.cli.batch",
                   "mission.cli.replay", "mission.cli.roadmap", "mission.cli.calibrate")


#: command -> the module that registers it: a command builds only its own module's parser, so
#: ``plan`` never imports pymavlink, the vehicle or rerun (``--help`` and unknown commands: all)
COMMANDS = {"plan": "mission.cli.plan", "edge-game": "mission.cli.plan",
            "upload": "mission.cli.link", "download": "mission.cli.link",
            "export": "mission.cli.link", "sim": "mission.cli.link", "fly": "mission.cli.fly",
            "simulate": "mission.cli.fly", "batch": "mission.cli.batch", "plot": "mission.cli.batch",
            "replay": "mission.cli.replay", "roadmap": "mission.cli.roadmap",
            "calibrate": "mission.cli.calibrate"}


def _command_of(argv: Sequence[str]) -> str | None:
    """The command word of ``argv`` (the first argument not starting with '-')."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``secure-route`` parser; with a known ``command``, only its module is imported."""
    parser = argparse.ArgumentParser(
        prog="secure-route",
        description="Secure route planning with edge-games and stopping states, flown over MAVLink.")
    parser.add_argument("--version", action="version", version="secure-route 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    import importlib

    modules = (COMMANDS[command],) if command in COMMANDS else COMMAND_MODULES
    for name in modules:
        importlib.import_module(name).register(sub)
    return parser


def error_line(exc: BaseException) -> str:
    """The single line a user sees for ``exc``."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    want_json = bool(getattr(args, "json", False))
    try:
        rc = args.handler(args)
        return int(rc or 0)
    except SecureRouteError as exc:
        return _fail(error_line(exc), exc.exit_code, want_json)
    except KeyboardInterrupt:
        return _fail("interrupted", 130, want_json)
    except BrokenPipeError:
        return 0
    except Exception as exc:  # never a traceback for users; SECURE_ROUTE_DEBUG=1 shows it
        if os.environ.get("SECURE_ROUTE_DEBUG"):
            raise
        return _fail(f"internal error: {type(exc).__name__}: {error_line(exc)} "
                     "(set SECURE_ROUTE_DEBUG=1 for a traceback)", 1, want_json)


def _fail(message: str, code: int, want_json: bool) -> int:
    if want_json:
        print(json.dumps({"error": message, "exit_code": code}))
    print(f"secure-route: error: {message}", file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
