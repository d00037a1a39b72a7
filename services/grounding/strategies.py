"""The two modes of the cross-situational learner: what counts as evidence and which pairs compete.

Both modes share the counts (:mod:`services.grounding.counts`) and the exclusive selection in
rounds (:mod:`services.grounding.selection`); a :class:`Strategy` (this module) decides the rest:

:class:`PaperStrategy` (``"paper"``)
    Pairs scored by their raw co-occurrence ``WP``; every pair with ``WP > 0`` is a candidate;
    the percept -> word pass is one exclusive round over ``WP / PO``, merged into the words left
    ungrounded. Read literally, the exclusivity of a round forces a synonym whose percept was just
    taken by a more frequent synonym onto some other percept it happened to co-occur with.

:class:`~services.grounding.refined.RefinedStrategy` (``"refined"``, in :mod:`services.grounding.refined`)
    Evidence shared out by alignment, candidates within ``eligibility`` of their word's best
    score, non-referential words, re-alignment after relabels.

docs/grounding.md gives the rules and the measured figures of both.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from services.grounding.counts import CooccurrenceCounts
from services.grounding.records import SituationRecord
from services.grounding.selection import exclusive_rounds, sort_pairs


class Strategy(ABC):
    """One mode's evidence and selection over shared counts.

    Parameters
    ----------
    counts : CooccurrenceCounts
        The learner's counts (read, never written, by the strategy).
    params : dict
        The learner's parameters (:data:`services.grounding.engine.DEFAULTS`).

    Attributes
    ----------
    stale : dict of str -> None
        Situations relabeled since the last one learned, to re-align (in order; refined only).
    """

    def __init__(self, counts: CooccurrenceCounts, params: dict):
        self.counts = counts
        self.params = params
        self.stale: dict[str, None] = {}

    def reserve(self) -> None:
        """Grow the strategy's arrays to the counts' capacity."""

    def touch(self, units) -> None:
        """The rows of ``units`` changed (their scores must be re-ranked)."""

    def before_learning(self, situations: dict[str, SituationRecord]) -> bool:
        """Work due before the next situation is learned; True when anything changed."""
        return False

    def learn(self, record: SituationRecord) -> None:
        """Take in a situation just counted (``record.contribution`` is set here)."""

    def relabel(self, name: str, record: SituationRecord, new: list[int]) -> None:
        """The percepts of situation ``name`` change to ``new`` (the counts already moved)."""
        record.percepts = new

    @abstractmethod
    def scores(self) -> np.ndarray:
        """The table of pair scores, float (unit_capacity, percept_capacity): the confidence of
        a pair is its score over ``WO`` (or ``PO``)."""

    def fresh_shares(self, unit: int, record: SituationRecord) -> tuple[np.ndarray, np.ndarray]:
        """The shares a new word would get of the situation's percepts (refined mode only)."""
        raise NotImplementedError("one-shot words are a refined-mode rule")

    def nonreferential_mask(self, visible: np.ndarray) -> np.ndarray:
        """Words judged to refer to nothing, bool (n_units,)."""
        return np.zeros(len(self.counts.units), dtype=bool)

    @abstractmethod
    def select(self, content: np.ndarray, rejected: set = frozenset()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ground the ``content`` units (bool (n_units,)); no pair of ``rejected`` (a set of
        ``(unit, percept)``, the tutor's rejections) is a candidate.

        Returns
        -------
        w2p : ndarray of int, shape (n_units,)
            Each unit's percept, -1 where none.
        rounds : ndarray of int, shape (n_units,)
        p2w : ndarray of int, shape (n_percepts,)
            Each percept's word, -1 where none.
        """

    def get_state(self) -> dict:
        """The strategy's own state (plain types)."""
        return {}

    def set_state(self, state: dict) -> None:
        """Load :meth:`get_state`'s fields from a learner's state (after the counts are loaded)."""


class PaperStrategy(Strategy):
    """The algorithm as the paper writes it (module docstring)."""

    def scores(self) -> np.ndarray:
        return self.counts.wp

    def select(self, content, rejected=frozenset()):
        c = self.counts
        nw, npc = len(c.units), len(c.percepts)
        ranks = c.ranks()
        word_rank, percept_rank = ranks.unit_rank, ranks.percept_rank
        rows = np.flatnonzero(content)
        sub = c.wp[rows, :npc]
        ri, pj = np.nonzero(sub > 0)
        wi = rows[ri]
        s = sub[ri, pj]
        if rejected:
            keep = not_rejected(wi, pj, rejected)
            wi, pj, s = wi[keep], pj[keep], s[keep]
        order = sort_pairs(wi, pj, s, word_rank, percept_rank)
        w2p, rnd = exclusive_rounds(wi[order], pj[order], nw, npc)
        # percept -> word: one exclusive round from the percepts' side, pairs scored by WP / PO,
        # then merged: a word the word->percept pass left ungrounded takes the percept it names
        po = np.maximum(c.po[:npc], 1)
        s2 = s / po[pj]
        order2 = sort_pairs(pj, wi, s2, percept_rank, word_rank)
        p2w, _ = exclusive_rounds(pj[order2], wi[order2], npc, nw, max_rounds=1)
        named = np.flatnonzero(p2w >= 0)
        lone = w2p[p2w[named]] < 0
        w2p[p2w[named[lone]]] = named[lone]
        return w2p, rnd, p2w


def not_rejected(words: np.ndarray, percepts: np.ndarray, rejected: set) -> np.ndarray:
    """Mask of the pairs not in ``rejected``, bool (E,)."""
    return np.fromiter(((int(w), int(p)) not in rejected for w, p in zip(words, percepts)), dtype=bool,
                       count=len(words))
