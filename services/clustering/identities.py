"""Stable percept IDs across clustering runs.

DBSCAN's labels are arbitrary numbers that change from run to run; the
grounding service needs the same percept to keep its name. After every run
the new clusters are matched to the previous IDs by **overlap** — the number of
percepts a new cluster shares with each earlier ID — with a maximum-total-
overlap assignment (Hungarian method, ``scipy.optimize.linear_sum_assignment``),
one ID per cluster and one cluster per ID:

* a cluster that overlaps earlier IDs takes the one it shares most percepts
  with (ties: the older, smaller ID);
* **split** — an ID whose percepts now lie in several clusters stays with the
  cluster holding most of them; the other parts get fresh IDs (unless they
  match another earlier ID better);
* **merge** — a cluster that swallowed several IDs keeps the one with most
  shared percepts; the others are retired;
* a cluster that shares nothing with any earlier ID gets a fresh ID;
* IDs are never reused: fresh IDs come from a counter that only grows, so a
  retired ID can never come back meaning something else.

**Tenure.** A percept's share in the overlap grows with how long it has held
its ID: ``min(tenure, settle) / settle``, ``tenure`` the number of runs in a
row it has had the ID, ``settle`` = 10 runs. An ID thus stays with the
percepts it has named for a while, not with percepts that joined it in the
last runs: when two clusters merge (one ID retired) and split again a few
runs later, the old members of the surviving ID take it with them, whichever
part is larger by a few percepts. Measured on the simulator's actions
(scenario seed 0): without tenure, "lift up" and "pull" merged for one run at
situation 90 with 18 percepts each, and at the split the ID that had named
"lift up" for 15 runs went to "pull" (a tie of 18 shared percepts); early on,
an ID named "lift up" passed to "move" when the lift-up percepts split in two
halves of 4 against 5 move percepts.

A noise percept (label -1) has no ID.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

NOISE = -1


SETTLE = 10
"""Runs after which a percept counts fully in the overlap with its ID."""


def dense_unique(values: np.ndarray, bound: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)`` for non-negative integers below ``bound``, by a
    table of ``bound`` entries (O(n + bound)) rather than a sort (O(n log n)): cluster labels
    (indices into the model) and IDs (below the ID counter) are such, and after a refit's swap
    every stored percept's label is new.

    Parameters
    ----------
    values : ndarray of shape (n,), int, each in ``[0, bound)``
    bound : int

    Returns
    -------
    uniques : ndarray of shape (u,), sorted
    inverse : ndarray of shape (n,): ``uniques[inverse] == values``
    """
    values = np.asarray(values, dtype=np.int64)
    if bound > 4 * len(values) + 4096:  # a sparse range: the sort is cheaper than the table
        return np.unique(values, return_inverse=True)
    present = np.zeros(int(bound), dtype=bool)
    present[values] = True
    uniques = np.flatnonzero(present)
    rank = np.cumsum(present) - 1
    return uniques, rank[values]


def match_ids(previous: np.ndarray, labels: np.ndarray, next_id: int,
              tenure: np.ndarray | None = None, settle: int = SETTLE) -> tuple[np.ndarray, int]:
    """Give the clusters of a new run the IDs of the previous run.

    Parameters
    ----------
    previous : ndarray of shape (n_old,), int
        Public ID of each of the first ``n_old`` percepts after the previous
        run (-1: noise or not yet clustered).
    labels : ndarray of shape (n,), int, n >= n_old
        Raw cluster labels of the new run (any integers, -1 noise).
    next_id : int
        The smallest ID never handed out.
    tenure : ndarray of shape (n_old,), int, optional
        Runs in a row each old percept has held its ID (module doc); None:
        every old percept counts fully.
    settle : int
        Runs after which a percept counts fully.

    Returns
    -------
    ids : ndarray of shape (n,), int64
        Public ID of every percept (-1 noise).
    next_id : int
        Updated counter.
    """
    labels = np.asarray(labels, dtype=np.int64)
    previous = np.asarray(previous, dtype=np.int64)
    n_old = len(previous)
    ids = np.full(len(labels), NOISE, dtype=np.int64)
    clustered = labels != NOISE
    if not clustered.any():
        return ids, next_id
    clusters, inverse = dense_unique(labels[clustered], int(labels.max()) + 1)
    cluster_of = np.full(len(labels), -1, dtype=np.int64)
    cluster_of[clustered] = inverse
    # Contingency between new clusters and earlier IDs, on the old percepts, as sparse pairs:
    # after an incremental step almost every cluster overlaps exactly one earlier ID and that ID
    # no other cluster, so only the few clusters in a split or merge need the assignment problem
    # (which decomposes exactly over the connected parts of the overlap graph).
    both = (cluster_of[:n_old] >= 0) & (previous != NOISE)
    assigned = np.full(len(clusters), -1, dtype=np.int64)
    if both.any():
        old_ids, old_inv = dense_unique(previous[both], int(previous.max()) + 1)
        key = cluster_of[:n_old][both] * len(old_ids) + old_inv
        if tenure is None:
            weight = np.ones(int(both.sum()))
        else:
            weight = np.clip(np.asarray(tenure, dtype=np.float64)[both], 1.0, settle) / settle
        pair, pair_of = dense_unique(key, len(clusters) * len(old_ids))
        count = np.bincount(pair_of.ravel(), weights=weight, minlength=len(pair))
        rows, cols = pair // len(old_ids), pair % len(old_ids)
        row_deg = np.bincount(rows, minlength=len(clusters))
        col_deg = np.bincount(cols, minlength=len(old_ids))
        simple = (row_deg[rows] == 1) & (col_deg[cols] == 1)
        assigned[rows[simple]] = old_ids[cols[simple]]
        if not simple.all():
            r_sub, r_inv = np.unique(rows[~simple], return_inverse=True)
            c_sub, c_inv = np.unique(cols[~simple], return_inverse=True)
            table = np.zeros((len(r_sub), len(c_sub)))
            table[r_inv, c_inv] = count[~simple]
            # Ties go to the older ID: a penalty far below one shared percept's least weight.
            rank = (c_sub + 1.0) / (len(old_ids) + 1.0)
            score = np.where(table > 0, table - 1e-3 / settle * rank[None, :], 0.0)
            rr, cc = linear_sum_assignment(score, maximize=True)
            ok = table[rr, cc] > 0
            assigned[r_sub[rr[ok]]] = old_ids[c_sub[cc[ok]]]
    # Fresh IDs in order of each cluster's first percept (deterministic).
    fresh = np.flatnonzero(assigned < 0)
    if len(fresh):
        first = np.full(len(clusters), len(labels), dtype=np.int64)
        np.minimum.at(first, inverse, np.flatnonzero(clustered))
        for c in fresh[np.argsort(first[fresh], kind="stable")]:
            assigned[c] = next_id
            next_id += 1
    ids[clustered] = assigned[inverse]
    return ids, next_id
