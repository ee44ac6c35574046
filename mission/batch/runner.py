"""Running a batch: worker processes (or dask), progress, resume, and the results table.

:func:`run_batch` runs every job of a batch in parallel worker processes
(``concurrent.futures.ProcessPoolExecutor`` with a ``forkserver`` context; ``workers=0`` runs
in this process) or on a dask.distributed cluster (``engine="dask"``), and writes
``OUT/results.jsonl``, ``OUT/results.csv`` and ``OUT/results.parquet`` (one row per job, in job
order; see :mod:`mission.batch.results`). A job's exception is its row's ``error``; a worker that
dies (segfault, ``os._exit``) fails only the job that killed it (the jobs in flight with it are
re-run one at a time to find out which). Seeds come from the jobs only, so the results are the
same whatever the number of workers.

Resume: each finished row is appended to ``results.jsonl`` and flushed at once; with
``resume=True`` the jobs whose key (:func:`mission.batch.files.job_key`) already has an ``ok`` row are
not run again, failed and missing ones are. Ctrl-C (or SIGTERM) stops the workers, saves what
finished and raises :class:`BatchInterrupted`.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections import deque
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Callable

from planner.errors import BatchError

from mission.batch.engines import (_Dask, _Processes, _init_worker,  # noqa: F401 - re-exported
                                   _watch_parent, _zombie)
from mission.batch.files import Job, jobs_from
from mission.batch.job import run_job
from mission.batch.results import (append_row, build_row, open_journal, read_rows, relabel,
                            write_results)

__all__ = ["BatchResult", "BatchInterrupted", "run_batch", "ENGINES"]

ENGINES = ("processes", "dask")


@dataclass(frozen=True, eq=False)
class BatchResult:
    """Outcome of :func:`run_batch`.

    Attributes
    ----------
    rows : one dict per finished job, in job order (columns: :data:`mission.batch.results.
        COLUMNS`).
    jobs : number of jobs in the batch; ok, failed : rows by status.
    reused : rows taken from an earlier run (``resume``); ran : jobs run this time.
    missing : jobs without a row (interrupted).
    out : the results folder (None: nothing written); files : written files by kind.
    seconds : wall time; workers : worker count used; engine : "processes" | "dask" | "inline".
    """

    rows: tuple
    jobs: int
    ok: int
    failed: int
    reused: int
    ran: int
    missing: int
    out: str | None
    files: dict = field(default_factory=dict)
    seconds: float = 0.0
    workers: int = 0
    engine: str = "processes"
    interrupted: bool = False

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def column(self, name: str) -> list:
        """The values of one column, in job order."""
        return [r.get(name) for r in self.rows]

    @property
    def failures(self) -> list[tuple[str, str]]:
        """(name, error) of the failed jobs."""
        return [(r["name"], r["error"]) for r in self.rows if r["status"] != "ok"]


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C / SIGTERM during a batch; ``result`` holds what finished (already saved)."""

    def __init__(self, result: BatchResult):
        super().__init__("interrupted")
        self.result = result


def _exclusive(job: Job):
    """Jobs sharing a group run one at a time (fly and calibrate jobs on the same vehicle)."""
    return ("fly", job.params.get("connect")) if job.action in ("fly", "calibrate") else None


def _phases(todo: list[Job]) -> list[list[Job]]:
    """calibrate jobs first, all of them done before the rest start: the later jobs read the
    costs.json they write (``stage_cost_from``)."""
    first = [j for j in todo if j.action == "calibrate"]
    return [ph for ph in (first, [j for j in todo if j.action != "calibrate"]) if ph]


def _sigterm_as_interrupt():
    """SIGTERM -> KeyboardInterrupt in the main thread (returns the handler to restore)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, handler)


def run_batch(path_or_jobs: Any, *, out: str | os.PathLike | None = None,
              workers: int | None = None, resume: bool = False, rrd: bool = False,
              connect: str | None = None, engine: str = "processes",
              scheduler: str | None = None, progress: bool | None = None,
              runner: Callable[[Job, str | None], dict] | None = None) -> BatchResult:
    """Run a batch of plan / simulate / fly jobs and collect one row per job.

    Parameters
    ----------
    path_or_jobs : a batch file (TOML), a parsed batch dict, or a list of Job / job tables
        (:func:`mission.batch.files.jobs_from`).
    out : results folder (created); None writes nothing (the rows are returned).
    workers : worker processes (default ``os.cpu_count()``); 0 runs the jobs in this process.
    resume : skip the jobs that have an ``ok`` row in ``out`` (re-run failed and missing ones).
    rrd : write one rerun recording per job in ``out/rrd/``.
    connect : vehicle URL for every fly job (wins over the file's ``connect``).
    engine : "processes" or "dask" (dask.distributed: ``scheduler`` address, or a LocalCluster
        on 127.0.0.1 with ``workers`` workers).
    progress : tqdm bar on stderr (default: when stderr is a terminal).
    runner : ``runner(job, rrd_dir) -> columns`` instead of
        :func:`mission.batch.job.execute_job` (a module-level function: it is pickled).

    Returns
    -------
    BatchResult

    Raises
    ------
    BatchError
        Invalid batch, options, or ``resume``/``rrd`` without ``out``.
    BatchInterrupted
        Ctrl-C or SIGTERM: the workers are stopped, finished rows are saved, ``.result`` has
        them.

    References
    ----------
    Sections IV and V of the paper (the sweeps and tables these batches reproduce); each job:
    Eq. (MGZS-sol), Algorithm 1.
    """
    t0 = time.perf_counter()
    _check_options(engine, workers, resume, rrd, out)
    jobs = jobs_from(path_or_jobs, connect=connect)
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    out_dir = None if out is None else os.fspath(out)
    rows = _reused_rows(out_dir, jobs, resume)
    reused = len(rows)
    todo = [j for j in jobs if j.index not in rows]
    run_id = f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}"
    rrd_dir = os.path.join(out_dir, "rrd") if rrd else None
    journal = open_journal(out_dir, resume=resume)
    bar = _progress(progress, len(todo), reused)
    ran = failed = 0
    interrupted = False
    previous = _sigterm_as_interrupt()
    pool = None

    def finish(job: Job, result: dict) -> None:
        nonlocal ran, failed
        row = build_row(job, result, run_id)
        rows[job.index] = row
        ran += 1
        failed += row["status"] != "ok"
        if journal is not None:
            append_row(journal, row)
        if bar is not None:
            bar.update(1)
            if row["status"] != "ok":
                bar.set_postfix(failed=failed)

    try:
        if n_workers == 0 and engine == "processes":
            for job in (j for ph in _phases(todo) for j in ph):
                finish(job, run_job(job, rrd_dir, runner))
        elif todo:
            pool = (_Dask(n_workers or 1, scheduler) if engine == "dask"
                    else _Processes(min(n_workers, len(todo))))
            for phase in _phases(todo):
                _schedule(pool, phase, rrd_dir, runner, finish)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        _release(pool, interrupted, previous, bar, journal)
        ordered = [rows[i] for i in sorted(rows)]
        files = write_results(out_dir, ordered) if out_dir is not None else {}
    ok = sum(r["status"] == "ok" for r in ordered)
    result = BatchResult(rows=tuple(ordered), jobs=len(jobs), ok=ok, failed=len(ordered) - ok,
                         reused=reused, ran=ran, missing=len(jobs) - len(ordered), out=out_dir,
                         files=files, seconds=time.perf_counter() - t0,
                         workers=n_workers if pool is not None else 0,
                         engine=pool.name if pool is not None else "inline",
                         interrupted=interrupted)
    if interrupted:
        raise BatchInterrupted(result)
    return result


def _check_options(engine: str, workers: Any, resume: bool, rrd: bool, out: Any) -> None:
    """Reject an unknown engine, a bad worker count, and ``resume``/``rrd`` without ``out``."""
    if engine not in ENGINES:
        raise BatchError(f"unknown engine {engine!r}; expected one of "
                         + ", ".join(map(repr, ENGINES)), key="engine")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 0):
        raise BatchError(f"must be an integer >= 0, got {workers!r}", key="workers")
    if (resume or rrd) and out is None:
        raise BatchError(f"{'resume' if resume else 'rrd'} needs an output folder (out)")


def _reused_rows(out_dir: str | None, jobs, resume: bool) -> dict[int, dict]:
    """Create ``out_dir``; with ``resume``, the ``ok`` rows it holds for these jobs, by index."""
    rows: dict[int, dict] = {}
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
        if resume:
            done = {}
            for r in read_rows(out_dir):
                if r.get("status") == "ok":
                    done[r["key"]] = r
            for j in jobs:
                if j.key in done:
                    rows[j.index] = relabel(done[j.key], j)
    return rows


def _release(pool, interrupted: bool, previous, bar, journal) -> None:
    """Stop the pool (killing it if interrupted), restore SIGTERM, close the bar and journal."""
    if pool is not None:
        pool.close(kill=interrupted)
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)
    if bar is not None:
        bar.close()
    if journal is not None:
        journal.close()

def _progress(progress: bool | None, total: int, initial: int):
    show = sys.stderr.isatty() if progress is None else bool(progress)
    if not show or total == 0:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, desc="batch", unit="job", file=sys.stderr, dynamic_ncols=True,
                postfix={"done before": initial} if initial else None)


def _schedule(pool, todo: list[Job], rrd_dir, runner, finish) -> None:
    """Keep the workers busy; exclusive groups one at a time; find the job that kills a worker.

    After a worker crash (BrokenProcessPool) the jobs that were in flight are suspects: each is
    re-run alone; one that crashes alone is recorded failed.
    """
    pending = deque(todo)
    suspects: deque[Job] = deque()
    inflight: dict = {}
    busy: set = set()
    alone = False
    limit = 2 * pool.workers

    def submit(job: Job) -> None:
        inflight[pool.submit(run_job, job, rrd_dir, runner)] = job
        group = _exclusive(job)
        if group is not None:
            busy.add(group)

    while pending or suspects or inflight:
        if suspects:
            if not inflight:
                alone = True
                submit(suspects.popleft())
        else:
            alone = False
            skipped: list[Job] = []
            while pending and len(inflight) < limit:
                job = pending.popleft()
                if _exclusive(job) in busy:
                    skipped.append(job)
                    continue
                submit(job)
            pending.extendleft(reversed(skipped))
        if not inflight:
            continue
        crashed = False
        for fut in pool.wait(inflight, 1.0):
            job = inflight.pop(fut)
            busy.discard(_exclusive(job))
            try:
                result = fut.result()
            except BrokenProcessPool:
                crashed = True
                if alone:
                    finish(job, {"status": "failed", "outcome": {}, "started": None,
                                 "seconds": None,
                                 "error": "worker process died while running this job"})
                else:
                    suspects.append(job)
                continue
            except Exception as exc:  # infrastructure (dask: KilledWorker, lost data...)
                result = {"status": "failed", "outcome": {}, "started": None, "seconds": None,
                          "error": f"worker error: {type(exc).__name__}: "
                                   f"{' '.join(str(exc).split())}"}
            finish(job, result)
        if crashed:
            for fut, job in list(inflight.items()):  # the rest of the broken pool's jobs
                suspects.append(job)
                busy.discard(_exclusive(job))
            inflight.clear()
            pool.restart()
