"""The experiment on scenes with several objects (``experiments/scenes.py``), on synthetic features.

The simulator's scenes and instructions, with each object's features drawn around its true shape,
colour and action (well separated, like a perfect perception's), so that the run is cheap and what
it tests is the experiment's own logic: per-object truth, the learners side by side, the 60/40
held-out scenes, the referent resolution on new scenes and the summary."""
from __future__ import annotations

import numpy as np

from experiments import scenes
from experiments.features import SituationFeatures
from experiments.paper import orderings, summarize, ExperimentResult
from services.simulator.scenario import Scenario
from conftest import synthetic_scene_features


def test_scenes_experiment_learns_resolves_and_summarizes():
    scenario = Scenario(0, objects=3, count=160)
    features = synthetic_scene_features(scenario)
    lexicon = Scenario(0).lexicon()
    fresh = scenes.novel_scenes(scenario, range(140), range(140, 160))
    assert fresh == list(range(140, 160)), "with random other objects every new scene is new"
    assert scenes.novel_scenes(scenario, range(140), [3, 150]) == [150]
    order = orderings(1, 0, 140)[0]
    result = scenes.run_scenes(scenario, features, order, lexicon, fresh)
    assert set(result.splits) == {"proposed", "proposed-union"} and not result.errors
    assert len(result.curves["proposed"]["correct"]) == 140
    resolved = result.referents["proposed"]
    assert resolved["scenes"] == 20 and resolved["referent_right"] >= 18, resolved
    assert resolved["action_right"] >= 18
    assert result.splits["proposed"]["all"].correct_mappings >= 40
    assert result.clusters["shape"]["ari"] > 0.95 and result.clusters["color"]["ari"] > 0.95
    # The held-out words were scored against the target object only: accuracy is high, not trivially 1.
    acc = result.splits["proposed"]["all"].test.accuracy()
    assert acc["shape"] >= 0.9 and acc["color"] >= 0.9
    summary = summarize(ExperimentResult(0, [result], None, lexicon, features, scenes.occurrences(
        [scenario[i] for i in range(140)]), {}, "one object per situation", 3, 140, fresh))
    assert summary["objects"] == 3 and summary["situations"] == 140 and summary["new_scenes"] == 20
    ref = summary["scenes"]["proposed"]["referents"]
    assert ref["referent_accuracy_mean"] == resolved["referent_right"] / 20
    assert len(summary["scenes"]["proposed-union"]["curves"]["correct_mean"]) == 140


def test_truth_is_taken_per_perceived_object():
    scenario = Scenario(0, objects=2, count=2)
    sit = scenario[0]
    feat = SituationFeatures(sit.situation, [None, None], np.zeros(30), 1, object_truth=[1, 0])
    state = scenes._Percepts()
    state.update(sit.situation, ["shape:0", "color:0", "shape:1", "color:1", "action:2"],
                 [{"index": 0, "percepts": ["shape:0", "color:0"]}, {"index": 1, "percepts": ["shape:1", "color:1"]}])
    percepts, truth = state.items([sit], {sit.situation: feat})
    assert truth[f"{sit.situation}#0"]["shape"] == f"shape:{sit.others[0][0]}"
    assert truth[f"{sit.situation}#1"]["shape"] == f"shape:{sit.shape}"
    assert percepts[f"{sit.situation}#action"] == ["action:2"]
    assert state.target(sit, feat) == ["shape:1", "color:1", "action:2"]


def test_several_objects_refuse_what_their_scoring_does_not_know(tmp_path, capsys):
    from argparse import Namespace

    import pytest

    from experiments import cli, paper

    # a homonym or a tutor would be scored as if absent: refused before any work
    with pytest.raises(ValueError, match="reconstructed vocabulary only"):
        paper.run_experiment(1, 0, objects=2, vocabulary="homonyms", features=[], progress=False)
    with pytest.raises(ValueError, match="tutor"):
        paper.run_experiment(1, 0, objects=2, feedback=0.1, features=[], progress=False)
    args = Namespace(out=str(tmp_path), orderings=1, seed=0, no_baseline=True, automatic_split=False,
                     features_cache=None, json=True, quiet=True, workers=1, perfect_percepts=False,
                     vocabulary="paper", feedback=0.0, objects=3, situations=None, new_scenes=None)
    assert cli.run("experiment", args) == 2
    assert "--objects 1" in capsys.readouterr().err
    # the paper vocabulary counts its words for the 125 situations, whatever the objects
    assert len(Scenario(0, vocabulary="paper", objects=2)) == 125
    with pytest.raises(ValueError, match="counts its words"):
        Scenario(0, vocabulary="paper", objects=2, count=200)
