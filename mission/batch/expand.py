"""The rules that expand one ``[[job]]`` table of a batch file (:func:`mission.batch.files.parse_batch`).

The document's top level and ``[defaults]`` checked (:func:`check_document`); a table over the
defaults, a job's own keys dropping the defaults they conflict with (``roadmap`` / ``generate``,
``stage_cost`` / ``r1``, ``r2``, ``s11``: :func:`merge_defaults`); the name of an unnamed job
(:func:`default_name`); one checked point of the sweep (:func:`sweep_point`); its repeats with
their seeds and names (:func:`repeats`). Errors are :class:`~planner.errors.BatchError` lines.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

from planner.errors import BatchError
from planner.roadmap_schema import describe

from mission.batch.schema import (DEFAULT_RUNS, JOB_KEYS, NOT_IN_DEFAULTS, ONLY_FOR, TOP_KEYS, assign,
                                  check_job, check_keys, check_value, show)

__all__ = ["check_document", "merge_defaults", "default_name", "sweep_point", "repeats"]

#: a job's own key (or swept key) drops the defaults' keys that would conflict with it
_CONFLICTS = (({"roadmap"}, {"generate"}), ({"generate"}, {"roadmap"}),
              ({"stage_cost"}, {"r1", "r2", "s11"}), ({"r1", "r2", "s11"}, {"stage_cost"}))


def check_document(data: Any, src: str | None, connect: Any) -> tuple[dict, list]:
    """Check the batch's top level and its ``[defaults]``; return the defaults and job tables."""

    def top_err(msg, key=None):
        return BatchError(msg, path=src, key=key)

    if type(data) is not dict:
        raise top_err(f"must be a table, got {describe(data)}")
    check_keys(data, TOP_KEYS, top_err)
    defaults = data.get("defaults", {})
    if type(defaults) is not dict:
        raise top_err(f"must be a table, got {describe(defaults)}", "defaults")

    def d_err(msg, key=None):
        return BatchError(msg, path=src, job="defaults", key=key)

    check_keys(defaults, [k for k in JOB_KEYS if k not in NOT_IN_DEFAULTS], d_err)
    for k, v in defaults.items():
        check_value(k, v, d_err)
    tables = data.get("job")
    if tables is None:
        raise top_err("no [[job]] tables", "job")
    if type(tables) is not list or not tables or any(type(t) is not dict for t in tables):
        raise top_err("must be [[job]] tables", "job")
    if connect is not None and type(connect) is not str:
        raise top_err(f"connect must be a URL string, got {describe(connect)}")
    return defaults, tables


def merge_defaults(defaults: dict, table: dict) -> dict:
    """A job table over (a copy of) the defaults, dropping defaults that conflict with it."""
    sw = table.get("sweep")
    own = set(table) | (set(sw) if type(sw) is dict else set())
    base = copy.deepcopy(defaults)
    for mine, theirs in _CONFLICTS:
        if own & mine:
            for k in theirs - own:
                base.pop(k, None)
    merged = {**base, **copy.deepcopy(table)}
    if type(base.get("generate")) is dict and type(table.get("generate")) is dict:
        merged["generate"] = {**base["generate"], **table["generate"]}
    return merged


def default_name(merged: dict, axes: list) -> str:
    """The name of an unnamed job: ``<roadmap stem or generator kind>-<action>``."""
    swept = {a[0]: a[2][0] for a in axes}
    g = merged.get("generate") or {}
    stem = (Path(merged["roadmap"]).stem if "roadmap" in merged
            else g.get("kind", swept.get("generate.kind", "job")))
    return f"{stem}-{merged.get('action', swept.get('action', 'plan'))}"


def sweep_point(merged: dict, axes: list, combo: tuple, connect: str | None,
                 err) -> tuple[str, dict, dict]:
    """One point of a job's sweep: its checked action, params and ``{dotted key: value}``."""
    params = copy.deepcopy(merged)
    for (dotted, path_, _), value in zip(axes, combo):
        assign(params, path_, value, err, dotted)
    check_job(params, err)
    action = params.pop("action")
    for k, only in ONLY_FOR.items():
        if action not in only:
            params.pop(k, None)
    if action == "fly" and connect is not None:
        params["connect"] = connect
    for k in ("costs", "stage_cost_from"):   # like the CLI's -o / --stage-cost-from: from cwd
        if k in params:
            params[k] = os.path.abspath(params[k])
    if action == "simulate":
        params.setdefault("runs", DEFAULT_RUNS)
    sweep = {a[0]: v for a, v in zip(axes, combo)}
    return action, params, sweep


def repeats(name: str, params: dict, sweep: dict, repeat: int):
    """Yield ``(params, full name)`` for each repeat of a sweep point (seeds seed, seed+1, ...)."""
    explicit_gen_seed = "generate" in params and "seed" in params["generate"]
    for i in range(repeat):
        p = copy.deepcopy(params)
        p["seed"] = params["seed"] + i
        if "generate" in p:
            p["generate"]["seed"] = (params["generate"]["seed"] + i if explicit_gen_seed
                                     else p["seed"])
        shown = [f"{k}={show(v)}" for k, v in sweep.items()]
        if repeat > 1:
            shown.append(f"seed={p['seed']}")
        yield p, (f"{name}[{','.join(shown)}]" if shown else name)
