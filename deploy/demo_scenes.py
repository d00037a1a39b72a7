"""``groundling demo --objects K`` (K > 1): scoring scenes of several objects, and the referent resolution.

With several objects on the table a percept's true concept is that of the *object* it was seen on,
not the situation's target's. Which perceived object is which scene object is told apart as the
experiment does (docs/experiment.md, "Scenes with several objects"), but from what travels on the
wire: perception's centroid of each object (``features/object``) and each scene object's true base
centre (from the scenario), both projected onto perception's table plane; a perceived object is the
scene object nearest to it in the plane, when within :data:`MATCH_RADIUS`. The per-object
percepts are those clustering publishes (``percepts/clusters`` ``objects``, the newest revision of
each situation, relabels included).

Then the **referent resolution**: every played scene's instruction, and each new scene's (perceived
and clustered by the running system, no instruction said, objects and instruction never seen
together while learning), is put to ``grounding/interpret?text=...;situation=ID``; right when the
object it answers is the target (scene object 0).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from urllib.parse import quote

import numpy as np
import zenoh

from common.keys import Keys
from common.messages import Interpretation, ObjectFeatures, PerceptClusters, decode
from common.wire import ContractError, unpackb

log = logging.getLogger("groundling.demo")

#: Metres in the table plane between a perceived object's centroid and a scene object's base
#: centre beyond which they are not the same object. Objects stand at least 5 cm apart and their
#: footprints are at most about 20 cm long, so a centroid (of the visible side) lies well within
#: this of its own object's centre and further from any other's.
MATCH_RADIUS = 0.12


def _in_plane(points: np.ndarray, plane: Sequence[float]) -> np.ndarray:
    """``points`` ``[N, 3]`` projected onto the plane ``[a, b, c, d]`` (any scale)."""
    n = np.asarray(plane[:3], float)
    scale = float(np.linalg.norm(n))
    n, d = n / scale, float(plane[3]) / scale
    return points - np.outer(points @ n + d, n)


def object_truth(sit, plane: Sequence[float], centroids: dict[int, Sequence[float]]) -> dict[int, int]:
    """Perceived object index -> the scene object (position in ``Scene.objects``, 0 the target) it
    is, or -1 when no scene object's centre is within :data:`MATCH_RADIUS` in the table plane.

    Parameters
    ----------
    sit : services.simulator.scenario.Situation
    plane : 4 floats
        Perception's table plane in the camera frame.
    centroids : dict index -> 3 floats
        Perception's object centroids in the camera frame, metres.
    """
    cam = sit.scene.camera
    centres = _in_plane(cam.world_to_camera(np.stack([o.position for o in sit.scene.objects])), plane)
    out = {}
    for index, c in centroids.items():
        dist = np.linalg.norm(centres - _in_plane(np.asarray(c, float)[None], plane), axis=1)
        k = int(np.argmin(dist))
        out[int(index)] = k if dist[k] <= MATCH_RADIUS else -1
    return out


class SceneListener:
    """Keeps, per situation, perception's plane and object centroids and clustering's newest objects.

    Parameters
    ----------
    session : zenoh.Session
        Allowed to read ``features/object`` and ``percepts/clusters``.
    keys : Keys
    """

    def __init__(self, session: zenoh.Session, keys: Keys):
        self._lock = threading.Lock()
        self.features: dict[str, tuple[list[float], dict[int, list[float]]]] = {}
        self.objects: dict[str, tuple[int, list[dict]]] = {}  # situation -> (revision, objects)
        self._subs = [session.declare_subscriber(keys.object_features, self._on_features),
                      session.declare_subscriber(keys.clusters, self._on_clusters)]

    @staticmethod
    def _decoded(cls, sample: zenoh.Sample):
        """The sample's message, or None (logged) when it breaks the contract."""
        try:
            return decode(cls, sample.payload.to_bytes())
        except ContractError as exc:
            log.error("bad %s message on %s: %s", cls.__name__, sample.key_expr, exc)
            return None

    def _on_features(self, sample: zenoh.Sample) -> None:
        if (f := self._decoded(ObjectFeatures, sample)) is None:
            return
        with self._lock:
            self.features[f.situation] = (list(f.plane), {o.index: list(o.centroid) for o in f.objects})

    def _keep(self, situation: str, revision: int, objects: list[dict] | None) -> None:
        if objects is None:
            return
        kept = self.objects.get(situation)
        if kept is None or revision > kept[0]:
            self.objects[situation] = (revision, [dict(o) for o in objects])

    def _on_clusters(self, sample: zenoh.Sample) -> None:
        if (c := self._decoded(PerceptClusters, sample)) is None:
            return
        with self._lock:
            self._keep(c.situation, c.revision, c.objects)
            for sid, objects in c.relabeled_objects.items():
                self._keep(sid, c.revision, objects)

    def clustered(self, situation: str) -> bool:
        with self._lock:
            return situation in self.objects and situation in self.features

    def scene(self, situation: str) -> tuple[list[dict], list[float] | None, dict[int, list[float]]]:
        """(clustering's objects, perception's plane, centroids) of a situation; empty when not heard."""
        with self._lock:
            objects = self.objects.get(situation, (0, []))[1]
            plane, centroids = self.features.get(situation, (None, {}))
        return objects, plane, centroids

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def play_new_scenes(driver, listener: SceneListener, indices: Sequence[int], timeout: float,
                    stop: threading.Event) -> list[int]:
    """Publish each new scene's cloud and joint stream, no instruction, until clustering has its
    objects (published once more after ``timeout`` s); the indices that got them."""
    done = []
    for index in indices:
        sid = driver.scenario[index].situation
        for _attempt in range(2):
            driver.publish_situation(index, utterance=False)
            deadline = time.monotonic() + timeout
            while not listener.clustered(sid) and time.monotonic() < deadline and not stop.is_set():
                time.sleep(0.05)
            if listener.clustered(sid) or stop.is_set():
                break
            log.warning("new scene %s not clustered after %.0f s; publishing it again", sid, timeout)
        if stop.is_set():
            break
        if listener.clustered(sid):
            done.append(index)
    return done


def interpret_in_scene(session: zenoh.Session, keys: Keys, text: str, situation: str, timeout: float = 10.0) -> dict:
    """``grounding/interpret?text=TEXT;situation=ID`` (contract v2): the Interpretation with ``referent``."""
    selector = f"{keys.interpret}?text={quote(text, safe='')};situation={quote(situation, safe='')}"
    for r in session.get(selector, timeout=timeout):
        if r.ok is not None:
            return Interpretation.from_wire(unpackb(r.ok.payload.to_bytes())).to_wire()
        raise LookupError(f"grounding refused {selector!r}: {unpackb(r.err.payload.to_bytes())}")
    raise LookupError(f"grounding did not answer {selector!r}")


def _resolution(session, keys, scenario, listener, indices: Sequence[int], majority: dict[str, str]) -> dict:
    right = unresolved = action_right = asked = 0
    for i in indices:
        sit = scenario[i]
        objects, plane, centroids = listener.scene(sit.situation)
        if not objects or plane is None:
            continue
        on = object_truth(sit, plane, centroids)
        answer = interpret_in_scene(session, keys, sit.text, sit.situation)
        asked += 1
        k = answer["referent"]["object"]
        unresolved += k is None
        right += k is not None and on.get(k, -1) == 0
        a = answer["action"]["percept"]
        action_right += a is not None and majority.get(a) == sit.truth["action"]
    return {"scenes": len(indices), "asked": asked, "referent_right": right, "unresolved": unresolved,
            "action_right": action_right}


def evaluate_scenes(session: zenoh.Session, keys: Keys, scenario, report, mappings: dict,
                    listener: SceneListener, new_scenes: Sequence[int]) -> dict:
    """The demo's result (the keys of :func:`deploy.demo.evaluate`) with the truth per object, and
    ``referents``: the resolution of the played scenes' and of the new scenes' instructions."""
    from deploy.demo import score_played
    from experiments.scoring import majority_concepts

    played = [scenario[int(sid.rsplit("-", 1)[1])] for sid in report.situations]
    percepts, truth, target = {}, {}, {}
    for sit in played:
        sid = sit.situation
        objects, plane, centroids = listener.scene(sid)
        on = object_truth(sit, plane, centroids) if plane is not None else {}
        own = []
        for o in objects:
            k = on.get(int(o["index"]), -1)
            if k >= 0:
                percepts[f"{sid}#{o['index']}"] = list(o["percepts"])
                truth[f"{sid}#{o['index']}"] = sit.object_truth[k]
            if k == 0:
                own += list(o["percepts"])
        action = [p for p in report.percepts.get(sid, []) if p.startswith("action:")]
        percepts[f"{sid}#action"], truth[f"{sid}#action"] = action, {"action": sit.truth["action"]}
        target[sid] = own + action
    matched = sum(1 for k in percepts if not k.endswith("#action"))
    whole = sum(1 for s in played if len(listener.scene(s.situation)[0]) == scenario.objects)
    majority = majority_concepts(percepts, truth)
    result = score_played(session, keys, played, report, mappings, majority, target)
    return {**result, "objects": scenario.objects, "scenes_with_every_object": whole, "objects_matched": matched,
            "referents": {"played": _resolution(session, keys, scenario, listener, [s.index for s in played], majority),
                          "new": _resolution(session, keys, scenario, listener, new_scenes, majority)}}


def print_referents(result: dict) -> None:
    """The referent lines of the demo's report."""
    print(f"\n{result['objects']} objects per scene; clustering published all {result['objects']} in "
          f"{result['scenes_with_every_object']} of {result['situations_played']} scenes; "
          f"{result['objects_matched']} perceived objects told apart as scene objects")
    for name, what in (("played", "played scenes"), ("new", "new scenes (never seen with their instruction)")):
        r = result["referents"][name]
        if not r["scenes"]:
            continue
        print(f"referent resolution, {what}: {r['referent_right']} of {r['asked']} instructions resolved to the "
              f"right object ({r['unresolved']} unresolved), action right in {r['action_right']}")
