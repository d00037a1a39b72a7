"""Split-merge Metropolis-Hastings moves of the Bayesian baseline's sampler.

Jain & Neal (2004)'s random split-merge and a deterministic 2-means split, each reversible on its
own, with the situations' words moving with them. Single-site Gibbs almost never merges two
components that share one category, nor separates two categories that share one component.
:class:`SplitMergeMoves` is a mixin of :class:`~experiments.bayes.sampler.GibbsSampler`: it works
on the sampler's counts (``z``, ``n_comp``, ``n_word``, ``gauss``, ...).
"""

from __future__ import annotations

import math

import numpy as np

from experiments.bayes.dirichlet import MODALITIES, log_dirmult


class SplitMergeMoves:
    """The split-merge moves of :class:`~experiments.bayes.sampler.GibbsSampler`."""

    def _partition_terms(self, k: int, n_comp: np.ndarray) -> float:
        """Log prior of the situations' partition in modality k: the Dirichlet-categorical of the
        component counts times the number of labelings of the partition (the Gibbs moves work
        on labels; split-merge compares partitions)."""
        kk = self.K[MODALITIES[k]]
        used = int(np.count_nonzero(n_comp))
        return log_dirmult(n_comp, self.alpha / kk) + math.lgamma(kk + 1) - math.lgamma(kk - used + 1)

    def _block_terms(self, k: int, stats, words: np.ndarray) -> float:
        """Log marginal of one component's observations and of its modality-k word tokens."""
        return self.gauss[MODALITIES[k]].log_marginal_stats(*stats) + log_dirmult(words, self.gamma)

    def _word_counts_of(self, k: int, rows: np.ndarray) -> np.ndarray:
        """(V,) counts of the modality-k tokens of the situations ``rows``."""
        moving = np.zeros(self.n_sit, dtype=bool)
        moving[rows] = True
        return np.bincount(self.flat_word[moving[self.flat_sit] & (self.flat_mod == k)], minlength=self.V)

    def _move_situations(self, k: int, rows: np.ndarray, src: int, dst: int) -> None:
        if rows.size == 0:
            return
        self.n_comp[k][src] -= rows.size
        self.n_comp[k][dst] += rows.size
        self.gauss[MODALITIES[k]].move(rows, src, dst)
        counts = self._word_counts_of(k, rows)
        self.n_word[k][src] -= counts
        self.n_word[k][dst] += counts
        self.n_word_tot[k][src] -= counts.sum()
        self.n_word_tot[k][dst] += counts.sum()
        self.z[rows, k] = dst

    def _two_means_split(self, k: int, members: np.ndarray, i: int, j: int) -> np.ndarray:
        """The members of one component (i and j among them) that a 2-means split seeded at i
        and j puts on j's side: a deterministic function of the member set and the pair, as the
        deterministic split-merge move needs. Members without an observation stay with i."""
        g = self.gauss[MODALITIES[k]]
        obs = g.observed[members]
        side = np.zeros(members.size, dtype=bool)
        side[members == j] = True
        if not (g.observed[i] and g.observed[j]):
            return members[side]
        # distances in units of the prior's per-axis spread, so no axis dominates by its scale
        scale = np.sqrt(np.diag(g.prior.psi0))
        y = g.x[members[obs]] / scale
        centres = np.stack([g.x[i] / scale, g.x[j] / scale])
        fixed_i, fixed_j = members[obs] == i, members[obs] == j
        for _ in range(5):
            to_j = ((y - centres[1]) ** 2).sum(1) < ((y - centres[0]) ** 2).sum(1)
            to_j[fixed_i], to_j[fixed_j] = False, True
            centres = np.stack([y[~to_j].mean(0), y[to_j].mean(0)])
        side[obs] = to_j
        return members[side]

    def _split_merge(self, k: int, rng: np.random.Generator) -> None:
        """One Metropolis-Hastings split or merge proposal for modality k.

        Two situations are drawn. In one component, its members are split between the old and
        an empty component; in two, the two are merged. Two kinds of move, chosen at random
        (each kind is reversible on its own, so their mixture is): the *random* kind splits
        every other member to either side with probability 1/2 (Jain & Neal 2004), and its
        merges always have that split as reverse; the *2-means* kind splits deterministically
        (:meth:`_two_means_split`), and merges only two components that are exactly that split.
        Single-site Gibbs almost never merges two components that share one category, nor
        separates two categories that share one component; random merges do the first, 2-means
        splits the second. Proposals are scored from summed sufficient statistics; counts
        change only when one is accepted."""
        if self.n_sit < 2:
            return
        i, j = rng.choice(self.n_sit, size=2, replace=False)
        deterministic = bool(rng.random() < 0.5)
        proposal = self._propose_split_merge(k, int(i), int(j), deterministic, rng)
        if proposal is not None:
            moved, src, dst, log_ratio = proposal
            if math.log(rng.random()) < log_ratio:
                self._move_situations(k, moved, src, dst)

    def _propose_split_merge(self, k: int, i: int, j: int, deterministic: bool, rng: np.random.Generator):
        """The split or merge that the pair (i, j) proposes, as ``(moved situations, from, to,
        log acceptance ratio)``, or None when there is nothing to propose."""
        ci, cj = int(self.z[i, k]), int(self.z[j, k])
        g = self.gauss[MODALITIES[k]]
        n_comp = self.n_comp[k]
        stats = {c: (g.n[c], g.s1[c], g.s2[c]) for c in {ci, cj}}
        before = self._partition_terms(k, n_comp) + sum(
            self._block_terms(k, stats[c], self.n_word[k][c]) for c in stats)
        if ci == cj:
            empty = np.flatnonzero(n_comp == 0)
            if empty.size == 0:
                return None
            cn = int(empty[0])
            members = np.flatnonzero(self.z[:, k] == ci)
            if deterministic:
                moved = self._two_means_split(k, members, i, j)
                log_q = 0.0
            else:
                rest = members[(members != i) & (members != j)]
                moved = np.concatenate(([j], rest[rng.random(rest.size) < 0.5])).astype(np.int64)
                log_q = -rest.size * math.log(2.0)  # forward: this split; reverse: the one merge
            m_stats = g.stats_of(moved)
            m_words = self._word_counts_of(k, moved)
            new_comp = n_comp.copy()
            new_comp[ci] -= moved.size
            new_comp[cn] += moved.size
            left = tuple(a - b for a, b in zip(stats[ci], m_stats))
            after = (self._partition_terms(k, new_comp) + self._block_terms(k, left, self.n_word[k][ci] - m_words)
                     + self._block_terms(k, m_stats, m_words))
            return moved, ci, cn, after - before - log_q
        side_j = np.flatnonzero(self.z[:, k] == cj)
        n_merged = int(n_comp[ci] + n_comp[cj])
        if deterministic:
            members = np.flatnonzero((self.z[:, k] == ci) | (self.z[:, k] == cj))
            if not np.array_equal(self._two_means_split(k, members, i, j), side_j):
                return None  # the reverse split could not produce this state
            log_q_rev = 0.0
        else:
            log_q_rev = -(n_merged - 2) * math.log(2.0)
        new_comp = n_comp.copy()
        new_comp[ci] = n_merged
        new_comp[cj] = 0
        merged = tuple(a + b for a, b in zip(stats[ci], stats[cj]))
        after = self._partition_terms(k, new_comp) + self._block_terms(
            k, merged, self.n_word[k][ci] + self.n_word[k][cj])
        return side_j, cj, ci, after - before + log_q_rev

