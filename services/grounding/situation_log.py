"""The grounding service's situation log: what a record keeps, and replaying a record into the learner.

Every change of the learner is one record of :class:`~services.grounding.store.GroundingStore`'s
log (``learn``, ``relabel``, ``feedback``, ``scenes``); on recovery the records after the last
snapshot are replayed in order through :func:`apply_record`, which makes the same calls the service
made, so the recovered learner, scene book and referent choices are the ones it had.
"""

from __future__ import annotations

from services.grounding.engine import CrossSituationalLearner
from services.grounding.referential import SceneLearner
from services.grounding.scene_book import SceneBook


def scene_fields(objects: list[dict] | None, action: str | None) -> dict:
    """What a log record keeps of a situation's objects: only a scene of several objects has any
    (one object is learned from the flat percepts, and its records stay as they were)."""
    if objects is None or len(objects) < 2:
        return {}
    return {"objects": [{"index": int(o["index"]), "percepts": list(o["percepts"])} for o in objects],
            "action": action}


def feedback_record(situation: str, word: str, percepts: list[str], correct: bool, revision: int,
                    object: int | None = None) -> dict:
    """The log record of a Feedback the learner took (``object``: the object index it named, if any)."""
    record = {"op": "feedback", "situation": situation, "word": word, "percepts": list(percepts),
              "correct": bool(correct), "revision": int(revision)}
    if object is not None:
        record["object"] = int(object)
    return record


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
        named = {"object": record["object"]} if "object" in record else {}  # older records: percepts only
        learner.feedback(record["situation"], record["word"], record["percepts"], record["correct"], **named)
    else:
        raise ValueError(f"unknown log record {record['op']!r}")
