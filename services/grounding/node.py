"""The grounding service's node: Zenoh in and out around :class:`~services.grounding.learning.ServiceLearning`.

Zenoh callbacks only decode and enqueue; one worker thread hands each message to the learning core,
so updates are applied in arrival order and a slow disk never stalls Zenoh's receive threads.
Queries are checked by :mod:`services.grounding.queries` and answered from the learner's immutable
view made after the last change (:mod:`services.grounding.answers`), never from the learner itself,
so they take no lock and an answer already encoded is sent again as is.

With ``--namespaces`` one node serves several robots (:mod:`common.namespaces`): situations are
named ``<namespace>:<situation>`` inside, the pooled lexicon answers at the bare keys
(``grounding/mappings``, ``grounding/interpret``, ``grounding/updates``) and each robot's own at
its namespace's keys (:mod:`services.grounding.pooled`).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import zenoh

from common import namespaces as fleet
from common.delivery import declare_subscriber
from common.keys import Keys
from common.messages import Feedback, PerceptClusters, Utterance, decode
from common.runtime import Worker
from common.wire import JSON, MSGPACK, ContractError, dumps_json, packb
from services.grounding.answers import Answers
from services.grounding.learning import ServiceLearning
from services.grounding.queries import (QueryError, check_format, interpret_text, narrow_mappings,
                                        parse_parameters, scene_objects)
from services.grounding.referents import resolve
from services.grounding.store import GroundingStore

__all__ = ["GroundingNode", "QueryError", "parse_parameters"]

_SUFFIX = {Utterance: "robot/utterance", PerceptClusters: "percepts/clusters", Feedback: "robot/feedback"}


class GroundingNode:
    """Wires :class:`ServiceLearning` (a learner and its :class:`GroundingStore`) to Zenoh.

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
        self.session, self.keys, self.log = session, keys, log
        self.namespaces = namespaces
        self.core = ServiceLearning(store, log, self._publish, mode=mode, pooled=namespaces is not None,
                                    max_pending=max_pending, pending_timeout=pending_timeout,
                                    max_pending_bytes=max_pending_bytes)
        # Half-joined situations expire on the worker too: after every message, and each second
        # when none comes.
        self.worker = Worker("grounding-worker", self.core.take, log, maxsize=100_000, timeout=1.0,
                             on_idle=self.core.expire)
        self.updates = session.declare_publisher(keys.updates, encoding=zenoh.Encoding(MSGPACK))
        self.entities = [
            *(declare_subscriber(session, key, self._on_sample(cls)) for cls in _SUFFIX for key in self._keys(cls)),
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
        log.info("learner holds %d situations (mode %s)", self.core.learner.n_situations, mode)

    # -- inbound ---------------------------------------------------------------------------------

    def _keys(self, cls) -> list[str]:
        suffix = _SUFFIX[cls]
        return [self.keys.key(suffix)] if self.namespaces is None else self.namespaces.keys(suffix)

    def _on_sample(self, cls):
        suffix = _SUFFIX[cls]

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

    # -- outbound --------------------------------------------------------------------------------

    def _publish(self, situation: str) -> None:
        """``grounding/updates`` after ``situation`` changed the learner: in a fleet, the pooled
        lexicon on the bare key and the robot's own on its namespace's."""
        answers = self.core.answers
        self.updates.put(self._full_mappings(answers[None]))
        if self.namespaces is not None:
            ns = fleet.split(situation)[0]
            if ns in answers:  # a robot with nothing learned yet has no update to give
                self.own_updates[ns].put(self._full_mappings(answers[ns]))

    @staticmethod
    def _full_mappings(answers: Answers) -> bytes:
        # the very bytes a grounding/mappings query without parameters is answered with
        return answers.get(("mappings", ()), lambda: packb(answers.mappings))

    # -- queries ---------------------------------------------------------------------------------

    @staticmethod
    def _reply(query: zenoh.Query, params: dict[str, str], answers: Answers, selector: tuple, body) -> None:
        """Reply the answer to ``selector`` (``body()`` encoded the first time it is asked)."""
        if params.get("format", "msgpack") == "json":
            payload = answers.get(selector + ("json",), lambda: dumps_json(body()))
            query.reply(query.key_expr, payload, encoding=zenoh.Encoding(JSON))
        else:
            query.reply(query.key_expr, answers.get(selector, lambda: packb(body())), encoding=zenoh.Encoding(MSGPACK))

    @staticmethod
    def _reply_now(query: zenoh.Query, params: dict[str, str], body: dict) -> None:
        """Reply an answer that is not cached (it depends on more than the lexicon)."""
        if params.get("format", "msgpack") == "json":
            query.reply(query.key_expr, dumps_json(body), encoding=zenoh.Encoding(JSON))
        else:
            query.reply(query.key_expr, packb(body), encoding=zenoh.Encoding(MSGPACK))

    @staticmethod
    def _reply_err(query: zenoh.Query, params: dict[str, str], what: str) -> None:
        body = {"error": what}
        if params.get("format") == "json":
            query.reply_err(dumps_json(body), encoding=zenoh.Encoding(JSON))
        else:
            query.reply_err(packb(body), encoding=zenoh.Encoding(MSGPACK))

    def _namespace_of(self, query: zenoh.Query, suffix: str) -> str | None:
        """The robot a query's key names (None: the bare key, or a node for one robot)."""
        if self.namespaces is None or str(query.key_expr) == suffix:
            return None
        try:
            return self.namespaces.namespace_of(query.key_expr, suffix)
        except ValueError as exc:
            raise QueryError(str(exc)) from None

    def _answers_of(self, query: zenoh.Query, suffix: str) -> Answers:
        """The lexicon a query's key asks: in a fleet, a robot's own under its namespace."""
        ns = self._namespace_of(query, suffix)
        return self.core.answers[None] if ns is None else self.core.answers.get(ns, self.core.empty)

    def _answer(self, query: zenoh.Query, what: str, answer) -> None:
        """Run ``answer(params)``; a bad query or a failure gets ``reply_err``, logged."""
        params: dict[str, str] = {}
        try:
            params = check_format(parse_parameters(str(query.parameters)))
            answer(params)
        except QueryError as exc:
            self.log.warning("bad %s query %s: %s", what, query.selector, exc)
            self._reply_err(query, params, str(exc))
        except Exception as exc:
            self.log.exception("%s query %s failed", what, query.selector)
            self._reply_err(query, params, f"internal error: {exc}")

    def _on_mappings(self, query: zenoh.Query) -> None:
        def answer(params: dict[str, str]) -> None:
            answers = self._answers_of(query, "grounding/mappings")
            selector = ("mappings", tuple(sorted((k, v) for k, v in params.items() if k != "format")))
            self._reply(query, params, answers, selector, lambda: narrow_mappings(answers.mappings, params))
        self._answer(query, "mappings", answer)

    def _on_interpret(self, query: zenoh.Query) -> None:
        def answer(params: dict[str, str]) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else None
            text = interpret_text(params, payload)
            answers = self._answers_of(query, "grounding/interpret")
            if "situation" in params:
                ns = self._namespace_of(query, "grounding/interpret")
                objects = scene_objects(self.core.scenes, params["situation"], ns)
                body = answers.view.interpret(text=text)
                body.update(resolve(body["grounded"], objects))
                self._reply_now(query, params, body)
                return
            self._reply(query, params, answers, ("interpret", text), lambda: answers.view.interpret(text=text))
        self._answer(query, "interpret", answer)

    def close(self) -> None:
        for e in self.entities:
            e.undeclare()
        self.worker.close(drain=True)
        self.updates.undeclare()
        self.core.close()


def _qualified(msg, namespace: str):
    """A robot's message with its situation names qualified by its namespace."""
    if isinstance(msg, PerceptClusters):
        return replace(msg, situation=fleet.qualify(namespace, msg.situation),
                       relabeled={fleet.qualify(namespace, k): v for k, v in msg.relabeled.items()},
                       relabeled_objects={fleet.qualify(namespace, k): v for k, v in msg.relabeled_objects.items()})
    return replace(msg, situation=fleet.qualify(namespace, msg.situation))
