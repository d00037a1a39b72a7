"""The grounding service: joins utterances with percept clusters, learns, persists, answers queries.

Zenoh callbacks only decode and enqueue; one worker thread owns the learner, so updates are applied
in arrival order and a slow disk never stalls Zenoh's receive threads. Queries answer from the
learner's immutable view made after the last change (:mod:`services.grounding.answers`), never
from the learner itself, so they take no lock and an answer already encoded is sent again as is.

With ``--namespaces`` one node serves several robots (:mod:`common.namespaces`): situations are
named ``<namespace>:<situation>`` inside, the pooled lexicon answers at the bare keys
(``grounding/mappings``, ``grounding/interpret``, ``grounding/updates``) and each robot's own at
its namespace's keys (:mod:`services.grounding.pooled`).

A situation whose PerceptClusters lists several ``objects`` is learned from the object its words
best explain (:class:`services.grounding.referential.SceneLearner`, which also re-reads earlier
scenes as the words get grounded); its log record keeps the objects, so that a restart replays the
same choices. The scene book (``grounding/interpret?situation=``) is logged and snapshotted too.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import replace
from urllib.parse import unquote

import zenoh

from common import namespaces as fleet
from common.delivery import declare_subscriber
from common.keys import Keys
from common.messages import Feedback, PerceptClusters, Utterance, decode
from common.runtime import Worker
from common.wire import JSON, MSGPACK, ContractError, dumps_json, packb, unpackb
from services.grounding.answers import Answers
from services.grounding.engine import CrossSituationalLearner
from services.grounding.join import HalfJoin, Slot
from services.grounding.pooled import PooledLearner
from services.grounding.referential import SceneLearner
from services.grounding.referents import resolve
from services.grounding.scene_book import SceneBook
from services.grounding.store import GroundingStore

#: Characters of an instruction ``interpret`` grounds at most; a spoken instruction is a sentence,
#: and the learner's lock is held while it is grounded.
MAX_INTERPRET_CHARS = 10_000
#: How far ahead of the highest revision seen a PerceptClusters' revision may be. Clustering counts
#: one revision per situation it clusters, so a genuine jump is the number of situations clustered
#: while grounding was away; a forged ``revision: 10**9`` would make every genuine relabel of its
#: situation after it look stale.
MAX_REVISION_JUMP = 100_000


def scene_fields(objects: list[dict] | None, action: str | None) -> dict:
    """What a log record keeps of a situation's objects: only a scene of several objects has any
    (one object is learned from the flat percepts, and its records stay as they were)."""
    if objects is None or len(objects) < 2:
        return {}
    return {"objects": [{"index": int(o["index"]), "percepts": list(o["percepts"])} for o in objects],
            "action": action}


def apply_record(learner: SceneLearner | CrossSituationalLearner, record: dict, revisions: dict[str, int],
                 scenes: SceneBook | None = None) -> None:
    """Replay one log record into the learner, the per-situation revisions and the scene book (on
    recovery). A plain learner replays a log of one-object situations only."""
    if record["op"] == "scenes":
        if scenes is not None:
            for situation, revision, objects, action, namespace, newest in record["entries"]:
                scenes.record(situation, revision, objects, action, namespace=namespace, newest=newest)
        return
    revisions[record["situation"]] = int(record.get("revision", 0))
    scene = {k: record[k] for k in ("objects", "action") if k in record}
    if record["op"] == "learn":
        learner.partial_fit(record["situation"], record["percepts"], text=record.get("text"),
                            tokens=record.get("tokens"), **scene)
    elif record["op"] == "relabel":
        scene.pop("action", None)  # a relabel's action is among its percepts
        learner.relabel(record["situation"], record["percepts"], **scene)
    elif record["op"] == "feedback":
        learner.feedback(record["situation"], record["word"], record["percepts"], record["correct"])
    else:
        raise ValueError(f"unknown log record {record['op']!r}")


class QueryError(Exception):
    """A query that cannot be answered; its message goes back in ``reply_err``."""


_BAD_ESCAPE = re.compile(r"%(?![0-9A-Fa-f]{2})")


def parse_parameters(query_params: str) -> dict[str, str]:
    """``a=1;b=x%20y`` -> ``{"a": "1", "b": "x y"}`` (values percent-decoded), strictly.

    Raises
    ------
    QueryError
        A parameter given twice, a ``&`` (Zenoh separates parameters with ``;``, so ``&`` would end
        up inside a value), a malformed percent escape or one that is not UTF-8.
    """
    out: dict[str, str] = {}
    for part in filter(None, query_params.split(";")):
        if "&" in part:
            raise QueryError(f"{part!r}: separate parameters with ';', not '&' (a literal '&' is %26)")
        if _BAD_ESCAPE.search(part):
            raise QueryError(f"{part!r}: '%' must start a two-digit hex escape such as %20")
        k, _, v = part.partition("=")
        try:
            k, v = unquote(k, errors="strict"), unquote(v, errors="strict")
        except UnicodeDecodeError:
            raise QueryError(f"{part!r}: percent escapes are not UTF-8") from None
        if k in out:
            raise QueryError(f"parameter {k!r} given more than once")
        out[k] = v
    return out


def narrow_mappings(m: dict, params: dict[str, str]) -> dict:
    """The Mappings answer for a ``grounding/mappings`` query's parameters."""
    unknown = set(params) - {"word", "percept", "format"}
    if unknown:
        raise QueryError(f"unknown parameter(s) {sorted(unknown)}; use word=, percept= or format=json")
    if "word" in params and "percept" in params:
        raise QueryError("give word= or percept=, not both")
    if "word" in params:
        w = params["word"]
        return {**m, "words": {w: m["words"][w]} if w in m["words"] else {}, "percepts": {}}
    if "percept" in params:
        p = params["percept"]
        return {**m, "words": {}, "percepts": {p: m["percepts"][p]} if p in m["percepts"] else {}}
    return m


class GroundingNode:
    """Wires a :class:`CrossSituationalLearner` and a :class:`GroundingStore` to Zenoh.

    Parameters
    ----------
    max_pending : int
        Situations waiting for their other half; the oldest is dropped, with a warning, beyond it.
    max_pending_bytes : int
        Bytes the waiting halves may hold; the oldest situation is dropped, with a warning, beyond.
    pending_timeout : float
        Seconds a half-joined situation waits before it is dropped with a warning.
    namespaces : common.namespaces.Namespaces, optional
        Serve these robots' namespaces with a :class:`PooledLearner` (``keys`` is then unused).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, store: GroundingStore, log: logging.Logger,
                 mode: str = "refined", max_pending: int = 1000, pending_timeout: float = 300.0,
                 max_pending_bytes: int = 16 * 1024 * 1024, namespaces: fleet.Namespaces | None = None):
        self.session, self.keys, self.store, self.log = session, keys, store, log
        self.namespaces = namespaces
        self.join = HalfJoin(max_pending, max_pending_bytes, pending_timeout)
        # situation -> revision of the clustering run its applied percepts came from. Older
        # messages (a publisher cache replaying history after a restart) are then ignored, so the
        # subscriptions can take history and a restart misses no relabel.
        self.revisions: dict[str, int] = {}
        # Each clustered situation's objects, for grounding/interpret?situation= and what a
        # Feedback's `object` refers to.
        self.scenes = SceneBook()

        learner_class = CrossSituationalLearner if namespaces is None else PooledLearner

        def from_snapshot(snap: dict | None) -> SceneLearner:
            if not snap:
                self.revisions, self.scenes = {}, SceneBook()
                return SceneLearner(learner_class(mode=mode))
            self.revisions = {str(k): int(v) for k, v in snap["revisions"].items()}
            # a snapshot without them (an older state directory): an empty book, a fresh wrapper
            self.scenes = SceneBook.from_state(snap["scene_book"]) if "scene_book" in snap else SceneBook()
            return SceneLearner.from_state(snap.get("referents"), learner_class.from_state(snap["learner"]))

        # The referent resolver: a multi-object situation learns and relabels through it; the
        # learner itself (self.learner) answers everything else.
        self.referential = store.recover(
            from_snapshot, lambda learner, rec: apply_record(learner, rec, self.revisions, self.scenes))
        self.learner = self.referential.learner
        self.lock = threading.Lock()
        self.max_revision = max(self.revisions.values(), default=-1)
        # lexicon -> its current Answers: None the pooled (or only) learner, a namespace its own
        self.answers: dict[str | None, Answers] = {}
        self._empty = Answers(CrossSituationalLearner(mode=mode).view())  # a robot with nothing learned yet
        self._refresh_answers()
        # Half-joined situations expire on the worker too: after every message, and each second
        # when none comes.
        self.worker = Worker("grounding-worker", self._work, log, maxsize=100_000, timeout=1.0,
                             on_idle=self._expire)
        self.updates = session.declare_publisher(keys.updates, encoding=zenoh.Encoding(MSGPACK))
        self.entities = [
            *(declare_subscriber(session, key, self._on_sample(Utterance)) for key in self._keys("robot/utterance")),
            *(declare_subscriber(session, key, self._on_sample(PerceptClusters))
              for key in self._keys("percepts/clusters")),
            *(declare_subscriber(session, key, self._on_sample(Feedback)) for key in self._keys("robot/feedback")),
            session.declare_queryable(keys.mappings, self._on_mappings),
            session.declare_queryable(keys.interpret, self._on_interpret),
        ]
        if namespaces is not None:
            self.own_updates = fleet.PerNamespace(lambda ns: session.declare_publisher(
                Keys(ns).updates, encoding=zenoh.Encoding(MSGPACK)))
            self.entities += [session.declare_queryable(key, self._on_mappings)
                              for key in namespaces.keys("grounding/mappings")]
            self.entities += [session.declare_queryable(key, self._on_interpret)
                              for key in namespaces.keys("grounding/interpret")]
            self.entities += namespaces.declare_tokens(session, "grounding")
        log.info("learner holds %d situations (mode %s)", self.learner.n_situations, mode)

    # -- inbound ---------------------------------------------------------------------------------

    def _keys(self, suffix: str) -> list[str]:
        return [self.keys.key(suffix)] if self.namespaces is None else self.namespaces.keys(suffix)

    def _on_sample(self, cls):
        suffix = {Utterance: "robot/utterance", PerceptClusters: "percepts/clusters", Feedback: "robot/feedback"}[cls]

        def handler(sample: zenoh.Sample) -> None:
            try:
                msg = decode(cls, sample.payload.to_bytes())
                if self.namespaces is not None:
                    msg = _qualified(msg, self.namespaces.namespace_of(sample.key_expr, suffix))
            except (ContractError, ValueError) as exc:
                self.log.error("dropped %s on %s: %s", cls.__name__, sample.key_expr, exc)
                return
            except Exception as exc:  # a decoder bug must still be one log line, not a traceback in Zenoh
                self.log.error("dropped %s on %s: undecodable (%s: %s)", cls.__name__, sample.key_expr,
                               type(exc).__name__, exc)
                return
            if not self.worker.put(msg):
                self.log.error("inbox full; dropped %s for situation %s", cls.__name__, msg.situation)
        return handler

    def _work(self, msg: Utterance | PerceptClusters) -> None:
        try:
            if isinstance(msg, Utterance):
                self._take_utterance(msg)
            elif isinstance(msg, Feedback):
                self._take_feedback(msg)
            else:
                self._take_clusters(msg)
        except Exception:  # one bad situation must not stop learning
            self.log.exception("failed to process %r", msg.situation)
        self._expire()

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
        """Tutor feedback on a learned situation, logged like a situation so that a restart keeps it."""
        percepts = self._feedback_percepts(f)
        if percepts is None:
            return
        with self.lock:
            applied = self.learner.feedback(f.situation, f.word, percepts, f.correct)
        if not applied:
            self.log.warning("feedback on %s dropped: %r was not heard there with %s", f.situation, f.word, percepts)
            return
        self.store.append({"op": "feedback", "situation": f.situation, "word": f.word, "percepts": percepts,
                           "correct": bool(f.correct), "revision": self.revisions.get(f.situation, 0)})
        self._after_change()
        self._publish(f.situation)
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
            self._publish(c.situation)

    def _record_scenes(self, c: PerceptClusters) -> None:
        """Keep the message's scenes in the book, and log what changed it (replayed on restart)."""
        ns = None if self.namespaces is None else fleet.split(c.situation)[0]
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
        self._publish(situation)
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
                self.store.write_snapshot(self._snapshot())

    def _refresh_answers(self) -> None:
        """New answers for the lexicons that changed (each a single reference swap for the readers)."""
        if self.namespaces is None:
            self.answers[None] = Answers(self.learner.view())
            return
        self.answers[None] = Answers(self.learner.pooled.view())
        for ns in self.learner.take_changed():
            self.answers[ns] = Answers(self.learner.own[ns].view())

    def _publish(self, situation: str) -> None:
        """``grounding/updates`` after ``situation`` changed the learner: in a fleet, the pooled
        lexicon on the bare key and the robot's own on its namespace's."""
        self.updates.put(self._full_mappings(self.answers[None]))
        if self.namespaces is not None:
            ns = fleet.split(situation)[0]
            if ns in self.answers:  # a robot with nothing learned yet has no update to give
                self.own_updates[ns].put(self._full_mappings(self.answers[ns]))

    @staticmethod
    def _full_mappings(answers: Answers) -> bytes:
        # the very bytes a grounding/mappings query without parameters is answered with
        return answers.get(("mappings", ()), lambda: packb(answers.mappings))

    def _expire(self) -> None:
        for situation, slot in self.join.expired(time.monotonic()):
            self.log.warning("situation %s expired after %.0f s without its %s", situation, self.join.timeout,
                             slot.missing)

    # -- queries ---------------------------------------------------------------------------------

    @staticmethod
    def _reply(query: zenoh.Query, params: dict[str, str], answers: Answers, selector: tuple, body) -> None:
        """Reply the answer to ``selector`` (``body()`` encoded the first time it is asked)."""
        if params.get("format", "msgpack") == "json":
            payload = answers.get(selector + ("json",), lambda: dumps_json(body()))
            query.reply(query.key_expr, payload, encoding=zenoh.Encoding(JSON))
        else:
            query.reply(query.key_expr, answers.get(selector, lambda: packb(body())), encoding=zenoh.Encoding(MSGPACK))

    def _answers_of(self, query: zenoh.Query, suffix: str) -> Answers:
        """The lexicon a query's key asks: in a fleet, a robot's own under its namespace."""
        if self.namespaces is None or str(query.key_expr) == suffix:
            return self.answers[None]
        try:
            ns = self.namespaces.namespace_of(query.key_expr, suffix)
        except ValueError as exc:
            raise QueryError(str(exc)) from None
        return self.answers.get(ns, self._empty)

    @staticmethod
    def _reply_now(query: zenoh.Query, params: dict[str, str], body: dict) -> None:
        """Reply an answer that is not cached (it depends on more than the lexicon)."""
        if params.get("format", "msgpack") == "json":
            query.reply(query.key_expr, dumps_json(body), encoding=zenoh.Encoding(JSON))
        else:
            query.reply(query.key_expr, packb(body), encoding=zenoh.Encoding(MSGPACK))

    def _scene_of(self, query: zenoh.Query, situation: str) -> list[dict]:
        """The objects of the scene a ``situation=`` parameter names (``latest``: the newest one
        clustered; in a fleet, a robot's own key names its own situations)."""
        ns = None
        if self.namespaces is not None and str(query.key_expr) != "grounding/interpret":
            try:
                ns = self.namespaces.namespace_of(query.key_expr, "grounding/interpret")
            except ValueError as exc:
                raise QueryError(str(exc)) from None
        if not situation.strip():
            raise QueryError("situation= is empty: give a situation ID or latest")
        if situation == "latest":
            name = self.scenes.latest(ns)
            if name is None:
                raise QueryError("situation=latest: no situation's objects have been clustered yet")
        else:
            name = situation if ns is None else fleet.qualify(ns, situation)
        objects = self.scenes.objects(name)
        if objects is None:
            raise QueryError(f"situation {situation!r}: no clustered objects known (not clustered yet, clustered "
                             f"without per-object percepts, or too long ago)")
        return objects

    @staticmethod
    def _reply_err(query: zenoh.Query, params: dict[str, str], what: str) -> None:
        body = {"error": what}
        if params.get("format") == "json":
            query.reply_err(dumps_json(body), encoding=zenoh.Encoding(JSON))
        else:
            query.reply_err(packb(body), encoding=zenoh.Encoding(MSGPACK))

    def _params(self, query: zenoh.Query) -> dict[str, str]:
        params = parse_parameters(str(query.parameters))
        if params.get("format", "msgpack") not in ("json", "msgpack"):
            raise QueryError(f"format={params['format']!r}: use json or msgpack")
        return params

    def _on_mappings(self, query: zenoh.Query) -> None:
        params: dict[str, str] = {}
        try:
            params = self._params(query)
            answers = self._answers_of(query, "grounding/mappings")
            selector = ("mappings", tuple(sorted((k, v) for k, v in params.items() if k != "format")))
            self._reply(query, params, answers, selector, lambda: narrow_mappings(answers.mappings, params))
        except QueryError as exc:
            self.log.warning("bad mappings query %s: %s", query.selector, exc)
            self._reply_err(query, params, str(exc))
        except Exception as exc:
            self.log.exception("mappings query %s failed", query.selector)
            self._reply_err(query, params, f"internal error: {exc}")

    def _on_interpret(self, query: zenoh.Query) -> None:
        params: dict[str, str] = {}
        try:
            params = self._params(query)
            unknown = set(params) - {"text", "situation", "format"}
            if unknown:
                raise QueryError(f"unknown parameter(s) {sorted(unknown)}; use text=, situation= and format=json")
            text = params.get("text")
            if text is None and query.payload is not None:
                raw = query.payload.to_bytes()
                try:
                    text = unpackb(raw).get("text")
                except ContractError:
                    text = raw.decode("utf-8", errors="strict")
            if not isinstance(text, str) or not text.strip():
                raise QueryError("give the instruction as text=<instruction> (or as the query payload)")
            if len(text) > MAX_INTERPRET_CHARS:
                raise QueryError(f"text of {len(text)} characters; an instruction has at most {MAX_INTERPRET_CHARS}")
            answers = self._answers_of(query, "grounding/interpret")
            if "situation" in params:
                objects = self._scene_of(query, params["situation"])
                body = answers.view.interpret(text=text)
                body.update(resolve(body["grounded"], objects))
                self._reply_now(query, params, body)
                return
            self._reply(query, params, answers, ("interpret", text), lambda: answers.view.interpret(text=text))
        except (QueryError, UnicodeDecodeError) as exc:
            self.log.warning("bad interpret query %s: %s", query.selector, exc)
            self._reply_err(query, params, str(exc))
        except Exception as exc:
            self.log.exception("interpret query %s failed", query.selector)
            self._reply_err(query, params, f"internal error: {exc}")

    def close(self) -> None:
        for e in self.entities:
            e.undeclare()
        self.worker.close(drain=True)
        self.updates.undeclare()
        with self.lock:
            self.store.write_snapshot(self._snapshot())
        self.store.close()

    def _snapshot(self) -> dict:
        return {"learner": self.learner.get_state(), "revisions": dict(self.revisions),
                "referents": self.referential.get_state(), "scene_book": self.scenes.get_state()}


def _qualified(msg, namespace: str):
    """A robot's message with its situation names qualified by its namespace."""
    if isinstance(msg, PerceptClusters):
        return replace(msg, situation=fleet.qualify(namespace, msg.situation),
                       relabeled={fleet.qualify(namespace, k): v for k, v in msg.relabeled.items()},
                       relabeled_objects={fleet.qualify(namespace, k): v for k, v in msg.relabeled_objects.items()})
    return replace(msg, situation=fleet.qualify(namespace, msg.situation))
