"""``secure-route calibrate``: the stage-cost matrix S measured in flight (:mod:`mission.flight.calibrate`).

``secure-route calibrate ROADMAP_OR_LEG --countermeasure C --attack A --runs N [--connect URL]
[--weights time_s=1,energy=0.01,...] [--speedup X] [--seed S] -o costs.json [--json]`` flies a
test leg (ROADMAP_OR_LEG a length in metres, or ``--leg LENGTH_M``) or one stage of each edge of
a roadmap file in the four stage conditions, ``--runs`` sorties each, fits S with its
confidence interval and writes ``costs.json`` (:meth:`planner.calibrate.Calibration.to_dict`;
``plan --stage-cost-from costs.json`` uses it). The file is written atomically (a temporary file
renamed over it) and only when everything succeeded.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any

from planner.errors import MissionError

__all__ = ["register", "run_calibrate", "parse_weights", "render_calibration"]


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("calibrate", help="measure the stage-cost matrix S in flight",
                       description="Fly a test leg (or one stage of each roadmap edge) in the four "
                       "stage conditions (defend/no-defend x attack/no-attack), RUNS sorties each, "
                       "on the embedded vehicle or --connect URL, and fit S with its confidence "
                       "interval under the cost model (planner.calibrate); writes costs.json.")
    c.add_argument("target", metavar="ROADMAP_OR_LEG", nargs="?", default=None,
                   help="a roadmap file (one stage of each edge is flown) or a leg length in m")
    c.add_argument("--leg", type=float, default=None, metavar="LENGTH_M",
                   help="fly a straight test leg of LENGTH_M metres (east, from ArduPilot SITL's "
                   "CMAC home)")
    c.add_argument("--countermeasure", choices=("relay", "gnss-crosscheck"), default="relay",
                   help="the countermeasure (fly --countermeasure); relay measures its stages")
    c.add_argument("--attack", default=None, metavar="A",
                   help="gps-glitch (physical) or none (abstract); default the countermeasure's "
                   "own (gps-glitch for gnss-crosscheck, none for relay)")
    c.add_argument("--runs", type=int, default=5, help="sorties per condition (>= 2, default 5)")
    c.add_argument("--connect", metavar="URL", default=None,
                   help="MAVLink URL of the vehicle (default: the embedded simulated vehicle); "
                   "the leg is flown out and back")
    c.add_argument("--weights", default=None, metavar="W",
                   help="cost model weights, e.g. time_s=1,energy=0.01,cross_track_m=2,"
                   "undetected_s=10 (the defaults; given ones override)")
    c.add_argument("--confidence", type=float, default=0.95, help="of the interval (default 0.95)")
    c.add_argument("--speedup", type=float, default=None,
                   help="embedded vehicle: sim time / wall time (default 10)")
    c.add_argument("--seed", type=int, default=0, help="sortie i flies seed + i (default 0)")
    c.add_argument("--glitch-offset", default="30,30", metavar="N,E",
                   help="GPS glitch in metres north,east (default 30,30)")
    c.add_argument("--altitude", type=float, default=20.0,
                   help="altitude of a --leg, m above home (default 20)")
    c.add_argument("--defend-speed-factor", type=float, default=None, metavar="F",
                   help="embedded vehicle: fly at F x cruise speed while the countermeasure is "
                   "on (its mobility cost; default 1)")
    c.add_argument("--ekf-retry", type=float, default=None, metavar="S",
                   help="embedded vehicle with gnss-crosscheck: seconds of rejected fixes before "
                   "the EKF takes a glitched receiver (default 7, ArduPilot's EKF3)")
    c.add_argument("-o", "--output", required=True, metavar="COSTS_JSON",
                   help="where to write costs.json")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(handler=run_calibrate, _parser=c)


def parse_weights(text: str | None) -> dict | None:
    """``"time_s=1,energy=0.01"`` -> {"time_s": 1.0, "energy": 0.01} (validated by the model)."""
    if text is None:
        return None
    out = {}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        key, eq, value = part.partition("=")
        try:
            out[key.strip()] = float(value) if eq else math.nan
        except ValueError:
            out[key.strip()] = math.nan
        if not eq or not math.isfinite(out[key.strip()]):
            raise MissionError(f"--weights {text!r}: {part!r} is not COMPONENT=NUMBER")
    from planner.calibrate import _weights

    _weights(out)                      # unknown component / negative: one line, exit 2
    return out


def _target(args: argparse.Namespace) -> Any:
    if (args.target is None) == (args.leg is None):
        args._parser.error("give ROADMAP_OR_LEG or --leg LENGTH_M (one of them)")
    if args.leg is not None:
        return args.leg
    if not os.path.exists(args.target):
        try:
            return float(args.target)
        except ValueError:
            pass
    return args.target


def _vehicle_options(args: argparse.Namespace) -> dict:
    out: dict = {}
    if args.defend_speed_factor is not None:
        out["defend_speed_factor"] = args.defend_speed_factor
    if args.ekf_retry is not None:
        if not (math.isfinite(args.ekf_retry) and args.ekf_retry >= 0):
            raise MissionError(f"--ekf-retry must be seconds >= 0, got {args.ekf_retry}")
        out["gnss"] = {"reject_timeout": args.ekf_retry}
    return out


def render_calibration(cal: Any, flights: Any, path: str) -> str:
    """The table printed by ``secure-route calibrate``."""
    pct = f"{100 * cal.confidence:g}%"
    lines = [f"calibrated S ({flights.countermeasure}, attack {flights.attack or 'abstract'}, "
             f"{len(flights.flights)} sorties) -> {path}",
             f"  {'cell':<6} {'S':>10} {pct + ' CI':>24} {'n':>3}  {'time_s':>8} {'energy':>9} "
             f"{'cross_m':>8} {'undet_s':>8}"]
    for i, row in enumerate(("D", "ND")):
        for j, col in enumerate(("A", "NA")):
            c = cal.components[f"{row},{col}"]
            lines.append(f"  {row + ',' + col:<6} {cal.stage_cost[i, j]:>10.4g} "
                         f"{'[' + format(cal.low[i, j], '.4g') + ', ' + format(cal.high[i, j], '.4g') + ']':>24} "
                         f"{int(cal.runs[i, j]):>3}  {c['time_s']:>8.3f} {c['energy']:>9.1f} "
                         f"{c['cross_track_m']:>8.2f} {c['undetected_s']:>8.3f}")
    if cal.detection_latency_s is not None:
        lines.append(f"  detection latency (defended, attacked): {cal.detection_latency_s:.3f} s of "
                     f"a {cal.stage_time_s:.2f} s stage on average")
    lines.append("  weights: " + ", ".join(f"{k}={v:g}" for k, v in cal.weights.items()))
    return "\n".join(lines)


def _progress(row: dict) -> None:
    """One line per landed sortie (stderr)."""
    f = lambda k: "-" if row[k] is None else f"{row[k]:.2f}"  # noqa: E731
    print(f"  sortie {row['sortie']:>3} {row['cell']:<5} {row['leg']}: {f('duration')} s, "
          f"cross-track {f('cross_track_mean')} m, undetected {f('undetected_seconds')} s",
          file=sys.stderr)


def run_calibrate(args: argparse.Namespace) -> int:
    """``secure-route calibrate``: fly, fit, write costs.json (nothing written on error)."""
    from mission.flight.calibrate import calibration_flights, costs_document, write_json_atomic

    target = _target(args)
    weights = parse_weights(args.weights)
    folder = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(folder) or os.path.isdir(args.output):
        raise MissionError(f"-o {args.output}: " + ("is a folder" if os.path.isdir(args.output)
                                                    else f"no folder {folder}"))
    if not 0.0 < args.confidence < 1.0:
        raise MissionError(f"--confidence must be in (0, 1), got {args.confidence}")
    if args.speedup is not None and (args.connect is not None or not args.speedup > 0):
        args._parser.error("--speedup: a number > 0, for the embedded vehicle only (no --connect)")
    progress = None if args.json else _progress
    flights = calibration_flights(target, countermeasure=args.countermeasure, attack=args.attack,
                                  runs=args.runs, seed=args.seed, connect=args.connect,
                                  speedup=args.speedup, glitch_offset=args.glitch_offset,
                                  vehicle_options=_vehicle_options(args) or None,
                                  altitude=args.altitude, on_flight=progress)
    cal = flights.fit(weights, args.confidence)
    costs = costs_document(cal, flights)
    write_json_atomic(args.output, costs)
    if args.json:
        json.dump({"costs": costs, "output": args.output, "flights": list(flights.flights)},
                  sys.stdout)
        sys.stdout.write("\n")
    else:
        print(render_calibration(cal, flights, args.output))
    return 0
