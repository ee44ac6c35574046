"""Opening a rerun recording safely and streaming its chunks (what :mod:`replay.summary` reads).

Uses rerun's own reader (``rerun.chunk.RrdReader``, rerun 0.41): the first recording store of
the file is streamed chunk by chunk; nothing is decoded by hand. A file that is not a rerun
recording, is cut short or is corrupt raises :class:`~replay.errors.ReplayError` with one line
naming the file, never a traceback. That reader can abort the process on damaged bytes (a
native panic), so every file is first read in a child process (:mod:`replay.rrd_guard`), which
also validates each chunk's arrays and, with a footer, that every chunk it lists is there;
:func:`iter_chunks` opens only such files.

A file written by a recorder that was closed properly ends with a footer (manifest). With
``strict=True`` (default) a file without one counts as truncated; ``strict=False`` reads the
chunks that are there (e.g. a recording still being written with ``write_footer=False``).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator

import numpy as np

from .errors import ReplayError, read_file_start

__all__ = ["iter_chunks"]

_ROW_ID = "rerun.controls.RowId"


def _norm(path: str) -> str:
    return "/" + str(path).strip("/")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:300]


def _reason(path: str, exc: BaseException) -> str:
    text = _one_line(exc)
    for prefix in (f"Failed to read RRD file at {path}: ", f"Failed to read RRD file at {path}:"):
        text = text.replace(prefix, "")
    return text


def _precheck(path: str | os.PathLike) -> str:
    """The path, if it names a readable file that starts like a rerun recording."""
    p, magic = read_file_start(path, "a rerun recording", 4)
    if not magic.startswith(b"RRF"):
        raise ReplayError(f"{p}: not a rerun recording (no RRF header; starts with {magic!r})")
    return p


def _guard(path: str | os.PathLike, strict: bool):
    """The summary read by the child process (:mod:`replay.rrd_guard`); ReplayError if the file
    is unreadable there (corrupt, or the reader crashed or hung)."""
    from .rrd_guard import guarded_summary

    return guarded_summary(_precheck(path), strict)


def _open(path: str | os.PathLike, strict: bool):
    """RrdReader of the first recording store + facts; ReplayError for anything unreadable."""
    from rerun.chunk import RrdReader

    p = _precheck(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # "no footer" warning: handled below
            reader = RrdReader(p)
            recordings = reader.recordings()
            blueprints = reader.blueprints()
    except Exception as exc:
        raise ReplayError(f"{p}: truncated or corrupt rerun recording "
                          f"({_reason(p, exc)})") from None
    if not recordings:
        raise ReplayError(f"{p}: contains no rerun recording (truncated or empty)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reader.store(store=recordings[0])        # manifest only: needs the footer
        complete = True
    except Exception:
        complete = False
    if strict and not complete:
        raise ReplayError(f"{p}: truncated rerun recording (no end-of-file footer: cut short or "
                          "still being written; strict=False reads the chunks that are there)")
    return p, reader, recordings, blueprints, complete


def _footer_chunks(reader, store) -> int | None:
    """Chunks the footer (manifest) lists for ``store``, None without a readable footer."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return len(reader.store(store=store).summary().splitlines())
    except Exception:
        return None


def iter_chunks(path: str | os.PathLike, *, strict: bool = True) -> Iterator:
    """Chunks (``rerun.chunk.Chunk``) of the first recording in ``path``.

    Raises
    ------
    ReplayError
        The file is missing, not a rerun recording, truncated or corrupt (read in a child
        process first: :mod:`replay.rrd_guard`).
    """
    _guard(path, strict)
    p, reader, recordings, _bp, _complete = _open(path, strict)
    yield from _stream(p, reader, recordings)


def _stream(p: str, reader, recordings) -> Iterator:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for chunk in reader.stream(store=recordings[0]):
                yield chunk
    except ReplayError:
        raise
    except Exception as exc:
        raise ReplayError(f"{p}: truncated or corrupt rerun recording "
                          f"({_reason(p, exc)})") from None


def _timeline_kind(arrow_type) -> str:
    import pyarrow as pa

    if pa.types.is_timestamp(arrow_type):
        return "timestamp"
    if pa.types.is_duration(arrow_type):
        return "duration"
    return "sequence"


def _as_number(values: np.ndarray, kind: str) -> np.ndarray:
    """Timeline values as float: sequence as is, durations/timestamps in seconds."""
    if kind == "sequence":
        return values.astype(np.int64).astype(float)
    return values.astype("int64").astype(float) / 1e9
