"""Joining a situation's object features and action feature before clustering.

Perception and the actions stage publish independently, in any order. A
situation is ready when both halves are in; if only one arrives, it is ready
``wait`` seconds after that first half, with what it has (an object without an
action, or an action the camera saw no object for). The clock is passed in,
so the logic is testable without sleeping.

The waiting situations are bounded in number and in the bytes of their
feature arrays; :meth:`JoinBuffer.over_budget` removes the oldest beyond
either bound, for the caller to log. The buffer also remembers which half the
last situations that went on alone lacked, so that the half arriving late is
recognised (:meth:`JoinBuffer.late`) and its drop logged rather than silent.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Pending:
    """The halves of one situation received so far."""

    since: float
    objects: list | None = None  # list of (shape, color) arrays; [] = the camera saw no object
    action: np.ndarray | None = None
    has_objects: bool = field(default=False)
    has_action: bool = field(default=False)
    nbytes: int = 0

    @property
    def complete(self) -> bool:
        return self.has_objects and self.has_action


class JoinBuffer:
    """Situations waiting for their other half.

    Parameters
    ----------
    wait : float
        Seconds a half waits for the other before the situation goes on alone.
    max_count : int
        Situations waiting at most.
    max_bytes : int
        Bytes of feature arrays the waiting situations hold at most.
    remember : int
        Situations that went on alone whose missing half is remembered (for :meth:`late`).
    """

    def __init__(self, wait: float = 5.0, max_count: int = 10_000, max_bytes: int = 64 * 1024 * 1024,
                 remember: int = 10_000):
        self.wait = float(wait)
        self.max_count, self.max_bytes, self.remember = int(max_count), int(max_bytes), int(remember)
        self.pending: dict[str, Pending] = {}
        self.nbytes = 0
        self._alone: OrderedDict[str, tuple[str, float]] = OrderedDict()

    def __contains__(self, situation: str) -> bool:
        return situation in self.pending

    def add_objects(self, situation: str, objects: list, now: float) -> bool:
        """Record the objects half; returns False when it was already there (a repeat)."""
        p = self.pending.setdefault(situation, Pending(since=now))
        if p.has_objects:
            return False
        # Copies: decoded arrays are views on their payload, which would stay alive whole.
        p.objects = [tuple(np.array(a) if isinstance(a, np.ndarray) else a for a in o) for o in objects]
        p.has_objects = True
        self._grow(p, sum(sum(np.asarray(a).nbytes for a in o) for o in p.objects))
        return True

    def add_action(self, situation: str, vector: np.ndarray, now: float) -> bool:
        """Record the action half; returns False when it was already there (a repeat)."""
        p = self.pending.setdefault(situation, Pending(since=now))
        if p.has_action:
            return False
        p.action, p.has_action = np.array(vector), True
        self._grow(p, p.action.nbytes)
        return True

    def _grow(self, p: Pending, nbytes: int) -> None:
        p.nbytes += nbytes
        self.nbytes += nbytes

    def over_budget(self) -> list[tuple[str, Pending]]:
        """Remove and return the oldest situations while the count or the bytes exceed the bounds
        (the newest is kept: one message is bounded by its own size limit)."""
        out = []
        while len(self.pending) > 1 and (len(self.pending) > self.max_count or self.nbytes > self.max_bytes):
            s = next(iter(self.pending))
            out.append((s, self._remove(s)))
        return out

    def late(self, situation: str, kind: str) -> float | None:
        """When ``situation`` went on alone without its ``kind`` half ("objects" or "action"), the
        time it did; None when it did not (or is too old to be remembered)."""
        missing, when = self._alone.get(situation, (None, 0.0))
        return when if missing == kind else None

    def _remove(self, situation: str) -> Pending:
        p = self.pending.pop(situation)
        self.nbytes -= p.nbytes
        return p

    def ready(self, now: float, expire: bool = True) -> list[tuple[str, Pending]]:
        """Remove and return the situations that are complete or (``expire``) have waited long enough.

        Returns
        -------
        list of (situation, Pending)
            In the order their first half arrived.
        """
        out = [(s, p) for s, p in self.pending.items() if p.complete or (expire and now - p.since >= self.wait)]
        for s, p in out:
            self._remove(s)
            if not p.complete:
                self._alone[s] = ("action" if p.has_objects else "objects", now)
                while len(self._alone) > self.remember:
                    self._alone.popitem(last=False)
        return out

    def next_deadline(self) -> float | None:
        """When the oldest incomplete situation times out (None when nothing waits)."""
        if not self.pending:
            return None
        return min(p.since for p in self.pending.values()) + self.wait
