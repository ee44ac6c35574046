"""Array helpers shared by the solvers (no SciPy)."""

from __future__ import annotations

import numpy as np

__all__ = ["sorted_unique"]


def sorted_unique(a) -> np.ndarray:
    """The sorted distinct values of a 1-D array, as ``np.unique``, by one sort.

    numpy 2's ``np.unique`` took 4-6 s on 4e6 int64 (this: 0.05 s), and its first call imports
    ``numpy.ma`` (~20 ms of a small ``plan``'s start-up).
    """
    s = np.sort(np.asarray(a).ravel())
    if s.size < 2:
        return s
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]
