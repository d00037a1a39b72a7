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

:func:`ground_rare` is that function, read from scratch; :class:`RareWords` gives the same result,
bit for bit, at every grounding while reading again only what can have changed. The share a rare
word gets of a percept of one of its situations is ``q0 / (base(p) + others(p))``: ``base`` is
``q0`` plus the null word's pull, which every situation learned moves, so it is recomputed for
every pair each time, in one vectorized pass; ``others``, the pull of the situation's other words,
moves only with their evidence, their auxiliary status, the phrases, the number of percepts or the
situation's percepts, and is kept per word and situation until one of those changes.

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


class RareWords:
    """:func:`ground_rare` kept up to date between groundings (module docstring).

    The pull of a situation's other words (:meth:`RefinedStrategy.others_pull`) is kept per rare
    word and situation; it is read again for a word heard or relabeled since (``heard``), for the
    words whose situations hold a word whose evidence moved (the strategy's ``moved``) or whose
    auxiliary status flipped, and for every word when the phrases or the number of percepts
    changed.

    Attributes
    ----------
    heard : set of int
        Units heard, or whose situations were relabeled, since the last grounding.
    """

    def __init__(self):
        # rare unit -> (the percepts of its situations, int (k,), one after the other; the others'
        # pull on each, float (k,), 0 where a situation has no other word; its hearings)
        self._entries: dict[int, tuple[np.ndarray, np.ndarray, int]] = {}
        self._reads: dict[int, set[int]] = {}  # rare unit -> the other heads its entries read
        self._readers: dict[int, set[int]] = {}  # head -> the rare units that read it
        self._phrase_heads: dict | None = None  # the head_of the entries were read with
        self._n_percepts = -1
        self._aux = np.zeros(0, dtype=bool)
        self.heard: set[int] = set()

    def ground(self, rare: Sequence[int], heard_in: Mapping[int, Sequence], strategy, n_percepts: int,
               w2p: np.ndarray) -> tuple[np.ndarray, dict[int, float]]:
        """:func:`ground_rare` with ``shares = strategy.fresh_shares``, from the kept pulls.

        Parameters
        ----------
        rare, heard_in, n_percepts, w2p
            As :func:`ground_rare`.
        strategy : RefinedStrategy
            Read through ``fresh_context``, ``others_pull``, ``fresh_base`` and ``moved`` (emptied).

        Returns
        -------
        w2p, confidence
            As :func:`ground_rare`.
        """
        context = strategy.fresh_context()
        head_of, aux, q0 = context
        moved = set(strategy.moved)
        strategy.moved.clear()
        stale = set(self.heard)
        self.heard.clear()
        phrases_same = self._phrase_heads is head_of or self._phrase_heads == head_of
        if not phrases_same or n_percepts != self._n_percepts:
            self._entries.clear()
            self._reads.clear()
            self._readers.clear()
        else:
            n = min(len(self._aux), len(aux))
            moved.update(np.flatnonzero(self._aux[:n] != aux[:n]).tolist())
        self._phrase_heads, self._n_percepts, self._aux = head_of, n_percepts, aux
        rare = [int(u) for u in rare]
        keep = set(rare)
        for u in [u for u in self._entries if u not in keep]:
            self._forget(u)
        for h in moved:
            stale.update(self._readers.get(h, ()))
        for u in rare:
            if u in stale or u not in self._entries:
                self._read(u, heard_in.get(u, ()), strategy, context)
        return self._assemble(rare, strategy, q0, n_percepts, w2p)

    def _forget(self, u: int) -> None:
        self._entries.pop(u, None)
        for h in self._reads.pop(u, ()):
            readers = self._readers.get(h)
            if readers is not None:
                readers.discard(u)
                if not readers:
                    del self._readers[h]

    def _read(self, u: int, records: Sequence, strategy, context) -> None:
        self._forget(u)
        ps, pulls, reads = [], [], set()
        for record in records:
            p, others, heads = strategy.others_pull(u, record, context)
            ps.append(p)
            # no other word: base + 0.0 is base exactly, as ground_rare computes it
            pulls.append(np.zeros(len(p)) if others is None else others)
            reads.update(heads)
        self._entries[u] = (np.concatenate(ps) if ps else np.zeros(0, dtype=np.int64),
                            np.concatenate(pulls) if pulls else np.zeros(0), len(records))
        self._reads[u] = reads
        for h in reads:
            self._readers.setdefault(h, set()).add(u)

    def _assemble(self, rare: list[int], strategy, q0: float, n_percepts: int, w2p: np.ndarray) -> tuple[np.ndarray, dict[int, float]]:
        """The shares from the kept pulls and the null word of now, summed per word and percept in
        the order :func:`ground_rare` sums them, and its choice."""
        out = np.asarray(w2p).copy()
        confidence: dict[int, float] = {}
        if not rare:
            return out, confidence
        out[rare] = -1
        entries = [self._entries[u] for u in rare]
        sizes = np.fromiter((len(e[0]) for e in entries), dtype=np.int64, count=len(entries))
        if not sizes.any():
            return out, confidence
        hearings = np.fromiter((e[2] for e in entries), dtype=np.int64, count=len(entries))
        slot = np.repeat(np.arange(len(rare)), sizes)
        p = np.concatenate([e[0] for e in entries])
        shares = q0 / (strategy.fresh_base(p) + np.concatenate([e[1] for e in entries]))
        keys, at = np.unique(slot * n_percepts + p, return_inverse=True)
        total = np.zeros(len(keys))
        np.add.at(total, at.ravel(), shares)  # in flat order: situations summed as ground_rare does
        group = keys // n_percepts
        starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
        top = np.maximum.reduceat(total, starts)
        runs = np.diff(np.r_[starts, len(keys)])
        is_top = total == np.repeat(top, runs)
        level = np.add.reduceat(is_top.astype(np.int64), starts) > 1
        chosen = (top > 0) & ~level
        first = np.flatnonzero(is_top & np.repeat(chosen, runs))  # the one top pair of each chosen word
        conf = top[chosen] / hearings[group[starts[chosen]]]
        for g, key, f in zip(group[first].tolist(), keys[first].tolist(), conf.tolist()):
            u = rare[g]
            out[u] = key % n_percepts
            confidence[u] = f
        return out, confidence


def impose_rare(w2p: np.ndarray, p2w: np.ndarray, confidence: dict[int, float], rejected: set,
                unit_rank: np.ndarray) -> None:
    """After :meth:`RareWords.ground`, in place: a one-shot grounding the tutor rejected is
    undone, and a percept no frequent word names (``p2w``, (n_percepts,)) is named by its one-shot
    word (the most confident, then the first in name order, ``unit_rank``)."""
    for u, p in rejected:
        if w2p[u] == p:
            w2p[u] = -1
            confidence.pop(u, None)
    for u in sorted(confidence, key=lambda u: (-confidence[u], unit_rank[u])):
        p = w2p[u]
        if p2w[p] < 0:
            p2w[p] = u
