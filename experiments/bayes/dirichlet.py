"""The classes a word token of the Bayesian baseline can take, and the Dirichlet-categorical
arithmetic of its collapsed sampler (log probability of counts, a draw from log weights)."""

from __future__ import annotations

import numpy as np
from scipy.special import gammaln

MODALITIES: tuple[str, ...] = ("shape", "color", "action")
AUXILIARY = "auxiliary"
AUX = len(MODALITIES)  # index of the auxiliary class among a word's modalities
N_CLASSES = len(MODALITIES) + 1


def log_dirmult(counts: np.ndarray, a: float) -> float:
    """Log probability of a sequence with the given category counts (last axis) under Dir(a)-Cat."""
    counts = np.asarray(counts, dtype=float)
    n_cat = counts.shape[-1]
    if n_cat == 0:
        return 0.0  # no categories (no words at all): nothing to score
    return float(np.sum(gammaln(n_cat * a) - gammaln(n_cat * a + counts.sum(-1)))
                 + np.sum(gammaln(a + counts) - gammaln(a)))


def sample_log(rng: np.random.Generator, logp: np.ndarray) -> int:
    """One index drawn with probability proportional to exp(logp), logp float (n,)."""
    p = np.exp(logp - logp.max())
    c = np.cumsum(p)
    return int(np.searchsorted(c, rng.random() * c[-1], side="right"))
