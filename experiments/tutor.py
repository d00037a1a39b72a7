"""A simulated tutor who gives feedback (contract v2's Feedback) on a share of the situations.

On each situation it picks (a seeded share of them), after the robot has learned it, the tutor
looks at what the robot understood and corrects the first content word of the instruction whose
mapping is wrong or missing: it confirms the word's percept in this situation (the percept of the
word's modality the robot perceived here; what a tutor pointing at the object, or at the robot's
movement, names). It only ever says what is true of the situation in front of it; the learner
applies it with :meth:`CrossSituationalLearner.feedback`, as the grounding service does with a
Feedback message.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.simulator.scenario import AUXILIARY, Situation


class SimulatedTutor:
    """Feedback on ``share`` of the situations.

    Parameters
    ----------
    share : float
        Fraction of the situations the tutor speaks on (each with probability ``share``, seeded).
    seed : int

    Attributes
    ----------
    given : int
        Feedback given so far.
    """

    def __init__(self, share: float, seed: int):
        self.share = float(share)
        self._rng = np.random.default_rng([seed, 31])
        self.given = 0

    def __call__(self, sit: Situation, percepts: Sequence[str], learners: dict) -> None:
        """After ``sit`` was learned with ``percepts``: perhaps correct one word, in every learner."""
        if self._rng.random() >= self.share:
            return
        first = next(iter(learners.values()))
        words = first.mappings()["words"]
        for unit, concept in zip(sit.units, sit.concepts):
            if concept == AUXILIARY:
                continue
            modality = concept.partition(":")[0]
            here = [p for p in percepts if p.partition(":")[0] == modality]
            if len(here) != 1:
                continue
            if words.get(unit, {}).get("percept") != here[0]:
                for learner in learners.values():
                    learner.feedback(sit.situation, unit, here, True)
                self.given += 1
                return
