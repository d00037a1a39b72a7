"""Scaling of percept features into a low-dimensional Euclidean space for DBSCAN.

DBSCAN has one distance threshold (``eps``) for the whole space, so every
modality is first mapped into a space where Euclidean distance means the same
thing everywhere:

* histograms (VFH shape, colour) get the **Hellinger** map
  ``x -> sqrt(x / sum(x))``: Euclidean distance between mapped vectors is
  (sqrt 2 times) the Hellinger distance between the histograms, a metric that
  neither over-weights the few tall bins (as raw L2 does) nor the many empty
  ones (as per-bin standardization does);
* the action vector (mixed units: metres, radians, m/s, a 0/1 gripper flag) is
  centred per dimension and divided by **one scale per physical quantity**
  (``groups``: the five columns of the paper's 6 x 5 matrix, each pooled over
  its six rows): the root mean square of the quantity's values (its typical
  magnitude, not its spread about the mean). A per-dimension z-score would blow
  the sensor noise of a nearly constant dimension (a joint that does not move in
  that subaction) up to the same weight as a real motion; a pooled scale keeps
  metres comparable with metres. Pooled spreads (standard deviations) gave each
  quantity the same total variance, so the arm going down, the first subaction
  of every action, weighed as much as a whole quantity although only its
  amplitude varies (0.9-1.6 rad, the teleoperator's choice): on scenario seed 3
  push and move each split in two by it (action ARI 0.866). Over the RMS, that
  amplitude weighs by its variation against its size (ARI 1.0 on seeds 0-4).
  A quantity that never varies stays at zero;

* the shape of an object (kind ``"shape"``) is its VFH histogram followed by its size in the
  table's frame (``[long, short, height]`` metres, from perception's ``extent``): the VFH gets the
  Hellinger map and PCA as any histogram, the size the logarithm (a size ratio means the same for
  a cup and a book) centred; each block is then divided by its RMS distance from its mean, so that
  both are in the same units, and the VFH block multiplied by ``vfh_weight``. The VFH of a box,
  book or toy car depends on the side the camera sees (measured on the simulated scenario: VFH
  alone ARI 0.055 under random yaw), the size in the table's frame does not (0.912); weighted
  like the size, the VFH's view-dependent spread hides the size structure (0.475 at 0.25 and
  above), at 0.1 (the default) it does not. A shape row without the size (308 values) is
  embedded as a plain histogram;

* a colour histogram whose bins hold a hue x saturation grid with **hard saturation bins**
  (``saturation_grid``; perception's layout, docs/perception.md) first gets each chromatic bin's
  expected share of its saturation neighbours (:func:`share_saturation`), then the Hellinger
  map. Hue and brightness are shared between neighbouring bins by perception; saturation is
  not, and an object's colour whose saturation lies near a saturation edge falls on one side or
  the other by its own small variation: pink's albedo saturation is 0.37-0.47 in the simulator,
  the edge is at 0.467, and on scenario seed 123 the five pink objects of saturation 0.452-0.470
  had 59-86 % of their pixels above it, the twenty of 0.370-0.443 at most 17 %. Bin for bin,
  Hellinger puts the two groups up to sqrt 2 apart (all the mass moved), further than red is
  from brown or white; the eps rule then kept them apart (six colour clusters);

then histograms and vectors are reduced with **PCA** (centred, not whitened: whitening would
blow the noise directions up to the same scale as the class structure) to the
fewest components that explain ``variance`` of the variance, at most
``max_components``. Few dimensions keep the neighbour search cheap and the
distances meaningful.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigh

HISTOGRAM = "histogram"
VECTOR = "vector"
SHAPE = "shape"
VFH_LENGTH = 308
# Perception's colour histogram: 12 hues x 3 saturations (hue-major), then 4 brightness bins.
COLOR_GRID = (12, 3, 4)
# A pixel's saturation is uniform within its bin as far as a hard bin can tell; linear
# interpolation between bin centres (perception's rule for hue and brightness) would give each
# neighbouring bin this share of it on average (the integral of t over [0, 1/2]).
SATURATION_SHARE = 0.125
# Sizes below a millimetre (a degenerate side) count as a millimetre: the logarithm stays finite.
MIN_SIZE = 1e-3


def hellinger(x: np.ndarray) -> np.ndarray:
    """Hellinger map of histograms.

    Parameters
    ----------
    x : ndarray of shape (n, d)
        Non-negative histograms (any normalization; negative bins are
        clipped to 0).

    Returns
    -------
    ndarray of shape (n, d), float64
        ``sqrt(x / x.sum(axis=1))``; an all-zero row stays zero.
    """
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, None)
    total = x.sum(axis=1, keepdims=True)
    total[total == 0] = 1.0
    return np.sqrt(x / total)


def share_saturation(x: np.ndarray, grid: tuple[int, int, int], share: float = SATURATION_SHARE) -> np.ndarray:
    """Colour histograms with each chromatic bin's mass shared with its saturation neighbours.

    Parameters
    ----------
    x : ndarray of shape (n, hues * saturations + greys)
        Histograms whose first ``hues * saturations`` bins are a hue x saturation grid
        (hue-major: bin ``hue * saturations + saturation``), the rest brightness bins (left as
        they are).
    grid : (hues, saturations, greys)
    share : float
        Part of a bin's mass given to each saturation neighbour; a bin at the grid's end keeps the
        part it has no neighbour for.

    Returns
    -------
    ndarray of shape (n, hues * saturations + greys), float64
        Same row sums as ``x``.
    """
    hues, sats, _ = grid
    x = np.asarray(x, dtype=np.float64)
    g = x[:, :hues * sats].reshape(len(x), hues, sats)
    out = g * (1.0 - 2.0 * share)
    out[:, :, 1:] += share * g[:, :, :-1]
    out[:, :, :-1] += share * g[:, :, 1:]
    out[:, :, 0] += share * g[:, :, 0]
    out[:, :, -1] += share * g[:, :, -1]
    return np.hstack([out.reshape(len(x), hues * sats), x[:, hues * sats:]])


def principal_axes(z: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``k`` leading principal axes of ``z`` (PCA by a symmetric eigenproblem).

    The eigenproblem is solved on the smaller of the Gram matrix (n x n) and
    the scatter matrix (d x d): for the paper's 125 percepts of 308 bins that
    is a 125 x 125 problem, several times faster than an SVD (this runs after
    every situation). Only the ``k`` leading eigenpairs are computed.

    Parameters
    ----------
    z : ndarray of shape (n, d)
    k : int

    Returns
    -------
    center : ndarray (d,)
    components : ndarray (k', d), k' <= k, unit rows, by decreasing variance
    variance_ratio : ndarray (k',)
        Share of the total variance along each component.
    """
    center = z.mean(axis=0)
    zc = z - center
    n, d = zc.shape
    if n <= d:
        m = min(k, n)
        vals, vecs = eigh(zc @ zc.T, subset_by_index=[n - m, n - 1])
        order = np.argsort(vals)[::-1]
        vals = np.clip(vals[order], 0.0, None)
        keep = vals > vals[0] * 1e-12 if len(vals) and vals[0] > 0 else np.zeros(len(vals), bool)
        vals, vecs = vals[keep], vecs[:, order][:, keep]
        components = (zc.T @ vecs / np.sqrt(vals)).T
    else:
        m = min(k, d)
        vals, vecs = eigh(zc.T @ zc, subset_by_index=[d - m, d - 1])
        order = np.argsort(vals)[::-1]
        vals = np.clip(vals[order], 0.0, None)
        components = vecs[:, order].T
    total = float(np.einsum("ij,ij->", zc, zc))
    if len(vals) == 0 or total <= 0:
        components = np.eye(1, d)
        return center, components, np.ones(1)
    return center, components, vals / total


@dataclass
class Embedding:
    """A fitted scaling + PCA for one modality.

    Parameters
    ----------
    kind : {"histogram", "vector", "shape"}
        ``"histogram"``: Hellinger map; ``"vector"``: centred, divided by one RMS per group; ``"shape"``: a VFH
        (Hellinger, PCA) and, in the last 3 columns when the rows have 311, the size in the
        table's frame (log, centred), each block scaled to unit RMS.
    variance : float
        Fraction of the variance the kept PCA components explain.
    max_components : int
        Upper bound on the output dimension.
    fit_rows : int
        At most this many rows (a seeded random subset) fit the PCA.
    groups : sequence of int, optional
        ``"vector"`` only: the group (physical quantity) of each input
        dimension; dimensions of a group share one scale. None: every
        dimension is its own group (a per-dimension scale).
    vfh_weight : float
        ``"shape"`` only: weight of the VFH block against the size block.
    saturation_grid : (hues, saturations, greys) or None
        ``"histogram"`` only: histograms of ``hues * saturations + greys`` bins laid out so get
        :func:`share_saturation` before the Hellinger map; histograms of another length, or
        None, the Hellinger map alone.
    """

    kind: str = HISTOGRAM
    variance: float = 0.95
    max_components: int = 10
    fit_rows: int = 20000
    groups: tuple | None = None
    vfh_weight: float = 0.2
    saturation_grid: tuple | None = None

    def fit(self, x: np.ndarray) -> "Embedding":
        """Fit the scaling and the PCA on ``x`` of shape (n, d)."""
        self._fit(x)
        return self

    def fit_transform(self, x: np.ndarray) -> np.ndarray:
        """Fit on ``x`` of shape (n, d) and map it: ``fit(x).transform(x)``, the same values, with
        the scaled rows of the fit reused (a full refit after every situation does both)."""
        return self._fit(x)

    def _fit(self, x: np.ndarray) -> np.ndarray:
        """Fit; returns ``transform(x)``."""
        if self.kind not in (HISTOGRAM, VECTOR, SHAPE):
            raise ValueError(f"unknown embedding kind {self.kind!r}")
        x = np.asarray(x, dtype=np.float64)
        if self.kind == SHAPE:
            return self._fit_shape(x)
        n, d = x.shape
        if self.kind == VECTOR:
            self.mean_ = x.mean(axis=0)
            groups = np.arange(d) if self.groups is None else np.asarray(self.groups)
            if len(groups) != d:
                raise ValueError(f"groups has {len(groups)} entries for {d} dimensions")
            # The scale of a quantity is the RMS of its values, not of their spread about the
            # mean: a motion every row shares (the arm going down first in every action) then
            # weighs by how much its amplitude varies against its size, not as a whole dimension.
            sq = x ** 2
            std = np.empty(d)
            for g in np.unique(groups):
                std[groups == g] = np.sqrt(sq[:, groups == g].mean())
            # A quantity with (numerically) no spread carries no information.
            self.scale_ = np.where(std > 1e-9 * max(1.0, float(np.abs(x).max(initial=0.0))), std, np.inf)
        z = self._scale(x)
        max_k = max(1, min(self.max_components, n - 1, d)) if n > 1 else 1
        if n < 2 or not np.any(z.std(axis=0) > 0):
            # Nothing to rotate: a single point or identical points.
            self.center_ = z.mean(axis=0) if n else np.zeros(d)
            self.components_ = np.zeros((1, d))
            self.components_[0, 0] = 1.0
            return self._project(z)
        # PCA directions are settled long before 20k rows; beyond, fit on a seeded subsample.
        fit_z = z[np.random.default_rng(0).choice(n, self.fit_rows, replace=False)] if n > self.fit_rows else z
        center, components, ratio = principal_axes(fit_z, max_k)
        k = int(np.searchsorted(np.cumsum(ratio), self.variance) + 1)
        k = max(1, min(k, max_k, len(components)))
        self.center_ = center
        self.components_ = components[:k].copy()
        return self._project(z)

    def _project(self, z: np.ndarray) -> np.ndarray:
        return (z - self.center_) @ self.components_.T

    def _fit_shape(self, x: np.ndarray) -> np.ndarray:
        vfh = Embedding(HISTOGRAM, self.variance, self.max_components, self.fit_rows)
        a = vfh._fit(x[:, :VFH_LENGTH])
        self.vfh_ = vfh
        self.has_size_ = x.shape[1] > VFH_LENGTH
        self.vfh_scale_ = _rms(a)
        if not self.has_size_:
            return a
        ls = np.log(np.maximum(x[:, VFH_LENGTH:], MIN_SIZE))
        self.size_mean_ = ls.mean(axis=0)
        self.size_scale_ = _rms(ls - self.size_mean_)
        return np.hstack([a * (self.vfh_weight / self.vfh_scale_), (ls - self.size_mean_) / self.size_scale_])

    @property
    def dimension(self) -> int:
        """Output dimension (number of kept components)."""
        if self.kind == SHAPE:
            return self.vfh_.dimension + (self.size_mean_.shape[0] if self.has_size_ else 0)
        return int(self.components_.shape[0])

    def _scale(self, x: np.ndarray) -> np.ndarray:
        if self.kind == HISTOGRAM:
            grid = self.saturation_grid
            if grid is not None and x.shape[1] == grid[0] * grid[1] + grid[2]:
                x = share_saturation(x, grid)
            return hellinger(x)
        return (x - self.mean_) / self.scale_

    def transform(self, x: np.ndarray) -> np.ndarray:
        """Map ``x`` of shape (n, d) to shape (n, dimension), float64."""
        if self.kind == SHAPE:
            x = np.asarray(x, dtype=np.float64)
            if not self.has_size_:
                return self.vfh_.transform(x)
            a = self.vfh_.transform(x[:, :VFH_LENGTH]) * (self.vfh_weight / self.vfh_scale_)
            b = (np.log(np.maximum(x[:, VFH_LENGTH:], MIN_SIZE)) - self.size_mean_) / self.size_scale_
            return np.hstack([a, b])
        return self._project(self._scale(np.asarray(x, dtype=np.float64)))


def _rms(z: np.ndarray) -> float:
    """Root mean square distance of the rows of ``z`` (n, d) from their mean; 1 when they do not spread."""
    zc = z - z.mean(axis=0)
    r = float(np.sqrt(np.einsum("ij,ij->", zc, zc) / max(1, len(z))))
    return r if r > 1e-12 else 1.0
