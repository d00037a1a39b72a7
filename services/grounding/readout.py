"""The learner's selection read out: the mappings document and the read-only lexicon view.

Pure functions of one selection (:class:`~services.grounding.records.Grounding`), the counts and
the mode's table of pair scores; the learner (:mod:`services.grounding.engine`) decides when to
call them and caches the view.
"""

from __future__ import annotations

import numpy as np

from services.grounding.counts import CooccurrenceCounts
from services.grounding.lexicon import LexiconView
from services.grounding.records import Grounding


def confidences(g: Grounding, scores: np.ndarray, us: np.ndarray, ps: np.ndarray, by: np.ndarray) -> list[float]:
    """Confidence of the pairs ``(us[i], ps[i])`` (int (k,) each): score over ``by`` (``WO`` or
    ``PO``, (k,)), and for a one-shot word the share :func:`ground_rare` gave it."""
    conf = (scores[us, ps] / np.maximum(by, 1)).tolist()
    if g.one_shot:
        for i, u in enumerate(us.tolist()):
            if u in g.one_shot:
                conf[i] = g.one_shot[u]
    return conf


def mappings(g: Grounding, counts: CooccurrenceCounts, scores: np.ndarray, n_situations: int) -> dict:
    """The mappings of selection ``g`` (:meth:`CrossSituationalLearner.mappings` gives the fields)."""
    c = counts
    names = c.display_names(g.phrases)
    us = np.flatnonzero(g.w2p >= 0)
    ps = g.w2p[us]
    counts_ = np.rint(c.wp[us, ps]).astype(np.int64).tolist()
    conf = confidences(g, scores, us, ps, c.wo[us])
    words = {names[u]: {"percept": c.percepts[p], "count": n, "confidence": f,
                        "senses": [{"percept": c.percepts[p], "count": n, "confidence": f}]}
             for u, p, n, f in zip(us.tolist(), ps.tolist(), counts_, conf)}
    for u, more in g.senses.items():
        words[names[u]]["senses"] += [{"percept": c.percepts[p], "count": int(round(c.wp[u, p])),
                                       "confidence": float(scores[u, p] / max(c.wo[u], 1))} for p in more]
    ps = np.flatnonzero(g.p2w >= 0)
    us = g.p2w[ps]
    counts_ = np.rint(c.wp[us, ps]).astype(np.int64).tolist()
    conf = confidences(g, scores, us, ps, c.po[ps])
    percepts = {c.percepts[p]: {"word": names[u], "count": n, "confidence": f}
                for u, p, n, f in zip(us.tolist(), ps.tolist(), counts_, conf)}
    auxiliary = sorted(c.unit_name(int(u)) for u in np.flatnonzero(g.auxiliary | g.nonreferential))
    phrases = sorted(c.unit_name(h) for h in g.phrases)
    return {"situations": n_situations, "words": words, "percepts": percepts,
            "auxiliary": auxiliary, "phrases": phrases}


def lexicon_view(g: Grounding, counts: CooccurrenceCounts, scores: np.ndarray, mappings_: dict) -> LexiconView:
    """The immutable snapshot of selection ``g`` that interpreting reads (O(words)), with
    ``mappings_`` its :func:`mappings`."""
    c = counts
    names = c.display_names(g.phrases)
    visible = np.flatnonzero(g.visible).tolist()
    w2p = g.w2p.copy()
    us = np.flatnonzero(w2p >= 0)
    confidence = np.zeros(len(w2p))
    confidence[us] = confidences(g, scores, us, w2p[us], c.wo[us])
    return LexiconView(
        mappings=mappings_, unit_index=dict(c.unit_index), multiword=c.multiword.copy(),
        phrases=g.phrases, names=names,
        # a later unit of the same display name wins, as in the mappings' word map
        index=dict(zip([names[u] for u in visible], visible)), auxiliary=g.auxiliary | g.nonreferential,
        w2p=w2p, confidence=confidence, percepts=tuple(c.percepts))


def cooccurrence(counts: CooccurrenceCounts, word: str, percept: str, n_situations: int) -> dict:
    """Raw counts behind a mapping.

    Returns
    -------
    counts : dict
        ``{"word": WO, "percept": PO, "both": WP, "situations": N}`` (presence counts; a
        phrase's counts are those of its first word; zeros for unknown names).
    """
    c = counts
    u = c.unit_index.get(word, -1)
    if u < 0 and word.split():  # a learned phrase: the counts of its first word
        u = c.unit_index.get(word.split()[0], -1)
    p = c.percept_index.get(percept, -1)
    return {"word": int(c.wo[u]) if u >= 0 else 0,
            "percept": int(c.po[p]) if p >= 0 else 0,
            "both": int(round(c.wp[u, p])) if u >= 0 and p >= 0 else 0,
            "situations": n_situations}
