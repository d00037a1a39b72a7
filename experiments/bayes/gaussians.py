"""Normal-inverse-Wishart Gaussian components with cached Student-t predictives.

The Bayesian baseline's observation model (:mod:`experiments.bayes`): each mixture component of
a modality is a Gaussian with an NIW prior, integrated out, so a component is summed up by its
sufficient statistics and predicts a new observation by a Student-t. Leaving one observation out
of its component is a rank-one downdate of the cached posterior, not a new factorization.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotri


@dataclass(frozen=True)
class NIWPrior:
    """Normal-inverse-Wishart prior over one component's mean and covariance.

    Attributes
    ----------
    mu0 : ndarray of shape (D,)
    kappa0 : float
        Pseudo-count of the mean.
    nu0 : float
        Degrees of freedom, > D - 1.
    psi0 : ndarray of shape (D, D)
        Scale matrix; the prior mean of the covariance is ``psi0 / (nu0 - D - 1)``.
    """

    mu0: np.ndarray
    kappa0: float
    nu0: float
    psi0: np.ndarray


class GaussianComponents:
    """Sufficient statistics and cached Student-t predictives of K NIW-Gaussian components.

    Parameters
    ----------
    x : ndarray of shape (N, D)
        Reduced observations; rows of situations without an observation are ignored.
    observed : ndarray of shape (N,), bool
    n_components : int
    prior : NIWPrior
    """

    def __init__(self, x: np.ndarray, observed: np.ndarray, n_components: int, prior: NIWPrior):
        self.x = x
        self.observed = observed
        self.prior = prior
        k, d = n_components, x.shape[1]
        self.d = d
        self.n = np.zeros(k)
        self.s1 = np.zeros((k, d))
        self.s2 = np.zeros((k, d, d))
        self.outer = np.einsum("ni,nj->nij", x, x)
        self.mu = np.zeros((k, d))
        self.prec = np.zeros((k, d, d))
        self.const = np.zeros(k)
        self.df = np.zeros(k)
        self.kn = np.zeros(k)
        self.nun = np.zeros(k)
        self.logdet_psi = np.zeros(k)
        self._prior_outer = prior.kappa0 * np.outer(prior.mu0, prior.mu0)
        self._logdet0 = float(np.linalg.slogdet(prior.psi0)[1])
        for j in range(k):
            self._refresh(j)

    def _posterior(self, n: float, s1: np.ndarray, s2: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        p = self.prior
        kn = p.kappa0 + n
        nun = p.nu0 + n
        mun = (p.kappa0 * p.mu0 + s1) / kn
        psin = p.psi0 + s2 + self._prior_outer - kn * np.outer(mun, mun)
        return kn, nun, mun, psin

    def _predictive(self, n: float, s1: np.ndarray, s2: np.ndarray):
        """Student-t predictive (mean, precision, log normalizer, dof, log|scale|) from sufficient
        statistics."""
        kn, nun, mun, psin = self._posterior(n, s1, s2)
        d = self.d
        df = float(nun - d + 1.0)
        scale = psin * ((kn + 1.0) / (kn * df))
        # raw LAPACK: these 5x5 factorizations run tens of thousands of times per fit, where
        # numpy.linalg's per-call overhead would dominate
        chol, info = dpotrf(scale, lower=1, clean=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"component scale matrix not positive definite (info={info})")
        inv, info = dpotri(chol, lower=1)
        # dpotri fills the lower triangle only; the upper one is the zeroed one of chol
        prec = inv + inv.T
        prec.flat[::d + 1] *= 0.5
        logdet = 2.0 * float(np.log(chol.diagonal()).sum())
        const = (math.lgamma((df + d) / 2.0) - math.lgamma(df / 2.0)
                 - 0.5 * d * math.log(df * math.pi) - 0.5 * logdet)
        return mun, prec, const, df, logdet

    def _refresh(self, j: int) -> None:
        mu, prec, const, df, logdet = self._predictive(self.n[j], self.s1[j], self.s2[j])
        self.mu[j], self.prec[j], self.const[j], self.df[j] = mu, prec, const, df
        self.kn[j] = kn = self.prior.kappa0 + self.n[j]
        self.nun[j] = self.prior.nu0 + self.n[j]
        self.logdet_psi[j] = logdet - self.d * math.log((kn + 1.0) / (kn * df))

    def add(self, i: int, j: int) -> None:
        if self.observed[i]:
            self.n[j] += 1
            self.s1[j] += self.x[i]
            self.s2[j] += self.outer[i]
            self._refresh(j)

    def remove(self, i: int, j: int) -> None:
        if self.observed[i]:
            self.n[j] -= 1
            self.s1[j] -= self.x[i]
            self.s2[j] -= self.outer[i]
            self._refresh(j)

    def log_predictive_without(self, i: int, j: int) -> np.ndarray:
        """Log predictive of observation i under every component, as if i were not in its
        component j (nothing is changed).

        Only j's predictive differs from the cached ones; it follows from j's cached posterior by
        a rank-one downdate (Sherman-Morrison for the quadratic form, the matrix determinant
        lemma for the log-determinant), so no factorization is needed.
        """
        x = self.x[i]
        out = self.log_predictive(x)
        d = self.d
        kn, nun, dfn = self.kn[j], self.nun[j], self.df[j]
        c = (kn - 1.0) / kn
        u = x - (kn * self.mu[j] - x) / (kn - 1.0)
        # u' psi_n^-1 u, from the cached precision of the t (psi_n^-1 scaled by kn dfn / (kn + 1))
        quad = float(u @ self.prec[j] @ u) * (kn + 1.0) / (kn * dfn)
        shrink = max(1.0 - c * quad, 1e-300)
        out[j] = (math.lgamma(nun / 2.0) - math.lgamma((nun - d) / 2.0) - 0.5 * d * math.log(math.pi)
                  + 0.5 * d * math.log(c) - 0.5 * self.logdet_psi[j] + 0.5 * (nun - 1.0) * math.log(shrink))
        return out

    def log_predictive(self, x: np.ndarray) -> np.ndarray:
        """Log Student-t predictive density of one observation ``x`` (D,) under each component, (K,)."""
        diff = x[None, :] - self.mu
        maha = (np.matmul(self.prec, diff[:, :, None])[:, :, 0] * diff).sum(axis=1)
        return self.const - 0.5 * (self.df + self.d) * np.log1p(maha / self.df)

    def log_marginal_of(self, j: int) -> float:
        """Log marginal likelihood of the observations in component j."""
        return self.log_marginal_stats(self.n[j], self.s1[j], self.s2[j])

    def log_marginal_stats(self, n: float, s1: np.ndarray, s2: np.ndarray) -> float:
        """Log marginal likelihood of observations with the given sufficient statistics."""
        if n == 0:
            return 0.0
        p, d = self.prior, self.d
        kn, nun, _, psin = self._posterior(n, s1, s2)
        _, logdetn = np.linalg.slogdet(psin)
        return float(-0.5 * n * d * math.log(math.pi)
                     + multigammaln(nun / 2.0, d) - multigammaln(p.nu0 / 2.0, d)
                     + 0.5 * p.nu0 * self._logdet0 - 0.5 * nun * logdetn
                     + 0.5 * d * (math.log(p.kappa0) - math.log(kn)))

    def stats_of(self, rows: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Sufficient statistics (count, sum, sum of outer products) of the observed ``rows``."""
        rows = rows[self.observed[rows]]
        return float(rows.size), self.x[rows].sum(0), self.outer[rows].sum(0)

    def log_marginal(self) -> float:
        """Log marginal likelihood of all observations, summed over components."""
        return sum(self.log_marginal_of(j) for j in range(self.n.size))

    def move(self, rows: np.ndarray, src: int, dst: int) -> None:
        """Move the situations ``rows`` (all in component src) to component dst."""
        rows = rows[self.observed[rows]]
        if rows.size:
            n, s1, s2 = rows.size, self.x[rows].sum(0), self.outer[rows].sum(0)
            self.n[src] -= n
            self.s1[src] -= s1
            self.s2[src] -= s2
            self.n[dst] += n
            self.s1[dst] += s1
            self.s2[dst] += s2
            self._refresh(src)
            self._refresh(dst)


def multigammaln(a: float, d: int) -> float:
    """log of the d-variate gamma function (scipy's version costs microseconds per call in checks)."""
    return 0.25 * d * (d - 1) * math.log(math.pi) + sum(math.lgamma(a - 0.5 * i) for i in range(d))

