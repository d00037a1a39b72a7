"""The actions service: ``robot/joints`` chunks in, ``features/action`` out.

The Zenoh callback only decodes and hands the chunk to the assembler (under a lock); a worker
thread polls the assembler a few times a second, runs the pipeline on every complete stream and
publishes. A bad chunk or a bad stream is logged with its situation and never stops the service.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from common.delivery import declare_publisher, declare_subscriber
from common.keys import Keys
from common.messages import ActionFeatures, JointSamples, decode, encode
from common.wire import ContractError
from services.actions.assembly import ActionAssembler, Assembled
from services.actions.pipeline import ActionPipeline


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
        Seconds between assembler polls.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, assembler: ActionAssembler, pipeline: ActionPipeline,
                 log: logging.Logger, poll_interval: float = 0.05):
        self.session, self.keys, self.log = session, keys, log
        self.assembler, self.pipeline = assembler, pipeline
        self.poll_interval = poll_interval
        self.lock = threading.Lock()
        self.stopping = threading.Event()
        self.publisher = declare_publisher(session, keys.action_features)
        self.worker = threading.Thread(target=self._work, name="actions-worker", daemon=True)
        self.worker.start()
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
        try:
            with self.lock:
                status = self.assembler.add(msg.situation, msg.seq, msg.t, msg.channels, msg.subaction, msg.end,
                                            time.monotonic())
        except ValueError as exc:
            self.log.error("situation %s: chunk dropped: %s", msg.situation, exc)
            return
        except Exception:  # one bad chunk must not raise into Zenoh's callback thread
            self.log.exception("situation %s: chunk failed", msg.situation)
            return
        if status != "added":
            self.log.debug("situation %s: %s chunk seq %d ignored", msg.situation, status, msg.seq)

    def _work(self) -> None:
        while not self.stopping.wait(self.poll_interval):
            with self.lock:
                ready = self.assembler.poll(time.monotonic())
            for stream in ready:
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
            self.publisher.put(encode(msg))
            self.log.info("situation %s: %d subactions (%s), published", stream.situation, f.n_subactions, f.source)
        except (ValueError, KeyError) as exc:
            self.log.error("situation %s: no action feature: %s", stream.situation, exc)
        except Exception:  # one bad stream must not stop the service
            self.log.exception("situation %s: failed", stream.situation)

    def close(self) -> None:
        """Stop polling; streams still incomplete are processed with what they have."""
        self.subscriber.undeclare()
        self.stopping.set()
        self.worker.join(5.0)
        with self.lock:
            rest = self.assembler.flush()
        for stream in rest:
            self._finish(stream)
        self.publisher.undeclare()
