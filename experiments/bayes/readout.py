"""The read-out of a fitted Bayesian baseline, in the cross-situational engine's form.

``mappings()`` gives the engine's dict with percepts named after the model's own components
(``"shape:<k>"``, ``"color:<k>"``, ``"action:<k>"``); ``interpret`` grounds every token of a
(possibly held-out) situation from its features; a string is read with the engine's tokenizer
(:class:`~services.grounding.tokens.MultiwordUnits`: the known multiword units joined, longest
first). :class:`ReadOut` is a mixin of :class:`~experiments.bayes.model.BayesianGrounder`; it
reads the fitted ``sampler_``, ``vocabulary_`` and the features' reduction.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from experiments.bayes.dirichlet import AUX, AUXILIARY, MODALITIES, N_CLASSES


class ReadOut:
    """Mappings, interpretations and predicted components of a fitted baseline."""

    def _check_fitted(self) -> None:
        if not self._fitted:
            raise RuntimeError("BayesianGrounder is not fitted; call fit(situations) first")

    def _word_modality_posterior(self) -> np.ndarray:
        """(V, 4) posterior mean of every word type's distribution over the modality classes."""
        return (self.sampler_.n_wm + self.lam) / (self.sampler_.n_wm.sum(1, keepdims=True) + N_CLASSES * self.lam)

    def _theta(self, k: int) -> np.ndarray:
        """(K, V) posterior mean word distribution of every component of modality k."""
        return (self.sampler_.n_word[k] + self.gamma) / (self.sampler_.n_word_tot[k][:, None] + self.sampler_.V * self.gamma)

    def _weights(self, k: int) -> np.ndarray:
        kk = self.sampler_.K[MODALITIES[k]]
        return (self.sampler_.n_comp[k] + self.alpha / kk) / (self.sampler_.n_sit + self.alpha)

    def word_modalities(self) -> dict[str, str]:
        """Each word type's most probable modality class: ``"shape"``, ``"color"``, ``"action"``
        or ``"auxiliary"``."""
        self._check_fitted()
        classes = MODALITIES + (AUXILIARY,)
        best = self.sampler_.n_wm.argmax(axis=1)
        return {w: classes[best[i]] for i, w in enumerate(self.vocabulary_)}

    def situation_percepts(self) -> list[list[str]]:
        """The kept sample's components of every fitted situation, in fit order, as percept names
        (``["shape:3", "color:0", "action:1"]``); scoring joins them with the ground truth."""
        self._check_fitted()
        return [[f"{m}:{int(self.sampler_.z[d, k])}" for k, m in enumerate(MODALITIES)] for d in range(self.sampler_.n_sit)]

    def mappings(self) -> dict:
        """Word -> percept and percept -> word mappings, in the engine's form.

        Returns
        -------
        dict
            ``situations`` (int), ``words`` (word -> ``{"percept", "count", "confidence"}`` for
            every non-auxiliary word: the component that generated most of its tokens, how many,
            and that share of all its tokens), ``percepts`` (every component with words ->
            ``{"word", "count", "confidence"}``: its most frequent word, how often, and that share
            of the component's tokens), ``auxiliary`` (words whose tokens are mostly auxiliary,
            sorted), ``phrases`` (always empty: multiword units are taken as tokenized).
        """
        self._check_fitted()
        words, auxiliary = {}, []
        n_tok = self.sampler_.n_wm.sum(axis=1)
        for i, w in enumerate(self.vocabulary_):
            c = int(self.sampler_.n_wm[i].argmax())
            if c == AUX:
                auxiliary.append(w)
                continue
            j = int(self.sampler_.n_word[c][:, i].argmax())
            count = int(self.sampler_.n_word[c][j, i])
            words[w] = {"percept": f"{MODALITIES[c]}:{j}", "count": count,
                        "confidence": float(count / n_tok[i])}
        percepts = {}
        for k, m in enumerate(MODALITIES):
            for j in np.flatnonzero(self.sampler_.n_word_tot[k] > 0):
                v = int(self.sampler_.n_word[k][j].argmax())
                count = int(self.sampler_.n_word[k][j, v])
                percepts[f"{m}:{int(j)}"] = {"word": self.vocabulary_[v], "count": count,
                                             "confidence": float(count / self.sampler_.n_word_tot[k][j])}
        return {"situations": self.sampler_.n_sit, "words": words, "percepts": percepts,
                "auxiliary": sorted(auxiliary), "phrases": []}

    def _component_log_posterior(self, k: int, y: np.ndarray) -> np.ndarray:
        return np.log(self._weights(k)) + self.sampler_.gauss[MODALITIES[k]].log_predictive(y)

    def predict_components(self, features):
        """The most probable component of each observed modality of new situation(s).

        Parameters
        ----------
        features : mapping or sequence of mappings
            ``{"shape": (D_s,), "color": (K,), "action": (30,)}`` arrays as in ``fit``; missing
            modalities are left out of the answer.

        Returns
        -------
        list of str, or list of lists of str for a sequence
            Percept names such as ``["shape:3", "color:0", "action:1"]``, in modality order.
        """
        self._check_fitted()
        if not isinstance(features, Mapping):
            return [self.predict_components(f) for f in features]
        z = self._infer_components(features)
        return [f"{m}:{z[k]}" for k, m in enumerate(MODALITIES) if z[k] is not None]

    def _infer_components(self, features: Mapping | None) -> list[int | None]:
        features = features or {}
        if not isinstance(features, Mapping):
            raise ValueError("features must be a mapping modality -> vector")
        z: list[int | None] = []
        for k, m in enumerate(MODALITIES):
            y = self._reduction.transform_one(m, features.get(m))
            z.append(None if y is None else int(self._component_log_posterior(k, y).argmax()))
        return z

    def interpret(self, tokens, features: Mapping | None = None) -> dict:
        """Ground every token of one situation.

        The situation's components are inferred from its ``features`` alone (the words are what
        is being tested); then each token takes the modality class with the highest posterior
        ``p(m | word, Z)``: for a modality with an observation the word's probability under that
        situation's component, for one without, under the best component the word has.

        Parameters
        ----------
        tokens : list of str or str
            The utterance's units; a string is split into the known units (longest match).
        features : mapping or None
            As in ``fit``. None grounds every word by its learned mapping alone.

        Returns
        -------
        dict
            ``{"tokens": [...], "grounded": [{"token", "percept" (str or None), "auxiliary"
            (bool), "confidence" (posterior of the chosen class, 0 for unknown words)}]}``.
        """
        self._check_fitted()
        toks = self._multiword.tokenize(tokens) if isinstance(tokens, str) else list(tokens)
        z = self._infer_components(features)
        q = self._word_modality_posterior()
        thetas = [self._theta(k) for k in range(len(MODALITIES))]
        weights = [self._weights(k) for k in range(len(MODALITIES))]
        theta_aux = (self.sampler_.n_aux + self.gamma) / (self.sampler_.n_aux.sum() + self.sampler_.V * self.gamma)
        grounded = []
        for t in toks:
            v = self._index.get(t)
            if v is None:
                grounded.append({"token": t, "percept": None, "auxiliary": False, "confidence": 0.0})
                continue
            score = np.empty(N_CLASSES)
            comp = []
            for k in range(len(MODALITIES)):
                if z[k] is not None:
                    j = z[k]
                    score[k] = q[v, k] * thetas[k][j, v]
                else:
                    joint = weights[k] * thetas[k][:, v]
                    j = int(joint.argmax())
                    score[k] = q[v, k] * joint.sum()
                comp.append(j)
            score[AUX] = q[v, AUX] * theta_aux[v]
            post = score / score.sum()
            c = int(post.argmax())
            if c == AUX:
                grounded.append({"token": t, "percept": None, "auxiliary": True, "confidence": float(post[c])})
            else:
                grounded.append({"token": t, "percept": f"{MODALITIES[c]}:{comp[c]}", "auxiliary": False,
                                 "confidence": float(post[c])})
        return {"tokens": toks, "grounded": grounded}
