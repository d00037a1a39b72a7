"""The collapsed Gibbs sampler of the Bayesian baseline: its counts and its moves.

State: every situation's component per modality (``z``, (n_situations, 3)), every token's class
(``flat_mod``: a modality or the auxiliary class), and the counts these imply (situations per
component, words per component and class, word types per class) with one
:class:`~experiments.bayes.gaussians.GaussianComponents` per modality. Moves, one sweep: every
situation's component per modality (its modality's tokens move with it), every token's class, the
class of every word type whose tokens share one (a type-level block move), and the split-merge
proposals (:mod:`experiments.bayes.split_merge`). :meth:`GibbsSampler.run` runs several short
starts, continues the most probable, and keeps the most probable state of that chain.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.special import gammaln

from experiments.bayes.dirichlet import AUX, MODALITIES, N_CLASSES, log_dirmult, sample_log
from experiments.bayes.gaussians import GaussianComponents, NIWPrior
from experiments.bayes.split_merge import SplitMergeMoves


class GibbsSampler(SplitMergeMoves):
    """Collapsed Gibbs sampling of the baseline's model over fixed situations.

    Parameters
    ----------
    words : sequence of sequences of int
        Per situation its tokens as word-type indices (below ``n_words``), in order.
    n_words : int
        Word types.
    x : mapping of str -> ndarray, shape (n_situations, D_m)
        Per modality the reduced observations (rows of unobserved situations ignored).
    observed : mapping of str -> ndarray of bool, shape (n_situations,)
    priors : mapping of str -> NIWPrior
    n_components : mapping of str -> int
        Components per modality.
    alpha, gamma, lam : float
        Concentrations: of the components' weights (in total), of every word distribution, of
        every word type's distribution over the classes.
    split_merge : int
        Split-merge proposals per modality per sweep.

    Attributes
    ----------
    z : ndarray of int, shape (n_situations, 3)
        The current component of every situation in each modality.
    flat_mod : ndarray of int, shape (n_tokens,)
        The current class of every token (``tok_mod[d]`` are views of situation d's).
    n_comp, n_word, n_word_tot : lists per modality of count arrays (K,), (K, V), (K,)
    n_aux : ndarray, shape (V,); n_aux_tot : float
        Tokens of each word type in the auxiliary class, and their total.
    n_wm : ndarray, shape (V, 4)
        Tokens of each word type per class.
    gauss : dict of str -> GaussianComponents
    """

    def __init__(self, words: Sequence[Sequence[int]], n_words: int, x: Mapping[str, np.ndarray],
                 observed: Mapping[str, np.ndarray], priors: Mapping[str, NIWPrior],
                 n_components: Mapping[str, int], alpha: float, gamma: float, lam: float, split_merge: int):
        self.alpha, self.gamma, self.lam, self.split_merge = alpha, gamma, lam, split_merge
        self.K = dict(n_components)
        self.V = n_words
        self.x, self.observed, self.priors = x, observed, priors
        n_sit = len(words)
        self.n_sit = n_sit
        # tokens as flat arrays (word, situation, class) with per-situation views into them,
        # so that one situation's tokens and all tokens of many situations are both cheap to reach
        bounds = np.cumsum([0] + [len(t) for t in words])
        self.flat_word = np.array([v for ws in words for v in ws], dtype=np.int64)
        self.flat_sit = np.repeat(np.arange(n_sit), np.diff(bounds))
        self.flat_mod = np.full(self.flat_word.size, -1, dtype=np.int64)
        self.tok_word = [self.flat_word[bounds[d]:bounds[d + 1]] for d in range(n_sit)]
        self.tok_mod = [self.flat_mod[bounds[d]:bounds[d + 1]] for d in range(n_sit)]
        # every token of a word type as (situation, position), for the type-level move
        occ: list[list[tuple[int, int]]] = [[] for _ in range(n_words)]
        for d, ws in enumerate(self.tok_word):
            for pos, v in enumerate(ws):
                occ[v].append((d, pos))
        self.occ = [np.array(o, dtype=np.int64).reshape(-1, 2) for o in occ]

    def run(self, rng: np.random.Generator, n_iter: int, n_init: int, init_sweeps: int):
        """Sample: ``n_init`` starts of ``init_sweeps`` sweeps each, the most probable continued to
        ``n_iter`` sweeps in all; the most probable state of that chain is kept.

        Returns
        -------
        log_joint : ndarray, shape (n_iter + 1,)
            The chosen chain's log joint after its start and after every sweep.
        best_iteration : int
            The sweep whose state is kept.
        start_log_joints : ndarray, shape (n_init,)
        """
        # several short chains from independent sequential starts; the most probable one goes
        # on. Gibbs rarely merges two components that split one category (the points must
        # cross one at a time), so the start matters more than the length of the run.
        starts = []
        for _ in range(n_init):
            self.empty_state()
            self.initialize(rng)
            trace = [self.log_joint()]
            for _ in range(init_sweeps):
                self.sweep(rng)
                trace.append(self.log_joint())
            starts.append((trace[-1], trace, self.z.copy(), self.flat_mod.copy()))
        start_log_joints = np.array([st[0] for st in starts])
        _, trace, z, tok_mod = starts[int(start_log_joints.argmax())]
        self.restore(z, tok_mod)
        best = (trace[-1], len(trace) - 1, z, tok_mod)
        for it in range(init_sweeps + 1, n_iter + 1):
            self.sweep(rng)
            lj = self.log_joint()
            trace.append(lj)
            if lj > best[0]:
                best = (lj, it, self.z.copy(), self.flat_mod.copy())
        self.restore(best[2], best[3])
        return np.array(trace), best[1], start_log_joints

    def initialize(self, rng: np.random.Generator) -> None:
        """Add the situations one by one in random order, each drawn from the conditional
        given those added before it (a sequential start finds well-separated clusters far more
        reliably than a uniformly random one)."""
        for d in rng.permutation(self.n_sit):
            for k in range(len(MODALITIES)):
                self._add_component(d, k, rng)
            for pos in range(len(self.tok_word[d])):
                self._assign_token(d, pos, rng)

    def sweep(self, rng: np.random.Generator) -> None:
        for d in rng.permutation(self.n_sit):
            for k in range(len(MODALITIES)):
                self._resample_component(d, k, rng)
        for d in rng.permutation(self.n_sit):
            for pos in range(len(self.tok_word[d])):
                self._remove_token(d, pos)
                self._assign_token(d, pos, rng)
        for v in rng.permutation(self.V):
            self._move_type(v, rng)
        for k in range(len(MODALITIES)):
            for _ in range(self.split_merge):
                self._split_merge(k, rng)


    # -- a situation's component of modality k (its observation and its modality-k tokens move with it)
    def _word_term(self, k: int, ws: np.ndarray) -> np.ndarray | float:
        """Log probability of the tokens ``ws`` (all of modality k) under each component of k."""
        if ws.size == 0:
            return 0.0
        vg = self.V * self.gamma
        if ws.size == 1:
            return np.log((self.n_word[k][:, ws[0]] + self.gamma) / (self.n_word_tot[k] + vg))
        seen: dict[int, int] = {}
        out = 0.0
        for t, v in enumerate(ws):
            c = seen.get(int(v), 0)
            out = out + np.log(self.n_word[k][:, v] + c + self.gamma) - np.log(self.n_word_tot[k] + t + vg)
            seen[int(v)] = c + 1
        return out

    def _move_words(self, k: int, j: int, ws: np.ndarray, delta: int) -> None:
        for v in ws:
            self.n_word[k][j, v] += delta
        self.n_word_tot[k][j] += delta * ws.size

    def _resample_component(self, d: int, k: int, rng: np.random.Generator) -> None:
        m = MODALITIES[k]
        j0 = self.z[d, k]
        ws = self.tok_word[d][self.tok_mod[d] == k]
        self._move_words(k, j0, ws, -1)
        self.n_comp[k][j0] -= 1
        logp = np.log(self.n_comp[k] + self.alpha / self.K[m]) + self._word_term(k, ws)
        if self.observed[m][d]:
            logp = logp + self.gauss[m].log_predictive_without(d, j0)
        j = sample_log(rng, logp)
        self.n_comp[k][j] += 1
        self._move_words(k, j, ws, +1)
        if j != j0:
            self.gauss[m].remove(d, j0)
            self.gauss[m].add(d, j)
            self.z[d, k] = j

    def _add_component(self, d: int, k: int, rng: np.random.Generator) -> None:
        """First assignment of situation d (no tokens assigned yet) during initialization."""
        m = MODALITIES[k]
        logp = np.log(self.n_comp[k] + self.alpha / self.K[m])
        if self.observed[m][d]:
            logp = logp + self.gauss[m].log_predictive(self.x[m][d])
        j = sample_log(rng, logp)
        self.z[d, k] = j
        self.n_comp[k][j] += 1
        self.gauss[m].add(d, j)

    # -- one token's modality
    def _token_counts(self, d: int, pos: int, delta: int) -> None:
        v, c = self.tok_word[d][pos], self.tok_mod[d][pos]
        self.n_wm[v, c] += delta
        if c == AUX:
            self.n_aux[v] += delta
            self.n_aux_tot += delta
        else:
            j = self.z[d, c]
            self.n_word[c][j, v] += delta
            self.n_word_tot[c][j] += delta

    def _remove_token(self, d: int, pos: int) -> None:
        self._token_counts(d, pos, -1)
        self.tok_mod[d][pos] = -1

    def _assign_token(self, d: int, pos: int, rng: np.random.Generator) -> None:
        v = self.tok_word[d][pos]
        vg = self.V * self.gamma
        g, lam = self.gamma, self.lam
        z = self.z[d]
        p = [(self.n_word[c][z[c], v] + g) / (self.n_word_tot[c][z[c]] + vg) * (self.n_wm[v, c] + lam)
             for c in range(len(MODALITIES))]
        p.append((self.n_aux[v] + g) / (self.n_aux_tot + vg) * (self.n_wm[v, AUX] + lam))
        # four plain floats: no log space needed, none of these factors can underflow
        u = rng.random() * (p[0] + p[1] + p[2] + p[3])
        c = 0
        acc = p[0]
        while acc < u and c < AUX:
            c += 1
            acc += p[c]
        self.tok_mod[d][pos] = c
        self._token_counts(d, pos, +1)

    # -- all tokens of one word type at once
    def _move_type(self, v: int, rng: np.random.Generator) -> None:
        occ = self.occ[v]
        n = occ.shape[0]
        counts = self.n_wm[v]
        c0 = int(counts.argmax())
        if n == 0 or counts[c0] != n:
            # the block move is reversible only between states where all tokens share a class
            return
        vg = self.V * self.gamma
        g = self.gamma
        logp = np.empty(N_CLASSES)
        z = self.z[occ[:, 0]]
        for c in range(len(MODALITIES)):
            cz = np.bincount(z[:, c], minlength=self.K[MODALITIES[c]])
            tot = self.n_word_tot[c] - cz if c == c0 else self.n_word_tot[c]
            logp[c] = np.sum(gammaln(cz + g) - gammaln(g) - gammaln(tot + cz + vg) + gammaln(tot + vg))
        tot_aux = self.n_aux_tot - n if c0 == AUX else self.n_aux_tot
        logp[AUX] = gammaln(n + g) - gammaln(g) - gammaln(tot_aux + n + vg) + gammaln(tot_aux + vg)
        # the word type's own class counts (all n tokens in one class) add the same to every
        # choice, so they drop out of the comparison
        c = sample_log(rng, logp)
        if c != c0:
            for d, p in occ:
                self._token_counts(d, p, -1)
                self.tok_mod[d][p] = c
                self._token_counts(d, p, +1)

    def log_joint(self) -> float:
        lj = 0.0
        for k, m in enumerate(MODALITIES):
            lj += log_dirmult(self.n_comp[k], self.alpha / self.K[m])
            lj += self.gauss[m].log_marginal()
            lj += log_dirmult(self.n_word[k], self.gamma)
        lj += log_dirmult(self.n_aux, self.gamma)
        lj += log_dirmult(self.n_wm, self.lam)
        return lj

    def empty_state(self) -> None:
        """No situation assigned to any component, no token to any class."""
        self.z = np.full((self.n_sit, len(MODALITIES)), -1, dtype=np.int64)
        self.flat_mod[:] = -1  # in place: the per-situation views stay valid
        self.n_comp = [np.zeros(self.K[m]) for m in MODALITIES]
        self.n_word = [np.zeros((self.K[m], self.V)) for m in MODALITIES]
        self.n_word_tot = [np.zeros(self.K[m]) for m in MODALITIES]
        self.n_aux = np.zeros(self.V)
        self.n_aux_tot = 0.0
        self.n_wm = np.zeros((self.V, N_CLASSES))
        self.gauss = {m: GaussianComponents(self.x[m], self.observed[m], self.K[m], self.priors[m])
                       for m in MODALITIES}

    def restore(self, z: np.ndarray, flat_mod: np.ndarray) -> None:
        """Rebuild every count from a stored state."""
        self.empty_state()
        self.z = z.copy()
        self.flat_mod[:] = flat_mod
        for k, m in enumerate(MODALITIES):
            for d in range(self.n_sit):
                self.n_comp[k][z[d, k]] += 1
                self.gauss[m].add(d, z[d, k])
        for d in range(self.n_sit):
            for pos in range(len(self.tok_word[d])):
                self._token_counts(d, pos, +1)
