"""The Bayesian baseline's input: situations checked, each modality's features standardized and
reduced by PCA before the Gaussians (a full covariance in 308 dimensions cannot be estimated from
~25 situations per category), with the NIW prior each modality's reduced space implies."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from sklearn.decomposition import PCA
from sklearn.preprocessing import StandardScaler

from experiments.bayes.dirichlet import MODALITIES
from experiments.bayes.gaussians import NIWPrior


def as_vector(value, modality: str, where: str) -> np.ndarray | None:
    """``value`` as a finite 1-D float vector (None stays None; ValueError otherwise)."""
    if value is None:
        return None
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{where}: features[{modality!r}] must be one non-empty 1-D vector "
                         f"(one object per situation), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: features[{modality!r}] contains NaN or infinity")
    return a


def read_situations(situations: Sequence[Mapping]) -> tuple[list[list[str]], dict[str, list]]:
    """Check a batch of situations (ValueError naming the situation and the field).

    Returns
    -------
    tokens : list of list of str
        Per situation its units.
    raw : dict of str -> list
        Per modality, per situation its observation (float array (D,)) or None.
    """
    if len(situations) == 0:
        raise ValueError("fit needs at least one situation")
    tokens, raw = [], {m: [] for m in MODALITIES}
    for n, s in enumerate(situations):
        where = f"situation {s.get('situation', n)!r}" if isinstance(s, Mapping) else f"situation {n}"
        if not isinstance(s, Mapping) or "tokens" not in s:
            raise ValueError(f"{where}: expected a mapping with 'tokens' and 'features'")
        toks = s["tokens"]
        if isinstance(toks, str) or not all(isinstance(t, str) and t for t in toks):
            raise ValueError(f"{where}: 'tokens' must be a list of non-empty strings")
        feats = s.get("features") or {}
        if not isinstance(feats, Mapping):
            raise ValueError(f"{where}: 'features' must be a mapping modality -> vector")
        tokens.append(list(toks))
        for m in MODALITIES:
            raw[m].append(as_vector(feats.get(m), m, where))
    return tokens, raw


class Reduction:
    """Standardize-then-PCA of every modality, and the prior of its components.

    Parameters
    ----------
    n_dims : dict of str -> int
        PCA dimension per modality (capped by the raw dimension and the situations - 1).
    standardize : bool
        Scale every raw feature to unit variance (always centred).
    kappa0, nu0_extra, prior_scale : float
        The NIW prior's mean pseudo-count, extra degrees of freedom, and covariance scale as a
        fraction of each reduced axis' variance (:class:`~experiments.bayes.model.BayesianGrounder`).

    Attributes
    ----------
    scalers, pcas : dict of str -> fitted scaler / PCA, or None for a modality without observations
    priors : dict of str -> NIWPrior
    raw_dim : dict of str -> int or None
    observed : dict of str -> ndarray of bool, shape (n_situations,)
    """

    def __init__(self, n_dims: dict[str, int], standardize: bool, kappa0: float, nu0_extra: float,
                 prior_scale: float):
        self.n_dims = n_dims
        self.standardize = standardize
        self.kappa0 = kappa0
        self.nu0_extra = nu0_extra
        self.prior_scale = prior_scale

    def fit_transform(self, raw: dict[str, list]) -> dict[str, np.ndarray]:
        """Standardize and PCA-project each modality; rows of unobserved situations are zeros.

        Parameters
        ----------
        raw : dict of str -> list
            Per modality, per situation a float array (D_m,) or None (:func:`read_situations`).

        Returns
        -------
        reduced : dict of str -> ndarray, shape (n_situations, d_m)
        """
        dims = self.n_dims
        self.scalers, self.pcas, self.priors, reduced = {}, {}, {}, {}
        self.raw_dim, self.observed = {}, {}
        for m in MODALITIES:
            vecs = raw[m]
            observed = np.array([v is not None for v in vecs])
            present = [v for v in vecs if v is not None]
            if len({v.size for v in present}) > 1:
                raise ValueError(f"features[{m!r}] vectors differ in length: "
                                 f"{sorted({v.size for v in present})}")
            if len(present) < 2:
                observed = np.zeros(len(vecs), dtype=bool)
                # no observation to speak of: the modality is grounded by words and weights alone
                self.scalers[m] = self.pcas[m] = None
                self.raw_dim[m] = present[0].size if present else None
                self.observed[m] = observed
                reduced[m] = np.zeros((len(vecs), 1))
                self.priors[m] = NIWPrior(np.zeros(1), self.kappa0, 1 + self.nu0_extra,
                                           np.eye(1) * self.nu0_extra * self.prior_scale)
                continue
            self.observed[m] = observed
            x = np.stack(present)
            self.raw_dim[m] = x.shape[1]
            scaler = StandardScaler(with_std=self.standardize).fit(x)
            xs = scaler.transform(x)
            d = max(1, min(dims[m], x.shape[1], x.shape[0] - 1))
            pca = PCA(n_components=d, svd_solver="full").fit(xs)
            y = pca.transform(xs)
            var = y.var(axis=0)
            # a constant feature set has no variance left; keep the prior proper anyway
            var = np.where(var > 1e-12, var, 1.0)
            nu0 = d + self.nu0_extra
            prior = NIWPrior(mu0=y.mean(axis=0), kappa0=self.kappa0, nu0=nu0,
                             psi0=np.diag(var) * self.prior_scale * (nu0 - d - 1.0))
            full = np.zeros((len(vecs), d))
            full[observed] = y
            self.scalers[m], self.pcas[m], self.priors[m] = scaler, pca, prior
            reduced[m] = full
        return reduced

    def transform_one(self, m: str, value) -> np.ndarray | None:
        """One new observation of modality ``m`` reduced, float (d_m,); None when absent or the
        modality had no observations to fit on."""
        v = as_vector(value, m, "features")
        if v is None or self.pcas[m] is None:
            return None
        if v.size != self.raw_dim[m]:
            raise ValueError(f"features[{m!r}] has length {v.size}, the model was fit on {self.raw_dim[m]}")
        return self.pcas[m].transform(self.scalers[m].transform(v[None, :]))[0]

