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
from services.perception import footprint_kernels as kernels
from services.perception.table_size import _cross


def test_kernel_quantiles_are_numpys_bit_for_bit():
    rng = np.random.default_rng(0)
    for n in rng.integers(2, 60, size=300):
        v = np.sort(rng.normal(size=n) * rng.uniform(1e-3, 10))
        for q in (0.02, 0.05, 0.5, 0.95, 0.98):
            assert kernels._quantile_sorted(v, q) == np.quantile(v, q)


def test_kernel_voxel_centroids_are_numpys_bit_for_bit():
    rng = np.random.default_rng(4)
    for spread in (0.05, 0.3, 3.0):  # the last one's box has too many cells: the sorted path
        p = rng.uniform(0, spread, size=(3000, 3)) + rng.normal(size=3)
        centroid, voxel_of, count = kernels.voxel_centroids(p, 0.008)
        cell = np.floor((p - p.min(axis=0)) / 0.008).astype(np.int64)
        _, want_of, want_count = np.unique(cell, axis=0, return_inverse=True, return_counts=True)
        want = np.stack([np.bincount(want_of.ravel(), weights=p[:, k]) for k in range(3)]) / want_count
        assert np.array_equal(voxel_of, want_of.ravel())
        assert np.array_equal(count, want_count.astype(float))
        assert np.array_equal(centroid, want)


@pytest.mark.parametrize("radius", [0.012, 0.025])
def test_kernel_neighbour_balls_are_the_kd_trees_pairs(radius):
    rng = np.random.default_rng(1)
    xyz = rng.uniform(0, 0.1, size=(600, 3))
    start, member = kernels.neighbour_balls(np.ascontiguousarray(xyz.T), radius)
    got = {(i, int(j)) for i in range(600) for j in member[start[i]:start[i + 1]]}
    want = {tuple(p) for p in cKDTree(xyz).query_pairs(radius, output_type="ndarray").tolist()}
    want |= {(j, i) for i, j in want}
    assert len(want) > 1000 and got == want


def test_kernel_components_are_scipys():
    rng = np.random.default_rng(1)
    xyz = rng.uniform(0, 0.1, size=(600, 3))
    link = 0.012
    subset = rng.random(600) < 0.6
    start, member = kernels.neighbour_balls(np.ascontiguousarray(xyz.T), 0.025)
    got = kernels.linked_components(np.ascontiguousarray(xyz.T), start, member, link, subset)
    index = np.flatnonzero(subset)
    own = cKDTree(xyz[index]).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(own)), (own[:, 0], own[:, 1])), shape=(len(index),) * 2)
    want = connected_components(graph, directed=False)[1]
    assert len(np.unique(want)) > 5  # a test with one component could not fail
    assert np.array_equal(got[index], want) and np.all(got[~subset] == -1)


def test_kernel_ball_eigenvalues_are_the_covariances():
    rng = np.random.default_rng(5)
    xyz = rng.uniform(0, 0.1, size=(400, 3)) * [1.0, 0.3, 0.05]
    start, member = kernels.neighbour_balls(np.ascontiguousarray(xyz.T), 0.025)
    l2, l1 = kernels.ball_eigenvalues(np.ascontiguousarray(xyz.T), start, member)
    for i in range(0, 400, 7):
        ball = xyz[np.r_[i, member[start[i]:start[i + 1]]]]
        cov = ball.T @ ball / len(ball) - np.outer(ball.mean(axis=0), ball.mean(axis=0))
        w = np.linalg.eigvalsh(cov)
        np.testing.assert_allclose([l2[i], l1[i]], w[1:], rtol=1e-6, atol=1e-12)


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


def _octagon_in_numpy(xy):
    x, y = xy[:, 0], xy[:, 1]
    s, d = x + y, x - y
    extreme = [np.argmax(x), np.argmax(s), np.argmax(y), np.argmin(d),
               np.argmin(x), np.argmin(s), np.argmin(y), np.argmax(d)]
    corners = xy[extreme]
    keep = np.zeros(len(xy), dtype=bool)
    keep[extreme] = True
    inside = np.ones(len(xy), dtype=bool)
    for (ax, ay), (bx, by) in zip(corners.tolist(), np.roll(corners, -1, axis=0).tolist()):
        if ax == bx and ay == by:
            continue
        inside &= (bx - ax) * (y - ay) - (by - ay) * (x - ax) > 0
    return keep | ~inside


def test_kernel_octagon_filter_is_numpys_and_keeps_the_hull():
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(6)
    for t in range(300):
        xy = rng.normal(size=(int(rng.integers(3, 2000)), 2)) * rng.uniform(0.01, 1, 2)
        if t % 3 == 0:
            xy = np.round(xy, 2)  # ties among the extremes
        got = kernels.outside_octagon(xy[:, 0].copy(), xy[:, 1].copy())
        assert np.array_equal(got, _octagon_in_numpy(xy))
        assert got[ConvexHull(xy).vertices].all()


def test_kernel_nearest_pixels_is_the_first_nearest_pair():
    from services.perception.segmentation_kernels import nearest_pixels

    rng = np.random.default_rng(7)
    found = 0
    for _ in range(300):
        pa = rng.integers(0, 80, size=(int(rng.integers(1, 120)), 2)).astype(np.float64)
        pb = rng.integers(40, 140, size=(int(rng.integers(1, 120)), 2)).astype(np.float64)
        candidates = np.flatnonzero(rng.random(len(pa)) < 0.7)
        bound = float(rng.uniform(5, 60))
        got = nearest_pixels(pa[candidates], pb, pb.min(axis=0), pb.max(axis=0), bound)
        # Integer pixels tie often: the first candidate of the least distance, its first pixel.
        d = np.sqrt(((pa[candidates][:, None, :] - pb[None, :, :]) ** 2).sum(axis=2)) if len(candidates) else np.zeros((0, 1))
        d[d >= bound] = np.inf
        if not np.isfinite(d).any():
            assert got[0] == -1 and got[1] == -1 and got[2] == np.inf
            continue
        m = int(np.argmin(d.min(axis=1)))
        assert got == (m, int(np.argmin(d[m])), d[m].min())
        found += 1
    assert found > 100


def _contacts_in_numpy(grid, labels, reach, near):
    """The colour merge's contact counts as the per-direction numpy comparisons had them."""
    h, w = labels.shape
    n = int(labels.max()) + 1
    pw = w + 2 * reach
    padded = np.full((h + reach, pw), -1, dtype=np.int32)
    padded[:h, reach:reach + w] = labels
    flat = padded.ravel()
    coords = [np.ascontiguousarray(grid[..., k]).ravel() for k in range(3)]
    keys = []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        for k in range(1, reach + 1):
            r, c = dr * k, dc * k
            step = r * pw + c
            first = np.flatnonzero(flat[:-step] != flat[step:])
            la, lb = flat[first], flat[first + step]
            both = (la >= 0) & (lb >= 0)
            first, la, lb = first[both], la[both], lb[both]
            row, col = np.divmod(first, pw)
            at = row * w + (col - reach)
            other = at + (r * w + c)
            with np.errstate(invalid="ignore"):
                gx, gy, gz = (q[at] - q[other] for q in coords)
                close = gx * gx + gy * gy + gz * gz < near
            la, lb = la[close].astype(np.int64), lb[close].astype(np.int64)
            keys.append(np.minimum(la, lb) * n + np.maximum(la, lb))
    keys, counts = np.unique(np.concatenate(keys), return_counts=True)
    return {(int(key // n), int(key % n)): int(cnt) for key, cnt in zip(keys, counts)}


def test_kernel_contact_counts_are_the_per_direction_comparisons():
    from services.perception.segmentation_kernels import contact_counts

    rng = np.random.default_rng(8)
    for _ in range(20):
        h, w = int(rng.integers(5, 60)), int(rng.integers(5, 60))
        labels = rng.integers(-1, 5, size=(h, w)).repeat(2, axis=0)[:h]
        grid = (rng.normal(size=(h, w, 3)) * 0.01).astype(np.float32)
        grid[rng.random((h, w)) < 0.05] = np.nan
        touching = contact_counts(labels, *(np.ascontiguousarray(grid[..., k]) for k in range(3)), 3,
                                  np.float32(0.02 ** 2), int(labels.max()) + 1)
        got = {(int(a), int(b)): int(touching[a, b]) for a, b in zip(*np.nonzero(touching))}
        want = _contacts_in_numpy(grid, labels, 3, 0.02 ** 2)
        assert got == want and len(want) > 0


def test_kernel_plane_inlier_counts_are_numpys_float32_ones():
    from services.perception.segmentation_kernels import plane_inlier_counts

    rng = np.random.default_rng(9)
    x, y, z = (rng.normal(size=1000).astype(np.float32) for _ in range(3))
    z[:600] = np.float32(0.5) + rng.normal(size=600).astype(np.float32) * np.float32(0.004)
    normal = rng.normal(size=(200, 3))
    normal[:20] = [0, 0, 1]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    nf, of = normal.astype(np.float32), rng.uniform(-0.6, 0.6, 200).astype(np.float32)
    of[:20] = np.float32(-0.5)
    d = np.multiply(nf[:, 0:1], x)
    d += nf[:, 1:2] * y
    d += nf[:, 2:3] * z
    d += of[:, None]
    want = np.count_nonzero(np.abs(d) < np.float32(0.01), axis=1)
    got = plane_inlier_counts(nf, of, x, y, z, np.float32(0.01))
    assert np.array_equal(got, want) and want[:20].min() > 500


def test_kernel_grid_components_are_ndimage_labels_of_the_pair_graph():
    from scipy import ndimage

    from services.perception.segmentation_kernels import grid_components

    rng = np.random.default_rng(10)
    most = 0
    for _ in range(20):
        h, w = int(rng.integers(3, 50)), int(rng.integers(3, 50))
        grid = np.cumsum(rng.normal(size=(h, w, 3)) * 0.004, axis=1).astype(np.float32) + np.float32(1.0)
        grid[rng.random((h, w)) < 0.03] = np.nan
        mask = rng.random((h, w)) < 0.8
        ranges = np.sqrt((grid * grid).sum(axis=2)).astype(np.float32)
        limit = 0.005 + 0.01 * ranges * ranges
        up = np.zeros((2 * h - 1, 2 * w - 1), dtype=bool)
        up[::2, ::2] = mask
        with np.errstate(invalid="ignore"):
            across = ((grid[:, :-1] - grid[:, 1:]) ** 2).sum(axis=2) < limit[:, :-1] * limit[:, :-1]
            down = ((grid[:-1] - grid[1:]) ** 2).sum(axis=2) < limit[:-1] * limit[:-1]
        up[::2, 1::2] = mask[:, :-1] & mask[:, 1:] & across
        up[1::2, ::2] = mask[:-1] & mask[1:] & down
        want = ndimage.label(up)[0][::2, ::2].astype(np.int64) - 1
        got = grid_components(grid, mask, ranges, np.float32(0.005), np.float32(0.01))
        assert np.array_equal(got, want)
        most = max(most, int(want.max()))
    assert most > 5  # a test of single components could not fail


def _hsv_in_numpy(rgb):
    """Hue, saturation and value as numpy computed them, channel by channel in float32."""
    r, g, b = (rgb[:, k].astype(np.float32) / 255.0 for k in range(3))
    v = np.maximum(np.maximum(r, g), b)
    spread = v - np.minimum(np.minimum(r, g), b)
    s = np.where(v > 0, spread / np.maximum(v, 1e-12), 0.0)
    safe = np.maximum(spread, 1e-12)
    h = np.where(v == r, ((g - b) / safe) % 6.0,
                 np.where(v == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0)) * 60.0
    return np.where(spread > 0, h, 0.0), s, v


def test_compiled_hsv_is_numpys_for_every_colour():
    every = np.stack(np.meshgrid(*[np.arange(256)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(np.uint8)
    for part in np.array_split(every, 16):
        got, want = rgb_to_hsv(part), _hsv_in_numpy(part)
        for a, b in zip(got, want):
            assert a.dtype == b.dtype == np.float32 and np.array_equal(a, b)


def _histogram_in_numpy(rgb):
    """The colour histogram as numpy computed it, from numpy's hue, saturation and value."""
    from services.perception.color import MIN_CHROMA, MIN_SATURATION, N_BINS, N_GREY, N_HUE, N_SAT

    h, s, v = _hsv_in_numpy(rgb)
    chromatic = (s >= MIN_SATURATION) & (v * s >= MIN_CHROMA)
    hc, sc = h[chromatic], s[chromatic]
    t = hc / (360.0 / N_HUE)
    h_low = np.floor(t)
    h_up = t - h_low
    h_low = h_low.astype(np.int64) % N_HUE
    h_high = (h_low + 1) % N_HUE
    sat = np.clip(((sc - MIN_SATURATION) / (1.0 - MIN_SATURATION) * N_SAT).astype(np.int64), 0, N_SAT - 1)
    g = np.clip(v[~chromatic] * N_GREY - 0.5, 0.0, N_GREY - 1)
    g_low = np.minimum(g.astype(np.int64), N_GREY - 2)
    g_up = g - g_low
    grey0 = N_HUE * N_SAT
    index = np.concatenate([h_low * N_SAT + sat, h_high * N_SAT + sat, grey0 + g_low, grey0 + g_low + 1])
    weight = np.concatenate([1.0 - h_up, h_up, 1.0 - g_up, g_up])
    hist = np.bincount(index, weights=weight, minlength=N_BINS).astype(np.float32)
    return hist / hist.sum()


def test_compiled_colour_histogram_is_numpys_for_every_colour():
    from services.perception.color import color_histogram

    every = np.stack(np.meshgrid(*[np.arange(0, 256, 3)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(np.uint8)
    assert np.array_equal(color_histogram(every), _histogram_in_numpy(every))
    rng = np.random.default_rng(11)
    for _ in range(50):
        rgb = rng.integers(0, 256, size=(int(rng.integers(1, 3000)), 3)).astype(np.uint8)
        rgb[: len(rgb) // 3] = rgb[: len(rgb) // 3, :1]  # greys
        assert np.array_equal(color_histogram(rgb), _histogram_in_numpy(rgb))


def _rectangle_with_qhull(xy):
    """The minimum-area rectangle's sides as they were computed with scipy's Qhull."""
    from scipy.spatial import ConvexHull, QhullError

    from services.perception.table_size import ORIENTATION_STEP

    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        centred = xy - xy.mean(axis=0)
        along = centred @ np.linalg.svd(centred, full_matrices=False)[2][0]
        return np.array([float(np.ptp(along)), 0.0])
    edges = np.roll(hull, -1, axis=0) - hull
    angle = np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2)
    angle = np.unique(np.round(angle / ORIENTATION_STEP)) * ORIENTATION_STEP
    c, s = np.cos(angle), np.sin(angle)
    u, v = hull @ np.stack([c, s]), hull @ np.stack([-s, c])
    w, l = np.ptp(u, axis=0), np.ptp(v, axis=0)
    k = int(np.argmin(w * l))
    return np.array([max(w[k], l[k]), min(w[k], l[k])])


def test_kernel_hull_is_qhulls_and_the_rectangle_the_same():
    from scipy.spatial import ConvexHull

    from services.perception.footprint_kernels import hull_orientations
    from services.perception.table_size import ORIENTATION_STEP, min_area_rectangle

    rng = np.random.default_rng(12)
    for t in range(300):
        xy = rng.normal(size=(int(rng.integers(3, 600)), 2)) * rng.uniform(0.01, 0.3, 2)
        if t % 3:
            # Points in general position: the same vertices, counter-clockwise as Qhull's.
            vertices, _ = hull_orientations(xy[:, 0].copy(), xy[:, 1].copy(), ORIENTATION_STEP)
            hull = ConvexHull(xy).vertices
            start = int(np.flatnonzero(hull == vertices[0])[0])
            assert np.array_equal(np.roll(hull, -start), vertices)
        else:
            # On a centimetre grid (duplicates, runs that are collinear but for rounding, which
            # Qhull merges and the chain may keep), the same rectangle all the same.
            xy = np.round(xy, 2)
        assert np.array_equal(min_area_rectangle(xy), _rectangle_with_qhull(xy))
    line = np.stack([np.linspace(0, 0.1, 50), np.linspace(0, 0.05, 50)], axis=1)
    assert np.array_equal(min_area_rectangle(line), _rectangle_with_qhull(line))


def test_kernel_plane_inliers_are_numpys_float32_ones():
    from services.perception.segmentation_kernels import plane_inliers

    rng = np.random.default_rng(13)
    x, y = (rng.normal(size=5000).astype(np.float32) for _ in range(2))
    z = (np.float32(0.7) + rng.normal(size=5000) * 0.01).astype(np.float32)
    plane = np.array([0.01, -0.02, 1.0, -0.7], dtype=np.float32)
    want = np.abs(x * plane[0] + y * plane[1] + z * plane[2] + plane[3]) < np.float32(0.01)
    got = plane_inliers(x, y, z, plane, np.float32(0.01))
    assert np.array_equal(got, want) and 0 < want.sum() < 5000
