"""Batches: many plan / simulate / fly jobs from one TOML file.

- :mod:`~mission.batch.files` (+ :mod:`~mission.batch.schema`): batch files, jobs;
- :mod:`~mission.batch.job`: one job, reduced to a row; :mod:`~mission.batch.runner`: processes,
  dask, resume; :mod:`~mission.batch.results`: rows to Parquet/CSV/JSON;
  :mod:`~mission.batch.plot`: the paper's figures.

May import: :mod:`planner`, :mod:`mission.link`, :mod:`mission.flight`, :mod:`replay` (a job's
recording). Not: the CLI.
"""

from mission._lazy import lazy

_EXPORTS = {name: ".files" for name in ("Job", "job_key", "parse_batch", "load_batch", "jobs_from",
                                        "run_batch")}
__getattr__, __dir__ = lazy(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
