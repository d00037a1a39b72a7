"""Permanent phrases: units of the raw word stream that always occur together.

Rule (documented in docs/grounding.md): two units ``a`` and ``b`` form a link ``a -> b`` when every
occurrence of ``a`` is immediately followed by ``b`` and every occurrence of ``b`` immediately follows
``a`` -- ``count(a b) == count(a) == count(b)`` -- and they have been heard at least
``min_count`` times. A permanent phrase is a maximal chain of links (``lift -> up`` gives
"lift up"; ``coca -> cola`` gives "coca cola"). Because every member of a phrase occurs exactly
where the others do, all members have identical occurrence and co-occurrence counts, so the learner
keeps counting raw units and merely reads the phrase's counts from its first member: a phrase that
stops holding (``up`` once heard alone) dissolves without any recount.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence


class PhraseLearner:
    """Incremental statistics of adjacent units and the phrases they imply.

    Parameters
    ----------
    min_count : int, default 2
        A link needs both units heard at least this many times.

    Notes
    -----
    Units are integer indices given by the caller; :meth:`observe` must see every occurrence.
    """

    def __init__(self, min_count: int = 2):
        self.min_count = int(min_count)
        self.occ: dict[int, int] = defaultdict(int)
        self.next: dict[int, dict[int, int]] = defaultdict(dict)
        self.prev: dict[int, dict[int, int]] = defaultdict(dict)
        self.succ: dict[int, int] = {}  # current links a -> b
        self.pred: dict[int, int] = {}
        self._version = 0
        self._chains_cache: tuple[int, dict[int, tuple[int, ...]], dict[int, int]] | None = None

    def observe(self, units: Sequence[int]) -> None:
        """Count one utterance's units (in spoken order) and update the links they touch."""
        touched = set(units)
        for u in units:
            self.occ[u] += 1
        for a, b in zip(units[:-1], units[1:]):
            self.next[a][b] = self.next[a].get(b, 0) + 1
            self.prev[b][a] = self.prev[b].get(a, 0) + 1
        for u in touched:
            self._check(u)
            # a link a -> u needs u to have a single predecessor; an existing link may break
            linked = self.pred.get(u)
            if linked is not None:
                self._check(linked)
            prev = self.prev.get(u)
            if prev and len(prev) == 1:
                self._check(next(iter(prev)))

    def _check(self, a: int) -> None:
        nxt = self.next.get(a)
        link = None
        if nxt and len(nxt) == 1:
            (b, c), = nxt.items()
            if (b != a and c == self.occ[a] == self.occ[b] and c >= self.min_count
                    and len(self.prev.get(b, ())) == 1):
                link = b
        old = self.succ.get(a)
        if old == link:
            return
        if old is not None:
            del self.succ[a]
            self.pred.pop(old, None)
        if link is not None:
            self.succ[a] = link
            self.pred[link] = a
        self._version += 1

    def chains(self) -> tuple[dict[int, tuple[int, ...]], dict[int, int]]:
        """The current phrases.

        Returns
        -------
        phrases : dict
            head unit -> tuple of the phrase's units in order (length >= 2).
        head_of : dict
            every non-head member unit -> its phrase's head.
        """
        if self._chains_cache is not None and self._chains_cache[0] == self._version:
            return self._chains_cache[1], self._chains_cache[2]
        phrases: dict[int, tuple[int, ...]] = {}
        head_of: dict[int, int] = {}
        for a in self.succ:
            if a in self.pred:
                continue  # not a head
            chain = [a]
            seen = {a}
            while chain[-1] in self.succ and self.succ[chain[-1]] not in seen:
                chain.append(self.succ[chain[-1]])
                seen.add(chain[-1])
            phrases[a] = tuple(chain)
            for m in chain[1:]:
                head_of[m] = a
        self._chains_cache = (self._version, phrases, head_of)
        return phrases, head_of

    def collapse(self, units: Sequence[int]) -> list[int]:
        """Replace every complete phrase occurrence in ``units`` by its head unit."""
        return collapse(units, self.chains()[0])

    def get_state(self) -> dict:
        return {"min_count": self.min_count,
                "next": [[a, b, c] for a, d in self.next.items() for b, c in d.items()],
                "occ": [[u, c] for u, c in self.occ.items()]}

    @classmethod
    def from_state(cls, state: dict) -> "PhraseLearner":
        self = cls(state["min_count"])
        for u, c in state["occ"]:
            self.occ[int(u)] = int(c)
        for a, b, c in state["next"]:
            self.next[int(a)][int(b)] = int(c)
            self.prev[int(b)][int(a)] = int(c)
        for a in list(self.next):
            self._check(a)
        return self


def collapse(units: Sequence[int], phrases: dict[int, tuple[int, ...]]) -> list[int]:
    """Replace every complete occurrence of a phrase (head -> its units, :meth:`PhraseLearner.chains`)
    in ``units`` by its head unit."""
    out: list[int] = []
    i = 0
    n = len(units)
    while i < n:
        u = units[i]
        chain = phrases.get(u)
        out.append(u)
        i += len(chain) if chain is not None and tuple(units[i:i + len(chain)]) == chain else 1
    return out
