"""The actions service: ``robot/joints`` chunks in, ``features/action`` out.

The Zenoh callback only decodes and hands the chunk to the node's worker thread, which owns the
assembler: it adds the chunk, runs the pipeline on every stream that is complete and publishes.
A stream is complete as soon as its end chunk and every chunk numbered before it are in; while an
incomplete one is open the worker also looks every ``poll_interval`` seconds with no chunk, since it
then closes by time (its quiet time without chunks, the missing ``seq`` named). A bad chunk or a bad stream is logged with its situation and never stops the service.

A stream sent again after its situation's features went out (a driver not sure it arrived) gives
the same ActionFeatures again, on its end chunk: the features may be what was lost (a router
restart between this service and clustering), and only their publisher can send them again. They
are kept with the assembler's record of the finished situation (:meth:`ActionAssembler.keep`).
"""

from __future__ import annotations

import logging
import time

import zenoh

from common.delivery import declare_publisher, declare_subscriber
from common.keys import Keys
from common.messages import ActionFeatures, JointSamples, decode, encode
from common.runtime import Worker
from common.wire import ContractError
from services.actions.assembly import ActionAssembler, Assembled
from services.actions.pipeline import ActionPipeline

#: Decoded chunks waiting for the worker at most; beyond, a chunk is refused with an error. The
#: simulator sends one chunk per second of motion, so only a flood comes near it.
MAX_WAITING_CHUNKS = 10_000


class ActionsNode:
    """Wires an :class:`ActionAssembler` and an :class:`ActionPipeline` to Zenoh.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    assembler : ActionAssembler
    pipeline : ActionPipeline
    log : logging.Logger
    poll_interval : float
        Seconds between assembler polls while a stream is open and no chunk comes.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, assembler: ActionAssembler, pipeline: ActionPipeline,
                 log: logging.Logger, poll_interval: float = 0.05):
        self.session, self.keys, self.log = session, keys, log
        self.assembler, self.pipeline = assembler, pipeline
        self.poll_interval = poll_interval
        self.publisher = declare_publisher(session, keys.action_features)
        self.worker = Worker("actions-worker", self._add, log, maxsize=MAX_WAITING_CHUNKS, on_idle=self._poll,
                             timeout=lambda: self.poll_interval if self.assembler.pending else None)
        self.subscriber = declare_subscriber(session, keys.joints, self._on_joints)

    def _on_joints(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(JointSamples, sample.payload.to_bytes())
        except ContractError as exc:
            self.log.error("dropped JointSamples on %s: %s", sample.key_expr, exc)
            return
        except Exception as exc:  # a decoder bug must still be one log line, not a traceback in Zenoh
            self.log.error("dropped JointSamples on %s: undecodable (%s: %s)", sample.key_expr,
                           type(exc).__name__, exc)
            return
        if not self.worker.put(msg):
            self.log.error("situation %s: chunk dropped: %d chunks already wait for the worker", msg.situation,
                           MAX_WAITING_CHUNKS)

    def _add(self, msg: JointSamples) -> None:
        try:
            status = self.assembler.add(msg.situation, msg.seq, msg.t, msg.channels, msg.subaction, msg.end,
                                        time.monotonic())
        except ValueError as exc:
            self.log.error("situation %s: chunk dropped: %s", msg.situation, exc)
            return
        except Exception:  # one bad chunk must not stop the stream's others
            self.log.exception("situation %s: chunk failed", msg.situation)
            return
        sent = self.assembler.kept(msg.situation) if status == "finished" and msg.end else None
        if sent is not None:
            self.publisher.put(sent)
            self.log.info("situation %s: its action sent again; the same features published again", msg.situation)
        elif status != "added":
            self.log.debug("situation %s: %s chunk seq %d ignored", msg.situation, status, msg.seq)
        self._poll()

    def _poll(self) -> None:
        for stream in self.assembler.poll(time.monotonic()):
            self._finish(stream)

    def _finish(self, stream: Assembled) -> None:
        try:
            if not stream.ended:
                self.log.warning("situation %s: no end chunk within %.1f s of quiet; using the %d samples received",
                                 stream.situation, self.assembler.quiet_time, stream.t.size)
            for note in stream.notes:
                self.log.warning("situation %s: %s", stream.situation, note)
            result = self.pipeline.run(stream.t, stream.channels, stream.subaction)
            for note in result.notes:
                self.log.warning("situation %s: %s", stream.situation, note)
            f = result.feature
            msg = ActionFeatures(situation=stream.situation, vector=f.vector, n_subactions=f.n_subactions,
                                 stamp=float(stream.t[-1]))
            payload = encode(msg)
            self.publisher.put(payload)
            self.assembler.keep(stream.situation, payload)  # a re-sent stream gets these again
            self.log.info("situation %s: %d subactions (%s), published", stream.situation, f.n_subactions, f.source)
        except (ValueError, KeyError) as exc:
            self.log.error("situation %s: no action feature: %s", stream.situation, exc)
        except Exception:  # one bad stream must not stop the service
            self.log.exception("situation %s: failed", stream.situation)

    def close(self) -> None:
        """Add the chunks received; streams still incomplete are processed with what they have."""
        self.subscriber.undeclare()
        if self.worker.close(drain=True, timeout=5.0):
            for stream in self.assembler.flush():
                self._finish(stream)
        self.publisher.undeclare()
