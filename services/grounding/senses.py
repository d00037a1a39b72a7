"""Homonyms: the further senses of a grounded word, from the hearings its first sense leaves out.

A word that means one percept is heard with that percept (on the robot, every time); a homonym
("chocolate": the colour brown, and the box of chocolates) is also heard without it, when it is
said for its other meaning. So a grounded word's further sense is read from the hearings its
first sense does not explain: among the situations it was heard in without its first sense, the
percept present in every one of them (at least ``min_count`` of them). A word that always had its
percept in view has no such hearings and no further sense; hearings without the percept for no
reason (a percept lost to DBSCAN noise) have nothing in common. When that percept was in view at
*every* hearing of the word, the first sense explains nothing it does not: the word means that
percept alone (a first sense chosen wrongly from early, split evidence is corrected so). Only the word's own hearings and
its first sense enter, so the result can be kept until the word is heard again, relabeled or
grounded elsewhere (:class:`SenseCache`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np


def further_sense(hearings: Sequence[Sequence[int]], first: int, min_count: int) -> tuple[int, bool]:
    """The percept of a word's further sense, -1 when it has none.

    Parameters
    ----------
    hearings : sequence of sequence of int
        The percepts of every situation the word was heard in.
    first : int
        Its first sense.
    min_count : int
        Hearings without the first sense needed, each with the further sense in view.

    Returns
    -------
    percept : int
        The one percept present in every hearing without ``first`` (-1: fewer than
        ``min_count`` such hearings, or no percept, or more than one, common to them all).
    replaces : bool
        Whether ``percept`` was in view at every hearing (the only one that was), so that it
        replaces ``first``; it is then returned even when the hearings without ``first`` share
        more than one percept.
    """
    left = [set(ps) for ps in hearings if first not in ps]
    if len(left) < max(1, int(min_count)):
        return -1, False
    always = set.intersection(*(set(ps) for ps in hearings))
    if len(always) == 1:  # one percept at every hearing, and the first sense not: it alone
        return next(iter(always)), True
    common = Counter(p for ps in left for p in ps)
    every = [p for p, n in common.items() if n == len(left)]
    if len(every) != 1:
        return -1, False
    return every[0], all(every[0] in ps for ps in hearings)


class SenseCache:
    """The further sense of every word, recomputed only for the words whose hearings or first
    sense changed since.

    A call reads the words to recompute from arrays (the first sense each was computed with) and
    the words heard since, and walks only the few words that have a further sense, so that its cost
    does not grow with the vocabulary.

    Attributes
    ----------
    dirty : set of int
        Words heard or relabeled since their sense was computed.
    """

    def __init__(self):
        self._first = np.full(16, -2, dtype=np.int64)  # word -> the first sense its entry was computed with; -2: none
        self._found: dict[int, tuple[int, bool]] = {}  # word -> further_sense, for the words with a percept
        self.dirty: set[int] = set()

    def senses(self, words: Sequence[int], w2p, heard_in, min_count: int) -> tuple[dict[int, list[int]], dict[int, int]]:
        """Word -> its further senses, for the ``words`` that have any; and word -> the percept
        that replaces its first sense, for those whose further sense was in view at every
        hearing (:func:`further_sense`).

        A word heard while it is not among ``words`` keeps the entry it had.
        """
        words = np.asarray(words, dtype=np.int64)
        w2p = np.asarray(w2p)
        n = int(words.max()) + 1 if len(words) else 0
        if n > len(self._first):
            self._first = np.concatenate([self._first, np.full(max(n, 2 * len(self._first)) - len(self._first), -2)])
        first = w2p[words].astype(np.int64)
        stale = first != self._first[words]
        if self.dirty:
            heard = np.zeros(max(n, 1), dtype=bool)
            heard[[u for u in self.dirty if u < n]] = True
            stale |= heard[words]
        for u, f in zip(words[stale].tolist(), first[stale].tolist()):
            self._first[u] = f
            hit = further_sense([r.percepts for r in heard_in.get(u, ())], f, min_count)
            if hit[0] >= 0:
                self._found[u] = hit
            else:
                self._found.pop(u, None)
        self.dirty.clear()
        out: dict[int, list[int]] = {}
        replaced: dict[int, int] = {}
        member = np.zeros(max(n, 1), dtype=bool)
        member[words] = True
        for u in sorted(self._found):
            if u >= n or not member[u]:
                continue
            percept, replaces = self._found[u]
            if replaces:
                replaced[u] = percept
            else:
                out[u] = [percept]
        return out, replaced
