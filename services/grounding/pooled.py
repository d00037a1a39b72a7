"""A fleet's lexicons: one learner pooled over every robot's situations, and each robot's own.

The grounding service serving several namespaces (``--namespaces``) names situations
``<namespace>:<situation>`` (:func:`common.namespaces.qualify`). :class:`PooledLearner` takes them
as the grounding node takes a single learner (``partial_fit``, ``relabel``, ``in``, state): the
pooled learner learns every situation, the robot's own learner the robot's situations under their
own names. The pooled lexicon is the one the robots share; a robot's own is what it would have
learned alone (a robot's keys answer it, with its own situation count, as a one-robot service
does; see docs/scaling.md).
"""

from __future__ import annotations

from collections.abc import Sequence

from common.namespaces import split
from services.grounding.engine import CrossSituationalLearner


class PooledLearner:
    """Pooled and per-namespace :class:`CrossSituationalLearner` s.

    Parameters
    ----------
    mode : {"refined", "paper"}
        The learners' mode.

    Attributes
    ----------
    pooled : CrossSituationalLearner
    own : dict of str -> CrossSituationalLearner
        Per namespace, made at its first situation.
    changed : set of str
        Namespaces whose own learner changed since :meth:`take_changed`.
    """

    def __init__(self, mode: str = "refined"):
        self.mode = mode
        self.pooled = CrossSituationalLearner(mode=mode)
        self.own: dict[str, CrossSituationalLearner] = {}
        self.changed: set[str] = set()

    @property
    def n_situations(self) -> int:
        return self.pooled.n_situations

    def __contains__(self, situation: object) -> bool:
        return situation in self.pooled

    def partial_fit(self, situation: str, percepts: Sequence[str], *, text: str | None = None,
                    tokens: Sequence[str] | None = None) -> bool:
        """Learn the qualified ``situation`` into the pooled learner and its namespace's own."""
        namespace, name = split(situation)
        if not self.pooled.partial_fit(situation, percepts, text=text, tokens=tokens):
            return False
        own = self.own.get(namespace)
        if own is None:
            own = self.own[namespace] = CrossSituationalLearner(mode=self.mode)
        own.partial_fit(name, percepts, text=text, tokens=tokens)
        self.changed.add(namespace)
        return True

    def relabel(self, situation: str, percepts: Sequence[str]) -> bool:
        """Relabel the qualified ``situation`` in both learners; True when either changed."""
        namespace, name = split(situation)
        changed = self.pooled.relabel(situation, percepts)
        own = self.own.get(namespace)
        if own is not None and name in own and own.relabel(name, percepts):
            self.changed.add(namespace)
            changed = True
        return changed

    def feedback(self, situation: str, word: str, percepts: Sequence[str], correct: bool,
                 perceived: Sequence[str] = ()) -> bool:
        """Tutor feedback on the qualified ``situation``, in both learners; True when the pooled
        one took it (:meth:`CrossSituationalLearner.feedback`)."""
        namespace, name = split(situation)
        if not self.pooled.feedback(situation, word, percepts, correct, perceived):
            return False
        own = self.own.get(namespace)
        if own is not None and own.feedback(name, word, percepts, correct, perceived):
            self.changed.add(namespace)
        return True

    def percepts_of(self, situation: str) -> list[str] | None:
        """The percepts the qualified ``situation`` has now (None when unknown)."""
        return self.pooled.percepts_of(situation)

    def interpret(self, text: str | None = None, tokens: Sequence[str] | None = None) -> dict:
        """An instruction grounded with the pooled lexicon (what resolves a robot's scenes'
        referents before they are learned: the fleet's knowledge, not the robot's alone)."""
        return self.pooled.interpret(text=text, tokens=tokens)

    def take_changed(self) -> set[str]:
        """The namespaces changed since the last call, and forget them."""
        out, self.changed = self.changed, set()
        return out

    def get_state(self) -> dict:
        return {"pooled": self.pooled.get_state(),
                "own": {ns: learner.get_state() for ns, learner in self.own.items()}}

    @classmethod
    def from_state(cls, state: dict) -> PooledLearner:
        """Raises ValueError for the state of a one-namespace service (no ``pooled`` learner)."""
        if "pooled" not in state:
            raise ValueError("this state directory holds a one-robot learner, not a fleet's: "
                             "give the fleet service its own --state-dir")
        self = cls.__new__(cls)
        self.pooled = CrossSituationalLearner.from_state(state["pooled"])
        self.mode = self.pooled.mode
        self.own = {str(ns): CrossSituationalLearner.from_state(s) for ns, s in state["own"].items()}
        self.changed = set(self.own)
        return self
