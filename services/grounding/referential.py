"""Learning from scenes with several objects: the words of a situation refer to one object among several.

Cross-situational learning's classic case (the instruction "lift up the red cup" with a red cup, a
white box and a yellow book in view). Fed the union of every object's percepts, the learner must
find the target's percepts among the distractors' by co-occurrence alone, and its auxiliary rule
(a word more frequent than twice the most frequent percept) weakens, since each percept is seen in
more situations. :class:`SceneLearner` wraps a :class:`~services.grounding.engine.CrossSituationalLearner`
and gives it, for each situation, the percepts of the object the words best explain
(:func:`services.grounding.referents.resolve_referent` over what the learner has grounded so far)
and the action; while no object stands out (nothing grounded yet, or a tie), the union.
Every ``revisit`` situations it resolves every earlier scene again with what it knows now and
relabels the learner's record of those whose object changed (``relabel`` updates only that
situation's counts), so that the early scenes, learned from the union, are re-read once the words
are grounded.

A situation with at most one object is passed through untouched (its flat percepts, as given)
and not kept, so one-object scenes learn exactly as without this wrapper and cost it nothing.

**Tutor feedback** naming an object of a scene (contract v2's Feedback ``object``) is a confirmation
or rejection of the word's mapping to that object's percepts, whichever object the scene was
learned from. A confirmation also tells the referent (the words of a situation name one object):
the scene is learned from that object from then on (pinned: revisits keep it). A rejection does
not move the scene (the word may be one that names no object); the learner records it against the
object's percepts, which it is given as perceived in the situation although the scene was learned
from another object.

Its choices depend only on the learner's state and on the order of the calls, so replaying the
same calls (the grounding service's situation log) from the same state (:meth:`SceneLearner.get_state`
beside the learner's) makes the same choices.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from services.grounding.referents import resolve_referent


@dataclass
class Scene:
    """What the wrapper keeps of one learned situation."""

    percepts: list[str]
    objects: list[dict] | None
    action: str | None
    text: str | None
    tokens: list[str] | None
    chosen: int | None = None  # position in ``objects`` of the object learned from; None: the union
    pinned: int | None = None  # position of the object a tutor's confirmation named: always the chosen one


class SceneLearner:
    """Resolve each multi-object situation's referent before learning it (module doc).

    Parameters
    ----------
    learner : CrossSituationalLearner or PooledLearner
        Anything with ``partial_fit``, ``relabel``, ``interpret``, ``mappings`` and ``in``.
    min_confidence : float
        A referent is learned from alone when its confidence (best minus second best object
        score, :mod:`services.grounding.referents`) reaches this; below, the union.
    revisit : int
        Resolve every earlier multi-object scene again every this many situations (0: never).
    resolve : bool
        False learns every scene from the union of its objects' percepts (the plain learner).
    """

    def __init__(self, learner, *, min_confidence: float = 0.25, revisit: int = 25, resolve: bool = True):
        self.learner = learner
        self.min_confidence = float(min_confidence)
        self.revisit_every = int(revisit)
        self.resolve = bool(resolve)
        self.scenes: dict[str, Scene] = {}  # the multi-object situations learned
        self._since = 0

    def _choose(self, scene: Scene) -> int | None:
        if scene.pinned is not None:
            return scene.pinned
        if not self.resolve or not scene.objects or len(scene.objects) < 2:
            return None
        grounded = self.learner.interpret(text=scene.text, tokens=scene.tokens)["grounded"]
        positioned = [{"index": k, "percepts": o["percepts"]} for k, o in enumerate(scene.objects)]
        ref = resolve_referent(grounded, positioned)
        return ref["object"] if ref["object"] is not None and ref["confidence"] >= self.min_confidence else None

    @staticmethod
    def _learned(scene: Scene) -> list[str]:
        if scene.chosen is None:
            return list(scene.percepts)
        own = list(scene.objects[scene.chosen]["percepts"])
        return own + ([scene.action] if scene.action else [])

    def partial_fit(self, situation: str, percepts: Sequence[str], *, objects: Sequence[dict] | None = None,
                    action: str | None = None, text: str | None = None,
                    tokens: Sequence[str] | None = None) -> bool:
        """Learn one situation (``objects``/``action``: contract v2's PerceptClusters fields; None
        for a version-1 message, learned from ``percepts``). Returns False for a repeat."""
        situation = str(situation)
        if situation in self.learner:
            return False
        scene = None
        if objects is not None and len(objects) > 1:
            scene = Scene(list(percepts), [dict(o) for o in objects], action, text,
                          list(tokens) if tokens is not None else None)
            scene.chosen = self._choose(scene)
        if not self.learner.partial_fit(situation, percepts if scene is None else self._learned(scene),
                                        text=text, tokens=tokens):
            return False
        if scene is not None:
            self.scenes[situation] = scene
        self._since += 1
        if self.revisit_every and self._since >= self.revisit_every:
            self.revisit()
        return True

    def relabel(self, situation: str, percepts: Sequence[str], objects: Sequence[dict] | None = None) -> bool:
        """An earlier situation's new percepts (and objects, when the message has them)."""
        scene = self.scenes.get(str(situation))
        if scene is None:
            return self.learner.relabel(situation, percepts)
        scene.percepts = list(percepts)
        if objects is not None:
            scene.objects = [dict(o) for o in objects]
        scene.action = next((p for p in percepts if p.startswith("action:")), None)
        if scene.chosen is not None and (not scene.objects or scene.chosen >= len(scene.objects)):
            scene.chosen = None
        if scene.pinned is not None and (not scene.objects or scene.pinned >= len(scene.objects)):
            scene.pinned = None
        return self.learner.relabel(situation, self._learned(scene))

    def revisit(self) -> int:
        """Resolve every multi-object scene again; relabel those whose object changed. Returns how many."""
        self._since = 0
        if not self.resolve:
            return 0
        # Every choice from the same grounding first (a relabel invalidates it), then the relabels.
        changed = [(sid, c) for sid, scene in self.scenes.items()
                   if scene.objects and len(scene.objects) > 1 and (c := self._choose(scene)) != scene.chosen]
        for sid, chosen in changed:
            self.scenes[sid].chosen = chosen
            self.learner.relabel(sid, self._learned(self.scenes[sid]))
        return len(changed)

    def get_state(self) -> dict:
        """The wrapper's own state as plain msgpack-able types (the learner's is its own)."""
        return {"min_confidence": self.min_confidence, "revisit": self.revisit_every, "resolve": self.resolve,
                "since": self._since,
                "scenes": [[sid, s.percepts, s.objects, s.action, s.text, s.tokens, s.chosen, s.pinned]
                           for sid, s in self.scenes.items()]}

    @classmethod
    def from_state(cls, state: dict | None, learner, **params) -> SceneLearner:
        """A wrapper around ``learner`` from :meth:`get_state` (None: a new one made with ``params``,
        for a learner whose state predates the wrapper's)."""
        if state is None:
            return cls(learner, **params)
        self = cls(learner, min_confidence=state["min_confidence"], revisit=state["revisit"], resolve=state["resolve"])
        self._since = int(state["since"])
        self.scenes = {}
        for sid, p, objs, action, text, tokens, chosen, *pinned in state["scenes"]:  # no pinned: older state
            pinned = pinned[0] if pinned else None
            self.scenes[str(sid)] = Scene(list(p), [dict(o) for o in objs] if objs is not None else None, action,
                                          text, list(tokens) if tokens is not None else None,
                                          None if chosen is None else int(chosen),
                                          None if pinned is None else int(pinned))
        return self

    # The rest of the learner's interface, read through.
    def mappings(self) -> dict:
        return self.learner.mappings()

    def interpret(self, text: str | None = None, tokens: Sequence[str] | None = None) -> dict:
        return self.learner.interpret(text=text, tokens=tokens)

    def feedback(self, situation: str, word: str, percepts: Sequence[str], correct: bool,
                 object: int | None = None) -> bool:
        """Tutor feedback: ``word`` means (``correct``) or does not mean ``percepts``, or the object
        whose ``index`` is ``object`` (module doc). A situation learned without a scene: the
        learner's own feedback. Returns False, with no change, when the learner does not take it
        (the word not heard there, the object not in the scene, a percept not perceived)."""
        scene = self.scenes.get(str(situation))
        if scene is None or not scene.objects:
            return self.learner.feedback(situation, word, percepts, correct)
        if object is not None:
            k = next((pos for pos, o in enumerate(scene.objects) if int(o["index"]) == int(object)), None)
            if k is None:
                return False
            percepts = list(scene.objects[k]["percepts"])
        else:  # a percept: it names the object that shows it, when only one does
            holders = [pos for pos, o in enumerate(scene.objects) if set(percepts) & set(o["percepts"])]
            k = holders[0] if len(holders) == 1 else None
        if not correct:
            return self.learner.feedback(situation, word, percepts, False, perceived=scene.percepts)
        if k is None or k == scene.chosen:
            applied = self.learner.feedback(situation, word, percepts, True)
            if applied and k is not None:
                scene.pinned = k
            return applied
        # The confirmed object becomes the scene's referent; undone when the learner refuses the
        # feedback (the word not heard there), so that a refused feedback changes nothing.
        before = (scene.chosen, scene.pinned)
        scene.chosen = scene.pinned = k
        self.learner.relabel(situation, self._learned(scene))
        if self.learner.feedback(situation, word, percepts, True):
            return True
        scene.chosen, scene.pinned = before
        self.learner.relabel(situation, self._learned(scene))
        return False
