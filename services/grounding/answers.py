"""Query answers of one lexicon, read from an immutable view and encoded once per selector.

The grounding worker makes a new :class:`Answers` after every change of a learner (a situation
learned, a relabel) from the learner's :class:`~services.grounding.lexicon.LexiconView`, and swaps it
in with one assignment. A query thread takes the current one and answers from it: no lock is
shared with the learner, and the bytes of a selector already asked since the last change are
sent again as they are (``grounding/mappings`` at 5,000 words is 0.31 MB of msgpack, 0.44 MB of JSON).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

from services.grounding.lexicon import LexiconView

#: Encoded answers kept per view; the view is replaced after every change, and with it its answers.
MAX_CACHED = 4096


class Answers:
    """The view of one lexicon and the answers already encoded from it.

    Parameters
    ----------
    view : LexiconView
    max_cached : int
        Selectors whose bytes are kept; beyond it an answer is encoded and not kept.
    """

    def __init__(self, view: LexiconView, max_cached: int = MAX_CACHED):
        self.view = view
        self.max_cached = max_cached
        self._encoded: dict[Hashable, bytes] = {}

    @property
    def mappings(self) -> dict:
        return self.view.mappings

    def get(self, selector: Hashable, encode: Callable[[], bytes]) -> bytes:
        """The bytes answering ``selector``, from ``encode()`` the first time.

        Concurrent query threads may both encode the same selector once; they get equal bytes,
        and either may be kept. An exception from ``encode`` (a bad query) is not cached.
        """
        out = self._encoded.get(selector)
        if out is None:
            out = encode()
            if len(self._encoded) < self.max_cached:
                self._encoded[selector] = out
        return out
