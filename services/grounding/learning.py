"""What the grounding service does with each message, without Zenoh: join, learn, relabel, take feedback.

:class:`ServiceLearning` owns the learner (a :class:`~services.grounding.referential.SceneLearner`
around a :class:`~services.grounding.engine.CrossSituationalLearner`, or a
:class:`~services.grounding.pooled.PooledLearner` for several robots), the half-joined situations
(:class:`~services.grounding.join.HalfJoin`), each situation's clustering revision, the scene book
and the situation log (:class:`~services.grounding.store.GroundingStore`). It is called from one
thread (the node's worker) with decoded, validated messages; after every change of the learner it
makes new query :class:`~services.grounding.answers.Answers` (one reference swap for the readers)
and calls ``publish(situation)``, the node's ``grounding/updates``.

A situation whose PerceptClusters lists several ``objects`` is learned from the object its words
best explain (:class:`~services.grounding.referential.SceneLearner`, which also re-reads earlier
scenes as the words get grounded); its log record keeps the objects, so that a restart replays the
same choices. The scene book (``grounding/interpret?situation=``) is logged and snapshotted too.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from common import namespaces as fleet
from common.messages import Feedback, PerceptClusters, Utterance
from services.grounding.answers import Answers
from services.grounding.engine import CrossSituationalLearner
from services.grounding.join import HalfJoin, Slot
from services.grounding.pooled import PooledLearner
from services.grounding.referential import SceneLearner
from services.grounding.scene_book import SceneBook
from services.grounding.situation_log import apply_record, feedback_record, scene_fields
from services.grounding.store import GroundingStore

#: How far ahead of the highest revision seen a PerceptClusters' revision may be. Clustering counts
#: one revision per situation it clusters, so a genuine jump is the number of situations clustered
#: while grounding was away; a forged ``revision: 10**9`` would make every genuine relabel of its
#: situation after it look stale.
MAX_REVISION_JUMP = 100_000


class ServiceLearning:
    """The grounding service's state and what each message does to it (module doc).

    Parameters
    ----------
    store : GroundingStore
        Recovered from at construction; every change is appended to it.
    log : logging.Logger
    publish : callable situation -> None
        Called after a change that ``grounding/updates`` announces.
    mode : str
        The learner's mode (``refined`` or ``paper``).
    pooled : bool
        Several robots: situations are ``<namespace>:<situation>`` and the learner a :class:`PooledLearner`.
    max_pending, max_pending_bytes, pending_timeout
        The half-join's bounds (:class:`~services.grounding.join.HalfJoin`).
    """

    def __init__(self, store: GroundingStore, log: logging.Logger, publish: Callable[[str], None],
                 mode: str = "refined", pooled: bool = False, max_pending: int = 1000,
                 pending_timeout: float = 300.0, max_pending_bytes: int = 16 * 1024 * 1024):
        self.store, self.log, self.publish, self.pooled = store, log, publish, pooled
        self.join = HalfJoin(max_pending, max_pending_bytes, pending_timeout)
        # situation -> revision of the clustering run its applied percepts came from. Older
        # messages (a publisher cache replaying history after a restart) are then ignored, so the
        # subscriptions can take history and a restart misses no relabel.
        self.revisions: dict[str, int] = {}
        # Each clustered situation's objects, for grounding/interpret?situation= and what a
        # Feedback's `object` refers to.
        self.scenes = SceneBook()

        learner_class = PooledLearner if pooled else CrossSituationalLearner

        def from_snapshot(snap: dict | None) -> SceneLearner:
            if not snap:
                self.revisions, self.scenes = {}, SceneBook()
                return SceneLearner(learner_class(mode=mode))
            self.revisions = {str(k): int(v) for k, v in snap["revisions"].items()}
            # a snapshot without them (an older state directory): an empty book, a fresh wrapper
            self.scenes = SceneBook.from_state(snap["scene_book"]) if "scene_book" in snap else SceneBook()
            return SceneLearner.from_state(snap.get("referents"), learner_class.from_state(snap["learner"]))

        # The referent resolver: a multi-object situation learns and relabels through it, and
        # feedback goes through it; the learner itself (self.learner) answers everything else.
        self.referential = store.recover(
            from_snapshot, lambda learner, rec: apply_record(learner, rec, self.revisions, self.scenes))
        self.learner = self.referential.learner
        self.lock = threading.Lock()
        self.max_revision = max(self.revisions.values(), default=-1)
        # lexicon -> its current Answers: None the pooled (or only) learner, a namespace its own
        self.answers: dict[str | None, Answers] = {}
        self.empty = Answers(CrossSituationalLearner(mode=mode).view())  # a robot with nothing learned yet
        self._refresh_answers()

    # -- messages ---------------------------------------------------------------------------------

    def take(self, msg: Utterance | PerceptClusters | Feedback) -> None:
        """Apply one message (then expire the half-joined situations that waited too long)."""
        try:
            if isinstance(msg, Utterance):
                self._take_utterance(msg)
            elif isinstance(msg, Feedback):
                self._take_feedback(msg)
            else:
                self._take_clusters(msg)
        except Exception:  # one bad situation must not stop learning
            self.log.exception("failed to process %r", msg.situation)
        self.expire()

    def _known(self, situation: str) -> bool:
        return situation in self.learner

    def _bound_pending(self) -> None:
        for situation, slot in self.join.over_budget():
            self.log.warning("too many half-joined situations (> %d or > %d bytes); dropped %s, which waited "
                             "for its %s", self.join.max_count, self.join.max_bytes, situation, slot.missing)

    def _take_utterance(self, u: Utterance) -> None:
        if self._known(u.situation):
            self.log.debug("repeat utterance for %s ignored", u.situation)
            return
        slot, taken = self.join.add_utterance(u, time.monotonic())
        if not taken:
            if slot.utterance.text != u.text or slot.utterance.tokens != u.tokens:
                self.log.warning("situation %s: a second, different utterance %r before the join ignored; "
                                 "the first one, %r, stands", u.situation, u.text, slot.utterance.text)
            return
        self._try_join(u.situation, slot)
        self._bound_pending()

    def _take_feedback(self, f: Feedback) -> None:
        """Tutor feedback on a learned situation, logged like a situation so that a restart keeps it.
        An ``object`` of a scene counts whichever object the scene was learned from
        (:meth:`SceneLearner.feedback`)."""
        percepts = self._feedback_percepts(f)
        if percepts is None:
            return
        with self.lock:
            applied = self.referential.feedback(f.situation, f.word, percepts, f.correct, object=f.object)
        if not applied:
            self.log.warning("feedback on %s dropped: %r was not heard there with %s", f.situation, f.word, percepts)
            return
        self.store.append(feedback_record(f.situation, f.word, percepts, f.correct,
                                          self.revisions.get(f.situation, 0), f.object))
        self._after_change()
        self.publish(f.situation)
        self.log.info("feedback on %s: %r %s %s", f.situation, f.word, "is" if f.correct else "is not", percepts)

    def _feedback_percepts(self, f: Feedback) -> list[str] | None:
        """The percepts a Feedback names: its ``percept``, or its object's percepts (a situation of
        one object: the situation's shape and colour percepts). None, logged, when unknown."""
        with self.lock:
            percepts = self.learner.percepts_of(f.situation) if f.situation in self.learner else None
        if percepts is None:
            self.log.warning("feedback on unknown situation %s dropped", f.situation)
            return None
        if f.percept is not None:
            return [f.percept]
        objects = self.scenes.objects(f.situation)
        if objects is not None:
            named = next((o["percepts"] for o in objects if o["index"] == f.object), None)
            if named is None:
                self.log.warning("feedback on %s dropped: no object %d (objects %s)", f.situation, f.object,
                                 [o["index"] for o in objects])
                return None
            return list(named)
        if f.object != 0:
            self.log.warning("feedback on %s dropped: object %d, and the situation's objects are not known "
                             "(one object assumed)", f.situation, f.object)
            return None
        return [p for p in percepts if p.partition(":")[0] in ("shape", "color")]

    def _trusted_revision(self, c: PerceptClusters) -> bool:
        """False (logged) for a revision implausibly far ahead of the highest one seen."""
        if self.max_revision >= 0 and c.revision > self.max_revision + MAX_REVISION_JUMP:
            self.log.error("PerceptClusters of %s refused: revision %d is more than %d ahead of the last seen (%d); "
                           "only the clustering service publishes percepts/clusters", c.situation, c.revision,
                           MAX_REVISION_JUMP, self.max_revision)
            return False
        self.max_revision = max(self.max_revision, c.revision)
        return True

    def _take_clusters(self, c: PerceptClusters) -> None:
        if not self._trusted_revision(c):
            return
        self._record_scenes(c)
        for situation, percepts in c.relabeled.items():
            pending = self.join.get(situation)
            objects = c.relabeled_objects.get(situation)
            if self._known(situation):
                self._relabel(situation, percepts, c.revision, objects)
            elif pending is not None and pending.clusters is not None:
                action = next((p for p in percepts if p.startswith("action:")), None)
                self.join.update_clusters(pending, PerceptClusters(situation, c.revision, list(percepts),
                                                                   objects=objects, action=action))
            else:
                self.log.warning("relabel of unknown situation %s skipped", situation)
        if self._known(c.situation):
            self._relabel(c.situation, c.percepts, c.revision, c.objects)
        else:
            slot, _ = self.join.add_clusters(c, time.monotonic())
            self._try_join(c.situation, slot)
            self._bound_pending()
        if c.relabeled:
            self.publish(c.situation)

    def _record_scenes(self, c: PerceptClusters) -> None:
        """Keep the message's scenes in the book, and log what changed it (replayed on restart)."""
        ns = fleet.split(c.situation)[0] if self.pooled else None
        entries = []
        for situation, objects in c.relabeled_objects.items():
            action = next((p for p in c.relabeled.get(situation, []) if p.startswith("action:")), None)
            entries.append([situation, c.revision, objects, action, None, False])
        entries.append([c.situation, c.revision, c.objects, c.action, ns, True])
        changed = [e for e in entries if self.scenes.record(e[0], e[1], e[2], e[3], namespace=e[4], newest=e[5])]
        if changed:
            self.store.append({"op": "scenes", "entries": changed})

    def _try_join(self, situation: str, slot: Slot) -> None:
        if slot.utterance is None or slot.clusters is None or situation not in self.join:
            return
        self.join.pop(situation)
        u, c = slot.utterance, slot.clusters
        scene = scene_fields(c.objects, c.action)
        with self.lock:
            learned = self.referential.partial_fit(situation, c.percepts, text=u.text, tokens=u.tokens, **scene)
        if not learned:
            return
        self.store.append({"op": "learn", "situation": situation, "text": u.text, "tokens": u.tokens,
                           "percepts": list(c.percepts), "revision": c.revision, **scene})
        self.revisions[situation] = c.revision
        self._after_change()
        self.publish(situation)
        self.log.info("learned %s (%d situations)", situation, self.learner.n_situations)

    def _relabel(self, situation: str, percepts: list[str], revision: int, objects: list[dict] | None = None) -> None:
        if revision <= self.revisions.get(situation, -1):
            return  # stale: this situation already has percepts from a later clustering run
        scene = scene_fields(objects, None)
        scene.pop("action", None)
        with self.lock:
            changed = self.referential.relabel(situation, percepts, **scene)
        self.revisions[situation] = revision
        self.store.append({"op": "relabel", "situation": situation, "percepts": list(percepts), "revision": revision,
                           **scene})
        if changed:
            self._after_change()

    def _after_change(self) -> None:
        with self.lock:
            self._refresh_answers()
            if self.store.snapshot_due():
                self.store.write_snapshot(self.snapshot())

    def _refresh_answers(self) -> None:
        """New answers for the lexicons that changed (each a single reference swap for the readers)."""
        if not self.pooled:
            self.answers[None] = Answers(self.learner.view())
            return
        self.answers[None] = Answers(self.learner.pooled.view())
        for ns in self.learner.take_changed():
            self.answers[ns] = Answers(self.learner.own[ns].view())

    def expire(self) -> None:
        """Drop, with a warning, the half-joined situations that waited longer than the timeout."""
        for situation, slot in self.join.expired(time.monotonic()):
            self.log.warning("situation %s expired after %.0f s without its %s", situation, self.join.timeout,
                             slot.missing)

    # -- state ------------------------------------------------------------------------------------

    def snapshot(self) -> dict:
        """Everything a restart needs, as plain msgpack-able types."""
        return {"learner": self.learner.get_state(), "revisions": dict(self.revisions),
                "referents": self.referential.get_state(), "scene_book": self.scenes.get_state()}

    def close(self) -> None:
        """Snapshot and close the store."""
        with self.lock:
            self.store.write_snapshot(self.snapshot())
        self.store.close()
