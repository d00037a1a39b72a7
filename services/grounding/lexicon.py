"""A read-only snapshot of a learner's lexicon that a query thread reads while the learner learns."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.grounding.phrases import collapse
from services.grounding.tokens import MultiwordUnits


class LexiconView:
    """A read-only snapshot of a learner (:meth:`CrossSituationalLearner.view`).

    Holds the mappings and copies of what tokenizing and grounding an instruction read, so that a
    query thread can answer from it while the learner goes on learning (no lock shared).

    Parameters
    ----------
    mappings : dict
        :meth:`CrossSituationalLearner.mappings` at the time.
    unit_index : dict of str -> int
        Raw unit -> its index.
    multiword : MultiwordUnits
        The front end's multiword units, to join them again in text.
    phrases : dict of int -> tuple of int
        Phrase head -> its units.
    names : list of str
        Per unit its display name (a phrase head spelled as its phrase).
    index : dict of str -> int
        Display name -> unit, for the units a query may name.
    auxiliary : ndarray of bool, shape (n_units,)
    w2p : ndarray of int, shape (n_units,)
        Each unit's percept, -1 where none.
    confidence : ndarray of float, shape (n_units,)
        The unit's confidence in the percept ``w2p`` grounds it in (0 where none).
    percepts : tuple of str
        Percept names by index.
    """

    def __init__(self, *, mappings: dict, unit_index: dict[str, int], multiword: MultiwordUnits,
                 phrases: dict[int, tuple[int, ...]], names: list[str], index: dict[str, int],
                 auxiliary: np.ndarray, w2p: np.ndarray, confidence: np.ndarray, percepts: tuple[str, ...]):
        self.mappings = mappings
        self._unit_index, self._multiword, self._phrases = unit_index, multiword, phrases
        self._names, self._index = names, index
        self._auxiliary, self._w2p, self._confidence, self._percepts = auxiliary, w2p, confidence, percepts

    def tokenize(self, text: str) -> list[str]:
        """Lower-case whitespace split, then every learned phrase substituted as one unit.

        Multiword units a front end gave as tokens ("lift up") are recognised in the text too
        (longest first), as are the permanent phrases learned from raw text.
        """
        return self._to_tokens(self._multiword.tokenize(text))

    def _to_tokens(self, raw: Sequence[str]) -> list[str]:
        names = self._names
        known = [self._unit_index.get(w, -1) for w in raw]
        if all(k >= 0 for k in known):
            return [names[u] for u in collapse(known, self._phrases)]
        # unknown words cannot be phrase members: collapse the known stretches only
        out: list[str] = []
        stretch: list[int] = []
        for w, k in zip(raw, known):
            if k >= 0:
                stretch.append(k)
                continue
            out.extend(names[u] for u in collapse(stretch, self._phrases))
            stretch = []
            out.append(w)
        out.extend(names[u] for u in collapse(stretch, self._phrases))
        return out

    def interpret(self, text: str | None = None, tokens: Sequence[str] | None = None) -> dict:
        """Ground every unit of an instruction.

        Returns
        -------
        interpretation : dict
            ``{"tokens": [...], "grounded": [{"token", "percept", "auxiliary", "confidence"}]}``;
            ``percept`` is None for auxiliary and unknown units.
        """
        units = ([str(t).lower() for t in tokens] if tokens is not None
                 else self.tokenize(text or ""))
        grounded = []
        for t in units:
            u = self._index.get(t)
            entry = {"token": t, "percept": None, "auxiliary": False, "confidence": 0.0}
            if u is not None:
                if self._auxiliary[u]:
                    entry["auxiliary"] = True
                    entry["confidence"] = 1.0
                elif self._w2p[u] >= 0:
                    entry["percept"] = self._percepts[int(self._w2p[u])]
                    entry["confidence"] = float(self._confidence[u])
            grounded.append(entry)
        return {"tokens": units, "grounded": grounded}
