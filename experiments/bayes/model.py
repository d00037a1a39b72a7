"""The Bayesian grounding baseline: a multimodal mixture model learned by Gibbs sampling.

This is the unsupervised probabilistic model the paper (Roesler 2020, equation 1) compares its
cross-situational framework against, the family of Aly et al. (2018) and Taniguchi et al.'s CSL-BGM
(2017). Its generative story, for every situation ``d`` with one object and one action:

- for each perceptual modality ``k`` in (shape, color, action): mixture weights
  ``pi_k ~ Dir(alpha / K_k)``, component parameters ``phi_{k,j} ~ NIW(beta)``, the situation's
  component ``Z_{d,k} ~ Cat(pi_k)`` and its observation ``o_{d,k} ~ N(phi_{k, Z_{d,k}})``;
- for every word token ``w_i`` of the situation's utterance: its modality
  ``m_i ~ Cat(pi_{w_i})`` over (shape, color, action, auxiliary) with ``pi_w ~ Dir(lambda)`` one
  distribution per word type, and the token itself ``w_i ~ Cat(theta_{m_i, Z_{d, m_i}})`` with
  ``theta ~ Dir(gamma)``; the auxiliary class has one word distribution and no percept.

Inference is collapsed Gibbs sampling (every ``pi``, ``theta`` and ``phi`` is integrated out; the
Normal-inverse-Wishart gives a Student-t predictive), in log space, seeded. One sweep resamples every
situation's component per modality, every token's modality, then, for every word type whose tokens
all share one modality, the modality of all its tokens at once (a type-level block move: a word whose
tokens all sit in the wrong modality is otherwise stuck, since a single token moving alone meets
components that have never generated the word), and finally makes a few split-merge proposals per
modality (Jain & Neal 2004; single-site Gibbs almost never merges two components that split one
category). A few short chains from independent starts are compared and the most probable continues;
the read-out is the most probable state of that chain. The number of components per modality is an
upper bound: the sparse Dirichlet prior leaves surplus components empty.

Observations of high dimension (308-D VFH, colour histograms, the 30-D action vector) are standardized
and projected by PCA to ``n_dims`` dimensions before the Gaussians: a full covariance in 308-D cannot
be estimated from ~25 situations per component.

The model learns in batch (``fit``); it cannot learn online, which is the paper's point. Its read-out
mirrors the cross-situational engine (``services/grounding/engine.py``): ``mappings()`` gives the
same dict, with percepts named ``"shape:<k>"``, ``"color:<k>"``, ``"action:<k>"`` after the model's
own components, and ``interpret`` grounds every token of a (possibly held-out) situation.

This module is the estimator (parameters, ``fit``); its parts: the input and its reduction
(:mod:`experiments.bayes.features`), the NIW Gaussians (:mod:`experiments.bayes.gaussians`), the
sampler (:mod:`experiments.bayes.sampler`, :mod:`experiments.bayes.split_merge`), the read-out
(:mod:`experiments.bayes.readout`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from experiments.bayes.dirichlet import MODALITIES
from experiments.bayes.features import Reduction, read_situations
from experiments.bayes.readout import ReadOut
from experiments.bayes.sampler import GibbsSampler
from services.grounding.tokens import MultiwordUnits


class BayesianGrounder(ReadOut):
    """The paper's Bayesian grounding baseline, learned in batch by collapsed Gibbs sampling.

    Parameters
    ----------
    n_components : int or mapping of str to int, default=10
        Upper bound on the components per modality (a mapping may give one per modality). The
        sparse Dirichlet prior leaves the surplus empty, so it only needs to exceed the number of
        categories (5 per modality in the paper's scenario).
    n_iter : int, default=100
        Gibbs sweeps (the paper: 100).
    n_dims : int or mapping of str to int, default=5
        PCA dimension of each modality's standardized observations (capped by the raw dimension
        and the number of situations - 1). Five categories place their means in a 4-D subspace;
        one more leaves room for spread, and 5-D full covariances (20 parameters with the mean)
        are still estimable from the ~25 situations each category gets in 125.
    alpha : float, default=1.0
        Total concentration of each modality's Dirichlet over components (``Dir(alpha / K)``
        per component): below one per component, so unused components stay empty.
    gamma : float, default=0.1
        Dirichlet concentration of every word distribution ``theta``: a component is named by a
        few words (a concept's synonyms), not by the whole vocabulary.
    lam : float, default=0.1
        Dirichlet concentration of every word type's distribution over the four modality classes:
        small, because a word almost always keeps one modality.
    kappa0 : float, default=0.01
        NIW pseudo-count of a component mean: component means may lie anywhere in the data.
    nu0_extra : float, default=2.0
        NIW degrees of freedom are ``D + nu0_extra``: the weakest prior whose covariance has a
        mean, so a few situations already dominate it.
    prior_scale : float, default=0.1
        Prior mean of a component's covariance as a fraction of each reduced axis' total variance:
        a category covers a small part of what all categories together spread over.
    n_init : int, default=4
        Independent sequential starts, each run for ``init_sweeps`` sweeps; the one with the
        highest log joint continues to ``n_iter`` sweeps in all. Gibbs sampling almost never
        merges two components that have split one category, so a few starts buy more than a
        longer chain (cost: ``(n_init - 1) * init_sweeps`` extra sweeps).
    init_sweeps : int, default=10
        Length of every start's run before the choice.
    split_merge : int, default=10
        Split-merge Metropolis-Hastings proposals per modality per sweep (0 turns them off):
        the move that merges two components holding one category, which single-site Gibbs
        almost never does.
    standardize : bool, default=True
        Scale every raw feature to unit variance before the PCA (always centred). False keeps
        the features' own units, which suits histograms whose rarely filled bins would
        otherwise be blown up to the weight of the informative ones.
    seed : int or None, default=0
        Seed of the sampler (and of nothing else: PCA is deterministic).

    Attributes
    ----------
    sampler_ : GibbsSampler
        The fitted sampler, in the kept state.
    vocabulary_ : list of str
        The word types seen in ``fit`` (tokens as given, multiword units included).
    log_joint_ : ndarray of shape (n_iter + 1,)
        Collapsed log joint probability of the chosen chain after its initialization and after
        every sweep.
    start_log_joints_ : ndarray of shape (n_init,)
        Log joint of every start after its ``init_sweeps`` sweeps.
    best_iteration_ : int
        The sweep whose state is kept (the highest log joint: a MAP sample rather than the last,
        so that one unlucky final sweep does not decide the read-out).

    Examples
    --------
    >>> g = BayesianGrounder(n_iter=100, seed=0).fit(situations)   # doctest: +SKIP
    >>> g.mappings()["words"]["red"]                                 # doctest: +SKIP
    {'percept': 'color:2', 'count': 24, 'confidence': 0.96}
    >>> g.interpret(["lift up", "the", "red", "cup"], features=test_features)  # doctest: +SKIP
    """

    def __init__(self, n_components: int | Mapping[str, int] = 10, n_iter: int = 100,
                 n_dims: int | Mapping[str, int] = 5, alpha: float = 1.0, gamma: float = 0.1,
                 lam: float = 0.1, kappa0: float = 0.01, nu0_extra: float = 2.0,
                 prior_scale: float = 0.1, n_init: int = 4, init_sweeps: int = 10,
                 split_merge: int = 10, standardize: bool = True, seed: int | None = 0):
        self.n_components = n_components
        self.n_iter = n_iter
        self.n_dims = n_dims
        self.alpha = alpha
        self.gamma = gamma
        self.lam = lam
        self.kappa0 = kappa0
        self.nu0_extra = nu0_extra
        self.prior_scale = prior_scale
        self.n_init = n_init
        self.init_sweeps = init_sweeps
        self.split_merge = split_merge
        self.standardize = standardize
        self.seed = seed
        self._fitted = False

    # ------------------------------------------------------------------ configuration helpers
    def _per_modality(self, value, name: str) -> dict[str, int]:
        if isinstance(value, Mapping):
            missing = [m for m in MODALITIES if m not in value]
            if missing:
                raise ValueError(f"{name} lacks modalities {missing}")
            out = {m: int(value[m]) for m in MODALITIES}
        else:
            out = {m: int(value) for m in MODALITIES}
        if any(v < 1 for v in out.values()):
            raise ValueError(f"{name} must be >= 1, got {out}")
        return out

    def _check_params(self) -> None:
        if self.n_iter < 0:
            raise ValueError(f"n_iter must be >= 0, got {self.n_iter}")
        for name in ("alpha", "gamma", "lam", "kappa0", "nu0_extra", "prior_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    # ------------------------------------------------------------------ fitting
    def fit(self, situations: Sequence[Mapping]) -> "BayesianGrounder":
        """Learn the model from a batch of situations.

        Parameters
        ----------
        situations : sequence of mapping
            Each with ``tokens`` (list of str: the utterance's units, multiword ones as one
            token) and ``features`` (mapping with any of ``"shape"`` (D_s,), ``"color"`` (K,),
            ``"action"`` (30,) float arrays; a missing or None modality is inferred from the
            words alone). Other keys (e.g. ``situation``, an id) are ignored.

        Returns
        -------
        self
        """
        self._check_params()
        self._fitted = False  # a failed refit must not leave a half-built model readable
        # every matrix here is tiny (125 x 308 at most, 5 x 5 in the sampler): BLAS threads only
        # add overhead, and on a busy machine a threaded 125 x 308 SVD took 1.5 s instead of 0.05 s
        with threadpool_limits(limits=1):
            return self._fit(situations)

    def _fit(self, situations: Sequence[Mapping]) -> "BayesianGrounder":
        tokens, raw = read_situations(situations)
        self._reduction = Reduction(self._per_modality(self.n_dims, "n_dims"), self.standardize,
                                    self.kappa0, self.nu0_extra, self.prior_scale)
        x = self._reduction.fit_transform(raw)
        n_components = self._per_modality(self.n_components, "n_components")
        rng = np.random.default_rng(self.seed)

        vocab = sorted({t for toks in tokens for t in toks})
        self.vocabulary_ = vocab
        self._index = {w: i for i, w in enumerate(vocab)}
        self._multiword = MultiwordUnits(vocab)
        self.sampler_ = GibbsSampler([[self._index[t] for t in toks] for toks in tokens], len(vocab), x,
                                     self._reduction.observed, self._reduction.priors, n_components,
                                     self.alpha, self.gamma, self.lam, self.split_merge)
        n_init = max(1, int(self.n_init))
        init_sweeps = min(int(self.init_sweeps), self.n_iter) if n_init > 1 else 0
        self.log_joint_, self.best_iteration_, self.start_log_joints_ = self.sampler_.run(
            rng, self.n_iter, n_init, init_sweeps)
        self._fitted = True
        return self
