"""Validation of roadmap dictionaries (the JSON file model) into numpy arrays.

Everything here is vectorized: per-record Python work is limited to pulling one field out of
each parsed JSON object (a list comprehension, about as costly as parsing it) and ``set(map(type,
...))`` checks; ranges, duplicates and references are checked with numpy. Only when a check
fails is the offending record located by a Python scan, so that the error can name it.

Why not a validation library (pydantic v2): it is not installed in the project venv, so it was
not measured here. The per-record work here already costs about as much as ``json.loads`` itself
(a 10^6-node file: ~1.6 s parsing, ~1.5-2 s validating), a schema library would still walk every
record, could not express the cross-record checks (references, duplicate and reverse edges,
K_e vs time-varying S) that are most of the work, and its multi-line messages would have to be
rewritten into the one-line ``file: field: problem`` form anyway.
"""

from __future__ import annotations

import contextlib
import difflib
import gc
import math
import reprlib

import numpy as np

from .errors import RoadmapError
from .roadmap_columns import IdLookup, RecordTable  # noqa: F401  (re-exported)

__all__ = [
    "RecordTable", "FAST_MIN_BYTES", "TOP_KEYS", "NODE_KEYS", "EDGE_KEYS", "ORIGIN_KEYS", "MAX_STAGES", "STOP_MODES",
    "check_keys", "fmt", "number", "integer", "number_column", "int_column", "id_column",
    "parse_stage_cost", "freeze", "no_gc", "IdLookup", "describe",
]

TOP_KEYS = ("name", "origin", "altitude", "stage_length", "stage_cost", "detections",
            "attack_budget", "stop", "directed", "start", "goal", "nodes", "edges", "world")
NODE_KEYS = ("id", "lat", "lon", "east", "north", "alt")
EDGE_KEYS = ("from", "to", "stages", "stage_cost")
ORIGIN_KEYS = ("lat", "lon", "alt")
STOP_MODES = ("zero", "mobility")
MAX_STAGES = 1_000_000
"""Largest K_e accepted (a bigger one is almost surely a unit mistake in ``stage_length``)."""
#: roadmap files this big take the typed fast path (:mod:`planner.roadmap_fast`)
FAST_MIN_BYTES = 1 << 20
MAX_INT = 2 ** 53 - 1
"""Largest |integer| accepted where no tighter limit applies (attack_budget, integer node ids):
the integers every JSON implementation reads exactly (I-JSON, RFC 7493 section 2.2)."""

_NUM = (int, float)
_NONE = type(None)


@contextlib.contextmanager
def no_gc():
    """Pause the cyclic garbage collector while millions of small dicts/lists are built.

    Parsing or generating a 10^6-node roadmap otherwise spends most of its time in collections
    that find nothing (measured: building 2.4e6 edge dicts 1.9 s -> 0.4 s; json.loads of a
    98 MB roadmap 2.0 s -> 1.6 s). The previous state is restored on exit.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def fmt(value, limit: int = 40) -> str:
    """One-line, bounded repr of a user value for error messages."""
    if value is None:
        return "null"
    if value is True or value is False:
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if value != value else ("Infinity" if value > 0 else "-Infinity")
    r = _REPR.repr(value) if type(value) in (list, dict) else repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


_REPR = reprlib.Repr()
"""Bounded repr of arrays and objects (a huge or deeply nested value costs nothing to show)."""
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict = 4, 8, 4
_REPR.maxstring = _REPR.maxlong = _REPR.maxother = 64


def _type_name(value) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", _NONE: "null",
            int: "integer", float: "number"}.get(type(value), type(value).__name__)


def describe(value) -> str:
    """JSON type and bounded value, e.g. ``string '12'``, ``boolean true``, ``null``."""
    if value is None:
        return "null"
    return f"{_type_name(value)} {fmt(value)}"


def check_keys(obj: dict, allowed, field: str | None, path: str | None) -> None:
    """Raise RoadmapError naming the first key of ``obj`` not in ``allowed`` (with a suggestion)."""
    for key in obj:
        if key not in allowed:
            name = str(key) if str(key).isprintable() else repr(key)
            where = f"{field}.{name}" if field else name
            hint = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
            tip = f" (did you mean {hint[0]!r}?)" if hint else f"; allowed: {', '.join(allowed)}"
            raise RoadmapError(f"unknown key{tip}", path=path, field=where)


def number(value, field: str, path: str | None, *, positive: bool = False) -> float:
    """A finite JSON number (not a boolean) as float."""
    if type(value) not in _NUM:
        raise RoadmapError(f"must be a number, got {describe(value)}", path=path,
                           field=field)
    try:
        x = float(value)
    except OverflowError:
        raise RoadmapError(f"number too large: {fmt(value)}", path=path, field=field) from None
    if not math.isfinite(x):
        raise RoadmapError(f"must be finite, got {fmt(x)}", path=path, field=field)
    if positive and not x > 0:
        raise RoadmapError(f"must be positive, got {fmt(value)}", path=path, field=field)
    return x


def integer(value, field: str, path: str | None, *, minimum: int = 1,
            maximum: int = MAX_INT) -> int:
    """A JSON integer in [``minimum``, ``maximum``] (booleans and floats are refused)."""
    if type(value) is not int:
        raise RoadmapError(f"must be a positive integer, got {describe(value)}",
                           path=path, field=field)
    if value < minimum:
        raise RoadmapError(f"must be {'a positive integer' if minimum == 1 else f'>= {minimum}'}"
                           f", got {fmt(value)}", path=path, field=field)
    if value > maximum:
        raise RoadmapError(f"{fmt(value)} exceeds the limit {maximum}", path=path, field=field)
    return value


def column_values(records, key: str) -> list:
    """``records[i].get(key)`` for every record: a list of dicts, or the typed records of the
    fast path (:class:`planner.roadmap_fast.RecordTable`, read by attribute)."""
    if type(records) is list:
        return [r.get(key) for r in records]
    return records.column(key)


def has_key(records, i: int, key: str) -> bool:
    """Whether record ``i`` has ``key`` (typed records hold no explicit nulls: absent = None)."""
    return key in records[i] if type(records) is list else False


def _present(records: list, key: str, vals: list, table: str, path: str | None) -> np.ndarray:
    """Mask of records that have ``key``; an explicit JSON null is an error."""
    for i, v in enumerate(vals):
        if v is None and has_key(records, i, key):
            raise RoadmapError("must not be null (leave the key out instead)", path=path,
                               field=f"{table}[{i}].{key}")
    return np.fromiter((v is not None for v in vals), dtype=bool, count=len(vals))


def number_column(records: list, key: str, table: str, path: str | None):
    """Float column ``key`` of a list of dicts.

    Returns ``(values, present)``: values float64 with NaN where absent (``None`` when no record
    has the key), present a bool mask (``None`` when every record has it). Raises RoadmapError
    for a non-number or non-finite value, naming ``table[i].key``.
    """
    vals = column_values(records, key)
    types = set(map(type, vals))
    present = None
    if not types <= {int, float}:
        if not types <= {int, float, _NONE}:
            i = next(i for i, v in enumerate(vals) if v is not None and type(v) not in _NUM)
            number(vals[i], f"{table}[{i}].{key}", path)
        present = _present(records, key, vals, table, path)
        if types == {_NONE}:
            return None, present
    try:
        arr = np.array(vals, dtype=float)
    except (OverflowError, ValueError, TypeError):  # an int beyond float range: name the record
        for i, v in enumerate(vals):
            if v is not None:
                number(v, f"{table}[{i}].{key}", path)
        raise RoadmapError("not a column of numbers", path=path, field=f"{table}[*].{key}") \
            from None
    bad = ~np.isfinite(arr)
    if present is not None:
        bad &= present
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        number(vals[i], f"{table}[{i}].{key}", path)
    return arr, present


def int_column(records: list, key: str, table: str, path: str | None, *, maximum: int):
    """Integer column ``key`` with values in [1, maximum].

    Returns ``(values, present)``: int64 with 0 where absent (``None`` when no record has the
    key), and the presence mask (``None`` when every record has it).
    """
    vals = column_values(records, key)
    types = set(map(type, vals))
    present = None
    if not types <= {int}:
        if not types <= {int, _NONE}:
            i = next(i for i, v in enumerate(vals) if v is not None and type(v) is not int)
            integer(vals[i], f"{table}[{i}].{key}", path)
        present = _present(records, key, vals, table, path)
        if types == {_NONE}:
            return None, present
        vals = [0 if v is None else v for v in vals]
    try:
        arr = np.array(vals, dtype=np.int64)
    except (OverflowError, ValueError):  # beyond int64: the first value outside the limits
        arr = None
        i = next((i for i, v in enumerate(vals)
                  if (present is None or present[i]) and not 1 <= v <= maximum), 0)
    else:
        bad = (arr < 1) | (arr > maximum)
        if present is not None:
            bad &= present
        i = int(np.flatnonzero(bad)[0]) if bad.any() else None
    if i is not None:
        integer(vals[i], f"{table}[{i}].{key}", path, maximum=maximum)
        raise RoadmapError("not a column of integers", path=path, field=f"{table}[{i}].{key}")
    return arr, present


def id_column(records: list, key: str, table: str, path: str | None, kinds: list | None = None) -> list:
    """Node-id column: every record must have ``key`` and it must be a string or an integer
    (``kinds``, when given, receives the set of types found)."""
    vals = column_values(records, key)
    found = set(map(type, vals))
    if kinds is not None:
        kinds.append(found)
    if not found <= {str, int}:
        i = next(i for i, v in enumerate(vals) if type(v) not in (str, int))
        if vals[i] is None and not has_key(records, i, key):
            raise RoadmapError("missing", path=path, field=f"{table}[{i}].{key}")
        raise RoadmapError(f"must be a node id (string or integer), got "
                           f"{describe(vals[i])}", path=path, field=f"{table}[{i}].{key}")
    return vals


def freeze(value):
    """Hashable, value-equal form of a nested JSON list (booleans kept distinct from 0/1)."""
    t = type(value)
    if t is list:
        return tuple(map(freeze, value))
    if t is bool:
        return ("bool", value)
    if t is dict:
        return ("dict", id(value))
    return value


def _matrix(value, field: str, path: str | None) -> np.ndarray:
    if type(value) is not list or not value:
        raise RoadmapError(f"must be a non-empty array of rows, got {fmt(value)}", path=path,
                           field=field)
    for i, row in enumerate(value):
        if type(row) is not list:
            raise RoadmapError(f"row {i} must be an array of numbers, got {fmt(row)}", path=path,
                               field=field)
    n = len(value[0])
    for i, row in enumerate(value):
        if len(row) != n:
            raise RoadmapError(f"row {i} has {len(row)} entries, expected {n}", path=path,
                               field=field)
        for j, x in enumerate(row):
            if type(x) not in _NUM:
                raise RoadmapError(f"row {i} entry {j} must be a number, got {fmt(x)}",
                                   path=path, field=field)
    try:
        arr = np.array(value, dtype=float)
    except OverflowError:
        raise RoadmapError("number too large", path=path, field=field) from None
    if np.isnan(arr).any():
        raise RoadmapError("contains NaN", path=path, field=field)
    if np.isinf(arr).any():
        raise RoadmapError("contains infinity", path=path, field=field)
    m, n = arr.shape
    if m < 2 or n < 2:
        raise RoadmapError(f"must be at least 2x2 (rows defend..., no-defend; columns attack..., "
                           f"no-attack), got {m}x{n}", path=path, field=field)
    return arr


def parse_stage_cost(value, field: str, path: str | None) -> np.ndarray:
    """Validate one stage-cost spec: an m x n matrix or a list of K such matrices (S^1..S^K).

    Returns a read-only float64 array of shape (m, n) or (K, m, n); -0.0 is normalized to 0.0
    so that equal specs have equal bytes.
    """
    if type(value) is not list or not value:
        raise RoadmapError(f"must be an m x n matrix or a list of them, got {fmt(value)}",
                           path=path, field=field)
    first = value[0]
    if type(first) is list and first and type(first[0]) is list:
        mats = [_matrix(v, f"{field}[{k}]", path) for k, v in enumerate(value)]
        for k, a in enumerate(mats):
            if a.shape != mats[0].shape:
                raise RoadmapError(f"shape {a.shape[0]}x{a.shape[1]} differs from {field}[0] "
                                   f"{mats[0].shape[0]}x{mats[0].shape[1]}", path=path,
                                   field=f"{field}[{k}]")
        if len(mats) > MAX_STAGES:
            raise RoadmapError(f"{len(mats)} matrices exceed the limit {MAX_STAGES}", path=path,
                               field=field)
        arr = np.stack(mats)
    else:
        arr = _matrix(value, field, path)
    arr = arr + 0.0
    arr.flags.writeable = False
    return arr
