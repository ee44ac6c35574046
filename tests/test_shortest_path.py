"""The small-graph Dijkstra agrees with scipy's csgraph one (distances, limit, zero arcs)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra

from planner.shortest_path import SMALL_NNZ, CsrDijkstra


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 20), density=st.floats(0.05, 0.9),
       zeros=st.booleans(), limit=st.sampled_from([np.inf, 5.0, 20.0]))
def test_small_dijkstra_equals_scipy(seed, n, density, zeros, limit):
    rng = np.random.default_rng(seed)
    mask = rng.random((n, n)) < density
    np.fill_diagonal(mask, False)
    u, v = np.nonzero(mask)
    w = rng.integers(0 if zeros else 1, 10, size=u.size).astype(float)
    mat = sp.csr_matrix((w, (u, v)), shape=(n, n))
    mat.data[:] = w[np.lexsort((v, u))]          # keep explicit zeros as arcs
    assert mat.nnz <= SMALL_NNZ
    src = int(rng.integers(0, n))
    dist, pred = CsrDijkstra(mat.data, mat.indices, mat.indptr, n).run(src, limit)
    ref, rpred = dijkstra(mat, directed=True, indices=src, return_predecessors=True,
                          limit=limit)
    np.testing.assert_array_equal(dist, ref)
    # predecessors may differ on ties; each must realise the distance
    for x in np.flatnonzero(np.isfinite(dist)):
        if x == src:
            assert pred[x] == -9999
            continue
        p = pred[x]
        assert dist[p] + mat[p, x] == dist[x]
    assert np.all((pred == -9999) == (rpred == -9999))
