"""Stage costs from threats: each edge's time-varying S^1..S^K_e (Section II's edge-games).

An edge of length l gets ``K_e = max(1, ceil(l / stage_length))`` stages. Stage k is judged at
its midpoint; a threat i (site c_i, reach r_i, strength a_i) whose reach covers it exposes it by

    x_i = a_i * (r_i / max(d_i, r_i / 10)) ** p        if d_i = |midpoint - c_i| <= r_i, else 0

(the inverse-power law of the threat-roadmap literature: p = 2 a jammer's received power,
p = 4 a radar's echo; the distance is floored at a tenth of the reach so a stage over the
site stays finite). With the base matrix S (rows defend..., no-defend; columns attack...,
no-attack) the stage matrix is

- out of every threat's reach (x = 0): S with its attack columns set equal to its no-attack
  column. The attacker then gains nothing by attacking (an attack can only trigger the stop),
  so the edge-game gives w_e = m_e and the meta-game never attacks such an edge (delta_e = 0
  is not a candidate in ``planner.flow`` / ``planner.double_oracle``): *not attackable*;
- threats without their own matrix: their exposures add, ``x = sum_i x_i``, and the attack
  columns of S are scaled by ``(1 + x)``;
- a threat with its own ``stage_cost`` S_i: S_i with its attack columns scaled by ``(1 + x_i)``;
  several threats at one stage combine by the elementwise maximum of their matrices (the
  worst attacker there sets each cell).

Every matrix must have attack columns >= its no-attack column >= 0 (an attack never makes a
stage cheaper), so each stage matrix is elementwise non-decreasing in every x_i. Exposures are
rounded to a relative grid ``(1 + resolution) ** j`` (default 5 %) so that edges share
matrices and the planner solves each distinct edge-game once (``resolution=0``: exact).
Settings: the file's ``exposure`` object (``power``, ``stage_cost``, ``stage_length``,
``resolution``) or the command line; defaults p = 2, S = [[30, 30], [70, 10]], 100 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import RoadmapError
from ..roadmap_parse import DEFAULT_STAGE_COST, STAGE_TOLERANCE
from ..roadmap_schema import MAX_STAGES, check_keys, number, parse_stage_cost

__all__ = ["ExposureModel", "exposure_model", "stage_exposure", "stage_matrices",
           "safe_matrix", "edge_stage_costs", "DEFAULT_POWER", "DEFAULT_STAGE_LENGTH",
           "DEFAULT_RESOLUTION", "EXPOSURE_KEYS"]

DEFAULT_POWER = 2.0
DEFAULT_STAGE_LENGTH = 100.0
DEFAULT_RESOLUTION = 0.05
EXPOSURE_KEYS = ("power", "stage_cost", "stage_length", "resolution")
FLOOR = 0.1
"""Distances are floored at FLOOR * reach."""


@dataclass(frozen=True)
class ExposureModel:
    """Threats in metres and the settings of the stage-cost formula (module docstring)."""

    base: np.ndarray              # (m, n)
    power: float
    stage_length: float
    resolution: float
    xy: np.ndarray                # (T, 2) threat sites
    radius: np.ndarray            # (T,)
    strength: np.ndarray          # (T,)
    own: tuple                    # per threat: (m, n) array or None


def safe_matrix(S: np.ndarray) -> np.ndarray:
    """S with every attack column set to its no-attack column (a stage nobody can attack)."""
    out = np.array(S, dtype=float)
    out[..., :-1] = out[..., -1:]
    return out


def _check_matrix(S: np.ndarray, field: str, path) -> None:
    if (S < 0).any() or (S[:, :-1] < S[:, -1:]).any():
        raise RoadmapError("every entry must be >= 0 and each attack column >= the no-attack "
                           "(last) column: an attack never makes a stage cheaper", path=path,
                           field=field)


def exposure_model(world, local, *, stage_length=None, power=None, base_stage_cost=None,
                   resolution=None) -> ExposureModel:
    """The formula's settings: keyword (command line) > the file's ``exposure`` > default.

    Raises
    ------
    RoadmapError
        A non-positive stage length, a negative power, a bad base or threat matrix (not m x n,
        shapes differ, attack column below the no-attack column).
    """
    path = world.path
    raw = world.settings.get("exposure", {})
    if type(raw) is not dict:
        raise RoadmapError("must be an object", path=path, field="settings.exposure")
    check_keys(raw, EXPOSURE_KEYS, "settings.exposure", path)

    def pick(value, key, default, where):
        if value is not None:
            return value, where
        return raw.get(key, default), f"settings.exposure.{key}"

    sl, f_sl = pick(stage_length, "stage_length", DEFAULT_STAGE_LENGTH, "--stage-length")
    sl = number(sl, f_sl, path, positive=True)
    p, f_p = pick(power, "power", DEFAULT_POWER, "--exposure-power")
    p = number(p, f_p, path)
    if p < 0:
        raise RoadmapError(f"must be >= 0, got {p:g}", path=path, field=f_p)
    res, f_res = pick(resolution, "resolution", DEFAULT_RESOLUTION, "--exposure-resolution")
    res = number(res, f_res, path)
    if res < 0:
        raise RoadmapError(f"must be >= 0, got {res:g}", path=path, field=f_res)
    S, f_s = pick(base_stage_cost, "stage_cost", DEFAULT_STAGE_COST, "--base-stage-cost")
    S = np.asarray(parse_stage_cost(S.tolist() if isinstance(S, np.ndarray) else S, f_s, path))
    if S.ndim != 2:
        raise RoadmapError("must be one m x n matrix", path=path, field=f_s)
    _check_matrix(S, f_s, path)
    own = []
    for t in world.threats:
        if "stage_cost" not in t:
            own.append(None)
            continue
        M = np.asarray(t["stage_cost"], dtype=float)
        where = f"{world.labels.get(t['name'], t['name'])}: stage_cost"
        if M.shape != S.shape:
            raise RoadmapError(f"is {M.shape[0]}x{M.shape[1]}, the base matrix "
                               f"{S.shape[0]}x{S.shape[1]}", path=path, field=where)
        _check_matrix(M, where, path)
        own.append(M)
    return ExposureModel(S, p, sl, res, local.threat_xy, local.threat_radius,
                         local.threat_strength, tuple(own))


def _quantize(x: np.ndarray, resolution: float) -> np.ndarray:
    if resolution <= 0:
        return x
    h = math.log1p(resolution)
    out = np.zeros_like(x)
    pos = x > 0
    out[pos] = np.exp(np.round(np.log(x[pos]) / h) * h)
    return out


def stage_exposure(model: ExposureModel, points: np.ndarray) -> np.ndarray:
    """Per-threat exposures x_i (M, T) of stage midpoints ``points`` (M, 2), unrounded."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    T = len(model.radius)
    out = np.zeros((len(pts), T))
    if not T:
        return out
    step = max(1, 2_000_000 // T)
    for a in range(0, len(pts), step):
        d = np.hypot(pts[a:a + step, None, 0] - model.xy[None, :, 0],
                     pts[a:a + step, None, 1] - model.xy[None, :, 1])
        reach = d <= model.radius
        ratio = model.radius / np.maximum(d, FLOOR * model.radius)
        out[a:a + step] = np.where(reach, model.strength * ratio ** model.power, 0.0)
    return out


def _scaled(S: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(M, m, n): S with the attack columns scaled by (1 + x)."""
    out = np.broadcast_to(S, (len(x),) + S.shape).copy()
    out[:, :, :-1] *= (1.0 + x)[:, None, None]
    return out


def stage_matrices(model: ExposureModel, x: np.ndarray) -> np.ndarray:
    """Stage matrices (M, m, n) of per-threat exposures ``x`` (M, T) (module docstring)."""
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    M = len(x)
    own = np.array([o is not None for o in model.own], dtype=bool)
    out = np.full((M,) + model.base.shape, -np.inf)
    plain = x[:, ~own] if own.size else x
    hit = (plain > 0).any(axis=1)
    if hit.any():
        xs = _quantize(plain[hit].sum(axis=1), model.resolution)
        out[hit] = _scaled(model.base, xs)
    for i in np.flatnonzero(own):
        sel = x[:, i] > 0
        if sel.any():
            xi = _quantize(x[sel, i], model.resolution)
            out[sel] = np.maximum(out[sel], _scaled(model.own[i], xi))
    none = ~np.isfinite(out[:, 0, 0])
    out[none] = safe_matrix(model.base)
    return np.round(out, 6) + 0.0


def edge_stage_costs(model: ExposureModel, a: np.ndarray, b: np.ndarray):
    """K_e and the stage matrices of straight edges from ``a`` (E, 2) to ``b`` (E, 2).

    Returns
    -------
    stages : (E,) int64
    mats : list of (m, n) nested lists, the distinct stage matrices
    codes : (sum K_e,) int64, stage -> index into ``mats``, edge by edge in order
    safe : int
        Index of the not-attackable matrix in ``mats`` (-1 if no stage uses it).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    K = np.maximum(1.0, np.ceil(length / model.stage_length - STAGE_TOLERANCE))
    if (K > MAX_STAGES).any():
        raise RoadmapError(f"stage length {model.stage_length:g} m gives more than "
                           f"{MAX_STAGES} stages on an edge", field="stage_length")
    K = K.astype(np.int64)
    edge = np.repeat(np.arange(len(K)), K)
    first = np.concatenate([[0], np.cumsum(K)[:-1]]) if len(K) else np.zeros(0, np.int64)
    k = np.arange(len(edge)) - first[edge]
    t = (k + 0.5) / K[edge]
    mid = a[edge] + t[:, None] * (b[edge] - a[edge])
    mats = stage_matrices(model, stage_exposure(model, mid))
    flat = mats.reshape(len(mats), -1)
    uniq, codes = np.unique(flat, axis=0, return_inverse=True)
    codes = codes.reshape(-1)
    safe_flat = safe_matrix(model.base).reshape(-1)
    hit = np.flatnonzero((uniq == safe_flat).all(axis=1))
    shape = model.base.shape
    mats_list = [u.reshape(shape).tolist() for u in uniq]
    return K, mats_list, codes, int(hit[0]) if hit.size else -1
