"""The co-occurrence statistics of the cross-situational learner (presence counts).

``WO[w]`` situations a unit was heard in, ``PO[p]`` situations a percept was seen in, ``WP[w, p]``
both (the paper's ``PW`` is the same table read by percept), in dense arrays that grow by doubling
as units and percepts arrive; the phrase statistics of the raw word stream
(:class:`~services.grounding.phrases.PhraseLearner`); the vocabulary and the tie-break order of
every name.
"""

from __future__ import annotations

import bisect

import numpy as np

from services.grounding.phrases import PhraseLearner
from services.grounding.records import RankCache
from services.grounding.tokens import MultiwordUnits


class NameOrder:
    """Position of every name in sorted order, kept up to date as names arrive (no re-sort)."""

    def __init__(self):
        self._sorted: list[str] = []
        self._rank = np.zeros(16, dtype=np.int64)
        self._n = 0

    def add(self, name: str) -> None:
        pos = bisect.bisect_left(self._sorted, name)
        self._sorted.insert(pos, name)
        if self._n >= len(self._rank):
            self._rank = np.concatenate([self._rank, np.zeros(len(self._rank), dtype=np.int64)])
        r = self._rank[:self._n]
        r[r >= pos] += 1
        self._rank[self._n] = pos
        self._n += 1

    def ranks(self) -> np.ndarray:
        """Each name's position in sorted order, int array (n_names,), in arrival order."""
        return self._rank[:self._n].copy()


class CooccurrenceCounts:
    """Units, percepts and their presence counts.

    Parameters
    ----------
    phrase_min_count : int
        Occurrences needed before two always-adjacent units become one phrase.

    Attributes
    ----------
    units : list of str
        Every raw unit, in arrival order (its index is its row).
    unit_index : dict of str -> int
    percepts : list of str
        Every percept, in arrival order (its index is its column).
    percept_index : dict of str -> int
    multiword : MultiwordUnits
        The units of more than one word a front end gave, to recognise them in plain text.
    wo : ndarray of int, shape (unit_capacity,)
    po : ndarray of int, shape (percept_capacity,)
    wp : ndarray of float, shape (unit_capacity, percept_capacity)
        Rows and columns past ``len(units)``, ``len(percepts)`` are zero.
    phrases : PhraseLearner
    """

    def __init__(self, phrase_min_count: int = 2):
        self.units: list[str] = []
        self.unit_index: dict[str, int] = {}
        self.multiword = MultiwordUnits()
        self.percepts: list[str] = []
        self.percept_index: dict[str, int] = {}
        self.wo = np.zeros(16, dtype=np.int64)
        self.po = np.zeros(16, dtype=np.int64)
        self.wp = np.zeros((16, 16), dtype=np.float64)
        self.phrases = PhraseLearner(int(phrase_min_count))
        self._names_w = NameOrder()
        self._names_p = NameOrder()
        self._rank_cache: RankCache | None = None

    @property
    def unit_capacity(self) -> int:
        return len(self.wo)

    @property
    def percept_capacity(self) -> int:
        return len(self.po)

    def unit(self, name: str) -> int:
        """The index of unit ``name``, added when new."""
        i = self.unit_index.get(name)
        if i is None:
            i = _append(name, self.units, self.unit_index, self._names_w)
            self.multiword.add(name)
            if i >= len(self.wo):
                n = 2 * len(self.wo)
                self.wo = np.concatenate([self.wo, np.zeros(n - len(self.wo), dtype=np.int64)])
                self.wp = np.pad(self.wp, ((0, n - self.wp.shape[0]), (0, 0)))
        return i

    def percept(self, name: str) -> int:
        """The index of percept ``name``, added when new."""
        i = self.percept_index.get(name)
        if i is None:
            i = _append(name, self.percepts, self.percept_index, self._names_p)
            if i >= len(self.po):
                n = 2 * len(self.po)
                self.po = np.concatenate([self.po, np.zeros(n - len(self.po), dtype=np.int64)])
                self.wp = np.pad(self.wp, ((0, 0), (0, n - self.wp.shape[1])))
        return i

    def add(self, present: list[int], pids: list[int], sign: int = 1) -> None:
        """Count (``sign`` 1) or uncount (-1) one situation's distinct units ``present`` and its
        percepts ``pids`` (``WO`` is counted by :meth:`hear`, once per situation)."""
        if pids:
            self.po[pids] += sign
            if present:
                self.wp[np.ix_(present, pids)] += float(sign)

    def hear(self, raw: list[int]) -> list[int]:
        """Count one utterance's units (in spoken order, repeats kept): the phrase statistics and
        ``WO``. Returns the distinct units, in order."""
        if raw:
            self.phrases.observe(raw)
        present = list(dict.fromkeys(raw))
        if present:
            np.add.at(self.wo, present, 1)
        return present

    def auxiliary_mask(self, aux_factor: float) -> np.ndarray:
        """Algorithm 2 over every raw unit: heard more than ``aux_factor * max(PO)`` times, bool (n_units,)."""
        n = len(self.units)
        maxpo = self.po[:len(self.percepts)].max() if self.percepts else 0
        if maxpo == 0:  # nothing seen yet: no basis for calling a word auxiliary
            return np.zeros(n, dtype=bool)
        return self.wo[:n] > aux_factor * maxpo

    def ranks(self) -> RankCache:
        """Tie-break ranks (position in name order) of every unit and percept."""
        nw, npc = len(self.units), len(self.percepts)
        cache = self._rank_cache
        if cache is None or (cache.n_units, cache.n_percepts) != (nw, npc):
            wr = self._names_w.ranks()
            pr = self._names_p.ranks()
            by_w = np.empty(nw, dtype=np.int64)
            by_w[wr] = np.arange(nw)
            by_p = np.empty(npc, dtype=np.int64)
            by_p[pr] = np.arange(npc)
            cache = self._rank_cache = RankCache(nw, npc, wr, pr, by_w, by_p)
        return cache

    def unit_name(self, u: int) -> str:
        """Unit ``u``'s name, a phrase head spelled as its phrase ("lift up")."""
        phrases, _ = self.phrases.chains()
        chain = phrases.get(u)
        if chain is None:
            return self.units[u]
        return " ".join(self.units[m] for m in chain)

    def display_names(self, phrases: dict) -> list[str]:
        """Every unit's name with phrase heads spelled as their phrase."""
        names = list(self.units)
        for head, chain in phrases.items():
            names[head] = " ".join(self.units[m] for m in chain)
        return names


def _append(name: str, names: list[str], index: dict[str, int], order: NameOrder) -> int:
    """Give the new ``name`` the next index; returns it."""
    i = len(names)
    names.append(name)
    index[name] = i
    order.add(name)
    return i
