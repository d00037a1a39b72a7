"""A tutor's feedback on word-percept pairs, and the rules the selection follows from it.

A confirmed pair is the word's grounding from then on (one per word: the latest confirmed). A
rejected pair is not a candidate until the word is heard with that percept again (its ``WP`` above
what it was when the tutor spoke), and then only if the evidence chooses it. Both are part of the
learner's state (:mod:`services.grounding.learner_state`).

The tutor speaks of what is in front of the robot: a pair is about the percept its situation
showed, so when clustering relabels that situation the pair follows it to the situation's new
percept of the same modality (a cluster split or merged under it); a confirmation left on the
percept it replaced would hold the word on a cluster that no longer means what the tutor saw.
"""

from __future__ import annotations

import numpy as np


class TutorFeedback:
    """The feedback given so far.

    Attributes
    ----------
    pairs : dict of (int, int) -> [bool, float, str or None]
        ``(unit, percept) -> [confirmed, WP of the pair when the tutor spoke, situation it was
        said in]``, in arrival order.
    """

    def __init__(self):
        self.pairs: dict[tuple[int, int], list] = {}

    def add(self, unit: int, percepts: list[int], correct: bool, wp: np.ndarray,
            situation: str | None = None) -> None:
        """The tutor confirmed (``correct``) or rejected, in ``situation``, the pairs of ``unit``
        with ``percepts``; ``wp`` is the co-occurrence table ``WP`` now."""
        if correct:
            for key in [k for k in self.pairs if k[0] == unit and self.pairs[k][0]]:
                del self.pairs[key]  # one confirmed grounding per word: the latest
        for p in percepts:
            self.pairs.pop((unit, p), None)
            self.pairs[(unit, p)] = [bool(correct), float(wp[unit, p]), situation]

    def relabel(self, situation: str, old: list[int], new: list[int], modality_of, wp: np.ndarray) -> None:
        """``situation``'s percepts went from ``old`` to ``new`` (indices; ``modality_of(p)`` the
        modality of percept ``p``): its pairs on a percept it lost move to its new percept of that
        modality (a rejection's ``WP`` mark taken anew there). A pair stays where it is when the
        situation now has several percepts of that modality (a scene learned from the union of its
        objects): which one the tutor meant is not known."""
        gone = set(old) - set(new)
        for (u, p), (ok, at, said_in) in list(self.pairs.items()):
            if said_in != situation or p not in gone:
                continue
            there = [q for q in new if modality_of(q) == modality_of(p)]
            if len(there) != 1:
                continue
            del self.pairs[(u, p)]
            self.pairs.pop((u, there[0]), None)
            self.pairs[(u, there[0])] = [ok, float(wp[u, there[0]]) if not ok else at, situation]

    def rules(self, wp: np.ndarray) -> tuple[dict[int, int], set[tuple[int, int]]]:
        """The confirmed pairs (unit -> percept) and the rejections still standing (no new
        evidence for the pair since), given ``WP`` now."""
        confirmed, rejected = {}, set()
        for (u, p), (ok, at, _) in self.pairs.items():
            if ok:
                confirmed[u] = p
            elif wp[u, p] <= at:
                rejected.add((u, p))
        return confirmed, rejected


def impose_confirmed(confirmed: dict[int, int], content: np.ndarray, w2p: np.ndarray, p2w: np.ndarray,
                     confidence: dict[int, float], senses: dict[int, list[int]]) -> None:
    """Put the tutor's word over the learner's, in place: each confirmed content unit (``content``,
    bool (n_units,)) is grounded in its percept (``w2p``, (n_units,); ``p2w``, (n_percepts,)),
    loses a one-shot ``confidence`` and keeps that percept out of its further ``senses``."""
    for u, p in confirmed.items():
        if u < len(content) and content[u]:
            if w2p[u] >= 0 and p2w[w2p[u]] == u:
                p2w[w2p[u]] = -1
            w2p[u] = p
            confidence.pop(u, None)
            if p2w[p] < 0:
                p2w[p] = u
            if u in senses:
                senses[u] = [q for q in senses[u] if q != p]
