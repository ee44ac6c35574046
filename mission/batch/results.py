"""The results table of a batch: one row per job, written as JSON lines, CSV and Parquet.

A row holds every column of :data:`COLUMNS` (``None`` where it does not apply: ``mean_cost``
for a plan job, ``cost`` for anything but fly...) plus, for swept ``stages.*`` / ``generate.*``
keys, one column per swept key. :data:`VOLATILE` lists the columns that depend on the run
(times, run id) rather than on the job: everything else is identical for the same job whatever
the number of workers.

During a run, rows are appended to ``results.jsonl`` as they finish (one line each, flushed), so
that a killed batch loses at most the jobs in flight; :func:`read_rows` skips a truncated or
corrupt line. At the end the three files are rewritten in job order.
"""

from __future__ import annotations

import csv
import json
import math
import os
from typing import Any, Iterable

__all__ = ["COLUMNS", "VOLATILE", "build_row", "job_columns", "relabel", "open_journal",
           "append_row", "read_rows", "write_results", "RESULT_FILES"]

COLUMNS = (
    "index", "name", "job", "action", "status", "error",
    "value", "heuristic_value", "ratio", "p_shortest", "p_attack_shortest_edge", "solver",
    "rounds", "mean_cost", "stderr", "predicted_cost", "runs",
    "p_track", "p_attack_track", "track",
    "cost", "expected_cost", "detections", "path", "heuristic_path",
    "roadmap", "kind", "n", "seed", "r1", "r2", "s11", "stage_cost", "stages", "L",
    "attack_budget", "stop", "requested_solver", "accounting", "connect", "speedup",
    "attacker_seed", "generate", "sweep",
    "roadmap_name", "n_nodes", "n_edges", "n_paths", "n_attacks", "solver_status",
    "path_probability", "flown_stages", "rrd",
    "seconds", "solve_seconds", "sim_seconds", "flight_seconds", "started", "run", "key")
"""Columns of every row, in file order (``L`` is the job's ``detections`` parameter; the
``detections`` column is a fly job's count of detections in flight)."""

VOLATILE = ("seconds", "solve_seconds", "sim_seconds", "flight_seconds", "started", "run",
            "rrd")
"""Columns that depend on the run, not on the job (excluded when comparing results)."""

RESULT_FILES = ("results.jsonl", "results.csv", "results.parquet")

_TEXT = {"name", "job", "action", "status", "error", "solver", "path", "heuristic_path", "track",
         "roadmap", "kind", "stop", "requested_solver", "accounting", "connect", "roadmap_name",
         "rrd", "run", "key"}


def job_columns(job) -> dict[str, Any]:
    """The job's own columns: identity and parameters (see :data:`COLUMNS`)."""
    p = job.params
    g = p.get("generate")
    cols = {"index": job.index, "name": job.name, "job": job.base, "action": job.action,
            "key": job.key, "roadmap": p.get("roadmap"),
            "kind": g.get("kind") if g else None, "n": g.get("n") if g else None,
            "generate": g, "seed": p.get("seed"), "runs": p.get("runs"),
            "stage_cost": p.get("stage_cost"), "r1": p.get("r1"), "r2": p.get("r2"),
            "s11": p.get("s11"), "stages": p.get("stages"), "L": p.get("detections"),
            "attack_budget": p.get("attack_budget"), "stop": p.get("stop"),
            "requested_solver": p.get("solver", "auto"), "accounting": p.get("accounting"),
            "connect": p.get("connect"), "speedup": p.get("speedup"),
            "attacker_seed": p.get("attacker_seed"), "sweep": dict(job.sweep),
            "track": " -> ".join(map(str, p["track"])) if "track" in p else None}
    for k, v in job.sweep.items():
        if "." in k:
            cols[k] = v
    return cols


def build_row(job, result: dict[str, Any], run: str) -> dict[str, Any]:
    """One results row from a job and :func:`mission.batch.job.run_job`'s result.

    Parameters the job gave (r1, r2, s11) keep the given value; the outcome fills them in
    otherwise (the effective S of the roadmap).
    """
    own = job_columns(job)
    row = dict.fromkeys(COLUMNS)
    row.update(result.get("outcome") or {})
    row.update({k: v for k, v in own.items() if v is not None or k not in row})
    row.update(status=result["status"], error=result.get("error"),
               seconds=result.get("seconds"), started=result.get("started"), run=run)
    return row


def relabel(row: dict[str, Any], job) -> dict[str, Any]:
    """A finished row reused for ``job`` (``--resume``): its index and names follow the job."""
    out = dict.fromkeys(COLUMNS)
    out.update(row)
    out.update(index=job.index, name=job.name, job=job.base, sweep=dict(job.sweep))
    return out


def _json(row: dict) -> str:
    return json.dumps({k: _finite(v) for k, v in row.items()}, allow_nan=False, default=str,
                      separators=(",", ":"))


def _finite(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def append_row(fh, row: dict[str, Any]) -> None:
    """Append one row to an open ``results.jsonl`` and flush it (survives a kill)."""
    fh.write(_json(row) + "\n")
    fh.flush()


def open_journal(out_dir: str | None, *, resume: bool):
    """``results.jsonl`` open for appending rows (None without a folder).

    Without ``resume`` the folder's previous results are removed first; with it, a last line
    cut short by a kill is ended, so that the next row starts on a line of its own.
    """
    if out_dir is None:
        return None
    path = os.path.join(out_dir, "results.jsonl")
    if not resume:
        for name in RESULT_FILES:
            try:
                os.remove(os.path.join(out_dir, name))
            except FileNotFoundError:
                pass
    cut = False
    if os.path.exists(path):
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() > 0:
                f.seek(-1, os.SEEK_END)
                cut = f.read(1) != b"\n"
    fh = open(path, "a", encoding="utf-8")
    if cut:  # a batch killed mid-line: start the next row on a line of its own
        fh.write("\n")
    return fh


def read_rows(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Rows of a ``results.jsonl`` or ``results.csv`` (a folder: its ``results.jsonl``).

    A truncated or corrupt line (a batch killed mid-write) is skipped; a missing file gives [].
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "results.jsonl")
    if not os.path.exists(path):
        return []
    if path.endswith(".csv"):
        return _read_csv(path)
    rows = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if isinstance(row, dict) and "key" in row and "status" in row:
                rows.append(row)
    return rows


def _read_csv(path: str) -> list[dict[str, Any]]:
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: _parse_cell(k, v) for k, v in r.items()} for r in csv.DictReader(f)]


def _parse_cell(key: str, text: str):
    if text == "":
        return None
    if key in _TEXT:
        return text
    if text in ("true", "false"):
        return text == "true"
    if text[0] in "[{":
        try:
            return json.loads(text)
        except ValueError:
            return text
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, separators=(",", ":"))
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def _columns(rows: Iterable[dict]) -> list[str]:
    cols = list(COLUMNS)
    seen = set(cols)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    return cols


def write_results(out_dir: str | os.PathLike, rows: list[dict[str, Any]]) -> dict[str, str]:
    """Write ``results.jsonl``, ``results.csv`` and (pyarrow importable) ``results.parquet``.

    Each file is written to a temporary name and renamed, so a reader never sees half a file.

    Returns
    -------
    dict
        ``{"jsonl": path, "csv": path, "parquet": path}`` (parquet only when written).
    """
    out_dir = os.fspath(out_dir)
    rows = sorted(rows, key=lambda r: r["index"])
    cols = _columns(rows)
    files = {}
    path = os.path.join(out_dir, "results.jsonl")
    with open(path + ".tmp", "w", encoding="utf-8") as f:
        for r in rows:
            f.write(_json({c: r.get(c) for c in cols if c in r or c in COLUMNS}) + "\n")
    os.replace(path + ".tmp", path)
    files["jsonl"] = path
    path = os.path.join(out_dir, "results.csv")
    with open(path + ".tmp", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])
    os.replace(path + ".tmp", path)
    files["csv"] = path
    parquet = _write_parquet(os.path.join(out_dir, "results.parquet"), rows, cols)
    if parquet:
        files["parquet"] = parquet
    return files


def _write_parquet(path: str, rows: list[dict], cols: list[str]) -> str | None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    arrays = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        vals = [json.dumps(v, separators=(",", ":")) if isinstance(v, (dict, list, tuple))
                else _finite(v) for v in vals]
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, OverflowError):
            arrays[c] = pa.array([None if v is None else _cell(v) for v in vals],
                                 type=pa.string())
        if pa.types.is_null(arrays[c].type):
            arrays[c] = arrays[c].cast(pa.string())
    pq.write_table(pa.table(arrays), path + ".tmp")
    os.replace(path + ".tmp", path)
    return path
