"""The refined mode of the cross-situational learner (:class:`RefinedStrategy`).

Each situation shares, for each of its percepts, one unit of evidence over its words (and a null
word) in proportion to how strongly each already means the percept (Fazly, Alishahi & Stevenson
2010): ``a(w, p) = q(p|w) / (sum_{w' in situation} q(p|w') + null_word * q(p|null))`` with
``q(p|w) = (E[w, p] + lam) / (sum_p' E[w, p'] + beta * lam)``, ``beta`` the number of percepts
known, and ``E`` accumulates ``a``; so a percept that another word of the situation already
explains is weaker evidence, and objects in view that nobody names go to the null word. Pairs are scored by that evidence ``E``, a candidate only within ``eligibility`` of its
word's best score (and among its ``max_candidates`` best); words whose best percept gets at most
``nonref_threshold`` of their hearings are non-referential; relabeled situations are re-aligned
before the next one is learned. The candidates of every word are cached and re-ranked only for the
words a change touched. The interface it implements and the paper's mode are in
:mod:`services.grounding.strategies`; docs/grounding.md gives the rules and the measured figures.
"""

from __future__ import annotations

import numpy as np

from services.grounding.counts import CooccurrenceCounts
from services.grounding.records import Contribution, SituationRecord
from services.grounding.selection import exclusive_rounds, first_positions
from services.grounding.strategies import Strategy, not_rejected


class RefinedStrategy(Strategy):
    """Evidence shared out by alignment, candidates by eligibility (module docstring).

    Attributes
    ----------
    ev : ndarray of float, shape (unit_capacity, percept_capacity)
        ``E``, the evidence of every pair.
    ev_row : ndarray of float, shape (unit_capacity,)
        Each row's total, accumulated in arrival order (a re-summation differs in the last bits).
    ev_null : ndarray of float, shape (percept_capacity,)
        The null word's evidence per percept; ``ev_null_total`` its total.
    moved : set of int
        Units whose row of ``ev`` changed since a reader last emptied it (the one-shot words'
        cache, :class:`services.grounding.one_shot.RareWords`, reads and empties it).
    """

    def __init__(self, counts: CooccurrenceCounts, params: dict):
        super().__init__(counts, params)
        self.ev = np.zeros((16, 16), dtype=np.float64)
        self.ev_row = np.zeros(16, dtype=np.float64)
        self.ev_null = np.zeros(16, dtype=np.float64)
        self.ev_null_total = 0.0
        # per word: best score and candidate percepts, refreshed for changed rows only
        k = int(params["max_candidates"])
        self._best = np.zeros(16)
        self._cand_p = np.full((16, k), -1, dtype=np.int64)
        self._cand_s = np.zeros((16, k))
        self._dirty: set[int] = set()
        self.moved: set[int] = set()

    def reserve(self) -> None:
        n, m = self.counts.unit_capacity, self.counts.percept_capacity
        if n > len(self.ev_row):
            extra = n - len(self.ev_row)
            self._best = np.concatenate([self._best, np.zeros(extra)])
            self._cand_p = np.concatenate([self._cand_p, np.full((extra, self._cand_p.shape[1]), -1)])
            self._cand_s = np.concatenate([self._cand_s, np.zeros((extra, self._cand_s.shape[1]))])
            self.ev_row = np.concatenate([self.ev_row, np.zeros(extra)])
            self.ev = np.pad(self.ev, ((0, extra), (0, 0)))
        if m > len(self.ev_null):
            extra = m - len(self.ev_null)
            self.ev_null = np.concatenate([self.ev_null, np.zeros(extra)])
            self.ev = np.pad(self.ev, ((0, 0), (0, extra)))

    def touch(self, units) -> None:
        self._dirty.update(units)

    def scores(self) -> np.ndarray:
        return self.ev

    # ------------------------------------------------------------------ evidence
    def learn(self, record: SituationRecord) -> None:
        record.contribution = self._add_evidence(record.raw, record.percepts)

    def relabel(self, name: str, record: SituationRecord, new: list[int]) -> None:
        self._reshare(record, new)
        if self.params["realign_passes"] > 0:
            self.stale[name] = None

    def before_learning(self, situations: dict[str, SituationRecord]) -> bool:
        """Re-align the situations relabeled since the last situation learned; every situation
        when they are at least ``realign_all_share`` of those learned and at least
        ``realign_all_min`` in number.

        A relabel that large is a reorganisation of the percepts (a cluster split or merged
        across much of what was learned), and the situations it left alone were aligned against
        the percepts it replaced: a word heard in them keeps evidence on percepts that now mean
        something else, and can end up judged non-referential. Re-aligning them all costs at most
        ``realign_passes / realign_all_share`` re-shares per relabeled situation.

        Runs before a situation is learned only -- never from a query -- so that the state
        depends on the sequence of situations and relabels alone (a restart replaying the same
        log ends in the same state).
        """
        if not self.stale:
            return False
        names = list(self.stale)
        if (len(names) >= int(self.params["realign_all_min"])
                and len(names) >= float(self.params["realign_all_share"]) * len(situations)):
            names = list(situations)
        self.stale.clear()
        for _ in range(int(self.params["realign_passes"])):
            for name in names:
                record = situations[name]
                self._reshare(record, record.percepts)
                self._dirty.update(dict.fromkeys(record.raw))
        return True

    def _reshare(self, record: SituationRecord, new: list[int]) -> None:
        """Take back the situation's evidence for its percepts and share it out again, with the
        alignment of now, for ``new`` (a relabel; a re-alignment: the same percepts)."""
        self._remove_evidence(record.percepts, record.contribution)
        record.percepts = new
        record.contribution = self._add_evidence(record.raw, new)

    def _add_evidence(self, raw: list[int], pids: list[int]) -> Contribution | None:
        """Share each percept's unit of evidence over the situation's words (None when it has no
        word or no percept to share)."""
        if not raw or not pids:
            return None
        c = self.counts
        phrases, head_of = c.phrases.chains()
        heads = list(dict.fromkeys(head_of.get(u, u) for u in raw))
        aux = c.auxiliary_mask(self.params["aux_factor"])
        heads = [u for u in heads if not aux[u]]
        if not heads:
            return None
        lam = float(self.params["smoothing"])
        beta = max(len(c.percepts), 1)
        h = np.asarray(heads)
        p = np.asarray(pids)
        q = (self.ev[np.ix_(h, p)] + lam) / (self.ev_row[h, None] + beta * lam)
        # the null word competes with the words said; it learns like any word, so percepts that
        # are often in view unnamed end up explained by it
        nullw = float(self.params["null_word"])
        qn = nullw * (self.ev_null[p] + lam) / (self.ev_null_total + beta * lam)
        z = q.sum(axis=0) + qn
        a = q / z
        an = qn / z
        if nullw > 0:
            self.ev_null[p] += an
            self.ev_null_total += float(an.sum())
        if phrases:
            members = [phrases.get(u, (u,)) for u in heads]
            units = np.fromiter((m for ms in members for m in ms), dtype=np.int64)
            a = np.repeat(a, [len(ms) for ms in members], axis=0)
        else:
            units = h.astype(np.int64)
        self.ev[np.ix_(units, p)] += a
        self.ev_row[units] += a.sum(axis=1)
        self.moved.update(units.tolist())
        return Contribution(units, a, an)

    def fresh_shares(self, unit: int, record: SituationRecord) -> tuple[np.ndarray, np.ndarray]:
        """The share of each of the situation's percepts that ``unit`` would get now if it had no
        evidence yet, against the other (non-auxiliary) words of the situation and the null word
        with their current evidence (:mod:`services.grounding.one_shot`).

        Returns
        -------
        percepts : ndarray of int, shape (k,)
        shares : ndarray of float, shape (k,)
        """
        context = self.fresh_context()
        p, others, _ = self.others_pull(unit, record, context)
        if not len(p):
            return p, np.zeros(0)
        z = self.fresh_base(p)
        if others is not None:
            z = z + others
        return p, context[2] / z

    def fresh_context(self) -> tuple[dict[int, int], np.ndarray, float]:
        """What :meth:`others_pull` reads besides the evidence: the phrase heads (member ->
        head), the auxiliary mask, bool (n_units,), and ``q0``, the ``q(p|w)`` of a word with no
        evidence (``1 / beta``)."""
        c = self.counts
        _, head_of = c.phrases.chains()
        return head_of, c.auxiliary_mask(self.params["aux_factor"]), 1.0 / max(len(c.percepts), 1)

    def others_pull(self, unit: int, record: SituationRecord, context) -> tuple[np.ndarray, np.ndarray | None, list[int]]:
        """The part of :meth:`fresh_shares` that the other words of the situation make: for each
        of its percepts, ``sum q(p|w')`` over its other non-auxiliary words.

        It reads the evidence rows of those words, their auxiliary status and the phrase heads
        (``context``, :meth:`fresh_context`) and the number of percepts, and nothing of the null
        word.

        Returns
        -------
        percepts : ndarray of int, shape (k,)
        others : ndarray of float, shape (k,), or None
            None when the situation has no other non-auxiliary word (or no percept).
        heads : list of int
            Every other phrase head of the situation, auxiliary or not (what the sum depends on).
        """
        p = np.asarray(record.percepts, dtype=np.int64)
        head_of, aux, _ = context
        head = head_of.get(unit, unit)
        heads = [u for u in dict.fromkeys(head_of.get(v, v) for v in record.raw) if u != head]
        if not len(p):
            return p, None, heads
        others = [u for u in heads if not aux[u]]
        if not others:
            return p, None, heads
        c = self.counts
        lam = float(self.params["smoothing"])
        beta = max(len(c.percepts), 1)
        h = np.asarray(others)
        return p, ((self.ev[np.ix_(h, p)] + lam) / (self.ev_row[h, None] + beta * lam)).sum(axis=0), heads

    def fresh_base(self, p: np.ndarray) -> np.ndarray:
        """The rest of the denominator of :meth:`fresh_shares` for percepts ``p`` (int (k,)):
        ``q0`` plus the null word's pull, which changes with every situation learned."""
        c = self.counts
        lam = float(self.params["smoothing"])
        beta = max(len(c.percepts), 1)
        q0 = 1.0 / beta  # (0 + lam) / (0 + beta * lam): a word with no evidence
        return q0 + float(self.params["null_word"]) * (self.ev_null[p] + lam) / (self.ev_null_total + beta * lam)

    def _remove_evidence(self, pids: list[int], contribution: Contribution | None) -> None:
        if contribution is None:
            return
        self.ev[np.ix_(contribution.units, np.asarray(pids))] -= contribution.weights
        self.ev_row[contribution.units] -= contribution.weights.sum(axis=1)
        self.moved.update(contribution.units.tolist())
        self.ev_null[np.asarray(pids)] -= contribution.null
        self.ev_null_total -= float(contribution.null.sum())

    # ------------------------------------------------------------------ selection
    def nonreferential_mask(self, visible: np.ndarray) -> np.ndarray:
        c = self.counts
        n = len(c.units)
        mask = np.zeros(n, dtype=bool)
        if not c.percepts:
            return mask
        self._refresh_rows()
        wo = c.wo[:n]
        best = self._best[:n]
        enough = wo >= self.params["nonref_min_count"]
        mask[enough] = best[enough] / wo[enough] <= self.params["nonref_threshold"]
        return mask & visible

    def _refresh_rows(self) -> None:
        """Recompute best score and candidates of the words changed since last time."""
        if not self._dirty:
            return
        rows = np.fromiter(self._dirty, dtype=np.int64)
        self._dirty.clear()
        npc = len(self.counts.percepts)
        k = self._cand_p.shape[1]
        self._cand_p[rows] = -1
        self._cand_s[rows] = 0.0
        if npc == 0:
            self._best[rows] = 0.0
            return
        by_name = self.counts.ranks().percepts_by_name
        sub = self.ev[rows][:, by_name]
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

    def select(self, content, rejected=frozenset()):
        nw, npc = len(self.counts.units), len(self.counts.percepts)
        self._refresh_rows()
        # rows in name order, each row's candidates by score then percept name: a stable sort
        # by score alone then yields the full tie-break order of sort_pairs, at one sort's cost
        by_name = self.counts.ranks().units_by_name
        rows = by_name[content[by_name]]
        cp = self._cand_p[rows]
        ok = cp >= 0
        wi = np.broadcast_to(rows[:, None], cp.shape)[ok]
        pj = cp[ok]
        s = self._cand_s[rows][ok]
        if rejected:
            keep = not_rejected(wi, pj, rejected)
            wi, pj, s = wi[keep], pj[keep], s[keep]
        order = np.argsort(-s, kind="stable")
        ws, ps = wi[order], pj[order]
        w2p, rnd = exclusive_rounds(ws, ps, nw, npc)
        # percept -> word among the words grounded in the percept (every word with a candidate
        # grounds, so the two maps agree); E / PO orders a percept's words as E does, hence the
        # first such pair in the sorted list names the percept
        p2w = np.full(npc, -1, dtype=np.int64)
        mine = np.flatnonzero(w2p[ws] == ps)
        first = mine[first_positions(ps[mine], npc)]
        p2w[ps[first]] = ws[first]
        return w2p, rnd, p2w

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        nw, npc = len(self.counts.units), len(self.counts.percepts)
        ei, ej = np.nonzero(self.ev[:nw, :npc])
        return {"ev": [[int(a), int(b), float(self.ev[a, b])] for a, b in zip(ei, ej)],
                # stored, not re-summed: the live row sums are accumulated in arrival order, and
                # a re-summation differs in the last bits, which would make a restart change
                # confidences
                "ev_row": self.ev_row[:nw].tolist(),
                "ev_null": self.ev_null[:npc].tolist(),
                "ev_null_total": self.ev_null_total}

    def set_state(self, state: dict) -> None:
        nw, npc = len(self.counts.units), len(self.counts.percepts)
        for a, b, c in state.get("ev", []):
            self.ev[a, b] = c
        self.ev_row[:nw] = state["ev_row"] if "ev_row" in state else self.ev[:nw].sum(axis=1)
        if "ev_null" in state:
            self.ev_null[:npc] = state["ev_null"]
            self.ev_null_total = float(state["ev_null_total"])
        self._dirty = set(range(nw))
        self.moved = set(range(nw))
