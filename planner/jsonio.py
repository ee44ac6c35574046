"""JSON in and out at the speed of the solver: msgspec when installed, the standard library if not.

A 10^5-node result is ~30 MB of JSON; ``json.dump`` to an unbuffered stdout writes it in
hundreds of thousands of small pieces (20 s measured), ``msgspec.json.encode`` builds it in
~0.1 s and it goes out in one write. Reading uses ``msgspec.json.decode`` (2-3x ``json.loads``
on roadmap files; :mod:`planner.roadmap_fast` decodes big roadmaps straight into typed records).
Both produce and accept standard JSON; the differences that matter are documented on each function.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from ._lazy import optional_module

__all__ = ["loads", "dumps", "write_json", "record_type", "JSONDecodeError", "SMALL_BYTES", "SMALL_ITEMS"]

#: raised by :func:`loads` (the standard library's error: ``msg``, ``lineno``, ``colno``)
JSONDecodeError = json.JSONDecodeError
#: below these sizes the standard library is used: importing msgspec costs ~25 ms of start-up,
#: more than it saves on a small file or result (``plan missions/simple.json --json``)
SMALL_BYTES = 1 << 16
SMALL_ITEMS = 2000


def _msgspec():
    """msgspec with its json submodule, or None if it is not installed (imported at first use)."""
    return optional_module("msgspec.json") and optional_module("msgspec")


def loads(raw: bytes | str) -> Any:
    """Parse JSON text: msgspec first; where it refuses, the standard library decides.

    msgspec refuses ``NaN``/``Infinity`` tokens, which ``json.dump`` writes and ``json.loads``
    reads: such files parse as before, so that validation can name the field (``stage_cost:
    contains NaN``); truly malformed text gets the standard library's message (line, column,
    what was expected).
    """
    ms = _msgspec() if len(raw) >= SMALL_BYTES else None
    if ms is not None:
        try:
            return ms.json.decode(raw)
        except ms.DecodeError:
            pass
    return json.loads(raw)


def _default(obj):
    """numpy scalars and arrays (and anything with ``tolist``) as plain JSON values."""
    tolist = getattr(obj, "tolist", None)
    if tolist is not None:
        return tolist()
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


def _items(obj: Any) -> int:
    """A cheap size estimate: the length of ``obj`` and of the lists directly in it."""
    if isinstance(obj, dict):
        return len(obj) + sum(len(v) for v in obj.values() if isinstance(v, (list, dict)))
    return len(obj) if isinstance(obj, (list, tuple)) else 0


def dumps(obj: Any, *, fast: bool | None = None) -> bytes:
    """``obj`` as compact UTF-8 JSON bytes (no trailing newline); ``fast`` True insists on
    msgspec (``obj`` holds :func:`record_type` records), None decides by size.

    Non-finite floats become ``null`` with msgspec (strict JSON); the standard library (small
    objects, or msgspec missing) writes ``NaN``/``Infinity`` as ``json.dumps`` does. Results never hold them (W_NE, costs and
    probabilities are finite once a route is solved).
    """
    ms = _msgspec() if fast or (fast is None and _items(obj) >= SMALL_ITEMS) else None
    if ms is not None:
        return ms.json.encode(obj, enc_hook=_default)
    return json.dumps(obj, default=_default, separators=(",", ":"),
                      ensure_ascii=False).encode()


def record_type(name: str, keys: tuple[str, ...]):
    """A compact record type with fields ``keys`` (any JSON keys, keywords included) that
    :func:`dumps` encodes as an object with those keys in order, or None without msgspec:
    ``record(*values)`` is ~2x faster to build than a dict and untracked by the collector."""
    ms = _msgspec()
    if ms is None:  # pragma: no cover - exercised only without msgspec
        return None
    key = (name, keys)
    if key not in _RECORDS:
        _RECORDS[key] = ms.defstruct(name, [(k, Any) for k in keys], gc=False)
    return _RECORDS[key]


_RECORDS: dict = {}


def write_json(obj: Any, stream=None) -> None:
    """Write ``obj`` as one line to ``stream`` (default ``sys.stdout``): a JSON value, JSON
    ``bytes`` already encoded (one write), or an iterator of encoded pieces (written as they
    come, e.g. :meth:`planner.route.SecureRoute.iter_json`)."""
    stream = sys.stdout if stream is None else stream
    pieces = (obj,) if isinstance(obj, bytes) else \
        obj if hasattr(obj, "__next__") else (dumps(obj),)
    buf = getattr(stream, "buffer", None)
    stream.flush()
    if buf is not None:
        for piece in pieces:
            buf.write(piece)
        buf.write(b"\n")
        buf.flush()
    else:                      # a text stream without a buffer (io.StringIO, pytest's capsys)
        stream.write(b"".join(pieces).decode() + "\n")
        stream.flush()
