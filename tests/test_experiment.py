"""The paper's experiment: scoring rules, and a reduced real run (2 orderings) through every core.

The reduced run renders and perceives the 125 situations of seed 0 once (the perception and actions
cores on raw clouds and joint streams), then learns them in 2 orderings through the real clustering
and grounding cores and checks the paper's targets on what it ran. The full 10-ordering run, with
the baseline, is ``groundling experiment --out DIR``.
"""
from __future__ import annotations

import json
from argparse import Namespace
from collections import Counter

import numpy as np
import pytest

from experiments import features as features_mod
from experiments import paper, scoring
from services.simulator.scenario import AUXILIARY, Scenario

LEXICON = {"red": "color:red", "crimson": "color:red", "cup": "shape:cup", "the": AUXILIARY, "please": AUXILIARY,
           "grab": "action:grab"}


def test_majority_concept_is_the_most_frequent_truth_of_a_percepts_situations():
    percepts = {"a": ["shape:1", "color:1"], "b": ["shape:1", "color:2"], "c": ["shape:1", "color:2"]}
    truth = {"a": {"shape": "shape:cup", "color": "color:red"}, "b": {"shape": "shape:box", "color": "color:red"},
             "c": {"shape": "shape:cup", "color": "color:red"}}
    assert scoring.majority_concepts(percepts, truth) == {"shape:1": "shape:cup", "color:1": "color:red",
                                                         "color:2": "color:red"}


def test_score_mappings_counts_right_wrong_and_auxiliary_words():
    majority = {"color:0": "color:red", "shape:0": "shape:cup", "shape:1": "shape:box"}
    mappings = {"words": {"red": {"percept": "color:0"}, "crimson": {"percept": "color:0"},
                          "cup": {"percept": "shape:1"}, "please": {"percept": "shape:0"}},
                "auxiliary": ["the", "grab"]}
    # right: red, crimson, the; wrong: cup (box percept), please (mapped, not auxiliary), grab (flagged auxiliary)
    assert scoring.score_mappings(mappings, majority, LEXICON) == (3, 3)
    assert scoring.score_mappings({"words": {}, "auxiliary": []}, majority, LEXICON) == (0, 0)


def test_held_out_score_per_modality_and_sentence():
    majority = {"color:0": "color:red", "shape:0": "shape:cup", "action:0": "action:grab"}
    score = scoring.HeldOutScore()
    good = [{"token": "grab", "percept": "action:0", "auxiliary": False},
            {"token": "the", "percept": None, "auxiliary": True},
            {"token": "red", "percept": "color:0", "auxiliary": False},
            {"token": "cup", "percept": "shape:0", "auxiliary": False}]
    units, concepts = ["grab", "the", "red", "cup"], ["action:grab", AUXILIARY, "color:red", "shape:cup"]
    score.add(units, concepts, good, majority)
    bad = [dict(g) for g in good]
    bad[2]["percept"] = None  # "red" unknown
    bad[1]["auxiliary"] = False  # "the" not flagged
    score.add(units, concepts, bad, majority)
    acc = score.accuracy()
    assert acc == {"shape": 1.0, "color": 0.5, "action": 1.0, "auxiliary": 0.5, "sentence": 0.5}
    assert score.word_right == Counter({"grab": 2, "cup": 2, "red": 1, "the": 1})
    # Grounded in a percept of the right concept that this situation did not show: wrong.
    strict = scoring.HeldOutScore()
    strict.add(units, concepts, good, majority, observed=["action:0", "color:0", "shape:7"])
    assert strict.accuracy()["shape"] == 0.0 and strict.accuracy()["color"] == 1.0


def test_orderings_are_seeded_permutations():
    a, b = paper.orderings(3, 0), paper.orderings(3, 0)
    assert a == b and len({tuple(o) for o in a}) == 3
    assert all(sorted(o) == list(range(125)) for o in a)
    assert paper.orderings(1, 1) != paper.orderings(1, 0)[:1]


@pytest.fixture(scope="module")
def features(scenario_features):
    """Seed 0's 125 situations rendered, perceived and their actions extracted (conftest's cache)."""
    return scenario_features[1]


@pytest.fixture(scope="module")
def reduced_run(features):
    return paper.run_experiment(2, 0, baseline=False, progress=False, features=features)


def test_features_come_from_the_raw_data(features):
    assert len(features) == 125
    assert [f.situation for f in features] == [s.situation for s in Scenario(0)]
    # Perception found an object in (nearly) every frame; VFH and colour are histograms.
    found = sum(1 for f in features if f.objects)
    assert found >= 123, found
    for f in features:
        for shape, color, extent in f.objects:
            assert shape.shape == (308,) and np.all(shape >= 0) and color.sum() > 0
            # The size in the table's frame: long >= short, every side 1 mm to 30 cm.
            assert extent.shape == (3,) and extent[0] >= extent[1] and np.all((extent > 1e-3) & (extent < 0.3))
        assert f.action.shape == (30,) and f.n_subactions >= 2


def test_grounding_engine_reaches_the_targets_on_true_percepts():
    """Ablation: the same orderings and sentences with the true concepts as percepts."""
    scenario = Scenario(0)
    lexicon = scenario.lexicon()
    for order in paper.orderings(2, 0):
        splits = paper.run_perfect_percepts(scenario, order, lexicon)
        assert splits["all"].correct_mappings == 45 and splits["all"].false_mappings == 0
        assert splits["60/40"].correct_mappings >= 43
        acc = splits["60/40"].test.accuracy()
        assert min(acc["shape"], acc["color"], acc["action"]) >= 0.95, acc
        assert acc["auxiliary"] == 1.0


def test_reduced_run_reaches_the_papers_targets(reduced_run):
    summary = paper.summarize(reduced_run)
    proposed = summary["proposed"]
    # 45/45 correct mappings with all situations, in every ordering.
    assert proposed["all"]["correct_mappings_per_ordering"] == [45, 45], summary["clusters"]
    assert proposed["all"]["false_mappings_mean"] == 0
    # 60 % learned, 40 % held out: >= 43 correct on average, >= 95 % per modality.
    assert proposed["60/40"]["correct_mappings_mean"] >= 43
    for modality in ("shape", "color", "action"):
        assert proposed["60/40"]["accuracy"][modality] >= 0.95, (modality, proposed["60/40"]["accuracy"])
    assert proposed["60/40"]["accuracy"]["auxiliary"] == 1.0


def test_ordering_7_whose_action_clusters_split_late_grounds_every_word(features):
    """In ordering 7 the early action clusters stay merged for about 60 situations; when they
    split, the relabeled situations' evidence is re-aligned (the learner's ``realign_passes``).
    Measured without it: 42 correct mappings, three lift-up synonyms judged non-referential."""
    scenario = Scenario(0)
    result = paper.run_proposed(scenario, features, paper.orderings(10, 0)[7], scenario.lexicon(),
                                modes=("refined",))
    assert result.splits["proposed"]["all"].correct_mappings == 45
    assert result.splits["proposed"]["all"].false_mappings == 0


def test_summary_has_the_contracts_keys_and_curves(reduced_run):
    summary = paper.summarize(reduced_run)
    for learner in ("proposed", "baseline"):
        assert learner in summary
    assert summary["baseline"]["status"] == "not run"
    # The contract's keys are present for the baseline too, null when it did not run.
    assert summary["baseline"]["60/40"]["correct_mappings_mean"] is None
    assert set(summary["baseline"]["all"]["accuracy"]) == {"shape", "color", "action", "auxiliary", "sentence"}
    assert summary["clustering_errors"]["count"] == 0, summary["clustering_errors"]
    for split in ("all", "60/40"):
        s = summary["proposed"][split]
        # The summary's figures are those of the orderings' own results.
        runs = [o.splits["proposed"][split] for o in reduced_run.orderings]
        correct = [r.correct_mappings for r in runs]
        assert s["correct_mappings_per_ordering"] == correct
        assert s["correct_mappings_mean"] == pytest.approx(np.mean(correct))
        assert s["correct_mappings_sd"] == pytest.approx(np.std(correct, ddof=1))
        assert s["false_mappings_mean"] == pytest.approx(np.mean([r.false_mappings for r in runs]))
        assert s["accuracy"] == pytest.approx({k: np.mean([r.test.accuracy()[k] for r in runs]) for k in s["accuracy"]})
        assert set(s["accuracy"]) == {"shape", "color", "action", "auxiliary", "sentence"}
    curve = np.array(summary["curves"]["correct_mean"])
    assert curve.shape == (125,) and curve[-1] == summary["proposed"]["all"]["correct_mappings_mean"]
    assert curve[74] == summary["proposed"]["60/40"]["correct_mappings_mean"]
    assert curve[:10].mean() < curve[-10:].mean()  # it learns


def test_feature_files_keep_seed_split_and_code(features, tmp_path, monkeypatch):
    path = tmp_path / "features.npz"
    features_mod.save_features(path, 0, features)
    reloaded = features_mod.load_features(path, 0)
    assert [f.situation for f in reloaded] == [f.situation for f in features]
    for a, b in zip(reloaded, features):
        np.testing.assert_array_equal(a.action, b.action)
        assert len(a.objects) == len(b.objects)
        for x, y in zip(a.objects, b.objects):
            for u, v in zip(x, y):
                np.testing.assert_array_equal(u, v)
    with pytest.raises(ValueError, match="seed"):
        features_mod.load_features(path, 1)
    with pytest.raises(ValueError, match="split"):
        features_mod.load_features(path, 0, use_marks=False)
    monkeypatch.setattr(features_mod, "features_code_digest", lambda: "other-code")
    with pytest.raises(ValueError, match="code"):
        features_mod.load_features(path, 0)


def test_cli_writes_summary_and_figures_from_cached_features(features, reduced_run, tmp_path, capsys):
    import matplotlib.image

    from experiments import cli

    cache = tmp_path / "cache"
    cache.mkdir()
    features_mod.save_features(features_mod.features_path(cache, 0), 0, features)
    out = tmp_path / "out"
    args = Namespace(out=str(out), orderings=1, seed=0, no_baseline=True, automatic_split=False,
                     features_cache=str(cache), json=True, quiet=True, workers=1,
                     perfect_percepts=False, vocabulary="reconstructed", feedback=0.0)
    assert cli.run("experiment", args) == 0
    assert [p.name for p in cache.iterdir()] == [features_mod.features_path(cache, 0).name], "the cache was reused"
    printed = json.loads(capsys.readouterr().out)
    written = json.loads((out / "summary.json").read_text())
    assert printed == written
    # Ordering 0 of one ordering is ordering 0 of the reduced run's two: the same result.
    first = reduced_run.orderings[0].splits["proposed"]
    for split in ("all", "60/40"):
        assert written["proposed"][split]["correct_mappings_per_ordering"] == [first[split].correct_mappings]
    for name in ("mappings.png", "accuracy.png", "words.png"):
        image = matplotlib.image.imread(out / name)
        assert image.ndim == 3 and min(image.shape[:2]) >= 300, (name, image.shape)
        # A drawn figure: dark lines and text cover part of the white page, and several colours.
        dark = (image[..., :3].mean(axis=2) < 0.5).mean()
        assert 0.001 < dark < 0.5, (name, dark)
        assert len(np.unique(image[..., :3].reshape(-1, 3).round(2), axis=0)) >= 8, name
    md = (out / "summary.md").read_text()
    assert "| proposed (refined) | all |" in md and "not run" in md


def test_cli_replays_a_features_file_of_other_code(features, reduced_run, tmp_path, capsys, monkeypatch):
    """``--features FILE``: the very features an earlier run used, whatever code made them; nothing
    rendered, the same result as on those features; a file of another seed is refused."""
    from experiments import cli

    path = tmp_path / "earlier.npz"
    with monkeypatch.context() as m:
        m.setattr(features_mod, "features_code_digest", lambda: "earlier-code")
        features_mod.save_features(path, 0, features)
    for name in ("extract_features", "cached_features"):
        monkeypatch.setattr(paper, name, lambda *a, **k: pytest.fail("rendered although --features was given"))
    args = Namespace(out=str(tmp_path / "out"), orderings=1, seed=0, no_baseline=True, automatic_split=False,
                     features_cache=None, features=str(path), json=True, quiet=True, workers=1,
                     perfect_percepts=False, vocabulary="reconstructed", feedback=0.0)
    assert cli.run("experiment", args) == 0
    written = json.loads(capsys.readouterr().out)
    first = reduced_run.orderings[0].splits["proposed"]
    for split in ("all", "60/40"):
        assert written["proposed"][split]["correct_mappings_per_ordering"] == [first[split].correct_mappings]
    args.seed = 1
    assert cli.run("experiment", args) == 2
    assert "seed 0, not 1" in capsys.readouterr().err
