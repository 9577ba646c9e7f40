"""Cage checks: the pieces of analysis.check not covered by the self-intersection tests."""

import numpy as np
import pytest

from gcdeform.analysis.check import connected_components


@pytest.mark.parametrize("seed", range(20))
def test_connected_components_agree_with_scipy(seed):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as scipy_components

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 400))
    cells = rng.integers(0, n, size=(int(rng.integers(1, 250)), int(rng.choice([2, 3]))))
    k, label = connected_components(n, cells)
    rows, cols = np.repeat(cells[:, 0], cells.shape[1] - 1), cells[:, 1:].ravel()
    k_ref, ref = scipy_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False)
    assert k == k_ref
    assert len(set(zip(label.tolist(), ref.tolist(), strict=True))) == k  # the same partition
    assert label.min() == 0 and label.max() == k - 1
