"""Compiled kernels of the organized segmentation's per-pixel steps (numba, ``cache=True``), the
table's RANSAC scoring (its first step) among them.

Each kernel does what the numpy code it replaced did, in the same float32 arithmetic and order
(every threshold handed in as float32, as numpy compares a float32 array with a Python float),
so that the labels and points are the same to the last pixel: one pass over the pixels instead of
a dozen numpy calls each making a frame-sized temporary.
"""
from __future__ import annotations

import numpy as np

from services.perception.compiled import kernel
from services.perception.union_find import join, root


@kernel
def grid_members(points, width, height, stride, grid, labels, plane, min_height, assign_distance2):
    """The cloud's points in each labelled grid cell (see ``segmentation.grid_members``).

    ``points`` (height * width, 3) float32, ``grid`` (gh, gw, 3) float32 (the points of every
    ``stride``-th row and column), ``labels`` (gh, gw) int64, ``plane`` (4,) float32;
    ``min_height`` and ``assign_distance2`` float32. A pixel of a labelled cell is kept when it is
    more than ``min_height`` above the plane and closer than ``sqrt(assign_distance2)`` to its
    cell's point. Returns the kept pixels' indices (M,) by label and ascending within a label, and
    their labels (M,).
    """
    gh, gw = labels.shape
    a, b, c, d = plane[0], plane[1], plane[2], plane[3]
    n_labels = 0
    cells = 0
    for r in range(gh):
        for col in range(gw):
            if labels[r, col] >= 0:
                cells += 1
                if labels[r, col] + 1 > n_labels:
                    n_labels = labels[r, col] + 1
    count = np.zeros(n_labels + 1, dtype=np.int64)
    kept = np.empty(cells * stride * stride, dtype=np.int64)
    kept_label = np.empty(cells * stride * stride, dtype=np.int64)
    n = 0
    # Image row by image row: the kept pixels come in ascending index order.
    for r in range(gh):
        for dr in range(stride):
            row = r * stride + dr
            if row >= height:
                break
            for col in range(gw):
                label = labels[r, col]
                if label < 0:
                    continue
                qx, qy, qz = grid[r, col, 0], grid[r, col, 1], grid[r, col, 2]
                for dc in range(stride):
                    column = col * stride + dc
                    if column >= width:
                        break
                    index = row * width + column
                    px, py, pz = points[index, 0], points[index, 1], points[index, 2]
                    gx, gy, gz = px - qx, py - qy, pz - qz
                    if px * a + py * b + pz * c + d > min_height and gx * gx + gy * gy + gz * gz < assign_distance2:
                        kept[n] = index
                        kept_label[n] = label
                        count[label + 1] += 1
                        n += 1
    for k in range(n_labels):
        count[k + 1] += count[k]
    index_out = np.empty(n, dtype=np.int64)
    label_out = np.empty(n, dtype=np.int64)
    for t in range(n):
        label = kept_label[t]
        index_out[count[label]] = kept[t]
        label_out[count[label]] = label
        count[label] += 1
    return index_out, label_out


@kernel
def _uniform_line(line, size, out):
    """scipy's ``uniform_filter1d`` of one line (mode "constant", cval 0, origin 0): the mean of
    ``line[i - size // 2 : i + size - size // 2]`` from a running sum in double that adds and
    removes one value at a time, as its C loop does."""
    length = len(line)
    before = size // 2
    tmp = 0.0
    for k in range(size):
        at = k - before
        if 0 <= at < length:
            tmp += line[at]
    out[0] = tmp / size
    for i in range(1, length):
        enter, leave = i - 1 + size - before, i - 1 - before
        v_enter = np.float64(line[enter]) if 0 <= enter < length else 0.0
        v_leave = np.float64(line[leave]) if 0 <= leave < length else 0.0
        tmp += v_enter - v_leave
        out[i] = tmp / size


@kernel
def uniform_filter(image, size):
    """``scipy.ndimage.uniform_filter(image, size, mode="constant")`` of a float32 (H, W) image:
    the columns first, then the rows, the pass between them stored as float32. The column pass
    runs along the rows with one running sum per column (each column's sums in the order of its
    own line, read contiguously)."""
    h, w = image.shape
    before = size // 2
    between = np.empty((h, w), dtype=np.float32)
    tmp = np.zeros(w)
    for k in range(size):
        at = k - before
        if 0 <= at < h:
            for c in range(w):
                tmp[c] += image[at, c]
    for c in range(w):
        between[0, c] = tmp[c] / size
    for i in range(1, h):
        enter, leave = i - 1 + size - before, i - 1 - before
        for c in range(w):
            v_enter = np.float64(image[enter, c]) if 0 <= enter < h else 0.0
            v_leave = np.float64(image[leave, c]) if 0 <= leave < h else 0.0
            tmp[c] += v_enter - v_leave
            between[i, c] = tmp[c] / size
    out = np.empty((h, w), dtype=np.float32)
    for r in range(h):
        _uniform_line(between[r], size, out[r])
    return out


@kernel
def normals_and_creases(grid, viewpoint, smoothing, step, offset, cos_limit, step_limit):
    """Normals of the smoothed point image and the crease pixels (see ``creases``).

    ``grid`` (H, W, 3) float32, NaN where invalid; ``viewpoint`` (3,) float32; ``cos_limit``
    float64 (the cosine of the concave angle), ``step_limit`` float32 (twice the step). Returns
    the normals (3, H, W) float32 (unit, towards the viewpoint, NaN where undefined) and the
    boundary (H, W) bool, dilated by a cross.
    """
    h, w, _ = grid.shape
    valid = np.empty((h, w), dtype=np.float32)
    for r in range(h):
        for c in range(w):
            ok = np.isfinite(grid[r, c, 0]) and np.isfinite(grid[r, c, 1]) and np.isfinite(grid[r, c, 2])
            valid[r, c] = 1.0 if ok else 0.0
    smoothed = np.empty((3, h, w), dtype=np.float32)
    if smoothing > 1:
        weight = uniform_filter(valid, smoothing)
        filled = np.empty((h, w), dtype=np.float32)
        for ch in range(3):
            for r in range(h):
                for c in range(w):
                    filled[r, c] = grid[r, c, ch] if valid[r, c] else np.float32(0.0)
            mean = uniform_filter(filled, smoothing)
            for r in range(h):
                for c in range(w):
                    smoothed[ch, r, c] = mean[r, c] / weight[r, c] if valid[r, c] else np.float32(np.nan)
    else:
        for ch in range(3):
            for r in range(h):
                for c in range(w):
                    smoothed[ch, r, c] = grid[r, c, ch]
    normals = np.full((3, h, w), np.float32(np.nan), dtype=np.float32)
    vx, vy, vz = viewpoint[0], viewpoint[1], viewpoint[2]
    for r in range(step, h - step):
        for c in range(step, w - step):
            ax = smoothed[0, r, c + step] - smoothed[0, r, c - step]
            ay = smoothed[1, r, c + step] - smoothed[1, r, c - step]
            az = smoothed[2, r, c + step] - smoothed[2, r, c - step]
            bx = smoothed[0, r + step, c] - smoothed[0, r - step, c]
            by = smoothed[1, r + step, c] - smoothed[1, r - step, c]
            bz = smoothed[2, r + step, c] - smoothed[2, r - step, c]
            nx = ay * bz - az * by
            ny = az * bx - ax * bz
            nz = ax * by - ay * bx
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            nx, ny, nz = nx / norm, ny / norm, nz / norm
            tx = vx - smoothed[0, r, c]
            ty = vy - smoothed[1, r, c]
            tz = vz - smoothed[2, r, c]
            if nx * tx + ny * ty + nz * tz < 0:
                nx, ny, nz = -nx, -ny, -nz
            normals[0, r, c] = nx
            normals[1, r, c] = ny
            normals[2, r, c] = nz
    cut = np.zeros((h, w), dtype=np.bool_)
    s = offset
    for axis in range(2):
        dr, dc = (1, 0) if axis == 0 else (0, 1)
        for r in range(s * dr, h - s * dr):
            for c in range(s * dc, w - s * dc):
                ra, ca, rb, cb = r - s * dr, c - s * dc, r + s * dr, c + s * dc
                n0a, n1a, n2a = normals[0, ra, ca], normals[1, ra, ca], normals[2, ra, ca]
                n0b, n1b, n2b = normals[0, rb, cb], normals[1, rb, cb], normals[2, rb, cb]
                cos = n0a * n0b + n1a * n1b + n2a * n2b
                d0 = smoothed[0, ra, ca] - smoothed[0, rb, cb]
                d1 = smoothed[1, ra, ca] - smoothed[1, rb, cb]
                d2 = smoothed[2, ra, ca] - smoothed[2, rb, cb]
                da = n0a * d0 + n1a * d1 + n2a * d2
                db = n0b * d0 + n1b * d1 + n2b * d2
                # LCCP: the fold is convex when the normals open away from each other.
                concave = da - db < 0
                along = abs(da) + abs(db)
                if (cos < cos_limit and concave) or (cos >= cos_limit and along > step_limit):
                    cut[r, c] = True
    # A one-pixel band can leak through diagonal gaps; two pixels do not.
    boundary = np.zeros((h, w), dtype=np.bool_)
    for r in range(h):
        for c in range(w):
            boundary[r, c] = cut[r, c] or (r > 0 and cut[r - 1, c]) or (r + 1 < h and cut[r + 1, c]) \
                or (c > 0 and cut[r, c - 1]) or (c + 1 < w and cut[r, c + 1])
    return normals, boundary


@kernel
def nearest_pixels(pa, pb, lo, hi, bound):
    """The nearest pair of pixels between two blobs, or none within ``bound``.

    ``pa`` (k, 2) and ``pb`` (l, 2) float64 pixel coordinates (row, column); ``lo``, ``hi`` (2,)
    the box of ``pb``. For each pixel of ``pa``, in order, its nearest pixel of ``pb`` (the first
    of equally near ones) closer than ``bound``; of those the first nearest. A pixel of ``pa``
    whose distance to the box is no less than the nearest found so far cannot come before it and
    is skipped. Returns (row of ``pa``, row of ``pb``, distance), (-1, -1, inf) when no pair is
    closer than ``bound``.
    """
    best2 = bound * bound
    best_i, best_j = -1, -1
    for i in range(pa.shape[0]):
        r, c = pa[i, 0], pa[i, 1]
        offr = max(0.0, max(lo[0] - r, r - hi[0]))
        offc = max(0.0, max(lo[1] - c, c - hi[1]))
        if offr * offr + offc * offc >= best2:
            continue
        for j in range(pb.shape[0]):
            dr, dc = r - pb[j, 0], c - pb[j, 1]
            d2 = dr * dr + dc * dc
            if d2 < best2:
                best2, best_i, best_j = d2, i, j
    if best_i < 0:
        return -1, -1, np.inf
    return best_i, best_j, np.sqrt(best2)


@kernel
def contact_counts(labels, x, y, z, reach, near2, n):
    """How many pixel pairs of two blobs touch, shape (n, n) int64, upper triangle (a < b).

    ``labels`` (H, W) int64 (-1: none), ``x``, ``y``, ``z`` (H, W) float32 the points. A pair is
    a pixel and the pixel ``k = 1 .. reach`` steps from it along a row, a column or a diagonal
    (four directions forward), of two different blobs, closer than ``sqrt(near2)`` (float32).
    """
    h, w = labels.shape
    count = np.zeros((n, n), dtype=np.int64)
    for r in range(h):
        for c in range(w):
            la = labels[r, c]
            if la < 0:
                continue
            for direction in range(4):
                dr, dc = (0, 1) if direction == 0 else (1, 0) if direction == 1 else (1, 1) if direction == 2 else (1, -1)
                for k in range(1, reach + 1):
                    r2, c2 = r + dr * k, c + dc * k
                    if r2 >= h or c2 < 0 or c2 >= w:
                        break
                    lb = labels[r2, c2]
                    if lb < 0 or lb == la:
                        continue
                    gx, gy, gz = x[r, c] - x[r2, c2], y[r, c] - y[r2, c2], z[r, c] - z[r2, c2]
                    if gx * gx + gy * gy + gz * gz < near2:
                        if la < lb:
                            count[la, lb] += 1
                        else:
                            count[lb, la] += 1
    return count


@kernel
def plane_inlier_counts(nf, of, x, y, z, distance):
    """Inliers of each plane hypothesis, shape (k,) int64.

    ``nf`` (k, 3) and ``of`` (k,) float32 the hypotheses' unit normals and offsets; ``x``, ``y``,
    ``z`` (n,) float32 the points; ``distance`` float32. A point is an inlier when
    ``|((a x + b y) + c z) + d| < distance`` in float32, as the numpy expression it replaced
    computed it.
    """
    k = nf.shape[0]
    counts = np.zeros(k, dtype=np.int64)
    for h in range(k):
        a, b, c, d = nf[h, 0], nf[h, 1], nf[h, 2], of[h]
        total = 0
        for i in range(len(x)):
            if abs(a * x[i] + b * y[i] + c * z[i] + d) < distance:
                total += 1
        counts[h] = total
    return counts


@kernel
def grid_components(grid, mask, ranges, near, quadratic):
    """Connected components of ``mask`` (H, W) over 4-neighbours closer than the range-dependent
    limit ``near + quadratic * r * r`` of the first pixel of each pair (left, top), shape (H, W)
    int64: numbered in the raster order of each component's first pixel, -1 outside ``mask``.

    ``grid`` (H, W, 3) float32 the points, ``ranges`` (H, W) float32 their ranges, ``near`` and
    ``quadratic`` float32: the float32 arithmetic of the numpy expressions it replaced.
    """
    h, w = mask.shape
    parent = np.arange(h * w)
    for r in range(h):
        for c in range(w):
            if not mask[r, c]:
                continue
            limit = near + quadratic * ranges[r, c] * ranges[r, c]
            limit2 = limit * limit
            i = r * w + c
            for dr, dc in ((0, 1), (1, 0)):
                r2, c2 = r + dr, c + dc
                if r2 >= h or c2 >= w or not mask[r2, c2]:
                    continue
                gx = grid[r, c, 0] - grid[r2, c2, 0]
                gy = grid[r, c, 1] - grid[r2, c2, 1]
                gz = grid[r, c, 2] - grid[r2, c2, 2]
                if gx * gx + gy * gy + gz * gz < limit2:
                    join(parent, i, r2 * w + c2)
    labels = np.full((h, w), -1, dtype=np.int64)
    number = np.full(h * w, -1, dtype=np.int64)
    count = 0
    for r in range(h):
        for c in range(w):
            if not mask[r, c]:
                continue
            a = root(parent, r * w + c)
            if number[a] < 0:
                number[a] = count
                count += 1
            labels[r, c] = number[a]
    return labels


@kernel
def plane_inliers(x, y, z, plane, distance):
    """Which points (n,) are within ``distance`` of ``plane`` (4,), both float32: ``|((a x + b y)
    + c z) + d| < distance`` in float32, as the numpy expression it replaced."""
    a, b, c, d = plane[0], plane[1], plane[2], plane[3]
    inside = np.empty(len(x), dtype=np.bool_)
    for i in range(len(x)):
        inside[i] = abs(a * x[i] + b * y[i] + c * z[i] + d) < distance
    return inside
