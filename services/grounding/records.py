"""The grounding engine's records: what it keeps per situation and what one grounding yields."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Contribution:
    """The evidence one situation gave (refined mode), kept so that a relabel can take it back.

    Attributes
    ----------
    units : ndarray of int, shape (k,)
        The units credited (each member of a phrase gets its phrase's share).
    weights : ndarray of float, shape (k, n_percepts)
        The evidence each unit got for each of the situation's percepts.
    null : ndarray of float, shape (n_percepts,)
        The null word's evidence for each percept.
    """

    units: np.ndarray
    weights: np.ndarray
    null: np.ndarray


@dataclass
class SituationRecord:
    """One learned situation.

    Attributes
    ----------
    raw : list of int
        Its units as heard, in order (repeats kept).
    percepts : list of int
        Its percepts (distinct, in arrival order).
    contribution : Contribution or None
        Its evidence (refined mode; None in paper mode or when it had no word or no percept).
    """

    raw: list[int]
    percepts: list[int]
    contribution: Contribution | None = None


@dataclass(frozen=True)
class RankCache:
    """Tie-break ranks of the names, valid while the numbers of units and percepts are these.

    Attributes
    ----------
    n_units, n_percepts : int
    unit_rank : ndarray of int, shape (n_units,)
        Each unit's position in name order.
    percept_rank : ndarray of int, shape (n_percepts,)
    units_by_name : ndarray of int, shape (n_units,)
        Unit indices in name order (the inverse permutation of ``unit_rank``).
    percepts_by_name : ndarray of int, shape (n_percepts,)
    """

    n_units: int
    n_percepts: int
    unit_rank: np.ndarray
    percept_rank: np.ndarray
    units_by_name: np.ndarray
    percepts_by_name: np.ndarray


@dataclass(frozen=True)
class Grounding:
    """One selection over every unit and percept.

    Attributes
    ----------
    w2p : ndarray of int, shape (n_units,)
        Each unit's percept, -1 where none.
    rounds : ndarray of int, shape (n_units,)
        The round of the word -> percept pass the unit grounded in, -1 where none.
    p2w : ndarray of int, shape (n_percepts,)
        Each percept's word, -1 where none.
    auxiliary : ndarray of bool, shape (n_units,)
        Algorithm 2's auxiliary words.
    nonreferential : ndarray of bool, shape (n_units,)
        The refined mode's non-referential words (never auxiliary as well).
    visible : ndarray of bool, shape (n_units,)
        Units heard and not a non-head member of a phrase.
    phrases : dict of int -> tuple of int
        Phrase head -> its units (:meth:`PhraseLearner.chains`).
    one_shot : dict of int -> float
        The units grounded by mutual exclusivity (:mod:`services.grounding.one_shot`) -> their
        confidence.
    senses : dict of int -> list of int
        Homonyms: word -> its further senses (:meth:`RefinedStrategy.senses`).
    """

    w2p: np.ndarray
    rounds: np.ndarray
    p2w: np.ndarray
    auxiliary: np.ndarray
    nonreferential: np.ndarray
    visible: np.ndarray
    phrases: dict
    one_shot: dict = field(default_factory=dict)
    senses: dict = field(default_factory=dict)
