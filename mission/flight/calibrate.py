"""Stage costs measured in flight (``secure-route calibrate``): fly a test leg in the four stage
conditions and fit the stage-cost matrix S (:mod:`planner.calibrate`, the paper's Section II S,
rows D..ND, columns A..NA).

The flights: a test leg -- ``leg_roadmap(LENGTH_M)``, or each edge of a roadmap reduced to one
stage of it (its length / K_e in the edge's direction, with its share of the climb,
:func:`edge_legs`) -- is flown ``runs`` times in each condition (defend / no-defend x attack /
no-attack) as a one-stage sortie of :func:`mission.flight.fly.fly`, the condition forced:
``defend_policy`` "always" / "never" (not y_k*) and ``attack_policy`` "always" / "never" on the
leg, with the chosen countermeasure (:mod:`mission.flight.countermeasures`; ``relay`` with
``measure=True``) and attack. Every leg starts at the roadmap's start node; with ``connect``
(one vehicle, flown again and again) every other sortie flies its leg back, so the next one
takes off where the leg starts. Each flown stage that is neither missed nor stopped gives a
:class:`planner.calibrate.StageSample` in the condition it was flown in:

- ``time_s`` = the stage's ``duration`` (vehicle s),
- ``energy`` = :func:`planner.calibrate.energy_proxy` (``distance``, ``duration``, ``climb``),
- ``cross_track_m`` = ``cross_track_mean`` (the *true* track's mean distance from the leg),
- ``undetected_s`` = ``undetected_seconds`` (attacked and not yet detected),

and :func:`planner.calibrate.fit_stage_cost` gives S with its confidence interval.

How the components arise on the embedded vehicle (``secure-route sim`` physics, with
``gnss-crosscheck``: :mod:`mission.vehicle.gnss`; :func:`expected_stage_cost` computes the S
they imply): a leg of ``L`` m at cruise speed ``v`` takes ``L / v`` and costs ``L v`` of energy;
*defend* flies at ``defend_speed_factor`` ``f`` x ``v`` while the countermeasure is on (the
Vehicle option), so a defended stage takes ``L / (f v)`` and costs ``f L v``; *attack* glitches
receiver 1 by the ``--glitch-offset``: the EKF takes it after ``reject_timeout`` s of rejected
fixes (0: at the first fix) and the controller follows the estimate with ``settle_tau``, so the
true track leaves the leg by the offset's cross-leg part ``g`` (``g (1 - exp(-t / settle_tau))``
after the EKF took it); the undetected time is the whole stage without defence, and the
detector's latency with it: the ``dwell`` plus the sampling of its inputs (the first glitched
fix comes up to one stream interval after the glitch; the dwell ends on a sample), then the
vehicle is switched to receiver 2 and the countermeasure goes off (the stopping state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from planner.calibrate import (CELLS, Calibration, StageSample, energy_proxy, fit_stage_cost,
                               latency_adjusted)
from planner.errors import MissionError, RoadmapError, SecureRouteError

__all__ = ["CONDITIONS", "DEFAULT_ORIGIN", "leg_roadmap", "edge_legs", "stage_components",
           "stage_sample", "flight_cost",
           "CalibrationFlights", "calibration_flights", "calibrate", "expected_stage_cost",
           "latency_fraction", "latency_adjusted", "costs_document", "write_json_atomic"]

#: the four stage conditions (defend, attack), in the order of S's cells
CONDITIONS = CELLS
#: ArduPilot SITL's CMAC field: where a ``--leg`` starts (lat, lon, alt AMSL)
DEFAULT_ORIGIN = (-35.363262, 149.165237, 584.0)
_PLACEHOLDER = [[1.0, 1.0], [1.0, 1.0]]      # the leg's own S: unused, the policies are forced
#: the embedded vehicle's options for calibration sorties (the user's win): pre-arm checks that
#: pass after 1 simulated s instead of ArduCopter's 41.6, a short boot
EMBEDDED_DEFAULTS = {"prearm_seconds": 1.0, "boot_seconds": 0.1}


def _cell(cond: tuple) -> str:
    return f"{'D' if cond[0] else 'ND'},{'A' if cond[1] else 'NA'}"


def leg_roadmap(length_m: float, *, heading_deg: float = 90.0, altitude: float = 20.0,
                climb_m: float = 0.0, origin: Sequence[float] = DEFAULT_ORIGIN,
                name: str = "leg") -> Any:
    """A two-node roadmap ``A -> B``: one stage of ``length_m`` m towards ``heading_deg``
    (from north, clockwise; 90 = east) at ``altitude`` m above ``origin``, ``climb_m`` up."""
    if not (isinstance(length_m, (int, float)) and math.isfinite(length_m) and length_m > 0):
        raise RoadmapError(f"must be a length in metres > 0, got {length_m!r}", field="leg")
    from planner.roadmap import roadmap_from_dict

    h = math.radians(float(heading_deg))
    east, north = length_m * math.sin(h), length_m * math.cos(h)
    return roadmap_from_dict({
        "name": name, "origin": dict(zip(("lat", "lon", "alt"), map(float, origin))),
        "altitude": float(altitude), "stage_cost": _PLACEHOLDER, "start": "A", "goal": "B",
        "directed": True,
        "nodes": [{"id": "A", "east": 0.0, "north": 0.0, "alt": float(altitude)},
                  {"id": "B", "east": round(east, 6), "north": round(north, 6),
                   "alt": float(altitude) + float(climb_m)}],
        "edges": [{"from": "A", "to": "B", "stages": 1}]})


def _reverse(leg: Any) -> Any:
    """The same leg flown back (B -> A): the next sortie on one vehicle starts where it ends."""
    from planner.roadmap import roadmap_from_dict

    d = leg.to_dict()
    d.update(start=d["goal"], goal=d["start"])
    d["edges"] = [{"from": "B", "to": "A", "stages": 1}]
    return roadmap_from_dict(d)


def edge_legs(roadmap: Any) -> list[Any]:
    """One test leg per edge of ``roadmap``: one stage of it (length / K_e in the edge's
    direction, climb / K_e), starting at the roadmap's start node, at its altitude."""
    rm = roadmap
    s = int(rm.start)
    legs = []
    for e in range(rm.n_edges):
        t, h, k = int(rm.tail[e]), int(rm.head[e]), int(rm.stages[e])
        de, dn = (rm.east[h] - rm.east[t]) / k, (rm.north[h] - rm.north[t]) / k
        length = math.hypot(de, dn)
        if length <= 0:
            continue
        heading = math.degrees(math.atan2(de, dn)) % 360.0
        lat, lon = float(rm.lat[s]), float(rm.lon[s])
        legs.append(leg_roadmap(length, heading_deg=heading, altitude=float(rm.alt[s]),
                                climb_m=float(rm.alt[h] - rm.alt[t]) / k,
                                origin=(lat, lon, float(rm.origin[2])),
                                name=f"{rm.name} {rm.edge_nodes(e)[0]}-{rm.edge_nodes(e)[1]}"))
    if not legs:
        raise RoadmapError("has no edge of non-zero length to calibrate on", path=rm.source_path)
    return legs


def stage_components(d: Any) -> dict | None:
    """The cost components (:data:`planner.calibrate.COMPONENTS`) of one flown stage
    (module docstring); None for a missed stage or one without measured components."""
    if d.missed or not d.closed:
        return None
    comp = {"time_s": float(d.duration),
            "energy": energy_proxy(d.distance, d.duration, d.climb),
            "cross_track_m": float(d.cross_track_mean),
            "undetected_s": float(d.undetected_seconds)}
    return comp if all(math.isfinite(v) for v in comp.values()) else None


def stage_sample(d: Any) -> StageSample | None:
    """The :class:`StageSample` of one flown stage in the condition it was flown in; None for a
    missed or stopped stage (after the stopping state it is no stage-game cell) or one without
    measured components."""
    comp = stage_components(d) if not d.stopped else None
    return None if comp is None else StageSample(bool(d.defend or d.detected), bool(d.attack),
                                                 comp)


def flight_cost(result: Any, weights: Any = None) -> float:
    """A sortie's measured cost: the cost model (:func:`planner.calibrate.stage_cost_of`) summed
    over every flown stage of its path, stopped ones included (they are flown: with
    ``stop="mobility"`` the planner counts them as S[ND, NA]); NaN if a stage has no measured
    components (e.g. ``relay`` without ``measure``)."""
    from planner.calibrate import stage_cost_of

    total = 0.0
    for d in result.stages:
        comp = stage_components(d)
        if comp is None:
            return math.nan
        total += stage_cost_of(comp, weights)
    return float(total)


@dataclass(frozen=True)
class CalibrationFlights:
    """The calibration sorties: every stage sample, and one summary row per sortie."""

    samples: tuple
    flights: tuple = ()                    # dicts: condition, leg, seed, completed, ...
    countermeasure: str = "relay"
    attack: str | None = None
    latencies: tuple = field(default=())   # measured detection latencies (vehicle s)
    results: tuple = field(default=(), repr=False)    # the FlightResults, in flight order

    def fit(self, weights: Any = None, confidence: float = 0.95) -> Calibration:
        """S and its confidence interval (:func:`planner.calibrate.fit_stage_cost`)."""
        return fit_stage_cost(self.samples, weights=weights, confidence=confidence)


def _attack_name(countermeasure: Any, attack: str | None) -> str | None:
    from mission.flight.countermeasures import make_countermeasure
    from mission.flight.physical_attack import PHYSICAL_ATTACKS

    cm = make_countermeasure(countermeasure)
    if attack in (None, "", "none", "booked"):
        if not cm.booked and attack is not None:
            raise MissionError(f"--attack {attack}: {cm.name} measures its detection of a "
                               f"{cm.physical_attack} attack; use --attack {cm.physical_attack}")
        return None if cm.booked else cm.physical_attack
    if attack not in PHYSICAL_ATTACKS:
        raise MissionError(f"--attack {attack!r}: use none or {' or '.join(PHYSICAL_ATTACKS)}")
    return attack


def _fresh_countermeasure(spec: Any) -> Any:
    """A new plugin instance per sortie (they keep state): from a registered name (``relay``
    measuring its stages) or a factory (a class, or a callable returning an instance)."""
    from mission.flight.countermeasures import Relay, make_countermeasure

    if spec == "relay":
        return Relay(measure=True)
    return spec() if callable(spec) else make_countermeasure(spec)


def _summary(i: int, cond: tuple, leg: Any, seed: int, result: Any) -> dict:
    st = [s for s in result.stages if not s.missed]
    first = st[0] if st else None
    def get(k: str) -> float | None:      # JSON-ready: NaN (unknown) as None
        v = float(getattr(first, k)) if first is not None else math.nan
        return v if math.isfinite(v) else None

    return {"sortie": i, "cell": _cell(cond), "leg": leg.name, "seed": seed,
            "completed": bool(result.completed), "detected": bool(first and first.detected),
            "duration": get("duration"), "distance": get("distance"),
            "cross_track_mean": get("cross_track_mean"),
            "undetected_seconds": get("undetected_seconds"),
            "detection_latency": get("detection_latency"), "message": result.message}


def calibration_flights(roadmap_or_leg: Any, *, countermeasure: Any = "relay",
                        attack: str | None = None, runs: int = 5, seed: int = 0,
                        connect: str | None = None, speedup: float | None = None,
                        glitch_offset: Any = (30.0, 30.0), vehicle_options: dict | None = None,
                        altitude: float = 20.0, fly_options: dict | None = None,
                        on_flight: Callable[[dict], None] | None = None) -> CalibrationFlights:
    """Fly the calibration sorties (module docstring) and collect their stage samples.

    Parameters
    ----------
    roadmap_or_leg : a leg length in metres (:func:`leg_roadmap`), a Roadmap or a roadmap file
        (its edges, :func:`edge_legs`)
    countermeasure : a registered name (:mod:`mission.flight.countermeasures`) or a factory of
        fresh instances (e.g. ``lambda: GnssCrosscheck(dwell=2.0)``)
    attack : "gps-glitch" (physical) or None / "none" (abstract); default the countermeasure's
    runs : sorties per condition (>= 2: one gives no interval); seed : sortie i flies seed + i
    connect, speedup, glitch_offset, vehicle_options : as for :func:`mission.flight.fly.fly`
    fly_options : more keywords for :func:`~mission.flight.fly.fly` (e.g. ``timeout``)
    on_flight : called with each sortie's summary row as it lands

    Raises
    ------
    RoadmapError, MissionError
        Bad leg, roadmap, countermeasure, attack or runs (one line).
    """
    from mission.flight.fly import fly

    if not (isinstance(runs, int) and runs >= 2):
        raise MissionError(f"--runs {runs!r}: give at least 2 sorties per condition")
    probe = _fresh_countermeasure(countermeasure)
    physical = _attack_name(probe, attack)
    legs = _legs(roadmap_or_leg, altitude)
    if connect is None:          # the embedded vehicle: no 41.6 s pre-arm wait per sortie
        vehicle_options = {**EMBEDDED_DEFAULTS, **dict(vehicle_options or {})}
    samples, flights, lat, results = [], [], [], []
    i = 0
    for run in range(runs):
        for cond in CONDITIONS:
            leg = legs[run % len(legs)]
            flown = _reverse(leg) if connect is not None and i % 2 else leg
            s = int(seed) + i
            result = fly(flown, seed=s, attacker_seed=s, connect=connect, speedup=speedup,
                         countermeasure=_fresh_countermeasure(countermeasure),
                         physical_attack=physical, glitch_offset=glitch_offset,
                         attack_edge=(flown.node_ids[flown.start], flown.node_ids[flown.goal]),
                         attack_policy="always" if cond[1] else "never",
                         defend_policy="always" if cond[0] else "never",
                         vehicle_options=vehicle_options, **dict(fly_options or {}))
            for d in result.stages:
                smp = stage_sample(d)
                if smp is None and not (d.missed or d.stopped):
                    raise MissionError(f"countermeasure {probe.name} records no cost components "
                                       "(relay: Relay(measure=True))")
                if smp is not None:
                    samples.append(smp)
                    if math.isfinite(d.detection_latency):
                        lat.append(float(d.detection_latency))
            if not result.completed:
                raise SecureRouteError(f"calibration sortie {i} ({_cell(cond)}, seed {s}) did "
                                       f"not complete: {result.message}")
            results.append(result)
            row = _summary(i, cond, flown, s, result)
            flights.append(row)
            if on_flight is not None:
                on_flight(row)
            i += 1
    return CalibrationFlights(tuple(samples), tuple(flights), probe.name, physical, tuple(lat),
                              tuple(results))


def _legs(roadmap_or_leg: Any, altitude: float) -> list[Any]:
    if isinstance(roadmap_or_leg, (int, float)) and not isinstance(roadmap_or_leg, bool):
        return [leg_roadmap(float(roadmap_or_leg), altitude=altitude)]
    from planner.roadmap import Roadmap, load_roadmap

    rm = roadmap_or_leg if isinstance(roadmap_or_leg, Roadmap) else load_roadmap(roadmap_or_leg)
    return edge_legs(rm)


def calibrate(roadmap_or_leg: Any, *, weights: Any = None, confidence: float = 0.95,
              **kwargs: Any) -> Calibration:
    """Fly the calibration sorties and fit S (:func:`calibration_flights`, then
    :func:`planner.calibrate.fit_stage_cost`); the :class:`~planner.calibrate.Calibration`'s
    ``to_dict()`` is the ``costs.json`` contract."""
    return calibration_flights(roadmap_or_leg, **kwargs).fit(weights, confidence)


def _stage_track(L: float, v: float, f: float, on: tuple, glitch: tuple, t_r: float,
                 t_s: float, tau_s: float, dt: float = 1e-3) -> tuple[float, float, float]:
    """(T, distance, mean |cross-track|) of one leg: speed ``f v`` while ``on[0] <= t < on[1]``;
    the estimate holds the (along, cross) glitch from ``t_r`` to ``t_s`` and the true track
    follows it with time constant ``tau_s`` (truth = reference - c)."""
    T_max = L / (v * min(f, 1.0)) + 1.0
    t = np.arange(0.0, T_max, dt)
    speed = np.where((t >= on[0]) & (t < on[1]), f * v, v)
    T = float(np.interp(L, np.cumsum(speed) * dt, t + dt))
    rise = np.where(t >= t_r, 1.0 - np.exp(-np.clip(t - t_r, 0, None) / tau_s), 0.0)
    held = 1.0 - math.exp(-max(t_s - t_r, 0.0) / tau_s) if t_s > t_r else 0.0
    shape = np.where(t < t_s, rise, held * np.exp(-np.clip(t - t_s, 0, None) / tau_s))
    keep = t < T
    c = np.outer(shape[keep], glitch)
    vel = np.column_stack((speed[keep], np.zeros(keep.sum()))) - np.gradient(c, dt, axis=0)
    return T, float(np.hypot(*vel.T).sum() * dt), float(np.abs(c[:, 1]).sum() * dt / T)


def expected_stage_cost(leg_m: float, *, cruise: float = 10.0, defend_speed_factor: float = 1.0,
                        glitch: tuple = (0.0, 0.0), gnss: Any = None, detection_latency: float,
                        switch_latency: float = 0.0, attack_latency: float = 0.0,
                        weights: Any = None) -> tuple[np.ndarray, dict]:
    """The S the embedded vehicle's physics implies for a level leg (module docstring), and the
    components of each cell ("D,A" -> {time_s, energy, cross_track_m, undetected_s}).

    ``glitch`` = the offset (along the leg, across it) in m; ``gnss`` the
    :class:`mission.vehicle.gnss.GnssOptions` (settle_tau, reject_timeout, rate_hz; noise is
    not modelled: use 0); the latencies (vehicle s) are what the link adds and the physics does
    not set: the detector's (the dwell plus its sampling), the stage start -> countermeasure
    on, and the stage start -> glitch set. A fix comes on average half a fix interval after an
    event; with ``reject_timeout`` 0 the EKF takes the glitch at the first fix.
    """
    from planner.calibrate import stage_cost_of
    from mission.vehicle.gnss import gnss_options

    o = gnss_options(gnss if gnss is not None else {})
    L, v, f, g = float(leg_m), float(cruise), float(defend_speed_factor), tuple(map(float, glitch))
    h, tau, ds, da = 1.0 / o.rate_hz, float(detection_latency), switch_latency, attack_latency
    t_r = da + h / 2 + math.ceil(o.reject_timeout / h - 1e-9) * h   # the EKF took the glitch
    t_d = da + tau
    t_s = t_d + h / 2                         # the estimate switched to the healthy receiver
    cells = {"D,A": ((ds, t_d), t_r if t_r < t_s else math.inf, t_s, tau),
             "D,NA": ((ds, math.inf), math.inf, math.inf, 0.0),
             "ND,A": ((0.0, 0.0), t_r, math.inf, None),
             "ND,NA": ((0.0, 0.0), math.inf, math.inf, 0.0)}
    S, comps = np.zeros((2, 2)), {}
    for (i, j), name in zip(((0, 0), (0, 1), (1, 0), (1, 1)), cells):
        on, tr, ts, und = cells[name]
        T, dist, cross = _stage_track(L, v, f, on, g, tr, ts, o.settle_tau)
        comps[name] = {"time_s": T, "energy": energy_proxy(dist, T, 0.0), "cross_track_m": cross,
                       "undetected_s": T - da if und is None else und}
        S[i, j] = stage_cost_of(comps[name], weights)
    return S, comps


def costs_document(calibration: Calibration, flights: CalibrationFlights | None = None) -> dict:
    """The ``costs.json`` object: :meth:`Calibration.to_dict` (the contract) plus what was flown
    (countermeasure, attack, sorties)."""
    out = calibration.to_dict()
    if flights is not None:
        out.update(countermeasure=flights.countermeasure, attack=flights.attack,
                   sorties=len(flights.flights))
    return out


def write_json_atomic(path: str, data: dict) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file in the same folder renamed
    over it (``os.replace``): never a half-written costs.json, nothing left on an error."""
    import json
    import os
    import tempfile

    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".costs-", suffix=".json", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=1)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def latency_fraction(calibration: Calibration) -> float:
    """``f = mean tau / T_stage`` of a calibration (its defended attacked stages' mean time
    undetected over the mean stage time), clipped to [0, 1]: the argument of
    :func:`planner.calibrate.latency_adjusted`."""
    tau, T = calibration.detection_latency_s, calibration.stage_time_s
    if tau is None or not T:
        return 0.0
    return float(min(1.0, max(0.0, tau / T)))
