"""The paper's Bayesian grounding baseline (:class:`~experiments.bayes.model.BayesianGrounder`),
learned in batch by collapsed Gibbs sampling; docs/bayes.md."""

from experiments.bayes.dirichlet import AUXILIARY, MODALITIES
from experiments.bayes.model import BayesianGrounder

__all__ = ["AUXILIARY", "MODALITIES", "BayesianGrounder"]
