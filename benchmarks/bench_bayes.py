"""Fit time of the Bayesian baseline (experiments/bayes/): 125 situations x 100 iterations.

The situations are the paper's scenario as words (the simulator's vocabulary and sentence frames,
services/simulator/vocabulary.py) with synthetic Gaussian percepts of the real features' sizes
(308-D VFH, 28-bin colour histogram, 30-D action vector; five well-separated categories per
modality). Configurations, each fitted ``--repeats`` times with different seeds:

- ``default``: BayesianGrounder() as shipped: 4 starts of 10 sweeps, the best continued to 100,
  10 split-merge proposals per modality per sweep;
- ``plain``: the paper's sampler alone: one chain, 100 sweeps, no split-merge (the baseline of the
  ratio: what the robustness additions cost);
- ``default`` at 250 and 500 situations (every combination two and four times), to show how the
  fit grows.

Printed per configuration: median wall time and CPU time of ``fit``, CPU milliseconds per sweep
(all sweeps, the starts' included), the ratios to ``plain`` at 125, and the median adjusted Rand
index of the components per modality (what the additions buy). On a shared machine the CPU time
is the figure to compare; wall time includes waiting for the other processes.

Run: ``.venv/bin/python benchmarks/bench_bayes.py`` (``--repeats 3`` default; ``--sizes 125`` for
the headline figure only).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from sklearn.metrics import adjusted_rand_score

from common.runtime import HelpFormatter
from experiments.bayes import MODALITIES, BayesianGrounder
from services.simulator import vocabulary

DIMS = {"shape": 308, "color": 28, "action": 30}


def situations(n: int, seed: int) -> tuple[list[dict], list[dict[str, int]]]:
    """n situations (125 combinations, repeated), words from the paper's vocabulary."""
    rng = np.random.default_rng(seed)
    means = {m: rng.normal(0.0, 1.0, (5, DIMS[m])) for m in MODALITIES}
    gen = vocabulary.SentenceGenerator(seed)
    combos = vocabulary.combinations()
    out, truth = [], []
    for k in range(n):
        combo = combos[k % len(combos)]
        idx = {m: vocabulary.CONCEPTS[m].index(getattr(combo, m)) for m in MODALITIES}
        feats = {m: means[m][idx[m]] + rng.normal(0.0, 0.5, DIMS[m]) for m in MODALITIES}
        out.append({"situation": f"s{k}", "tokens": list(gen.sentence(combo).tokens), "features": feats})
        truth.append(idx)
    return out, truth


def run(n: int, repeats: int, **params) -> dict:
    walls, cpus, sweeps, aris = [], [], [], []
    for r in range(repeats):
        sits, truth = situations(n, seed=100 + r)
        model = BayesianGrounder(seed=r, **params)
        w, c = time.perf_counter(), time.process_time()
        model.fit(sits)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
        n_sweeps = model.n_iter + (model.n_init - 1) * model.init_sweeps if model.n_init > 1 else model.n_iter
        sweeps.append(n_sweeps)
        assigned = model.situation_percepts()
        aris.append([adjusted_rand_score([t[m] for t in truth], [a[k] for a in assigned])
                     for k, m in enumerate(MODALITIES)])
    return {"wall": statistics.median(walls), "cpu": statistics.median(cpus),
            "ms_per_sweep": 1000 * statistics.median(c / s for c, s in zip(cpus, sweeps)),
            "ari": np.median(np.array(aris), axis=0), "walls": walls}


def main() -> None:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="fits per configuration, each with another seed (median)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[125, 250, 500], help="situations per fit of the default configuration")
    parser.add_argument("--iterations", type=int, default=100, help="Gibbs sweeps per fit")
    args = parser.parse_args()

    rows = [("plain", 125, dict(n_init=1, split_merge=0)), ("default", 125, {})]
    rows += [("default", n, {}) for n in args.sizes if n != 125]
    results = []
    for name, n, params in rows:
        res = run(n, args.repeats, n_iter=args.iterations, **params)
        results.append((name, n, res))
        print(f"  done {name} n={n}: {res['walls']}", flush=True)
    base, base_cpu = results[0][2]["wall"], results[0][2]["cpu"]
    # how slow this machine is right now (shared cores): compare this line between machines
    v = np.random.default_rng(0).random(10)
    t = time.perf_counter()
    for _ in range(20000):
        np.exp(v - v.max())
    ref_us = (time.perf_counter() - t) / 20000 * 1e6
    print(f"\nBayesian baseline fit, {args.iterations} iterations, median of {args.repeats} runs "
          f"(reference: np.exp of a 10-vector takes {ref_us:.1f} us here)")
    print(f"{'config':<8} {'situations':>10} {'wall s':>8} {'cpu s':>8} {'cpu ms/sweep':>12} {'wall vs plain':>13} "
          f"{'cpu vs plain':>12}   ARI shape/color/action")
    for name, n, res in results:
        ari = "/".join(f"{a:.2f}" for a in res["ari"])
        print(f"{name:<8} {n:>10} {res['wall']:>8.2f} {res['cpu']:>8.2f} {res['ms_per_sweep']:>12.1f} "
              f"{res['wall'] / base:>12.2f}x {res['cpu'] / base_cpu:>11.2f}x   {ari}")


if __name__ == "__main__":
    main()
