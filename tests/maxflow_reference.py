"""Reference for tests: maximum flow as a linear program (scipy's HiGHS), an independent check
of both engines of :func:`planner.maxflow.max_flow` (the rescaled scipy Dinic and the float
Python Dinic).

Variables: the net flow ``x_i`` on each arc, ``-backward_i <= x_i <= forward_i``; conservation
at every node but the source and the sink; maximise the net flow out of the source.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog
from scipy.sparse import csr_array

__all__ = ["lp_max_flow"]


def lp_max_flow(n: int, tail, head, forward, backward, source: int, sink: int) -> float:
    """The maximum ``source``-``sink`` flow value by LP (see the module docstring)."""
    tail, head = np.asarray(tail), np.asarray(head)
    m = tail.size
    if m == 0:
        return 0.0
    rows = np.r_[tail, head]
    vals = np.r_[-np.ones(m), np.ones(m)]          # +inflow, -outflow per node
    A = csr_array((vals, (rows, np.r_[np.arange(m), np.arange(m)])), shape=(n, m)).toarray()
    inner = [v for v in range(n) if v not in (source, sink)]
    c = A[source]                                    # minimise inflow(s) - outflow(s)
    bounds = [(-float(b), None if np.isinf(f) else float(f)) for f, b in zip(forward, backward)]
    res = linprog(c, A_eq=A[inner] if inner else None, b_eq=np.zeros(len(inner)) if inner else None,
                  bounds=bounds, method="highs")
    assert res.status == 0, res.message
    return float(-res.fun)
