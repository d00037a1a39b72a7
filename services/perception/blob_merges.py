"""Blobs of one object joined: parts seen on both sides of an occluder, touching pieces of one colour.

The crease test of the segmentation (:mod:`services.perception.creases`) cuts objects apart at
concave folds, and with them a container's inside from its outside, a toy car's cabin from its
body; an occluder in front of an object cuts it in two as well. :func:`merge_occluded_parts` joins
two blobs when the image line between them crosses only closer points and their depths at its ends
agree; :func:`merge_same_colour_neighbours` joins touching blobs of the same colour whose tops are
level, whose colours are nearly identical, or of which the smaller has the colour of the larger's
main part (:func:`part_of`). Each pair is decided on the two original blobs alone
(:func:`joined_blobs`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from services.perception import segmentation_kernels as kernels
from services.perception.color import MERGE_BINS, MERGE_HUES, color_bins, histogram_intersection, label_histograms
from services.perception.radix import stable_order

if TYPE_CHECKING:
    from services.perception.segmentation import SegmentationConfig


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
    n = int(labels.max()) + 1
    if n < 2 or colors is None or config.colour_similarity > 1.0:
        return labels
    # Every pixel against those up to ``contact_pixels`` away in the four forward directions
    # (one compiled pass; the same float32 distances as the per-direction comparisons it replaced).
    touching = kernels.contact_counts(np.ascontiguousarray(labels, dtype=np.int64),
                                      *(np.ascontiguousarray(grid[..., k], dtype=np.float32) for k in range(3)),
                                      int(config.contact_pixels), np.float32(config.assign_distance ** 2), n)
    xs, ys = np.nonzero(touching)
    contacts = {(int(x), int(y)): int(touching[x, y]) for x, y in zip(xs, ys)}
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
        # Each blob's highest point: the heights sorted by blob, then one maximum per segment
        # (numpy's ufunc.at is several times slower).
        by_blob = stable_order(flat[labelled], n)
        level = np.nan_to_num(heights.ravel()[labelled], nan=-np.inf)[by_blob]
        starts = np.r_[0, np.cumsum(sizes)[:-1]]
        tops[sizes > 0] = np.maximum.reduceat(level, starts[sizes > 0])
    joined = []
    for (x, y), count in contacts.items():
        if count < config.part_contact:
            continue
        similarity = histogram_intersection(hists[x], hists[y])
        level = abs(tops[x] - tops[y]) <= config.top_tolerance and count >= config.colour_contact
        if similarity >= config.colour_identical or (level and similarity >= config.colour_similarity) \
                or part_of(hists[x], hists[y], sizes[x], sizes[y], config):
            joined.append((x, y))
    if not joined:  # every blob stays itself
        return labels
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
    if not pairs:
        return np.arange(n)
    a, b = np.array(pairs, dtype=np.int64).reshape(-1, 2).T
    # CSR rows made here (sorted by ``a``): scipy skips the COO checks and conversion; the labels
    # do not depend on the order of the edges.
    order = stable_order(a, n)
    graph = csr_matrix((np.ones(len(a), dtype=np.int8), b[order], np.r_[0, np.cumsum(np.bincount(a, minlength=n))]),
                       shape=(n, n))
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
    order = where[stable_order(labels.ravel()[where], n)]
    starts = np.r_[0, np.cumsum(np.bincount(labels.ravel()[where], minlength=n))]
    rc = np.stack(np.divmod(order, labels.shape[1]), axis=1)
    pixels = [rc[starts[k]:starts[k + 1]] for k in range(n)]
    # Only the outline matters for nearest pixels; a subsample keeps the cost low.
    outline = [p[:: max(1, len(p) // 400)].astype(np.float64) for p in pixels]
    # Bounding boxes: a pair whose boxes are further apart than the gap has no pair of pixels
    # close enough, and needs no query.
    lo, hi = np.full((n, 2), np.inf), np.full((n, 2), -np.inf)
    full = starts[1:] > starts[:-1]
    if full.any():  # one pass over the sorted pixels; the segments of empty blobs left out
        lo[full] = np.minimum.reduceat(rc, starts[:-1][full], axis=0)
        hi[full] = np.maximum.reduceat(rc, starts[:-1][full], axis=0)
    with np.errstate(invalid="ignore"):
        apart = np.maximum(0, np.maximum(lo[None, :] - hi[:, None], lo[:, None] - hi[None, :]))
    near = np.hypot(apart[..., 0], apart[..., 1]) <= config.merge_gap_pixels + 1
    joined = []
    for a in range(n):
        pa = outline[a]
        for b in np.flatnonzero(near[a, a + 1:]) + a + 1:
            # The kernel skips the pixels of a whose distance to b's box is no less than the
            # nearest pair found so far (at first the gap): they cannot be nearer.
            m, j, dist = kernels.nearest_pixels(pa, outline[b], lo[b], hi[b], float(config.merge_gap_pixels))
            if m < 0 or dist < 2:
                continue  # too far apart, or touching (then the crease test split them on purpose)
            p0, p1 = pa[m].astype(int), outline[b][j].astype(int)
            z0, z1 = ranges[p0[0], p0[1]], ranges[p1[0], p1[1]]
            if not abs(z0 - z1) <= config.merge_depth:
                continue
            t = np.linspace(0.0, 1.0, int(dist) + 2)[1:-1]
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
    if not joined:  # every blob stays itself
        return labels
    return np.append(joined_blobs(n, joined), -1)[labels]
