"""Batch files: many plan / simulate / fly jobs described in one TOML file.

A batch file (stdlib ``tomllib``) holds ``[[job]]`` tables and an optional ``[defaults]`` table
whose keys apply to every job (a job's own keys win; ``generate`` tables are merged key by key)::

    [defaults]
    action = "plan"                     # plan | simulate | fly
    roadmap = "simple.json"             # relative to the batch file

    [[job]]
    name = "fig-r1"
    [job.sweep]                         # cartesian product, first key varies slowest
    r1 = [1.5, 2.0, 3.0]                # -> fig-r1[r1=1.5,r2=0.2], ...
    r2 = [0.2, 0.5]

    [[job]]
    name = "sparse"
    generate = {kind = "sparse", n = 10, degree = [2, 3], stage_scale = 10}
    repeat = 100                        # seeds seed, seed+1, ... (100 random roadmaps)

Job keys (:data:`JOB_KEYS`): ``name``, ``action``, ``roadmap`` (a file) or ``generate`` (``kind``
sparse|complete|geometric, ``n``, ``degree`` (sparse), ``k`` (geometric), ``stage_scale``,
``stage_length``, ``side``, ``seed`` (default: the job's seed)), ``seed`` (default 0), ``runs``
(simulate: sorties, default 10000), ``repeat``, ``sweep``; game parameters overriding the roadmap:
``stage_cost`` (a matrix or a list of matrices) or ``r1``/``r2``/``s11`` (S = s11 [[1, 1],
[r1, r2]]; missing ones from the roadmap's S), ``stages`` (K for every edge, or a table
``{"S-T" = 6, "S-1,1-T" = 3, "*" = 2}`` by edge label ``u-v``, several edges per key
comma-separated, ``*`` = every other edge), ``detections`` (L), ``attack_budget``, ``stop``,
``solver``; ``track`` (a path, node ids: adds P(defender flies it) and P(attack on it) to the
row); simulate: ``accounting``; fly: ``connect``, ``speedup``, ``attacker_seed``,
``physical_attack`` (``"gps-glitch"`` on ArduPilot SITL); simulate and fly: ``attack_edge``
(``"u,v"`` or ``[u, v]``: a fixed attacker) and ``attack_policy`` (``equilibrium`` | ``always`` |
``never``), as the CLI's ``--attack-edge`` / ``--attack-policy``.
calibrate (``secure-route calibrate``, run before every other job): ``leg`` (m; or ``roadmap``:
one stage of each edge), ``costs`` (the costs.json it writes), ``countermeasure``, ``runs``
(sorties per condition, default 5), ``weights`` (a table), ``vehicle`` (embedded vehicle
options, e.g. ``{defend_speed_factor = 0.5, gnss = {reject_timeout = 0}}``), ``glitch_offset``
([north, east] m), ``physical_attack``, ``speedup``, ``connect``; fly also takes
``countermeasure``, ``vehicle`` and ``glitch_offset``; plan, simulate and fly take
``stage_cost_from`` (a costs.json: its S for the edges without their own; a fly row then has
``measured_cost`` in the calibration's cost model). Both files are relative to the current
folder (as the CLI's ``-o`` and ``--stage-cost-from``), made absolute when the batch is read.
In ``[job.sweep]`` any of them may be a list; ``stages`` and ``generate`` may be tables of lists
(``stages."S-T" = [2, 4]``, ``generate.n = [4, 6]``), swept as ``stages.S-T`` / ``generate.n``.

Every problem is a :class:`~planner.errors.BatchError` of one line naming the file, the job and
the key. A roadmap that cannot be read is not a batch-file error: that job fails when it runs
(:mod:`mission.batch.runner`) and the others go on. The rules of one table's expansion (defaults,
sweep points, repeats): :mod:`mission.batch.expand`.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from typing import Any, Iterable

from planner.errors import BatchError

from mission.batch.expand import check_document, default_name, merge_defaults, repeats, sweep_point
from mission.batch.schema import (ACTIONS, DEFAULT_RUNS, GENERATE_KINDS, JOB_KEYS, MAX_JOBS, check_keys,
                                  check_value, sweep_axes)

__all__ = ["Job", "load_batch", "parse_batch", "jobs_from", "run_batch", "job_key", "ACTIONS",
           "GENERATE_KINDS", "JOB_KEYS", "DEFAULT_RUNS"]

_KEY_VERSION = 1


@dataclass(frozen=True)
class Job:
    """One resolved job of a batch (one row of the results).

    Attributes
    ----------
    index : position in the expanded batch (0-based): the row order of the results.
    name : ``<base>[key=value,...]`` for swept / repeated jobs, else ``base``.
    base : the ``[[job]]`` table's name (default ``<roadmap stem or kind>-<action>``).
    action : ``plan`` | ``simulate`` | ``fly``.
    params : resolved parameters (JSON values): every job key but name/sweep/repeat that is set,
        ``seed`` always, ``generate.seed`` always for generated roadmaps.
    sweep : the swept keys (dotted, e.g. ``stages.S-T``) and their values for this job.
    number : the ``[[job]]`` table's number in the file (1-based).
    source : the batch file, if any; base_dir : where relative roadmap paths start.
    key : stable hash of the action, the parameters and the roadmap file's bytes
        (``--resume`` skips jobs whose key finished before).
    """

    index: int
    name: str
    base: str
    action: str
    params: dict
    sweep: dict = field(default_factory=dict)
    number: int = 1
    source: str | None = None
    base_dir: str = "."
    key: str = ""

    @property
    def label(self) -> str:
        """``job 3 ('fig-r1')``: how errors name the job."""
        return f"job {self.number} ({self.base!r})"

    def roadmap_path(self) -> str | None:
        """The roadmap file, resolved against ``base_dir`` (None for a generated roadmap)."""
        r = self.params.get("roadmap")
        return None if r is None else os.path.normpath(os.path.join(self.base_dir, r))


_DIGESTS: dict[tuple, str] = {}


def _file_digest(path: str) -> str:
    """sha256 of a file's bytes (cached per path, size and mtime: many jobs share a file)."""
    try:
        st = os.stat(path)
        tag = (path, st.st_size, st.st_mtime_ns)
        if tag not in _DIGESTS:
            with open(path, "rb") as f:
                _DIGESTS[tag] = hashlib.sha256(f.read()).hexdigest()
    except OSError:
        return f"unreadable:{path}"
    return _DIGESTS[tag]


def job_key(action: str, params: dict, roadmap_file: str | None) -> str:
    """Stable hash of what a job computes: action, parameters, roadmap bytes (not its name)."""
    p = dict(params)
    if roadmap_file is not None:
        p["roadmap"] = _file_digest(roadmap_file)
    text = json.dumps({"v": _KEY_VERSION, "action": action, "params": p}, sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def parse_batch(data: dict, *, path: str | os.PathLike | None = None,
                base_dir: str | os.PathLike | None = None,
                connect: str | None = None) -> tuple[Job, ...]:
    """Expand a parsed batch (the TOML document as a dict) into its jobs.

    Parameters
    ----------
    data : dict
        ``{"defaults": {...}, "job": [{...}, ...]}`` (the file model, see the module docstring).
    path : the batch file, for error messages.
    base_dir : where relative roadmap paths start (default: the batch file's folder, else the
        current folder); made absolute, so that workers elsewhere find the files.
    connect : vehicle URL for every fly job (``--connect``; wins over the file).

    Returns
    -------
    tuple of Job
        In file order; a ``[[job]]`` with a sweep expands into the cartesian product of its
        sweep lists (first key slowest), each repeated ``repeat`` times (innermost, seeds
        seed, seed+1, ...; an explicit ``generate.seed`` advances the same way).

    Raises
    ------
    BatchError
        One line naming the file, the job (number and name) and the key.

    References
    ----------
    Section IV (the sweeps of r1, r2 and K_e behind the sensitivity figures, S = s11 [[1, 1],
    [r1, r2]]) and Section V (Tables I and II: random roadmaps, 100 per N) of the paper.
    """
    src = os.fspath(path) if path is not None else None
    base_dir = os.path.abspath(os.fspath(base_dir) if base_dir is not None else (
        os.path.dirname(src) or "." if src else "."))
    defaults, tables = check_document(data, src, connect)
    jobs: list[Job] = []
    for number, table in enumerate(tables, 1):
        name = table.get("name")
        label = f"job {number}" + (f" ({name!r})" if type(name) is str else "")

        def err(msg, key=None, _label=label):
            return BatchError(msg, path=src, job=_label, key=key)

        check_keys(table, JOB_KEYS, err)
        for k, v in table.items():
            if k != "sweep":
                check_value(k, v, err)
        sweep_axes(table.get("sweep"), err)  # its values checked before they are copied
        merged = merge_defaults(defaults, table)
        axes = sweep_axes(merged.pop("sweep", None), err)
        repeat = merged.pop("repeat", 1)
        merged.pop("name", None)
        merged.setdefault("action", "plan")
        merged.setdefault("seed", 0)
        if name is None:
            name = default_name(merged, axes)
        size = math.prod(len(a[2]) for a in axes) * repeat
        if len(jobs) + size > MAX_JOBS:
            raise err(f"expands to {len(jobs) + size} jobs (sweep points x repeat, with the "
                      f"tables before it); at most {MAX_JOBS}", "repeat" if not axes else "sweep")
        for combo in itertools.product(*[a[2] for a in axes]):
            action, params, sweep = sweep_point(merged, axes, combo, connect, err)
            for p, full in repeats(name, params, sweep, repeat):
                job = Job(index=len(jobs), name=full, base=name, action=action, params=p,
                          sweep=dict(sweep), number=number, source=src, base_dir=base_dir)
                key = job_key(action, p, job.roadmap_path())
                jobs.append(replace(job, key=key))
    return tuple(jobs)


def load_batch(path: str | os.PathLike, *, connect: str | None = None) -> tuple[Job, ...]:
    """Read a batch file (TOML) and expand it into jobs.

    Parameters
    ----------
    path : the batch file; roadmap paths in it are relative to its folder.
    connect : vehicle URL for every fly job (``--connect``).

    Returns
    -------
    tuple of Job
        See :func:`parse_batch`.

    Raises
    ------
    BatchError
        File not found or unreadable, invalid TOML (with line and column), or any problem of
        a key (one line naming the file, job and key).

    References
    ----------
    Sections IV and V of the paper (see :func:`parse_batch`).
    """
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise BatchError("file not found", path=name) from None
    except IsADirectoryError:
        raise BatchError("is a directory, not a batch file", path=name) from None
    except OSError as exc:
        raise BatchError(f"cannot read file: {exc.strerror}", path=name) from None
    except UnicodeDecodeError as exc:
        raise BatchError(f"not UTF-8 text ({exc.reason} at byte {exc.start})",
                         path=name) from None
    except tomllib.TOMLDecodeError as exc:
        raise BatchError(f"invalid TOML: {' '.join(str(exc).split())}", path=name) from None
    except RecursionError:
        raise BatchError("invalid TOML: nested too deeply", path=name) from None
    except ValueError as exc:  # an integer of more than 4300 digits (int() refuses it)
        raise BatchError(f"invalid TOML: {' '.join(str(exc).split()[:8])}", path=name) from None
    return parse_batch(data, path=name, base_dir=os.path.dirname(name) or ".", connect=connect)


def jobs_from(path_or_jobs: Any, *, connect: str | None = None) -> tuple[Job, ...]:
    """Jobs from a batch file path, a parsed batch dict, or a list of Job / job dicts.

    A list of dicts is a list of ``[[job]]`` tables (roadmap paths relative to the current
    folder); Job objects are used as they are (re-indexed in list order; ``connect`` still
    applies to their fly jobs).

    Returns
    -------
    tuple of Job

    Raises
    ------
    BatchError
        As :func:`parse_batch`, or a list mixing jobs and tables.
    """
    if isinstance(path_or_jobs, (str, os.PathLike)):
        return load_batch(path_or_jobs, connect=connect)
    if isinstance(path_or_jobs, dict):
        return parse_batch(path_or_jobs, connect=connect)
    items = list(path_or_jobs) if isinstance(path_or_jobs, Iterable) else None
    if items is None:
        raise BatchError(f"expected a batch file, a batch dict or a list of jobs, got "
                         f"{type(path_or_jobs).__name__}")
    if all(isinstance(j, Job) for j in items):
        out = []
        for i, j in enumerate(items):
            if connect is not None and j.action == "fly":
                p = {**j.params, "connect": connect}
                j = replace(j, params=p, key=job_key(j.action, p, j.roadmap_path()))
            out.append(replace(j, index=i))
        return tuple(out)
    if all(isinstance(j, dict) for j in items):
        return parse_batch({"job": items}, connect=connect)
    raise BatchError("a job list must hold only Job objects or only job tables (dicts)")


def run_batch(path_or_jobs: Any, *, out: str | os.PathLike | None = None,
              workers: int | None = None, **options):
    """Run a batch of plan / simulate / fly jobs in worker processes.

    Parameters
    ----------
    path_or_jobs : batch file, parsed batch dict, or list of Job / job tables (:func:`jobs_from`).
    out : results folder (``results.csv``, ``.jsonl``, ``.parquet``); None writes nothing.
    workers : worker processes (default ``os.cpu_count()``; 0 = in this process).
    **options : ``resume``, ``rrd``, ``connect``, ``engine``, ``scheduler``, ``progress``,
        ``runner`` (see :func:`mission.batch.runner.run_batch`).

    Returns
    -------
    mission.batch.runner.BatchResult
        ``rows`` (one dict per job, in job order), counts, files.

    Raises
    ------
    BatchError
        Invalid batch or options; ``BatchInterrupted`` on Ctrl-C (finished rows saved).

    References
    ----------
    Each job: Eq. (MGZS-sol), Algorithm 1; the paper's Sections IV-V for the sweeps/tables.
    """
    from mission.batch.runner import run_batch as _run

    return _run(path_or_jobs, out=out, workers=workers, **options)
