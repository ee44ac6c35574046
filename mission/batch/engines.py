"""The engines a batch runs on: local worker processes, or a dask.distributed cluster.

:class:`_Processes` (a ``ProcessPoolExecutor``, forkserver context; workers ignore Ctrl-C and end
themselves when the batch dies) and :class:`_Dask` share ``submit / wait / restart / close``;
:mod:`mission.batch.runner` schedules the jobs on either.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from planner.errors import BatchError


def _init_worker(batch_pid: int) -> None:
    # the parent handles Ctrl-C for the whole batch; a worker must not die of it mid-row
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(batch_pid, os.getppid()), daemon=True,
                     name="batch-parent-watch").start()


def _watch_parent(batch_pid: int, ppid: int) -> None:
    """A worker whose batch was killed (SIGKILL: no cleanup) ends itself within a second."""
    while True:
        time.sleep(0.5)
        try:
            os.kill(batch_pid, 0)
            alive = os.getppid() == ppid and not _zombie(batch_pid)
        except (ProcessLookupError, PermissionError):  # gone (or the pid is someone else's)
            alive = False
        if not alive:
            os._exit(1)


def _zombie(pid: int) -> bool:
    """A killed batch that its parent has not reaped yet still has a pid (Linux: state Z)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] == b"Z"
    except (OSError, IndexError):
        return False


class _Processes:
    name = "processes"

    def __init__(self, workers: int):
        self.workers = workers
        method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() \
            else "spawn"
        self.ctx = multiprocessing.get_context(method)
        if method == "forkserver":  # workers fork from a server that has the planner imported
            self.ctx.set_forkserver_preload(["mission.batch.job", "planner.route",
                                             "mission.flight.simulate"])
        self.pool = self._new()

    def _new(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=self.ctx,
                                   initializer=_init_worker, initargs=(os.getpid(),))

    def submit(self, fn, *args):
        return self.pool.submit(fn, *args)

    def wait(self, futures, timeout):
        return wait(futures, timeout=timeout, return_when=FIRST_COMPLETED)[0]

    def restart(self) -> None:
        self.close(kill=True)
        self.pool = self._new()

    def close(self, kill: bool = False) -> None:
        procs = list((getattr(self.pool, "_processes", None) or {}).values())
        if kill:
            for p in procs:
                try:
                    p.terminate()
                except (OSError, AttributeError):
                    pass
        self.pool.shutdown(wait=not kill, cancel_futures=True)
        for p in procs if kill else ():
            p.join(timeout=5)


class _Dask:
    name = "dask"

    def __init__(self, workers: int, scheduler: str | None):
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise BatchError(f"engine 'dask' needs dask.distributed (pip install -e .[dask]): "
                             f"{exc}", key="engine") from None
        self.cluster = None
        if scheduler:
            self.client = Client(scheduler)
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                        host="127.0.0.1", dashboard_address=None,
                                        processes=True)
            self.client = Client(self.cluster)
        info = self.client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})) or workers)

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def wait(self, futures, timeout):
        from distributed import wait as dwait

        try:
            return dwait(list(futures), timeout=timeout, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            return set()

    def restart(self) -> None:  # dask retries lost workers itself
        pass

    def close(self, kill: bool = False) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
