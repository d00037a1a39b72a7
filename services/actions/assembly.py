"""Gathering one situation's joint stream from the chunks it arrives in.

A robot driver streams an action as ``robot/joints`` chunks numbered by ``seq`` from 0, the last
one marked ``end``. A chunk is identified by ``(situation, seq)``: the first chunk received for a
number is kept and later ones with that number are ignored, whatever they carry (a driver that
sends the action again re-stamps the same chunks under the same numbers). Chunks may arrive in any
order; the stream is complete once the ``end`` chunk and every chunk numbered before it are held. A
stream that stays incomplete (the driver crashed, a chunk was lost) is closed after a quiet time
without new chunks, with a note naming what is missing, so that the situation still gets its
features.

The assembler is pure: the caller passes the current time (``now``, seconds on any monotonic
clock) to :meth:`ActionAssembler.add` and :meth:`ActionAssembler.poll`, and runs the clock.
"""

from __future__ import annotations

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
        True when the ``end`` chunk arrived, False when the quiet time closed the stream without it.
    n_chunks : int
        Chunks used (numbered up to the ``end`` chunk's ``seq``).
    missing : list of int
        ``seq`` numbers below the last one held (the ``end`` chunk's, when it came) that never
        arrived; empty for a complete stream.
    notes : list of str
        What was odd about the stream (missing chunks, chunks numbered after the end, samples with
        repeated stamps, marks on only some chunks, ...).
    """

    situation: str
    t: np.ndarray
    channels: dict[str, np.ndarray]
    subaction: np.ndarray | None
    ended: bool
    n_chunks: int
    missing: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass(eq=False)
class Chunk:
    """One received JointSamples chunk (float64 stamps and channels, int64 marks)."""

    t: np.ndarray
    channels: dict[str, np.ndarray]
    marks: np.ndarray | None
    end: bool


@dataclass
class _Pending:
    chunks: dict[int, Chunk] = field(default_factory=dict)    # seq -> the first chunk received
    n_samples: int = 0
    end_seq: int | None = None      # the smallest seq of an end chunk held
    held_to_end: int = 0            # chunks held numbered <= end_seq
    last_arrival: float = 0.0

    @property
    def complete(self) -> bool:
        return self.end_seq is not None and self.held_to_end == self.end_seq + 1


def validate_chunk(t: np.ndarray, channels: Mapping[str, np.ndarray], subaction: np.ndarray | None) -> None:
    """Raise ValueError naming the field when a chunk's arrays do not fit together.

    ``t`` must be 1-D and finite; every channel and the marks must have ``len(t)`` samples; a chunk
    with samples needs a channel. NaN channel samples are allowed here (a dropped reading is
    repaired later).
    """
    t = np.asarray(t)
    if t.ndim != 1:
        raise ValueError(f"t: expected a 1-D array, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError("t: contains NaN or infinity")
    if t.size and not channels:
        raise ValueError("channels: empty")
    check_lengths(t, channels, subaction)


def check_lengths(t: np.ndarray, channels: Mapping[str, np.ndarray], subaction: np.ndarray | None) -> None:
    """Raise ValueError naming the field when a channel or the marks do not have ``len(t)`` samples."""
    for name, v in channels.items():
        if np.shape(v) != t.shape:
            raise ValueError(f"channels.{name}: {np.shape(v)} samples where t has {t.shape}")
    if subaction is not None and np.shape(subaction) != t.shape:
        raise ValueError(f"subaction: {np.shape(subaction)} marks where t has {t.shape}")


class ActionAssembler:
    """Collects chunks per situation and hands out complete streams.

    Parameters
    ----------
    quiet_time : float
        Seconds without a new chunk (a repeat of a held ``seq`` does not count) after which an
        incomplete stream (no ``end`` chunk, or a chunk before it missing) is closed anyway.
    max_samples : int
        Refuse a situation growing beyond this many samples (a runaway producer).
    max_chunks : int
        Refuse a chunk numbered ``seq >= max_chunks`` (an action is a few tens of chunks; a huge
        number would make every lower one "missing").
    remember : int
        How many finished situations are remembered, so that their repeats are ignored (each with
        what the caller kept of it, :meth:`keep`).
    """

    def __init__(self, quiet_time: float = 5.0, max_samples: int = 500_000, max_chunks: int = 100_000,
                 remember: int = 100_000):
        if quiet_time <= 0:
            raise ValueError("quiet_time must be > 0")
        self.quiet_time = float(quiet_time)
        self.max_samples = int(max_samples)
        self.max_chunks = int(max_chunks)
        self.remember = int(remember)
        self._pending: dict[str, _Pending] = {}
        # finished situation -> what the caller kept of its stream (None: nothing), oldest first
        self._finished: OrderedDict[str, object] = OrderedDict()

    @property
    def pending(self) -> list[str]:
        """Situations with chunks waiting."""
        return list(self._pending)

    def is_finished(self, situation: str) -> bool:
        return situation in self._finished

    def keep(self, situation: str, result) -> None:
        """Remember ``result`` (the actions service: the encoded ActionFeatures) with a finished
        situation, for as long as the situation is remembered; ignored for one that is not."""
        if situation in self._finished:
            self._finished[situation] = result

    def kept(self, situation: str):
        """What :meth:`keep` remembered with a finished situation (None: nothing, or not remembered)."""
        return self._finished.get(situation)

    def add(self, situation: str, seq: int, t: np.ndarray, channels: Mapping[str, np.ndarray],
            subaction: np.ndarray | None, end: bool, now: float) -> str:
        """Take one chunk.

        Parameters
        ----------
        situation : str
        seq : int
            The chunk's number within the situation's action, from 0.
        t : ndarray of shape (T,)
            Sample times, s; T may be 0 (a chunk that only says ``end``).
        channels : mapping of str -> ndarray of shape (T,)
        subaction : ndarray of shape (T,), int, or None
        end : bool
            True on the action's last chunk.
        now : float
            Arrival time, s, on the caller's monotonic clock.

        Returns
        -------
        {"added", "duplicate", "finished"}
            ``"duplicate"``: a chunk with this ``seq`` is already held; this one is ignored, even
            if it carries other samples. ``"finished"``: the situation's stream was already handed
            out; the chunk changes nothing.

        Raises
        ------
        ValueError
            The chunk is malformed (see :func:`validate_chunk`), its ``seq`` is out of range, or
            the situation grew too long; other situations and the situation's other chunks are
            unaffected (a malformed chunk is not held, so a good one with its ``seq`` may follow).
        """
        if situation in self._finished:
            return "finished"
        if isinstance(seq, bool) or not isinstance(seq, (int, np.integer)) or not 0 <= seq < self.max_chunks:
            raise ValueError(f"seq: expected an integer in [0, {self.max_chunks}), got {seq!r}")
        seq = int(seq)
        p = self._pending.get(situation)
        if p is not None and seq in p.chunks:
            # Not "new" either: a publisher repeating what was held cannot keep a gap open forever.
            return "duplicate"
        validate_chunk(t, channels, subaction)
        if p is None:
            p = self._pending[situation] = _Pending()
        p.last_arrival = now
        if p.n_samples + np.size(t) > self.max_samples:
            del self._pending[situation]
            self._mark_finished(situation)
            raise ValueError(f"stream longer than {self.max_samples} samples; situation dropped")
        p.chunks[seq] = Chunk(np.asarray(t, dtype=np.float64),
                              {k: np.asarray(v, dtype=np.float64) for k, v in channels.items()},
                              None if subaction is None else np.asarray(subaction, dtype=np.int64), bool(end))
        p.n_samples += np.size(t)
        if end and (p.end_seq is None or seq < p.end_seq):
            p.end_seq = seq
            p.held_to_end = sum(1 for k in p.chunks if k <= seq)
        elif p.end_seq is not None and seq <= p.end_seq:
            p.held_to_end += 1
        return "added"

    def poll(self, now: float) -> list[Assembled]:
        """Streams handed out at time ``now``: complete ones, and incomplete ones quiet for ``quiet_time``."""
        ready = []
        for situation, p in list(self._pending.items()):
            if p.complete or now - p.last_arrival >= self.quiet_time:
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


def _seq_list(seqs: list[int], most: int = 10) -> str:
    shown = ", ".join(map(str, seqs[:most]))
    return shown + (f" and {len(seqs) - most} more" if len(seqs) > most else "")


def _concatenate(situation: str, p: _Pending) -> Assembled:
    notes = []
    last = p.end_seq if p.end_seq is not None else max(p.chunks)
    after = sorted(k for k in p.chunks if k > last)
    if after:
        notes.append(f"chunks numbered after the end chunk (seq {last}) ignored: seq {_seq_list(after)}")
    seqs = sorted(k for k in p.chunks if k <= last)
    missing = sorted(set(range(last + 1)) - set(seqs))
    if missing:
        which = f"{last + 1} chunks" if p.end_seq is not None else f"{last + 1} chunks up to seq {last} (no end chunk)"
        notes.append(f"{len(missing)} of the {which} missing: seq {_seq_list(missing)}")
    chunks = [p.chunks[k] for k in seqs if p.chunks[k].t.size]
    if not chunks:
        return Assembled(situation=situation, t=np.zeros(0), channels={}, subaction=None, ended=p.end_seq is not None,
                         n_chunks=len(seqs), missing=missing, notes=notes + ["no samples arrived"])
    names = sorted({name for c in chunks for name in c.channels})
    t = np.concatenate([c.t for c in chunks])
    channels = {}
    for name in names:
        channels[name] = np.concatenate([c.channels.get(name, np.full(c.t.shape, np.nan)) for c in chunks])
    absent = [name for name in names if any(name not in c.channels for c in chunks)]
    if absent:
        notes.append(f"channels {absent} absent from some chunks (NaN there)")
    have_marks = all(c.marks is not None for c in chunks)
    if not have_marks and any(c.marks is not None for c in chunks):
        notes.append("subaction marks on only some chunks; ignored")
    marks = np.concatenate([c.marks for c in chunks]) if have_marks else None
    # Stable sort of the chunks in seq order: among samples with equal stamps, the lowest-numbered
    # chunk's is kept, whatever the order of arrival.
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
    return Assembled(situation=situation, t=t, channels=channels, subaction=marks, ended=p.end_seq is not None,
                     n_chunks=len(seqs), missing=missing, notes=notes)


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
