"""Batch-file schema: the keys, their value checks, and sweep axes (see :mod:`mission.batch.files`).

Each check takes one TOML value and raises :class:`Bad` with the problem; the caller adds the
file, job and key (``BatchError``), so that every message is one line naming all three.
"""

from __future__ import annotations

import copy
import json
import math

from planner.errors import RoadmapError
from planner.roadmap_schema import MAX_INT, MAX_STAGES, STOP_MODES, describe, fmt, parse_stage_cost

from mission.flight.attacker import ATTACK_POLICIES
from planner import SOLVERS
from mission.flight.physical_attack import PHYSICAL_ATTACKS

from mission.flight.options import MAX_RUNS, MAX_SPEEDUP  # the limits `fly` / `simulate` share

__all__ = ["ACTIONS", "GENERATE_KINDS", "ACCOUNTINGS", "DEFAULT_RUNS", "JOB_KEYS", "TOP_KEYS",
           "GENERATE_KEYS", "Bad", "check_value", "check_keys", "check_job", "sweep_axes",
           "assign", "show"]

ACTIONS = ("plan", "simulate", "fly", "calibrate")
GENERATE_KINDS = ("sparse", "complete", "geometric")
ACCOUNTINGS = ("paper", "field")
DEFAULT_RUNS = 10_000
"""Sorties of a simulate job without ``runs``."""
MAX_JOBS = 100_000
"""Largest expanded batch (sweep points x repeats, all tables): ~3 s to expand, one row each."""
MAX_NODES = 10_000_000
"""Largest generated roadmap (``generate.n``); a complete DAG has n(n-1)/2 edges, so
``kind = "complete"`` stops at :data:`MAX_COMPLETE_N`."""
MAX_COMPLETE_N = 4_000
JOB_KEYS = ("name", "action", "roadmap", "generate", "seed", "runs", "repeat", "sweep",
            "stage_cost", "r1", "r2", "s11", "stages", "detections", "attack_budget", "stop",
            "solver", "track", "accounting", "connect", "speedup", "attacker_seed",
            "attack_edge", "attack_policy", "physical_attack", "leg", "countermeasure",
            "weights", "vehicle", "costs", "stage_cost_from", "glitch_offset")
TOP_KEYS = ("name", "description", "defaults", "job")
GENERATE_KEYS = ("kind", "n", "degree", "k", "stage_scale", "stage_length", "side", "seed")
NOT_IN_DEFAULTS = ("name", "sweep")
NOT_SWEPT = ("name", "sweep", "repeat")
#: keys that matter only to some actions (dropped from the others' parameters and job key)
ONLY_FOR = {"runs": ("simulate", "calibrate"), "accounting": ("simulate",),
            "connect": ("fly", "calibrate"), "speedup": ("fly", "calibrate"),
            "attacker_seed": ("fly",), "attack_edge": ("simulate", "fly"),
            "attack_policy": ("simulate", "fly"), "physical_attack": ("fly", "calibrate"),
            # calibrate (mission.flight.calibrate): its leg, model weights and costs.json;
            # later jobs read the costs.json with stage_cost_from (both relative to the file)
            "leg": ("calibrate",), "weights": ("calibrate",), "costs": ("calibrate",),
            "countermeasure": ("fly", "calibrate"), "vehicle": ("fly", "calibrate"),
            "glitch_offset": ("fly", "calibrate"), "stage_cost_from": ("plan", "simulate", "fly")}
COUNTERMEASURE_NAMES = ("relay", "gnss-crosscheck")


class Bad(Exception):
    """A value problem; the caller adds file, job and key."""


# --- values ---------------------------------------------------------------------------------

def _int(v, minimum: int = 0, maximum: int = MAX_INT) -> int:
    if type(v) is not int:
        raise Bad(f"must be an integer, got {describe(v)}")
    if v < minimum:
        raise Bad(f"must be >= {minimum}, got {fmt(v)}")
    if v > maximum:
        raise Bad(f"must be <= {maximum}, got {fmt(v)}")
    return v


def _num(v, *, positive: bool = False, maximum: float = math.inf) -> float:
    if type(v) not in (int, float):
        raise Bad(f"must be a finite number, got {describe(v)}")
    try:
        finite = math.isfinite(v)
    except OverflowError:  # an integer beyond float range
        finite = False
    if not finite:
        raise Bad(f"must be a finite number, got {describe(v)}")
    if positive and not v > 0:
        raise Bad(f"must be positive, got {fmt(v)}")
    if v > maximum:
        raise Bad(f"must be <= {maximum:g}, got {fmt(v)}")
    return v


def _choice(options):
    def check(v):
        if v not in options:
            raise Bad(f"must be one of {', '.join(map(repr, options))}, got {describe(v)}")
        return v
    return check


def _edge(v):
    """``"u,v"`` or ``[u, v]`` (node ids) -> ``"u,v"`` (a flat value for the results table)."""
    parts = v.split(",") if type(v) is str else v if type(v) is list else None
    if parts is None or len(parts) != 2 or not all(str(x).strip() for x in parts):
        raise Bad(f"must be two node ids, \"from,to\" or [from, to], got {describe(v)}")
    return ",".join(str(x).strip() for x in parts)


def _str(v):
    if type(v) is not str or not v.strip():
        raise Bad(f"must be a non-empty string, got {describe(v)}")
    return v


def _stage_cost(v):
    try:
        parse_stage_cost(v, "stage_cost", None)
    except RoadmapError as err:
        raise Bad(err.problem) from None
    return v


def _stages(v):
    if type(v) is dict:
        if not v:
            raise Bad("must not be an empty table")
        for label, k in v.items():
            if not label.strip():
                raise Bad("edge labels must be 'u-v' (or '*')")
            try:
                _int(k, 1, MAX_STAGES)
            except Bad as bad:
                raise Bad(f"{label!r}: {bad}") from None
        return v
    if type(v) is not int:
        raise Bad(f"must be a positive integer or a table of them by edge 'u-v', got "
                   f"{describe(v)}")
    return _int(v, 1, MAX_STAGES)


def _track(v):
    if type(v) is not list or len(v) < 2 or any(type(n) not in (str, int) for n in v):
        raise Bad(f"must be a path: a list of at least 2 node ids, got {describe(v)}")
    return v


def _degree(v):
    if type(v) is not list or len(v) != 2 or any(type(d) is not int for d in v):
        raise Bad(f"must be [lo, hi] (integers), got {describe(v)}")
    if v[1] > MAX_NODES:
        raise Bad(f"must be [lo, hi] with hi <= {MAX_NODES}, got {fmt(v)}")
    if not 2 <= v[0] <= v[1]:
        raise Bad(f"needs 2 <= lo <= hi, got {fmt(v)}")
    return v


_GENERATE_CHECKS = {
    "kind": _choice(GENERATE_KINDS), "n": lambda v: _int(v, 2, MAX_NODES), "degree": _degree,
    "k": lambda v: _int(v, 1, MAX_NODES), "stage_scale": lambda v: _num(v, positive=True),
    "stage_length": lambda v: _num(v, positive=True), "side": lambda v: _num(v, positive=True),
    "seed": _int}


def _generate(v):
    if type(v) is not dict:
        raise Bad(f"must be a table {{kind = ..., n = ...}}, got {describe(v)}")
    for k, x in v.items():
        if k not in _GENERATE_CHECKS:
            raise Bad(f"unknown key {k!r}; allowed: {', '.join(GENERATE_KEYS)}")
        try:
            _GENERATE_CHECKS[k](x)
        except Bad as bad:
            raise Bad(f"{k}: {bad}") from None
    return v


def _weights(v):
    if type(v) is not dict or not v:
        raise Bad(f"must be a table {{time_s = 1, energy = 0.01, ...}}, got {describe(v)}")
    from planner.calibrate import _weights as model_weights

    try:
        model_weights({k: (float(x) if type(x) in (int, float) else x) for k, x in v.items()})
    except RoadmapError as err:
        raise Bad(f"{err.field}: {err.problem}" if err.field else err.problem) from None
    return v


def _table(v):
    if type(v) is not dict:
        raise Bad(f"must be a table of embedded vehicle options, got {describe(v)}")
    return v


def _offset(v):
    if type(v) is not list or len(v) != 2 or any(type(x) not in (int, float) for x in v):
        raise Bad(f"must be [north, east] in metres, got {describe(v)}")
    return [_num(x) for x in v]


_CHECKS = {
    "name": _str, "action": _choice(ACTIONS), "roadmap": _str, "generate": _generate,
    "seed": _int, "runs": lambda v: _int(v, 1, MAX_RUNS),
    "repeat": lambda v: _int(v, 1, MAX_JOBS),
    "stage_cost": _stage_cost, "r1": _num, "r2": _num, "s11": lambda v: _num(v, positive=True),
    "stages": _stages, "detections": lambda v: _int(v, 1, MAX_STAGES),
    "attack_budget": lambda v: _int(v, 1), "stop": _choice(STOP_MODES),
    "solver": _choice(SOLVERS), "track": _track, "accounting": _choice(ACCOUNTINGS),
    "connect": _str, "speedup": lambda v: _num(v, positive=True, maximum=MAX_SPEEDUP), "attacker_seed": _int,
    "attack_edge": _edge, "attack_policy": _choice(ATTACK_POLICIES),
    "physical_attack": _choice(PHYSICAL_ATTACKS),
    "leg": lambda v: _num(v, positive=True), "countermeasure": _choice(COUNTERMEASURE_NAMES),
    "weights": _weights, "vehicle": _table, "costs": _str, "stage_cost_from": _str,
    "glitch_offset": _offset}


def check_keys(table: dict, allowed, err, where: str = "") -> None:
    """Raise ``err`` naming the first key of ``table`` not in ``allowed`` (with a suggestion)."""
    import difflib

    for k in table:
        if k not in allowed:
            hint = difflib.get_close_matches(str(k), allowed, n=1, cutoff=0.6)
            tip = f" (did you mean {hint[0]!r}?)" if hint else f"; allowed: {', '.join(allowed)}"
            raise err(f"unknown key{tip}", where + str(k))


# --- sweeps ---------------------------------------------------------------------------------

def sweep_axes(sweep, err) -> list[tuple[str, tuple, list]]:
    """The sweep table as (dotted name, path, values) axes, each value checked."""
    if sweep is None:
        return []
    if type(sweep) is not dict or not sweep:
        raise err(f"must be a non-empty table of lists, got {describe(sweep)}", "sweep")
    check_keys(sweep, [k for k in JOB_KEYS if k not in NOT_SWEPT], err, "sweep.")
    axes = []
    for key, values in sweep.items():
        if key in ("stages", "generate") and type(values) is dict:
            for sub, vals in values.items():
                if key == "generate" and sub not in GENERATE_KEYS:
                    raise err(f"unknown key; allowed: {', '.join(GENERATE_KEYS)}",
                              f"sweep.generate.{sub}")
                check = (_GENERATE_CHECKS[sub] if key == "generate"
                         else (lambda v: _int(v, 1, MAX_STAGES)))
                axes.append((f"{key}.{sub}", (key, sub), _values(vals, check, err,
                                                                  f"sweep.{key}.{sub}")))
        else:
            axes.append((key, (key,), _values(values, _CHECKS[key], err, f"sweep.{key}")))
    return axes


def _values(values, check, err, where: str) -> list:
    if type(values) is not list or not values:
        raise err(f"must be a non-empty list of values, got {describe(values)}", where)
    for i, v in enumerate(values):
        try:
            check(v)
        except Bad as bad:
            raise err(str(bad), f"{where}[{i}]") from None
    return values


def assign(params: dict, path: tuple, value, err, dotted: str) -> None:
    """Set one swept value (``r1``, ``generate.n``, ``stages.S-T``) in a job's parameters."""
    if len(path) == 1:
        params[path[0]] = copy.deepcopy(value)
        return
    root, sub = path
    if root == "generate":
        if "generate" not in params:
            raise err("the job has no generate table to sweep", f"sweep.{dotted}")
        params["generate"][sub] = value
    else:
        st = params.get("stages")
        params["stages"] = {**({"*": st} if type(st) is int else (st or {})), sub: value}


def show(v) -> str:
    """A swept value as it appears in a job name: ``1.5``, ``enumerate``, ``[2,3]``."""
    if isinstance(v, str):
        return v
    if isinstance(v, float):
        return repr(v)
    return json.dumps(v, separators=(",", ":"))


def check_job(p: dict, err) -> None:
    """Cross-key checks on one resolved job (after sweeps)."""
    if p.get("action") == "calibrate":
        if "costs" not in p:
            raise err("missing (the costs.json a calibrate job writes)", "costs")
        if "leg" in p:
            if "roadmap" in p or "generate" in p:
                raise err("give either leg or roadmap, not both", "leg")
            return
    if "stage_cost_from" in p and ({"stage_cost", "r1", "r2", "s11"} & p.keys()):
        raise err("give either stage_cost_from or stage_cost / r1, r2, s11, not both",
                  "stage_cost_from")
    if ("roadmap" in p) == ("generate" in p):
        raise err("missing (give roadmap = FILE or generate = {kind = ..., n = ...})"
                  if "roadmap" not in p else "give either roadmap or generate, not both",
                  "roadmap")
    if "stage_cost" in p and {"r1", "r2", "s11"} & p.keys():
        raise err("give either stage_cost or r1/r2/s11, not both", "stage_cost")
    for r in ("r1", "r2"):
        if "s11" in p and r in p and not math.isfinite(p["s11"] * p[r]):
            raise err(f"s11 * {r} = {fmt(p['s11'] * p[r])} is not a finite stage cost", r)
    g = p.get("generate")
    if g is not None:
        kind = g.get("kind")
        if kind is None:
            raise err("missing (sparse, complete or geometric)", "generate.kind")
        if "n" not in g:
            raise err("missing (number of nodes)", "generate.n")
        if "degree" in g and kind != "sparse":
            raise err("only for kind 'sparse'", "generate.degree")
        if "k" in g and kind != "geometric":
            raise err("only for kind 'geometric'", "generate.k")
        if kind == "sparse" and g["n"] < 3:
            raise err(f"must be >= 3 for kind 'sparse', got {g['n']}", "generate.n")
        if kind == "complete" and g["n"] > MAX_COMPLETE_N:
            raise err(f"must be <= {MAX_COMPLETE_N} for kind 'complete' (n(n-1)/2 edges), got "
                      f"{g['n']}", "generate.n")
        if kind == "sparse" and "degree" in g and g["degree"][1] > max(3, g["n"] - 1):
            raise err(f"hi must be <= n - 1 = {g['n'] - 1} (a vertex has n - 1 neighbours), got "
                      f"{g['degree'][1]}", "generate.degree")
        if kind == "geometric" and not g.get("k", 4) < g["n"]:
            raise err(f"must be < n = {g['n']}, got {g.get('k', 4)}", "generate.k")


def check_value(key: str, value, err) -> None:
    """Check the value of job key ``key``; ``err(message, key)`` makes the exception."""
    try:
        _CHECKS[key](value)
    except Bad as bad:
        raise err(str(bad), key) from None
