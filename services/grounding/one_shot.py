"""Words heard only a few times, grounded by mutual exclusivity.

A word heard once or twice has too little co-occurrence to ground by: the evidence it got was
shared out with the alignment of the moment it was heard, and a word heard early, when nothing was
known yet, keeps an even spread over its situation's percepts forever. Mutual exclusivity reads
such a word's situations again with what is known *now*: in each of them, each percept's unit is
shared out again between the word -- as if it were new, with no evidence of its own -- the other
words of the situation and the null word, by the alignment of the refined mode
(:meth:`RefinedStrategy.fresh_shares`). A percept another word already means gives the word almost
nothing, so a word heard once, in a situation where every other percept is explained by a grounded
word, takes the percept left unexplained at once; a word heard twice takes the percept its two
situations leave unexplained. When two percepts come out exactly level (nothing known yet about
either) the word stays ungrounded rather than be given one by a name tie-break, and a grounding
made this way is undone as soon as a later hearing, or a change in what the other words mean,
disagrees with it: it is recomputed from the situations and the current evidence every time, a
pure function of the learner's state.

docs/grounding.md gives the figures.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np


def ground_rare(rare: Sequence[int], heard_in: Mapping[int, Sequence],
                shares: Callable[[int, object], tuple[np.ndarray, np.ndarray]],
                n_percepts: int, w2p: np.ndarray) -> tuple[np.ndarray, dict[int, float]]:
    """Ground the rare words by mutual exclusivity.

    Parameters
    ----------
    rare : sequence of int
        The units to ground this way (content phrase heads heard at most a few times).
    heard_in : mapping unit -> sequence of SituationRecord
        The situations each rare unit was heard in.
    shares : callable (unit, SituationRecord) -> (percepts, shares)
        The share of each of the situation's percepts the unit gets when it is new to them
        (int and float arrays of the same length).
    n_percepts : int
    w2p : ndarray of int, shape (n_units,)
        The other words' percepts; the rare units' entries are replaced.

    Returns
    -------
    w2p : ndarray of int, shape (n_units,)
        ``w2p`` with each rare unit's percept, -1 where it stays ungrounded.
    confidence : dict of int -> float
        Per rare unit grounded: its percept's shares summed over its hearings, over the number of
        hearings (near 1: heard once with every other percept explained).
    """
    out = np.asarray(w2p).copy()
    confidence: dict[int, float] = {}
    for u in rare:
        u = int(u)
        records = heard_in.get(u, ())
        total = np.zeros(n_percepts)
        for record in records:
            ps, a = shares(u, record)
            np.add.at(total, ps, a)
        out[u] = -1
        if not records or not total.any():
            continue
        best = int(np.argmax(total))
        top = total[best]
        if np.count_nonzero(total == top) > 1:
            continue  # level: not left to a name tie-break
        out[u] = best
        confidence[u] = float(top / len(records))
    return out, confidence
