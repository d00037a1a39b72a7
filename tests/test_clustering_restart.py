"""A clustering core restored from its state directory continues exactly as the uninterrupted one.

Pure core, no Zenoh: :class:`ClusteringState` around a :class:`ClusteringEngine`, driven the way
the service drives it (log the situation, cluster it, save, publish). The situations are built so
that the restored state matters: overlapping classes (the eps hysteresis picks among close cuts),
zero to two objects (VFH, colour and table-frame size) and sometimes no action per situation, and
settings that cross from full runs into the cached-embedding + incremental DBSCAN regime with
several refits within the run.

The stop points: ``killed`` (kill -9 between two situations), ``mid`` (kill -9 after a situation
was logged, before its result was saved and published: the restart must publish that result) and
``stopped`` (SIGTERM: a clean close, which snapshots the engine).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from services.clustering.engine import MODALITIES, ClusteringEngine, RepeatedSituation, default_configs
from services.clustering.state import SNAPSHOT_NAME, ClusteringState

N = 90
#: Full runs below 25 percepts, then incremental steps, refitted at +25 % (31, 39, 49, 62, 78 ... percepts).
SETTINGS = {"full_below": 25, "refit_growth": 0.25,
            # A wide eps hysteresis: its memory of the last cut must be restored too.
            "hysteresis_z": 4.0}
#: Small, so that most restarts replay a few logged situations after the snapshot.
CHECKPOINT = 4
#: Situations run after each restore of the every-k test (the chained test runs them all).
AHEAD = 8


def situations(n, seed=3):
    rng = np.random.default_rng(seed)
    shapes = [rng.dirichlet(np.full(308, 0.3)) for _ in range(6)]
    colors = [rng.dirichlet(np.full(16, 0.3)) for _ in range(5)]
    sizes = rng.uniform(0.03, 0.25, (6, 3))  # the table-frame extent perception sends with each object
    actions = rng.normal(0, 1, (4, 30))
    out = []
    for i in range(n):
        k = rng.choice([0, 1, 1, 1, 2])
        objects = [(rng.dirichlet(shapes[s] * 30 + 1e-3).astype(np.float32),
                    rng.dirichlet(colors[c] * 30 + 1e-3).astype(np.float32),
                    (sizes[s] * rng.normal(1, 0.15, 3)).clip(0.005).astype(np.float32))
                   for s, c in zip(rng.integers(0, 6, k), rng.integers(0, 5, k))]
        action = None if rng.random() < 0.1 else actions[rng.integers(0, 4)] + rng.normal(0, 0.3, 30)
        out.append((f"s{i:03d}", objects, action))
    return out


def engine():
    return ClusteringEngine(default_configs(**SETTINGS))


def output(result):
    return result.situation, result.revision, result.percepts, result.relabeled


def state_of(engine):
    return {m: (engine.modalities[m].ids.tolist(), engine.modalities[m].next_id) for m in MODALITIES}, engine.revision


def step(engine, state, situation):
    """One situation as the service handles it."""
    arrays = engine.prepare(*situation)
    state.append(situation[0], *arrays)
    result = engine.commit(situation[0], *arrays)
    state.save(engine)
    state.flush()  # the snapshot's writer thread done: the copies below are of a settled directory
    return output(result)


@pytest.fixture(scope="module")
def sits():
    return situations(N)


@pytest.fixture(scope="module")
def uninterrupted(sits, tmp_path_factory):
    """The reference outputs, and the state directory after each situation (as a kill -9 leaves it)."""
    root = tmp_path_factory.mktemp("uninterrupted")
    eng, state = engine(), ClusteringState(root / "live", checkpoint_every=CHECKPOINT)
    outputs, after, states = [], [], []
    for k, s in enumerate(sits):
        outputs.append(step(eng, state, s))
        states.append(state_of(eng))
        after.append(root / f"after{k + 1}")
        shutil.copytree(root / "live", after[-1])
    state.close()
    # The run must exercise what a restart has to restore: refits in the incremental regime,
    # the hysteresis, relabels.
    assert all(m.fit_info.n > SETTINGS["full_below"] and m.n > m.fit_info.n for m in eng.modalities.values())
    assert sum(len(o[3]) for o in outputs) > 0
    return outputs, after, states


@pytest.mark.parametrize("stop", ["killed", "mid", "stopped"])
def test_restart_after_every_situation_continues_exactly(sits, uninterrupted, tmp_path, stop):
    """Stopped and restored after every single situation: every output equals the uninterrupted run's."""
    reference, _, states = uninterrupted
    d = tmp_path / "state"
    outputs = []
    eng, state = engine(), ClusteringState(d, checkpoint_every=CHECKPOINT)
    k = 0
    while k < N:
        if stop == "mid":
            # Logged, then killed before the run was saved: the restart replays and hands back its result.
            arrays = eng.prepare(*sits[k])
            state.append(sits[k][0], *arrays)
            state.close()
            eng, state = engine(), ClusteringState(d, checkpoint_every=CHECKPOINT)
            assert state.load(eng) == k + 1
            assert len(state.unpublished) == 1
            outputs.append(output(state.unpublished[0]))
            state.save(eng)  # what the service does once it has published them
        else:
            outputs.append(step(eng, state, sits[k]))
            state.close(eng if stop == "stopped" else None)
            eng, state = engine(), ClusteringState(d, checkpoint_every=CHECKPOINT)
            assert state.load(eng) == k + 1
            assert state.unpublished == []
        assert outputs[-1] == reference[k], f"differs after a restart at situation {k}"
        k += 1
    assert outputs == reference
    assert state_of(eng) == states[-1]
    with pytest.raises(RepeatedSituation):
        eng.prepare(*sits[0])


def test_restore_at_every_k_then_run_on(sits, uninterrupted, tmp_path):
    """From the state a kill -9 left after situation k, for every k: the next situations are identical."""
    reference, after, states = uninterrupted
    for k in range(1, N):
        d = tmp_path / f"k{k}"
        shutil.copytree(after[k - 1], d)
        eng, state = engine(), ClusteringState(d, checkpoint_every=CHECKPOINT)
        assert state.load(eng) == k and state.unpublished == []
        assert state_of(eng) == states[k - 1]
        end = min(N, k + AHEAD)
        rest = [step(eng, state, s) for s in sits[k:end]]
        assert rest == reference[k:end], f"restored after {k} situations"
        assert state_of(eng) == states[end - 1]


def test_a_snapshot_behind_the_published_record_replays_without_republishing(sits, uninterrupted, tmp_path):
    """Killed while the writer thread still held the newest snapshot: the one on disk is older than
    the published record, so more situations are replayed, none of them handed back to publish."""
    reference, after, states = uninterrupted
    lagging = 0
    for k in range(8, N, 3):
        d = tmp_path / f"k{k}"
        shutil.copytree(after[k - 1], d)
        older = after[k - 1 - 5]
        for name in (SNAPSHOT_NAME, "ids.npz"):
            if (older / name).exists():
                shutil.copy2(older / name, d / name)
        eng, state = engine(), ClusteringState(d, checkpoint_every=CHECKPOINT)
        assert state.load(eng) == k and state.unpublished == []
        assert state_of(eng) == states[k - 1]
        lagging += (older / SNAPSHOT_NAME).read_bytes() != (after[k - 1] / SNAPSHOT_NAME).read_bytes()
        rest = [step(eng, state, s) for s in sits[k:min(N, k + 3)]]
        assert rest == reference[k:min(N, k + 3)], f"restored after {k} situations"
    assert lagging > 5  # most of the cases had an older snapshot to restore from


def test_without_a_usable_snapshot_ids_still_continue(sits, uninterrupted, tmp_path, caplog):
    """An older state directory (no snapshot) or other settings: IDs continue, none is reused, with a warning."""
    reference, after, _ = uninterrupted
    k = N // 2
    for case in ("no snapshot", "other settings"):
        d = tmp_path / case.replace(" ", "-")
        shutil.copytree(after[k - 1], d)
        if case == "no snapshot":
            (d / SNAPSHOT_NAME).unlink()
            eng = engine()
        else:
            eng = ClusteringEngine(default_configs(**{**SETTINGS, "hysteresis_z": 0.0}))
        caplog.clear()
        with caplog.at_level("WARNING", logger="groundling.clustering.state"):
            assert ClusteringState(d).load(eng) == k
        assert "may differ from an uninterrupted run" in caplog.text
        assert eng.revision == reference[k - 1][1]
        # Every earlier situation keeps the percepts last published for it.
        published = {}
        for sit, _rev, percepts, relabeled in reference[:k]:
            published.update(relabeled)
            published[sit] = percepts
        assert {s: eng.percepts(s) for s in published} == published
        before = {m: eng.modalities[m].next_id for m in MODALITIES}
        r = eng.add_situation(*sits[k])
        fresh = [p for p in r.percepts if int(p.split(":")[1]) >= before[p.split(":")[0]]]
        used = {p for ps in published.values() for p in ps}
        assert not (set(fresh) & used)


def test_batches_are_logged_as_batches_and_replayed_as_batches(sits, tmp_path):
    """Situations that queued up are clustered in one run; a restart replays the same runs, so it
    continues exactly, and a batch's results carry one revision per situation."""
    rng = np.random.default_rng(11)
    cuts = np.cumsum(rng.integers(1, 5, N))
    batches = [sits[a:b] for a, b in zip(np.r_[0, cuts], cuts) if a < N]
    batches[-1] = sits[sum(len(b) for b in batches[:-1]):]

    def run(eng, state, batch):
        part = [(s[0], eng.prepare(*s)) for s in batch]
        state.append_many(part)
        results = eng.commit_many(part)
        state.save(eng)
        state.flush()
        return [output(r) for r in results]

    eng, state = engine(), ClusteringState(tmp_path / "live", checkpoint_every=CHECKPOINT)
    reference, copies = [], []
    for k, batch in enumerate(batches):
        reference.append(run(eng, state, batch))
        shutil.copytree(tmp_path / "live", tmp_path / f"after{k}")
    state.close()
    flat = [o for outs in reference for o in outs]
    assert [o[1] for o in flat] == list(range(1, N + 1))  # one revision per situation
    names = {o[0] for o in flat}
    for outs, batch in zip(reference, batches):
        assert not set(outs[-1][3]) & {s[0] for s in batch}  # the batch's own are not relabels
        assert all(o[3] == {} for o in outs[:-1])
    assert names == {s[0] for s in sits}
    for k in range(0, len(batches) - 1, 3):
        shutil.copytree(tmp_path / f"after{k}", tmp_path / f"restored{k}")
        eng2, state2 = engine(), ClusteringState(tmp_path / f"restored{k}", checkpoint_every=CHECKPOINT)
        assert state2.load(eng2) == sum(len(b) for b in batches[:k + 1]) and state2.unpublished == []
        rest = [run(eng2, state2, b) for b in batches[k + 1:k + 4]]
        assert rest == reference[k + 1:k + 4], f"restored after batch {k}"
        state2.close()
    # Killed after a batch was logged, before its results went out: the restart hands back all of them.
    k = len(batches) // 2
    d = tmp_path / "mid"
    shutil.copytree(tmp_path / f"after{k}", d)
    eng3, state3 = engine(), ClusteringState(d, checkpoint_every=CHECKPOINT)
    state3.load(eng3)
    state3.append_many([(s[0], eng3.prepare(*s)) for s in batches[k + 1]])
    state3.close()
    eng4, state4 = engine(), ClusteringState(d, checkpoint_every=CHECKPOINT)
    assert state4.load(eng4) == sum(len(b) for b in batches[:k + 2])
    assert [output(r) for r in state4.unpublished] == reference[k + 1]


@pytest.mark.parametrize("before", [False, True])
def test_the_log_is_fsynced_before_the_ids_and_snapshots_that_cover_it(sits, tmp_path, monkeypatch, before):
    """By default the worker only writes the log (a kill -9 loses nothing: the page cache keeps it)
    and the writer thread fsyncs it, before any ids.npz or engine.pickle handed over after it, so
    neither reaches the disk ahead of the situations it covers; ``fsync_before_clustering``: the
    caller fsyncs it in ``append_many``."""
    import os
    import threading

    calls = []
    real = os.fsync

    def fsync(fd):
        calls.append((os.path.basename(os.readlink(f"/proc/self/fd/{fd}")), threading.current_thread().name))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    eng, state = engine(), ClusteringState(tmp_path, checkpoint_every=2, fsync_before_clustering=before)
    for s in sits[:6]:
        arrays = eng.prepare(*s)
        state.append(s[0], *arrays)
        caller = [c for c in calls if c[1] == threading.current_thread().name]
        assert caller == ([("situations.log", threading.current_thread().name)] if before else [])
        calls[:] = [c for c in calls if c not in caller]
        eng.commit(s[0], *arrays)
        state.save(eng)
    state.flush()
    names = [c[0] for c in calls]
    assert all(thread == "clustering-state-writer" for _, thread in calls)
    assert {"ids.npz.tmp", "engine.pickle.tmp"} <= set(names)
    if not before:
        assert names[0] == "situations.log"
        for i, name in enumerate(names):  # every file write after an fsync of the log taken with it
            if name.endswith(".tmp"):
                assert "situations.log" in names[:i]
    state.close()
    eng2 = engine()
    assert ClusteringState(tmp_path).load(eng2) == 6 and state_of(eng2) == state_of(eng)
