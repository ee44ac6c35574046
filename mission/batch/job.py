"""One batch job: its roadmap, the secure mixed route, and the action, reduced to plain values.

:func:`job_roadmap` builds the job's roadmap (a file or a generator of :mod:`planner.generate`)
with the job's game parameters applied (``stage_cost`` or ``r1``/``r2``/``s11``, ``stages``,
``detections``, ``attack_budget``, ``stop``); :func:`execute_job` solves it and runs the action;
:func:`run_job` is what a worker process calls: it never raises (a job's failure is a value).
"""

from __future__ import annotations

import math
import os
import re
import time
from typing import Any, Callable

import numpy as np

from planner.errors import BatchError, SecureRouteError
from planner.roadmap_schema import fmt

__all__ = ["job_roadmap", "route_columns", "game_columns", "execute_job", "run_job",
           "fly_available", "rrd_file"]

_GENERATORS = {"sparse": "sparse_roadmap", "complete": "complete_dag",
               "geometric": "geometric_roadmap"}


def _err(job, message: str, key: str | None = None) -> BatchError:
    # a job's own error: its row already names the job and the batch file
    return BatchError(message, key=key)


def job_roadmap(job):
    """The job's roadmap G (K_e, S^k per edge) with the job's game parameters applied.

    Parameters
    ----------
    job : mission.batch.files.Job

    Returns
    -------
    planner.roadmap.Roadmap

    Raises
    ------
    RoadmapError
        The roadmap file is missing or invalid, or the overrides make it invalid.
    BatchError
        ``stages`` names an edge the roadmap does not have, or ``r1``/``r2``/``s11`` are
        partly given for a roadmap whose S is not s11 [[1, 1], [r1, r2]].

    References
    ----------
    Section II (roadmap, stages K_e, stage costs S), Section IV (S = s11 [[1, 1], [r1, r2]]),
    Section V (random sparse roadmaps and complete DAGs).
    """
    from planner import generate
    from planner.roadmap import load_roadmap, roadmap_from_dict

    p = job.params
    if "generate" in p:
        g = dict(p["generate"])
        kind, n = g.pop("kind"), g.pop("n")
        if "degree" in g:
            g["degree"] = tuple(g["degree"])
        data = getattr(generate, _GENERATORS[kind])(n, **g)
        src = None
    else:
        src = job.roadmap_path()
        data = load_roadmap(src).to_dict()
    if "stage_cost_from" in p:     # a calibrate job's costs.json: the edges without their own
        from planner.calibrate import load_costs

        data["stage_cost"] = load_costs(_job_file(job, p["stage_cost_from"])).tolist()
    S = _stage_cost(job, data)
    if S is not None:
        data["stage_cost"] = S
        for e in data["edges"]:
            e.pop("stage_cost", None)
    for key in ("detections", "attack_budget", "stop"):
        if key in p:
            data[key] = p[key]
    if "stages" in p:
        _apply_stages(job, data, p["stages"])
    return roadmap_from_dict(data, path=src)


def _job_file(job, name: str) -> str:
    """A file named in the job (``costs``, ``stage_cost_from``: absolute once the batch is read,
    :mod:`mission.batch.files`; else from the current folder)."""
    return os.path.abspath(name)


def _calibrate(job) -> dict[str, Any]:
    """A calibrate job (:mod:`mission.flight.calibrate`): fly the leg / the roadmap's edges in
    the four stage conditions, fit S, write ``costs`` (atomically); the row has S and its CI."""
    from mission.flight.calibrate import calibration_flights, costs_document, write_json_atomic

    p = job.params
    target = p["leg"] if "leg" in p else job_roadmap(job)
    flights = calibration_flights(
        target, countermeasure=p.get("countermeasure", "relay"), attack=p.get("physical_attack"),
        runs=p.get("runs", 5), seed=p["seed"], connect=p.get("connect"), speedup=p.get("speedup"),
        glitch_offset=tuple(p.get("glitch_offset", (30.0, 30.0))),
        vehicle_options=p.get("vehicle"))
    cal = flights.fit(p.get("weights"))
    path = _job_file(job, p["costs"])
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_json_atomic(path, costs_document(cal, flights))
    half = (cal.high - cal.low) / 2
    out: dict[str, Any] = {"stage_cost": cal.stage_cost.tolist(), "costs": path,
                           "detection_latency": cal.detection_latency_s,
                           "stage_seconds": cal.stage_time_s, "flown_stages": len(flights.samples)}
    for (i, j), cell in zip(((0, 0), (0, 1), (1, 0), (1, 1)), ("D_A", "D_NA", "ND_A", "ND_NA")):
        out[f"S_{cell}"], out[f"ci_{cell}"] = float(cal.stage_cost[i, j]), float(half[i, j])
    return out


def _stage_cost(job, data: dict):
    p = job.params
    if "stage_cost" in p:
        return p["stage_cost"]
    given = [k for k in ("s11", "r1", "r2") if k in p]
    if not given:
        return None
    from planner.roadmap import DEFAULT_STAGE_COST

    base = data.get("stage_cost", DEFAULT_STAGE_COST)
    A = np.asarray(base, dtype=float)
    if len(given) < 3 and not _parametrized(A):
        missing = next(k for k in ("s11", "r1", "r2") if k not in p)
        raise _err(job, f"the roadmap's stage_cost {fmt(base)} is not s11 [[1, 1], [r1, r2]]; "
                        "give all of s11, r1 and r2 (or stage_cost)", missing)
    s11 = float(p["s11"]) if "s11" in p else float(A[0, 0])
    r1 = float(p["r1"]) if "r1" in p else float(A[1, 0] / A[0, 0])
    r2 = float(p["r2"]) if "r2" in p else float(A[1, 1] / A[0, 0])
    return [[s11, s11], [s11 * r1, s11 * r2]]


def _parametrized(A: np.ndarray) -> bool:
    return A.shape == (2, 2) and A[0, 0] == A[0, 1] and A[0, 0] != 0


def _apply_stages(job, data: dict, stages) -> None:
    spec = {"*": stages} if isinstance(stages, int) else dict(stages)
    edges = data["edges"]
    labels: dict[str, int] = {}
    for i, e in enumerate(edges):
        labels.setdefault(f"{e['from']}-{e['to']}", i)
        if not data.get("directed", False):
            labels.setdefault(f"{e['to']}-{e['from']}", i)
    star = spec.pop("*", None)
    if star is not None:
        for e in edges:
            e["stages"] = star
    for key, k in spec.items():
        for label in key.split(","):
            i = labels.get(label.strip())
            if i is None:
                names = [f"{e['from']}-{e['to']}" for e in edges[:8]]
                more = ", ..." if len(edges) > 8 else ""
                raise _err(job, f"no edge {label.strip()!r} in the roadmap (edges: "
                                f"{', '.join(names)}{more})", f"stages.{key}")
            edges[i]["stages"] = k


def game_columns(roadmap) -> dict[str, Any]:
    """s11, r1, r2 of the roadmap's most used S when it is s11 [[1, 1], [r1, r2]] (Section IV)."""
    counts = np.bincount(np.asarray(roadmap.cost_index), minlength=len(roadmap.stage_costs))
    A = np.asarray(roadmap.stage_costs[int(np.argmax(counts))], dtype=float)
    if not _parametrized(A):
        return {}
    return {"s11": float(A[0, 0]), "r1": float(A[1, 0] / A[0, 0]),
            "r2": float(A[1, 1] / A[0, 0])}


def route_columns(route, track: list | None = None) -> dict[str, Any]:
    """The row of a secure mixed route: W_NE, L_SEA, their ratio, P(Algorithm 1's path) ...

    ``p_shortest`` is the defender's probability of flying Algorithm 1's path pi_SP;
    ``p_attack_shortest_edge`` the attacker's probability of attacking an edge of pi_SP
    (for the paper's simple network, whose pi_SP is the single edge S-T, P(e_att)).
    ``track`` (node ids) adds ``p_track`` / ``p_attack_track``: the same two probabilities for
    a path of one's choice (pi_SP itself changes with the stages, a tracked path does not).

    References
    ----------
    Eq. (MGZS-sol) (W_NE and the mixes), Algorithm 1 (pi_SP, L_SEA), Section IV (Figs. of
    P(pi_def) and P(e_att)), Tables I and II (W_NE / L_SEA).
    """
    meta, rm = route.meta, route.roadmap
    ids = rm.node_ids
    hp = tuple(int(i) for i in meta.heuristic_path)
    p_short, p_att = _path_probabilities(route, hp)
    value, heur = float(route.value), float(route.heuristic_value)
    extra = {}
    if track is not None:
        nodes = tuple(rm.node_index(n) for n in track)
        extra["p_track"], extra["p_attack_track"] = _path_probabilities(route, nodes)
    return {**extra, "value": value, "heuristic_value": heur,
            "ratio": value / heur if heur else None, "solver": route.solver,
            "rounds": int(meta.rounds), "solver_status": int(meta.status),
            "p_shortest": p_short, "p_attack_shortest_edge": p_att,
            "heuristic_path": " -> ".join(str(ids[i]) for i in hp),
            "n_paths": len(meta.paths), "n_attacks": len(meta.attacks),
            "solve_seconds": float(meta.seconds)}


def _path_probabilities(route, nodes: tuple) -> tuple[float, float]:
    """P(the defender flies exactly ``nodes``), P(the attack hits one of its edges)."""
    meta, rm = route.meta, route.roadmap
    ids = rm.node_ids
    edges = {rm.edge_index(ids[a], ids[b]) for a, b in zip(nodes[:-1], nodes[1:])}
    probs = np.clip(np.asarray(meta.path_probabilities, dtype=float), 0.0, None)
    att = np.clip(np.asarray(meta.attack_probabilities, dtype=float), 0.0, None)
    p_path = float(sum(q for path, q in zip(meta.paths, probs) if tuple(path) == nodes))
    p_hit = float(sum(q for a, q in zip(meta.attacks, att) if edges & set(map(int, a))))
    return min(1.0, p_path), min(1.0, p_hit)


def rrd_file(rrd_dir: str, job) -> str:
    """``DIR/rrd/<name>-<key>.rrd``: one recording per job, named after it."""
    safe = re.sub(r"[^A-Za-z0-9._=+-]+", "_", job.name).strip("_")[:100] or "job"
    return os.path.join(rrd_dir, f"{safe}-{job.key[:8]}.rrd")


def fly_available() -> tuple[bool, str]:
    """(True, "") if ``mission.flight.fly`` imports, else (False, why)."""
    import importlib

    try:
        importlib.import_module("mission.flight.fly")
    except ImportError as exc:
        return False, " ".join(str(exc).split())
    return True, ""


_FLY_EXTRAS = ("expected_field_cost", "completed", "interrupted", "message")


def _fly(job, roadmap, route, rrd: str | None) -> dict[str, Any]:
    """The flight (``mission.flight.fly.fly``, imported lazily) as row values."""
    try:
        import mission.flight.fly  # noqa: F401 - available?
        from mission import fly  # the root API: replay records rrd=
    except ImportError as exc:
        raise _err(job, f"fly is not available: {' '.join(str(exc).split())}") from None
    p = job.params
    kwargs = dict(connect=p.get("connect"), seed=p["seed"], attacker_seed=p.get("attacker_seed"),
                  speedup=p.get("speedup"), rrd=rrd)
    extra = dict(attack_edge=_edge_pair(p), attack_policy=p.get("attack_policy"),
                 physical_attack=p.get("physical_attack"))
    kwargs.update({k: v for k, v in extra.items() if v is not None})
    kwargs.update({k: p[j] for k, j in (("countermeasure", "countermeasure"),
                                        ("vehicle_options", "vehicle")) if j in p})
    if "glitch_offset" in p:
        kwargs["glitch_offset"] = tuple(p["glitch_offset"])
    kwargs["route"] = route  # fly the route this job solved (same solver, no second solve)
    res = fly(roadmap, **kwargs)
    d = res.to_dict() if hasattr(res, "to_dict") else dict(res)
    path = d.get("path")
    out: dict[str, Any] = {
        "path": " -> ".join(map(str, path)) if isinstance(path, (list, tuple)) else path,
        "cost": d.get("cost"), "expected_cost": d.get("expected_cost"),
        "detections": d.get("detections"), "flight_seconds": d.get("seconds"),
        "flown_stages": len(d["stages"]) if isinstance(d.get("stages"), list) else None}
    for k in _FLY_EXTRAS:
        v = d.get(k)
        if v is None or isinstance(v, (int, float, str, bool)):
            out[f"fly_{k}"] = v
    if "stage_cost_from" in p:       # the measured cost, in the calibration's cost model
        from mission.flight.calibrate import flight_cost
        from planner.calibrate import read_costs

        weights = read_costs(_job_file(job, p["stage_cost_from"])).get("weights")
        out["measured_cost"] = flight_cost(res, weights)
    return out


def execute_job(job, rrd_dir: str | None = None) -> dict[str, Any]:
    """Run one job and return its outcome columns (raises on failure).

    plan: solve, draw the path to fly with the job's seed; simulate: ``runs`` Monte Carlo
    sorties (:func:`mission.flight.simulate.simulate`); fly: one flight (:func:`mission.flight.fly.fly`, the
    embedded vehicle or ``connect``). Every action reports the route's columns
    (:func:`route_columns`).

    References
    ----------
    Eq. (MGZS-sol), Algorithm 1, Eq. (V_k - lvl1), Eq. (meta-game_W_matrix).
    """
    from planner.route import solve

    p = job.params
    if job.action == "calibrate":
        return {k: _plain(v) for k, v in _calibrate(job).items()}
    roadmap = job_roadmap(job)
    out: dict[str, Any] = {"roadmap_name": roadmap.name, "n_nodes": roadmap.n_nodes,
                           "n_edges": roadmap.n_edges, **game_columns(roadmap)}
    route = solve(roadmap, solver=p.get("solver", "auto"))
    out.update(route_columns(route, p.get("track")))
    rrd = None
    if rrd_dir is not None:
        os.makedirs(rrd_dir, exist_ok=True)
        rrd = rrd_file(rrd_dir, job)
    if job.action == "fly":
        out.update(_fly(job, roadmap, route, rrd))
    else:
        sample = route.sample(p["seed"])
        if job.action == "plan":
            out["path"] = " -> ".join(map(str, sample.nodes))
            out["path_probability"] = sample.probability
        else:
            from mission.flight.simulate import simulate

            attacker = None
            if p.get("attack_edge") is not None or p.get("attack_policy") is not None:
                from mission.flight.live_attacker import attacker_model

                # the attacker's seed as simulate derives it (second child of the job's seed)
                attacker = attacker_model(route, _edge_pair(p), p.get("attack_policy"),
                                          np.random.SeedSequence(p["seed"]).spawn(2)[1])
            sim = simulate(route, p["runs"], seed=p["seed"], attacker=attacker,
                           accounting=p.get("accounting", "paper"))
            out.update(mean_cost=sim.mean_cost, stderr=sim.stderr,
                       predicted_cost=sim.predicted_cost, sim_seconds=sim.seconds)
        if rrd is not None:
            from replay.recorder import record_plan

            record_plan(route, rrd=rrd, sample=sample)
    if rrd is not None:
        out["rrd"] = rrd
    return {k: _plain(v) for k, v in out.items()}


def _edge_pair(p: dict) -> tuple[str, str] | None:
    """The job's ``attack_edge`` ("u,v") as a pair of node-id texts."""
    e = p.get("attack_edge")
    return None if e is None else tuple(e.split(","))


def _plain(v):
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def error_line(exc: BaseException) -> str:
    """One line for a job's error (``internal error: Type: ...`` for unexpected ones)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, SecureRouteError):
        return text
    return f"internal error: {type(exc).__name__}: {text}"


def run_job(job, rrd_dir: str | None = None,
            runner: Callable[..., dict] | None = None) -> dict[str, Any]:
    """Run ``job`` (with ``runner(job, rrd_dir)``, default :func:`execute_job`); never raises.

    Returns
    -------
    dict
        ``status`` ("ok" | "failed"), ``error`` (one line or None), ``outcome`` (columns),
        ``started`` (Unix time), ``seconds`` (wall time).
    """
    started, t0 = time.time(), time.perf_counter()
    try:
        outcome, status, error = (runner or execute_job)(job, rrd_dir), "ok", None
    except Exception as exc:  # a job's failure is a row, never the batch's end
        outcome, status, error = {}, "failed", error_line(exc)
    return {"status": status, "error": error, "outcome": outcome, "started": started,
            "seconds": time.perf_counter() - t0}
