"""``secure-route batch`` and ``secure-route plot``: many jobs from a TOML file, and their figures.

Exit codes of ``batch``: 0 every job ok; 1 some job failed (its row has the error; the others
ran); 2 bad batch file or options; 130 interrupted (what finished is saved: ``--resume``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("batch", help="run the jobs of a batch file (TOML) in parallel",
                       description="Run every job of BATCH_FILE (plan, simulate, fly; sweeps "
                       "and repeats expanded) in parallel worker processes and write one row "
                       "per job to DIR/results.csv, results.jsonl (and results.parquet).")
    b.add_argument("batch", metavar="BATCH_FILE",
                   help="batch file (TOML, see missions/batch-*.toml)")
    b.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes (default: the number of CPUs; 0 = in this process)")
    b.add_argument("--out", metavar="DIR", default=None,
                   help="results folder (default: ./<batch file stem>-results)")
    b.add_argument("--resume", action="store_true",
                   help="skip the jobs already finished (ok) in DIR; re-run failed and missing")
    b.add_argument("--rrd", action="store_true",
                   help="write one rerun recording per job in DIR/rrd/")
    b.add_argument("--connect", metavar="URL", default=None,
                   help="vehicle for every fly job (wins over the file's connect)")
    b.add_argument("--engine", choices=("processes", "dask"), default="processes",
                   help="processes (default) or dask.distributed (pip install -e .[dask])")
    b.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="dask scheduler address (default: a LocalCluster on 127.0.0.1)")
    b.add_argument("--dry-run", action="store_true", help="list the expanded jobs, run nothing")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(handler=run_batch_command)

    p = sub.add_parser("plot", help="figures and tables from a batch's results",
                       description="Draw W_NE/L_SEA, P(shortest path) and P(attack on it) "
                       "against each group's swept parameter (the paper's Tables I/II and "
                       "sensitivity figures) as PNG files, and print the tables.")
    p.add_argument("results", metavar="RESULTS",
                   help="results.csv or results.jsonl of a batch (or its folder)")
    p.add_argument("-o", "--out", metavar="DIR", default=None,
                   help="figures folder (default: figures/ next to RESULTS)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run_plot_command)


def _default_out(batch: str) -> str:
    return f"{Path(batch).stem}-results"


def run_batch_command(args) -> int:
    from planner.errors import BatchError

    from mission.batch.files import load_batch
    from mission.batch.runner import BatchInterrupted, run_batch

    if args.scheduler and args.engine != "dask":
        raise BatchError("--scheduler needs --engine dask")
    jobs = load_batch(args.batch, connect=args.connect)
    if args.dry_run:
        return _dry_run(jobs, args.json)
    out = args.out or _default_out(args.batch)
    try:
        res = run_batch(jobs, out=out, workers=args.workers, resume=args.resume, rrd=args.rrd,
                        engine=args.engine, scheduler=args.scheduler,
                        progress=False if (args.no_progress or args.json) else None)
    except BatchInterrupted as stop:
        r = stop.result
        msg = (f"interrupted: {r.ok + r.failed} of {r.jobs} jobs finished, saved in {r.out} "
               f"(run again with --resume)")
        if args.json:
            print(json.dumps({**_summary(r, args.batch), "error": msg, "exit_code": 130}))
        print(f"secure-route: {msg}", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(_summary(res, args.batch)))
    else:
        print(_render(res, args.batch))
    return 0 if res.failed == 0 else 1


def _summary(res, batch: str) -> dict:
    return {"batch": batch, "out": res.out, "jobs": res.jobs, "ok": res.ok, "failed": res.failed,
            "reused": res.reused, "ran": res.ran, "missing": res.missing,
            "seconds": res.seconds, "workers": res.workers, "engine": res.engine,
            "files": res.files, "interrupted": res.interrupted,
            "failures": [{"name": n, "error": e} for n, e in res.failures]}


def _render(res, batch: str, max_rows: int = 20) -> str:
    lines = [f"batch {batch}: {res.jobs} jobs, {res.ok} ok, {res.failed} failed"
             + (f", {res.reused} reused from an earlier run" if res.reused else "")
             + f"; {res.ran} run in {res.seconds:.1f} s ({res.engine}, {res.workers} workers)",
             "results: " + ", ".join(res.files.values())]
    fails = res.failures
    if fails:
        lines.append("failed:")
        lines += [f"  {n}: {e}" for n, e in fails[:max_rows]]
        if len(fails) > max_rows:
            lines.append(f"  ... {len(fails) - max_rows} more (see results.csv)")
    return "\n".join(lines)


def _dry_run(jobs, want_json: bool) -> int:
    if want_json:
        print(json.dumps({"jobs": [{"index": j.index, "name": j.name, "action": j.action,
                                    "key": j.key, "params": j.params} for j in jobs]}))
        return 0
    for j in jobs:
        print(f"{j.index:>5}  {j.action:<8}  {j.key}  {j.name}")
    print(f"{len(jobs)} jobs")
    return 0


def run_plot_command(args) -> int:
    from mission.batch.plot import plot_results

    src = args.results
    base = src if os.path.isdir(src) else (os.path.dirname(src) or ".")
    out = args.out or os.path.join(base, "figures")
    res = plot_results(src, out)
    if args.json:
        print(json.dumps({"figures": list(res.figures), "tables": res.tables,
                          "summary": res.summary}))
    else:
        print(res.summary)
        print("figures: " + (", ".join(res.figures) or "none"))
    return 0
