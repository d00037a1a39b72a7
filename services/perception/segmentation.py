"""Objects above the table: points -> grid/voxels -> blobs split at concave creases and steps.

Distance alone (Euclidean clustering) merges objects that touch or stand on one another. Objects
are (mostly) convex, so the surface between two of them folds *inwards*: a concave crease (a box
standing on another box, a can against a box) or a step between two parallel faces (a thin box
lying on a bigger one). The segmentation therefore

1. samples the organized cloud on a grid of ``stride`` pixels (the organized equivalent of a voxel
   grid: neighbouring pixels are neighbouring voxels; an unorganized cloud is voxelized with Open3D
   instead);
2. estimates normals on that grid from the smoothed point image (``smoothing`` pixels wide);
3. marks *boundary* pixels: where the normals ``offset`` pixels either side make a concave angle
   above ``concave_angle_deg`` (the LCCP convexity test of Stein et al. 2014 taken between pixel
   pairs), or are parallel but ``step`` apart along the normal;
4. grows blobs over the remaining pixels (4-neighbours closer than a depth-dependent distance),
   drops tiny ones, and gives the boundary pixels back to the nearest blob within
   ``assign_distance``;
5. joins blobs that are parts of one object cut in two by an occluder in front of it (the image
   line between them crosses only closer points, and their depths there agree), and touching
   blobs of the same colour whose tops are level (a bowl's inside and outside) or whose colours
   are nearly identical;
6. keeps blobs within the size limits (points and metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from services.perception.plane import signed_distance


@dataclass
class SegmentationConfig:
    """Parameters of the object segmentation (defaults suit household objects at 0.5-2 m).

    Attributes
    ----------
    min_height : float, metres
        Points closer to the table than this belong to it (the table's own RANSAC tolerance).
    stride : int, pixels
        Grid step on organized clouds. 2 keeps 1 pixel in 4 (about 3 mm apart at 1 m), enough
        for objects of a few centimetres, and makes the frame four times cheaper.
    smoothing : int, grid pixels
        Box filter width applied to the point image before normals are taken (Kinect depth is
        quantized; 4 grid pixels at stride 2 is about 1.5 cm at 1 m).
    normal_step : int, grid pixels
        Half-width of the central differences that give the normals.
    offset : int, grid pixels
        The convexity test compares the normals this far either side of a pixel, so that it sees
        the two faces of a crease rather than the blur between them.
    concave_angle_deg : float, degrees
        A concave fold sharper than this separates objects (25 degrees is above the normal noise
        of a flat face, below the 90 degrees of a box on a table or on another box).
    step : float, metres
        Two parallel faces further apart than this along their normal are different objects (a
        lying box on another one); above the depth noise of the smoothed surface.
    distance_near, distance_quadratic : float, metres and 1/metres
        Neighbouring grid pixels belong to one blob when closer than
        ``distance_near + distance_quadratic * r**2``, r their range to the sensor (the Kinect
        depth resolution falls with r**2).
    assign_distance : float, metres
        Boundary pixels join the nearest blob when they are this close to its nearest pixel.
    assign_pixels : int, grid pixels
        ... and no further away in the image.
    min_core : int, grid points
        Blobs smaller than this before boundary pixels are given back are noise.
    merge_gap_pixels : int, grid pixels
        Largest image gap between two parts of one occluded object.
    merge_depth : float, metres
        The two parts' ranges at the gap must agree within this.
    occluder_margin : float, metres
        A point in the gap occludes when it is at least this much closer than the line between
        the parts.
    occluder_fraction : float
        Fraction of the (valid) gap that must be occluded.
    colour_similarity : float
        Touching blobs whose colour histograms intersect by at least this much are one object
        (above 1 disables the colour merge).
    colour_contact : int, grid pixels
        ... when they touch along at least this many grid pixels,
    part_contact : int, grid pixels
        The two colour-identity rules (``colour_identical`` and :func:`part_of`) need only this
        many touching pixels: a piece of one object of one colour (a mug's handle) may meet it
        along a few pixels only; the level-tops rule keeps ``colour_contact``.
    contact_pixels : int, grid pixels
        ... a pixel touching the other blob when within this many grid pixels of it,
    top_tolerance : float, metres
        ... and when their highest points above the table differ by at most this much,
    colour_identical : float
        ... or, whatever their heights, when their histograms intersect by at least this much (one
        object of one colour, e.g. a toy car's cabin on its body; two printed boxes stacked do
        not come this close).
    min_points, max_points : int, input points
        Object size limits in points of the full cloud. 500 points is a 4 cm object at 1.3 m with
        a 640x480 sensor; 200000 is two thirds of such a frame.
    min_size, max_size : float, metres
        Limits on the largest side of the object's axis-aligned extent: 2 cm (a bottle cap) to
        1 m (a large box; tables and walls are larger).
    voxel : float, metres
        Voxel size for unorganized clouds.
    """

    min_height: float = 0.01
    stride: int = 2
    smoothing: int = 4
    normal_step: int = 1
    offset: int = 2
    concave_angle_deg: float = 25.0
    step: float = 0.008
    distance_near: float = 0.005
    distance_quadratic: float = 0.01
    assign_distance: float = 0.02
    assign_pixels: int = 5
    min_core: int = 50
    merge_gap_pixels: int = 60
    merge_depth: float = 0.05
    occluder_margin: float = 0.02
    occluder_fraction: float = 0.8
    colour_similarity: float = 0.6
    top_tolerance: float = 0.02
    colour_identical: float = 0.8
    colour_contact: int = 10
    part_contact: int = 2
    contact_pixels: int = 3
    min_points: int = 500
    max_points: int = 200000
    min_size: float = 0.02
    max_size: float = 1.0
    voxel: float = 0.005


# --------------------------------------------------------------------------- organized clouds

def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product over the last axis of length 3 (column arithmetic: numpy's
    reductions over a length-3 axis, norms and einsum, are several times slower)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distance between corresponding points [..., 3]."""
    d = a - b
    return _dot(d, d)


def _nan_box_filter(image: np.ndarray, valid: np.ndarray, width: int) -> np.ndarray:
    """Mean of the valid neighbours in a ``width`` box, per channel; NaN where invalid."""
    weight = ndimage.uniform_filter(valid.astype(np.float32), width, mode="constant")
    filled = np.where(valid[..., None], image, 0.0).astype(np.float32)
    out = np.empty_like(filled)
    for ch in range(3):
        out[..., ch] = ndimage.uniform_filter(filled[..., ch], width, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        out /= weight[..., None]
    out[~valid] = np.nan
    return out


def grid_normals(grid: np.ndarray, viewpoint, smoothing: int, step: int):
    """Normals of an organized point image from central differences of its smoothed points.

    Parameters
    ----------
    grid : ndarray of shape (H, W, 3), metres
        NaN where invalid.
    viewpoint : array-like of shape (3,)
    smoothing : int
        Box filter width (pixels); 1 disables smoothing.
    step : int
        Half-width of the central differences (pixels).

    Returns
    -------
    normals : ndarray of float32, shape (H, W, 3)
        Unit normals towards the viewpoint, NaN where undefined.
    smoothed : ndarray of float32, shape (H, W, 3)
        The smoothed points.
    """
    valid = np.isfinite(grid).all(axis=-1)
    smoothed = _nan_box_filter(grid, valid, smoothing) if smoothing > 1 else grid.astype(np.float32)
    dx = np.full_like(smoothed, np.nan)
    dy = np.full_like(smoothed, np.nan)
    dx[:, step:-step] = smoothed[:, 2 * step:] - smoothed[:, :-2 * step]
    dy[step:-step, :] = smoothed[2 * step:, :] - smoothed[:-2 * step, :]
    normals = np.cross(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        normals /= np.sqrt(_dot(normals, normals))[..., None]
    to_view = np.asarray(viewpoint, dtype=np.float32) - smoothed
    flip = _dot(normals, to_view) < 0
    normals[flip] *= -1
    return normals, smoothed


def crease_boundary(normals: np.ndarray, smoothed: np.ndarray, config: SegmentationConfig) -> np.ndarray:
    """Pixels on a concave crease or a step between parallel faces, shape (H, W) bool."""
    h, w, _ = normals.shape
    s = config.offset
    boundary = np.zeros((h, w), dtype=bool)
    cos_limit = np.cos(np.deg2rad(config.concave_angle_deg))
    for axis in (0, 1):
        if axis == 1:
            na, nb, xa, xb = normals[:, :-2 * s], normals[:, 2 * s:], smoothed[:, :-2 * s], smoothed[:, 2 * s:]
        else:
            na, nb, xa, xb = normals[:-2 * s], normals[2 * s:], smoothed[:-2 * s], smoothed[2 * s:]
        cos = _dot(na, nb)
        d = xa - xb
        # LCCP: the fold is convex when the normals open away from each other, (na - nb).d > 0.
        da, db = _dot(na, d), _dot(nb, d)
        concave = da - db < 0
        along = np.abs(da) + np.abs(db)
        with np.errstate(invalid="ignore"):
            cut = ((cos < cos_limit) & concave) | ((cos >= cos_limit) & (along > 2 * config.step))
        if axis == 1:
            boundary[:, s:-s] |= cut
        else:
            boundary[s:-s] |= cut
    # A one-pixel band can leak through diagonal gaps; two pixels do not.
    return ndimage.binary_dilation(boundary)


def _grid_components(grid: np.ndarray, mask: np.ndarray, ranges: np.ndarray,
                     config: SegmentationConfig) -> np.ndarray:
    """Connected components of ``mask`` over 4-neighbours closer than the range-dependent limit.

    ``ranges`` (H, W) is each point's distance to the sensor.
    """
    h, w, _ = grid.shape
    flat = grid.reshape(-1, 3)
    flat_mask = mask.ravel()
    idx = np.flatnonzero(flat_mask)
    node = np.full(h * w, -1, dtype=np.int64)
    node[idx] = np.arange(len(idx))
    rows, cols = [], []
    for off, inside in ((1, (idx % w) < w - 1), (w, idx < (h - 1) * w)):
        a = idx[inside]
        b = a + off
        keep = flat_mask[b]
        a, b = a[keep], b[keep]
        z = ranges.ravel()[a]
        limit = config.distance_near + config.distance_quadratic * z * z
        near = _sq_dist(flat[a], flat[b]) < limit * limit
        rows.append(node[a[near]])
        cols.append(node[b[near]])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(len(idx), len(idx)))
    _, labels = connected_components(graph, directed=False)
    out = np.full(h * w, -1, dtype=np.int64)
    out[idx] = labels
    return out.reshape(h, w)


def _relabel(labels: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Keep the labels where ``keep[label]``; renumber them 0..K-1, -1 elsewhere."""
    lut = np.full(len(keep) + 1, -1, dtype=np.int64)
    lut[:-1][keep] = np.arange(int(keep.sum()))
    return lut[labels]  # label -1 indexes the extra last entry, which stays -1


def part_of(hist_a: np.ndarray, hist_b: np.ndarray, size_a: int, size_b: int,
            config: SegmentationConfig) -> bool:
    """Whether the smaller of two touching blobs has the colour of the larger one's main part.

    An object with a part of another colour (a toy car's black tyres, a label) has a histogram
    that no single-coloured piece of it matches by ``colour_identical``; the piece (the car's
    cabin cut from its body by the crease test) still has the colour most of the object has. The
    larger blob's histogram is renormalized over the bins the smaller one occupies; the smaller
    joins when that renormalized histogram matches its own by ``colour_identical`` and those bins
    hold at least ``colour_similarity`` of the larger blob.
    """
    small, large = (hist_a, hist_b) if size_a <= size_b else (hist_b, hist_a)
    support = small > 0.02
    cover = float(large[support].sum())
    if cover < config.colour_similarity:
        return False
    return float(np.minimum(small[support], large[support] / cover).sum()) >= config.colour_identical


def merge_same_colour_neighbours(grid: np.ndarray, colors: np.ndarray | None, labels: np.ndarray,
                                 config: SegmentationConfig, heights: np.ndarray | None = None) -> np.ndarray:
    """Join touching blobs of the same colour (the inside and outside of a bowl or a mug).

    The crease test cuts a container's interior from its outer wall (the interior is concave).
    Two blobs are joined when at least ``colour_contact`` grid pixels of one lie within
    ``contact_pixels`` image pixels and ``assign_distance`` metres of the other, and their colour
    histograms (hard bins, :func:`services.perception.color.color_bins`) intersect by at least
    ``colour_similarity``, and (when ``heights`` above the table are given) their highest points
    are within ``top_tolerance`` of each other: a bowl's inside reaches up to its rim, a box
    standing on another box rises above it. Blobs whose histograms intersect by at least
    ``colour_identical`` are joined whatever their heights (one object of one colour). Objects of
    different colours that touch stay apart.

    Returns
    -------
    labels : ndarray of int, shape (H, W)
        Renumbered labels (-1 for none).
    """
    from services.perception.color import MERGE_BINS, MERGE_HUES, color_bins, histogram_intersection, label_histograms

    n = int(labels.max()) + 1
    if n < 2 or colors is None or config.colour_similarity > 1.0:
        return labels
    h, w = labels.shape
    pair_keys = []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        for k in range(1, config.contact_pixels + 1):
            r, c = dr * k, dc * k
            c0, c1 = max(0, -c), w - max(0, c)  # columns of the first pixel of each pair
            a = labels[:h - r, c0:c1]
            b = labels[r:, c0 + c:c1 + c]
            touch = (a >= 0) & (b >= 0) & (a != b)
            if not touch.any():
                continue
            with np.errstate(invalid="ignore"):
                gap = grid[:h - r, c0:c1][touch] - grid[r:, c0 + c:c1 + c][touch]
                near = _dot(gap, gap) < config.assign_distance ** 2
            la, lb = a[touch][near], b[touch][near]
            pair_keys.append(np.minimum(la, lb) * n + np.maximum(la, lb))
    if not pair_keys:
        return labels
    keys, counts = np.unique(np.concatenate(pair_keys), return_counts=True)
    contacts = {(int(key // n), int(key % n)): int(cnt) for key, cnt in zip(keys, counts)}
    if not contacts:
        return labels
    flat = labels.ravel()
    labelled = flat >= 0
    hists = label_histograms(color_bins(colors[labelled], MERGE_HUES), flat[labelled], n, MERGE_BINS)
    if heights is not None:
        tops = ndimage.maximum(np.nan_to_num(heights, nan=-np.inf), labels, index=np.arange(n))
    else:
        tops = np.zeros(n)
    sizes = np.bincount(flat[labelled], minlength=n)
    parent = np.arange(n)

    def root(k):
        while parent[k] != k:
            k = parent[k]
        return k

    for (x, y), count in sorted(contacts.items(), key=lambda kv: -kv[1]):
        if count < config.part_contact:
            continue
        similarity = histogram_intersection(hists[x], hists[y])
        level = abs(tops[x] - tops[y]) <= config.top_tolerance and count >= config.colour_contact
        if similarity >= config.colour_identical or (level and similarity >= config.colour_similarity) \
                or part_of(hists[x], hists[y], sizes[x], sizes[y], config):
            parent[root(y)] = root(x)
    roots = np.array([root(k) for k in range(n)])
    _, compact = np.unique(roots, return_inverse=True)
    return np.append(compact, -1)[labels]


def merge_occluded_parts(ranges: np.ndarray, labels: np.ndarray, config: SegmentationConfig) -> np.ndarray:
    """Join blobs that are one object seen on both sides of an occluder in front of it.

    Two blobs are joined when the image line between their nearest pixels is at most
    ``merge_gap_pixels`` long, their depths at its ends agree within ``merge_depth``, and at least
    ``occluder_fraction`` of the valid points on the line are ``occluder_margin`` closer to the
    sensor than the line itself.

    Returns
    -------
    labels : ndarray of int, shape (H, W)
        Renumbered labels (-1 for none).
    """
    n = int(labels.max()) + 1
    if n < 2:
        return labels
    pixels = [np.argwhere(labels == k) for k in range(n)]
    # Only the outline matters for nearest pixels; a subsample keeps the cost low.
    trees = [cKDTree(p[:: max(1, len(p) // 400)]) for p in pixels]
    parent = np.arange(n)

    def root(k):
        while parent[k] != k:
            k = parent[k]
        return k

    for a in range(n):
        pa = trees[a].data
        for b in range(a + 1, n):
            dist, j = trees[b].query(pa, distance_upper_bound=config.merge_gap_pixels)
            m = int(np.argmin(dist))
            if not np.isfinite(dist[m]) or dist[m] < 2:
                continue  # too far apart, or touching (then the crease test split them on purpose)
            p0, p1 = pa[m].astype(int), trees[b].data[j[m]].astype(int)
            z0, z1 = ranges[p0[0], p0[1]], ranges[p1[0], p1[1]]
            if not abs(z0 - z1) <= config.merge_depth:
                continue
            t = np.linspace(0.0, 1.0, int(dist[m]) + 2)[1:-1]
            rr = np.round(p0[0] + (p1[0] - p0[0]) * t).astype(int)
            cc = np.round(p0[1] + (p1[1] - p0[1]) * t).astype(int)
            between = labels[rr, cc]
            zb = ranges[rr, cc]
            gap = (between != a) & (between != b) & np.isfinite(zb)
            if gap.sum() < 2:
                continue
            occluded = gap & (zb < z0 + (z1 - z0) * t - config.occluder_margin)
            if occluded.sum() >= config.occluder_fraction * gap.sum():
                parent[root(b)] = root(a)
    roots = np.array([root(k) for k in range(n)])
    _, compact = np.unique(roots, return_inverse=True)
    lut = np.append(compact, -1)
    return lut[labels]


def segment_organized(points: np.ndarray, candidate: np.ndarray, width: int, height: int,
                      viewpoint, config: SegmentationConfig, colors: np.ndarray | None = None,
                      plane: np.ndarray | None = None):
    """Segment the candidate (above-table) points of an organized cloud.

    Parameters
    ----------
    points : ndarray of float32, shape (height * width, 3), metres
        Row-major, NaN for invalid pixels.
    candidate : ndarray of bool, shape (height * width,)
        Points that may belong to objects (valid, above the table, not on a wall).
    width, height : int
    viewpoint : array-like of shape (3,)
    config : SegmentationConfig
    colors : ndarray of uint8, shape (height * width, 3), or None
        RGB; when given, touching blobs of the same colour are joined.
    plane : ndarray of shape (4,) or None
        The table (unit normal upwards); when given, the colour merge only joins blobs whose tops
        are level (see :func:`merge_same_colour_neighbours`).

    Returns
    -------
    labels : ndarray of int64, shape (height * width,)
        Object index per point, -1 for none (size limits not applied yet).
    normals : ndarray of float32, shape (height * width, 3)
        Grid normals (towards the viewpoint) at the sampled pixels, NaN elsewhere; used by the
        shape descriptor.
    sampled : ndarray of bool, shape (height * width,)
        The pixels of the grid.
    """
    s = max(1, int(config.stride))
    image = points.reshape(height, width, 3)
    full_grid = image[::s, ::s]
    full_cand = candidate.reshape(height, width)[::s, ::s]
    gh, gw = full_cand.shape
    grid_labels = np.full((gh, gw), -1, dtype=np.int64)
    grid_normals_out = np.full((gh, gw, 3), np.nan, dtype=np.float32)
    rows_any, cols_any = np.flatnonzero(full_cand.any(axis=1)), np.flatnonzero(full_cand.any(axis=0))
    if len(rows_any):
        # Work only on the window around the candidates (plus what the filters reach): the
        # objects cover a small part of the image, and every step below is per pixel.
        margin = config.smoothing + config.normal_step + config.offset + 2
        r0, r1 = max(0, rows_any[0] - margin), min(gh, rows_any[-1] + margin + 1)
        c0, c1 = max(0, cols_any[0] - margin), min(gw, cols_any[-1] + margin + 1)
        grid = np.ascontiguousarray(full_grid[r0:r1, c0:c1])
        cand_grid = full_cand[r0:r1, c0:c1]
        normals, smoothed = grid_normals(grid, viewpoint, config.smoothing, config.normal_step)
        boundary = crease_boundary(normals, smoothed, config)
        core = cand_grid & ~boundary
        # Distances to the sensor: depth noise and occlusion are about range, whatever the frame.
        ranges = np.sqrt(_sq_dist(grid, np.asarray(viewpoint, dtype=np.float32)))
        labels = _grid_components(grid, core, ranges, config)
        counts = np.bincount(labels[labels >= 0], minlength=1)
        labels = _relabel(labels, counts >= config.min_core)
        if labels.max() >= 0:
            # Boundary (and small-blob) pixels go to the nearest kept blob, if close in 3D.
            dist, (ri, ci) = ndimage.distance_transform_edt(labels < 0, return_indices=True)
            nearest = labels[ri, ci]
            with np.errstate(invalid="ignore"):
                give = cand_grid & (labels < 0) & (nearest >= 0) & (dist <= config.assign_pixels)
                give[give] = _sq_dist(grid[give], grid[ri[give], ci[give]]) < config.assign_distance ** 2
            labels[give] = nearest[give]
            labels = merge_occluded_parts(ranges, labels, config)
            if colors is not None:
                grid_colors = colors.reshape(height, width, 3)[::s, ::s][r0:r1, c0:c1].reshape(-1, 3)
                heights = None if plane is None else signed_distance(grid, plane)
                labels = merge_same_colour_neighbours(grid, grid_colors, labels, config, heights)
        grid_labels[r0:r1, c0:c1] = labels
        grid_normals_out[r0:r1, c0:c1] = normals
    labels, grid = grid_labels, full_grid

    # Back to full resolution: every candidate pixel takes its grid cell's label when it lies on
    # the same surface (close to the cell's sampled point).
    full = np.full(height * width, -1, dtype=np.int64)
    idx = np.flatnonzero(candidate)
    cell_r, cell_c = (idx // width) // s, (idx % width) // s
    cell_labels = labels[cell_r, cell_c]
    labelled = cell_labels >= 0
    idx, cell_r, cell_c, cell_labels = idx[labelled], cell_r[labelled], cell_c[labelled], cell_labels[labelled]
    with np.errstate(invalid="ignore"):
        same = _sq_dist(np.take(points, idx, axis=0), grid[cell_r, cell_c]) < config.assign_distance ** 2
    full[idx[same]] = cell_labels[same]

    sampled = np.zeros((height, width), dtype=bool)
    sampled[::s, ::s] = True
    full_normals = np.full((height, width, 3), np.nan, dtype=np.float32)
    full_normals[::s, ::s] = grid_normals_out
    return full, full_normals.reshape(-1, 3), sampled.ravel()


# --------------------------------------------------------------------------- unorganized clouds

def segment_unorganized(points: np.ndarray, candidate: np.ndarray, viewpoint, config: SegmentationConfig):
    """Segment the candidate points of an unorganized cloud (voxel grid, kNN normals).

    Same contract as :func:`segment_organized`; ``sampled`` marks one point per voxel.
    """
    n_all = len(points)
    labels_full = np.full(n_all, -1, dtype=np.int64)
    normals_full = np.full((n_all, 3), np.nan, dtype=np.float32)
    sampled = np.zeros(n_all, dtype=bool)
    idx = np.flatnonzero(candidate)
    if len(idx) < 3:
        return labels_full, normals_full, sampled
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[idx].astype(np.float64)))
    lo, hi = cloud.get_min_bound(), cloud.get_max_bound()
    down, _, traces = cloud.voxel_down_sample_and_trace(config.voxel, lo, hi, False)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    down.orient_normals_towards_camera_location(np.asarray(viewpoint, dtype=np.float64))
    vp = np.asarray(down.points)
    vn = np.asarray(down.normals)
    tree = cKDTree(vp)
    pairs = tree.query_pairs(2.0 * config.voxel, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    cos = _dot(vn[a], vn[b])
    d = vp[a] - vp[b]
    da, db = _dot(vn[a], d), _dot(vn[b], d)
    concave = da - db < 0
    cos_limit = np.cos(np.deg2rad(config.concave_angle_deg))
    along = np.abs(da) + np.abs(db)
    cut = ((cos < cos_limit) & concave) | ((cos >= cos_limit) & (along > 2 * config.step))
    # As on the grid: both ends of a cut edge are boundary, the rest grows blobs, and the
    # boundary voxels then join the nearest blob.
    m = len(vp)
    boundary = np.zeros(m, dtype=bool)
    boundary[a[cut]] = True
    boundary[b[cut]] = True
    keep = ~boundary[a] & ~boundary[b]
    graph = coo_matrix((np.ones(int(keep.sum()), dtype=np.int8), (a[keep], b[keep])), shape=(m, m))
    _, vlabels = connected_components(graph, directed=False)
    vlabels[boundary] = -1
    core = np.flatnonzero(~boundary)
    if len(core) and boundary.any():
        dist, j = cKDTree(vp[core]).query(vp[boundary], distance_upper_bound=config.assign_distance)
        found = np.isfinite(dist)
        vlabels[np.flatnonzero(boundary)[found]] = vlabels[core[j[found]]]
    for v, members in enumerate(traces):
        members = np.asarray(members)
        labels_full[idx[members]] = vlabels[v]
        sampled[idx[members[0]]] = True
        normals_full[idx[members[0]]] = vn[v]
    return labels_full, normals_full, sampled


def size_filter(points: np.ndarray, labels: np.ndarray, config: SegmentationConfig) -> list[np.ndarray]:
    """Point indices of each blob within the size limits, largest first.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    labels : ndarray of int, shape (N,)
        -1 for no blob.
    config : SegmentationConfig

    Returns
    -------
    objects : list of ndarray of int64
    """
    labelled = np.flatnonzero(labels >= 0)
    if len(labelled) == 0:
        return []
    order = labelled[np.argsort(labels[labelled], kind="stable")]
    sorted_labels = labels[order]
    starts = np.flatnonzero(np.r_[True, sorted_labels[1:] != sorted_labels[:-1]])
    sizes = np.diff(np.r_[starts, len(order)])
    # Per-blob extents in one pass: columns made contiguous, then max/min by segment.
    cols = np.take(points, order, axis=0).T.copy()
    side = np.max(np.maximum.reduceat(cols, starts, axis=1) - np.minimum.reduceat(cols, starts, axis=1), axis=0)
    objects = []
    for start, size, extent in zip(starts, sizes, side):
        if config.min_points <= size <= config.max_points and config.min_size <= extent <= config.max_size:
            objects.append(order[start:start + size])
    objects.sort(key=len, reverse=True)
    return objects
