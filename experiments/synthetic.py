"""Synthetic percepts for checks at sizes no renderer reaches (10k to 100k situations).

``separated(n)``: ``classes`` shapes, colours and actions, well separated — a 308-bin VFH-like
and a 28-bin colour histogram drawn from a Dirichlet around a per-class histogram, a size in the
table's frame per shape class (metres, 2 % noise), and a 30-value action around a per-class
vector (noise 0.05). On such data the clustering stage must give ARI 1.0 at any size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SeparatedPercepts:
    """Arrays of ``n`` situations (one object and one action each)."""

    shapes: np.ndarray  # (n, 308) float32
    colors: np.ndarray  # (n, 28) float32
    extents: np.ndarray  # (n, 3) float32, metres
    actions: np.ndarray  # (n, 30) float32
    truth: np.ndarray  # (n, 3) int: shape, colour and action class

    def objects(self, i: int, sized: bool = False) -> list[tuple]:
        """Situation ``i``'s objects as :meth:`ClusteringEngine.add_situation` takes them."""
        if sized:
            return [(self.shapes[i], self.colors[i], self.extents[i])]
        return [(self.shapes[i], self.colors[i])]


def separated(n: int, seed: int = 0, classes: int = 5) -> SeparatedPercepts:
    """``n`` situations of well separated percepts (module doc)."""
    rng = np.random.default_rng(seed)
    shape_base = rng.dirichlet(np.full(308, 0.2), size=classes)
    color_base = rng.dirichlet(np.full(28, 0.2), size=classes)
    action_base = rng.normal(0, 1, (classes, 30))
    size_base = rng.uniform(0.05, 0.3, (classes, 3))
    truth = rng.integers(0, classes, (n, 3))
    shapes = np.stack([rng.dirichlet(shape_base[c] * 2000 + 1e-3) for c in truth[:, 0]]).astype(np.float32)
    colors = np.stack([rng.dirichlet(color_base[c] * 2000 + 1e-3) for c in truth[:, 1]]).astype(np.float32)
    actions = (action_base[truth[:, 2]] + rng.normal(0, 0.05, (n, 30))).astype(np.float32)
    extents = (size_base[truth[:, 0]] * (1 + rng.normal(0, 0.02, (n, 3)))).astype(np.float32)
    return SeparatedPercepts(shapes, colors, extents, actions, truth)
