"""Gathering a situation's chunks by their ``seq``: any order, repeats, a missing chunk, the end chunk."""

from __future__ import annotations

import numpy as np
import pytest

from services.actions.assembly import ActionAssembler, repair_gaps
from services.actions.pipeline import ActionPipeline
from services.simulator.trajectories import Trajectory, simulate_action, split_into_chunks


def _chunks(seed: int = 0, seconds: float = 0.5, action: str = "push"):
    tr = simulate_action(action, np.random.default_rng(seed))
    return tr, split_into_chunks(tr, seconds)


def _add(asm: ActionAssembler, situation: str, c: dict, now: float) -> str:
    return asm.add(situation, c["seq"], c["t"], c["channels"], c["subaction"], c["end"], now)


def _joined(chunks: list[dict]) -> Trajectory:
    """The chunks' samples one after the other, as a trajectory (the stream they are cut from)."""
    return Trajectory("", np.concatenate([c["t"] for c in chunks]),
                      {k: np.concatenate([c["channels"][k] for c in chunks]) for k in chunks[0]["channels"]},
                      np.concatenate([c["subaction"] for c in chunks]), [], np.zeros((0, 2)))


def _assert_is(done, tr):
    np.testing.assert_array_equal(done.t, tr.t)
    np.testing.assert_array_equal(done.subaction, tr.subaction)
    assert sorted(done.channels) == sorted(tr.channels)
    for k, v in tr.channels.items():
        np.testing.assert_array_equal(done.channels[k], v)


def _feature(tr):
    return ActionPipeline().run(tr.t, tr.channels, tr.subaction).feature


def _resent(tr, dt: float, factor: float, seconds: float = 0.5) -> list[dict]:
    """The action sent again: every stamp moved by ``dt``, every channel scaled by ``factor``, cut at
    the same samples, so that each chunk carries the ``seq`` of the original chunk it repeats."""
    out = split_into_chunks(tr, seconds)
    for c in out:
        c["t"] = c["t"] + dt
        c["channels"] = {k: v * factor for k, v in c["channels"].items()}
    return out


def test_chunks_in_any_order_with_repeats_give_the_original_stream_as_soon_as_all_are_there():
    tr, chunks = _chunks()
    asm = ActionAssembler(quiet_time=5.0)
    order = np.random.default_rng(2).permutation(len(chunks))
    assert order[-1] != len(chunks) - 1        # the end chunk is not the last to arrive
    statuses = []
    for i in order[:-1]:
        statuses.append(_add(asm, "s1", chunks[i], 0.0))
        assert asm.poll(0.0) == []             # a chunk is still missing
    statuses += [_add(asm, "s1", chunks[i], 0.01) for i in order[:3]]       # repeats
    assert asm.poll(0.01) == []
    statuses.append(_add(asm, "s1", chunks[order[-1]], 0.02))
    assert statuses.count("added") == len(chunks) and statuses.count("duplicate") == 3
    (done,) = asm.poll(0.02)                   # complete: handed out at once, no settling wait
    assert done.ended and done.n_chunks == len(chunks) and done.missing == [] and not done.notes
    _assert_is(done, tr)
    assert _add(asm, "s1", chunks[0], 1.0) == "finished"        # a late repeat changes nothing
    assert asm.poll(10.0) == [] and asm.pending == []


@pytest.mark.parametrize("order", ["after", "interleaved", "shuffled"])
def test_a_resent_action_same_seq_restamped_halved_gives_the_first_copy_feature(order):
    tr, first = _chunks(11, action="move")
    again = _resent(tr, 8.0, 0.5)
    assert [c["seq"] for c in again] == [c["seq"] for c in first] and len(first) > 3
    want = _feature(tr)
    assert not np.array_equal(_feature(_joined(again)).vector, want.vector)    # the copy gives another feature
    assert tr.t[-1] - tr.t[0] > 8.0            # and overlaps the first in time
    if order == "after":                       # the re-send after the whole first copy
        feed = first + again
    elif order == "interleaved":               # a delivery cache replaying both publications
        feed = [c for pair in zip(first, again) for c in pair]
    else:                                      # any order, as long as each first-copy chunk precedes its repeat
        rng = np.random.default_rng(3)
        feed = [first[i] for i in rng.permutation(len(first))]
        for c in again:
            at = next(j for j, x in enumerate(feed) if x["seq"] == c["seq"])
            feed.insert(int(rng.integers(at + 1, len(feed) + 1)), c)
    asm = ActionAssembler()
    statuses = [_add(asm, "s", c, 0.0) for c in feed]
    assert statuses.count("duplicate") == len(again)
    (done,) = asm.poll(0.0)
    _assert_is(done, tr)
    got = ActionPipeline().run(done.t, done.channels, done.subaction).feature
    np.testing.assert_array_equal(got.vector, want.vector)
    assert got.n_subactions == want.n_subactions and done.t[-1] == tr.t[-1]     # the stamp is the first copy's
    assert done.n_chunks == len(first) and not done.notes


def test_the_first_chunk_received_for_a_seq_is_kept_whatever_the_later_ones_carry():
    tr, chunks = _chunks(13)
    other = _resent(tr, 0.0, 2.0)              # the same stamps, other values
    asm = ActionAssembler()
    feed = [other[1]] + chunks                 # chunk 1 arrives first from the other copy
    statuses = [_add(asm, "s", c, 0.0) for c in feed]
    assert statuses == ["added", "added", "duplicate"] + ["added"] * (len(chunks) - 2)
    (done,) = asm.poll(0.0)
    mixed = [other[1] if c["seq"] == 1 else c for c in chunks]
    _assert_is(done, _joined(mixed))
    assert done.n_chunks == len(chunks) and not done.notes


def test_a_missing_chunk_waits_for_the_quiet_time_then_the_stream_is_used_without_it():
    tr, chunks = _chunks(2)
    asm = ActionAssembler(quiet_time=2.0)
    for c in chunks:
        if c["seq"] != 2:
            _add(asm, "s", c, 0.0)
    assert asm.poll(1.9) == []                 # the end chunk is there, chunk 2 is not
    assert _add(asm, "s", chunks[0], 1.9) == "duplicate"    # a repeat is no new chunk: the clock runs on
    (done,) = asm.poll(2.0)
    assert done.ended and done.missing == [2] and done.n_chunks == len(chunks) - 1
    assert done.notes == [f"1 of the {len(chunks)} chunks missing: seq 2"]
    _assert_is(done, _joined([c for c in chunks if c["seq"] != 2]))
    # The chunk coming late, after the stream was handed out, changes nothing.
    assert _add(asm, "s", chunks[2], 3.0) == "finished"


def test_a_late_chunk_restarts_the_quiet_time_and_completes_the_stream():
    tr, chunks = _chunks(3)
    asm = ActionAssembler(quiet_time=2.0)
    for c in chunks[1:]:
        _add(asm, "s", c, 0.0)
    assert asm.poll(1.5) == []
    _add(asm, "s", chunks[0], 1.5)
    (done,) = asm.poll(1.5)
    assert done.missing == [] and not done.notes
    _assert_is(done, tr)


def test_no_end_chunk_closes_after_the_quiet_time_and_other_situations_are_unaffected():
    _, a = _chunks(3)
    _, b = _chunks(4)
    asm = ActionAssembler(quiet_time=2.0)
    for c in a[:-1]:                           # "a" never sends its end chunk
        _add(asm, "a", c, 0.0)
    for c in b:
        _add(asm, "b", c, 0.5)
    (first,) = asm.poll(0.5)
    assert first.situation == "b" and first.ended
    assert asm.poll(1.9) == []
    (late,) = asm.poll(2.1)
    assert late.situation == "a" and not late.ended and late.missing == [] and late.n_chunks == len(a) - 1
    _assert_is(late, _joined(a[:-1]))


def test_no_end_chunk_and_a_gap_names_the_missing_seqs():
    _, a = _chunks(5)
    asm = ActionAssembler(quiet_time=1.0)
    for c in a[:-1]:
        if c["seq"] not in (1, 3):
            _add(asm, "a", c, 0.0)
    (done,) = asm.poll(1.0)
    assert not done.ended and done.missing == [1, 3]
    assert done.notes == [f"2 of the {len(a) - 1} chunks up to seq {len(a) - 2} (no end chunk) missing: seq 1, 3"]


def test_one_message_may_carry_the_whole_action():
    tr, (whole,) = _chunks(6, seconds=60.0)
    assert whole["seq"] == 0 and whole["end"]
    asm = ActionAssembler()
    assert _add(asm, "s", whole, 0.0) == "added"
    (done,) = asm.poll(0.0)
    _assert_is(done, tr)


def test_chunks_numbered_after_the_end_chunk_are_not_part_of_the_action():
    tr, chunks = _chunks(7)
    n = len(chunks)
    stray = dict(chunks[-1], seq=n + 2, t=chunks[-1]["t"] + 5.0, end=False)   # sent after the end, out of contract
    second_end = dict(chunks[-1], seq=n + 4)                                  # a second end, numbered later
    asm = ActionAssembler()
    _add(asm, "s", stray, 0.0)
    _add(asm, "s", second_end, 0.0)
    assert asm.poll(0.0) == []                 # end at seq n+4: seqs up to it are missing, wait
    for c in chunks:
        _add(asm, "s", c, 0.0)
    (done,) = asm.poll(0.0)                    # the smallest end seq closes the action
    _assert_is(done, tr)
    assert done.n_chunks == n and done.missing == []
    assert done.notes == [f"chunks numbered after the end chunk (seq {n - 1}) ignored: seq {n + 2}, {n + 4}"]


def test_an_empty_chunk_counts_and_an_empty_end_chunk_closes_the_stream():
    tr, chunks = _chunks(8)
    n = len(chunks)
    asm = ActionAssembler()
    empty = {"seq": n, "t": np.zeros(0), "channels": {}, "subaction": None, "end": True}
    assert _add(asm, "s", dict(empty, end=False, seq=0), 0.0) == "added"     # chunk 0 carries nothing
    for c in chunks[1:]:
        _add(asm, "s", dict(c, end=False), 0.0)
    assert asm.poll(0.0) == []
    assert _add(asm, "s", empty, 0.0) == "added"    # a driver that learns only afterwards that it is over
    (done,) = asm.poll(0.0)
    assert done.ended and done.n_chunks == n + 1 and done.missing == []
    _assert_is(done, _joined(chunks[1:]))
    asm.add("lonely", 0, np.zeros(0), {}, None, True, 0.0)
    (alone,) = asm.poll(0.0)
    assert alone.t.size == 0 and alone.notes == ["no samples arrived"]


def test_overlapping_chunks_keep_one_sample_per_stamp_from_the_lowest_seq_in_any_order():
    tr, chunks = _chunks(5, seconds=1.0)
    c0, c1 = chunks[0], chunks[1]
    overlap = {"seq": 1, "t": np.concatenate([c0["t"][-10:], c1["t"]]),
               "channels": {k: np.concatenate([c0["channels"][k][-10:] + 1.0, c1["channels"][k]]) for k in c1["channels"]},
               "subaction": np.concatenate([c0["subaction"][-10:], c1["subaction"]]), "end": False}
    for feed in ([c0, overlap] + chunks[2:], chunks[2:] + [overlap, c0]):
        asm = ActionAssembler()
        for c in feed:
            _add(asm, "s", c, 0.0)
        (done,) = asm.poll(0.0)
        _assert_is(done, tr)                   # chunk 0's samples, not the overlap's altered ones
        assert done.notes == ["10 samples with repeated time stamps dropped"]


def test_malformed_chunks_are_refused_not_held_and_the_situation_continues():
    tr, chunks = _chunks(6)
    asm = ActionAssembler()
    bad = dict(chunks[0], channels=dict(chunks[0]["channels"], arm_flex=chunks[0]["channels"]["arm_flex"][:-1]))
    with pytest.raises(ValueError, match="arm_flex"):
        _add(asm, "s", bad, 0.0)
    with pytest.raises(ValueError, match="t"):
        asm.add("s", 0, np.array([0.0, np.nan]), {"x": np.zeros(2)}, None, False, 0.0)
    with pytest.raises(ValueError, match="subaction"):
        asm.add("s", 0, chunks[0]["t"], chunks[0]["channels"], chunks[0]["subaction"][:2], False, 0.0)
    for seq in (-1, 1.0, True, None, 100_000):
        with pytest.raises(ValueError, match="seq"):
            asm.add("s", seq, chunks[0]["t"], chunks[0]["channels"], None, False, 0.0)
    assert [_add(asm, "s", c, 0.0) for c in chunks] == ["added"] * len(chunks)   # seq 0 was free still
    (done,) = asm.poll(0.0)
    _assert_is(done, tr)


def test_channels_and_marks_missing_from_some_chunks():
    tr, chunks = _chunks(7)
    asm = ActionAssembler()
    for i, c in enumerate(chunks):
        if i == 1:
            c = dict(c, channels={k: v for k, v in c["channels"].items() if k != "wrist_roll"}, subaction=None)
        _add(asm, "s", c, 0.0)
    (done,) = asm.poll(0.0)
    assert done.subaction is None
    assert np.isnan(done.channels["wrist_roll"]).sum() == chunks[1]["t"].size
    assert len(done.notes) == 2


def test_runaway_stream_is_dropped():
    asm = ActionAssembler(max_samples=100)
    asm.add("s", 0, np.arange(80.0), {"x": np.zeros(80)}, None, False, 0.0)
    with pytest.raises(ValueError, match="longer"):
        asm.add("s", 1, np.arange(80.0, 160.0), {"x": np.zeros(80)}, None, False, 0.0)
    assert asm.is_finished("s") and asm.pending == []


def test_repair_gaps():
    t = np.arange(6.0)
    x, n = repair_gaps(t, np.array([0.0, np.nan, 2.0, np.nan, np.nan, 5.0]))
    assert n == 3 and np.allclose(x, np.arange(6.0))
    flag, _ = repair_gaps(t, np.array([0.0, np.nan, 1.0, 1.0, np.nan, 0.0]), binary=True)
    assert set(np.unique(flag)) <= {0.0, 1.0}
    with pytest.raises(ValueError):
        repair_gaps(t, np.full(6, np.nan))


def test_many_missing_chunks_are_named_briefly():
    asm = ActionAssembler(quiet_time=1.0)
    asm.add("s", 30, np.arange(5.0), {"x": np.zeros(5)}, None, True, 0.0)
    (done,) = asm.poll(1.0)
    assert done.missing == list(range(30))
    assert done.notes[0] == "30 of the 31 chunks missing: seq 0, 1, 2, 3, 4, 5, 6, 7, 8, 9 and 20 more"
