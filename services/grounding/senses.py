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

    Attributes
    ----------
    dirty : set of int
        Words heard or relabeled since their sense was computed.
    """

    def __init__(self):
        self._cache: dict[int, tuple[int, tuple[int, bool]]] = {}  # word -> (first sense, further_sense)
        self.dirty: set[int] = set()

    def senses(self, words: Sequence[int], w2p, heard_in, min_count: int) -> tuple[dict[int, list[int]], dict[int, int]]:
        """Word -> its further senses, for the ``words`` that have any; and word -> the percept
        that replaces its first sense, for those whose further sense was in view at every
        hearing (:func:`further_sense`)."""
        out: dict[int, list[int]] = {}
        replaced: dict[int, int] = {}
        for u in words:
            u = int(u)
            first = int(w2p[u])
            hit = self._cache.get(u)
            if hit is None or hit[0] != first or u in self.dirty:
                hit = (first, further_sense([r.percepts for r in heard_in.get(u, ())], first, min_count))
                self._cache[u] = hit
            percept, replaces = hit[1]
            if replaces:
                replaced[u] = percept
            elif percept >= 0:
                out[u] = [percept]
        self.dirty.clear()
        return out, replaced
