"""Reading a rerun recording back: what is in it (``secure-route replay FILE.rrd --summary``).

:func:`summarize_rrd` (entities, rows, columns, time ranges; read in a child process first),
:func:`format_summary`, and one entity's column or scalars (:func:`read_column`,
:func:`read_scalars`). How a file is opened and its chunks streamed, the guard against a native
crash of rerun's reader, and what ``strict`` means: :mod:`replay.rrd_reader` (whose
:func:`~replay.rrd_reader.iter_chunks` is re-exported here).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .errors import ReplayError
from .rrd_reader import (_ROW_ID, _as_number, _footer_chunks, _guard, _norm, _one_line, _open, _stream,
                         _timeline_kind, iter_chunks)

__all__ = ["EntitySummary", "TimeRange", "RrdSummary", "summarize_rrd", "format_summary",
           "read_scalars", "read_column", "iter_chunks", "summarize_here"]


@dataclass(frozen=True)
class EntitySummary:
    """One entity of a recording."""

    path: str                       # "/world/roadmap/nodes"
    rows: int                       # rows over all chunks (static and temporal)
    static_rows: int
    columns: tuple[str, ...]        # component columns, e.g. ("Points3D:labels", ...)
    timelines: tuple[str, ...]      # timelines the entity has temporal rows on


@dataclass(frozen=True)
class TimeRange:
    """The span of one timeline over the whole recording."""

    timeline: str
    kind: str                       # "sequence" | "duration" | "timestamp"
    min: float                      # sequence number, or seconds (duration / since the epoch)
    max: float
    rows: int


@dataclass(frozen=True)
class RrdSummary:
    """What :func:`summarize_rrd` found in a file."""

    path: str
    bytes: int
    application_id: str
    recording_id: str
    recordings: int                 # recording stores in the file (the first is summarised)
    blueprints: int                 # blueprint stores (default layout) in the file
    complete: bool                  # ends with a footer/manifest
    chunks: int
    rows: int
    entities: tuple[EntitySummary, ...]
    timelines: tuple[TimeRange, ...]

    def entity(self, path: str) -> EntitySummary:
        """The entity ``path`` (leading ``/`` optional); KeyError if absent."""
        want = _norm(path)
        for e in self.entities:
            if e.path == want:
                return e
        raise KeyError(f"{self.path}: no entity {want!r}")

    def timeline(self, name: str) -> TimeRange:
        for t in self.timelines:
            if t.timeline == name:
                return t
        raise KeyError(f"{self.path}: no timeline {name!r}")

    @property
    def entity_paths(self) -> tuple[str, ...]:
        return tuple(e.path for e in self.entities)


def summarize_rrd(path: str | os.PathLike, *, strict: bool = True) -> RrdSummary:
    """Entities (rows, component columns), time range per timeline of a rerun recording.

    The file is read in a child process (:mod:`replay.rrd_guard`): a native crash of rerun's
    reader on damaged bytes is a ReplayError here, not the end of this process.

    Parameters
    ----------
    path : ``.rrd`` file.
    strict : a file without footer counts as truncated (see :mod:`replay.rrd_reader`).

    Returns
    -------
    RrdSummary

    Raises
    ------
    ReplayError
        Missing file, not a recording, truncated or corrupt, or rerun's reader crashed on it
        (one line naming the file).
    """
    return _guard(path, strict)


def summarize_here(path: str | os.PathLike, *, strict: bool = True) -> RrdSummary:
    """:func:`summarize_rrd` read in this process (what the guard's child runs).

    Each chunk's arrays are validated in full; with ``strict``, a stream that ends before the
    chunks its footer lists is corrupt (rerun logs that and stops quietly).
    """
    p, reader, recordings, blueprints, complete = _open(path, strict)
    ents: dict[str, dict] = {}
    times: dict[str, dict] = {}
    chunks = rows = 0
    for chunk in _stream(p, reader, recordings):
        chunks += 1
        n = int(chunk.num_rows)
        rows += n
        batch = chunk.to_record_batch()
        try:
            batch.validate(full=True)
        except Exception as exc:
            raise ReplayError(f"{p}: corrupt rerun recording (chunk {chunks} of "
                              f"{chunk.entity_path}: {_one_line(exc)[:160]})") from None
        tl = [name for name in chunk.timeline_names]
        e = ents.setdefault(chunk.entity_path, {"rows": 0, "static": 0, "cols": {}, "tl": {}})
        e["rows"] += n
        if chunk.is_static:
            e["static"] += n
        for name in batch.schema.names:
            if name != _ROW_ID and name not in tl:
                e["cols"][name] = None
        for name in tl:
            e["tl"][name] = None
            col = batch.column(name)
            kind = _timeline_kind(col.type)
            vals = col.to_numpy(zero_copy_only=False)
            if vals.size == 0:
                continue
            num = _as_number(np.asarray(vals), kind)
            t = times.setdefault(name, {"kind": kind, "min": np.inf, "max": -np.inf, "rows": 0})
            t["min"] = min(t["min"], float(num.min()))
            t["max"] = max(t["max"], float(num.max()))
            t["rows"] += int(num.size)
    listed = _footer_chunks(reader, recordings[0]) if strict and complete else None
    if listed is not None and chunks < listed:
        raise ReplayError(f"{p}: corrupt rerun recording (its chunks stop after {chunks} of the "
                          f"{listed} its footer lists)")
    entities = tuple(EntitySummary(path=k, rows=v["rows"], static_rows=v["static"],
                                   columns=tuple(v["cols"]), timelines=tuple(v["tl"]))
                     for k, v in sorted(ents.items()))
    timelines = tuple(TimeRange(timeline=k, kind=v["kind"], min=v["min"], max=v["max"],
                                rows=v["rows"]) for k, v in sorted(times.items()))
    store = recordings[0]
    return RrdSummary(path=p, bytes=os.path.getsize(p), application_id=str(store.application_id),
                      recording_id=str(store.recording_id), recordings=len(recordings),
                      blueprints=len(blueprints), complete=complete, chunks=chunks, rows=rows,
                      entities=entities, timelines=timelines)


def _fmt_time(v: float, kind: str) -> str:
    if kind == "sequence":
        return f"#{int(v)}"
    if kind == "duration":
        return f"{v:.3f} s"
    import datetime as dt

    return dt.datetime.fromtimestamp(v, tz=dt.timezone.utc).isoformat(timespec="milliseconds")


def format_summary(summary: RrdSummary, *, max_entities: int = 200) -> str:
    """Readable text of a summary (``secure-route replay FILE.rrd --summary``)."""
    s = summary
    lines = [f"{s.path}: rerun recording '{s.application_id}' ({s.recording_id}), "
             f"{s.bytes} bytes, {s.chunks} chunks, {s.rows} rows, {len(s.entities)} entities"
             + ("" if s.complete else " [no footer: possibly truncated]"),
             f"stores: {s.recordings} recording(s), {s.blueprints} blueprint(s)"]
    if s.timelines:
        lines.append("timelines:")
        for t in s.timelines:
            lines.append(f"  {t.timeline:<16} {t.kind:<9} {_fmt_time(t.min, t.kind)} .. "
                         f"{_fmt_time(t.max, t.kind)}  ({t.rows} rows)")
    lines.append("entities:")
    width = min(48, max((len(e.path) for e in s.entities), default=10))
    for e in s.entities[:max_entities]:
        static = f", {e.static_rows} static" if e.static_rows else ""
        tl = f" on {', '.join(e.timelines)}" if e.timelines else ""
        lines.append(f"  {e.path:<{width}} {e.rows:>6} rows{static}{tl}: {', '.join(e.columns)}")
    if len(s.entities) > max_entities:
        lines.append(f"  ... {len(s.entities) - max_entities} more entities")
    return "\n".join(lines)


def _entity_chunks(path, entity: str, strict: bool):
    want = _norm(entity)
    found = False
    for chunk in iter_chunks(path, strict=strict):
        if chunk.entity_path == want:
            found = True
            yield chunk
    if not found:
        raise ReplayError(f"{os.fspath(path)}: no entity {want!r} in the recording")


def _match_column(names, column: str, path, entity: str) -> str:
    if column in names:
        return column
    hits = [n for n in names if n.split(":")[-1] == column]
    if len(hits) == 1:
        return hits[0]
    raise ReplayError(f"{os.fspath(path)}: entity {_norm(entity)!r} has no column {column!r} "
                      f"(has: {', '.join(n for n in names if n != _ROW_ID)})")


def read_column(path: str | os.PathLike, entity: str, column: str, *,
                timeline: str | None = None, strict: bool = True) -> list:
    """All rows of one component column of ``entity``, as Python values (one entry per row).

    ``column`` is the full name (``"Points3D:labels"``) or its last part (``"labels"``).
    Rows are ordered by ``timeline`` when given (else in file order; static rows first).

    Raises
    ------
    ReplayError
        Unreadable file, unknown entity or column.
    """
    out: list = []
    keys: list = []
    for chunk in _entity_chunks(path, entity, strict):
        batch = chunk.to_record_batch()
        name = _match_column(batch.schema.names, column, path, entity)
        out.extend(batch.column(name).to_pylist())
        if timeline is not None:
            if timeline in batch.schema.names:
                keys.extend(batch.column(timeline).to_pylist())
            else:
                keys.extend([None] * batch.num_rows)
    if timeline is not None:
        order = sorted(range(len(out)), key=lambda i: (keys[i] is not None, keys[i] or 0))
        out = [out[i] for i in order]
    return out


def read_scalars(path: str | os.PathLike, entity: str, *, timeline: str = "stage",
                 strict: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The ``Scalars:scalars`` series of ``entity`` on ``timeline``: (times, values).

    times are sequence numbers (int64) or seconds (durations/timestamps, float64); values has
    shape (N,) for one scalar per row, else (N, k). Sorted by time.

    Raises
    ------
    ReplayError
        Unreadable file, unknown entity, no scalars or not on ``timeline``.
    """
    t_parts, v_parts = [], []
    kind = "sequence"
    for chunk in _entity_chunks(path, entity, strict):
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        if timeline not in batch.schema.names:
            continue
        col = batch.column(timeline)
        kind = _timeline_kind(col.type)
        t_parts.append(np.asarray(col.to_numpy(zero_copy_only=False)))
        v_parts.extend(batch.column("Scalars:scalars").to_pylist())
    if not t_parts:
        raise ReplayError(f"{os.fspath(path)}: entity {_norm(entity)!r} has no scalars on "
                          f"timeline {timeline!r}")
    raw = np.concatenate(t_parts)
    times = raw.astype(np.int64) if kind == "sequence" else _as_number(raw, kind)
    widths = {len(v) for v in v_parts}
    values = (np.asarray([v[0] for v in v_parts], dtype=float) if widths == {1}
              else np.asarray(v_parts, dtype=float))
    order = np.argsort(times, kind="stable")
    return times[order], values[order]
