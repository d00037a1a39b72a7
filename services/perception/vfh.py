"""Viewpoint Feature Histogram (VFH) of one object cloud, in numpy (the published variant's
per-point loop compiled by numba).

Open3D has no VFH, so it is written here. Two variants share the layout of
PCL's ``VFHSignature308``::

    [  0: 45)  f1  theta = atan2(w . n_i, u . n_i)      (angle of n_i in the u-w plane)
    [ 45: 90)  f2  alpha = v . n_i
    [ 90:135)  f3  phi   = u . (p_i - c) / |p_i - c|
    [135:180)  f4  d     = |p_i - c|                    (the shape distribution)
    [180:308)  viewpoint component (128 bins)

where ``c`` is the centroid, ``u`` the mean normal and ``(u, v, w)`` the
Darboux frame of the pair (centroid, point) (Rusu et al., "Fast 3D
Recognition and Pose Using the Viewpoint Feature Histogram", IROS 2010).

``compute_vfh(..., pcl_compat=False)`` (the default) follows that published
definition: unit mean normal as ``u`` (the centroid is always the source of
the pair), every feature binned over its own range (theta over [-pi, pi],
alpha and phi over [-1, 1], d over [0, max d]), the viewpoint component a
histogram of the angle in [0, pi] between each normal and the direction from
the centroid to the viewpoint. Each of the five blocks is normalized to sum
to 1 (a distribution over its bins), so the descriptor sums to 5 and does not
depend on the number of points.

``compute_vfh(..., pcl_compat=True)`` reproduces ``pcl::VFHEstimation`` of
PCL 1.13 with its default settings (what ``pcl_vfh_estimation`` computes),
quirks included:

- the mean normal is not renormalized, and the source of each pair is the
  one whose normal makes the smaller angle with the line joining them (the
  PFH rule), so the pair may be swapped;
- f2 and f3 (both in [-1, 1]) are binned as if they were angles in
  [-pi, pi], so they only ever fill bins 15-29 of their 45;
- the distance block f4 is all zero (``size_component_`` is off by default);
- the angle blocks count ``100 / (N - 1)`` per point, the viewpoint block
  ``100 / N`` (so the angle blocks sum to a little over 100);
- the centroid has ``w = 1`` as a 4-vector, and the viewpoint direction
  ``(vp - c, -1)`` is normalized in 4-D, which shrinks the cosine binned in the
  viewpoint block by ``|vp - c| / sqrt(|vp - c|^2 + 1)``;
- the viewpoint is the tool's default ``(0, 0, 0)`` unless given;
- the arithmetic is single precision in Eigen's SSE order (sequential float
  sums for the centroids, ``(x*x + z*z) + y*y`` for 4-D dot products, bins
  grown by repeated float addition), so that no point lands in a different
  bin than in PCL;
- ``acosf`` (the pair swap) and ``atan2f`` (f1) are the C library's: numpy's
  float32 ``arccos``/``arctan2`` use SIMD code on AVX-512 CPUs that differs from
  glibc by up to 4 ulp, enough to move a value lying on a bin edge (or a near
  tie of the swap) to the other side. numpy's value is kept where a few ulp
  cannot matter and the C function is called for the rest.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

import numpy as np

from services.perception.compiled import kernel

__all__ = ["compute_vfh", "VFH_SIZE", "N_BINS_ANGLE", "N_BINS_DISTANCE", "N_BINS_VIEWPOINT",
           "VFH_BLOCKS"]

N_BINS_ANGLE = 45
N_BINS_DISTANCE = 45
N_BINS_VIEWPOINT = 128
VFH_SIZE = 3 * N_BINS_ANGLE + N_BINS_DISTANCE + N_BINS_VIEWPOINT  # 308

#: Name -> slice of each block in the 308-vector.
VFH_BLOCKS = {
    "f1_theta": slice(0, 45),
    "f2_alpha": slice(45, 90),
    "f3_phi": slice(90, 135),
    "f4_distance": slice(135, 180),
    "viewpoint": slice(180, 308),
}


def compute_vfh(points, normals, viewpoint=(0.0, 0.0, 0.0), pcl_compat: bool = False) -> np.ndarray:
    """VFH descriptor of one object.

    Parameters
    ----------
    points : array-like, shape (N, 3)
        The object's points, metres.
    normals : array-like, shape (N, 3)
        One normal per point (oriented towards the viewpoint for a
        meaningful viewpoint component). Unit length is expected in
        ``pcl_compat`` mode (PCL does not normalize them); the default mode
        normalizes them.
    viewpoint : array-like, shape (3,)
        Sensor origin in the points' frame, metres.
    pcl_compat : bool
        False: the published definition (see the module docstring). True:
        bin for bin what ``pcl::VFHEstimation`` (PCL 1.13, defaults) gives.

    Returns
    -------
    vfh : ndarray of float32, shape (308,)

    Raises
    ------
    ValueError
        When the shapes differ or fewer than 2 usable points remain.
    """
    p = np.asarray(points)
    n = np.asarray(normals)
    if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape:
        raise ValueError(f"points and normals must both be (N, 3), got {p.shape} and {n.shape}")
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    if pcl_compat:
        return _vfh_pcl(p.astype(np.float32), n.astype(np.float32), vp.astype(np.float32))
    return _vfh_published(p.astype(np.float64), n.astype(np.float64), vp)


# --------------------------------------------------------------------------- published

def _vfh_published(p: np.ndarray, n: np.ndarray, vp: np.ndarray) -> np.ndarray:
    # Component arrays: numpy is far slower on (N, 3) rows (np.cross, einsum)
    # than on contiguous (N,) columns.
    px, py, pz = (np.ascontiguousarray(p[:, i]) for i in range(3))
    nx, ny, nz = (np.ascontiguousarray(n[:, i]) for i in range(3))
    with np.errstate(invalid="ignore"):
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        ok = np.isfinite(px + py + pz) & np.isfinite(norm) & (norm > 1e-12)
    if not ok.all():
        px, py, pz, nx, ny, nz, norm = (a[ok] for a in (px, py, pz, nx, ny, nz, norm))
    if len(px) < 2:
        raise ValueError(f"VFH needs at least 2 points with finite normals, got {len(px)}")
    nx, ny, nz = nx / norm, ny / norm, nz / norm

    # The means are numpy's (pairwise sums); the per-point features and their bins one compiled
    # loop (_published_counts), the same float64 arithmetic as the numpy expressions it replaced.
    c = np.array([px.mean(), py.mean(), pz.mean()])
    u = np.array([nx.mean(), ny.mean(), nz.mean()])
    u_len = np.linalg.norm(u)
    to_vp = vp - c
    vp_len = np.linalg.norm(to_vp)
    if u_len < 1e-12:
        # Normals cancel out (a closed surface seen from all sides): the view
        # direction is the only stable reference left.
        u = to_vp / max(vp_len, 1e-12)
    else:
        u = u / u_len
    view_dir = to_vp / vp_len if vp_len > 0 else u
    counts = _published_counts(px, py, pz, nx, ny, nz, c, u, np.ascontiguousarray(view_dir, dtype=np.float64))
    out = np.empty(VFH_SIZE)
    for block in VFH_BLOCKS.values():
        h = counts[block].astype(np.float64)
        total = h.sum()
        out[block] = h / total if total > 0 else h
    return out.astype(np.float32)


@kernel
def _published_bin(x, lo, hi, n_bins):
    """``floor((x - lo) / (hi - lo) * n_bins)`` clipped to the bins (a NaN to the first)."""
    if not x == x:
        return 0
    k = np.floor((x - lo) / (hi - lo) * n_bins)
    if k < 0:
        return 0
    if k > n_bins - 1:
        return n_bins - 1
    return int(k)


@kernel
def _published_counts(px, py, pz, nx, ny, nz, c, u, view_dir):
    """Point counts (308,) int64 of the five blocks of the published VFH (see the module)."""
    m = len(px)
    u0, u1, u2 = u[0], u[1], u[2]
    dist = np.empty(m)
    dmax = -np.inf
    for i in range(m):
        dx, dy, dz = px[i] - c[0], py[i] - c[1], pz[i] - c[2]
        dist[i] = np.sqrt(dx * dx + dy * dy + dz * dz)
        if dist[i] > dmax:
            dmax = dist[i]
    counts = np.zeros(VFH_SIZE, dtype=np.int64)
    tiny = 1e-12 * max(dmax, 1e-300)
    for i in range(m):
        d = dist[i]
        dx, dy, dz = px[i] - c[0], py[i] - c[1], pz[i] - c[2]
        ex, ey, ez = dx / d, dy / d, dz / d
        # v = e x u, w = u x v: the Darboux frame of (centroid, point).
        vx, vy, vz = ey * u2 - ez * u1, ez * u0 - ex * u2, ex * u1 - ey * u0
        v_len = np.sqrt(vx * vx + vy * vy + vz * vz)
        # A point at the centroid or straight along u from it has no frame.
        if d > tiny and v_len > 1e-9:
            vx, vy, vz = vx / v_len, vy / v_len, vz / v_len
            fx, fy, fz = nx[i], ny[i], nz[i]
            wx, wy, wz = u1 * vz - u2 * vy, u2 * vx - u0 * vz, u0 * vy - u1 * vx
            theta = np.arctan2(wx * fx + wy * fy + wz * fz, u0 * fx + u1 * fy + u2 * fz)
            alpha = vx * fx + vy * fy + vz * fz
            phi = u0 * ex + u1 * ey + u2 * ez
            counts[_published_bin(theta, -np.pi, np.pi, N_BINS_ANGLE)] += 1
            counts[N_BINS_ANGLE + _published_bin(alpha, -1.0, 1.0, N_BINS_ANGLE)] += 1
            counts[2 * N_BINS_ANGLE + _published_bin(phi, -1.0, 1.0, N_BINS_ANGLE)] += 1
        counts[3 * N_BINS_ANGLE + _published_bin(d / dmax if dmax > 0 else d, 0.0, 1.0, N_BINS_DISTANCE)] += 1
        cos = nx[i] * view_dir[0] + ny[i] * view_dir[1] + nz[i] * view_dir[2]
        beta = np.arccos(min(max(cos, -1.0), 1.0))
        counts[3 * N_BINS_ANGLE + N_BINS_DISTANCE + _published_bin(beta, 0.0, np.pi, N_BINS_VIEWPOINT)] += 1
    return counts


# --------------------------------------------------------------------------- PCL 1.13

_F32 = np.float32
# d_pi_ of pcl::VFHEstimation, computed in float as PCL does.
_D_PI = _F32(1.0) / (_F32(2.0) * _F32(np.pi))


def _dot4(a0, a1, a2, b0, b1, b2):
    """Eigen's SSE dot product of two 4-vectors with w = 0: (x*x' + z*z') + y*y'."""
    return (a0 * b0 + a2 * b2) + a1 * b1


def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


def _sequential_sum(x: np.ndarray) -> np.float32:
    """Left-to-right float32 sum of a 1-D array (as a C++ accumulation loop)."""
    if len(x) == 0:
        return _F32(0)
    return np.cumsum(x, dtype=_F32)[-1]


def _float_histograms(indices, n_bins: int, incr: np.float32) -> list:
    """Bins grown by repeated float32 addition of ``incr``, as PCL's Eigen::VectorXf.

    One table of running sums serves every histogram: bin value = table[count].
    """
    counts = [np.bincount(idx, minlength=n_bins) for idx in indices]
    longest = max(int(c.max(initial=0)) for c in counts)
    table = np.empty(longest + 1, dtype=_F32)
    table[0] = 0
    table[1:] = np.cumsum(np.full(longest, incr, _F32), dtype=_F32)
    return [table[c] for c in counts]


@functools.lru_cache(maxsize=1)
def _libm() -> ctypes.CDLL:
    """The C math library that PCL's features library calls acosf/atan2f from (glibc on Linux).

    Loaded on first use, so that the default mode works where no C math library can be found.
    """
    name = ctypes.util.find_library("m") or "libm.so.6"
    try:
        lib = ctypes.CDLL(name)
    except OSError as exc:
        raise RuntimeError(f"pcl_compat needs the C math library's acosf/atan2f: {exc}") from exc
    lib.acosf.restype, lib.acosf.argtypes = ctypes.c_float, [ctypes.c_float]
    lib.atan2f.restype, lib.atan2f.argtypes = ctypes.c_float, [ctypes.c_float, ctypes.c_float]
    return lib


# numpy's float32 SIMD acos/atan2 differ from glibc's by at most 2 and 4 ulp (measured
# over 2.5 M acos and 1.2 M atan2 values of 112 mOSD objects). Margins: 16 ulp of the
# largest value (pi for atan2, pi/2 for acos), in radians.
_ATAN2_MARGIN = 16 * float(np.spacing(_F32(np.pi)))
_ACOS_MARGIN = 16 * float(np.spacing(_F32(np.pi / 2)))


def _libm_acosf(x: np.ndarray) -> np.ndarray:
    """C ``acosf`` elementwise (float32 in, float32 out)."""
    acosf = _libm().acosf
    return np.array([acosf(float(v)) for v in x], dtype=_F32)


def _libm_atan2f(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """C ``atan2f`` elementwise (float32 in, float32 out)."""
    atan2f = _libm().atan2f
    return np.array([atan2f(float(a), float(b)) for a, b in zip(y, x)], dtype=_F32)


def _pcl_swap(angle1: np.ndarray, angle2: np.ndarray) -> np.ndarray:
    """``acosf(|angle1|) > acosf(|angle2|)`` as PCL decides it, shape (N,) bool."""
    acos1, acos2 = np.arccos(np.abs(angle1)), np.arccos(np.abs(angle2))
    swap = acos1 > acos2
    close = np.abs(acos1 - acos2) <= _ACOS_MARGIN
    if close.any():
        swap[close] = _libm_acosf(np.abs(angle1[close])) > _libm_acosf(np.abs(angle2[close]))
    return swap


def _pcl_atan2_bin_index(y: np.ndarray, x: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """``atan2f(y, x)`` and its bin, with glibc's value wherever a few ulp could change the bin."""
    f = np.arctan2(y, x)
    pos = n_bins * ((f.astype(np.float64) + np.pi) * np.float64(_D_PI))
    near_edge = np.abs(pos - np.rint(pos)) <= _ATAN2_MARGIN * n_bins * float(_D_PI)
    if near_edge.any():
        f[near_edge] = _libm_atan2f(y[near_edge], x[near_edge])
    return f, _pcl_bin_index(f, n_bins)


def _pcl_bin_index(f: np.ndarray, n_bins: int) -> np.ndarray:
    """PCL's ``floor(n_bins * ((f + M_PI) * d_pi_))`` in double, clamped; NaN -> 0.

    A NaN cast to int is INT_MIN on x86-64, which the clamp sends to bin 0.
    """
    x = np.floor(n_bins * ((f.astype(np.float64) + np.pi) * np.float64(_D_PI)))
    x = np.where(np.isnan(x), -1.0, x)
    return np.clip(x, 0, n_bins - 1).astype(np.int64)


def _vfh_pcl(p: np.ndarray, n: np.ndarray, vp: np.ndarray) -> np.ndarray:
    count = len(p)
    if count < 2:
        raise ValueError(f"pcl::VFHEstimation needs at least 2 points, got {count}")
    px, py, pz = (np.ascontiguousarray(p[:, i]) for i in range(3))
    nx, ny, nz = (np.ascontiguousarray(n[:, i]) for i in range(3))
    # PCL's PCD reader clears is_dense when any float value is not finite;
    # only then do the centroids skip invalid entries.
    dense = bool(np.isfinite(p).all() and np.isfinite(n).all())
    if dense:
        sel_p = sel_n = slice(None)
    else:
        sel_p = np.isfinite(px) & np.isfinite(py) & np.isfinite(pz)
        sel_n = np.isfinite(nx) & np.isfinite(ny) & np.isfinite(nz)
    # Step 1a: xyz centroid (float accumulation, divided by the count used).
    n_p = _F32(count if dense else sel_p.sum())
    c0, c1, c2 = (_sequential_sum(a[sel_p]) / n_p for a in (px, py, pz))
    # Step 1b: mean normal, not renormalized.
    n_n = _F32(count if dense else sel_n.sum())
    u0, u1, u2 = (_sequential_sum(a[sel_n]) / n_n for a in (nx, ny, nz))

    # computePairFeatures(p1=c, n1=nc, p2=p_i, n2=n_i), vectorized over i.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        dx, dy, dz = px - c0, py - c1, pz - c2
        f4 = np.sqrt(_dot4(dx, dy, dz, dx, dy, dz))
        angle1 = _dot4(u0, u1, u2, dx, dy, dz) / f4
        angle2 = _dot4(nx, ny, nz, dx, dy, dz) / f4
        swap = _pcl_swap(angle1, angle2)
        f3 = np.where(swap, -angle2, angle1)
        a0 = np.where(swap, nx, u0)
        a1 = np.where(swap, ny, u1)
        a2 = np.where(swap, nz, u2)
        b0 = np.where(swap, u0, nx)
        b1 = np.where(swap, u1, ny)
        b2 = np.where(swap, u2, nz)
        dx = np.where(swap, -dx, dx)
        dy = np.where(swap, -dy, dy)
        dz = np.where(swap, -dz, dz)
        v0, v1, v2 = _cross(dx, dy, dz, a0, a1, a2)
        v_norm = np.sqrt(_dot4(v0, v1, v2, v0, v1, v2))
        v0, v1, v2 = v0 / v_norm, v1 / v_norm, v2 / v_norm
        w0, w1, w2 = _cross(a0, a1, a2, v0, v1, v2)
        f2 = _dot4(v0, v1, v2, b0, b1, b2)
        f1_y, f1_x = _dot4(w0, w1, w2, b0, b1, b2), _dot4(a0, a1, a2, b0, b1, b2)
    # Pairs PCL skips: coincident points and u parallel to the pair's line.
    # A NaN comparison is false in C++, so NaN pairs are not skipped.
    paired = ~((f4 == 0) | (v_norm == 0))

    incr = _F32(100.0) / _F32(count - 1)
    if not paired.all():
        f1_y, f1_x, f2, f3 = f1_y[paired], f1_x[paired], f2[paired], f3[paired]
    with np.errstate(invalid="ignore"):
        _, f1_bins = _pcl_atan2_bin_index(f1_y, f1_x, N_BINS_ANGLE)
    blocks = _float_histograms([f1_bins] + [_pcl_bin_index(f, N_BINS_ANGLE) for f in (f2, f3)],
                               N_BINS_ANGLE, incr)
    blocks.append(np.zeros(N_BINS_DISTANCE, dtype=_F32))

    # Step 2: viewpoint component. d_vp_p = (vp, 0) - (c, 1), normalized in 4-D.
    e0, e1, e2, e3 = vp[0] - c0, vp[1] - c1, vp[2] - c2, _F32(0.0) - _F32(1.0)
    s = np.sqrt((e0 * e0 + e2 * e2) + (e1 * e1 + e3 * e3))
    e0, e1, e2 = e0 / s, e1 / s, e2 / s
    with np.errstate(invalid="ignore"):
        cos_vp = _dot4(nx, ny, nz, e0, e1, e2)
        fi = np.floor(((cos_vp.astype(np.float64) + 1.0) * 0.5) * N_BINS_VIEWPOINT)
    # A NaN normal: PCL's cast to size_t yields a huge index, clamped to the
    # last bin (measured with pcl_vfh_estimation 1.13).
    fi = np.where(np.isnan(fi), np.float64(N_BINS_VIEWPOINT - 1), fi)
    fi = np.clip(fi, 0, N_BINS_VIEWPOINT - 1).astype(np.int64)
    vp_incr = _F32(100.0 / np.float64(count))
    blocks += _float_histograms([fi], N_BINS_VIEWPOINT, vp_incr)
    return np.concatenate(blocks).astype(_F32)
