"""Joining a situation's utterance with its percept clusters, within a memory budget.

The two halves come from different publishers in any order. A half waits in :class:`HalfJoin`
until the other arrives, at most ``timeout`` seconds; the waiting halves are bounded both in
number and in bytes, so a flood of large unjoined halves (1 MB utterances, percept lists of a
million entries) costs at most ``max_bytes`` of memory: beyond either bound the oldest situation
is dropped, and the caller logs it. The clock is passed in, so the logic is testable without
sleeping.

The contract makes the first message of a situation the one that stands: a second utterance of a
situation still waiting is a repeat and is not taken, even when its text differs. Percept clusters
are different: a later clustering run (a higher ``revision``) replaces the percepts of a situation
still waiting, since it is the same situation seen with more data.
"""

from __future__ import annotations

import sys
from collections import OrderedDict
from dataclasses import dataclass

from common.messages import PerceptClusters, Utterance

#: Bytes a Python str costs beyond its characters, and a list slot (CPython 3.11, 64 bit).
_STR_OVERHEAD = sys.getsizeof("")
_SLOT = 8


def utterance_bytes(u: Utterance) -> int:
    """Memory an Utterance holds, approximately (its strings and the list of tokens)."""
    n = _STR_OVERHEAD + len(u.text.encode("utf-8", "surrogatepass"))
    if u.tokens is not None:
        n += sum(_STR_OVERHEAD + _SLOT + len(t) for t in u.tokens)
    return n + _STR_OVERHEAD + len(u.situation)


def clusters_bytes(c: PerceptClusters) -> int:
    """Memory the percept list of a PerceptClusters holds, approximately."""
    return sum(_STR_OVERHEAD + _SLOT + len(p) for p in c.percepts) + _STR_OVERHEAD + len(c.situation)


@dataclass
class Slot:
    """The halves of one situation received so far."""

    since: float
    utterance: Utterance | None = None
    clusters: PerceptClusters | None = None
    nbytes: int = 0

    @property
    def missing(self) -> str:
        return "percept clusters" if self.clusters is None else "utterance"


class HalfJoin:
    """Situations waiting for their other half, oldest first.

    Parameters
    ----------
    max_count : int
        Situations waiting at most.
    max_bytes : int
        Bytes the waiting halves hold at most (see :func:`utterance_bytes`).
    timeout : float
        Seconds a half waits for the other, counted from the first half.
    """

    def __init__(self, max_count: int = 1000, max_bytes: int = 16 * 1024 * 1024, timeout: float = 300.0):
        self.max_count, self.max_bytes, self.timeout = int(max_count), int(max_bytes), float(timeout)
        self.slots: OrderedDict[str, Slot] = OrderedDict()
        self.nbytes = 0

    def __contains__(self, situation: str) -> bool:
        return situation in self.slots

    def __len__(self) -> int:
        return len(self.slots)

    def get(self, situation: str) -> Slot | None:
        return self.slots.get(situation)

    def add_utterance(self, u: Utterance, now: float) -> tuple[Slot, bool]:
        """The situation's slot and whether ``u`` was taken (False: a repeat, the first one stands)."""
        slot = self._slot(u.situation, now)
        if slot.utterance is not None:
            return slot, False
        slot.utterance = u
        self._resize(slot, slot.nbytes + utterance_bytes(u))
        return slot, True

    def add_clusters(self, c: PerceptClusters, now: float) -> tuple[Slot, bool]:
        """The situation's slot and whether ``c`` was taken (False: an older or equal revision)."""
        slot = self._slot(c.situation, now)
        return slot, self.update_clusters(slot, c)

    def update_clusters(self, slot: Slot, c: PerceptClusters) -> bool:
        """Replace a waiting slot's percepts by a later clustering run's; False when ``c`` is older."""
        old = slot.clusters
        if old is not None and c.revision < old.revision:
            return False
        slot.clusters = c
        self._resize(slot, slot.nbytes - (clusters_bytes(old) if old is not None else 0) + clusters_bytes(c))
        return True

    def pop(self, situation: str) -> Slot:
        slot = self.slots.pop(situation)
        self.nbytes -= slot.nbytes
        return slot

    def over_budget(self) -> list[tuple[str, Slot]]:
        """Remove and return the oldest situations while the count or the bytes exceed the bounds.

        The newest situation is kept even when it alone exceeds ``max_bytes``: a single half
        is bounded by its message's size limit, and it may be joined in a moment.
        """
        out = []
        while len(self.slots) > 1 and (len(self.slots) > self.max_count or self.nbytes > self.max_bytes):
            situation = next(iter(self.slots))
            out.append((situation, self.pop(situation)))
        return out

    def expired(self, now: float) -> list[tuple[str, Slot]]:
        """Remove and return the situations whose first half waited ``timeout`` seconds."""
        out = []
        while self.slots:
            situation, slot = next(iter(self.slots.items()))
            if now - slot.since < self.timeout:
                break
            out.append((situation, self.pop(situation)))
        return out

    def _slot(self, situation: str, now: float) -> Slot:
        slot = self.slots.get(situation)
        if slot is None:
            slot = self.slots[situation] = Slot(since=now)
        return slot

    def _resize(self, slot: Slot, nbytes: int) -> None:
        self.nbytes += nbytes - slot.nbytes
        slot.nbytes = nbytes
