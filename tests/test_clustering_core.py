"""The clustering core's parts: incremental DBSCAN, eps rule, ID matching, engine, join, state."""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import pdist
import pytest
from sklearn.cluster import DBSCAN
from sklearn.metrics import adjusted_rand_score

from services.clustering.embedding import Embedding, hellinger
from services.clustering.engine import ClusteringEngine, RepeatedSituation, default_configs
from services.clustering.identities import match_ids
from services.clustering.incremental import IncrementalDBSCAN
from services.clustering.join import JoinBuffer
from services.clustering.parameters import choose_eps, default_min_samples
from services.clustering.state import ClusteringState


def blobs(rng, centres, n_each, sigma, noise=0):
    x = np.concatenate([rng.normal(c, sigma, (n_each, len(c))) for c in centres])
    y = np.repeat(np.arange(len(centres)), n_each)
    if noise:
        lo, hi = np.min(centres) - 3, np.max(centres) + 3
        x = np.concatenate([x, rng.uniform(lo, hi, (noise, len(centres[0])))])
        y = np.concatenate([y, -1 - np.arange(noise)])
    perm = rng.permutation(len(x))
    return x[perm], y[perm]


# -- incremental DBSCAN --------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_incremental_equals_full_dbscan(seed):
    rng = np.random.default_rng(seed)
    x, _ = blobs(rng, rng.uniform(-3, 3, (6, 3)), 150, 0.3, noise=60)
    eps, m = 0.35, 5
    inc = IncrementalDBSCAN.fit(x[:300], eps, m)  # batch start, then one point at a time
    for p in x[300:]:
        inc.insert(p)
    ref = DBSCAN(eps=eps, min_samples=m).fit(x)
    core = np.zeros(len(x), bool)
    core[ref.core_sample_indices_] = True
    assert np.array_equal(inc.core_mask(), core)
    labels = inc.labels()
    assert np.array_equal(labels == -1, ref.labels_ == -1)
    assert adjusted_rand_score(ref.labels_[core], labels[core]) == 1.0
    # Border points: in a cluster whose core is within eps (scikit-learn may pick another one).
    assert adjusted_rand_score(ref.labels_, labels) > 0.99


def test_incremental_from_empty_equals_batch_fit():
    rng = np.random.default_rng(3)
    x, _ = blobs(rng, [[0, 0], [3, 0], [0, 3]], 80, 0.4, noise=20)
    one = IncrementalDBSCAN(0.3, 4, 2)
    for p in x:
        one.insert(p)
    batch = IncrementalDBSCAN.fit(x, 0.3, 4)
    assert np.array_equal(one.labels(), batch.labels())


# -- embedding and parameters --------------------------------------------------------------------
def test_hellinger_distance_of_histograms():
    a, b = np.array([[1.0, 0, 0, 0]]), np.array([[0, 0, 0, 4.0]])
    assert np.linalg.norm(hellinger(a) - hellinger(b)) == pytest.approx(np.sqrt(2))
    assert np.allclose(hellinger(np.array([[2.0, 2.0]])), np.sqrt(0.5))


def test_grouped_scaling_does_not_blow_up_quiet_dimensions():
    rng = np.random.default_rng(0)
    x = np.zeros((200, 4))
    x[:, 0] = rng.choice([0.0, 1.0], 200)  # a real motion in dimension 0
    x[:, 1] = rng.normal(0, 1e-3, 200)  # sensor noise of the same quantity
    grouped = Embedding("vector", variance=0.99, groups=(0, 0, 1, 1)).fit(x)
    z = grouped.transform(x)
    # The noise stays a thousandth of the motion, instead of being scaled up to the same weight.
    assert grouped.dimension == 1
    assert abs(np.corrcoef(z[:, 0], x[:, 0])[0, 1]) > 0.999


def test_a_shared_motion_weighs_by_its_amplitude_variation_not_as_a_quantity():
    # Every action starts with the arm going down (dimension 0, amplitude 0.9-1.6 rad); what tells
    # two actions apart is whether the base moves (dimension 2: 0 or about 0.1 m/s).
    rng = np.random.default_rng(3)
    x = np.zeros((200, 4))
    x[:, 0] = -rng.uniform(0.9, 1.6, 200)
    moves = rng.random(200) < 0.5
    x[:, 2] = np.where(moves, rng.uniform(0.08, 0.12, 200), 0.0)
    z = Embedding("vector", variance=0.99, groups=(0, 0, 1, 1)).fit(x).transform(x)
    gap = np.linalg.norm(z[moves].mean(axis=0) - z[~moves].mean(axis=0))
    # The range of the amplitude alone: the largest distance between two actions without the base.
    # Scaled by a pooled spread per quantity it would be 5.1 against a gap of 2.8; over the RMS, 0.76 and 2.0.
    amplitude = pdist(z[~moves]).max()
    assert gap > 2 * amplitude


def test_min_samples_rule():
    assert default_min_samples(1, 5) == 2
    assert default_min_samples(125, 5) == 5
    assert default_min_samples(10_000, 5) == 9
    assert default_min_samples(10_000, 2) == 4  # capped at 2 dim


def test_eps_rule_finds_the_clusters_and_no_structure_in_few_points():
    rng = np.random.default_rng(1)
    x, y = blobs(rng, [[0, 0, 0], [4, 0, 0], [0, 5, 0], [0, 0, 6], [3, 3, 3]], 25, 0.5, noise=3)
    m = default_min_samples(len(x), 3)
    choice = choose_eps(x, m)
    assert choice.reason == "silhouette"
    labels = DBSCAN(eps=choice.eps, min_samples=m).fit(x).labels_
    assert adjusted_rand_score(y[y >= 0], labels[y >= 0]) > 0.95
    # Three points: no two groups of min_samples -> everything noise.
    few = choose_eps(x[:3], 2)
    assert few.reason == "no-structure"
    assert (DBSCAN(eps=few.eps, min_samples=2).fit(x[:3]).labels_ == -1).all()
    # One blob: one cluster.
    one = rng.normal(0, 1, (60, 3))
    choice = choose_eps(one, 4)
    assert choice.reason == "one-structure"
    assert len(set(DBSCAN(eps=choice.eps, min_samples=4).fit(one).labels_) - {-1}) == 1


def test_a_merge_tied_with_the_edge_before_it_is_cut_below_the_tie():
    # A point between two groups whose core distance is its distance to both: the edges joining it
    # to each group weigh the same (its core distance), so the merge edge ties with the edge before
    # it. DBSCAN at that weight keeps both edges and merges the groups; the scored two-cluster cut
    # must be one DBSCAN makes (on scenario seeds 101 and 102 the tie merged cups and toy cars).
    a = np.arange(0.0, 4.01, 0.5)
    x = np.concatenate([a, [5.0], a + 6.0])[:, None]
    choice = choose_eps(x, 3)
    labels = DBSCAN(eps=choice.eps, min_samples=3).fit(x).labels_
    assert choice.clusters == 2
    assert len(set(labels) - {-1}) == 2
    assert len(set(labels[:9])) == 1 and len(set(labels[-9:])) == 1 and labels[0] != labels[-1]


# -- identities ----------------------------------------------------------------------------------
def test_ids_follow_overlap_split_merge_and_are_never_reused():
    prev = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, -1])
    # Cluster "a" = old 0 plus old 1 (merge: 0 has more shared percepts and stays);
    # old 2 splits into "b" (2 percepts, keeps 2) and "c" (new percept only -> fresh ID).
    labels = np.array([5, 5, 5, 5, 5, 5, 5, 7, 7, -1, 9, 9])
    ids, nxt = match_ids(prev, labels, next_id=3)
    assert ids.tolist() == [0, 0, 0, 0, 0, 0, 0, 2, 2, -1, 3, 3]
    assert nxt == 4
    # Old 1 was retired by the merge; a later new cluster gets 4, never 1.
    ids2, nxt2 = match_ids(ids, np.array([1] * 7 + [2, 2, -1, 3, 3, 8, 8]), nxt)
    assert ids2[-2:].tolist() == [4, 4] and nxt2 == 5


def test_ids_split_keeps_the_larger_part():
    prev = np.array([0, 0, 0, 0, 0])
    ids, nxt = match_ids(prev, np.array([1, 1, 2, 2, 2]), 1)
    assert ids.tolist() == [1, 1, 0, 0, 0] and nxt == 2


# -- engine --------------------------------------------------------------------------------------
def histogram_classes(rng, n_classes, bins, concentration):
    base = [rng.dirichlet(np.full(bins, 0.3)) for _ in range(n_classes)]
    return lambda c: rng.dirichlet(base[c] * concentration + 1e-3).astype(np.float32)


def synthetic_situations(n, seed=0):
    rng = np.random.default_rng(seed)
    shape, color = histogram_classes(rng, 3, 308, 3000), histogram_classes(rng, 3, 16, 2000)
    actions = rng.normal(0, 1, (3, 30))
    actions[:, 10:] = 0
    out = []
    for i in range(n):
        s, c, a = rng.integers(0, 3, 3)
        out.append((f"s{i:03d}", [(shape(s), color(c))], actions[a] + rng.normal(0, 0.05, 30) * (actions[a] != 0),
                    (s, c, a)))
    return out


def test_engine_percepts_relabels_and_repeats():
    engine = ClusteringEngine()
    sits = synthetic_situations(40)
    view = {}
    for name, objects, action, _ in sits:
        r = engine.add_situation(name, objects, action)
        for sid, plist in r.relabeled.items():
            view[sid] = plist
        view[name] = r.percepts
        assert r.revision == len(view) or r.revision == engine.revision
    assert engine.revision == 40
    truth = np.array([t for *_, t in sits])
    for j, m in enumerate(("shape", "color", "action")):
        assert adjusted_rand_score(truth[:, j], engine.labels(m)) > 0.95, m
    for sid, plist in view.items():
        assert engine.percepts(sid) == plist
    with pytest.raises(RepeatedSituation):
        engine.add_situation(*sits[0][:3])
    assert engine.revision == 40


def test_engine_rejects_bad_features_and_stores_nothing():
    engine = ClusteringEngine()
    good_shape, good_color = np.full(308, 1 / 308, np.float32), np.full(16, 1 / 16, np.float32)
    engine.add_situation("a", [(good_shape, good_color)], np.zeros(30))
    bad = [
        ([(np.ones(300), good_color)], None, "shape"),
        ([(good_shape, np.ones(12))], None, "color"),  # K fixed by the first message
        ([(np.full(308, np.nan), good_color)], None, "non-finite"),
        ([(-good_shape, good_color)], None, "histogram"),
        (None, np.ones(29), "vector"),
        (None, np.full(30, np.inf), "non-finite"),
    ]
    for objects, action, word in bad:
        with pytest.raises(ValueError, match=word):
            engine.add_situation("b", objects, action)
    with pytest.raises(ValueError, match="situation"):
        engine.add_situation("", None, np.zeros(30))
    assert len(engine) == 1 and engine.revision == 1 and "b" not in engine


def test_situation_with_only_an_action_or_only_objects():
    engine = ClusteringEngine()
    for name, objects, action, _ in synthetic_situations(30):
        engine.add_situation(name, objects, action)
    r1 = engine.add_situation("objects-only", synthetic_situations(1, seed=5)[0][1], None)
    assert all(not p.startswith("action:") for p in r1.percepts)
    r2 = engine.add_situation("action-only", None, synthetic_situations(1, seed=5)[0][2])
    assert all(p.startswith("action:") for p in r2.percepts)


# -- incremental strategy at scale ---------------------------------------------------------------
def test_incremental_strategy_matches_full_recompute_between_refits():
    """Above full_below the cached embedding + incremental DBSCAN equal a DBSCAN of the same space."""
    cfg = default_configs(full_below=80, refit_growth=10.0)  # full runs up to 79, then incremental
    engine = ClusteringEngine(cfg)
    sits = synthetic_situations(140, seed=4)
    for name, objects, action, _ in sits:
        engine.add_situation(name, objects, action)
    for m in ("shape", "color", "action"):
        mod = engine.modalities[m]
        assert mod.fit_info.n == 79  # the last full run was below full_below; none since
        z = mod._embedding.transform(mod.features)
        ref = DBSCAN(eps=mod.fit_info.eps, min_samples=mod.fit_info.min_samples).fit(z).labels_
        assert adjusted_rand_score(ref, engine.labels(m)) > 0.99, m


# -- join buffer ---------------------------------------------------------------------------------
def test_join_waits_for_both_halves_or_the_timeout():
    j = JoinBuffer(wait=2.0)
    assert j.add_action("a", np.zeros(30), now=0.0)
    assert not j.add_action("a", np.ones(30), now=0.1)  # a repeat changes nothing
    assert j.ready(1.0) == []
    assert j.add_objects("a", [], now=1.5)
    (name, p), = j.ready(1.5)
    assert name == "a" and p.complete and np.all(p.action == 0)
    j.add_objects("b", [("s", "c")], now=10.0)
    assert j.next_deadline() == 12.0
    assert j.ready(11.9) == []
    (name, p), = j.ready(12.0)
    assert name == "b" and not p.has_action


# -- state ---------------------------------------------------------------------------------------
def test_state_restart_continues_ids(tmp_path):
    sits = synthetic_situations(60, seed=7)
    engine, state = ClusteringEngine(), ClusteringState(tmp_path)
    for name, objects, action, _ in sits[:40]:
        arrays = engine.prepare(name, objects, action)
        state.append(name, *arrays)
        engine.commit(name, *arrays)
        state.save(engine)
    state.close()
    before = {s[0]: engine.percepts(s[0]) for s in sits[:40]}
    restored = ClusteringEngine()
    assert ClusteringState(tmp_path).load(restored) == 40
    assert restored.revision == 40 and "s000" in restored
    with pytest.raises(RepeatedSituation):
        restored.prepare(*sits[0][:3])
    # The same next situation gives the same IDs with or without the restart.
    a = engine.add_situation(*sits[40][:3])
    b = restored.add_situation(*sits[40][:3])
    assert a.percepts == b.percepts and a.revision == b.revision == 41
    assert {k: restored.percepts(k) for k in before} == {k: engine.percepts(k) for k in before}


def test_state_drops_a_torn_last_record(tmp_path):
    sits = synthetic_situations(5, seed=8)
    engine, state = ClusteringEngine(), ClusteringState(tmp_path)
    for name, objects, action, _ in sits:
        arrays = engine.prepare(name, objects, action)
        state.append(name, *arrays)
        engine.commit(name, *arrays)
    state.save(engine)
    state.close()
    log_path = tmp_path / "situations.log"
    data = log_path.read_bytes()
    log_path.write_bytes(data[:-7])
    restored = ClusteringEngine()
    assert ClusteringState(tmp_path).load(restored) == 4
    assert "s004" not in restored


def test_identical_percepts_give_a_positive_eps_that_dbscan_accepts():
    # Two all-white objects have identical colour histograms: merge levels of 0 once gave eps 0,
    # which scikit-learn's DBSCAN refuses.
    rng = np.random.default_rng(0)
    same = np.zeros((4, 5))
    for x in (same, np.vstack([same, same + 1.0]), np.vstack([same, rng.normal(5, 0.1, (4, 5))])):
        choice = choose_eps(x, 2)
        assert choice.eps > 0
        DBSCAN(eps=choice.eps, min_samples=2).fit(x)


def test_an_id_stays_with_the_percepts_that_held_it_longest():
    """Merge then split: 18 percepts held ID 3 for 15 runs, 19 others joined it one run ago (their
    own ID was retired in the merge). At the split, count alone hands ID 3 to the newcomers; weighted
    by tenure it stays with its old members, and the newcomers get a fresh ID."""
    previous = np.array([3] * 18 + [3] * 19)
    tenure = np.array([15] * 18 + [1] * 19)
    labels = np.array([0] * 18 + [1] * 19)
    by_count, _ = match_ids(previous, labels, next_id=9)
    assert by_count[18] == 3 and by_count[0] == 9
    ids, next_id = match_ids(previous, labels, next_id=9, tenure=tenure)
    assert (ids[:18] == 3).all() and (ids[18:] == 9).all() and next_id == 10
    # Settled members count fully: beyond `settle` runs, tenure changes nothing.
    settled, _ = match_ids(previous, labels, next_id=9, tenure=np.array([40] * 18 + [10] * 19))
    assert settled.tolist() == by_count.tolist()


def test_batch_fit_from_the_cluster_tree_equals_dbscan():
    """The core clusters read off the eps rule's tree are scikit-learn DBSCAN's, duplicates included."""
    from scipy.spatial.distance import pdist, squareform

    from services.clustering.parameters import cluster_tree

    rng = np.random.default_rng(5)
    for trial in range(6):
        x = np.vstack([rng.normal(c, 0.3, (60, 3)) for c in rng.uniform(-3, 3, (4, 3))])
        x[::7] = x[0]  # exact duplicates: ties in the tree
        d = squareform(pdist(x))
        m = 3 + trial
        tree = cluster_tree(x, m, distances=d)
        for eps in (0.05, 0.3, 0.6, 2.0):
            a = IncrementalDBSCAN.fit(x, eps, m, distances=d, tree=tree).labels()
            b = IncrementalDBSCAN.fit(x, eps, m, distances=d).labels()
            assert np.array_equal(a, b), (trial, eps)


def test_the_tree_walk_gives_scipys_disjoint_set_roots_and_prim_a_minimum_tree():
    """The eps rule's walk up the tree: the merges and union roots scipy's DisjointSet gives (larger
    group's root, on equal sizes the lower index: the roots label the cuts' clusters), and Prim's
    tree a minimum spanning tree with its edges in Prim's order, ties included."""
    from scipy.cluster.hierarchy import DisjointSet
    from scipy.sparse.csgraph import minimum_spanning_tree
    from scipy.spatial.distance import squareform

    from services.clustering.parameters import _merges, _prim, cluster_tree

    rng = np.random.default_rng(11)
    for trial in range(5):
        x = np.round(rng.normal(0, 1, (80 + 20 * trial, 3)), 1)  # coarse values: many tied weights
        m = 2 + trial
        tree = cluster_tree(x, m)
        order = np.argsort(tree.weights, kind="stable")
        groups, merges, steps = DisjointSet(range(len(x))), [], []
        for pos, e in enumerate(order):
            ra, rb = groups[int(tree.rows[e])], groups[int(tree.cols[e])]
            if groups.subset_size(ra) >= m and groups.subset_size(rb) >= m and pos > 0:
                merges.append(pos)
            groups.merge(ra, rb)
            steps.append((pos, ra, rb) if groups[ra] == ra else (pos, rb, ra))
        assert _merges(len(x), tree.rows, tree.cols, order, m) == (merges, steps), trial
        d = squareform(pdist(x))
        core = np.partition(d, m - 1, axis=1)[:, m - 1]
        mr = np.maximum(np.maximum(core[:, None], core[None, :]), d)
        rows, cols, weights = _prim(mr)
        assert np.array_equal(weights, mr[rows, cols])
        assert len(np.unique(cols)) == len(x) - 1 and 0 not in cols  # every point joins once, from 0
        off = mr + 1.0  # scipy drops zero weights; shifted, the total weight is the same
        assert np.isclose(weights.sum() + len(weights), minimum_spanning_tree(off).sum())
        # Prim's order: each point joins at its distance to the points that joined before it.
        seen = [0]
        for r, c, w in zip(rows, cols, weights):
            assert r in seen and w == mr[c, seen].min() and r == seen[int(np.argmin(mr[c, seen]))]
            seen.append(c)


@pytest.mark.parametrize("kind", ["histogram", "vector", "shape"])
def test_fit_transform_is_fit_then_transform(kind):
    """A refit maps the percepts it was fitted on with the fit's scaled rows: the same values as
    fit(x).transform(x), bit for bit."""
    rng = np.random.default_rng(2)
    if kind == "vector":
        x = rng.normal(0, 1, (90, 30))
        make = lambda **kw: Embedding(kind, groups=tuple(i % 5 for i in range(30)), **kw)  # noqa: E731
    else:
        x = rng.dirichlet(np.full(308, 0.3), 90)
        if kind == "shape":
            x = np.hstack([x, rng.uniform(0.05, 0.3, (90, 3))])
        make = lambda **kw: Embedding(kind, **kw)  # noqa: E731
    for rows in (x, x[:1], x[:40]):
        assert np.array_equal(make().fit_transform(rows), make().fit(rows).transform(rows))
    # The PCA fitted on a subsample, every row mapped.
    assert np.array_equal(make(fit_rows=50).fit_transform(x), make(fit_rows=50).fit(x).transform(x))
