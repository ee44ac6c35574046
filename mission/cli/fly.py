"""``secure-route fly`` and ``secure-route simulate``: a sortie flown over MAVLink, or many played
by Monte Carlo.

Exit codes (mission/cli.py): 0 the flight completed; 1 it did not (timeout, vehicle disarmed
early, link/transfer/command failure); 2 bad input; 3 meta-game not solvable; 130 Ctrl-C (the
countermeasure was switched off first).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from planner import SOLVERS
from planner.errors import MissionError

from mission.flight.options import MAX_RUNS, MAX_SPEEDUP

__all__ = ["register", "run_fly", "run_simulate", "render_flight", "render_simulation",
           "PrintObserver", "COUNTERMEASURE_NAMES"]

#: ``--countermeasure`` choices: the names of mission.flight.countermeasures.COUNTERMEASURES
#: (spelt out so that building the parser loads no flight code; a test checks they agree)
COUNTERMEASURE_NAMES = ("relay", "gnss-crosscheck")


def _edge_arg(text: str) -> tuple[str, str]:
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2 or not all(parts):
        raise argparse.ArgumentTypeError(f"expected FROM,TO (two node ids), got {text!r}")
    return parts[0], parts[1]


def _attack_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--attack-edge", type=_edge_arg, default=None, metavar="U,V",
                   help="a fixed attacker on edge U,V instead of the equilibrium attacker")
    p.add_argument("--attack-policy", choices=("always", "never", "equilibrium"), default=None,
                   help="per-stage attacker play (default: equilibrium z_k*; always with "
                   "--attack-edge)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fly`` and ``simulate`` subcommands to the ``secure-route`` parser."""
    _register_fly(sub)
    _register_simulate(sub)


def _register_fly(sub: argparse._SubParsersAction) -> None:
    """The ``fly`` subcommand and its options."""
    f = sub.add_parser("fly", help="fly one sortie with the live countermeasure scheduler",
                       description="Plan ROADMAP, draw the path to fly, upload it, arm, take off, "
                       "start the mission and switch the countermeasure stage by stage by the "
                       "edge-game equilibrium (Eq. V_k - lvl1). Without --connect the embedded "
                       "simulated vehicle is started, with an equilibrium attacker on its attack "
                       "hook; with --connect and --attack-edge, --attack-policy or "
                       "--physical-attack the same attacker plays on the ground-station side "
                       "(detection = countermeasure on while attacked).")
    f.add_argument("roadmap", metavar="ROADMAP", help="roadmap file (JSON, see missions/)")
    f.add_argument("--connect", metavar="URL", default=None,
                   help="vehicle URL (udpin:H:P, tcp:H:P, udp://:P, ...); default: start the "
                   "embedded vehicle")
    f.add_argument("--seed", type=int, default=None, help="defender seed (path and decisions)")
    f.add_argument("--attacker-seed", type=int, default=None,
                   help="attacker seed (default: derived from --seed)")
    f.add_argument("--speedup", type=float, default=None,
                   help="embedded vehicle's sim time / wall time (default 10)")
    f.add_argument("--rrd", metavar="FILE", default=None, help="write a rerun recording")
    f.add_argument("--spawn", action="store_true", help="open the rerun viewer live")
    f.add_argument("--tlog", metavar="FILE", default=None, help="record all MAVLink traffic (.tlog)")
    f.add_argument("--json", action="store_true", help="print one JSON object")
    f.add_argument("--bake", action="store_true",
                   help="bake the decisions into the mission (DO items); no live switching")
    f.add_argument("--end", choices=("land", "rtl", "loiter"), default="land",
                   help="end action at the goal (default land)")
    f.add_argument("--on-abort", choices=("rtl", "land"), default="rtl",
                   help="what an armed vehicle is told when the sortie must be abandoned (an "
                   "error or a timeout), after the countermeasure is switched off: rtl "
                   "(default) or land where it is; the exit message says what the vehicle reported")
    f.add_argument("--signing-key", metavar="FILE", default=None, help="MAVLink 2 signing key file")
    f.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink",
                   help="mission upload implementation")
    _attack_args(f)
    f.add_argument("--physical-attack", choices=("gps-glitch",), default=None,
                   help="make attacks physical on ArduPilot SITL: a GPS glitch "
                   "(SIM_GPS1_GLTCH_X/Y) while attacked; off by default")
    f.add_argument("--countermeasure", choices=COUNTERMEASURE_NAMES, default="relay",
                   help="how defend and detection work: relay (default; the detection is "
                   "reported at once by the vehicle or the attacker) or gnss-crosscheck (GPS_RAW_INT "
                   "vs GPS2_RAW / the EKF, detected after a dwell, then the autopilot switched to "
                   "the healthy receiver; makes attacks a gps-glitch)")
    f.add_argument("--no-reboot", action="store_true",
                   help="never reboot the autopilot for the countermeasure: gnss-crosscheck "
                   "reboots ArduPilot when it needs one for a new (second) receiver, detected "
                   "at boot only; with --no-reboot it refuses up front instead, nothing changed")
    f.add_argument("--glitch-offset", default="30,30", metavar="N,E",
                   help="GPS glitch in metres north,east (default 30,30)")
    f.add_argument("--actuator", default=None, metavar="SPEC",
                   help="countermeasure: relay:N | servo:CH:ON_PWM:OFF_PWM | actuator:N "
                   "(default relay:0, PX4 actuator:1)")
    f.add_argument("--configure-output", type=int, default=None, metavar="N",
                   help="PX4: map output N to the actuator set (PWM_MAIN_FUNCN = Offboard "
                   "Actuator Set) for the sortie, restored at the end, so SERVO_OUTPUT_RAW "
                   "confirms each switch")
    f.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                   help="personality of the embedded vehicle")
    f.add_argument("--solver", choices=SOLVERS, default="auto", help="meta-game solver")
    f.add_argument("--timeout", type=float, default=None, help="give up the flight after S seconds")
    f.add_argument("--no-fence", action="store_true",
                   help="do not upload the roadmap world's geofence and rally points")
    f.add_argument("--defend-policy", choices=("equilibrium", "always", "never"), default=None,
                   help="the defender's per-stage play: the equilibrium y_k* (default) or a fixed "
                   "policy (calibration flights force the stage condition with it)")
    _costs_arg(f)
    f.set_defaults(handler=run_fly, _parser=f)


def _costs_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stage-cost-from", metavar="COSTS", default=None,
                   help="costs.json of secure-route calibrate: its measured stage_cost replaces "
                   "the roadmap's for the edges without their own")


def _roadmap(args: argparse.Namespace) -> Any:
    """ROADMAP as given, or loaded with ``--stage-cost-from``'s stage cost."""
    if getattr(args, "stage_cost_from", None) is None:
        return args.roadmap
    from planner.calibrate import load_costs, with_stage_cost

    return with_stage_cost(args.roadmap, load_costs(args.stage_cost_from))


def _register_simulate(sub: argparse._SubParsersAction) -> None:
    """The ``simulate`` subcommand and its options."""
    s = sub.add_parser("simulate", help="Monte Carlo of sorties (no flying)",
                       description="Play RUNS sorties of the secure mixed route against the "
                       "attacker (mission.flight.simulate.simulate): the empirical mean cost with a 95%% "
                       "confidence interval next to W_NE, and per edge the empirical attacked cost "
                       "next to w_e.")
    s.add_argument("roadmap", metavar="ROADMAP", help="roadmap file (JSON, see missions/)")
    s.add_argument("--runs", type=int, required=True, help="number of sorties")
    s.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    _attack_args(s)
    s.add_argument("--accounting", choices=("paper", "field"), default="paper",
                   help="unattacked edges cost m_e (paper, the W matrix) or the defender plays "
                   "y* everywhere (field)")
    s.add_argument("--solver", choices=SOLVERS, default="auto", help="meta-game solver")
    s.add_argument("--rrd", metavar="FILE", default=None,
                   help="write a rerun recording (plan, cost histogram, per-edge costs)")
    s.add_argument("--spawn", action="store_true", help="open the rerun viewer live")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    _costs_arg(s)
    s.set_defaults(handler=run_simulate)


# ------------------------------------------------------------------------------------------ fly
class PrintObserver:
    """Prints one line per closed stage and per notable event (``fly`` without ``--json``)."""

    _SHOW = {"ATTACK", "DETECTED", "STOP", "MISSED", "LINK_LOST", "LINK_RESTORED", "RECONNECTED",
             "COMMAND_FAILED", "UPLOADED", "MISSION_START", "INTERRUPTED", "INCOMPLETE",
             "PHYSICAL_ATTACK", "UNCONFIRMED", "STREAM_WARNING", "OUTPUT_CONFIGURED",
             "OUTPUT_RESTORE_FAILED", "COUNTERMEASURE", "MITIGATED", "MITIGATION_FAILED",
             "COUNTERMEASURE_RESTORE_FAILED", "REBOOT"}

    def __init__(self, stream: Any = None):
        self.stream = stream or sys.stdout
        self.total = 0

    def _print(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def on_plan(self, route: Any, sample: Any, mission: Any) -> None:
        self.total = mission.n_stages
        self._print(f"fly: path {' -> '.join(map(str, sample.nodes))} (P = {sample.probability:.4f}), "
                    f"{mission.n_stages} stages, {len(mission)} items, W_NE = {route.value:.6g}")

    def on_position(self, t: float, lat: float, lon: float, alt: float) -> None:
        pass

    def on_stage(self, d: Any) -> None:
        if not d.closed:
            return
        u, v = d.edge_nodes
        what = "missed" if d.missed else ("stopped" if d.stopped else ("defend" if d.defend else "off"))
        extra = f" [{d.note}]" if d.note else ""
        if d.confirmed and math.isfinite(d.switch_latency):
            extra = f", output reported after {1000 * d.switch_latency:.0f} ms" + extra
        if d.detected and math.isfinite(getattr(d, "detection_latency", math.nan)):
            extra = f", detected after {d.detection_latency:.2f} s" + extra
        self._print(f"  stage {u}-{v} {d.stage}: P(defend) {d.defend_probability:.3f} draw "
                    f"{d.draw:.3f} -> {what:<7} {d.command or '-'} {d.ack or ''}; attack "
                    f"{'yes' if d.attack else 'no'}, detected {'yes' if d.detected else 'no'}, "
                    f"cost {d.cost:g}{extra}")

    def on_event(self, e: Any) -> None:
        if e.kind in self._SHOW:
            self._print(f"  [{e.t:7.2f} s] {e.kind}" + (f": {e.text}" if e.text else ""))

    def on_finish(self, result: Any) -> None:
        pass


def switch_summary(stages: Any) -> str:
    """One line: how many stage switches the vehicle's own output report confirmed, and the
    measured latency (stage start -> output reported)."""
    live = [d for d in stages if d.confirmed is not None]
    if not live:
        return "switches: no output report from the vehicle (not confirmed)"
    lat = sorted(d.switch_latency * 1000 for d in live if d.confirmed and math.isfinite(d.switch_latency))
    text = (f"switches confirmed by the vehicle: {sum(bool(d.confirmed) for d in live)} of "
            f"{len(live)} stages")
    if lat:
        text += f", latency p50 {lat[len(lat) // 2]:.0f} ms, max {lat[-1]:.0f} ms"
    return text


def render_flight(r: Any) -> str:
    """The summary printed at the end of ``secure-route fly``."""
    lines = [f"flight over '{r.roadmap}': {' -> '.join(map(str, r.path))}"
             f"{' (baked)' if r.baked else ''}, {r.autopilot}, countermeasure {r.actuator}, "
             f"end {r.end}: {'completed' if r.completed else 'NOT completed'} ({r.message})",
             f"  cost incurred (field accounting) = {r.cost:g}",
             f"  expected (field, this path)      = {r.expected_field_cost:.6g}",
             f"  W_NE (paper, expected)           = {r.expected_cost:.6g}",
             f"  detections {r.detections}, {len(r.stages)} stages, {len(r.missed)} missed, "
             f"{len(r.link_losses)} link loss(es), {r.seconds:.2f} s",
             f"  attacker: {r.attacker}" + (f", attacked {', '.join(f'{u}-{v}' for u, v in r.attack_set)}"
                                            if r.attack_set else ""),
             f"  seeds: --seed {r.seed}" + (f" --attacker-seed {r.attacker_seed}"
                                           if r.attacker_seed is not None else "")]
    lines.append("  " + switch_summary(r.stages))
    if getattr(r, "countermeasure", "relay") != "relay":     # a measured detection
        lat = [d.detection_latency for d in r.stages if d.detected and math.isfinite(d.detection_latency)]
        lines.append(f"  countermeasure {r.countermeasure}: {len(lat)} detection(s) measured"
                     + (f", latency {min(lat):.2f}-{max(lat):.2f} s" if lat else "")
                     + f", {len(r.countermeasure_changes)} parameter write(s) incl. restores")
    for (u, v), c in zip(r._edge_nodes(), r.edge_costs):
        lines.append(f"  edge {u}-{v}: cost {c:g}")
    if r.missed:
        names = {(d.path_index, d.stage): f"{d.edge_nodes[0]}-{d.edge_nodes[1]} {d.stage}"
                 for d in r.stages}
        lines.append("  missed stages: " + ", ".join(names.get(m, str(m)) for m in r.missed))
    return "\n".join(lines)


def run_fly(args: argparse.Namespace) -> int:
    """``secure-route fly``: :func:`mission.flight.fly.fly`, live lines (or one JSON object), exit code.

    Returns
    -------
    int
        0 completed, 1 not completed (the record is still printed), 130 Ctrl-C.
    """
    from mission.flight.fly import FlightInterrupted, FlightOptions, Sortie

    def fly(roadmap: Any, **kw: Any) -> Any:  # --no-fence: the sortie skips the world's fence
        return Sortie(roadmap, FlightOptions.from_kwargs(**kw), fence=not getattr(args, "no_fence", False)).run()

    _check_fly_args(args)
    observer, route, recorder = _fly_observers(args)
    try:
        result = fly(route.roadmap if route is not None else _roadmap(args), connect=args.connect,
                     seed=args.seed, attacker_seed=args.attacker_seed, speedup=args.speedup,
                     tlog=args.tlog, observer=observer, bake=args.bake, end=args.end,
                     signing_key=args.signing_key, backend=args.backend,
                     attack_edge=args.attack_edge, attack_policy=args.attack_policy,
                     physical_attack=args.physical_attack, glitch_offset=args.glitch_offset,
                     actuator=args.actuator, autopilot=args.autopilot, solver=args.solver,
                     timeout=args.timeout, route=route, configure_output=args.configure_output,
                     countermeasure=args.countermeasure, no_reboot=getattr(args, "no_reboot", False),
                     defend_policy=getattr(args, "defend_policy", None),
                     on_abort=getattr(args, "on_abort", "rtl"))
    except FlightInterrupted as exc:
        if recorder is not None:
            recorder.close()
        if args.json:
            out = {"error": exc.message, "exit_code": 130}
            if exc.result is not None:
                out["result"] = exc.result.to_dict()
            print(json.dumps(out))
        print(f"secure-route: {exc.message}", file=sys.stderr)
        return 130
    except BaseException:
        if recorder is not None:
            recorder.close()
        raise
    if recorder is not None:
        recorder.close()
    if args.json:
        json.dump(result.to_dict(), sys.stdout)
        sys.stdout.write("\n")
    else:
        print(render_flight(result))
    if not result.completed:
        print(f"secure-route: error: flight not completed: {result.message}", file=sys.stderr)
        return 1
    return 0



def _check_fly_args(args: argparse.Namespace) -> None:
    """Refuse (``parser.error``) option values ``fly`` cannot use."""
    parser = args._parser
    if args.connect is not None:
        if args.speedup is not None:   # the attacker options play on the GCS side there
            parser.error("--speedup applies to the embedded vehicle only (no --connect)")
    if args.configure_output is not None and args.configure_output < 1:
        parser.error(f"--configure-output must be an output channel >= 1, got {args.configure_output}")
    if args.speedup is not None and not 0 < args.speedup <= MAX_SPEEDUP:
        parser.error(f"--speedup must be in (0, {MAX_SPEEDUP:g}], got {args.speedup}")


def _fly_observers(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """The flight's observer (printed lines and/or a live rerun recorder), the route solved for
    the recorder (else None) and the recorder (else None)."""
    observers = [] if args.json else [PrintObserver()]
    route = recorder = None
    if args.rrd or args.spawn:
        # record live (the viewer, when asked, shows the flight as it happens); set up before
        # flying so that a bad output path or a missing display fails before take-off
        from planner.roadmap import load_roadmap
        from planner.route import solve
        from replay.flight import FlightRecorder

        rm = _roadmap(args)
        route = solve(rm if not isinstance(rm, str) else load_roadmap(rm), solver=args.solver)
        recorder = FlightRecorder(route, rrd=args.rrd, spawn=args.spawn)
        observers.append(recorder)
    from mission.flight.records import Fanout

    observer = None if not observers else (
        observers[0] if len(observers) == 1 else Fanout(observers))
    return observer, route, recorder

# ------------------------------------------------------------------------------------- simulate
def render_simulation(res: Any, route: Any) -> str:
    """The table printed by ``secure-route simulate``."""
    half = 1.959963984540054 * res.stderr if math.isfinite(res.stderr) else math.nan
    lines = [f"simulate '{route.roadmap.name}': {res.runs} sorties, attacker {res.attacker}, "
             f"{res.accounting} accounting, {res.seconds:.2f} s",
             f"  mean cost {res.mean_cost:.6g}  95% CI [{res.mean_cost - half:.6g}, "
             f"{res.mean_cost + half:.6g}]  (stderr {res.stderr:.3g})",
             f"  W_NE      {res.expected_cost:.6g}" + (
                 f"   predicted for this attacker/accounting {res.predicted_cost:.6g}"
                 if abs(res.predicted_cost - res.expected_cost) > 1e-9 * max(1.0, abs(res.expected_cost))
                 else ""),
             "",
             f"  {'edge':<16} {'attacked runs':>13} {'mean attacked':>14} {'w_e':>12}"]
    for e in res.edges:
        mean = "-" if not math.isfinite(e.mean_attacked_cost) else f"{e.mean_attacked_cost:.6g}"
        lines.append(f"  {f'{e.from_}-{e.to}':<16} {e.attacked_runs:>13} {mean:>14} "
                     f"{e.attacked_cost:>12.6g}")
    return "\n".join(lines)


def run_simulate(args: argparse.Namespace) -> int:
    """``secure-route simulate``: :func:`mission.flight.simulate.simulate` (Eq. MGZS-sol, Eq. V_k - lvl1
    played by Monte Carlo); the attacker is :func:`mission.flight.fly.attacker_model`, seeded as
    ``simulate`` seeds its default attacker (``SeedSequence(seed).spawn(2)[1]``)."""
    import numpy as np

    from planner.roadmap import load_roadmap
    from planner.route import solve

    from mission.flight.fly import attacker_model
    from mission.flight.simulate import simulate

    if not 1 <= args.runs <= MAX_RUNS:
        raise MissionError(f"--runs must be in [1, {MAX_RUNS}], got {args.runs}")
    roadmap = _roadmap(args)
    route = solve(load_roadmap(roadmap) if isinstance(roadmap, str) else roadmap,
                  solver=args.solver)
    # the attacker's seed as mission.flight.simulate.simulate derives it (second child of SeedSequence(seed))
    ss_att = np.random.SeedSequence(args.seed).spawn(2)[1]
    attacker = attacker_model(route, args.attack_edge, args.attack_policy, ss_att)
    res = simulate(route, args.runs, seed=args.seed, attacker=attacker, accounting=args.accounting)
    if args.rrd or args.spawn:
        from replay.simulation import record_simulation

        record_simulation(res, route, rrd=args.rrd, spawn=args.spawn)
    if args.json:
        json.dump(res.to_dict(), sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(render_simulation(res, route))
    return 0
