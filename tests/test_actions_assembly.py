"""Gathering a situation's chunks: any order, duplicates, the end chunk, the quiet time."""

from __future__ import annotations

import numpy as np
import pytest

from services.actions.assembly import ActionAssembler, repair_gaps
from services.simulator.trajectories import simulate_action, split_into_chunks


def _chunks(seed: int = 0, seconds: float = 0.5, action: str = "push"):
    tr = simulate_action(action, np.random.default_rng(seed))
    return tr, split_into_chunks(tr, seconds)


def _add(asm: ActionAssembler, situation: str, c: dict, now: float) -> str:
    return asm.add(situation, c["t"], c["channels"], c["subaction"], c["end"], now)


def test_chunks_in_any_order_with_repeats_give_the_original_stream():
    tr, chunks = _chunks()
    asm = ActionAssembler(quiet_time=5.0, settle_time=0.2)
    order = np.random.default_rng(1).permutation(len(chunks))
    statuses = [_add(asm, "s1", chunks[i], 0.0) for i in order]
    statuses += [_add(asm, "s1", chunks[i], 0.01) for i in order[:3]]       # repeats
    assert statuses.count("added") == len(chunks) and statuses.count("duplicate") == 3
    assert asm.poll(0.1) == []                 # end seen, still settling
    (done,) = asm.poll(0.3)
    assert done.ended and done.n_chunks == len(chunks) and not done.notes
    np.testing.assert_array_equal(done.t, tr.t)
    np.testing.assert_array_equal(done.subaction, tr.subaction)
    for k, v in tr.channels.items():
        np.testing.assert_array_equal(done.channels[k], v)
    assert _add(asm, "s1", chunks[0], 1.0) == "finished"        # a late repeat changes nothing
    assert asm.poll(10.0) == [] and asm.pending == []


def test_a_chunk_arriving_after_end_but_within_the_settle_time_is_kept():
    tr, chunks = _chunks(2)
    asm = ActionAssembler(settle_time=0.2)
    _add(asm, "s", chunks[-1], 0.0)
    for c in chunks[:-1]:
        _add(asm, "s", c, 0.15)
    assert asm.poll(0.3) == []
    (done,) = asm.poll(0.4)
    assert done.t.size == tr.t.size


def test_no_end_chunk_closes_after_the_quiet_time_and_other_situations_are_unaffected():
    _, a = _chunks(3)
    _, b = _chunks(4)
    asm = ActionAssembler(quiet_time=2.0, settle_time=0.1)
    for c in a[:-1]:                           # "a" never sends its end chunk
        _add(asm, "a", c, 0.0)
    for c in b:
        _add(asm, "b", c, 0.5)
    (first,) = asm.poll(1.0)
    assert first.situation == "b" and first.ended
    assert asm.poll(1.9) == []
    (late,) = asm.poll(2.1)
    assert late.situation == "a" and not late.ended


def test_overlapping_chunks_keep_one_sample_per_time_stamp():
    tr, chunks = _chunks(5, seconds=1.0)
    asm = ActionAssembler(settle_time=0.0)
    c0, c1 = chunks[0], chunks[1]
    overlap = {"t": np.concatenate([c0["t"][-10:], c1["t"]]),
               "channels": {k: np.concatenate([c0["channels"][k][-10:], c1["channels"][k]]) for k in c1["channels"]},
               "subaction": np.concatenate([c0["subaction"][-10:], c1["subaction"]]), "end": False}
    _add(asm, "s", c0, 0.0)
    _add(asm, "s", overlap, 0.0)
    for c in chunks[2:]:
        _add(asm, "s", c, 0.0)
    (done,) = asm.poll(0.0)
    np.testing.assert_array_equal(done.t, tr.t)
    assert any("repeated time stamps" in n for n in done.notes)


def test_malformed_chunks_are_refused_and_the_situation_continues():
    tr, chunks = _chunks(6)
    asm = ActionAssembler(settle_time=0.0)
    bad = dict(chunks[0], channels=dict(chunks[0]["channels"], arm_flex=chunks[0]["channels"]["arm_flex"][:-1]))
    with pytest.raises(ValueError, match="arm_flex"):
        _add(asm, "s", bad, 0.0)
    with pytest.raises(ValueError, match="t"):
        asm.add("s", np.array([0.0, np.nan]), {"x": np.zeros(2)}, None, False, 0.0)
    with pytest.raises(ValueError, match="subaction"):
        asm.add("s", chunks[0]["t"], chunks[0]["channels"], chunks[0]["subaction"][:2], False, 0.0)
    for c in chunks:
        _add(asm, "s", c, 0.0)
    (done,) = asm.poll(0.0)
    assert done.t.size == tr.t.size


def test_channels_and_marks_missing_from_some_chunks():
    tr, chunks = _chunks(7)
    asm = ActionAssembler(settle_time=0.0)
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
    asm.add("s", np.arange(80.0), {"x": np.zeros(80)}, None, False, 0.0)
    with pytest.raises(ValueError, match="longer"):
        asm.add("s", np.arange(80.0, 160.0), {"x": np.zeros(80)}, None, False, 0.0)
    assert asm.is_finished("s") and asm.pending == []


def test_repair_gaps():
    t = np.arange(6.0)
    x, n = repair_gaps(t, np.array([0.0, np.nan, 2.0, np.nan, np.nan, 5.0]))
    assert n == 3 and np.allclose(x, np.arange(6.0))
    flag, _ = repair_gaps(t, np.array([0.0, np.nan, 1.0, 1.0, np.nan, 0.0]), binary=True)
    assert set(np.unique(flag)) <= {0.0, 1.0}
    with pytest.raises(ValueError):
        repair_gaps(t, np.full(6, np.nan))


def test_an_empty_end_chunk_closes_the_stream():
    tr, chunks = _chunks(8)
    asm = ActionAssembler(settle_time=0.1)
    assert asm.add("s", np.zeros(0), {}, None, False, 0.0) == "empty" and asm.pending == []
    for c in chunks[:-1]:
        _add(asm, "s", c, 0.0)
    assert asm.add("s", np.zeros(0), {}, None, True, 0.0) == "added"
    (done,) = asm.poll(0.2)
    assert done.ended and done.t.size == tr.t.size - chunks[-1]["t"].size
    asm.add("lonely", np.zeros(0), {}, None, True, 0.0)
    (alone,) = asm.poll(0.2)
    assert alone.t.size == 0 and alone.notes == ["only an empty end chunk arrived"]


# --- a situation's stream received more than once ------------------------------------------------------

def _shifted(tr, dt: float):
    """The same recorded trajectory published again at a later time: every stamp moved by ``dt``."""
    from services.simulator.trajectories import Trajectory
    return Trajectory(tr.action, tr.t + dt, tr.channels, tr.subaction, tr.subactions, tr.motion + dt)


def _feature(t, channels, marks):
    from services.actions.pipeline import ActionPipeline
    return ActionPipeline().run(t, channels, marks).feature


def _assemble(copies: list[list[dict]], order: str, seed: int = 0):
    """Feed several copies' chunks to one assembler: one copy after the other ("sequential"), one chunk
    of each in turn ("interleaved", as a delivery cache replays two publications), or shuffled."""
    asm = ActionAssembler(quiet_time=5.0, settle_time=0.2)
    if order == "sequential":
        feed = [c for copy in copies for c in copy]
    else:
        feed = [copy[i] for i in range(max(map(len, copies))) for copy in copies if i < len(copy)]
        if order == "shuffled":
            feed = [feed[i] for i in np.random.default_rng(seed).permutation(len(feed))]
    statuses = [_add(asm, "s", c, 0.0) for c in feed]
    (done,) = asm.poll(1.0)
    return done, statuses


def _assert_is(done, tr):
    np.testing.assert_array_equal(done.t, tr.t)
    np.testing.assert_array_equal(done.subaction, tr.subaction)
    for k, v in tr.channels.items():
        np.testing.assert_array_equal(done.channels[k], v)
    got, want = _feature(done.t, done.channels, done.subaction), _feature(tr.t, tr.channels, tr.subaction)
    np.testing.assert_array_equal(got.vector, want.vector)
    assert got.n_subactions == want.n_subactions


@pytest.mark.parametrize("order", ["interleaved", "shuffled", "sequential"])
def test_a_restamped_second_copy_is_dropped_and_the_feature_is_the_single_copy_feature(order):
    # The driver's republication after a timeout, 8 s later; a restarted service gets both from the cache.
    tr, chunks = _chunks(11, action="move")
    again = split_into_chunks(_shifted(tr, 8.0), 0.5)
    assert tr.t[-1] - tr.t[0] > 8.0            # the copies overlap in time: no split by time alone
    done, statuses = _assemble([chunks, again], order, seed=3)
    assert statuses.count("added") == 2 * len(chunks)      # every re-stamped chunk looks new on its own
    _assert_is(done, tr)                                    # the earliest copy, untouched
    assert done.copies == 2 and done.n_chunks == len(chunks) and done.ended
    assert any("second copy" in n and "+8.000 s" in n for n in done.notes), done.notes


def test_restamped_copies_on_a_wall_clock_rechunked_and_three_of_them():
    # As deploy/demo.py published before its fix: stamps from time.time() (~1.7e9 s), and two
    # republications, the last one cut into chunks of another length (no chunk of it has the
    # length of one held, so only samples can be matched, not chunks).
    tr, _ = _chunks(12, action="move")
    first = _shifted(tr, 1_765_000_000.123)
    copies = [split_into_chunks(_shifted(tr, 1_765_000_000.123 + dt), seconds)
              for dt, seconds in ((0.0, 0.5), (9.37, 0.5), (31.9, 0.8))]
    jitter = np.random.default_rng(0)           # stamps converted anew: within a few ulps of a shift
    for c in copies[1]:
        c["t"] = c["t"] + jitter.uniform(-5e-7, 5e-7, c["t"].size)
    done, _ = _assemble(copies, "shuffled", seed=5)
    _assert_is(done, first)
    assert done.copies == 3
    assert any("+9.370 s, +31.900 s" in n for n in done.notes), done.notes


def test_identical_copies_are_duplicates_and_change_nothing():
    tr, chunks = _chunks(13)
    done, statuses = _assemble([chunks, chunks, chunks], "shuffled", seed=1)
    assert statuses.count("duplicate") == 2 * len(chunks)
    _assert_is(done, tr)
    assert done.copies == 1 and not done.notes
    # The same stamps and samples cut into other chunks: overlapping chunks that agree, one stream.
    done, _ = _assemble([chunks, split_into_chunks(tr, 0.8)], "shuffled", seed=2)
    _assert_is(done, tr)
    assert done.copies == 1 and done.notes == [f"{tr.t.size} samples with repeated time stamps dropped"]


def test_a_genuine_long_stream_with_identical_idle_chunks_is_not_split():
    # Two actions back to back under one situation (24 s, 8 subactions), noise-free so that idle
    # stretches give chunks with exactly the same samples at different times: no copy, no split.
    from services.simulator.trajectories import Trajectory
    rng = np.random.default_rng(14)
    a = simulate_action("move", rng, noise=False)
    b = simulate_action("pull", rng, noise=False, t0=a.t[-1] + 0.02)
    tr = Trajectory("move+pull", np.concatenate([a.t, b.t]),
                    {k: np.concatenate([a.channels[k], b.channels[k]]) for k in a.channels},
                    np.concatenate([a.subaction, b.subaction + a.subaction.max() + 1]), a.subactions + b.subactions,
                    np.concatenate([a.motion, b.motion]))
    chunks = split_into_chunks(tr, 0.1)
    keys = [(c["subaction"].tobytes(), *(v.tobytes() for v in c["channels"].values())) for c in chunks]
    assert len(set(keys)) < len(keys)           # the test is meaningful: some chunks repeat bytewise
    for order in ("sequential", "shuffled"):
        done, _ = _assemble([chunks], order, seed=2)
        _assert_is(done, tr)
        assert done.copies == 1 and not done.notes


def test_a_stream_that_restarts_from_its_first_stamp_keeps_the_first_complete_copy():
    # Time goes back to the start: the same stamps again, other samples (the action recorded anew).
    tr_a, a = _chunks(15, action="move")
    tr_b, b = _chunks(16, action="move")
    assert a[0]["t"][0] == b[0]["t"][0]
    done, _ = _assemble([a, b], "sequential")
    _assert_is(done, tr_a)
    assert done.copies == 2 and any("restarted" in n for n in done.notes), done.notes
    # The first copy broke off (no end chunk, its tail lost): the second is the first complete one.
    done, _ = _assemble([a[:-3], b], "sequential")
    _assert_is(done, tr_b)
    assert done.copies == 2
