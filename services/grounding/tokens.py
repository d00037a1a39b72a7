"""Utterances into units: the lower-cased whitespace split, and multiword units joined again.

A front end may give multiword units as tokens ("lift up"); plain text then has to be read with
the same units, longest first, so that "lift up the cup" gives ``["lift up", "the", "cup"]`` once
"lift up" is known. The grounding engine and the experiment's Bayesian baseline both read text
this way (:class:`MultiwordUnits`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def raw_units(text: str | None, tokens: Sequence[str] | None) -> list[str]:
    """An utterance's units: a front end's ``tokens`` (lower-cased, blank ones dropped) if given,
    else ``text`` lower-cased and split on whitespace (empty for None)."""
    if tokens is not None:
        return [str(t).lower() for t in tokens if str(t).strip()]
    if text is None:
        return []
    return text.lower().split()


class MultiwordUnits:
    """The known units of more than one word, indexed by their first word, longest first.

    Parameters
    ----------
    units : iterable of str, optional
        Units to know from the start; single words among them are ignored.
    """

    def __init__(self, units: Iterable[str] = ()):
        self._by_first: dict[str, list[tuple[str, ...]]] = {}
        for unit in units:
            self.add(unit)

    def __bool__(self) -> bool:
        return bool(self._by_first)

    def add(self, unit: str) -> None:
        """Know ``unit``; a no-op for a single word."""
        words = tuple(unit.split())
        if len(words) > 1:
            self._by_first.setdefault(words[0], []).append(words)
            self._by_first[words[0]].sort(key=len, reverse=True)

    def copy(self) -> "MultiwordUnits":
        """An independent copy (a snapshot for another thread to read)."""
        out = MultiwordUnits()
        out._by_first = {k: list(v) for k, v in self._by_first.items()}
        return out

    def join(self, words: Sequence[str]) -> list[str]:
        """``words`` (lower-cased, one word each) with every known multiword unit joined into one
        unit, the longest match first, left to right.

        Returns
        -------
        units : list of str
            At most ``len(words)`` units.
        """
        if not self._by_first:
            return list(words)
        out: list[str] = []
        i = 0
        while i < len(words):
            for cand in self._by_first.get(words[i], ()):
                if tuple(words[i:i + len(cand)]) == cand:
                    out.append(" ".join(cand))
                    i += len(cand)
                    break
            else:
                out.append(words[i])
                i += 1
        return out

    def tokenize(self, text: str) -> list[str]:
        """``text`` lower-cased, split on whitespace, the known multiword units joined."""
        return self.join(text.lower().split())
