"""Clustering that holds at any size: separated classes stay separated past the size where the
model stops holding every percept (the collapse this catches: ARI 1.0 up to 2,500 percepts and
0.0-0.6 beyond, when the cluster tree was taken over the neighbour graph there), a percept met late
and rarely still gets its cluster, and refits in the background give what refits in place give.

The full-size check (ARI every 500 situations up to 20,000, and at 100k) is
``benchmarks/bench_clustering.py --ari``."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from services.clustering.engine import MODALITIES, ClusteringEngine, default_configs
from services.clustering.refit import BackgroundRefit, fit_model, model_sample
from experiments.synthetic import separated

def separated_situations(n, seed=0, classes=5):
    d = separated(n, seed, classes)
    return d.shapes, d.colors, d.actions, d.truth


def ari(engine, truth, modality):
    labels = engine.labels(modality)
    noise = labels < 0
    labels[noise] = -1 - np.arange(noise.sum())  # noise never counts as agreement
    return adjusted_rand_score(truth[:len(labels), MODALITIES.index(modality)], labels)


def test_separated_classes_stay_separated_past_the_model_size():
    """Small limits so that every regime is crossed: full runs below 100, incremental steps and
    background refits above, a sampled model above 300."""
    n = 1500
    shapes, colors, actions, truth = separated_situations(n)
    engine = ClusteringEngine(default_configs(full_below=100, model_size=300))
    for i in range(n):
        engine.add_situation(f"s{i}", [(shapes[i], colors[i])], actions[i])
        if (i + 1) % 250 == 0:
            for m in MODALITIES:
                assert ari(engine, truth, m) >= 0.99, (i + 1, m, engine.modalities[m].fit_info)
    assert all(engine.modalities[m].fit_info.n > 300 for m in MODALITIES)


def test_a_background_refit_gives_the_in_place_result():
    n = 700
    shapes, colors, actions, _ = separated_situations(n, seed=1)
    engines = [ClusteringEngine(default_configs(full_below=60, model_size=200, background=b)) for b in (True, False)]
    for i in range(n):
        out = [e.add_situation(f"s{i}", [(shapes[i], colors[i])], actions[i]) for e in engines]
        assert out[0] == out[1], i
    assert [e.modalities["action"].fit_info for e in engines][0] == engines[1].modalities["action"].fit_info
    assert engines[0].modalities["action"].fit_info.n > 200


def test_a_percept_met_late_and_rarely_gets_its_cluster():
    """A sixth action first shown after 1,200 situations of five, 25 times among 600: with the model
    full, the percepts no cluster reaches still enter it, and a refit's sample gives them their
    quota."""
    shapes, colors, actions, truth = separated_situations(1800, seed=2, classes=6)
    late = np.flatnonzero(truth[:, 2] == 5)
    early = np.setdiff1d(np.arange(1800), late)
    order = np.r_[early[:1200], np.sort(np.r_[early[1200:1775], late[:25]])]
    engine = ClusteringEngine(default_configs(full_below=100, model_size=300))
    for k, i in enumerate(order):
        engine.add_situation(f"s{k}", [(shapes[i], colors[i])], actions[i])
    labels = engine.labels("action")
    new = labels[np.isin(order, late[:25])]
    assert (new >= 0).mean() >= 0.8 and len(set(new[new >= 0])) == 1
    assert not set(new[new >= 0]) & set(labels[~np.isin(order, late[:25])])
    assert ari(engine, truth[order], "action") >= 0.99


def test_model_sample_gives_every_cluster_and_the_noise_a_quota():
    ids = np.r_[np.zeros(900, int), np.ones(90, int), np.full(10, -1)]
    chosen = model_sample(ids, 1000, 200)
    assert len(chosen) == 200 and np.all(np.diff(chosen) > 0)
    counts = np.bincount(ids[chosen] + 1, minlength=3)
    # Water-filling: the noise (10) and the small cluster (90) bring all; the large one the rest.
    assert counts.tolist() == [10, 100, 90]
    assert np.array_equal(chosen, model_sample(ids, 1000, 200))  # seeded
    assert np.array_equal(model_sample(ids, 150, 200), np.arange(150))


def test_a_refit_back_behind_the_store_is_caught_up_in_the_refit_process_and_equals_the_in_place_one():
    x = separated(1000, seed=3).actions.astype(np.float32)
    config = default_configs(full_below=60, model_size=200)["action"]
    store = [x[:400]]
    behind = BackgroundRefit(partial(fit_model, config), lambda: store[0], 400, 1000)
    store[0] = x[:900]  # 500 stored while the refit of 400 is computed
    deadline = time.monotonic() + 120
    while behind._model is None:
        assert time.monotonic() < deadline, "the refit process did not answer"
        behind.stored()
        time.sleep(0.05)
    assert behind._model.clustered == 900  # the 500 inserted in the refit process, not by the caller
    store[0] = x
    model = behind.result(1000)
    in_place = BackgroundRefit(partial(fit_model, config), lambda: x, 400, 1000, background=False).result(1000)
    assert model.clustered == in_place.clustered == 1000
    assert np.array_equal(model.labels(), in_place.labels())
    assert model.info == in_place.info
    for name in ("_x", "_count", "_parent", "_near", "_near_d2"):
        assert np.array_equal(getattr(model.dbscan, name)[:model.dbscan.n], getattr(in_place.dbscan, name)[:in_place.dbscan.n]), name


def test_the_refit_process_leaves_when_its_parent_is_killed(tmp_path):
    """A service killed with SIGKILL cannot stop its pool: the refit process must notice and go."""
    script = ("import os, signal, sys\n"
              "from services.clustering.refit import refit_pids, start_pool\n"
              "if __name__ == '__main__':\n"
              "    start_pool()\n"
              "    print(refit_pids()[0], flush=True)\n"
              "    os.kill(os.getpid(), signal.SIGKILL)\n")
    path = tmp_path / "parent.py"
    path.write_text(script)
    out = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    child = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10
    while Path(f"/proc/{child}").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = Path(f"/proc/{child}").exists()
    if alive:
        os.kill(child, 9)
    assert not alive, "the refit process outlived its killed parent"


def test_the_refit_process_copy_of_a_store_gives_the_refit_of_the_store(caplog):
    """The store's rows go to the refit process in batches as they are stored; a refit is sent only
    the rows not sent yet, and gives what a refit of the store in place gives: also when the
    refit process is new (it holds nothing: the store is sent again) and when its copy does not
    follow the store (the refit is then computed in place, and the copy started over)."""
    from services.clustering import refit

    x = separated(1400, seed=4).actions.astype(np.float32)
    config = default_configs(full_below=60, model_size=200)["action"]
    fit = partial(fit_model, config)
    mirror = refit.StoreMirror()
    mirror.sync(x[:1100])
    assert mirror.sent == 2 * refit.MIRROR_BATCH  # whole batches only; the rest goes with the refit
    in_place = BackgroundRefit(fit, lambda: x, 1300, 1400, background=False).result(1400)

    def background():
        r = BackgroundRefit(fit, lambda: x, 1300, 1400, mirror=mirror)
        assert mirror.sent == 1300
        return r.result(1400)

    for model in (background(), None):
        if model is None:  # a new refit process: the copy is sent again, whole
            refit.shutdown_pool()
            model = background()
        assert np.array_equal(model.labels(), in_place.labels()) and model.info == in_place.info
    assert "in place" not in caplog.text  # computed in the refit process, both times

    mirror.sent = 100  # a copy that does not follow the store: refused in the refit process
    key = mirror.key
    model = BackgroundRefit(fit, lambda: x, 1300, 1400, mirror=mirror).result(1400)
    assert np.array_equal(model.labels(), in_place.labels())
    assert mirror.key != key and mirror.sent == 0
    assert "sent, 1300 held" in caplog.text


def test_a_clusterer_sends_its_store_ahead_of_its_refits_and_a_snapshot_starts_a_new_copy():
    import pickle

    n = 1300
    shapes, colors, actions, _ = separated_situations(n, seed=5)
    engine = ClusteringEngine(default_configs(full_below=60, model_size=200))
    for i in range(n):
        engine.add_situation(f"s{i}", [(shapes[i], colors[i])], actions[i])
    mirror = engine.modalities["action"]._mirror
    assert mirror.sent >= (n // 512) * 512
    copy = pickle.loads(pickle.dumps(engine.modalities["action"]))
    assert copy._mirror.sent == 0 and copy._mirror.key != mirror.key
