"""Stage-cost matrices measured in flight: the cost model and its fit (``secure-route calibrate``).

The paper takes the stage cost matrix S (Section II, the attacker's payoff per stage, rows
D..ND, columns A..NA) as given. Here it is *measured*: a test leg is flown in the four stage
conditions (defend / no-defend x attack / no-attack) and each flown stage yields cost
components; the cost model turns them into one number per stage,

    c = w_time * time_s + w_energy * energy + w_track * cross_track_m + w_undetected * undetected_s

(:data:`DEFAULT_WEIGHTS`, user weights override them), and each cell of S is the mean of ``c``
over the stages flown in that condition, with a Student-t confidence interval (independent
stages; the interval is that of the mean). The components:

- ``time_s``: wall time of the stage (the mobility cost: a countermeasure that slows the
  vehicle shows here);
- ``energy``: an energy proxy, the integral of ``speed^2 + k * max(climb, 0) * g`` over the stage
  (kinetic work plus climbing against gravity, per unit mass, as flight-time models use);
  :func:`energy_proxy` computes it from what a flight records per stage (horizontal distance,
  duration, metres climbed): at constant speed ``v = distance / duration`` the first term is
  ``v^2 * duration = distance^2 / duration`` (a lower bound when the speed varies), the second
  ``k * g * climb`` (``k`` = 1 s, so both terms are m^2/s);
- ``cross_track_m``: the mean absolute cross-track deviation of the true track from the planned
  leg (what a spoofer achieves);
- ``undetected_s``: seconds the stage was under attack before the countermeasure detected it
  (the whole stage under attack when it never did).

:func:`latency_adjusted` is the model correction for a detector with latency: a stage that is
defended and attacked is detected only ``tau`` seconds into it, so that stage costs the
fraction ``f = tau / T_stage`` of the undefended attacked cell on top of the defended one:
``S'[D, A] = S[D, A] + f * (S[ND, A] - S[D, A])``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from .errors import RoadmapError

__all__ = ["COMPONENTS", "DEFAULT_WEIGHTS", "StageSample", "Calibration", "stage_cost_of",
           "fit_stage_cost", "latency_adjusted", "calibration_from_dict", "energy_proxy",
           "GRAVITY", "load_costs", "read_costs", "with_stage_cost"]

COMPONENTS = ("time_s", "energy", "cross_track_m", "undetected_s")
#: default weights of the cost model: 1 per second flown, 0.01 per unit of the energy proxy
#: (a 10 m/s stage of 10 s is ~1000: about 10 s of flying), 2 per metre off track, 10 per second
#: under an undetected attack (an undetected spoofer is what the countermeasure is for)
DEFAULT_WEIGHTS = {"time_s": 1.0, "energy": 0.01, "cross_track_m": 2.0, "undetected_s": 10.0}
CELLS = ((True, True), (True, False), (False, True), (False, False))   # (defend, attack) -> S[i, j]
GRAVITY = 9.80665    # m/s^2, standard gravity


def energy_proxy(distance_m: float, duration_s: float, climb_m: float = 0.0, *,
                 k: float = 1.0) -> float:
    """The ``energy`` component of a stage flown at constant speed (module docstring):
    ``distance^2 / duration + k * g * max(climb, 0)``; NaN when an input is unknown, 0 for a
    stage of no duration."""
    d, t, c = float(distance_m), float(duration_s), float(climb_m)
    if not all(math.isfinite(x) for x in (d, t, c, k)):
        return math.nan
    return (d * d / t if t > 0 else 0.0) + float(k) * GRAVITY * max(c, 0.0)


@dataclass(frozen=True)
class StageSample:
    """One flown stage: its condition and its measured cost components."""

    defend: bool
    attack: bool
    components: Mapping[str, float]


@dataclass(frozen=True)
class Calibration:
    """A fitted 2 x 2 stage-cost matrix (rows D, ND; columns A, NA) with its confidence band."""

    stage_cost: np.ndarray
    low: np.ndarray
    high: np.ndarray
    runs: np.ndarray
    weights: dict
    confidence: float
    components: dict = field(default_factory=dict)   # "D,A" -> {component: mean}
    detection_latency_s: float | None = None          # mean tau over defended attacked stages
    stage_time_s: float | None = None                 # mean T_stage over all stages

    def to_dict(self) -> dict:
        """The ``costs.json`` contract (``stage_cost`` plugs into a roadmap as is)."""
        return {"stage_cost": self.stage_cost.tolist(), "ci_low": self.low.tolist(),
                "ci_high": self.high.tolist(), "runs": self.runs.tolist(),
                "confidence": self.confidence, "weights": dict(self.weights),
                "components": self.components,
                "detection_latency_s": self.detection_latency_s,
                "stage_time_s": self.stage_time_s}


def _weights(weights: Mapping[str, float] | None) -> dict:
    w = dict(DEFAULT_WEIGHTS)
    for k, v in (weights or {}).items():
        if k not in COMPONENTS:
            raise RoadmapError(f"unknown cost component {k!r}; known: {', '.join(COMPONENTS)}",
                               field="weights")
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise RoadmapError(f"must be a finite number >= 0, got {v!r}", field=f"weights.{k}")
        w[k] = float(v)
    return w


def stage_cost_of(components: Mapping[str, float], weights: Mapping[str, float] | None = None
                  ) -> float:
    """The cost model: ``sum_c w_c * x_c`` over :data:`COMPONENTS` (missing components are 0)."""
    w = _weights(weights)
    return float(sum(w[c] * float(components.get(c, 0.0)) for c in COMPONENTS))


def _t_quantile(q: float, dof: int) -> float:
    from scipy.stats import t

    return float(t.ppf(q, dof))


def fit_stage_cost(samples: Iterable[StageSample], *, weights: Mapping[str, float] | None = None,
                   confidence: float = 0.95) -> Calibration:
    """Fit S from flown stages: per cell the mean cost and its Student-t confidence interval.

    Every cell needs at least two stages (one gives no interval). The fitted S is the measured
    replacement of the paper's given stage-cost matrix (Section II).
    """
    w = _weights(weights)
    if not 0.0 < confidence < 1.0:
        raise RoadmapError(f"must be in (0, 1), got {confidence!r}", field="confidence")
    by_cell: dict[tuple, list[StageSample]] = {c: [] for c in CELLS}
    for s in samples:
        by_cell[(bool(s.defend), bool(s.attack))].append(s)
    S, lo, hi, n = (np.zeros((2, 2)) for _ in range(4))
    comps: dict[str, dict] = {}
    for (d, a), group in by_cell.items():
        i, j = (0 if d else 1), (0 if a else 1)
        name = f"{'D' if d else 'ND'},{'A' if a else 'NA'}"
        if len(group) < 2:
            raise RoadmapError(f"needs at least 2 flown stages, got {len(group)}",
                               field=f"cell {name}")
        c = np.array([stage_cost_of(s.components, w) for s in group])
        half = _t_quantile(0.5 + confidence / 2, len(c) - 1) * c.std(ddof=1) / math.sqrt(len(c))
        S[i, j], lo[i, j], hi[i, j], n[i, j] = c.mean(), c.mean() - half, c.mean() + half, len(c)
        comps[name] = {k: float(np.mean([s.components.get(k, 0.0) for s in group]))
                       for k in COMPONENTS}
    da = [s.components.get("undetected_s", 0.0) for s in by_cell[(True, True)]]
    times = [s.components.get("time_s", 0.0) for g in by_cell.values() for s in g]
    return Calibration(stage_cost=S, low=lo, high=hi, runs=n.astype(int), weights=w,
                       confidence=float(confidence), components=comps,
                       detection_latency_s=float(np.mean(da)) if da else None,
                       stage_time_s=float(np.mean(times)) if times else None)


def latency_adjusted(stage_cost, fraction: float) -> np.ndarray:
    """``S'[D, A] = S[D, A] + f (S[ND, A] - S[D, A])``: a defended attacked stage detected only
    ``f = tau / T_stage`` into it pays that fraction of the undefended attack (f in [0, 1])."""
    S = np.array(stage_cost, dtype=float)          # a copy; (m, n) or time-varying (K, m, n)
    f = float(fraction)
    if not 0.0 <= f <= 1.0:
        raise RoadmapError(f"must be in [0, 1], got {fraction!r}", field="latency fraction")
    S[..., 0, 0] = S[..., 0, 0] + f * (S[..., -1, 0] - S[..., 0, 0])
    return S


def calibration_from_dict(data, path: str | None = None) -> np.ndarray:
    """The stage-cost matrix of a ``costs.json`` object (its ``stage_cost``), validated."""
    from .roadmap_schema import parse_stage_cost

    if type(data) is not dict or "stage_cost" not in data:
        raise RoadmapError("must be a costs.json object with a 'stage_cost' key "
                           "(written by secure-route calibrate)", path=path)
    return parse_stage_cost(data["stage_cost"], "stage_cost", path)


def _read_json(path, what: str):
    import os

    from .jsonio import JSONDecodeError, loads

    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise RoadmapError(f"{what} not found", path=name) from None
    except OSError as err:
        raise RoadmapError(f"cannot read {what}: {err.strerror}", path=name) from None
    try:
        return loads(raw)
    except JSONDecodeError as err:
        raise RoadmapError(f"malformed JSON at line {err.lineno} column {err.colno}: {err.msg}",
                           path=name) from None
    except UnicodeDecodeError as err:
        raise RoadmapError(f"not UTF-8 text ({err.reason} at byte {err.start})",
                           path=name) from None


def read_costs(path) -> dict:
    """A ``costs.json`` file as written by ``secure-route calibrate`` (its ``stage_cost`` checked;
    ``weights`` are the cost model's)."""
    import os

    data = _read_json(path, "costs file")
    calibration_from_dict(data, os.fspath(path))
    return data


def load_costs(path) -> np.ndarray:
    """The stage-cost matrix of a ``costs.json`` file (``plan --stage-cost-from``)."""
    import os

    return calibration_from_dict(_read_json(path, "costs file"), os.fspath(path))


def with_stage_cost(roadmap_or_path, stage_cost):
    """The roadmap with ``stage_cost`` as its top-level stage cost: edges with their own
    ``stage_cost`` keep it, the others get the measured one (``--stage-cost-from``). A path is
    read as written (so "their own" is what the file says); a Roadmap goes through its
    ``to_dict()`` (where the most used spec is the top-level one)."""
    import os

    from .roadmap import Roadmap, roadmap_from_dict

    S = np.asarray(stage_cost, dtype=float).tolist()
    if isinstance(roadmap_or_path, Roadmap):
        data, name = roadmap_or_path.to_dict(), roadmap_or_path.source_path
    else:
        name = os.fspath(roadmap_or_path)
        data = _read_json(name, "file")
        if type(data) is not dict:
            return roadmap_from_dict(data, path=name)     # its own one-line error
    return roadmap_from_dict({**data, "stage_cost": S}, path=name)
