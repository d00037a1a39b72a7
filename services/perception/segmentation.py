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


def planar(image: np.ndarray) -> np.ndarray:
    """``image`` (..., 3) with each channel stored contiguously (the same shape, a view).

    numpy works on the whole array in memory order and keeps that order in its results, so the
    elementwise steps cost the same, while every per-channel access (``_dot``, the filters, a
    coordinate's column) reads contiguous memory instead of every third value.
    """
    return np.moveaxis(np.ascontiguousarray(np.moveaxis(image, -1, 0)), 0, -1)


def _isfinite3(image: np.ndarray) -> np.ndarray:
    """Where all three channels of ``image`` (..., 3) are finite."""
    return np.isfinite(image[..., 0]) & np.isfinite(image[..., 1]) & np.isfinite(image[..., 2])


def _nan_box_filter(image: np.ndarray, valid: np.ndarray, width: int) -> np.ndarray:
    """Mean of the valid neighbours in a ``width`` box, per channel; NaN where invalid."""
    weight = ndimage.uniform_filter(valid.astype(np.float32), width, mode="constant")
    out = np.empty((3, *valid.shape), dtype=np.float32)
    for ch in range(3):
        filled = np.where(valid, image[..., ch], np.float32(0.0)).astype(np.float32, copy=False)
        ndimage.uniform_filter(filled, width, mode="constant", output=out[ch])
    with np.errstate(invalid="ignore", divide="ignore"):
        out /= weight
    np.copyto(out, np.float32(np.nan), where=~valid)
    return np.moveaxis(out, 0, -1)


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
        Unit normals towards the viewpoint, NaN where undefined (channels stored apart, see
        :func:`planar`).
    smoothed : ndarray of float32, shape (H, W, 3)
        The smoothed points.
    """
    valid = _isfinite3(grid)
    smoothed = _nan_box_filter(grid, valid, smoothing) if smoothing > 1 else planar(grid.astype(np.float32))
    dx = np.full_like(smoothed, np.nan)
    dy = np.full_like(smoothed, np.nan)
    dx[:, step:-step] = smoothed[:, 2 * step:] - smoothed[:, :-2 * step]
    dy[step:-step, :] = smoothed[2 * step:, :] - smoothed[:-2 * step, :]
    # dx x dy, written out per channel (the products and differences of np.cross).
    normals = np.empty((3, *valid.shape), dtype=np.float32)
    normals[0] = dx[..., 1] * dy[..., 2] - dx[..., 2] * dy[..., 1]
    normals[1] = dx[..., 2] * dy[..., 0] - dx[..., 0] * dy[..., 2]
    normals[2] = dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]
    normals = np.moveaxis(normals, 0, -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        normals /= np.sqrt(_dot(normals, normals))[..., None]
    to_view = np.asarray(viewpoint, dtype=np.float32) - smoothed
    flip = _dot(normals, to_view) < 0
    np.negative(normals, out=normals, where=flip[..., None])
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

    ``ranges`` (H, W) is each point's distance to the sensor. Labels are numbered in the raster
    order of each component's first pixel, -1 outside ``mask``.

    The graph is drawn into an image of twice the size, pixel (r, c) at (2r, 2c) and the edge
    between two neighbours on the pixel between them, set when the two are close enough; the
    components of that image (scipy's ``ndimage.label``, 4-connected) are those of the graph, in
    the same order (a component's first pixel in raster order is always one of its nodes).
    """
    h, w, _ = grid.shape
    limit = config.distance_near + config.distance_quadratic * ranges * ranges
    up = np.zeros((2 * h - 1, 2 * w - 1), dtype=bool)
    up[::2, ::2] = mask
    with np.errstate(invalid="ignore"):
        # The limit of the first pixel of each pair (left, top), as the pair list had it.
        across = _sq_dist(grid[:, :-1], grid[:, 1:]) < limit[:, :-1] * limit[:, :-1]
        down = _sq_dist(grid[:-1], grid[1:]) < limit[:-1] * limit[:-1]
    up[::2, 1::2] = mask[:, :-1] & mask[:, 1:] & across
    up[1::2, ::2] = mask[:-1] & mask[1:] & down
    labels, _ = ndimage.label(up)
    return labels[::2, ::2].astype(np.int64) - 1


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
    compact = labels.astype(np.int32)  # half the memory to compare, twelve times
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        for k in range(1, config.contact_pixels + 1):
            r, c = dr * k, dc * k
            c0, c1 = max(0, -c), w - max(0, c)  # columns of the first pixel of each pair
            a = labels[:h - r, c0:c1]
            b = labels[r:, c0 + c:c1 + c]
            rows, cols = np.nonzero(compact[:h - r, c0:c1] != compact[r:, c0 + c:c1 + c])
            both = (a[rows, cols] >= 0) & (b[rows, cols] >= 0)
            rows, cols = rows[both], cols[both]
            if not len(rows):
                continue
            with np.errstate(invalid="ignore"):
                gap = grid[rows, cols + c0] - grid[rows + r, cols + c0 + c]
                near = _dot(gap, gap) < config.assign_distance ** 2
            la, lb = a[rows[near], cols[near]], b[rows[near], cols[near]]
            pair_keys.append(np.minimum(la, lb) * n + np.maximum(la, lb))
    if not pair_keys:
        return labels
    keys, counts = np.unique(np.concatenate(pair_keys), return_counts=True)
    contacts = {(int(key // n), int(key % n)): int(cnt) for key, cnt in zip(keys, counts)}
    if not contacts:
        return labels
    flat = labels.ravel()
    labelled = flat >= 0
    sizes = np.bincount(flat[labelled], minlength=n)
    # Colours only of the blobs in a contact the loop below looks at (the others' stay zero).
    involved = np.zeros(n, dtype=bool)
    for (x, y), count in contacts.items():
        if count >= config.part_contact:
            involved[x] = involved[y] = True
    pick = np.flatnonzero(labelled)
    pick = pick[involved[flat[pick]]]
    hists = label_histograms(color_bins(colors[pick], MERGE_HUES), flat[pick], n, MERGE_BINS)
    tops = np.zeros(n)
    if heights is not None:
        tops = np.full(n, -np.inf)
        np.maximum.at(tops, flat[labelled], np.nan_to_num(heights.ravel()[labelled], nan=-np.inf))
    joined = []
    for (x, y), count in contacts.items():
        if count < config.part_contact:
            continue
        similarity = histogram_intersection(hists[x], hists[y])
        level = abs(tops[x] - tops[y]) <= config.top_tolerance and count >= config.colour_contact
        if similarity >= config.colour_identical or (level and similarity >= config.colour_similarity) \
                or part_of(hists[x], hists[y], sizes[x], sizes[y], config):
            joined.append((x, y))
    return np.append(joined_blobs(n, joined), -1)[labels]


def joined_blobs(n: int, pairs: list[tuple[int, int]]) -> np.ndarray:
    """The blob each of ``n`` blobs becomes when every pair in ``pairs`` is joined.

    Each pair is decided on the two original blobs alone, never on what was joined before, so the
    result is the connected components of the graph of pairs.

    Returns
    -------
    labels : ndarray of int, shape (n,)
        0 .. k-1, numbered in the order of each joined blob's lowest original label.
    """
    a, b = np.array(pairs, dtype=np.int64).reshape(-1, 2).T
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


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
    # Each blob's pixels (row, column) in row-major order, as np.argwhere(labels == k) gives them.
    where = np.flatnonzero(labels >= 0)
    order = where[np.argsort(labels.ravel()[where], kind="stable")]
    starts = np.r_[0, np.cumsum(np.bincount(labels.ravel()[where], minlength=n))]
    rc = np.stack(np.divmod(order, labels.shape[1]), axis=1)
    pixels = [rc[starts[k]:starts[k + 1]] for k in range(n)]
    # Only the outline matters for nearest pixels; a subsample keeps the cost low.
    outline = [p[:: max(1, len(p) // 400)].astype(np.float64) for p in pixels]
    trees: dict[int, cKDTree] = {}  # built when a blob is first queried
    # Bounding boxes: a pair whose boxes are further apart than the gap has no pair of pixels
    # close enough, and needs no query.
    lo = np.array([p.min(axis=0) if len(p) else (np.inf, np.inf) for p in pixels])
    hi = np.array([p.max(axis=0) if len(p) else (-np.inf, -np.inf) for p in pixels])
    with np.errstate(invalid="ignore"):
        apart = np.maximum(0, np.maximum(lo[None, :] - hi[:, None], lo[:, None] - hi[None, :]))
    near = np.hypot(apart[..., 0], apart[..., 1]) <= config.merge_gap_pixels + 1
    joined = []
    for a in range(n):
        pa = outline[a]
        for b in np.flatnonzero(near[a, a + 1:]) + a + 1:
            if b not in trees:
                trees[b] = cKDTree(outline[b])
            dist, j = trees[b].query(pa, distance_upper_bound=config.merge_gap_pixels)
            m = int(np.argmin(dist))
            if not np.isfinite(dist[m]) or dist[m] < 2:
                continue  # too far apart, or touching (then the crease test split them on purpose)
            p0, p1 = pa[m].astype(int), outline[b][j[m]].astype(int)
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
                joined.append((a, b))
    return np.append(joined_blobs(n, joined), -1)[labels]


def segment_grid(grid: np.ndarray, candidate: np.ndarray, viewpoint, config: SegmentationConfig,
                 colors: np.ndarray | None = None, heights: np.ndarray | None = None):
    """Segment the candidate (above-table) pixels of an organized cloud's grid.

    Parameters
    ----------
    grid : ndarray of float32, shape (gh, gw, 3), metres
        The cloud's points at every ``config.stride``-th row and column, NaN where invalid.
    candidate : ndarray of bool, shape (gh, gw)
        Grid pixels that may belong to objects (valid, above the table).
    viewpoint : array-like of shape (3,)
    config : SegmentationConfig
    colors : ndarray of uint8, shape (gh, gw, 3), or None
        RGB of the grid pixels; when given, touching blobs of the same colour are joined.
    heights : ndarray of float32, shape (gh, gw), or None
        Height of each grid point above the table (metres, NaN where invalid); when given, the
        colour merge only joins blobs whose tops are level (see :func:`merge_same_colour_neighbours`).

    Returns
    -------
    labels : ndarray of int64, shape (gh, gw)
        Object index per grid pixel, -1 for none (size limits not applied yet).
    normals : ndarray of float32, shape (gh, gw, 3)
        Grid normals (towards the viewpoint), NaN outside the candidates' window; used by the
        shape descriptor.
    """
    gh, gw = candidate.shape
    grid_labels = np.full((gh, gw), -1, dtype=np.int64)
    grid_normals_out = np.full((gh, gw, 3), np.nan, dtype=np.float32)
    rows_any, cols_any = np.flatnonzero(candidate.any(axis=1)), np.flatnonzero(candidate.any(axis=0))
    if not len(rows_any):
        return grid_labels, grid_normals_out
    # Work only on the window around the candidates (plus what the filters reach): the objects
    # cover a small part of the image, and every step below is per pixel.
    margin = config.smoothing + config.normal_step + config.offset + 2
    r0, r1 = max(0, rows_any[0] - margin), min(gh, rows_any[-1] + margin + 1)
    c0, c1 = max(0, cols_any[0] - margin), min(gw, cols_any[-1] + margin + 1)
    window = planar(grid[r0:r1, c0:c1])
    cand = candidate[r0:r1, c0:c1]
    normals, smoothed = grid_normals(window, viewpoint, config.smoothing, config.normal_step)
    boundary = crease_boundary(normals, smoothed, config)
    core = cand & ~boundary
    # Distances to the sensor: depth noise and occlusion are about range, whatever the frame.
    ranges = np.sqrt(_sq_dist(window, np.asarray(viewpoint, dtype=np.float32)))
    labels = _grid_components(window, core, ranges, config)
    counts = np.bincount(labels[labels >= 0], minlength=1)
    labels = _relabel(labels, counts >= config.min_core)
    if labels.max() >= 0:
        # Boundary (and small-blob) pixels go to the nearest kept blob, if close in 3D.
        dist, (ri, ci) = ndimage.distance_transform_edt(labels < 0, return_indices=True)
        nearest = labels[ri, ci]
        with np.errstate(invalid="ignore"):
            give = cand & (labels < 0) & (nearest >= 0) & (dist <= config.assign_pixels)
            give[give] = _sq_dist(window[give], window[ri[give], ci[give]]) < config.assign_distance ** 2
        labels[give] = nearest[give]
        labels = merge_occluded_parts(ranges, labels, config)
        if colors is not None:
            window_colors = colors[r0:r1, c0:c1].reshape(-1, 3)
            window_heights = None if heights is None else heights[r0:r1, c0:c1]
            labels = merge_same_colour_neighbours(window, window_colors, labels, config, window_heights)
    grid_labels[r0:r1, c0:c1] = labels
    grid_normals_out[r0:r1, c0:c1] = normals
    return grid_labels, grid_normals_out


def grid_members(points: np.ndarray, width: int, height: int, grid: np.ndarray, labels: np.ndarray,
                 plane: np.ndarray, config: SegmentationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Back to full resolution: the cloud's points in each labelled grid cell.

    A pixel of the cloud takes its grid cell's label when it is a candidate (more than
    ``config.min_height`` above the table) and lies on the same surface as the cell's sampled
    point (within ``config.assign_distance``). Only the pixels of labelled cells are looked at.

    Parameters
    ----------
    points : ndarray of float32, shape (height * width, 3), metres
    width, height : int
    grid : ndarray of float32, shape (gh, gw, 3)
        ``points`` at every ``config.stride``-th row and column.
    labels : ndarray of int, shape (gh, gw)
        Grid labels (-1 none), from :func:`segment_grid`.
    plane : ndarray of shape (4,)
        The table, unit normal towards the sensor.
    config : SegmentationConfig

    Returns
    -------
    index : ndarray of int64, shape (M,)
        The labelled points' indices in ``points``, by label and ascending within a label.
    label : ndarray of int64, shape (M,)
        Their labels.
    """
    s = max(1, int(config.stride))
    cell_r, cell_c = np.nonzero(labels >= 0)
    cell_labels = labels[cell_r, cell_c]
    cell_points = grid[cell_r, cell_c]
    # The s x s pixels of each cell, in row-major order of the image.
    dr, dc = np.divmod(np.arange(s * s), s)
    rows = (cell_r * s)[:, None] + dr
    cols = (cell_c * s)[:, None] + dc
    cell = np.broadcast_to(np.arange(len(cell_r))[:, None], rows.shape)
    index = rows * width + cols
    if height % s or width % s:  # cells on the last row or column may be cut by the border
        inside = (rows < height) & (cols < width)
        index, cell, rows = index[inside], cell[inside], rows[inside]
    else:
        index, cell, rows = index.ravel(), cell.ravel(), rows.ravel()
    # Per coordinate (contiguous columns), the same arithmetic as signed_distance and _sq_dist.
    p = [points[:, k][index] for k in range(3)]
    q = [cell_points[:, k][cell] for k in range(3)]
    a, b, c, d = (np.float32(v) for v in plane)
    gap = [p[k] - q[k] for k in range(3)]
    with np.errstate(invalid="ignore"):
        keep = (p[0] * a + p[1] * b + p[2] * c + d > config.min_height) & \
            (gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2] < config.assign_distance ** 2)
    index, label, rows = index[keep], cell_labels[cell[keep]], rows[keep]
    # Cells come row-major, so the pixels of one image row are in ascending order already: a
    # stable sort by row, then by label, orders them (small integers: numpy's radix sort).
    order = np.argsort(rows.astype(np.int16 if height < 2**15 else np.int64), kind="stable")
    index, label = index[order], label[order]
    order = np.argsort(label.astype(np.int16 if len(cell_r) < 2**15 else np.int64), kind="stable")
    return index[order], label[order]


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
    order = labelled[np.argsort(labels[labelled], kind="stable")]
    return sized_blobs(points, order, labels[order], config)


def sized_blobs(points: np.ndarray, index: np.ndarray, label: np.ndarray,
                config: SegmentationConfig) -> list[np.ndarray]:
    """:func:`size_filter` of labelled points given as ``index`` (M,) and ``label`` (M,), sorted by label.

    Returns
    -------
    objects : list of ndarray of int64
        The ``index`` entries of each label within the size limits, largest first.
    """
    if len(index) == 0:
        return []
    starts = np.flatnonzero(np.r_[True, label[1:] != label[:-1]])
    return within_limits(points, [index[a:b] for a, b in zip(starts, np.r_[starts[1:], len(index)])], config)


def within_limits(points: np.ndarray, blobs: list[np.ndarray], config: SegmentationConfig) -> list[np.ndarray]:
    """The ``blobs`` (point index arrays) within the size limits, largest first (stable)."""
    if not blobs:
        return []
    sizes = np.array([len(b) for b in blobs])
    order = np.concatenate(blobs)
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    # Per-blob extents in one pass: columns made contiguous, then max/min by segment.
    cols = np.take(points, order, axis=0).T.copy()
    side = np.max(np.maximum.reduceat(cols, starts, axis=1) - np.minimum.reduceat(cols, starts, axis=1), axis=0)
    objects = [b for b, size, extent in zip(blobs, sizes, side)
               if config.min_points <= size <= config.max_points and config.min_size <= extent <= config.max_size]
    objects.sort(key=len, reverse=True)
    return objects
