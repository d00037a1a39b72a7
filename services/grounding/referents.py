"""Which object of a scene an instruction means, and which action it asks for.

Pure functions over an instruction's interpretation (the learner's ``interpret``: one entry per
unit, ``{"token", "percept", "auxiliary", "confidence"}``) and a scene's objects as clustering
publishes them (contract v2's PerceptClusters ``objects``: ``{"index", "percepts"}``).

An object's **score** is the share of the instruction's object words (units grounded in a shape or
colour percept), weighted by their confidence, whose percept the object shows:
``sum_w c_w [p_w in object] / sum_w c_w``. "the red cup" on a table with a red cup, a red box and a
white cup scores 1 for the red cup and about 0.5 for the others. The **referent** is the best
scoring object, with confidence ``best - second best`` (the best score alone when the scene has one
object): 0 when two objects explain the words equally well (the instruction does not tell them
apart, or no object word is grounded yet), so that a caller can tell a resolved instruction from a
guess. No object scores above 0: no referent.

The **action** is the percept of the instruction's action word (a unit grounded in an ``action:``
percept; of several, the most confident) with its confidence: what the robot is asked to do, which
the scene has not shown yet.
"""
from __future__ import annotations

from collections.abc import Sequence

OBJECT_MODALITIES = ("shape", "color")
ACTION_MODALITY = "action"


def _modality(percept: str) -> str:
    return percept.partition(":")[0]


def object_words(grounded: Sequence[dict]) -> list[tuple[str, float]]:
    """(percept, confidence) of every unit grounded in a shape or colour percept."""
    return [(g["percept"], float(g.get("confidence", 1.0))) for g in grounded
            if not g.get("auxiliary") and g.get("percept") and _modality(g["percept"]) in OBJECT_MODALITIES]


def object_scores(grounded: Sequence[dict], objects: Sequence[dict]) -> list[float]:
    """Per object (in the given order), the confidence-weighted share of the object words it explains.

    Parameters
    ----------
    grounded : sequence of dict
        The interpretation's ``grounded`` list.
    objects : sequence of dict
        ``{"index": int, "percepts": [str]}`` per object.

    Returns
    -------
    scores : list of float
        In [0, 1]; all 0 when no unit is grounded in an object percept.
    """
    words = object_words(grounded)
    total = sum(c for _, c in words)
    if total <= 0:
        return [0.0] * len(objects)
    return [sum(c for p, c in words if p in set(o["percepts"])) / total for o in objects]


def resolve_referent(grounded: Sequence[dict], objects: Sequence[dict]) -> dict:
    """The object the instruction means (module doc).

    Returns
    -------
    referent : dict
        ``{"object": index or None, "confidence": float in [0, 1], "candidates": [{"object": index,
        "score": float}, ...]}``, candidates best first (ties in index order).
    """
    scores = object_scores(grounded, objects)
    ranked = sorted(zip(objects, scores), key=lambda os: (-os[1], os[0]["index"]))
    candidates = [{"object": int(o["index"]), "score": round(float(s), 6)} for o, s in ranked]
    if not ranked or ranked[0][1] <= 0:
        return {"object": None, "confidence": 0.0, "candidates": candidates}
    second = ranked[1][1] if len(ranked) > 1 else 0.0
    return {"object": int(ranked[0][0]["index"]), "confidence": round(float(ranked[0][1] - second), 6),
            "candidates": candidates}


def resolve_action(grounded: Sequence[dict]) -> dict:
    """``{"percept": the most confident action word's percept or None, "confidence": float}``."""
    actions = [(float(g.get("confidence", 1.0)), g["percept"]) for g in grounded
               if not g.get("auxiliary") and g.get("percept") and _modality(g["percept"]) == ACTION_MODALITY]
    if not actions:
        return {"percept": None, "confidence": 0.0}
    confidence, percept = max(actions, key=lambda cp: cp[0])
    return {"percept": percept, "confidence": round(confidence, 6)}


def resolve(grounded: Sequence[dict], objects: Sequence[dict]) -> dict:
    """``{"referent": resolve_referent(...), "action": resolve_action(...)}``: contract v2's
    Interpretation fields for an instruction resolved against a scene."""
    return {"referent": resolve_referent(grounded, objects), "action": resolve_action(grounded)}
