"""``groundling view``: what a running stack sees and learns, in Rerun.

A Zenoh subscriber to one namespace's keys that logs, on the timeline ``situation`` (the order in
which situations were first seen):

* ``scene/cloud``: the camera's points, coloured by segment (``class_id`` 0 the rest of the scene,
  in the camera's colours, 1 the table, 2 + k object k, each in a colour of its own). The segments are computed here, from the same cloud, by the
  perception core perception runs (:class:`services.perception.pipeline.PerceptionPipeline`,
  default settings): the stack publishes no points, and the view's cost stays in the view.
* ``scene/objects/shape`` and ``scene/objects/color``: each object's points once the situation is
  clustered, ``class_id`` the object's own shape and colour percept (contract v2's ``objects`` in
  PerceptClusters; without it, a single-object scene's percepts); an annotation context names a
  percept by the word grounded in it, once there is one.
* ``scene/boxes``: the objects perception published on ``features/object`` (centroid, size).
* ``action/<channel>``: the joint channels, on the timeline ``action_time`` (seconds from the
  situation's first sample) beside ``situation``; ``action/subaction``: the teleoperator's
  subaction marks (where they change is a boundary), when the stream has them.
* ``situation/utterance`` and ``situation/percepts``: the instruction and the percepts of the
  situation (relabels are logged as they come).
* ``stats/words``, ``stats/grounded``, and with the truth (the demo's scenario) ``stats/correct``
  and ``stats/false``: series over situations, from ``grounding/updates``; ``lexicon``: the
  mappings as a table.

``--save FILE.rrd`` records without a display; ``--serve`` serves Rerun's web viewer; neither
spawns the desktop viewer (where one is installed). Rerun is an optional extra:
``pip install groundling[view]``.
"""

from __future__ import annotations

import argparse
import copy
import logging
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from common import runtime
from common.keys import Keys
from common.messages import JointSamples, Mappings, ObjectFeatures, PerceptClusters, PointCloud, Utterance, decode
from common.wire import ContractError, unpackb

log = logging.getLogger("groundling.view")

#: Segment classes of ``scene/cloud`` before the objects (object k is ``FIRST_OBJECT + k``).
REST, TABLE, FIRST_OBJECT = 0, 1, 2
_TABLE_DISTANCE = 0.015  # metres from the plane that count as table points in the view
#: RGB of the table and of object k (``OBJECT_COLORS[k % len]``) in ``scene/cloud``; the rest of
#: the scene keeps the camera's colours, so that the segments stand out against what was seen.
TABLE_COLOR = (100, 150, 220)
OBJECT_COLORS = ((230, 25, 75), (60, 180, 75), (255, 225, 25), (245, 130, 48), (145, 30, 180),
                 (70, 240, 240), (240, 50, 230), (210, 245, 60))
_REST_COLOR = (120, 120, 120)  # where the cloud has no colours


def _object_color(k: int) -> tuple[int, int, int]:
    return OBJECT_COLORS[k % len(OBJECT_COLORS)]


def segment_colors(labels: np.ndarray, colors: np.ndarray | None) -> np.ndarray:
    """RGB per point of ``scene/cloud``: the camera's colour for the rest of the scene (grey
    without one), the table's colour, each object's own.

    Parameters
    ----------
    labels : array (n,) of int
        Segment class per point (``REST``, ``TABLE``, ``FIRST_OBJECT + k``).
    colors : array (n, 3) of uint8, or None
        The cloud's colours.

    Returns
    -------
    array (n, 3) of uint8
    """
    out = np.empty((len(labels), 3), np.uint8)
    out[:] = _REST_COLOR if colors is None else colors
    out[labels == TABLE] = TABLE_COLOR
    for label in np.unique(labels[labels >= FIRST_OBJECT]):
        out[labels == label] = _object_color(int(label) - FIRST_OBJECT)
    return out


def _rerun():
    try:
        import rerun as rr
    except ImportError as exc:  # the optional extra is not installed
        raise RuntimeError("the view needs Rerun: pip install 'groundling[view]' (rerun-sdk)") from exc
    return rr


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
        self.rr = _rerun()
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
        self._clustered_at = self._mapped_at = 0.0  # monotonic times of the last clusters, mappings
        self._pipeline = None
        if segment:
            from services.perception.pipeline import PerceptionPipeline

            self._pipeline = PerceptionPipeline()
        rr = self.rr
        rr.log("scene/cloud", rr.AnnotationContext([(REST, "rest", _REST_COLOR), (TABLE, "table", TABLE_COLOR)]
                                                   + [(FIRST_OBJECT + k, f"object {k}", _object_color(k))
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
            labels = np.full(len(pts), REST, dtype=np.uint16)
            members: list[np.ndarray] = []
            if self._pipeline is not None:
                # Every situation a cold frame, as the perception service treats it.
                frame = copy.deepcopy(self._pipeline).process(pts, msg.colors, width=msg.width, height=msg.height,
                                               viewpoint=msg.viewpoint)
                if frame.plane is not None:
                    with np.errstate(invalid="ignore"):
                        near = np.abs(pts.astype(np.float64) @ frame.plane[:3] + frame.plane[3]) < _TABLE_DISTANCE
                    labels[near & valid] = TABLE
                for k, obj in enumerate(frame.objects):
                    labels[obj.indices] = FIRST_OBJECT + k
                    members.append(np.asarray(obj.indices))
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
            self._clustered_at = time.monotonic()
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
            self._mapped_at = time.monotonic()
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

    def caught_up(self) -> bool:
        """Every situation heard is clustered and a lexicon came after the last clustering."""
        with self._lock:
            return bool(self._heard) and self._heard <= set(self._percepts) and self._mapped_at > self._clustered_at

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


def object_percepts(entries) -> dict[int, list[str]]:
    """Contract v2's ``objects`` list (``{"index": int, "percepts": [str]}`` maps, or objects with
    those attributes) as object index -> percepts; ContractError on anything else."""
    if not isinstance(entries, list):
        raise ContractError("objects", "expected a list")
    out = {}
    for i, e in enumerate(entries):
        index = e.get("index") if isinstance(e, dict) else getattr(e, "index", None)
        percepts = e.get("percepts") if isinstance(e, dict) else getattr(e, "percepts", None)
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise ContractError(f"objects[{i}].index", "expected an int >= 0")
        if not isinstance(percepts, list) or not all(isinstance(p, str) and ":" in p for p in percepts):
            raise ContractError(f"objects[{i}].percepts", "expected a list of percept strings")
        out[index] = list(percepts)
    return out


def cluster_objects(msg: PerceptClusters, raw: dict) -> tuple[dict | None, dict | None]:
    """A PerceptClusters' per-object percepts (``objects``, ``relabeled_objects``), from the
    decoded message where :mod:`common.messages` has the fields, else from the wire map."""
    objects = getattr(msg, "objects", None)
    objects = raw.get("objects") if objects is None else objects
    relabeled = getattr(msg, "relabeled_objects", None)
    relabeled = raw.get("relabeled_objects") if relabeled is None else relabeled
    if relabeled is not None and not isinstance(relabeled, dict):
        raise ContractError("relabeled_objects", "expected a map situation -> objects list")
    return (object_percepts(objects) if objects is not None else None,
            {str(k): object_percepts(v) for k, v in relabeled.items()} if relabeled else None)


def subscribe(session: zenoh.Session, keys: Keys, view: StackView) -> list:
    """Subscribers feeding ``view`` from the stack's keys; undeclare them (or close the session)."""
    handlers: dict[str, tuple[type, Callable]] = {
        keys.cloud: (PointCloud, view.on_cloud), keys.object_features: (ObjectFeatures, view.on_objects),
        keys.joints: (JointSamples, view.on_joints), keys.utterance: (Utterance, view.on_utterance),
        keys.clusters: (PerceptClusters, view.on_clusters), keys.updates: (Mappings, view.on_mappings),
    }

    def make(cls, fn):
        def callback(sample: zenoh.Sample) -> None:
            try:
                payload = sample.payload.to_bytes()
                msg = decode(cls, payload)
                if cls is PerceptClusters:
                    fn(msg, *cluster_objects(msg, unpackb(payload, max_bytes=PerceptClusters.max_bytes)))
                    return
                fn(msg)
            except ContractError as exc:
                log.warning("not shown: bad %s on %s: %s", cls.__name__, sample.key_expr, exc)
            except Exception:  # the view must never take the stack's messages down with it
                log.exception("could not show a %s", cls.__name__)
        return callback

    return [session.declare_subscriber(key, make(cls, fn)) for key, (cls, fn) in handlers.items()]


def blueprint(eye=None, objects_eye=None):
    """The view's layout: the cloud by segment in front (with the published boxes), the objects by
    shape and by colour percept beside it (each in a view of its own, as their points are the
    cloud's), and the series, the log of utterances and percepts, and the lexicon on the right.

    Parameters
    ----------
    eye, objects_eye : rerun.blueprint.archetypes.EyeControls3D, optional
        Where the cloud's 3D view and the objects' look from (the viewer's own choice when None).
    """
    import rerun.blueprint as rrb

    def scene(name: str, entity: str, at):
        return rrb.Spatial3DView(origin="/scene", contents=[entity, "/scene/boxes"], name=name, eye_controls=at)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(scene("cloud by segment", "/scene/cloud", eye),
                         rrb.Horizontal(scene("objects by shape percept", "/scene/objects/shape", objects_eye),
                                        scene("objects by colour percept", "/scene/objects/color", objects_eye)),
                         row_shares=[2, 1]),
            rrb.Vertical(rrb.TimeSeriesView(origin="/stats", name="words"),
                         rrb.TimeSeriesView(origin="/action", name="joints"),
                         rrb.TextLogView(origin="/situation", name="utterances and percepts"),
                         rrb.TextDocumentView(origin="/lexicon", name="lexicon")),
            column_shares=[3, 2]),
        collapse_panels=True)


def open_recording(save: str | None = None, serve: bool = False, name: str = "groundling"):
    """A Rerun recording writing to ``save``, serving the web viewer, or to a spawned viewer;
    :func:`blueprint` is its default layout (a viewer's own layout, where it has one, stays)."""
    rr = _rerun()
    rec = rr.RecordingStream(name)
    if save:
        rec.save(save)
    elif serve:
        url = rec.serve_grpc()
        rr.serve_web_viewer(connect_to=url)
        log.warning("Rerun's web viewer is served (open the address above in a browser)")
    else:
        try:
            rec.spawn()
        except Exception as exc:
            raise RuntimeError(f"could not spawn Rerun's viewer ({exc}); use --save FILE.rrd or --serve") from exc
    rr.send_blueprint(blueprint(), make_active=False, make_default=True, recording=rec)
    return rec


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    runtime.add_connection_arguments(parser)
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--save", default=None, metavar="FILE.rrd", help="record to a file, no display")
    out.add_argument("--serve", action="store_true", help="serve Rerun's web viewer")
    parser.add_argument("--no-segments", action="store_true",
                        help="do not segment the clouds in the view (saves a perception run per frame)")


def run(name: str, args: argparse.Namespace) -> int:
    runtime.configure_logging("view")
    try:
        rec = open_recording(args.save, args.serve)
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    stop = runtime.stop_on_signals(log)
    with zenoh.open(runtime.session_config(args)) as session:
        view = StackView(rec, segment=not args.no_segments)
        subs = subscribe(session, Keys(args.namespace), view)
        runtime.wait_for_stop(stop)
        for s in subs:
            s.undeclare()
    rec.flush()
    time.sleep(0.1)
    return 0
