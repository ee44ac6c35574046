"""Measured cost components of one stage, from what the ground station saw during it.

:func:`stage_measures` gives, for a closing :class:`~mission.flight.records.StageDecision`
(the :data:`COST_COMPONENTS`, NaN where unknown):

- ``attack_start`` / ``attack_end`` / ``detected_at``: flight time (wall s since the start, the
  record's ``t``) when the attack began (the physical glitch written, else the ATTACK report),
  ended (glitch cleared, else the detection, else the stage's end) and was detected;
- ``detection_latency``: *vehicle* seconds from the attack's start to its detection, and
  ``undetected_seconds`` the vehicle seconds it ran undetected (wall seconds times the
  scheduler's measured vehicle clock rate, so the numbers do not depend on the speed-up);
- ``cross_track`` / ``cross_track_mean``: the largest / mean horizontal distance (m) of the
  *true* position (SIMSTATE, where the vehicle sends it; else the estimate of
  GLOBAL_POSITION_INT) from the planned leg (the previous NAV waypoint -> the stage's);
- ``position_error``: the largest horizontal distance (m) between the true and the estimated
  position (NaN without SIMSTATE);
- ``duration``, ``distance``, ``climb``, ``on_seconds``: vehicle seconds of the stage, metres
  flown horizontally, metres climbed (the energy proxy's inputs,
  :func:`planner.calibrate.energy_proxy`) and vehicle seconds the countermeasure was on. The
  distance is the sampled track's length scaled from the samples' time span to the stage's
  (at a high speed-up positions arrive ~1 s of vehicle time apart); the climb is the
  least-squares slope of the estimate's altitude times the stage's time (a stage is a
  straight leg, so its altitude is linear in time; summing every positive step of a noisy
  altitude would add about a noise sigma per sample).

Pure bookkeeping on flat local metres (the stage's legs are short); no I/O.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mission.link.items import is_nav_command

__all__ = ["COST_COMPONENTS", "stage_measures", "leg_distance"]

COST_COMPONENTS = ("attack_start", "attack_end", "detected_at", "detection_latency",
                   "undetected_seconds", "cross_track", "cross_track_mean", "position_error",
                   "duration", "distance", "climb", "on_seconds")
_DEG = math.pi / 180.0 * 6378137.0
_NAN = math.nan


def leg_distance(points: np.ndarray, a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    """Horizontal distances (m) of (N, 2) ``points`` to the segment ``a -> b`` (local metres)."""
    p, a, b = np.asarray(points, dtype=float).reshape(-1, 2), np.asarray(a), np.asarray(b)
    ab = b - a
    n2 = float(ab @ ab)
    s = np.zeros(len(p)) if n2 == 0 else np.clip(((p - a) @ ab) / n2, 0.0, 1.0)
    return np.hypot(*(p - a - s[:, None] * ab).T)


def _events(host: Any, seq: int) -> tuple[float, float]:
    att = det = _NAN
    for e in host.events:
        if e.seq == seq and e.kind == "ATTACK" and not math.isfinite(att):
            att = float(e.t)
        elif e.seq == seq and e.kind == "DETECTED" and not math.isfinite(det):
            det = float(e.t)
    return att, det


def _attack_times(d: Any, host: Any, glitch: Any, now: float) -> tuple[float, float, float]:
    start, det = _events(host, d.seq)
    if not math.isfinite(start):
        return _NAN, _NAN, det
    changes = list(getattr(glitch, "changes", ()) or ())
    on = [c.t for c in changes if c.on and c.ok and c.seq == d.seq]
    if on:
        start = float(on[0])
    off = [c.t for c in changes if not c.on and c.t >= start]
    end = float(off[0]) if off and off[0] <= now else (det if math.isfinite(det) else now)
    if not on and math.isfinite(det):
        end = min(end, det)
    return start, end, det


def _leg(mission: Any, seq: int) -> tuple[Any, Any]:
    prev = next((it for it in reversed(mission.items[:seq]) if is_nav_command(it.command)
                 and (it.x or it.y)), None)
    return prev, mission.items[seq]


def _on_seconds(switches: list, t_open: float, t_close: float) -> float:
    total, state, since = 0.0, False, t_open
    for t, on in sorted(switches):
        t = min(max(t, t_open), t_close)
        if state:
            total += t - since
        state, since = on, t
    return total + (t_close - since if state else 0.0)


def _geometry(d: Any, host: Any, truth: list, t_open: float, t_close: float) -> dict:
    out = dict(cross_track=_NAN, cross_track_mean=_NAN, position_error=_NAN, distance=_NAN,
               climb=_NAN)
    est = np.asarray([p for p in host.positions if t_open <= p[0] <= t_close],
                     dtype=float).reshape(-1, 4)
    tru = np.asarray([p for p in truth if t_open <= p[0] <= t_close], dtype=float).reshape(-1, 3)
    prev, end = _leg(host.mission, d.seq)
    if not len(est) and not len(tru):
        return out
    lat0, lon0 = (end.x / 1e7, end.y / 1e7)
    k = math.cos(math.radians(lat0)) * _DEG
    local = lambda lat, lon: np.column_stack(((np.asarray(lon) - lon0) * k,   # noqa: E731
                                              (np.asarray(lat) - lat0) * _DEG))
    track = local(tru[:, 1], tru[:, 2]) if len(tru) else local(est[:, 1], est[:, 2])
    if prev is not None:
        a = local([prev.x / 1e7], [prev.y / 1e7])[0]
        dist = leg_distance(track, tuple(a), (0.0, 0.0))
        out.update(cross_track=float(dist.max()), cross_track_mean=float(dist.mean()))
    times = tru[:, 0] if len(tru) else est[:, 0]
    out["distance"] = _scaled(float(np.hypot(*np.diff(track, axis=0).T).sum()) if len(track) > 1
                              else 0.0, times, t_close - t_open)
    if len(est) > 2 and est[-1, 0] > est[0, 0]:   # a straight leg: altitude linear in time
        out["climb"] = max(0.0, float(np.polyfit(est[:, 0], est[:, 3], 1)[0]) * (t_close - t_open))
    elif len(est):
        out["climb"] = 0.0
    if len(tru) and len(est):          # the estimate interpolated at the truth's arrivals
        at = local(np.interp(tru[:, 0], est[:, 0], est[:, 1]),
                   np.interp(tru[:, 0], est[:, 0], est[:, 2]))
        out["position_error"] = float(np.hypot(*(at - track).T).max())
    return out


def _scaled(length: float, times: np.ndarray, span: float) -> float:
    """A path length over the sampled times scaled to the stage's whole ``span`` (the samples
    start after the stage opened and end before it closed: up to a sample interval each)."""
    sampled = float(times[-1] - times[0]) if len(times) > 1 else 0.0
    return length * span / sampled if sampled > 0 and span > sampled else length


def stage_measures(d: Any, host: Any, switches: list, truth: list, glitch: Any = None) -> dict:
    """The :data:`COST_COMPONENTS` of stage ``d`` closing now on scheduler ``host`` (module
    docstring); ``switches`` (t, on) of the countermeasure, ``truth`` (t, lat, lon) samples,
    ``glitch`` the physical attack (its ``changes``), if any. A missed stage gets none."""
    if d.missed:
        return {}
    now = float(host.now())
    rate = float(host.clock_rate) if host.clock_rate > 0 else 1.0
    start, end, det = _attack_times(d, host, glitch, now)
    lat = (det - start) * rate if math.isfinite(start) and math.isfinite(det) else _NAN
    undetected = 0.0
    if math.isfinite(start):
        undetected = max(0.0, (min(end, det) if math.isfinite(det) else end) - start) * rate
    out = dict(attack_start=start, attack_end=end, detected_at=det, detection_latency=lat,
               undetected_seconds=undetected, duration=(now - float(d.t)) * rate,
               on_seconds=_on_seconds(switches, float(d.t), now) * rate)
    out.update(_geometry(d, host, truth, float(d.t), now))
    return out
