"""The fast paths of perception give the bits of the plain numpy/scipy code they stand for."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from common.messages import _bounded
from common.wire import ContractError
from services.perception.color import rgb_to_hsv
from services.perception.table_size import _cross, _sorted_group_quantiles, _subset_components


def test_group_quantiles_are_numpys_bit_for_bit():
    rng = np.random.default_rng(0)
    sizes = rng.integers(2, 60, size=300)
    values = [np.sort(rng.normal(size=n) * rng.uniform(1e-3, 10)) for n in sizes]
    q = np.array([0.02, 0.05, 0.5, 0.95, 0.98])
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    got = _sorted_group_quantiles(np.concatenate(values), starts, sizes, q)
    want = np.array([np.quantile(v, q) for v in values])
    assert np.array_equal(got, want)


def test_subset_components_are_those_of_the_subset_alone():
    rng = np.random.default_rng(1)
    xyz = rng.uniform(0, 0.1, size=(600, 3))
    link = 0.012
    pairs = cKDTree(xyz).query_pairs(0.025, output_type="ndarray")
    d = xyz[pairs[:, 0]] - xyz[pairs[:, 1]]
    linked = pairs[(d * d).sum(axis=1) <= link * link]
    subset = np.flatnonzero(rng.random(600) < 0.6)
    own = cKDTree(xyz[subset]).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(own)), (own[:, 0], own[:, 1])), shape=(len(subset),) * 2)
    want = connected_components(graph, directed=False)[1]
    got = _subset_components(linked, subset, len(xyz))
    assert len(np.unique(want)) > 5  # a test with one component could not fail
    assert np.array_equal(got, want)


def test_cross_is_numpys():
    rng = np.random.default_rng(2)
    for u, v in rng.normal(size=(500, 2, 3)):
        assert np.array_equal(_cross(u, v), np.cross(u, v))


def test_hsv_per_channel_is_the_axis_reduction():
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, size=(5000, 3), dtype=np.uint8)
    rgb[:500] = rgb[:500, :1]  # greys: no spread
    h, s, v = rgb_to_hsv(rgb)
    c = rgb.astype(np.float32) / 255.0
    assert np.array_equal(v, c.max(axis=1))
    spread = c.max(axis=1) - c.min(axis=1)
    assert np.array_equal(s, np.where(v > 0, spread / np.maximum(v, 1e-12), 0.0))
    assert h.dtype == np.float32 and np.all((h >= 0) & (h < 360))


@pytest.mark.parametrize("values, ok", [
    ([1.0, np.nan, -3.0], True),
    ([np.nan, np.nan], True),
    ([1e6, np.nan], False),
    ([-np.inf, 0.0], False),
    ([np.nan, np.inf], False),
    ([999.0, -999.0], True),
])
def test_bounds_check_refuses_what_it_did(values, ok):
    arr = np.array(values, dtype=np.float32)
    if ok:
        assert _bounded(arr, "points", 1000.0) is arr
    else:
        with pytest.raises(ContractError, match="not physically plausible"):
            _bounded(arr, "points", 1000.0)
