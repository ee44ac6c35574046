"""What a flight leaves behind: per-stage decisions, events, positions, and the observer protocol.

The live countermeasure scheduler (:mod:`mission.flight.scheduler`) makes one :class:`StageDecision` per
stage k of every flown edge e (the leg towards the waypoint that ends the stage, see
:class:`mission.link.items.Mission`), records every :class:`FlightEvent` it learns of over MAVLink
(attacks and detections the vehicle reports, link loss, missed stages, ...), and
:func:`mission.flight.fly.fly` wraps it all in a :class:`FlightResult` whose :meth:`FlightResult.to_dict`
is the ``secure-route fly --json`` contract.

Costs follow the "field" accounting of :mod:`mission.flight.simulate`: in flight the defender cannot know
which edge is attacked and plays y_k* on every flown edge, so a stage costs S^k[i, j] for the
countermeasure row i actually played and the attacker column j the vehicle reported; after L
detections the edge-game is over and later stages of that edge cost 0 (``stop="zero"``, the
paper's recursion) or S^k[ND, NA] (``stop="mobility"``). ``expected_cost`` is W_NE (the paper's
meaning, Eq. MGZS-sol); ``expected_field_cost`` the exact expectation of the field accounting on
the flown path given the attacker's distribution (:func:`mission.flight.edge_play.expected_edge_cost`).

A :class:`FlightObserver` (e.g. the rerun flight recorder) gets ``on_plan``, ``on_position``,
``on_stage`` (twice per stage: when decided, and closed with its outcome), ``on_event`` and
``on_finish``; everything it is told is also in the :class:`FlightResult`, so a recorder can work
after the fact.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["default_recorder", "StageDecision", "FlightEvent", "FlightResult", "FlightObserver", "NullObserver",
           "notify", "Fanout"]


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (tuple, list)):
        return [_plain(v) for v in x]
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    return x


@dataclass(frozen=True)
class StageDecision:
    """The scheduler's decision for stage ``stage`` of the ``path_index``-th flown edge, and how
    the stage went.

    Attributes
    ----------
    path_index, edge, edge_nodes, stage, seq : which stage: the path position, the roadmap edge,
        its (from, to) node ids in flight order, k (1-based), and the mission seq of the waypoint
        that ends it (the leg flown while ``MISSION_CURRENT == seq``).
    t : wall seconds since the flight started, when the decision was made.
    vehicle_time : the vehicle's clock (s, ``time_boot_ms``) of the last telemetry, NaN if none.
    lat, lon, alt : last known position (alt relative to home, m), NaN if none.
    off_leg : cross-check of MISSION_CURRENT with GLOBAL_POSITION_INT: distance (m) from that
        position to the stage's leg (NaN if unknown); over 50 m it is also noted.
    detections : detections on this edge before the stage (the l of y_k*(l)).
    defend_probability : P(defend) = 1 - y_k*(l)[ND] (0 once the edge-game is over).
    draw : the uniform that chose the action (drawn up front per (path_index, stage)).
    defend : the countermeasure is commanded on for this stage.
    stopped : the edge-game was already over (L detections): countermeasure off.
    source : "live" (commanded now), "late" (commanded after a link loss at the stage's start),
        "baked" (a DO item of the mission did it), "missed" (nothing sent: link lost).
    command, ack, attempts, ack_seconds : the COMMAND_LONG sent (e.g. ``DO_SET_RELAY(0, 1)``),
        the ``MAV_RESULT`` name of its ACK (``TIMEOUT``, ``SUPERSEDED`` when the stage ended while
        retrying), COMMAND_LONG sends, and wall seconds to the ACK.
    release, release_ack : an extra "off" sent during the stage: before its end when the next
        stage is not defended (so the countermeasure is off when the next leg starts), or right
        after the L-th detection (stopping state).
    closed : the stage is over; attack, detected, cost below are final.
    attack : the vehicle reported an attack (ATTACK) on this leg.
    detected : the vehicle reported a detection (DETECTED) on this leg.
    cost : S^k entry incurred (field accounting; see the module docstring).
    note : anything unusual (one line).
    confirmed : judged in the vehicle's time (:mod:`mission.flight.stage_truth`): every sample
        of the vehicle's own report of the output (RELAY_STATUS, SERVO_OUTPUT_RAW,
        ACTUATOR_OUTPUT_STATUS) within the stage, less the documented switch allowance at each
        end, showed the decided state (True), one did not (False: flagged), or no sample fell
        in the stage / nothing reports the output / the stage was missed (None; ``note`` says
        why).
    state_fraction : share of those samples in the decided state (NaN without samples).
    late : the vehicle reported the switch to the decided state more than the allowance after
        the stage's earliest possible start (None: no sample to tell).
    applied : the state most of those samples show (None: unknown); where it differs from
        ``defend`` the stage's cost is taken from it and the note says so.
    decided : the draw's decision (y_k* with the stage's uniform) where it is not what was
        flown: a missed stage keeps the countermeasure as it was (``defend``), ``decided`` is
        what the scheduler would have commanded.
    switch_latency : measured wall seconds from the stage's start (its command's first send; a
        baked stage: the arrival of its MISSION_CURRENT) to the arrival of the first report
        showing the commanded state, on the link's arrival stamps (the .tlog's); NaN when not
        confirmed.
    attack_start, attack_end, detected_at : flight time (wall s, as ``t``) the attack began (the
        physical glitch written, else the ATTACK report), ended and was detected; NaN if none.
    detection_latency, undetected_seconds : vehicle seconds from the attack's start to its
        detection (NaN if undetected) / that it ran undetected (0 without an attack).
    cross_track, cross_track_mean : largest / mean horizontal distance (m) of the true position
        (SIMSTATE where sent, else the estimate) from the planned leg during the stage.
    position_error : largest horizontal true-vs-estimated distance (m); NaN without SIMSTATE.
    duration, distance, climb, on_seconds : vehicle seconds of the stage, metres flown
        horizontally, metres climbed, vehicle seconds the countermeasure was on (the cost
        components measured by :mod:`mission.flight.countermeasures.measure`; NaN if unknown).
    """

    path_index: int
    edge: int
    edge_nodes: tuple
    stage: int
    seq: int
    t: float
    vehicle_time: float
    lat: float
    lon: float
    alt: float
    detections: int
    defend_probability: float
    draw: float
    defend: bool
    stopped: bool
    source: str
    command: str | None = None
    ack: str | None = None
    attempts: int = 0
    ack_seconds: float = math.nan
    release: str | None = None
    release_ack: str | None = None
    off_leg: float = math.nan
    closed: bool = False
    attack: bool = False
    detected: bool = False
    cost: float = math.nan
    note: str = ""
    confirmed: bool | None = None
    switch_latency: float = math.nan
    attack_start: float = math.nan
    attack_end: float = math.nan
    detected_at: float = math.nan
    detection_latency: float = math.nan
    undetected_seconds: float = math.nan
    cross_track: float = math.nan
    cross_track_mean: float = math.nan
    position_error: float = math.nan
    duration: float = math.nan
    distance: float = math.nan
    climb: float = math.nan
    on_seconds: float = math.nan
    state_fraction: float = math.nan
    late: bool | None = None
    applied: bool | None = None
    decided: bool | None = None

    @property
    def missed(self) -> bool:
        """No command was sent for this stage (the link was lost when it started)."""
        return self.source == "missed"

    def to_dict(self) -> dict:
        """JSON-ready dict; ``edge`` is the [from, to] node-id pair (the ``fly --json`` keys)."""
        d = asdict(self)
        d["edge_index"] = d.pop("edge")
        d["edge"] = list(d.pop("edge_nodes"))
        d["missed"] = self.missed
        return _plain(d)


@dataclass(frozen=True)
class FlightEvent:
    """Something that happened during the flight, as the scheduler learnt it.

    ``kind``: UPLOADED, ARMED, TAKEOFF, MISSION_START, ATTACK, DETECTED, STOP (the edge-game is
    over after L detections), REACHED, MISSED, LINK_LOST, LINK_RESTORED, RECONNECTED,
    COMMAND_FAILED, STATUSTEXT, DISARMED, COMPLETE, TIMEOUT, INTERRUPTED, OBSERVER_ERROR,
    FENCE_UPLOADED, FENCE_BREACH (the vehicle reported a new geofence breach: ArduPilot's
    FENCE_STATUS / "Polygon fence breached", PX4's geofence text; :class:`mission.link.fence.BreachWatch`).
    ``path_index`` / ``stage`` locate it on the path when it concerns a stage.
    """

    t: float
    kind: str
    text: str = ""
    seq: int | None = None
    path_index: int | None = None
    stage: int | None = None
    vehicle_time: float = math.nan
    lat: float = math.nan
    lon: float = math.nan
    alt: float = math.nan

    def to_dict(self) -> dict:
        return _plain(asdict(self))


@dataclass(frozen=True, eq=False)
class FlightResult:
    """Outcome of :func:`mission.flight.fly.fly` (one sortie flown over MAVLink).

    Attributes
    ----------
    roadmap : the roadmap's name; path : node ids flown; edges : roadmap edge indices in order.
    stages : one :class:`StageDecision` per stage of the path, in flight order (each once).
    cost : total stage cost incurred; edge_costs : per path edge (same order as ``edges``).
    expected_cost : W_NE (Eq. MGZS-sol), the paper's expected cost of the secure mixed route.
    expected_field_cost : exact expected cost of this path under the field accounting and the
        attacker model (:func:`mission.flight.edge_play.expected_edge_cost`, errata's Eq. J_e).
    detections : detections over the flight; seconds : wall seconds of the whole ``fly``.
    missed : (path_index, stage) of the stages no command was sent for (link lost).
    link_losses : (t_lost, t_restored) wall seconds (t_restored NaN if never restored).
    events, positions : every :class:`FlightEvent`; (N, 4) array of (t, lat, lon, alt relative).
    completed : the end action completed; interrupted : stopped by Ctrl-C.
    seed, attacker_seed : the seeds used (give them again to replay the same decisions).
    attacker : the attacker model's name; attack_set : edges it attacked ((from, to) pairs; None
        if the vehicle's attacker is not ours, e.g. ``--connect``).
    baked, end, autopilot, actuator, connect, backend, upload : how it was flown.
    route, sample, mission : the planner's and the mission's objects (not serialised).
    vehicle_log : the embedded vehicle's actuator and event logs (``Vehicle.logs()``), or None.
    physical_attack : ``"gps-glitch"`` or None; physical_changes : its parameter writes
        (:class:`mission.flight.physical_attack.GlitchChange`).
    countermeasure : the countermeasure's name (``relay``, ``gnss-crosscheck``);
        countermeasure_changes : its parameter writes and restores
        (:class:`mission.flight.countermeasures.base.ParamChange`); truth : (M, 3) array of
        (t, lat, lon) true positions (SIMSTATE) when the countermeasure asked for them.
    """

    roadmap: str
    path: tuple
    edges: tuple
    stages: tuple
    cost: float
    edge_costs: tuple
    expected_cost: float
    expected_field_cost: float
    detections: int
    seconds: float
    missed: tuple = ()
    link_losses: tuple = ()
    events: tuple = ()
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    completed: bool = False
    interrupted: bool = False
    seed: int | None = None
    attacker_seed: int | None = None
    attacker: str = ""
    attack_set: tuple | None = None
    baked: bool = False
    end: str = "land"
    autopilot: str = ""
    actuator: str = ""
    connect: str | None = None
    backend: str = "pymavlink"
    upload: dict | None = None
    accounting: str = "field"
    message: str = ""
    route: Any = None
    sample: Any = None
    mission: Any = None
    vehicle_log: dict | None = None
    physical_attack: str | None = None
    physical_changes: tuple = ()
    countermeasure: str = "relay"
    countermeasure_changes: tuple = ()
    truth: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def to_dict(self, *, positions: bool = False, events: bool = True) -> dict:
        """The ``secure-route fly --json`` object.

        Keys (contract): ``path``, ``stages`` [{``edge``: [u, v], ``stage``,
        ``defend_probability``, ``defend``, ``attack``, ``detected``, ``cost``, ...}], ``cost``,
        ``expected_cost`` (W_NE), ``detections``, ``seconds``; plus ``expected_field_cost``,
        ``edge_costs``, ``missed``, ``link_losses``, ``completed``, seeds, attacker, ... and
        ``events`` (and ``positions`` as [t, lat, lon, alt] rows when asked).
        """
        out: dict[str, Any] = {
            "roadmap": self.roadmap,
            "path": [_plain(n) for n in self.path],
            "stages": [s.to_dict() for s in self.stages],
            "cost": float(self.cost),
            "expected_cost": float(self.expected_cost),
            "expected_field_cost": _plain(float(self.expected_field_cost)),
            "accounting": self.accounting,
            "detections": int(self.detections),
            "seconds": float(self.seconds),
            "edge_costs": [{"edge": [_plain(u) for u in nodes], "cost": float(c)}
                           for nodes, c in zip(self._edge_nodes(), self.edge_costs)],
            "missed": [{"path_index": int(p), "stage": int(k)} for p, k in self.missed],
            "link_losses": [[_plain(float(a)), _plain(float(b))] for a, b in self.link_losses],
            "completed": bool(self.completed),
            "interrupted": bool(self.interrupted),
            "seed": self.seed,
            "attacker_seed": self.attacker_seed,
            "attacker": self.attacker,
            "attack_set": None if self.attack_set is None else _plain(list(self.attack_set)),
            "baked": bool(self.baked),
            "end": self.end,
            "autopilot": self.autopilot,
            "actuator": self.actuator,
            "connect": self.connect,
            "backend": self.backend,
            "upload": _plain(self.upload),
            "message": self.message,
            "physical_attack": self.physical_attack,
            "physical_changes": [c.to_dict() for c in self.physical_changes],
            "countermeasure": self.countermeasure,
            "countermeasure_changes": [_plain(c.to_dict()) for c in self.countermeasure_changes],
        }
        if events:
            out["events"] = [e.to_dict() for e in self.events]
        if positions:
            out["positions"] = _plain(np.asarray(self.positions, dtype=float).tolist())
            out["truth"] = _plain(np.asarray(self.truth, dtype=float).reshape(-1, 3).tolist())
        return out

    def _edge_nodes(self) -> list[tuple]:
        return [tuple(self.path[i:i + 2]) for i in range(len(self.edges))]


@runtime_checkable
class FlightObserver(Protocol):
    """What a live flight recorder implements (all methods optional in practice: see
    :func:`notify`). Called on the thread running :func:`mission.flight.fly.fly`; keep them short."""

    def on_plan(self, route: Any, sample: Any, mission: Any) -> None: ...
    def on_position(self, t: float, lat: float, lon: float, alt: float) -> None: ...
    def on_stage(self, decision: StageDecision) -> None: ...
    def on_event(self, event: FlightEvent) -> None: ...
    def on_finish(self, result: FlightResult) -> None: ...


class NullObserver:
    """An observer that ignores everything."""

    def on_plan(self, route: Any, sample: Any, mission: Any) -> None:
        pass

    def on_position(self, t: float, lat: float, lon: float, alt: float) -> None:
        pass

    def on_stage(self, decision: StageDecision) -> None:
        pass

    def on_event(self, event: FlightEvent) -> None:
        pass

    def on_finish(self, result: FlightResult) -> None:
        pass


def notify(observer: Any, method: str, *args: Any) -> str | None:
    """Call ``observer.method(*args)`` if it exists; an observer's exception never stops a flight.

    Returns
    -------
    str or None
        One line describing the observer's exception, None if it returned normally.
    """
    if observer is None:
        return None
    fn = getattr(observer, method, None)
    if fn is None:
        return None
    try:
        fn(*args)
    except Exception as exc:  # noqa: BLE001 - a recorder's bug must not crash the vehicle's flight
        return f"observer {method} raised {type(exc).__name__}: {' '.join(str(exc).split())}"
    return None


class Fanout:
    """Tell several flight observers the same thing (printer + recorder)."""

    def __init__(self, observers):
        self._observers = observers

    def __getattr__(self, name):
        def call(*args):
            for o in self._observers:
                fn = getattr(o, name, None)
                if fn is not None:
                    fn(*args)
        return call


#: ``recorder(result, rrd)`` that ``fly(rrd=...)`` uses when none is given: replay's flight
#: recorder registers itself here when :mod:`replay.flight` is imported (the flight room does
#: not import replay).
default_recorder: Any = None
