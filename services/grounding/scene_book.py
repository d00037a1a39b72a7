"""The scenes an instruction can be resolved against: each clustered situation's objects.

Pure bookkeeping for ``grounding/interpret?situation=ID|latest``: the latest per-object percepts
(contract v2's PerceptClusters ``objects``, and ``relabeled_objects`` for earlier situations) of the
most recent situations, each with the clustering revision they came from, so that a stale message
changes nothing, and which situation was clustered last (``latest``), overall and per namespace.
The book is written by one thread (the grounding worker) and read by query threads: a situation's
entry is replaced whole, never changed in place.

The grounding service keeps it across restarts: it logs every :meth:`SceneBook.record` that changed
the book (replayed in order, they give the same book) and snapshots :meth:`SceneBook.get_state`.
"""
from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence

#: Situations whose scenes are kept; the oldest is forgotten beyond (an instruction is resolved
#: against a scene in view, so a recent one).
MAX_SCENES = 10_000


class SceneBook:
    """Per situation: ``(revision, objects, action)``; ``latest(namespace)``.

    Parameters
    ----------
    max_scenes : int
    """

    def __init__(self, max_scenes: int = MAX_SCENES):
        self.max_scenes = int(max_scenes)
        self._scenes: OrderedDict[str, tuple[int, list[dict], str | None]] = OrderedDict()
        self._latest: dict[str | None, str] = {}

    def __contains__(self, situation: str) -> bool:
        return situation in self._scenes

    def __len__(self) -> int:
        return len(self._scenes)

    def record(self, situation: str, revision: int, objects: Sequence[dict] | None, action: str | None = None,
               namespace: str | None = None, newest: bool = True) -> bool:
        """Keep a situation's objects from clustering run ``revision``; a revision not newer than the
        one kept changes nothing. ``newest``: the situation is the one this run clustered (not a
        relabel), so it becomes ``latest``. Returns whether the entry changed."""
        if objects is None:
            return False
        kept = self._scenes.get(situation)
        if kept is not None and revision <= kept[0]:
            return False
        entry = (int(revision), [{"index": int(o["index"]), "percepts": list(o["percepts"])} for o in objects],
                 action if action is not None else (kept[2] if kept is not None else None))
        self._scenes[situation] = entry
        self._scenes.move_to_end(situation)
        if newest and kept is None:
            self._latest[None] = situation
            if namespace is not None:
                self._latest[namespace] = situation
        while len(self._scenes) > self.max_scenes:
            old, _ = self._scenes.popitem(last=False)
            for ns in [ns for ns, s in self._latest.items() if s == old]:
                del self._latest[ns]
        return True

    def get_state(self) -> dict:
        """The book as plain msgpack-able types: its entries oldest first and the latest per namespace."""
        return {"max_scenes": self.max_scenes,
                "scenes": [[sid, rev, objects, action] for sid, (rev, objects, action) in self._scenes.items()],
                "latest": [[ns, sid] for ns, sid in self._latest.items()]}

    @classmethod
    def from_state(cls, state: dict) -> SceneBook:
        """A book from :meth:`get_state`."""
        self = cls(state["max_scenes"])
        for sid, rev, objects, action in state["scenes"]:
            self._scenes[str(sid)] = (int(rev), [{"index": int(o["index"]), "percepts": list(o["percepts"])}
                                                 for o in objects], action)
        self._latest = {ns: str(sid) for ns, sid in state["latest"]}
        return self

    def latest(self, namespace: str | None = None) -> str | None:
        """The situation clustered last (in ``namespace``; None: any), or None."""
        return self._latest.get(namespace)

    def objects(self, situation: str) -> list[dict] | None:
        """The situation's objects ``[{"index", "percepts"}]``, or None when unknown."""
        entry = self._scenes.get(situation)
        return None if entry is None else entry[1]
