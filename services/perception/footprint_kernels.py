"""Compiled kernels of the footprint rule (:func:`services.perception.table_size.footprint_mask`).

The rule is the same as it was in numpy and scipy: voxel centroids, each centroid's ``THIN_RADIUS``
ball, the linearity of its covariance, the surface's pieces and the appendages connected within
``LINK``, the appendages that run level along the body's outline and touch it. An object is a few
hundred to a few thousand voxels, and in numpy each of these steps was a handful of calls on small
arrays: some 150 calls per object, most of an object's time in their overhead. Here each step is
one loop, compiled by numba (``cache=True``: compiled once per machine, kept in ``__pycache__``).

What is kept exactly as numpy had it, so that the footprints are the same to the point:

* the voxel centroids: per voxel the sums of its points in their order (``np.bincount``'s order),
  divided by the count;
* the neighbour balls: every centroid within ``THIN_RADIUS`` (a pair when the squared distance, as
  ``(dx*dx + dy*dy) + dz*dz``, is at most the radius squared), and the links within ``LINK``;
* the eigenvalues in closed form (Smith 1961), the same expression as before, from the ball's raw
  second moments minus the product of its means;
* the quantiles: numpy's linear method, ``(n - 1) q`` and its two-sided interpolation.

The sums of a ball's moments run over its members in another order than ``np.bincount`` over the
pairs did, and the appendage's direction is the principal axis of its 2x2 covariance in closed
form rather than an SVD: the last bits of a linearity or an angle can move, so a voxel exactly at
a threshold could fall the other way (none did on the 45 mOSD learn scenes and the simulated
scenario: ``benchmarks/perception_same_outputs.py``).

The kernels are compiled with the options of :mod:`services.perception.compiled`.
"""
from __future__ import annotations

import numpy as np

from services.perception.compiled import kernel
from services.perception.union_find import join, root


@kernel
def voxel_centroids(p, voxel):
    """Centroids (3, m) of the occupied voxels of ``p`` (n, 3) float64, each point's voxel (n,) and
    each voxel's number of points (m,) float64.

    The voxels are numbered in the order of their keys (``np.unique``'s order), the sums taken
    point by point in the points' order.
    """
    n = p.shape[0]
    low = np.empty(3)
    for k in range(3):
        low[k] = p[0, k]
        for i in range(1, n):
            if p[i, k] < low[k]:
                low[k] = p[i, k]
    cell = np.empty((n, 3), dtype=np.int64)
    dims = np.zeros(3, dtype=np.int64)
    for i in range(n):
        for k in range(3):
            c = np.int64(np.floor((p[i, k] - low[k]) / voxel))
            cell[i, k] = c
            if c + 1 > dims[k]:
                dims[k] = c + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    cells = dims[0] * dims[1] * dims[2]
    voxel_of = np.empty(n, dtype=np.int64)
    if cells <= max(4 * n, 1 << 16):
        rank = np.zeros(cells, dtype=np.int64)
        for i in range(n):
            rank[key[i]] = 1
        m = 0
        for c in range(cells):
            if rank[c]:
                rank[c] = m
                m += 1
        for i in range(n):
            voxel_of[i] = rank[key[i]]
    else:
        order = np.argsort(key, kind="mergesort")
        m = 0
        previous = -1
        for t in range(n):
            i = order[t]
            if key[i] != previous:
                previous = key[i]
                m += 1
            voxel_of[i] = m - 1
    total = np.zeros((3, m))
    count = np.zeros(m)
    for i in range(n):
        v = voxel_of[i]
        count[v] += 1.0
        for k in range(3):
            total[k, v] += p[i, k]
    for k in range(3):
        for v in range(m):
            total[k, v] /= count[v]
    return total, voxel_of, count


@kernel
def neighbour_balls(xyz, radius):
    """Each point's neighbours closer than ``radius``, itself excluded, as CSR rows.

    ``xyz`` (3, m) metres. Returns ``start`` (m + 1,) and ``member`` (2 pairs,): the neighbours of
    point ``i`` are ``member[start[i]:start[i + 1]]``.
    The points are binned in cubes of side ``radius``: a neighbour is in one of the 27 around.
    """
    m = xyz.shape[1]
    low = np.empty(3)
    for k in range(3):
        low[k] = xyz[k, 0]
        for i in range(1, m):
            if xyz[k, i] < low[k]:
                low[k] = xyz[k, i]
    cell = np.empty((3, m), dtype=np.int64)
    dims = np.zeros(3, dtype=np.int64)
    for i in range(m):
        for k in range(3):
            c = np.int64((xyz[k, i] - low[k]) / radius)
            cell[k, i] = c
            if c + 1 > dims[k]:
                dims[k] = c + 1
    cells = dims[0] * dims[1] * dims[2]
    key = (cell[0] * dims[1] + cell[1]) * dims[2] + cell[2]
    first = np.zeros(cells + 1, dtype=np.int64)
    for i in range(m):
        first[key[i] + 1] += 1
    for c in range(cells):
        first[c + 1] += first[c]
    slot = first[:-1].copy()
    binned = np.empty(m, dtype=np.int64)
    for i in range(m):
        binned[slot[key[i]]] = i
        slot[key[i]] += 1
    # The coordinates in cell order: the inner loop reads them contiguously.
    bx, by, bz = xyz[0][binned], xyz[1][binned], xyz[2][binned]
    # Each pair once: a cell against itself (j after i) and against the 13 cells after it in
    # key order among its 26 neighbours. The first sweep counts the candidates (an upper bound of
    # the pairs, so that the second never grows its arrays), the second tests them.
    r2 = radius * radius
    n_pairs = 0
    for sweep in range(2):
        if sweep == 1:
            pa = np.empty(n_pairs, dtype=np.int64)
            pb = np.empty(n_pairs, dtype=np.int64)
            n_pairs = 0
        for a in range(dims[0]):
            for b in range(dims[1]):
                for c in range(dims[2]):
                    k = (a * dims[1] + b) * dims[2] + c
                    size = first[k + 1] - first[k]
                    if size == 0:
                        continue
                    for da in range(0, 2):
                        if a + da >= dims[0]:
                            continue
                        for db in range(-1, 2):
                            if da == 0 and db < 0 or not 0 <= b + db < dims[1]:
                                continue
                            for dc in range(-1, 2):
                                if da == 0 and db == 0 and dc < 0 or not 0 <= c + dc < dims[2]:
                                    continue
                                other = ((a + da) * dims[1] + b + db) * dims[2] + c + dc
                                if sweep == 0:
                                    if other == k:
                                        n_pairs += size * (size - 1) // 2
                                    else:
                                        n_pairs += size * (first[other + 1] - first[other])
                                    continue
                                for s in range(first[k], first[k + 1]):
                                    xi, yi, zi = bx[s], by[s], bz[s]
                                    for t in range(s + 1 if other == k else first[other], first[other + 1]):
                                        gx, gy, gz = xi - bx[t], yi - by[t], zi - bz[t]
                                        if (gx * gx + gy * gy) + gz * gz <= r2:
                                            pa[n_pairs] = binned[s]
                                            pb[n_pairs] = binned[t]
                                            n_pairs += 1
    start = np.zeros(m + 1, dtype=np.int64)
    for t in range(n_pairs):
        start[pa[t] + 1] += 1
        start[pb[t] + 1] += 1
    for i in range(m):
        start[i + 1] += start[i]
    member = np.empty(start[m], dtype=np.int64)
    fill = start[:-1].copy()
    for t in range(n_pairs):
        i, j = pa[t], pb[t]
        member[fill[i]] = j
        fill[i] += 1
        member[fill[j]] = i
        fill[j] += 1
    return start, member


@kernel
def ball_eigenvalues(xyz, start, member):
    """The two largest eigenvalues (l2, l1) of each point's ball covariance, shapes (m,).

    The ball of point ``i`` is itself and ``member[start[i]:start[i + 1]]``; its covariance the raw
    second moments minus the product of the means (as Open3D's ``estimate_covariances``); the
    eigenvalues of the symmetric 3x3 matrix in closed form (Smith 1961).
    """
    m = xyz.shape[1]
    l1 = np.empty(m)
    l2 = np.empty(m)
    for i in range(m):
        x, y, z = xyz[0, i], xyz[1, i], xyz[2, i]
        sx, sy, sz = x, y, z
        sxx, syy, szz, sxy, syz, sxz = x * x, y * y, z * z, x * y, y * z, x * z
        for t in range(start[i], start[i + 1]):
            j = member[t]
            x, y, z = xyz[0, j], xyz[1, j], xyz[2, j]
            sx += x
            sy += y
            sz += z
            sxx += x * x
            syy += y * y
            szz += z * z
            sxy += x * y
            syz += y * z
            sxz += x * z
        n = float(start[i + 1] - start[i] + 1)
        mx, my, mz = sx / n, sy / n, sz / n
        a, b, c = sxx / n - mx * mx, syy / n - my * my, szz / n - mz * mz
        d, e, f = sxy / n - mx * my, syz / n - my * mz, sxz / n - mx * mz
        q = (a + b + c) / 3.0
        off = d * d + e * e + f * f
        p = np.sqrt(((a - q) ** 2 + (b - q) ** 2 + (c - q) ** 2 + 2.0 * off) / 6.0)
        inv = 1.0 / p if p > 0 else 0.0
        a, b, c, d, e, f = (a - q) * inv, (b - q) * inv, (c - q) * inv, d * inv, e * inv, f * inv
        half_det = (a * (b * c - e * e) - d * (d * c - e * f) + f * (d * e - b * f)) / 2.0
        phi = np.arccos(min(max(half_det, -1.0), 1.0)) / 3.0
        first = q + 2.0 * p * np.cos(phi)
        third = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
        l1[i] = first
        l2[i] = 3.0 * q - first - third
    return l2, l1


@kernel
def thin_voxels(xyz, start, member, linearity):
    """Which points (m,) have a line for a ball (``start``, ``member``: :func:`neighbour_balls`):
    the linearity ``(l1 - l2) / l1`` of the ball's covariance above ``linearity``."""
    l2, l1 = ball_eigenvalues(xyz, start, member)
    thin = np.empty(len(l1), dtype=np.bool_)
    for i in range(len(l1)):
        thin[i] = (l1[i] - l2[i]) > linearity * max(l1[i], 1e-18)
    return thin


@kernel
def linked_components(xyz, start, member, link, node):
    """Component (m,) of each point with ``node`` True, joined by neighbours closer than ``link``
    that are both nodes; -1 where ``node`` is False. Components are numbered from 0 in the order of
    their first point."""
    m = xyz.shape[1]
    parent = np.arange(m)
    l2 = link * link
    for i in range(m):
        if not node[i]:
            continue
        for t in range(start[i], start[i + 1]):
            j = member[t]
            if j < i or not node[j]:
                continue
            gx, gy, gz = xyz[0, i] - xyz[0, j], xyz[1, i] - xyz[1, j], xyz[2, i] - xyz[2, j]
            if (gx * gx + gy * gy) + gz * gz <= l2:
                join(parent, i, j)
    label = np.full(m, -1, dtype=np.int64)
    number = np.full(m, -1, dtype=np.int64)
    count = 0
    for i in range(m):
        if node[i]:
            r = root(parent, i)
            if number[r] < 0:
                number[r] = count
                count += 1
            label[i] = number[r]
    return label


@kernel
def _quantile_sorted(v, q):
    """``np.quantile(v, q)`` (linear) of sorted ``v``: numpy's virtual index and interpolation."""
    virtual = (len(v) - 1) * q
    previous = np.floor(virtual)
    gamma = virtual - previous
    at = int(previous)
    below = v[at]
    above = v[at + 1] if at + 1 < len(v) else v[at]
    diff = above - below
    if gamma >= 0.5:
        return above - diff * (1 - gamma)
    return below + diff * gamma


@kernel
def footprint_voxels(xyz, count, normal, basis, thin_radius, linearity, mostly_thin, link, body_piece,
                     on_outline, level, min_appendage):
    """Which voxels count in the footprint (m,), or all True (see ``footprint_mask``).

    ``xyz`` (3, m) voxel centroids, ``count`` (m,) points per voxel, ``normal`` (3,) the table's
    unit normal, ``basis`` (2, 3) two unit vectors spanning the table.
    """
    m = xyz.shape[1]
    start, member = neighbour_balls(xyz, max(thin_radius, link))
    if link > thin_radius:
        # The balls are the wider radius; the covariances take the thin radius only.
        thin = thin_voxels(xyz, *neighbour_balls(xyz, thin_radius), linearity)
    else:
        thin = thin_voxels(xyz, start, member, linearity)
    thin_points = 0.0
    total = 0.0
    for i in range(m):
        total += count[i]
        if thin[i]:
            thin_points += count[i]
    counts = np.ones(m, dtype=np.bool_)
    if thin_points == 0 or thin_points / total > mostly_thin:
        return counts
    surface = ~thin
    piece = linked_components(xyz, start, member, link, surface)
    n_pieces = piece.max() + 1
    piece_size = np.zeros(n_pieces, dtype=np.int64)
    for i in range(m):
        if piece[i] >= 0:
            piece_size[piece[i]] += 1
    largest = piece_size.max()
    for i in range(m):
        counts[i] = piece[i] >= 0 and piece_size[piece[i]] >= body_piece * largest
    rest = ~counts
    appendage = linked_components(xyz, start, member, link, rest)
    n_appendages = appendage.max() + 1
    if n_appendages == 0:
        return counts
    xy = np.empty((2, m))
    height = np.empty(m)
    for i in range(m):
        x, y, z = xyz[0, i], xyz[1, i], xyz[2, i]
        xy[0, i] = basis[0, 0] * x + basis[0, 1] * y + basis[0, 2] * z
        xy[1, i] = basis[1, 0] * x + basis[1, 1] * y + basis[1, 2] * z
        height[i] = normal[0] * x + normal[1] * y + normal[2] * z
    n_body = 0
    for i in range(m):
        if counts[i]:
            n_body += 1
    body = np.empty(n_body, dtype=np.int64)
    k = 0
    for i in range(m):
        if counts[i]:
            body[k] = i
            k += 1
    # The appendages' voxels grouped by appendage, in index order within each.
    size = np.zeros(n_appendages + 1, dtype=np.int64)
    for i in range(m):
        if appendage[i] >= 0:
            size[appendage[i] + 1] += 1
    first = np.cumsum(size)
    slot = first[:-1].copy()
    grouped = np.empty(first[-1], dtype=np.int64)
    for i in range(m):
        g = appendage[i]
        if g >= 0:
            grouped[slot[g]] = i
            slot[g] += 1
    joins = np.zeros(n_appendages, dtype=np.bool_)
    across = np.empty(n_body)
    for g in range(n_appendages):
        lo, hi = first[g], first[g + 1]
        k = hi - lo
        if k < min_appendage:
            continue
        members = grouped[lo:hi]
        h = np.sort(height[members])
        if _quantile_sorted(h, 0.95) - _quantile_sorted(h, 0.05) > level:
            continue  # it rises and falls: a handle, not an edge of a box
        cx, cy = 0.0, 0.0
        for i in members:
            cx += xy[0, i]
            cy += xy[1, i]
        cx /= k
        cy /= k
        sxx, syy, sxy = 0.0, 0.0, 0.0
        for i in members:
            dx, dy = xy[0, i] - cx, xy[1, i] - cy
            sxx += dx * dx
            syy += dy * dy
            sxy += dx * dy
        angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # the principal axis of the covariance
        ux, uy = -np.sin(angle), np.cos(angle)          # across it
        if n_body == 0:
            continue
        for t in range(n_body):
            i = body[t]
            across[t] = (xy[0, i] - cx) * ux + (xy[1, i] - cy) * uy
        a = np.sort(across)
        # How far the body reaches past the appendage's line on its lesser side (robust to a
        # stray point): about 0 for an edge of the outline, the body's half-width for a handle.
        if min(_quantile_sorted(a, 0.98), -_quantile_sorted(a, 0.02)) > on_outline:
            continue
        # It touches the body when one of its voxels links to a body voxel.
        l2 = link * link
        for i in members:
            for t in range(start[i], start[i + 1]):
                j = member[t]
                if not rest[j]:  # a body voxel
                    gx, gy, gz = xyz[0, i] - xyz[0, j], xyz[1, i] - xyz[1, j], xyz[2, i] - xyz[2, j]
                    if (gx * gx + gy * gy) + gz * gz <= l2:
                        joins[g] = True
                        break
            if joins[g]:
                break
    for g in range(n_appendages):
        if joins[g]:
            for t in range(first[g], first[g + 1]):
                counts[grouped[t]] = True
    return counts


@kernel
def outside_octagon(x, y):
    """Which of the 2-D points ``x``, ``y`` (n,) float64 may be vertices of their convex hull
    (Akl & Toussaint 1978), shape (n,) bool: all but those strictly inside the polygon of the
    points extreme in eight directions (every 45 degrees, counter-clockwise from +x), which is
    inside the hull. The extremes are the first of equal ones (``np.argmax``'s), the tests the
    same float64 products and differences as before."""
    n = len(x)
    extreme = np.zeros(8, dtype=np.int64)
    best = np.empty(8)
    for k in range(8):
        best[k] = -np.inf
    for i in range(n):
        s, d = x[i] + y[i], x[i] - y[i]
        # max x, max s, max y, min d, min x, min s, min y, max d
        values = (x[i], s, y[i], -d, -x[i], -s, -y[i], d)
        for k in range(8):
            if values[k] > best[k]:
                best[k] = values[k]
                extreme[k] = i
    keep = np.zeros(n, dtype=np.bool_)
    for k in range(8):
        keep[extreme[k]] = True
    for i in range(n):
        if keep[i]:
            continue
        inside = True
        for k in range(8):
            a, b = extreme[k], extreme[(k + 1) % 8]
            ax, ay, bx, by = x[a], y[a], x[b], y[b]
            if ax == bx and ay == by:
                continue
            if not (bx - ax) * (y[i] - ay) - (by - ay) * (x[i] - ax) > 0:
                inside = False
                break
        keep[i] = not inside
    return keep


@kernel
def hull_orientations(x, y, step):
    """The convex hull of the 2-D points ``x``, ``y`` (n,) float64 and the orientations its edges
    give a bounding rectangle.

    The hull (Andrew's monotone chain) is counter-clockwise, without collinear points, as Qhull
    gives it in 2-D (from another first vertex: the same edges). An edge's orientation is its
    angle modulo 90 degrees, pooled to multiples of ``step`` radians (``np.round``, half to
    even); the orientations come sorted and unique (``np.unique``'s). Returns the hull's vertex
    indices (h,) and the orientations (a,); fewer than 3 vertices when the points are collinear.
    """
    n = len(x)
    if n < 3:
        return np.arange(n), np.empty(0)
    order = np.argsort(y, kind="mergesort")
    order = order[np.argsort(x[order], kind="mergesort")]
    chain = np.empty(2 * n + 1, dtype=np.int64)
    k = 0
    for t in range(n):  # the lower hull, left to right
        i = order[t]
        while k >= 2 and (x[chain[k - 1]] - x[chain[k - 2]]) * (y[i] - y[chain[k - 2]]) \
                - (y[chain[k - 1]] - y[chain[k - 2]]) * (x[i] - x[chain[k - 2]]) <= 0:
            k -= 1
        chain[k] = i
        k += 1
    lower = k + 1
    for t in range(n - 2, -1, -1):  # the upper hull, right to left
        i = order[t]
        while k >= lower and (x[chain[k - 1]] - x[chain[k - 2]]) * (y[i] - y[chain[k - 2]]) \
                - (y[chain[k - 1]] - y[chain[k - 2]]) * (x[i] - x[chain[k - 2]]) <= 0:
            k -= 1
        chain[k] = i
        k += 1
    hull = chain[:max(k - 1, 1)].copy()  # the last vertex is the first again
    m = len(hull)
    if m < 3:
        return hull, np.empty(0)
    steps = np.empty(m)
    for t in range(m):
        a, b = hull[t], hull[(t + 1) % m]
        angle = np.arctan2(y[b] - y[a], x[b] - x[a]) % (np.pi / 2)
        steps[t] = np.round(angle / step)
    steps = np.sort(steps)
    unique = 1
    for t in range(1, m):
        if steps[t] != steps[unique - 1]:
            steps[unique] = steps[t]
            unique += 1
    return hull, steps[:unique] * step
