"""The Bayesian baseline (experiments/bayes/) on synthetic situations with a known lexicon.

The synthetic scenario mirrors the paper's: 5 shapes x 5 colours x 5 actions, every combination once,
synonyms per concept (multiword units as single tokens), the frames "action the colour shape" and
"please action the colour shape", and well-separated Gaussian percepts of the real features'
dimensions (308-D VFH, a 16-bin colour histogram, the 30-D action vector).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from experiments.bayes import MODALITIES, BayesianGrounder
from experiments.bayes.dirichlet import log_dirmult
from experiments.bayes.gaussians import GaussianComponents, NIWPrior

LEXICON = {
    "shape": {"bottle": ["coke", "soda", "pepsi", "coca cola"], "cup": ["cup", "mug"],
              "box": ["box", "carton"], "toy car": ["toy car", "car", "automobile"],
              "book": ["book", "novel"]},
    "color": {"yellow": ["yellow", "golden"], "pink": ["pink", "rose"], "brown": ["brown", "chocolate"],
              "red": ["red", "crimson"], "white": ["white", "snowy"]},
    "action": {"lift up": ["lift up", "raise", "lift"], "grab": ["grab", "take", "grasp"],
               "push": ["push", "shove"], "pull": ["pull", "drag"], "move": ["move", "shift"]},
}
DIMS = {"shape": 308, "color": 16, "action": 30}
AUXILIARY_WORDS = ("the", "please")


def scenario(seed: int, sep: float = 1.0, noise: float = 0.5):
    """125 situations; returns (situations, true concept index per modality, word -> class, word -> concept)."""
    rng = np.random.default_rng(seed)
    means = {m: rng.normal(0.0, sep, (5, DIMS[m])) for m in MODALITIES}
    names = {m: list(LEXICON[m]) for m in MODALITIES}
    situations, truth = [], []
    for n, combo in enumerate(itertools.product(range(5), repeat=3)):
        idx = dict(zip(MODALITIES, combo))
        feats = {m: means[m][idx[m]] + rng.normal(0.0, noise, DIMS[m]) for m in MODALITIES}
        word = {m: str(rng.choice(LEXICON[m][names[m][idx[m]]])) for m in MODALITIES}
        tokens = (["please"] if rng.random() < 0.5 else []) + [word["action"], "the", word["color"], word["shape"]]
        situations.append({"situation": f"s{n}", "tokens": tokens, "features": feats})
        truth.append(idx)
    word_class = {w: m for m in MODALITIES for ws in LEXICON[m].values() for w in ws}
    word_class.update({w: "auxiliary" for w in AUXILIARY_WORDS})
    word_concept = {w: (m, i) for m in MODALITIES for i, c in enumerate(names[m]) for w in LEXICON[m][c]}
    return situations, truth, word_class, word_concept


def majority_concepts(percepts_per_situation, truth):
    """percept name -> the true concept index most of its situations show."""
    votes: dict[str, list[int]] = {}
    for ps, idx in zip(percepts_per_situation, truth):
        for p in ps:
            votes.setdefault(p, []).append(idx[p.split(":")[0]])
    return {p: int(np.bincount(v).argmax()) for p, v in votes.items()}


@pytest.fixture(scope="module")
def fitted():
    situations, truth, word_class, word_concept = scenario(seed=0)
    model = BayesianGrounder(n_components=10, n_iter=100, seed=0).fit(situations)
    return model, situations, truth, word_class, word_concept


def test_recovers_components(fitted):
    model, _, truth, _, _ = fitted
    assigned = model.situation_percepts()
    for k, m in enumerate(MODALITIES):
        ari = adjusted_rand_score([t[m] for t in truth], [a[k] for a in assigned])
        assert ari >= 0.9, f"{m}: ARI {ari:.3f}"
        # 10 components allowed, 5 categories present: the prior leaves the rest (nearly) empty
        assert len({a[k] for a in assigned}) <= 6, m


def test_recovers_word_modalities_including_auxiliary(fitted):
    model, _, _, word_class, _ = fitted
    found = model.word_modalities()
    assert set(found) == set(word_class)
    wrong = {w: (found[w], c) for w, c in word_class.items() if found[w] != c}
    assert not wrong, wrong
    assert model.mappings()["auxiliary"] == sorted(AUXILIARY_WORDS)


def test_mappings_ground_every_word_in_its_concept(fitted):
    model, _, truth, _, word_concept = fitted
    maps = model.mappings()
    assert maps["situations"] == 125 and maps["phrases"] == []
    assert set(maps["words"]) == set(word_concept)
    majority = majority_concepts(model.situation_percepts(), truth)
    for w, entry in maps["words"].items():
        m, concept = word_concept[w]
        assert entry["percept"].split(":")[0] == m, (w, entry)
        assert majority[entry["percept"]] == concept, (w, entry)
        assert 0 < entry["confidence"] <= 1 and entry["count"] >= 1
    for p, entry in maps["percepts"].items():
        assert word_concept[entry["word"]] == (p.split(":")[0], majority[p]), (p, entry)


def test_log_joint_rises_from_initialization(fitted):
    model, *_ = fitted
    trace = model.log_joint_
    assert trace.shape == (101,) and np.all(np.isfinite(trace))
    # the kept state is the best one of the chosen chain after the starts were compared
    assert trace[model.best_iteration_] == trace[model.init_sweeps:].max()
    assert trace.max() > trace[0]
    assert model.start_log_joints_.shape == (model.n_init,)
    assert trace[model.init_sweeps] == model.start_log_joints_.max()


def test_held_out_situations_are_interpreted():
    """Fit 75 situations, then ground each word of the other 50 from their features alone."""
    situations, truth, word_class, word_concept = scenario(seed=1)
    order = np.random.default_rng(5).permutation(len(situations))
    train, test = order[:75], order[75:]
    model = BayesianGrounder(n_iter=40, seed=3).fit([situations[i] for i in train])
    majority = majority_concepts(model.situation_percepts(), [truth[i] for i in train])
    right = total = 0
    for i in test:
        out = model.interpret(situations[i]["tokens"], features=situations[i]["features"])
        assert out["tokens"] == situations[i]["tokens"]
        comps = model.predict_components(situations[i]["features"])
        assert [majority.get(c) for c in comps] == [truth[i][m] for m in MODALITIES]
        for g in out["grounded"]:
            total += 1
            if word_class.get(g["token"]) == "auxiliary":
                right += g["auxiliary"] and g["percept"] is None
            elif g["token"] in model.vocabulary_:
                m, concept = word_concept[g["token"]]
                right += (not g["auxiliary"] and g["percept"] is not None
                          and g["percept"].split(":")[0] == m and majority.get(g["percept"]) == concept)
    assert right / total >= 0.95, f"{right}/{total}"


def test_interpret_text_unknown_words_and_missing_features(fitted):
    model, situations, _, _, _ = fitted
    out = model.interpret("please lift up the red toy car zorg")
    assert out["tokens"] == ["please", "lift up", "the", "red", "toy car", "zorg"]
    by_token = {g["token"]: g for g in out["grounded"]}
    assert by_token["zorg"] == {"token": "zorg", "percept": None, "auxiliary": False, "confidence": 0.0}
    assert by_token["the"]["auxiliary"] and by_token["please"]["auxiliary"]
    maps = model.mappings()["words"]
    for w in ("lift up", "red", "toy car"):
        assert by_token[w]["percept"] == maps[w]["percept"]
    # only the colour observed: the colour word follows the situation, the others their mappings
    feats = {"color": situations[0]["features"]["color"]}
    comps = model.predict_components(feats)
    assert len(comps) == 1 and comps[0].startswith("color:")


def test_missing_modality_in_training_is_inferred_from_words():
    situations, truth, _, _ = scenario(seed=2)
    for i in np.random.default_rng(0).choice(len(situations), size=25, replace=False):
        del situations[i]["features"]["action"]  # a fifth of the actions unobserved, at random
    model = BayesianGrounder(n_iter=40, seed=0).fit(situations)
    assigned = [a[2] for a in model.situation_percepts()]
    ari = adjusted_rand_score([t["action"] for t in truth], assigned)
    assert ari >= 0.9, ari


def test_seeded_runs_are_reproducible():
    situations, *_ = scenario(seed=3)
    small = situations[:40]
    a = BayesianGrounder(n_iter=10, seed=7).fit(small)
    b = BayesianGrounder(n_iter=10, seed=7).fit(small)
    assert a.mappings() == b.mappings()
    np.testing.assert_array_equal(a.log_joint_, b.log_joint_)


def test_student_t_downdate_matches_recomputation():
    rng = np.random.default_rng(0)
    d = 4
    x = rng.normal(size=(30, d))
    prior = NIWPrior(np.zeros(d), 0.01, d + 2.0, np.eye(d) * 0.3)
    comps = GaussianComponents(x, np.ones(30, dtype=bool), 3, prior)
    z = rng.integers(0, 3, 30)
    z[0] = 2
    z[1:] = np.where(z[1:] == 2, 0, z[1:])  # component 2 holds situation 0 alone
    for i in range(30):
        comps.add(i, z[i])
    for i in (0, 3, 11):
        fast = comps.log_predictive_without(i, z[i])
        comps.remove(i, z[i])
        slow = comps.log_predictive(x[i])
        comps.add(i, z[i])
        np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-10)
    # and the cached predictive is a proper Student-t: it integrates to about one in 1-D
    one = GaussianComponents(rng.normal(size=(5, 1)), np.ones(5, dtype=bool), 1,
                             NIWPrior(np.zeros(1), 0.01, 3.0, np.eye(1)))
    for i in range(5):
        one.add(i, 0)
    grid = np.linspace(-60, 60, 60001)
    dens = np.exp([one.log_predictive(np.array([g]))[0] for g in grid[::10]])
    assert math.isclose(np.trapezoid(dens, grid[::10]), 1.0, rel_tol=1e-2)


@pytest.mark.parametrize("bad, match", [
    ([], "at least one situation"),
    ([{"features": {}}], "tokens"),
    ([{"tokens": "the red cup", "features": {}}], "list of non-empty strings"),
    ([{"tokens": ["a"], "features": {"shape": np.ones((2, 3))}}], "1-D vector"),
    ([{"tokens": ["a"], "features": {"shape": [np.nan, 1.0]}}], "NaN"),
    ([{"tokens": ["a"], "features": {"shape": [1.0, 2.0]}},
      {"tokens": ["b"], "features": {"shape": [1.0, 2.0, 3.0]}}], "differ in length"),
])
def test_bad_input_is_rejected_with_a_reason(bad, match):
    with pytest.raises(ValueError, match=match):
        BayesianGrounder(n_iter=1).fit(bad)


def test_read_out_needs_fit_and_checks_feature_length(fitted):
    with pytest.raises(RuntimeError, match="not fitted"):
        BayesianGrounder().mappings()
    model, *_ = fitted
    with pytest.raises(ValueError, match="length 7"):
        model.predict_components({"shape": np.zeros(7)})
    with pytest.raises(ValueError, match="n_iter"):
        BayesianGrounder(n_iter=-1).fit([{"tokens": ["a"], "features": {}}])


def _canonical(labels) -> tuple[int, ...]:
    first: dict[int, int] = {}
    return tuple(first.setdefault(int(v), len(first)) for v in labels)


def _exact_partition_posterior(model, k: int = 0) -> dict[tuple[int, ...], float]:
    """log p(partition of modality k's situations) by enumerating every labeling (no words)."""
    g0 = model.sampler_.gauss[MODALITIES[k]]
    n, kk = g0.x.shape[0], model.sampler_.K[MODALITIES[k]]
    total: dict[tuple[int, ...], float] = {}
    for labels in itertools.product(range(kk), repeat=n):
        comps = GaussianComponents(g0.x, g0.observed, kk, g0.prior)
        for i, j in enumerate(labels):
            comps.add(i, j)
        lp = log_dirmult(np.bincount(labels, minlength=kk), model.alpha / kk) + comps.log_marginal()
        key = _canonical(labels)
        total[key] = float(np.logaddexp(total.get(key, -np.inf), lp))
    return total


def _tiny_model(n: int):
    x = np.random.default_rng(0).normal(size=(n, 2))
    x[: n // 2] += 1.5
    situations = [{"tokens": [], "features": {"shape": xi}} for xi in x]
    return BayesianGrounder(n_components=3, n_dims=2, n_iter=0, n_init=1, seed=0).fit(situations)


def test_split_merge_acceptance_is_the_exact_metropolis_hastings_ratio():
    """For every kind of proposal from random states of a 6-situation problem: the log
    acceptance ratio equals log p(new partition) - log p(old) + log q(reverse) - log q(forward),
    with p by enumeration and q counted independently: a random split of a component of n has
    probability 2^-(n - 2), its merge 1; a 2-means split and its merge 1 each."""
    model = _tiny_model(6)
    exact = _exact_partition_posterior(model)
    sampler = model.sampler_
    rng = np.random.default_rng(4)
    checked = {"split": 0, "merge": 0, "det-split": 0, "det-merge": 0}
    for _ in range(60):
        labels = rng.integers(0, 3, size=6)
        sampler.restore(np.stack([labels, np.zeros(6, int), np.zeros(6, int)], axis=1), sampler.flat_mod.copy())
        i, j = (int(v) for v in rng.choice(6, size=2, replace=False))
        for deterministic in (False, True):
            state = model.sampler_.z[:, 0].copy()
            proposal = sampler._propose_split_merge(0, i, j, deterministic, rng)
            if proposal is None:
                continue
            moved, src, dst, log_ratio = proposal
            new = state.copy()
            new[moved] = dst
            is_split = state[i] == state[j]
            n_block = int(np.sum(state == state[i]) if is_split else np.sum(new == new[i]))
            log_q = 0.0 if deterministic else (n_block - 2) * math.log(2.0) * (1 if is_split else -1)
            expected = exact[_canonical(new)] - exact[_canonical(state)] + log_q
            assert math.isclose(log_ratio, expected, rel_tol=1e-9, abs_tol=1e-9), (deterministic, is_split)
            checked[("det-" if deterministic else "") + ("split" if is_split else "merge")] += 1
            if deterministic and is_split:
                # the 2-means merge of exactly that split is proposed back, with the inverse ratio
                sampler._move_situations(0, moved, src, dst)
                back = sampler._propose_split_merge(0, i, j, True, rng)
                assert back is not None and math.isclose(back[3], -log_ratio, rel_tol=1e-9, abs_tol=1e-9)
                sampler._move_situations(0, moved, dst, src)
    assert min(checked.values()) >= 3, checked


def test_sweeps_sample_the_exact_posterior_of_a_tiny_problem():
    """Four situations, one observed modality, no words: whole sweeps (Gibbs, type moves,
    split-merge) visit the 14 possible partitions as often as the exact posterior says."""
    model = _tiny_model(4)
    exact = {key: math.exp(lp) for key, lp in _exact_partition_posterior(model).items()}
    norm = sum(exact.values())
    exact = {key: p / norm for key, p in exact.items()}
    assert len(exact) == 14  # the 15 partitions of four, less the one with four blocks (K = 3)
    rng = np.random.default_rng(1)
    model.sampler_.split_merge = 2
    seen: dict[tuple[int, ...], int] = {}
    n = 1500
    for _ in range(n):
        model.sampler_.sweep(rng)
        key = _canonical(model.sampler_.z[:, 0])
        seen[key] = seen.get(key, 0) + 1
    tv = 0.5 * sum(abs(seen.get(key, 0) / n - p) for key, p in exact.items())
    assert tv < 0.05, tv
