"""``secure-route replay``: open, summarise or screenshot a recording; turn a tlog into one.

``replay FILE.rrd`` opens the recording in the rerun viewer (started by us on 127.0.0.1 only;
the command returns when the viewer is closed, Ctrl-C ends the viewer), ``--summary`` prints what
it holds (headless), ``--screenshot out.png [--time stage=3]`` renders a PNG.
``replay FLIGHT.tlog [--roadmap ROADMAP] -o FILE.rrd`` rebuilds the flight stage by stage from a
MAVLink telemetry log (:func:`replay.tlog.tlog_to_flight`) and records it like ``fly --rrd``;
``--summary`` / ``--screenshot`` / ``--spawn`` then apply to that recording. Whether FILE is a
recording or a telemetry log is read from its first bytes (a name ending in ``.rrd`` is always
read as a recording, so an empty or damaged one is reported as such).

Exit codes (mission/cli.py): 0 done; 2 unreadable, truncated or corrupt file, bad options;
130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from typing import Any

__all__ = ["register", "run_replay", "parse_time"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="open, summarise or screenshot a recording; tlog to .rrd",
                       description="Open a rerun recording (.rrd) in the viewer (loopback only), "
                       "print its summary or render a screenshot; or rebuild a flight from a "
                       "MAVLink telemetry log (.tlog) stage by stage and record it.")
    p.add_argument("file", metavar="FILE", help="a rerun recording (.rrd) or a telemetry log "
                   "(.tlog, as written by fly --tlog, QGroundControl or MAVProxy)")
    p.add_argument("-o", "--output", metavar="OUT.rrd", default=None,
                   help="tlog: write the recording of the flight here")
    p.add_argument("--roadmap", metavar="ROADMAP", default=None,
                   help="tlog: the roadmap the mission was planned on (names edges and stages)")
    p.add_argument("--mission", metavar="FILE", default=None,
                   help="tlog: the mission flown (.plan / QGC WPL) if the log has no upload")
    p.add_argument("--actuator", metavar="SPEC", default=None,
                   help="tlog: the countermeasure (relay:N | servo:CH:ON:OFF | actuator:N); "
                   "default: read from the commands")
    p.add_argument("--silence", type=float, default=2.0,
                   help="tlog: seconds without telemetry that count as a link loss (default 2)")
    p.add_argument("--lenient", action="store_true",
                   help="read what parses of a truncated or damaged file")
    p.add_argument("--summary", action="store_true", help="print what the recording holds")
    p.add_argument("--screenshot", metavar="PNG", default=None, help="render a PNG (headless)")
    p.add_argument("--time", metavar="TIMELINE=VALUE", default=None, type=parse_time,
                   help="screenshot at this time, e.g. stage=3 or flight_time=12.5")
    p.add_argument("--size", metavar="WxH", default="1600x1000", help="screenshot size")
    p.add_argument("--spawn", action="store_true", help="tlog: open the viewer on the recording")
    p.add_argument("--headless", action="store_true",
                   help="run the viewer headless (software Vulkan; tests, remote machines)")
    p.add_argument("--port", type=int, default=None, help="viewer port on 127.0.0.1")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run_replay, _parser=p)


def parse_time(text: str) -> tuple[str, float]:
    """``stage=3`` -> ("stage", 3.0)."""
    name, sep, value = str(text).partition("=")
    try:
        if not sep or not name.strip():
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected TIMELINE=VALUE (e.g. stage=3), got {text!r}")


def _size(parser: argparse.ArgumentParser, text: str) -> tuple[int, int]:
    w, sep, h = str(text).lower().partition("x")
    try:
        return int(w), int(h)
    except ValueError:
        parser.error(f"--size: expected WIDTHxHEIGHT, got {text!r}")
    raise AssertionError  # pragma: no cover


def _out(args: argparse.Namespace, text: str, obj: dict) -> None:
    if args.json:
        print(json.dumps(obj))
    else:
        print(text, flush=True)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run_replay(args: argparse.Namespace) -> int:
    """The ``replay`` command (module docstring); SIGTERM is handled like Ctrl-C, so a viewer we
    started is always ended with us."""
    old = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return _run(args)
    finally:
        signal.signal(signal.SIGTERM, old)


def _run(args: argparse.Namespace) -> int:
    import os

    from replay.errors import ReplayError
    from replay.tlog import is_rrd

    parser = args._parser
    if not os.path.exists(args.file):
        raise ReplayError(f"{args.file}: no such file")
    size = _size(parser, args.size)
    rrd = args.file
    viewer = None
    results: dict[str, Any] = {"file": args.file}
    try:                                   # a viewer we started never outlives us
        if not is_rrd(args.file) and not args.file.lower().endswith(".rrd"):
            _check_tlog_options(parser, args)
            viewer = _tlog(args, results)
            rrd = args.output
        else:
            _check_rrd_options(parser, args)
            from replay.summary import summarize_rrd

            summarize_rrd(rrd, strict=not args.lenient)  # one-line error if cut short or corrupt
        if rrd is not None and args.summary:
            _summary(args, rrd, results)
        if rrd is not None and args.screenshot:
            _screenshot(args, rrd, size, results)
        if viewer is None and is_rrd(args.file) and not (args.summary or args.screenshot):
            from replay.viewer import spawn_viewer

            viewer = spawn_viewer(headless=args.headless, port=args.port,
                                  extra_args=[args.file])
        if args.json:
            if viewer is not None:
                results["viewer"] = {"pid": viewer.pid, "url": viewer.url}
            print(json.dumps(results), flush=True)
        if viewer is not None:
            return _wait(viewer, rrd or "the recording", quiet=args.json)
        return 0
    finally:
        if viewer is not None:
            viewer.stop()



def _check_tlog_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse (``parser.error``) options a telemetry log cannot take without ``--spawn``."""
    for opt, val in (("--headless", args.headless), ("--port", args.port)):
        if val and not args.spawn:
            parser.error(f"{opt} with a telemetry log needs --spawn")
    if args.output is None and not args.spawn:
        parser.error("a telemetry log needs -o OUT.rrd (or --spawn) to record the flight")


def _check_rrd_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse (``parser.error``) the telemetry-log options given with a recording."""
    for opt, val in (("-o", args.output), ("--roadmap", args.roadmap),
                     ("--mission", args.mission), ("--actuator", args.actuator)):
        if val is not None:
            parser.error(f"{opt} applies to a telemetry log, not to a recording")


def _summary(args: argparse.Namespace, rrd: str, results: dict) -> None:
    """``--summary``: summarize the recording into ``results`` (and print it unless ``--json``)."""
    from replay.summary import format_summary, summarize_rrd

    s = summarize_rrd(rrd, strict=not args.lenient)
    results["summary"] = _summary_dict(s)
    if not args.json:
        print(format_summary(s), flush=True)


def _screenshot(args: argparse.Namespace, rrd: str, size: tuple[int, int], results: dict) -> None:
    """``--screenshot``: render the recording to a PNG, noted in ``results`` (printed unless
    ``--json``)."""
    from replay.screenshot import screenshot

    shot = screenshot(rrd, args.screenshot, size=size, time=args.time)
    results["screenshot"] = {"path": shot.path, "width": shot.width,
                             "height": shot.height}
    if not args.json:
        print(f"replay: screenshot {shot.path} ({shot.width}x{shot.height}, "
              f"{shot.seconds:.1f} s)", flush=True)

def _summary_dict(s: Any) -> dict:
    """``--summary --json``: entities (path, rows, timelines), time ranges, completeness."""
    return {"entities": [{"path": e.path, "rows": e.rows, "timelines": list(e.timelines)}
                         for e in s.entities],
            "timelines": [{"timeline": t.timeline, "kind": t.kind, "min": t.min, "max": t.max}
                          for t in s.timelines],
            "rows": s.rows, "complete": s.complete}


def _tlog(args: argparse.Namespace, results: dict) -> Any:
    from replay.tlog import convert_tlog

    viewer = None
    if args.spawn:
        from replay.viewer import spawn_viewer

        viewer = spawn_viewer(headless=args.headless, port=args.port)
    try:
        conv = convert_tlog(args.file, args.output, args.roadmap, viewer=viewer,
                            mission=args.mission, actuator=args.actuator, silence=args.silence,
                            strict=not args.lenient)
    except BaseException:
        if viewer is not None:
            viewer.stop()
        raise
    flight, rec = conv.flight, conv.recording
    stages = flight.stages
    attacks = sum(d.attack for d in stages)
    switches = sum((d.command is not None and not d.command.startswith("mission item"))
                   + (d.release is not None) for d in stages)
    text = (f"replay: {args.file} -> {args.output or viewer.url}: '{flight.roadmap}', path "
            f"{' -> '.join(map(str, flight.path))}, {len(stages)} stages ({len(flight.missed)} "
            f"missed), {switches} countermeasure command(s), {attacks} attack(s), "
            f"{flight.detections} detection(s), "
            + (f"cost {flight.cost:g} (W_NE {flight.expected_cost:.6g})" if flight.route is not None
               else "no costs (no --roadmap)")
            + f"; {'completed' if flight.completed else 'not completed'}: {flight.message}")
    results["flight"] = flight.to_dict(events=False)
    results["rrd"] = rec.rrd
    if not args.json:
        print(text, flush=True)
    return viewer


def _wait(viewer: Any, what: str, *, quiet: bool) -> int:
    """Keep the viewer until it is closed (0) or we are stopped (Ctrl-C, SIGTERM: 130); the
    caller ends the viewer (its own PID only)."""
    try:
        if not quiet:
            print(f"replay: viewer pid {viewer.pid} on {viewer.url} showing {what}; Ctrl-C to "
                  "stop", flush=True)
        while viewer.alive():
            time.sleep(0.2)
        return 0
    except KeyboardInterrupt:
        print("replay: stopping the viewer", file=sys.stderr, flush=True)
        return 130
