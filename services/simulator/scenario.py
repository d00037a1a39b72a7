"""The paper's scenario: every shape x colour x action combination once, as seeded situations.

Roesler (2020) places one object on a table in front of the robot, says an instruction and has
the robot carry the action out — 5 shapes x 5 colours x 5 actions = 125 situations. Here each
situation gets a rendered RGB-D frame (:mod:`.render`), a teleoperated joint stream
(:mod:`.trajectories`), an instruction drawn from the paper's synonyms (:mod:`.vocabulary`) and
its ground truth: the three concepts and the concept of every word unit of the instruction.

With ``objects=K`` > 1 every scene has K objects side by side on the table: the one the instruction
names and does the action on (the *target*, the situation's ``shape`` and ``color``) and K - 1 others,
each a shape x colour combination other than the target's and each other's; the targets run
through the 125 combinations (in a new seeded order every 125 situations) for ``count`` situations.
``objects=1`` is the paper's scenario, the same situations bit for bit.

Everything is derived from ``(seed, index)`` alone, so situation 17 of seed 0 is the same
whether it is generated first, last or on its own, in any process.

Concepts are written ``"<modality>:<name>"`` with the modalities of the percepts
(``shape:cup``, ``color:red``, ``action:lift up``); the units that name no percept (``the``,
``please``) have the concept ``"auxiliary"``.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from common.messages import JointSamples, PointCloud, Utterance
from services.simulator import models, render, trajectories, vocabulary
from services.simulator.scene import COLORS, Scene, place_side_by_side, sample_scene

SHAPES = models.SHAPES
ACTIONS = trajectories.ACTIONS
AUXILIARY = "auxiliary"
FRAME = "head_rgbd_sensor_rgb_frame"  # the HSR's name for its head camera's optical frame

# Independent random streams of one situation.
_SCENE, _TRAJECTORY, _UTTERANCE, _OTHERS = 0, 1, 2, 3
MAX_OBJECTS = 4


@dataclass(frozen=True)
class Situation:
    """One interaction of the scenario.

    Attributes
    ----------
    situation : str
        The contract's join key, e.g. ``"sim0-017"`` (seed 0, situation 17).
    index : int
        Position in the scenario's presentation order, 0–124.
    shape, color, action : str
        The true concepts.
    scene : Scene
        What the camera sees (render it with :meth:`frame`).
    trajectory : trajectories.Trajectory
        The joint stream of the action.
    text : str
        The instruction as spoken.
    units : tuple of str
        The instruction's word units (multi-word synonyms such as ``"lift up"`` are one unit).
    concepts : tuple of str
        The concept of each unit (``"shape:cup"``, ..., or ``"auxiliary"``).
    others : tuple of (str, str)
        Shape and colour of the scene's other objects (none in the paper's scenario), in
        :attr:`Scene.objects` order after the target.
    """

    situation: str
    index: int
    shape: str
    color: str
    action: str
    scene: Scene
    trajectory: trajectories.Trajectory
    text: str
    units: tuple[str, ...]
    concepts: tuple[str, ...]
    others: tuple[tuple[str, str], ...] = ()

    @property
    def truth(self) -> dict[str, str]:
        """Modality -> true concept of this situation's percepts (the target's shape and colour)."""
        return {"shape": f"shape:{self.shape}", "color": f"color:{self.color}", "action": f"action:{self.action}"}

    @property
    def object_truth(self) -> list[dict[str, str]]:
        """Per object on the table, in :attr:`Scene.objects` order (the target first): modality -> concept."""
        return [{"shape": f"shape:{sh}", "color": f"color:{c}"} for sh, c in ((self.shape, self.color),) + self.others]

    def frame(self) -> render.Frame:
        """Render the camera frame (about 0.2 s)."""
        return render.render(self.scene)

    def cloud_message(self, frame: render.Frame | None = None, stamp: float = 0.0) -> PointCloud:
        """The frame as the contract's PointCloud (rendered now unless ``frame`` is given)."""
        frame = frame if frame is not None else self.frame()
        return PointCloud(situation=self.situation, points=frame.points, width=frame.width, height=frame.height,
                          colors=frame.colors, stamp=stamp, frame=FRAME, viewpoint=[0.0, 0.0, 0.0])

    def joint_messages(self, chunk_seconds: float = 1.0, t0: float = 0.0) -> list[JointSamples]:
        """The joint stream as JointSamples chunks, ``seq`` 0, 1, ... in time order, the last one marked ``end``."""
        traj = self.trajectory
        shifted = trajectories.Trajectory(traj.action, traj.t + t0, traj.channels, traj.subaction, traj.subactions,
                                          traj.motion + t0)
        return [JointSamples(situation=self.situation, t=c["t"], channels=c["channels"], seq=c["seq"], end=c["end"],
                             subaction=c["subaction"])
                for c in trajectories.split_into_chunks(shifted, chunk_seconds)]

    def utterance_message(self) -> Utterance:
        """The instruction as raw text (no front-end tokens: the learner finds the phrases itself)."""
        return Utterance(situation=self.situation, text=self.text)


def combinations() -> list[tuple[str, str, str]]:
    """All 125 (shape, colour, action) triples in canonical order."""
    return list(itertools.product(SHAPES, COLORS, ACTIONS))


def _rng(seed: int, index: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([seed, index, stream])


def concept_name(concept: tuple[str, str | None]) -> str:
    """A vocabulary concept ``(modality, name)`` as ``"modality:name"``; auxiliary -> ``"auxiliary"``."""
    return AUXILIARY if concept == vocabulary.AUXILIARY else f"{concept[0]}:{concept[1]}"


def _utterance(shape: str, color: str, action: str, seed: int, index: int, fill: dict[str, str] | None = None):
    """Text, units and unit concepts of one instruction: the frame drawn from the situation's own
    stream, the words those of ``fill`` (slot -> word) or else drawn from it too."""
    own_seed = int(np.random.SeedSequence([seed, index, _UTTERANCE]).generate_state(1)[0])
    combination = vocabulary.Combination(shape, color, action)
    sentence = vocabulary.SentenceGenerator(own_seed).sentence(combination, fill)
    # each unit means its slot's concept (a homonym means what its slot says here)
    slot_concepts = dict(combination.concepts())
    concepts = tuple(concept_name((slot, slot_concepts[slot]) if slot in slot_concepts else vocabulary.AUXILIARY)
                     for slot in sentence.slots)
    return sentence.text, tuple(sentence.tokens), concepts


def _others(shape: str, color: str, k: int, rng: np.random.Generator) -> list[tuple[str, str]]:
    """``k`` (shape, colour) pairs, none the target's and no two alike."""
    pairs = [(sh, c) for sh in SHAPES for c in COLORS if (sh, c) != (shape, color)]
    return [pairs[i] for i in rng.choice(len(pairs), size=k, replace=False)]


@dataclass
class Scenario:
    """The situations of the paper's scenario, in a seeded presentation order.

    Parameters
    ----------
    seed : int
        Fixes the order, every scene, trajectory and instruction.
    prefix : str, optional
        Situation ID prefix; default ``f"sim{seed}-"`` (``f"sim{seed}x{objects}-"`` with several objects).
    vocabulary : str, default "reconstructed"
        The tutor's words (:data:`services.simulator.vocabulary.VOCABULARIES`); scenes and
        trajectories do not depend on it. A vocabulary that fixes its word counts (``paper``)
        needs the 125 situations.
    objects : int
        Objects on the table in every scene, 1 to :data:`MAX_OBJECTS` (module doc).
    count : int, optional
        Situations; default 125 (every combination once). With one object it must be 125.
    """

    seed: int = 0
    prefix: str | None = None
    vocabulary: str = vocabulary.DEFAULT_VOCABULARY
    objects: int = 1
    count: int | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self):
        if not 1 <= self.objects <= MAX_OBJECTS:
            raise ValueError(f"objects: {self.objects}, expected 1 to {MAX_OBJECTS}")
        n = len(combinations())
        if self.count is None:
            self.count = n
        if self.count < 1 or (self.objects == 1 and self.count != n):
            raise ValueError(f"count: {self.count}; " + ("one object per scene is the paper's 125 situations"
                                                        if self.objects == 1 else "expected at least 1"))
        if self.prefix is None:
            self.prefix = f"sim{self.seed}-" if self.objects == 1 else f"sim{self.seed}x{self.objects}-"
        if self.vocabulary not in vocabulary.VOCABULARIES:
            raise ValueError(f"unknown vocabulary {self.vocabulary!r}; one of {sorted(vocabulary.VOCABULARIES)}")
        if vocabulary.VOCABULARIES[self.vocabulary].counted and self.count != n:
            raise ValueError(f"count: {self.count}; the {self.vocabulary!r} vocabulary counts its words "
                             f"for the {n} situations")

    @cached_property
    def _fills(self) -> list[dict[str, str]] | None:
        """Each situation's words when the vocabulary fixes their counts (else None: drawn per situation)."""
        vocab = vocabulary.VOCABULARIES[self.vocabulary]
        if not vocab.counted:
            return None
        return vocab.assign([vocabulary.Combination(*c) for c in self.order], self.seed)

    @cached_property
    def order(self) -> list[tuple[str, str, str]]:
        """The target combinations in presentation order (a new seeded order every 125)."""
        combos = combinations()
        out = []
        for cycle in range(-(-self.count // len(combos))):
            key = [self.seed, 125] if cycle == 0 else [self.seed, 125, cycle]
            out += [combos[i] for i in np.random.default_rng(key).permutation(len(combos))]
        return out[:self.count]

    def __len__(self) -> int:
        return len(self.order)

    def __getitem__(self, index: int) -> Situation:
        if not 0 <= index < len(self):
            raise IndexError(index)
        if index not in self._cache:
            shape, color, action = self.order[index]
            fill = None if self._fills is None else self._fills[index]
            text, units, concepts = _utterance(shape, color, action, self.seed, index, fill)
            scene = sample_scene(shape, color, _rng(self.seed, index, _SCENE))
            others = ()
            if self.objects > 1:
                rng = _rng(self.seed, index, _OTHERS)
                while True:  # four wide objects may not fit across the table: other objects then
                    others = tuple(_others(shape, color, self.objects - 1, rng))
                    try:
                        scene = place_side_by_side(scene, list(others), rng)
                        break
                    except ValueError:
                        continue
            self._cache[index] = Situation(
                situation=f"{self.prefix}{index:03d}",
                index=index,
                shape=shape,
                color=color,
                action=action,
                scene=scene,
                trajectory=trajectories.simulate_action(action, _rng(self.seed, index, _TRAJECTORY)),
                text=text,
                units=units,
                concepts=concepts,
                others=others,
            )
        return self._cache[index]

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def lexicon(self) -> dict[str, str]:
        """Every word unit that occurs in the scenario -> its concept (a homonym: its first
        sense in concept order; all of them are in :meth:`senses`)."""
        return {w: cs[0] for w, cs in self.senses().items()}

    def senses(self) -> dict[str, tuple[str, ...]]:
        """Every word unit that occurs in the scenario -> the concepts it is said for, in the
        vocabulary's concept order (more than one for a homonym).

        Raises
        ------
        ValueError
            A unit is said for two concepts and the vocabulary has no such homonym.
        """
        known = vocabulary.VOCABULARIES[self.vocabulary].senses()
        said: dict[str, set[str]] = {}
        for sit in self:
            for unit, concept in zip(sit.units, sit.concepts):
                said.setdefault(unit, set()).add(concept)
        out = {}
        for unit, concepts in said.items():
            order = [concept_name(c) for c in known.get(unit, ())]
            if len(concepts) > 1 and not concepts <= set(order):
                raise ValueError(f"unit {unit!r} names two concepts: {sorted(concepts)}")
            out[unit] = tuple(sorted(concepts, key=lambda c: order.index(c) if c in order else len(order)))
        return out
