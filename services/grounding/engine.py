"""The cross-situational learner: online grounding of words (and phrases) in percept IDs.

One call per situation (:meth:`CrossSituationalLearner.partial_fit`) with the situation's words and
percepts; the mappings can be read after every call. After Roesler (2020):

- counts: word occurrences ``WO`` (situations a unit was heard in), percept occurrences ``PO``,
  word-percept co-occurrences ``WP`` (the percept-word table ``PW`` is its transpose);
- auxiliary words by Algorithm 2: a word heard in more than ``aux_factor * max(PO)`` situations
  (default twice as often as the most frequent percept) refers to nothing;
- permanent phrases learned from the raw word stream (:mod:`services.grounding.phrases`) and
  treated as one unit;
- grounding by exclusive greedy selection in rounds (:mod:`services.grounding.selection`): the
  highest word->percept pairs, a percept used once per round, then reopened for the synonyms; then
  the percept->word selection; merged into one set of mappings.

Two modes (:mod:`services.grounding.strategies`): ``"paper"``, the algorithm as written (pairs
scored by their raw co-occurrence count, every pair with a count above zero a candidate, Algorithm 2
the only auxiliary detection), and ``"refined"`` (default, :mod:`services.grounding.refined`): each
situation shares, for each of its percepts, one unit of evidence ``E`` over its words (and an
unspoken null word) in proportion to how strongly each already means the percept (the online
alignment of Fazly, Alishahi & Stevenson 2010); a pair is a candidate only within ``eligibility``
of its word's best score; words whose best percept gets at most ``nonref_threshold`` of their
hearings are non-referential.

Confidence of a mapping word -> percept: ``E[w, p] / WO[w]`` (refined; the share of every hearing
of the word that went to the percept) or ``WP[w, p] / WO[w]`` (paper); of percept -> word the same
divided by ``PO[p]``.

Counts are presence counts: a word heard twice in one situation counts once.

The parts: the counts (:mod:`services.grounding.counts`), the two modes as strategies
(:mod:`services.grounding.strategies`, :mod:`services.grounding.refined`), the records
(:mod:`services.grounding.records`), the tokenizer (:mod:`services.grounding.tokens`), the
read-only view a query reads (:mod:`services.grounding.lexicon`), the selection read out
(:mod:`services.grounding.readout`), the tutor's feedback (:mod:`services.grounding.feedback`)
and the state (:mod:`services.grounding.learner_state`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.grounding import learner_state, readout
from services.grounding.counts import CooccurrenceCounts
from services.grounding.feedback import TutorFeedback, impose_confirmed
from services.grounding.lexicon import LexiconView
from services.grounding.one_shot import RareWords, impose_rare
from services.grounding.senses import SenseCache
from services.grounding.records import Grounding, SituationRecord
from services.grounding.refined import RefinedStrategy
from services.grounding.strategies import PaperStrategy, Strategy
from services.grounding.tokens import raw_units

MODES = ("refined", "paper")
STRATEGIES: dict[str, type[Strategy]] = {"refined": RefinedStrategy, "paper": PaperStrategy}

DEFAULTS: dict[str, dict] = {
    "refined": {
        "aux_factor": 2.0,
        "phrase_min_count": 2,
        "smoothing": 0.01,
        "eligibility": 0.5,
        "nonref_min_count": 8,
        "nonref_threshold": 0.2,
        "max_candidates": 4,
        "null_word": 1.0,
        "realign_passes": 3,
        "realign_all_share": 0.1,
        "realign_all_min": 8,
        "one_shot_max": 2,
        "sense_min_count": 2,
    },
    "paper": {
        "aux_factor": 2.0,
        "phrase_min_count": 2,
    },
}

STATE_VERSION = learner_state.STATE_VERSION

__all__ = ["CrossSituationalLearner", "LexiconView", "DEFAULTS", "MODES", "STATE_VERSION"]


class CrossSituationalLearner:
    """Online cross-situational learner of word <-> percept mappings.

    Parameters
    ----------
    mode : {"refined", "paper"}, default "refined"
        See the module docstring.
    aux_factor : float, default 2.0
        Algorithm 2: a unit heard in more than ``aux_factor * max(PO)`` situations is auxiliary.
    phrase_min_count : int, default 2
        Occurrences needed before two always-adjacent units become one phrase.
    smoothing : float, default 0.01
        ``lam`` of the refined alignment (refined mode only).
    eligibility : float, default 0.5
        Refined mode: a pair is a candidate when its score is at least this fraction of its word's
        best score.
    nonref_min_count : int, default 8
        Refined mode: hearings before a word can be judged non-referential.
    nonref_threshold : float, default 0.2
        Refined mode: a word is non-referential when no percept gets more than this share of its
        evidence per hearing.
    max_candidates : int, default 4
        Refined mode: a word's candidate percepts are at most its ``max_candidates`` best ones
        (those within ``eligibility`` of its best score).
    null_word : float, default 1.0
        Refined mode: weight of the null word, an unspoken word present in every situation that
        competes for each percept's unit of evidence like a real word (the dummy word of Fazly,
        Alishahi & Stevenson 2010): a percept in view that nobody talks about is credited to it
        instead of being forced onto the words said. 0 disables it.
    realign_passes : int, default 3
        Refined mode: a relabeled situation's evidence is shared out with the alignment of the
        moment, in which a percept that was just created (a cluster split off) means nothing yet
        to any word, so its unit goes out almost evenly over the situation's words. Before the
        next situation is learned, every situation relabeled since is re-aligned this many times
        (its share taken back and given again), now that its relabeled neighbours have given the
        new percept a meaning. Measured on the simulator's 10 orderings (docs/grounding.md): one
        ordering whose early action clusters were merged for 60 situations ended with three
        lift-up synonyms judged non-referential without it. 0 disables it.
    realign_all_share : float, default 0.1
        Refined mode: when the situations relabeled since the last one learned are at least this
        share of all learned situations, every learned situation is re-aligned, not only those
        (a reorganisation of the percepts; the others were aligned against the percepts it
        replaced). Measured on scenario seed 112 (docs/grounding.md): one ordering of ten, after a
        relabel of 46 of 62 situations, ended with the three toy-car synonyms judged
        non-referential without it (42 of 45; 45 with it). Above 1 disables it.
    realign_all_min : int, default 8
        Refined mode: the whole-store re-alignment also needs at least this many relabeled
        situations. Early on almost any relabel is a tenth of the store, and re-aligning every
        situation that often while the alignments are young entrenches an early co-occurrence:
        with the paper vocabulary on seed 0, ordering 9, 16 whole-store re-alignments in the
        first 35 situations put "carton" on red (44 of 45 without the bound, 45 with it; a
        bound of 20 leaves another ordering at 44). Chosen on that vocabulary and seed 112.
    one_shot_max : int, default 2
        Refined mode: a word heard at most this many times is grounded by mutual exclusivity
        (:mod:`services.grounding.one_shot`) instead of by its evidence: in the percept its
        situations leave unexplained by the other words' groundings, or not at all when no single
        percept is left. 0 disables it.
    sense_min_count : int, default 2
        Refined mode: a grounded word heard at least this many times without its percept, with
        one and the same other percept in view every time, also means that percept (a homonym's
        further sense, :mod:`services.grounding.senses`). 0 disables it.

    Attributes
    ----------
    n_situations : int
        Situations learned so far.
    counts : CooccurrenceCounts
        The co-occurrence statistics (``WO``, ``PO``, ``WP``, the vocabulary), read-only.
    """

    def __init__(self, mode: str = "refined", **params):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        unknown = set(params) - set(DEFAULTS["refined"])
        if unknown:
            raise TypeError(f"unknown parameters: {sorted(unknown)}")
        self.mode = mode
        self.params = {**DEFAULTS["refined"], **params}
        self._counts = CooccurrenceCounts(int(self.params["phrase_min_count"]))
        self._strategy = STRATEGIES[mode](self._counts, self.params)
        self._situations: dict[str, SituationRecord] = {}
        # unit -> the situations it was heard in (refined mode: one-shot words and senses)
        self._heard_in: dict[int, list[SituationRecord]] = {}
        self._senses = SenseCache()
        self._rare = RareWords()
        self._feedback = TutorFeedback()
        self._n_situations = 0
        self._grounding: Grounding | None = None
        # (the grounding it was made from, the LexiconView): valid while that grounding is
        self._view: tuple[Grounding, LexiconView] | None = None

    # ------------------------------------------------------------------ vocabulary
    @property
    def n_situations(self) -> int:
        return self._n_situations

    @property
    def counts(self) -> CooccurrenceCounts:
        """The co-occurrence statistics (read them; the learner alone writes them)."""
        return self._counts

    def __contains__(self, situation: object) -> bool:
        """Whether ``situation`` has been learned (the grounding service uses it to drop repeats early)."""
        return str(situation) in self._situations

    def _unit(self, name: str) -> int:
        i = self._counts.unit(name)
        self._strategy.reserve()
        return i

    def _percept(self, name: str) -> int:
        i = self._counts.percept(name)
        self._strategy.reserve()
        return i

    def tokenize(self, text: str) -> list[str]:
        """Lower-case whitespace split, then every learned phrase substituted as one unit
        (:meth:`LexiconView.tokenize`)."""
        return self.view().tokenize(text)

    # ------------------------------------------------------------------ learning
    def partial_fit(self, situation: str, percepts: Sequence[str], *, text: str | None = None,
                    tokens: Sequence[str] | None = None) -> bool:
        """Learn one situation.

        Parameters
        ----------
        situation : str
            The situation's name; a situation already learned is ignored.
        percepts : sequence of str
            Percept IDs observed, e.g. ``["shape:3", "color:1", "action:4"]``.
        text : str, optional
            The utterance as spoken (split on whitespace, lower-cased).
        tokens : sequence of str, optional
            Units from a front end, used as they are (takes precedence over ``text``).

        Returns
        -------
        learned : bool
            False, with no change, when the situation was already learned.
        """
        situation = str(situation)
        if situation in self._situations:
            return False
        if self._strategy.before_learning(self._situations):
            self._grounding = None
        raw = [self._unit(w) for w in raw_units(text, tokens)]
        pids = [self._percept(p) for p in dict.fromkeys(str(p) for p in percepts)]
        present = self._counts.hear(raw)
        self._counts.add(present, pids)
        record = SituationRecord(raw, pids)
        self._strategy.learn(record)
        self._situations[situation] = record
        self._note_heard(present, record)
        self._strategy.touch(present)
        self._n_situations += 1
        self._grounding = None
        return True

    def relabel(self, situation: str, percepts: Sequence[str]) -> bool:
        """Replace the percepts of an earlier situation, updating only that situation's counts.

        Returns
        -------
        changed : bool
            False when the situation is unknown or its percepts are already these.
        """
        record = self._situations.get(str(situation))
        if record is None:
            return False
        new = [self._percept(p) for p in dict.fromkeys(str(p) for p in percepts)]
        if set(new) == set(record.percepts):
            return False
        present = list(dict.fromkeys(record.raw))
        old = list(record.percepts)
        self._counts.add(present, record.percepts, -1)
        self._counts.add(present, new)
        self._strategy.relabel(str(situation), record, new)
        c = self._counts
        self._feedback.relabel(str(situation), old, new, lambda p: c.percepts[p].partition(":")[0], c.wp)
        self._strategy.touch(present)
        self._senses.dirty.update(present)
        self._rare.heard.update(present)
        self._grounding = None
        return True

    def _note_heard(self, present: list[int], record: SituationRecord) -> None:
        """Keep the situations every unit was heard in (refined mode)."""
        if self.mode != "refined":
            return
        for u in present:
            self._heard_in.setdefault(u, []).append(record)
        self._senses.dirty.update(present)
        self._rare.heard.update(present)

    def _one_shot_max(self) -> int:
        return int(self.params["one_shot_max"]) if self.mode == "refined" else 0

    def feedback(self, situation: str, word: str, percepts: Sequence[str], correct: bool,
                 perceived: Sequence[str] = ()) -> bool:
        """A tutor's feedback on one situation: ``word`` means (``correct``) or does not mean the
        percept of ``percepts`` (one percept; or an object's percepts, of which the word means the
        one it has most evidence for). ``perceived``: percepts the situation showed beyond those it
        was learned from (a scene's other objects), which a rejection may name too.

        A confirmed pair is the word's grounding from then on. A rejected pair is not chosen again
        until the word is heard with that percept again (new evidence), and then only if the
        evidence chooses it. Either way the feedback is part of the state.

        Returns
        -------
        applied : bool
            False, with no change, when the situation is unknown, the word was not heard in it or
            none of ``percepts`` was perceived in it.
        """
        record = self._situations.get(str(situation))
        c = self._counts
        if record is None:
            return False
        u = c.unit_index.get(str(word).lower(), -1)
        if u < 0 and str(word).split():  # a learned phrase: its first word
            u = c.unit_index.get(str(word).lower().split()[0], -1)
        if u < 0 or u not in record.raw:
            return False
        shown = set(record.percepts)
        if not correct:
            shown |= {c.percept_index[p] for p in map(str, perceived) if p in c.percept_index}
        ps = [c.percept_index[p] for p in dict.fromkeys(map(str, percepts)) if c.percept_index.get(p, -1) in shown]
        if not ps:
            return False
        if correct:
            ev = self._strategy.scores()
            ps = [max(ps, key=lambda p: (ev[u, p], -c.ranks().percept_rank[p]))]
        self._feedback.add(u, ps, correct, c.wp, str(situation))
        self._grounding = None
        return True

    def percepts_of(self, situation: str) -> list[str] | None:
        """The percepts a learned situation has now (None for an unknown situation)."""
        record = self._situations.get(str(situation))
        return None if record is None else [self._counts.percepts[p] for p in record.percepts]

    # ------------------------------------------------------------------ grounding
    def ground(self) -> None:
        """Recompute the selection now (``mappings`` and ``interpret`` do it lazily when needed)."""
        self._ground()

    def _ground(self) -> Grounding:
        if self._grounding is not None:
            return self._grounding
        c = self._counts
        nw = len(c.units)
        phrases, head_of = c.phrases.chains()
        visible = np.ones(nw, dtype=bool)
        if head_of:
            visible[list(head_of)] = False
        visible &= c.wo[:nw] > 0
        aux = c.auxiliary_mask(self.params["aux_factor"]) & visible
        nonref = self._strategy.nonreferential_mask(visible) & ~aux
        content = visible & ~aux & ~nonref
        k = self._one_shot_max()
        rare = content & (c.wo[:nw] <= k) if k > 0 else np.zeros(nw, dtype=bool)
        confirmed, rejected = self._feedback.rules(c.wp)
        w2p, rounds, p2w = self._strategy.select(content & ~rare, rejected)
        confidence: dict[int, float] = {}
        if rare.any():
            w2p, confidence = self._rare.ground(np.flatnonzero(rare).tolist(), self._heard_in,
                                                self._strategy, len(c.percepts), w2p)
            impose_rare(w2p, p2w, confidence, rejected, c.ranks().unit_rank)
        senses = {}
        if self.mode == "refined" and int(self.params["sense_min_count"]) > 0:
            senses, replaced = self._senses.senses(np.flatnonzero((w2p >= 0) & ~rare), w2p, self._heard_in,
                                                   int(self.params["sense_min_count"]))
            for u, p in replaced.items():
                if (u, p) in rejected:
                    continue
                if p2w[w2p[u]] == u:
                    p2w[w2p[u]] = -1
                w2p[u] = p
        impose_confirmed(confirmed, content, w2p, p2w, confidence, senses)
        self._grounding = Grounding(w2p, rounds, p2w, aux, nonref, visible, phrases, confidence, senses)
        return self._grounding

    def mappings(self) -> dict:
        """The current mappings.

        Returns
        -------
        mappings : dict
            ``{"situations": int, "words": {word: {"percept", "count", "confidence", "senses"}},
            "percepts": {percept: {"word", "count", "confidence"}}, "auxiliary": [...],
            "phrases": [...]}`` with ``count`` the word-percept co-occurrence count and
            ``confidence`` in [0, 1]. ``senses`` lists every percept the word is grounded in as
            ``{"percept", "count", "confidence"}``, the first sense (``percept``) first: more than
            one for a homonym. Words carry their phrase form ("lift up").
        """
        return readout.mappings(self._ground(), self._counts, self._strategy.scores(), self._n_situations)

    def cooccurrence(self, word: str, percept: str) -> dict:
        """Raw counts behind a mapping (:func:`services.grounding.readout.cooccurrence`)."""
        return readout.cooccurrence(self._counts, word, percept, self._n_situations)

    def interpret(self, text: str | None = None, tokens: Sequence[str] | None = None) -> dict:
        """Ground every unit of an instruction (:meth:`LexiconView.interpret`)."""
        return self.view().interpret(text=text, tokens=tokens)

    def view(self) -> LexiconView:
        """An immutable snapshot of the current mappings and of what interpreting needs.

        Made once per change of the learner (O(words)); the learner may go on learning while
        another thread reads the view.
        """
        g = self._ground()
        if self._view is not None and self._view[0] is g:
            return self._view[1]
        view = readout.lexicon_view(g, self._counts, self._strategy.scores(), self.mappings())
        self._view = (g, view)
        return view

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """The complete learner state as plain msgpack-able types (:mod:`services.grounding.learner_state`)."""
        return learner_state.get_state(self)

    @classmethod
    def from_state(cls, state: dict) -> "CrossSituationalLearner":
        """Rebuild a learner from :meth:`get_state` (ValueError for an unsupported version)."""
        mode, params = learner_state.params_of(state)
        self = cls(mode, **params)
        learner_state.set_state(self, state)
        return self
