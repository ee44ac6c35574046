"""Columns of node and edge records: typed records read by attribute, node ids looked up.

:class:`RecordTable` holds the records that :mod:`planner.roadmap_fast` decodes and hands
the validation in :mod:`planner.roadmap_parse` whole columns; :class:`IdLookup` maps node ids
to indices, vectorized for integer ids. Both are the hot loops of loading a 10^6-node file.
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["RecordTable", "IdLookup", "attribute_column", "integer_ids"]


def attribute_column(name: str):
    """``rows -> [row.<name> for row in rows]``, compiled for ``name``: a comprehension with a
    fixed attribute is specialized by the interpreter (CPython 3.11+) and reads 10^6 typed
    records twice as fast as ``map(attrgetter(name), rows)``."""
    fn = _COLUMN_GETTERS.get(name)
    if fn is None:
        if not name.isidentifier():
            raise ValueError(f"not an attribute name: {name!r}")
        scope: dict = {}
        exec(f"def column(rows):\n    return [row.{name} for row in rows]\n", scope)
        fn = _COLUMN_GETTERS[name] = scope["column"]
    return fn


_COLUMN_GETTERS: dict = {}


def integer_ids(ids, kinds: set | None = None) -> np.ndarray | None:
    """The node ids as int64 when every one is an integer (Python or numpy, not a bool) that
    fits, else None; ``kinds`` is the set of their types when the caller has it."""
    kinds = set(map(type, ids)) if kinds is None else kinds
    if not ids or not all(issubclass(k, (int, np.integer)) and not issubclass(k, (bool, np.bool_))
                          for k in kinds):
        return None
    try:
        return np.array(ids, dtype=np.int64)
    except OverflowError:
        return None


class RecordTable:
    """Nodes or edges decoded as structs (:mod:`planner.roadmap_fast`): ``len``, truthiness and :meth:`column` by key."""

    __slots__ = ("rows", "_names", "_unset", "_keys", "_required")

    def __init__(self, rows: list, names: dict[str, str], unset: object,
                 required: frozenset = frozenset()):
        self.rows = rows
        self._names = names          # JSON key -> struct attribute
        self._unset = unset          # the decoder's "key absent" value
        self._required = required    # keys the decoder demands of every record
        self._keys: set | None = None

    def __len__(self) -> int:
        return len(self.rows)

    def column(self, key: str) -> list:
        """The values of ``key`` in record order, None where a record does not have it."""
        vals = attribute_column(self._names[key])(self.rows)
        unset = self._unset
        if key not in self._required and unset in vals:
            vals = [None if v is unset else v for v in vals]
        return vals

    @property
    def keys(self) -> set:
        """The JSON keys that some record has."""
        if self._keys is None:
            unset, rows = self._unset, self.rows
            n = len(rows)
            first = rows[0] if rows else None      # present there: no scan of the column
            self._keys = {k for k, a in self._names.items()
                          if first is not None and getattr(first, a) is not unset
                          or attribute_column(a)(rows).count(unset) < n}
        return self._keys


class IdLookup:
    """Map node ids to indices, vectorized when every id is an integer (else a dict).

    ``kinds`` is the set of the ids' types when the caller has it (:func:`id_column`). With
    integer ids the dict is built only if asked for (:attr:`index`): the vectorized lookups,
    :attr:`duplicated` and :meth:`position` need none (a 10^6-id dict is 0.2 s of a load).
    """

    def __init__(self, ids: list, kinds: set | None = None):
        self.ids = ids
        self._index: dict | None = None
        self.first = None
        self.sorted = None
        self.array = arr = integer_ids(ids, kinds)   # the ids as int64, when they all are
        if arr is not None:
            if (np.diff(arr) == 1).all():
                self.first = int(arr[0])
            else:
                self.order = np.argsort(arr, kind="stable")
                self.sorted = arr[self.order]

    @property
    def index(self) -> dict:
        """id -> index (the last index of a duplicated id)."""
        if self._index is None:
            self._index = dict(zip(self.ids, range(len(self.ids))))
        return self._index

    @property
    def duplicated(self) -> bool:
        """Whether some id occurs twice."""
        if self.first is not None:
            return False
        if self.sorted is not None:
            return bool((self.sorted[1:] == self.sorted[:-1]).any())
        return len(self.index) < len(self.ids)

    def position(self, value) -> int | None:
        """The index of id ``value`` (a str or an int), None if no node has it."""
        if self.array is not None:
            if type(value) is not int:
                return None
            i = int(self.lookup([value], {int})[0])
            return None if i < 0 else i
        return self.index.get(value)

    def lookup(self, vals: list, kinds: set | None = None) -> np.ndarray:
        """Indices of ``vals`` (str/int ids; ``kinds`` their types if known), -1 where unknown."""
        n = len(self.ids)
        if (self.first is not None or self.sorted is not None) and \
                (set(map(type, vals)) if kinds is None else kinds) <= {int}:
            try:
                arr = np.array(vals, dtype=np.int64)
            except OverflowError:
                arr = None
            if arr is not None:
                if self.first is not None:
                    idx = arr - self.first
                    idx[(idx < 0) | (idx >= n)] = -1
                    return idx
                pos = np.minimum(np.searchsorted(self.sorted, arr), n - 1)
                return np.where(self.sorted[pos] == arr, self.order[pos], -1)
        return np.fromiter(map(self.index.get, vals, itertools.repeat(-1)), dtype=np.int64,
                           count=len(vals))
