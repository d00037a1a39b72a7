"""How the view logs a stack's messages to Rerun: the entities of ``groundling view`` (the
module doc of :mod:`deploy.view`, the table of docs/view.md) on the timeline ``situation``."""

from __future__ import annotations

import threading
import time
from collections import Counter

import numpy as np

from common.messages import JointSamples, Mappings, ObjectFeatures, PerceptClusters, PointCloud, Utterance
from deploy.view_recording import rerun_sdk
from deploy.view_segments import (FIRST_OBJECT, REST, REST_COLOR, TABLE, TABLE_COLOR, object_color, segment_cloud,
                                  segment_colors)


class Truth:
    """What the demo knows: every situation's true concepts and every word's concept, to count
    correct and false mappings live with the experiment's own scoring."""

    def __init__(self, truth: dict[str, dict[str, str]], lexicon: dict[str, str]):
        self.truth, self.lexicon = truth, lexicon

    def score(self, mappings: dict, percepts: dict[str, list[str]]) -> tuple[int, int]:
        from experiments.scoring import majority_concepts, score_mappings

        seen = {sid: p for sid, p in percepts.items() if sid in self.truth}
        return score_mappings(mappings, majority_concepts(seen, self.truth), self.lexicon)


class StackView:
    """Logs a stack's messages to a Rerun recording (module doc). Thread-safe: Zenoh calls each
    ``on_*`` from its own threads.

    Parameters
    ----------
    recording : rerun.RecordingStream
    truth : Truth, optional
    segment : bool
        Segment the clouds (the cost of a perception run per frame, in this process).
    """

    def __init__(self, recording, truth: Truth | None = None, segment: bool = True):
        self.rr = rerun_sdk()
        self.rec = recording
        self.truth = truth
        self._lock = threading.Lock()
        self._order: dict[str, int] = {}
        self._objects: dict[str, tuple[np.ndarray, list[np.ndarray]]] = {}  # points, per-object indices
        self._percepts: dict[str, list[str]] = {}
        self._object_percepts: dict[str, dict[int, list[str]]] = {}  # situation -> object index -> percepts
        self._chunks: set[tuple] = set()  # joint chunks shown (a re-sent one is not shown again)
        self._starts: dict[str, float] = {}  # first sample time of each situation's action
        self._words: dict[str, str] = {}  # percept -> grounded word
        self._heard: set[str] = set()  # situations whose utterance was seen
        self._learned = -1  # the most situations a lexicon seen had learned
        self._expected: dict[str, tuple[bool, int]] = {}  # situation -> (a cloud, joint chunks) due
        self._learned_due = 0
        self._pipeline = None
        if segment:
            from services.perception.pipeline import PerceptionPipeline

            self._pipeline = PerceptionPipeline()
        rr = self.rr
        rr.log("scene/cloud", rr.AnnotationContext([(REST, "rest", REST_COLOR), (TABLE, "table", TABLE_COLOR)]
                                                   + [(FIRST_OBJECT + k, f"object {k}", object_color(k))
                                                      for k in range(16)]),
               static=True, recording=self.rec)

    # -- time --------------------------------------------------------------------------------
    def _at(self, situation: str) -> int:
        """Set the situation timeline to ``situation``'s place (new ones go last)."""
        k = self._order.setdefault(situation, len(self._order))
        self.rr.set_time("situation", sequence=k, recording=self.rec)
        return k

    # -- messages ------------------------------------------------------------------------------
    def on_cloud(self, msg: PointCloud) -> None:
        rr = self.rr
        with self._lock:
            if msg.situation in self._objects:
                return  # a repeat changes nothing (and the plane tracker must see each frame once)
            self._at(msg.situation)
            pts = msg.points
            valid = np.isfinite(pts).all(axis=1)
            labels, members = np.full(len(pts), REST, dtype=np.uint16), []
            if self._pipeline is not None:
                labels, members = segment_cloud(self._pipeline, pts, msg.colors, msg.width, msg.height,
                                                msg.viewpoint)
            self._objects[msg.situation] = (pts, members)
            rr.log("scene/cloud", rr.Points3D(pts[valid], colors=segment_colors(labels, msg.colors)[valid],
                                              class_ids=labels[valid]), recording=self.rec)
            self._log_percept_points(msg.situation)

    def on_objects(self, msg: ObjectFeatures) -> None:
        rr = self.rr
        with self._lock:
            self._at(msg.situation)
            if not msg.objects:
                rr.log("scene/boxes", rr.Clear(recursive=False), recording=self.rec)
                return
            centers = np.array([o.centroid for o in msg.objects], dtype=np.float32)
            sizes = np.array([o.extent for o in msg.objects], dtype=np.float32)
            rr.log("scene/boxes", rr.Boxes3D(centers=centers, sizes=sizes,
                                            labels=[f"object {o.index} ({o.n_points} points)" for o in msg.objects]),
                   recording=self.rec)

    def on_joints(self, msg: JointSamples) -> None:
        rr = self.rr
        with self._lock:
            t = np.asarray(msg.t, dtype=np.float64)
            chunk = (msg.situation, getattr(msg, "seq", None), float(t[0]) if len(t) else 0.0)
            if chunk in self._chunks or not len(t):
                return
            self._chunks.add(chunk)
            self._at(msg.situation)
            start = self._starts.setdefault(msg.situation, float(t[0]))
            times = rr.TimeColumn("action_time", duration=t - start)
            seq = rr.TimeColumn("situation", sequence=np.full(len(t), self._order[msg.situation]))
            for name, values in msg.channels.items():
                rr.send_columns(f"action/{name}", indexes=[seq, times],
                                columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
                                recording=self.rec)
            if msg.subaction is not None:
                rr.send_columns("action/subaction", indexes=[seq, times],
                                columns=rr.Scalars.columns(scalars=np.asarray(msg.subaction, dtype=np.float64)),
                                recording=self.rec)

    def on_utterance(self, msg: Utterance) -> None:
        with self._lock:
            self._heard.add(msg.situation)
            self._at(msg.situation)
            self.rr.log("situation/utterance", self.rr.TextLog(f"{msg.situation}: {msg.text}"), recording=self.rec)

    def on_clusters(self, msg: PerceptClusters, objects: dict[int, list[str]] | None = None,
                    relabeled_objects: dict[str, dict[int, list[str]]] | None = None) -> None:
        """``objects`` and ``relabeled_objects``: contract v2's per-object percepts (object index ->
        percepts) of the situation and of relabeled earlier ones, when clustering publishes them."""
        rr = self.rr
        with self._lock:
            self._at(msg.situation)
            self._percepts[msg.situation] = list(msg.percepts)
            if objects is not None:
                self._object_percepts[msg.situation] = objects
            lines = [f"{msg.situation}: {' '.join(msg.percepts) or '(no percept)'} (revision {msg.revision})"]
            if objects is not None:
                lines += [f"  object {k}: {' '.join(p) or '(no percept)'}" for k, p in sorted(objects.items())]
            redraw = []
            for sid, plist in msg.relabeled.items():
                self._percepts[sid] = list(plist)
                lines.append(f"relabeled {sid}: {' '.join(plist)}")
                redraw.append(sid)
            for sid, objs in (relabeled_objects or {}).items():
                self._object_percepts[sid] = objs
                redraw.append(sid)
            rr.log("situation/percepts", rr.TextLog("\n".join(lines)), recording=self.rec)
            self._log_percept_points(msg.situation)
            # a relabeled situation's objects are drawn again at its own place on the timeline
            for sid in dict.fromkeys(redraw):
                if sid in self._order and sid != msg.situation:
                    self._at(sid)
                    self._log_percept_points(sid)
            self._at(msg.situation)

    def on_mappings(self, m: Mappings) -> None:
        rr = self.rr
        with self._lock:
            self._learned = max(self._learned, int(m.situations))
            words = {w: e.get("percept") for w, e in m.words.items()}
            self._words = {p: e.get("word") for p, e in m.percepts.items() if e.get("word")}
            grounded = sum(1 for p in words.values() if p)
            rr.set_time("situation", sequence=max(0, m.situations - 1), recording=self.rec)
            rr.log("stats/words", rr.Scalars(len(words)), recording=self.rec)
            rr.log("stats/grounded", rr.Scalars(grounded), recording=self.rec)
            if self.truth is not None:
                correct, false = self.truth.score(m.to_wire(), self._percepts)
                rr.log("stats/correct", rr.Scalars(correct), recording=self.rec)
                rr.log("stats/false", rr.Scalars(false), recording=self.rec)
            rows = ["| word | percept | confidence |", "| --- | --- | --- |"]
            rows += [f"| {w} | {e.get('percept') or '-'} | {float(e.get('confidence') or 0):.2f} |"
                     for w, e in sorted(m.words.items())]
            if m.auxiliary:
                rows.append(f"\nauxiliary: {', '.join(sorted(m.auxiliary))}")
            rr.log("lexicon", rr.TextDocument("\n".join(rows), media_type=rr.MediaType.MARKDOWN), recording=self.rec)
            for modality in ("shape", "color"):
                ids = sorted({int(p.split(":")[1]) for p in self._words if p.startswith(modality + ":")})
                rr.log(f"scene/objects/{modality}",
                       rr.AnnotationContext([(i, f"{modality}:{i} {self._words[f'{modality}:{i}']}") for i in ids]),
                       static=True, recording=self.rec)

    # -- waiting for a stack ---------------------------------------------------------------------
    def expect(self, situation: str, cloud: bool, chunks: int) -> None:
        """Tell the view what a player published for ``situation`` (its utterance, a cloud or not,
        ``chunks`` joint chunks), for :meth:`missing` to wait for it and for its clusters."""
        with self._lock:
            self._expected[situation] = (bool(cloud), int(chunks))

    def expect_learned(self, situations: int) -> None:
        """Wait (:meth:`missing`) for a lexicon learned from at least ``situations`` situations."""
        with self._lock:
            self._learned_due = int(situations)

    def missing(self) -> list[str]:
        """What of the expected is not in yet: per situation its utterance, cloud, joint chunks and
        clusters, and the lexicon; empty once every part has been drawn.

        The lexicon is waited for by its count of situations learned, not by its arrival after the
        clusters: Zenoh keeps the order of each publisher's samples but not across publishers, and a
        lexicon is seen before the clusters it was learned from when the router's queue to this
        session is backed up by a cloud.
        """
        with self._lock:
            out = []
            shown = Counter(chunk[0] for chunk in self._chunks)  # joint chunks shown per situation
            for sid, (cloud, chunks) in self._expected.items():
                parts = [name for name, due, seen in (("utterance", True, sid in self._heard),
                                                      ("cloud", cloud, sid in self._objects),
                                                      ("clusters", True, sid in self._percepts)) if due and not seen]
                got = shown[sid]
                if got < chunks:
                    parts.append(f"{got} of {chunks} joint chunks")
                if parts:
                    out.append(f"{sid}: {', '.join(parts)}")
            if self._learned < self._learned_due:
                have = "no lexicon" if self._learned < 0 else f"a lexicon of {self._learned} situations"
                out.append(f"lexicon: {have}, {self._learned_due} due")
            return out

    def caught_up(self) -> bool:
        """Something was expected (:meth:`expect`) and none of it is :meth:`missing`."""
        with self._lock:
            if not self._expected:
                return False
        return not self.missing()

    def wait_caught_up(self, timeout: float, interval: float = 0.1) -> bool:
        """Wait up to ``timeout`` s for :meth:`caught_up`; its last value."""
        deadline = time.monotonic() + timeout
        while not self.caught_up() and time.monotonic() < deadline:
            time.sleep(interval)
        return self.caught_up()

    def _log_percept_points(self, situation: str) -> None:
        """Each object's points by its shape and colour percept, once both the cloud and the
        clusters of the situation are in: per object from contract v2's ``objects``; without it,
        for a single-object scene only (its percepts are the situation's)."""
        if situation not in self._objects or situation not in self._percepts:
            return
        pts, members = self._objects[situation]
        per_object = self._object_percepts.get(situation)
        if per_object is None:
            if len(members) != 1:
                return  # which percept is whose needs `objects`
            per_object = {0: self._percepts[situation]}
        for modality in ("shape", "color"):
            idx, ids = [], []
            for k, percepts in sorted(per_object.items()):
                found = [int(p.split(":")[1]) for p in percepts if p.startswith(modality + ":")]
                if found and 0 <= k < len(members):  # an object with no percept (noise) stays uncoloured
                    idx.append(members[k])
                    ids.append(np.full(len(members[k]), found[0], np.uint16))
            if idx:
                self.rr.log(f"scene/objects/{modality}",
                            self.rr.Points3D(pts[np.concatenate(idx)], class_ids=np.concatenate(ids)),
                            recording=self.rec)
            else:
                self.rr.log(f"scene/objects/{modality}", self.rr.Clear(recursive=False), recording=self.rec)
