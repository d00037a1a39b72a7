"""Gathering one situation's joint stream from the chunks it arrives in.

A robot driver streams an action as ``robot/joints`` chunks. They may arrive in any order and more
than once (a replay, a retransmission); the action is complete with the chunk marked ``end``. A
stream whose ``end`` never comes (the driver crashed, a message was lost) is closed after a quiet
time without new chunks, with a warning, so that the situation still gets its features.

A situation may also arrive as several *copies* of its stream: a driver that republishes it (after a
timeout) re-stamps the same recorded samples with the new time, and a service that restarted in
between gets both publications together from the delivery cache, their chunks interleaved. Chunk
digests cannot see that (the stamps differ), so the stream is checked as a whole when it is
complete, and exactly one copy is kept, never a merge of two (:func:`select_copy`).

The assembler is pure: the caller passes the current time (``now``, seconds on any monotonic
clock) to :meth:`ActionAssembler.add` and :meth:`ActionAssembler.poll`, and runs the clock.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np


@dataclass
class Assembled:
    """One situation's whole stream, sorted by time.

    Attributes
    ----------
    situation : str
    t : ndarray of shape (T,), float64
        Strictly increasing sample times, s.
    channels : dict of str -> ndarray of shape (T,), float64
        Every channel any chunk carried; samples of a chunk that lacked a channel are NaN.
    subaction : ndarray of shape (T,), int64, or None
        The teleoperator's marks, or None when not every chunk carried them.
    ended : bool
        True when the ``end`` chunk arrived, False when the quiet time closed the stream.
    n_chunks : int
        Distinct chunks used.
    notes : list of str
        What was odd about the stream (dropped duplicate samples, marks on only some chunks, a second
        copy of the stream, ...).
    copies : int
        How many copies of the stream were received (1 normally); only one was used.
    """

    situation: str
    t: np.ndarray
    channels: dict[str, np.ndarray]
    subaction: np.ndarray | None
    ended: bool
    n_chunks: int
    notes: list[str] = field(default_factory=list)
    copies: int = 1


@dataclass(eq=False)
class Chunk:
    """One received JointSamples chunk (float64 stamps and channels, int64 marks)."""

    t: np.ndarray
    channels: dict[str, np.ndarray]
    marks: np.ndarray | None
    end: bool


@dataclass
class _Pending:
    chunks: list[Chunk] = field(default_factory=list)
    digests: dict[bytes, Chunk] = field(default_factory=dict)
    n_samples: int = 0
    end_seen: bool = False
    last_arrival: float = 0.0


def validate_chunk(t: np.ndarray, channels: Mapping[str, np.ndarray], subaction: np.ndarray | None) -> None:
    """Raise ValueError naming the field when a chunk's arrays do not fit together.

    ``t`` must be 1-D and finite; every channel and the marks must have ``len(t)`` samples.
    NaN channel samples are allowed here (a dropped reading is repaired later).
    """
    t = np.asarray(t)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t: expected a non-empty 1-D array, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError("t: contains NaN or infinity")
    if not channels:
        raise ValueError("channels: empty")
    check_lengths(t, channels, subaction)


def check_lengths(t: np.ndarray, channels: Mapping[str, np.ndarray], subaction: np.ndarray | None) -> None:
    """Raise ValueError naming the field when a channel or the marks do not have ``len(t)`` samples."""
    for name, v in channels.items():
        if np.shape(v) != t.shape:
            raise ValueError(f"channels.{name}: {np.shape(v)} samples where t has {t.shape}")
    if subaction is not None and np.shape(subaction) != t.shape:
        raise ValueError(f"subaction: {np.shape(subaction)} marks where t has {t.shape}")


def _digest(t: np.ndarray, channels: Mapping[str, np.ndarray], subaction: np.ndarray | None) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(t, dtype="<f8").tobytes())
    for name in sorted(channels):
        h.update(name.encode())
        h.update(np.ascontiguousarray(channels[name], dtype="<f8").tobytes())
    if subaction is not None:
        h.update(np.ascontiguousarray(subaction, dtype="<i8").tobytes())
    return h.digest()


class ActionAssembler:
    """Collects chunks per situation and hands out complete streams.

    Parameters
    ----------
    quiet_time : float
        Seconds without a new chunk after which a stream with no ``end`` is closed anyway.
    settle_time : float
        Seconds to wait after the ``end`` chunk for stragglers (a chunk sent before ``end`` but
        delivered after it); every chunk arriving meanwhile is still included.
    max_samples : int
        Refuse a situation growing beyond this many samples (a runaway producer).
    remember : int
        How many finished situations are remembered, so that their repeats are ignored.
    """

    def __init__(self, quiet_time: float = 5.0, settle_time: float = 0.25, max_samples: int = 500_000,
                 remember: int = 100_000):
        if quiet_time <= 0 or settle_time < 0:
            raise ValueError("quiet_time must be > 0 and settle_time >= 0")
        self.quiet_time = float(quiet_time)
        self.settle_time = float(settle_time)
        self.max_samples = int(max_samples)
        self.remember = int(remember)
        self._pending: dict[str, _Pending] = {}
        self._finished: OrderedDict[str, None] = OrderedDict()

    @property
    def pending(self) -> list[str]:
        """Situations with chunks waiting."""
        return list(self._pending)

    def is_finished(self, situation: str) -> bool:
        return situation in self._finished

    def add(self, situation: str, t: np.ndarray, channels: Mapping[str, np.ndarray],
            subaction: np.ndarray | None, end: bool, now: float) -> str:
        """Take one chunk.

        Returns
        -------
        {"added", "duplicate", "empty", "finished"}
            ``"duplicate"``: the same chunk was already held; ``"empty"``: a chunk without
            samples and without ``end``; ``"finished"``: the situation's features were already
            produced, the chunk changes nothing. A chunk without samples but with ``end`` is
            "added": it closes the stream.

        Raises
        ------
        ValueError
            The chunk is malformed (see :func:`validate_chunk`) or the situation grew too long;
            other situations are unaffected.
        """
        if situation in self._finished:
            return "finished"
        if np.size(t) == 0 and np.ndim(t) == 1:
            # An empty chunk can only say "end" (a driver closing the stream after the fact).
            if not end:
                return "empty"
            p = self._pending.setdefault(situation, _Pending())
            p.end_seen, p.last_arrival = True, now
            return "added"
        validate_chunk(t, channels, subaction)
        p = self._pending.get(situation)
        if p is None:
            p = self._pending[situation] = _Pending()
        digest = _digest(t, channels, subaction)
        p.last_arrival = now
        if digest in p.digests:
            p.end_seen |= bool(end)
            p.digests[digest].end |= bool(end)    # the same samples, now known to close the stream
            return "duplicate"
        if p.n_samples + len(t) > self.max_samples:
            del self._pending[situation]
            self._mark_finished(situation)
            raise ValueError(f"stream longer than {self.max_samples} samples; situation dropped")
        chunk = Chunk(np.asarray(t, dtype=np.float64),
                      {k: np.asarray(v, dtype=np.float64) for k, v in channels.items()},
                      None if subaction is None else np.asarray(subaction, dtype=np.int64), bool(end))
        p.digests[digest] = chunk
        p.chunks.append(chunk)
        p.n_samples += len(t)
        p.end_seen |= bool(end)
        return "added"

    def poll(self, now: float) -> list[Assembled]:
        """Streams that are complete at time ``now``: ended and settled, or quiet for ``quiet_time``."""
        ready = []
        for situation, p in list(self._pending.items()):
            idle = now - p.last_arrival
            if (p.end_seen and idle >= self.settle_time) or idle >= self.quiet_time:
                del self._pending[situation]
                self._mark_finished(situation)
                ready.append(_concatenate(situation, p))
        return ready

    def flush(self) -> list[Assembled]:
        """Every pending stream, complete or not (at shutdown)."""
        return self.poll(float("inf"))

    def _mark_finished(self, situation: str) -> None:
        self._finished[situation] = None
        while len(self._finished) > self.remember:
            self._finished.popitem(last=False)


def _concatenate(situation: str, p: _Pending) -> Assembled:
    if not p.chunks:
        return Assembled(situation=situation, t=np.zeros(0), channels={}, subaction=None, ended=p.end_seen,
                         n_chunks=0, notes=["only an empty end chunk arrived"])
    chunks, copies, notes = select_copy(p.chunks)
    names = sorted({name for c in chunks for name in c.channels})
    t = np.concatenate([c.t for c in chunks])
    channels = {}
    for name in names:
        channels[name] = np.concatenate([c.channels.get(name, np.full(c.t.shape, np.nan)) for c in chunks])
    missing = [name for name in names if any(name not in c.channels for c in chunks)]
    if missing:
        notes.append(f"channels {missing} absent from some chunks (NaN there)")
    have_marks = all(c.marks is not None for c in chunks)
    if not have_marks and any(c.marks is not None for c in chunks):
        notes.append("subaction marks on only some chunks; ignored")
    marks = np.concatenate([c.marks for c in chunks]) if have_marks else None
    # Stable sort so that, among samples with equal stamps, the first-arrived one is kept.
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.ones(t.shape, dtype=bool)
    keep[1:] = np.diff(t) > 0
    if not keep.all():
        notes.append(f"{int((~keep).sum())} samples with repeated time stamps dropped")
    t = t[keep]
    channels = {k: v[order][keep] for k, v in channels.items()}
    if marks is not None:
        marks = marks[order][keep]
    return Assembled(situation=situation, t=t, channels=channels, subaction=marks, ended=p.end_seen,
                     n_chunks=len(chunks), notes=notes, copies=copies)


def select_copy(chunks: list[Chunk]) -> tuple[list[Chunk], int, list[str]]:
    """Find the copies of a situation's stream among its distinct chunks and keep one of them.

    Two kinds of copy are recognised:

    1. *Re-stamped*: the same samples published again with every stamp moved by an offset (a
       driver's republication). Evidence: two end chunks whose last samples are equal and whose
       stamps differ by one constant offset (only one end chunk closes one copy, so a single genuine
       stream never shows this, however many of its idle chunks look alike). A chunk is then a
       repeat when most of its samples have an equal sample (all channels and the mark) exactly
       one such offset earlier; repeats and any chunk starting after the earliest end are dropped.
       The earliest copy in time is kept: the first publication, which an uninterrupted service
       would have used, and a choice that does not depend on the order a cache replays chunks in.
    2. *Restarted*: time goes back and the stream starts over with other samples (the same stamps
       carrying other values, stamps between those held, or samples after the end chunk). Chunks are
       taken in arrival order; each joins the newest copy it agrees with (overlapping chunks agree
       when they have the same stamps and values there; nothing lies after a copy's end chunk), or
       starts a new copy. The first copy with an end chunk is kept (the first complete one), else
       the first copy.

    Parameters
    ----------
    chunks : list of Chunk
        The situation's distinct non-empty chunks, in arrival order.

    Returns
    -------
    kept : list of Chunk
        The chunks of the copy kept, in arrival order.
    copies : int
        How many copies were found (1: nothing was dropped).
    notes : list of str
        One warning per kind of copy found, naming what was kept and dropped.
    """
    notes = []
    tol = _stamp_tolerance(chunks)
    offsets, ends = _restamp_offsets(chunks, tol)
    copies = 1
    if offsets:
        names = sorted({name for c in chunks for name in c.channels})
        values = [_sample_values(c, names) for c in chunks]
        t_all = np.concatenate([c.t for c in chunks])
        v_all = np.concatenate(values)
        order = np.argsort(t_all, kind="stable")
        t_all, v_all = t_all[order], v_all[order]
        first_end = min(c.t.max() for c in chunks if c.end)
        kept = []
        for c, v in zip(chunks, values):
            repeat = any(_has_twin(c.t - d, v, t_all, v_all, tol).mean() > 0.5 for d in offsets)
            if not repeat and c.t.min() <= first_end + tol:
                kept.append(c)
        if not kept:    # every chunk a repeat: only idle samples equal at every offset; keep the first end
            kept = [min((c for c in chunks if c.end), key=lambda c: c.t.max())]
        copies = len(ends)
        shown = ", ".join(f"{e - ends[0]:+.3f} s" for e in ends[1:])
        notes.append(f"second copy of the stream received ({copies} copies: the same samples re-stamped by {shown}): "
                     f"{len(chunks) - len(kept)} of {len(chunks)} chunks dropped, the earliest copy kept, "
                     f"not merged")
        chunks = kept
    groups = _split_restarts(chunks, tol)
    if len(groups) > 1:
        complete = [i for i, g in enumerate(groups) if any(c.end for c in g)]
        pick = complete[0] if complete else 0
        dropped = sum(len(g) for i, g in enumerate(groups) if i != pick)
        why = "the first with its end chunk" if complete else "none has an end chunk"
        notes.append(f"the stream restarted ({len(groups)} copies that disagree on their samples): kept copy "
                     f"{pick + 1} in arrival order ({why}, {len(groups[pick])} chunks), {dropped} chunks of the "
                     f"others dropped, not merged")
        copies += len(groups) - 1
        chunks = groups[pick]
    return chunks, copies, notes


def _stamp_tolerance(chunks: list[Chunk]) -> float:
    # A driver that converts its stamps anew may land a few ulps off an exact shift (an ulp is
    # 2.4e-7 s at a wall clock's 1.7e9 s); sample intervals (>= 1 ms) are far above this.
    biggest = float(np.abs(np.concatenate([c.t for c in chunks])).max())
    return 1e-6 + 8 * float(np.spacing(biggest))


def _sample_values(c: Chunk, names: list[str]) -> np.ndarray:
    """(T, len(names) + 1): the channels in ``names`` order (NaN when absent) and the mark (NaN when none)."""
    cols = [c.channels.get(name, np.full(c.t.shape, np.nan)) for name in names]
    cols.append(np.full(c.t.shape, np.nan) if c.marks is None else c.marks.astype(np.float64))
    return np.column_stack(cols)


def _same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rows equal, NaN equal to NaN (a re-stamped copy repeats its dropped readings too)."""
    return np.all((a == b) | (np.isnan(a) & np.isnan(b)), axis=-1)


def _compatible(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rows equal where both have a value: a NaN (a dropped reading, an absent channel or absent
    marks) does not contradict a value that another chunk has for the same stamp."""
    return np.all((a == b) | np.isnan(a) | np.isnan(b), axis=-1)


def _restamp_offsets(chunks: list[Chunk], tol: float) -> tuple[list[float], list[float]]:
    """Offsets > 0 between pairs of end chunks that carry the same last samples, stamps shifted,
    and the last stamps of the end chunks in such pairs (one per copy)."""
    ends = sorted((c for c in chunks if c.end), key=lambda c: c.t.max())
    # One end chunk per copy: a handful. A driver flagging every chunk "end" gets the earliest end
    # compared with the others only, not every pair.
    firsts = ends if len(ends) <= 16 else ends[:1]
    offsets, last = [], []
    for i, a in enumerate(firsts):
        for b in ends[i + 1:]:
            if sorted(a.channels) != sorted(b.channels) or (a.marks is None) != (b.marks is None):
                continue
            names = sorted(a.channels)
            ia, ib = np.argsort(a.t), np.argsort(b.t)
            k = min(a.t.size, b.t.size)         # chunk boundaries may differ: compare the common tail
            ia, ib = ia[-k:], ib[-k:]
            shift = b.t[ib] - a.t[ia]
            if np.ptp(shift) > tol or shift[-1] <= tol:
                continue
            if _same(_sample_values(a, names)[ia], _sample_values(b, names)[ib]).all():
                offsets.append(float(np.median(shift)))
                last += [float(a.t.max()), float(b.t.max())]
    return _cluster(offsets, tol), _cluster(last, tol)


def _cluster(offsets: list[float], tol: float) -> list[float]:
    out: list[float] = []
    for d in sorted(offsets):
        if not out or d - out[-1] > 2 * tol:
            out.append(d)
    return out


def _has_twin(q: np.ndarray, v: np.ndarray, t_all: np.ndarray, v_all: np.ndarray, tol: float) -> np.ndarray:
    """For each query stamp ``q[i]``, whether a sample within ``tol`` of it has the values ``v[i]``."""
    lo = np.searchsorted(t_all, q - tol, side="left")
    hi = np.searchsorted(t_all, q + tol, side="right")
    found = np.zeros(q.shape, dtype=bool)
    for k in range(int((hi - lo).max(initial=0))):    # a few candidates at most (overlaps, equal stamps)
        j = lo + k
        ok = j < hi
        found |= ok & _same(v_all[np.where(ok, j, 0)], v)
    return found


def _agree(a: Chunk, b: Chunk) -> bool:
    """Whether two chunks can belong to one copy: where their time spans overlap they hold the
    same stamps with the same values, and neither has samples after the other's end chunk."""
    if (a.end and b.t.max() > a.t.max()) or (b.end and a.t.max() > b.t.max()):
        return False
    lo, hi = max(a.t.min(), b.t.min()), min(a.t.max(), b.t.max())
    if lo > hi:
        return True
    ma, mb = (a.t >= lo) & (a.t <= hi), (b.t >= lo) & (b.t <= hi)
    ia, ib = np.flatnonzero(ma)[np.argsort(a.t[ma])], np.flatnonzero(mb)[np.argsort(b.t[mb])]
    if not np.array_equal(a.t[ia], b.t[ib]):
        return False
    for name in set(a.channels) & set(b.channels):
        if not _compatible(a.channels[name][ia, None], b.channels[name][ib, None]).all():
            return False
    return a.marks is None or b.marks is None or np.array_equal(a.marks[ia], b.marks[ib])


def _all_agree(chunks: list[Chunk]) -> bool:
    """Whether every pair of chunks agrees (see :func:`_agree`), in O(N log N) over all samples:
    no chunk's span holds a stamp it lacks, equal stamps carry equal values, nothing lies after an
    end chunk. The common case (one copy) is decided here without comparing pairs."""
    ends = [c.t.max() for c in chunks if c.end]
    t_all = np.concatenate([c.t for c in chunks])
    if ends and t_all.max() > min(ends):
        return False
    stamps = np.unique(t_all)
    starts = np.cumsum([0] + [c.t.size for c in chunks[:-1]])
    lo, hi = np.minimum.reduceat(t_all, starts), np.maximum.reduceat(t_all, starts)
    # Distinct stamps per chunk: its size, unless its stamps are not increasing (rare: count them).
    rising = np.ones(t_all.shape, dtype=bool)
    rising[1:] = np.diff(t_all) > 0
    rising[starts] = True
    own = np.array([c.t.size if ok else np.unique(c.t).size
                    for c, ok in zip(chunks, np.logical_and.reduceat(rising, starts))])
    inside = np.searchsorted(stamps, hi, side="right") - np.searchsorted(stamps, lo, side="left")
    if np.any(inside != own):
        return False
    names = sorted({name for c in chunks for name in c.channels})
    order = np.argsort(t_all, kind="stable")
    t_sorted = t_all[order]
    twice = np.flatnonzero(t_sorted[1:] == t_sorted[:-1])
    if twice.size == 0:
        return True
    # A channel absent from a chunk is not a disagreement: compare with NaN as a wildcard there.
    v = np.concatenate([_sample_values(c, names) for c in chunks])[order]
    return bool(_compatible(v[twice], v[twice + 1]).all())


def _split_restarts(chunks: list[Chunk], tol: float) -> list[list[Chunk]]:
    if _all_agree(chunks):
        return [chunks]
    groups: list[list[Chunk]] = []
    spans: list[np.ndarray] = []                 # per group: (n, 2) start and end of its chunks
    ends: list[list[Chunk]] = []
    for c in chunks:
        c0, c1 = c.t.min(), c.t.max()
        for i in reversed(range(len(groups))):
            g, span = groups[i], spans[i]
            # Only the chunks whose spans overlap need a look, plus the end chunks (nothing after them).
            near = np.flatnonzero((span[:, 0] <= c1) & (span[:, 1] >= c0))
            others = [g[j] for j in near] + ends[i]
            if all(_agree(c, x) for x in others) and not (c.end and span[:, 1].max() > c1):
                g.append(c)
                spans[i] = np.vstack([span, [c0, c1]])
                if c.end:
                    ends[i].append(c)
                break
        else:
            groups.append([c])
            spans.append(np.array([[c0, c1]]))
            ends.append([c] if c.end else [])
    return groups


def repair_gaps(t: np.ndarray, x: np.ndarray, binary: bool = False) -> tuple[np.ndarray, int]:
    """Fill NaN samples of one channel from their neighbours in time.

    Parameters
    ----------
    t : ndarray of shape (T,)
        Sample times, s, increasing.
    x : ndarray of shape (T,)
        The channel, NaN where a reading was dropped.
    binary : bool
        Fill from the nearest valid sample instead of interpolating (a 0/1 flag stays 0/1).

    Returns
    -------
    filled : ndarray of shape (T,)
    n_filled : int
        How many samples were NaN.

    Raises
    ------
    ValueError
        When the channel has no valid sample at all.
    """
    bad = ~np.isfinite(x)
    n = int(bad.sum())
    if n == 0:
        return x, 0
    if n == x.size:
        raise ValueError("no valid sample")
    good = ~bad
    if binary:
        idx = np.searchsorted(t[good], t[bad])
        lo = np.clip(idx - 1, 0, good.sum() - 1)
        hi = np.clip(idx, 0, good.sum() - 1)
        tg, xg = t[good], x[good]
        nearest = np.where(np.abs(t[bad] - tg[lo]) <= np.abs(tg[hi] - t[bad]), xg[lo], xg[hi])
        out = x.copy()
        out[bad] = nearest
        return out, n
    out = x.copy()
    out[bad] = np.interp(t[bad], t[good], x[good])
    return out, n
