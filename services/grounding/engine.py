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

Two modes:

``"paper"``
    The algorithm as written: pairs scored by their raw co-occurrence count, every pair with a
    count above zero is a candidate, Algorithm 2 is the only auxiliary detection. Read literally,
    the exclusivity of a round forces a synonym whose percept was just taken by a more frequent
    synonym onto some other percept it happened to co-occur with.

``"refined"`` (default)
    Resolves the ambiguity inside a situation: a percept that another word of the same situation
    already explains is weaker evidence. Every situation distributes, for each of its percepts,
    one unit of evidence over its words in proportion to how strongly each word already means
    that percept (the online alignment of Fazly, Alishahi & Stevenson 2010):
    ``a(w, p) = q(p|w) / sum_{w' in situation} q(p|w')`` with
    ``q(p|w) = (E[w, p] + lam) / (sum_p' E[w, p'] + beta * lam)``, ``beta`` the number of
    percepts known, and ``E`` accumulates ``a``. A null word, unspoken and present in every
    situation, competes for each percept like a word (weight ``null_word``; the dummy word of
    Fazly et al.), so that objects in view that nobody names are not forced onto the words said.
    Pairs are scored by ``E``; a pair is a candidate
    only when its score reaches ``eligibility`` times the best score of its word, so that a word
    whose percept is taken in a round waits for the next round instead of grabbing a percept it
    merely co-occurred with. A second auxiliary mechanism marks *non-referential* words: heard in
    at least ``nonref_min_count`` situations and no percept receiving more than
    ``nonref_threshold`` of the word's evidence per occurrence (``max_p E[w,p] / WO[w]``).

Confidence of a mapping word -> percept: ``E[w, p] / WO[w]`` (refined; the share of every hearing
of the word that went to the percept) or ``WP[w, p] / WO[w]`` (paper); of percept -> word the same
divided by ``PO[p]``.

Counts are presence counts: a word heard twice in one situation counts once.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence

import numpy as np

from services.grounding.phrases import PhraseLearner, collapse
from services.grounding.selection import exclusive_rounds, first_positions, sort_pairs

MODES = ("refined", "paper")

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
    },
    "paper": {
        "aux_factor": 2.0,
        "phrase_min_count": 2,
    },
}

STATE_VERSION = 3  # 3: the null word's evidence; 2: per-situation evidence as (units, weights)


class _NameOrder:
    """Position of every name in sorted order, kept up to date as names arrive (no re-sort)."""

    def __init__(self):
        self._sorted: list[str] = []
        self._rank = np.zeros(16, dtype=np.int64)
        self._n = 0

    def add(self, name: str) -> None:
        pos = bisect.bisect_left(self._sorted, name)
        self._sorted.insert(pos, name)
        if self._n >= len(self._rank):
            self._rank = np.concatenate([self._rank, np.zeros(len(self._rank), dtype=np.int64)])
        r = self._rank[:self._n]
        r[r >= pos] += 1
        self._rank[self._n] = pos
        self._n += 1

    def ranks(self) -> np.ndarray:
        return self._rank[:self._n].copy()


class LexiconView:
    """A read-only snapshot of a learner (:meth:`CrossSituationalLearner.view`).

    Holds the mappings and copies of what tokenizing and grounding an instruction read, so that a
    query thread can answer from it while the learner goes on learning (no lock shared).
    Arrays are per unit (``[n_units]``); ``confidence`` is the unit's confidence in the percept
    ``w2p`` grounds it in (0 where none).
    """

    def __init__(self, *, mappings: dict, unit_index: dict[str, int], multiword: dict[str, tuple],
                 phrases: dict[int, tuple[int, ...]], names: list[str], index: dict[str, int],
                 auxiliary: np.ndarray, w2p: np.ndarray, confidence: np.ndarray, percepts: tuple[str, ...]):
        self.mappings = mappings
        self._unit_index, self._multiword, self._phrases = unit_index, multiword, phrases
        self._names, self._index = names, index
        self._auxiliary, self._w2p, self._confidence, self._percepts = auxiliary, w2p, confidence, percepts

    def tokenize(self, text: str) -> list[str]:
        """Lower-case whitespace split, then every learned phrase substituted as one unit.

        Multiword units a front end gave as tokens ("lift up") are recognised in the text too
        (longest first), as are the permanent phrases learned from raw text.
        """
        return self._to_tokens(self._join_multiword(text.lower().split()))

    def _join_multiword(self, words: list[str]) -> list[str]:
        if not self._multiword:
            return words
        out: list[str] = []
        i = 0
        while i < len(words):
            for cand in self._multiword.get(words[i], ()):
                if tuple(words[i:i + len(cand)]) == cand:
                    out.append(" ".join(cand))
                    i += len(cand)
                    break
            else:
                out.append(words[i])
                i += 1
        return out

    def _to_tokens(self, raw: Sequence[str]) -> list[str]:
        names = self._names
        known = [self._unit_index.get(w, -1) for w in raw]
        if all(k >= 0 for k in known):
            return [names[u] for u in collapse(known, self._phrases)]
        # unknown words cannot be phrase members: collapse the known stretches only
        out: list[str] = []
        stretch: list[int] = []
        for w, k in zip(raw, known):
            if k >= 0:
                stretch.append(k)
                continue
            out.extend(names[u] for u in collapse(stretch, self._phrases))
            stretch = []
            out.append(w)
        out.extend(names[u] for u in collapse(stretch, self._phrases))
        return out

    def interpret(self, text: str | None = None, tokens: Sequence[str] | None = None) -> dict:
        """Ground every unit of an instruction.

        Returns
        -------
        interpretation : dict
            ``{"tokens": [...], "grounded": [{"token", "percept", "auxiliary", "confidence"}]}``;
            ``percept`` is None for auxiliary and unknown units.
        """
        units = ([str(t).lower() for t in tokens] if tokens is not None
                 else self.tokenize(text or ""))
        grounded = []
        for t in units:
            u = self._index.get(t)
            entry = {"token": t, "percept": None, "auxiliary": False, "confidence": 0.0}
            if u is not None:
                if self._auxiliary[u]:
                    entry["auxiliary"] = True
                    entry["confidence"] = 1.0
                elif self._w2p[u] >= 0:
                    entry["percept"] = self._percepts[int(self._w2p[u])]
                    entry["confidence"] = float(self._confidence[u])
            grounded.append(entry)
        return {"tokens": units, "grounded": grounded}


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

    Attributes
    ----------
    n_situations : int
        Situations learned so far.
    """

    def __init__(self, mode: str = "refined", **params):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        unknown = set(params) - set(DEFAULTS["refined"])
        if unknown:
            raise TypeError(f"unknown parameters: {sorted(unknown)}")
        self.mode = mode
        self.params = {**DEFAULTS["refined"], **params}
        self._refined = mode == "refined"
        self._units: list[str] = []
        self._unit_index: dict[str, int] = {}
        self._multiword: dict[str, list[tuple[str, ...]]] = {}
        self._percepts: list[str] = []
        self._percept_index: dict[str, int] = {}
        self._wo = np.zeros(16, dtype=np.int64)
        self._po = np.zeros(16, dtype=np.int64)
        self._wp = np.zeros((16, 16), dtype=np.float64)
        self._ev = np.zeros((16, 16), dtype=np.float64) if self._refined else None
        self._ev_row = np.zeros(16, dtype=np.float64)
        # the null word's evidence per percept and in total (refined mode)
        self._ev_null = np.zeros(16, dtype=np.float64)
        self._ev_null_total = 0.0
        self._phrases = PhraseLearner(int(self.params["phrase_min_count"]))
        # situation -> (raw units, percept indices, refined evidence contribution or None)
        self._situations: dict[str, tuple[list[int], list[int], tuple | None]] = {}
        # refined mode: situations relabeled since the last partial_fit, to re-align (in order)
        self._stale: dict[str, None] = {}
        self._n_situations = 0
        self._cache: dict | None = None
        # refined mode: per-word best score and candidate percepts, refreshed for changed rows only
        k = int(self.params["max_candidates"])
        self._best = np.zeros(16)
        self._cand_p = np.full((16, k), -1, dtype=np.int64)
        self._cand_s = np.zeros((16, k))
        self._dirty: set[int] = set()
        self._rank_cache: tuple | None = None
        # (the grounding it was made from, the LexiconView): valid while that grounding is
        self._view: tuple[dict, LexiconView] | None = None
        self._names_w = _NameOrder()
        self._names_p = _NameOrder()

    # ------------------------------------------------------------------ vocabulary and storage
    @property
    def n_situations(self) -> int:
        return self._n_situations

    def __contains__(self, situation: object) -> bool:
        """Whether ``situation`` has been learned (the grounding service uses it to drop repeats early)."""
        return str(situation) in self._situations

    def _unit(self, name: str) -> int:
        i = self._unit_index.get(name)
        if i is None:
            i = len(self._units)
            self._units.append(name)
            self._unit_index[name] = i
            self._names_w.add(name)
            words = tuple(name.split())
            if len(words) > 1:  # a front end's multiword unit: recognised again in plain text
                self._multiword.setdefault(words[0], []).append(words)
                self._multiword[words[0]].sort(key=len, reverse=True)
            if i >= len(self._wo):
                self._grow_units(2 * len(self._wo))
        return i

    def _percept(self, name: str) -> int:
        i = self._percept_index.get(name)
        if i is None:
            i = len(self._percepts)
            self._percepts.append(name)
            self._percept_index[name] = i
            self._names_p.add(name)
            if i >= len(self._po):
                self._grow_percepts(2 * len(self._po))
        return i

    def _grow_units(self, n: int) -> None:
        extra = n - len(self._wo)
        self._best = np.concatenate([self._best, np.zeros(extra)])
        self._cand_p = np.concatenate([self._cand_p, np.full((extra, self._cand_p.shape[1]), -1)])
        self._cand_s = np.concatenate([self._cand_s, np.zeros((extra, self._cand_s.shape[1]))])
        self._wo = np.concatenate([self._wo, np.zeros(n - len(self._wo), dtype=np.int64)])
        self._ev_row = np.concatenate([self._ev_row, np.zeros(n - len(self._ev_row))])
        pad = ((0, n - self._wp.shape[0]), (0, 0))
        self._wp = np.pad(self._wp, pad)
        if self._ev is not None:
            self._ev = np.pad(self._ev, pad)

    def _grow_percepts(self, n: int) -> None:
        self._ev_null = np.concatenate([self._ev_null, np.zeros(n - len(self._ev_null))])
        self._po = np.concatenate([self._po, np.zeros(n - len(self._po), dtype=np.int64)])
        pad = ((0, 0), (0, n - self._wp.shape[1]))
        self._wp = np.pad(self._wp, pad)
        if self._ev is not None:
            self._ev = np.pad(self._ev, pad)

    # ------------------------------------------------------------------ tokens
    def _raw_units(self, text: str | None, tokens: Sequence[str] | None) -> list[str]:
        if tokens is not None:
            return [str(t).lower() for t in tokens if str(t).strip()]
        if text is None:
            return []
        return text.lower().split()

    def tokenize(self, text: str) -> list[str]:
        """Lower-case whitespace split, then every learned phrase substituted as one unit
        (:meth:`LexiconView.tokenize`)."""
        return self.view().tokenize(text)

    def _unit_name(self, u: int) -> str:
        phrases, _ = self._phrases.chains()
        chain = phrases.get(u)
        if chain is None:
            return self._units[u]
        return " ".join(self._units[m] for m in chain)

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
        self._realign_stale()
        raw = [self._unit(w) for w in self._raw_units(text, tokens)]
        pids = [self._percept(p) for p in dict.fromkeys(str(p) for p in percepts)]
        if raw:
            self._phrases.observe(raw)
        present = list(dict.fromkeys(raw))
        if present:
            np.add.at(self._wo, present, 1)
        if pids:
            self._po[pids] += 1
            if present:
                self._wp[np.ix_(present, pids)] += 1.0
        contrib = self._add_evidence(raw, pids) if self._refined else None
        self._situations[situation] = (raw, pids, contrib)
        self._dirty.update(present)
        self._n_situations += 1
        self._cache = None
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
        raw, old, contrib = record
        new = [self._percept(p) for p in dict.fromkeys(str(p) for p in percepts)]
        if set(new) == set(old):
            return False
        present = list(dict.fromkeys(raw))
        if old:
            self._po[old] -= 1
            if present:
                self._wp[np.ix_(present, old)] -= 1.0
        if new:
            self._po[new] += 1
            if present:
                self._wp[np.ix_(present, new)] += 1.0
        if self._refined:
            self._reshare(str(situation), old, new)
            if self.params["realign_passes"] > 0:
                self._stale[str(situation)] = None
        else:
            self._situations[str(situation)] = (raw, new, None)
        self._dirty.update(present)
        self._cache = None
        return True

    def _realign_stale(self) -> None:
        """Refined mode: re-align the situations relabeled since the last situation learned.

        Called at the start of :meth:`partial_fit` only — never from a query — so that the state
        depends on the sequence of situations and relabels alone (a restart replaying the same
        log ends in the same state).
        """
        if not self._stale:
            return
        names = list(self._stale)
        self._stale.clear()
        for _ in range(int(self.params["realign_passes"])):
            for name in names:
                pids = self._situations[name][1]
                self._reshare(name, pids, pids)
                self._dirty.update(dict.fromkeys(self._situations[name][0]))
        self._cache = None

    def _reshare(self, name: str, old: list[int], new: list[int]) -> None:
        """Refined mode: take back situation ``name``'s evidence for its percepts ``old`` and share
        it out again, with the alignment of now, for ``new`` (a relabel; a re-alignment: the same)."""
        raw, _, contrib = self._situations[name]
        self._remove_evidence(old, contrib)
        self._situations[name] = (raw, new, self._add_evidence(raw, new))

    def _add_evidence(self, raw: list[int], pids: list[int]) -> tuple | None:
        """Refined mode: share each percept's unit of evidence over the situation's words.

        Returns
        -------
        contribution : (units, weights, null weights) or None
            The units credited (phrase members each get their phrase's share), int array (k,),
            the evidence each got for each of ``pids``, float array (k, len(pids)), and the null
            word's, float array (len(pids),).
        """
        if not raw or not pids:
            return None
        phrases, head_of = self._phrases.chains()
        heads = list(dict.fromkeys(head_of.get(u, u) for u in raw))
        aux = self._auxiliary_mask()
        heads = [u for u in heads if not aux[u]]
        if not heads:
            return None
        lam = float(self.params["smoothing"])
        beta = max(len(self._percepts), 1)
        h = np.asarray(heads)
        p = np.asarray(pids)
        q = (self._ev[np.ix_(h, p)] + lam) / (self._ev_row[h, None] + beta * lam)
        # the null word competes with the words said; it learns like any word, so percepts that
        # are often in view unnamed end up explained by it
        nullw = float(self.params["null_word"])
        qn = nullw * (self._ev_null[p] + lam) / (self._ev_null_total + beta * lam)
        z = q.sum(axis=0) + qn
        a = q / z
        an = qn / z
        if nullw > 0:
            self._ev_null[p] += an
            self._ev_null_total += float(an.sum())
        if phrases:
            members = [phrases.get(u, (u,)) for u in heads]
            units = np.fromiter((m for ms in members for m in ms), dtype=np.int64)
            a = np.repeat(a, [len(ms) for ms in members], axis=0)
        else:
            units = h.astype(np.int64)
        self._ev[np.ix_(units, p)] += a
        self._ev_row[units] += a.sum(axis=1)
        return units, a, an

    def _remove_evidence(self, pids: list[int], contribution: tuple | None) -> None:
        if contribution is None:
            return
        units, a, an = contribution
        self._ev[np.ix_(units, np.asarray(pids))] -= a
        self._ev_row[units] -= a.sum(axis=1)
        self._ev_null[np.asarray(pids)] -= an
        self._ev_null_total -= float(an.sum())

    # ------------------------------------------------------------------ grounding
    def _auxiliary_mask(self) -> np.ndarray:
        """Algorithm 2 over every raw unit: heard more than aux_factor * max(PO) times."""
        n = len(self._units)
        maxpo = self._po[:len(self._percepts)].max() if self._percepts else 0
        if maxpo == 0:  # nothing seen yet: no basis for calling a word auxiliary
            return np.zeros(n, dtype=bool)
        return self._wo[:n] > self.params["aux_factor"] * maxpo

    def _nonreferential_mask(self, visible: np.ndarray) -> np.ndarray:
        n = len(self._units)
        mask = np.zeros(n, dtype=bool)
        if not self._refined or not self._percepts:
            return mask
        self._refresh_rows()
        wo = self._wo[:n]
        best = self._best[:n]
        enough = wo >= self.params["nonref_min_count"]
        mask[enough] = best[enough] / wo[enough] <= self.params["nonref_threshold"]
        return mask & visible

    def _ranks(self) -> tuple[np.ndarray, np.ndarray]:
        """Tie-break ranks (position in name order) of every unit and percept."""
        nw, npc = len(self._units), len(self._percepts)
        if self._rank_cache is None or self._rank_cache[:2] != (nw, npc):
            wr = self._names_w.ranks()
            pr = self._names_p.ranks()
            by_w = np.empty(nw, dtype=np.int64)
            by_w[wr] = np.arange(nw)
            by_p = np.empty(npc, dtype=np.int64)
            by_p[pr] = np.arange(npc)
            self._rank_cache = (nw, npc, wr, pr, by_w, by_p)
        return self._rank_cache[2], self._rank_cache[3]

    def ground(self) -> None:
        """Recompute the selection now (``mappings`` and ``interpret`` do it lazily when needed)."""
        self._ground()

    def _refresh_rows(self) -> None:
        """Refined mode: recompute best score and candidates of the words changed since last time."""
        if not self._dirty:
            return
        rows = np.fromiter(self._dirty, dtype=np.int64)
        self._dirty.clear()
        npc = len(self._percepts)
        k = self._cand_p.shape[1]
        self._cand_p[rows] = -1
        self._cand_s[rows] = 0.0
        if npc == 0:
            self._best[rows] = 0.0
            return
        by_name = self._percepts_by_rank()
        sub = self._ev[rows][:, by_name]
        best = sub.max(axis=1)
        self._best[rows] = best
        # per row, percepts by decreasing score, ties by name (columns are in name order and
        # the sort is stable)
        local = np.argsort(-sub, axis=1, kind="stable")[:, :k]
        top = np.take_along_axis(sub, local, axis=1)
        order = by_name[local]
        ok = (top > 0) & (top >= self.params["eligibility"] * best[:, None])
        m = min(k, npc)
        self._cand_p[rows, :m] = np.where(ok, order, -1)
        self._cand_s[rows, :m] = np.where(ok, top, 0.0)

    def _percepts_by_rank(self) -> np.ndarray:
        """Percept indices in name order."""
        self._ranks()
        return self._rank_cache[5]

    def _by_rank(self) -> np.ndarray:
        """Unit indices in name order."""
        self._ranks()
        return self._rank_cache[4]

    def _ground(self) -> dict:
        if self._cache is not None:
            return self._cache
        nw, npc = len(self._units), len(self._percepts)
        phrases, head_of = self._phrases.chains()
        visible = np.ones(nw, dtype=bool)
        if head_of:
            visible[list(head_of)] = False
        visible &= self._wo[:nw] > 0
        aux = self._auxiliary_mask() & visible
        nonref = self._nonreferential_mask(visible) & ~aux
        content = visible & ~aux & ~nonref
        word_rank, percept_rank = self._ranks()
        if self._refined:
            self._refresh_rows()
            # rows in name order, each row's candidates by score then percept name: a stable sort
            # by score alone then yields the full tie-break order of sort_pairs, at one sort's cost
            rows = self._by_rank()[content[self._by_rank()]]
            cp = self._cand_p[rows]
            ok = cp >= 0
            wi = np.broadcast_to(rows[:, None], cp.shape)[ok]
            pj = cp[ok]
            s = self._cand_s[rows][ok]
            order = np.argsort(-s, kind="stable")
        else:
            rows = np.flatnonzero(content)
            sub = self._wp[rows, :npc]
            ri, pj = np.nonzero(sub > 0)
            wi = rows[ri]
            s = sub[ri, pj]
            order = sort_pairs(wi, pj, s, word_rank, percept_rank)
        ws, ps = wi[order], pj[order]
        w2p, rnd = exclusive_rounds(ws, ps, nw, npc)
        p2w = np.full(npc, -1, dtype=np.int64)
        if self._refined:
            # percept -> word among the words grounded in the percept (every word with a
            # candidate grounds, so the two maps agree); E / PO orders a percept's words as E
            # does, hence the first such pair in the sorted list names the percept
            mine = np.flatnonzero(w2p[ws] == ps)
            first = mine[first_positions(ps[mine], npc)]
            p2w[ps[first]] = ws[first]
        else:
            # percept -> word: one exclusive round from the percepts' side, pairs scored by
            # WP / PO, then merged: a word the word->percept pass left ungrounded takes the
            # percept it names
            po = np.maximum(self._po[:npc], 1)
            s2 = s / po[pj]
            order2 = sort_pairs(pj, wi, s2, percept_rank, word_rank)
            p2w, _ = exclusive_rounds(pj[order2], wi[order2], npc, nw, max_rounds=1)
            named = np.flatnonzero(p2w >= 0)
            lone = w2p[p2w[named]] < 0
            w2p[p2w[named[lone]]] = named[lone]
        self._cache = {"w2p": w2p, "round": rnd, "p2w": p2w, "aux": aux, "nonref": nonref,
                       "visible": visible, "phrases": phrases}
        return self._cache

    def _display_names(self, g: dict) -> list[str]:
        """Unit names with phrase heads spelled as their phrase ("lift up")."""
        names = list(self._units)
        for head, chain in g["phrases"].items():
            names[head] = " ".join(self._units[m] for m in chain)
        return names

    def mappings(self) -> dict:
        """The current mappings.

        Returns
        -------
        mappings : dict
            ``{"situations": int, "words": {word: {"percept", "count", "confidence"}},
            "percepts": {percept: {"word", "count", "confidence"}}, "auxiliary": [...],
            "phrases": [...]}`` with ``count`` the word-percept co-occurrence count and
            ``confidence`` in [0, 1]. Words carry their phrase form ("lift up").
        """
        g = self._ground()
        table = self._ev if self._refined else self._wp
        names = self._display_names(g)
        us = np.flatnonzero(g["w2p"] >= 0)
        ps = g["w2p"][us]
        counts = np.rint(self._wp[us, ps]).astype(np.int64).tolist()
        conf = (table[us, ps] / np.maximum(self._wo[us], 1)).tolist()
        words = {names[u]: {"percept": self._percepts[p], "count": c, "confidence": f}
                 for u, p, c, f in zip(us.tolist(), ps.tolist(), counts, conf)}
        ps = np.flatnonzero(g["p2w"] >= 0)
        us = g["p2w"][ps]
        counts = np.rint(self._wp[us, ps]).astype(np.int64).tolist()
        conf = (table[us, ps] / np.maximum(self._po[ps], 1)).tolist()
        percepts = {self._percepts[p]: {"word": names[u], "count": c, "confidence": f}
                    for u, p, c, f in zip(us.tolist(), ps.tolist(), counts, conf)}
        auxiliary = sorted(self._unit_name(int(u)) for u in np.flatnonzero(g["aux"] | g["nonref"]))
        phrases = sorted(self._unit_name(h) for h in g["phrases"])
        return {"situations": self._n_situations, "words": words, "percepts": percepts,
                "auxiliary": auxiliary, "phrases": phrases}

    def cooccurrence(self, word: str, percept: str) -> dict:
        """Raw counts behind a mapping.

        Returns
        -------
        counts : dict
            ``{"word": WO, "percept": PO, "both": WP, "situations": N}`` (presence counts; a
            phrase's counts are those of its first word; zeros for unknown names).
        """
        u = self._unit_index.get(word, -1)
        if u < 0 and word.split():  # a learned phrase: the counts of its first word
            u = self._unit_index.get(word.split()[0], -1)
        p = self._percept_index.get(percept, -1)
        return {"word": int(self._wo[u]) if u >= 0 else 0,
                "percept": int(self._po[p]) if p >= 0 else 0,
                "both": int(round(self._wp[u, p])) if u >= 0 and p >= 0 else 0,
                "situations": self._n_situations}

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
        names = self._display_names(g)
        visible = np.flatnonzero(g["visible"]).tolist()
        w2p = g["w2p"].copy()
        us = np.flatnonzero(w2p >= 0)
        confidence = np.zeros(len(w2p))
        table = self._ev if self._refined else self._wp
        confidence[us] = table[us, w2p[us]] / np.maximum(self._wo[us], 1)
        view = LexiconView(
            mappings=self.mappings(), unit_index=dict(self._unit_index),
            multiword={k: tuple(v) for k, v in self._multiword.items()}, phrases=g["phrases"], names=names,
            # a later unit of the same display name wins, as in the mappings' word map
            index=dict(zip([names[u] for u in visible], visible)), auxiliary=g["aux"] | g["nonref"],
            w2p=w2p, confidence=confidence, percepts=tuple(self._percepts))
        self._view = (g, view)
        return view

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """The complete learner state as plain msgpack-able types."""
        nw, npc = len(self._units), len(self._percepts)
        wi, pj = np.nonzero(self._wp[:nw, :npc])
        state = {
            "version": STATE_VERSION,
            "mode": self.mode,
            "params": dict(self.params),
            "units": list(self._units),
            "percepts": list(self._percepts),
            "n_situations": self._n_situations,
            "wo": self._wo[:nw].tolist(),
            "po": self._po[:npc].tolist(),
            "wp": [[int(a), int(b), float(self._wp[a, b])] for a, b in zip(wi, pj)],
            "phrases": self._phrases.get_state(),
            "situations": [[name, raw, pids] + ([] if contrib is None else
                                                [contrib[0].tolist(), contrib[1].ravel().tolist(),
                                                 contrib[2].tolist()])
                           for name, (raw, pids, contrib) in self._situations.items()],
            "stale": list(self._stale),
        }
        if self._refined:
            ei, ej = np.nonzero(self._ev[:nw, :npc])
            state["ev"] = [[int(a), int(b), float(self._ev[a, b])] for a, b in zip(ei, ej)]
            # stored, not re-summed: the live row sums are accumulated in arrival order, and a
            # re-summation differs in the last bits, which would make a restart change confidences.
            state["ev_row"] = self._ev_row[:nw].tolist()
            state["ev_null"] = self._ev_null[:npc].tolist()
            state["ev_null_total"] = self._ev_null_total
        return state

    @classmethod
    def from_state(cls, state: dict) -> "CrossSituationalLearner":
        """Rebuild a learner from :meth:`get_state`."""
        version = state.get("version")
        if version not in (2, STATE_VERSION):
            raise ValueError(f"unsupported state version {version!r}")
        params = dict(state["params"])
        if version == 2:  # learned before the null word existed: continue without it
            params["null_word"] = 0.0
        self = cls(state["mode"], **params)
        for name in state["units"]:
            self._unit(str(name))
        for name in state["percepts"]:
            self._percept(str(name))
        nw, npc = len(self._units), len(self._percepts)
        self._wo[:nw] = state["wo"]
        self._po[:npc] = state["po"]
        for a, b, c in state["wp"]:
            self._wp[a, b] = c
        if self._refined:
            for a, b, c in state.get("ev", []):
                self._ev[a, b] = c
            self._ev_row[:nw] = state["ev_row"] if "ev_row" in state else self._ev[:nw].sum(axis=1)
            if "ev_null" in state:
                self._ev_null[:npc] = state["ev_null"]
                self._ev_null_total = float(state["ev_null_total"])
        self._phrases = PhraseLearner.from_state(state["phrases"])
        for name, raw, pids, *contrib in state["situations"]:
            pids = [int(p) for p in pids]
            if contrib:
                units = np.asarray(contrib[0], dtype=np.int64)
                weights = np.asarray(contrib[1], dtype=np.float64).reshape(len(units), len(pids))
                null = (np.asarray(contrib[2], dtype=np.float64) if len(contrib) > 2
                        else np.zeros(len(pids)))
                contrib = (units, weights, null)
            self._situations[str(name)] = ([int(u) for u in raw], pids, contrib or None)
        self._n_situations = int(state["n_situations"])
        self._stale = dict.fromkeys(str(n) for n in state.get("stale", []))
        self._dirty = set(range(nw))
        return self
