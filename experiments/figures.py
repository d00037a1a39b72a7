"""Figures and the Markdown summary of the paper's experiment, drawn from ``summary.json``'s dict.

Everything here reads the summary (:func:`experiments.paper.summarize`), so a figure shows only
what was measured and can be redrawn from a saved ``summary.json``.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from experiments.scoring import ACCURACY_KEYS, SPLITS  # noqa: E402

LEARNERS = ("proposed", "proposed-paper", "proposed-union", "baseline", "ablation-perfect-percepts")
LABELS = {"proposed": "proposed (refined)", "proposed-paper": "proposed (paper mode)", "baseline": "Bayesian baseline",
          "proposed-union": "proposed, learning from the union of the objects' percepts",
          "ablation-perfect-percepts": "ablation: true concepts as percepts"}
COLORS = {"proposed": "tab:blue", "proposed-paper": "tab:cyan", "baseline": "tab:orange",
          "proposed-union": "tab:purple", "ablation-perfect-percepts": "tab:gray"}


def _ran(summary: dict, learner: str) -> bool:
    return learner in summary and summary[learner].get("status") == "run"


def _band(ax, x: np.ndarray, m: np.ndarray, sd: np.ndarray, color: str, label: str) -> None:
    """A mean curve and its band of one standard deviation (``x``, ``m``, ``sd``: (n,))."""
    ax.plot(x, m, color=color, label=label)
    ax.fill_between(x, m - sd, m + sd, color=color, alpha=0.2, lw=0)


def _save(fig, path: Path, rect=None) -> None:
    fig.tight_layout(rect=rect)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _finish_curves(fig, ax, summary: dict, path: Path, what: str, legend_loc: str) -> None:
    """The end every curve over the situations shares: the vocabulary's line, the axes' labels,
    the title (``what`` after each situation), the legend; saved to ``path``."""
    ax.axhline(summary["vocabulary"], color="gray", ls="--", lw=1)
    ax.set_xlabel("situations learned")
    ax.set_ylabel(what.lower())
    ax.set_title(f"{what} after each situation ({summary['orderings']} orderings, mean ± sd)")
    ax.legend(loc=legend_loc, fontsize=8)
    _save(fig, path)


def plot_mappings(summary: dict, path: Path) -> None:
    """Correct and false mappings after each situation (mean and sd over orderings)."""
    c = summary["curves"]
    x = np.arange(1, len(c["correct_mean"]) + 1)
    fig, ax = plt.subplots(figsize=(7, 4))
    for key, label, color in (("correct", "correct mappings", "tab:green"), ("false", "false mappings", "tab:red")):
        _band(ax, x, np.array(c[f"{key}_mean"]), np.array(c[f"{key}_sd"]), color, f"{label} (proposed)")
    n_train = int(round(0.6 * len(x)))
    if _ran(summary, "baseline"):
        b = summary["baseline"]
        for split, at in (("60/40", n_train), ("all", len(x))):
            ax.errorbar([at], [b[split]["correct_mappings_mean"]], yerr=[b[split]["correct_mappings_sd"]], fmt="s",
                        color="tab:green", mfc="none", capsize=3)
            ax.errorbar([at], [b[split]["false_mappings_mean"]], yerr=[b[split]["false_mappings_sd"]], fmt="s",
                        color="tab:red", mfc="none", capsize=3)
        ax.plot([], [], "s", color="gray", mfc="none", label="Bayesian baseline (batch, at 75 and 125)")
    ax.axvline(n_train, color="gray", ls=":", lw=1)
    _finish_curves(fig, ax, summary, path, "Mappings", "center right")


def plot_accuracy(summary: dict, path: Path) -> None:
    """Accuracy per modality and share of fully correct sentences, both splits, every learner run."""
    learners = [k for k in LEARNERS if _ran(summary, k)]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), sharey=True)
    width = 0.8 / max(len(learners), 1)
    x = np.arange(len(ACCURACY_KEYS))
    for ax, split in zip(axes, SPLITS):
        for i, k in enumerate(learners):
            acc = summary[k][split]["accuracy"]
            sd = summary[k][split]["accuracy_sd"]
            ax.bar(x + (i - (len(learners) - 1) / 2) * width, [acc[a] for a in ACCURACY_KEYS], width,
                   yerr=[sd[a] for a in ACCURACY_KEYS], capsize=2, color=COLORS[k], label=LABELS[k])
        ax.set_xticks(x, ACCURACY_KEYS)
        ax.set_ylim(0, 1.05)
        ax.set_title("all situations learned and tested" if split == "all" else "60 % learned, 40 % tested")
    axes[0].set_ylabel("accuracy")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=len(learners))
    _save(fig, path, rect=(0, 0.07, 1, 1))


def plot_words(summary: dict, path: Path, split: str = "60/40") -> None:
    """Accuracy per word on the test situations of ``split``, and each word's occurrences."""
    words = sorted(summary["lexicon"], key=lambda w: (summary["lexicon"][w], w))
    learners = [k for k in LEARNERS if _ran(summary, k)]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(13, 7), sharex=True)
    x = np.arange(len(words))
    width = 0.8 / max(len(learners), 1)
    for i, k in enumerate(learners):
        acc = summary[k][split]["accuracy_per_word"]
        ax1.bar(x + (i - (len(learners) - 1) / 2) * width, [acc.get(w, np.nan) for w in words], width,
                color=COLORS[k], label=LABELS[k])
    ax1.set_ylabel(f"accuracy ({split} test words)")
    ax1.set_ylim(0, 1.05)
    ax1.legend(fontsize=8, loc="lower right")
    occ = summary["word_occurrences"]
    learned = summary["proposed"][split]["learn_occurrences_per_word_mean"]
    ax2.bar(x - 0.2, [occ[w] for w in words], 0.4, color="gray", label=f"in all {summary['situations']} situations")
    ax2.bar(x + 0.2, [learned.get(w, 0) for w in words], 0.4, color="tab:purple",
            label=f"in the learned situations ({split}, mean)")
    ax2.set_ylabel("occurrences")
    ax2.set_xticks(x, words, rotation=70, ha="right", fontsize=8)
    ax2.legend(fontsize=8)
    _save(fig, path)


def write_figures(summary: dict, out: Path) -> list[Path]:
    """Draw every figure into ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "mappings.png", out / "accuracy.png", out / "words.png"]
    plot_mappings(summary, paths[0])
    plot_accuracy(summary, paths[1])
    plot_words(summary, paths[2])
    return paths


def _pct(x: float) -> str:
    return "–" if x != x else f"{100 * x:.1f} %"


def plot_scenes(summary: dict, path: Path, beside: dict | None = None) -> Path:
    """Correct mappings after each situation with several objects per scene (each learner of the
    ``scenes`` section), beside a one-object run's curve (``beside``: its summary) when given."""
    fig, ax = plt.subplots(figsize=(7, 4))
    k = summary["objects"]
    for name, entry in summary["scenes"].items():
        c = entry["curves"]
        m, sd = np.array(c["correct_mean"]), np.array(c["correct_sd"])
        x = np.arange(1, len(m) + 1)
        label = f"{k} objects per scene, " + ("referent resolved" if name == "proposed" else "union of percepts")
        _band(ax, x, m, sd, COLORS.get(name, "tab:blue"), label)
    if beside is not None:
        m, sd = np.array(beside["curves"]["correct_mean"]), np.array(beside["curves"]["correct_sd"])
        x = np.arange(1, len(m) + 1)
        _band(ax, x, m, sd, "tab:green", "one object per scene")
    _finish_curves(fig, ax, summary, path, "Correct mappings", "lower right")
    return path


def _scenes_markdown(summary: dict) -> list[str]:
    if "scenes" not in summary:
        return []
    lines = ["", f"## Scenes with {summary['objects']} objects", "",
             "| learner | correct mappings after all | referent resolution on new scenes | action | unresolved |",
             "| --- | --- | --- | --- | --- |"]
    for name, entry in summary["scenes"].items():
        r = entry.get("referents")
        ref = (f"{_pct(r['referent_accuracy_mean'])} of {r['scenes_per_ordering']}", _pct(r["action_accuracy_mean"]),
               f"{r['unresolved_mean']:.1f}") if r else ("–", "–", "–")
        lines.append(f"| {LABELS.get(name, name)} | {summary[name]['all']['correct_mappings_mean']:.1f} ± "
                     f"{summary[name]['all']['correct_mappings_sd']:.1f} | " + " | ".join(ref) + " |")
    return lines


def markdown(summary: dict) -> str:
    """``summary.md``: the tables of the paper's results, as measured."""
    lines = [f"# The paper's experiment, reproduced",
             "",
             f"Scenario seed {summary['seed']}, {summary['situations']} situations, {summary['orderings']} orderings, "
             f"vocabulary of {summary['vocabulary']} words. Figures: `mappings.png`, `accuracy.png`, `words.png`.",
             "",
             "## Mappings",
             "",
             "| learner | split | correct (mean ± sd) | false (mean ± sd) |",
             "| --- | --- | --- | --- |"]
    for k in LEARNERS:
        if k == "baseline" and not _ran(summary, k):
            lines.append(f"| {LABELS[k]} | – | not run ({summary['baseline'].get('reason', '')}) | |")
            continue
        if not _ran(summary, k):
            continue
        for split in SPLITS:
            s = summary[k][split]
            lines.append(f"| {LABELS[k]} | {split} | {s['correct_mappings_mean']:.1f} ± {s['correct_mappings_sd']:.1f} "
                         f"| {s['false_mappings_mean']:.1f} ± {s['false_mappings_sd']:.1f} |")
    lines += ["", "## Accuracy on the tested situations", "",
              "| learner | split | " + " | ".join(ACCURACY_KEYS) + " |",
              "| --- | --- | " + " | ".join("---" for _ in ACCURACY_KEYS) + " |"]
    for k in LEARNERS:
        if not _ran(summary, k):
            continue
        for split in SPLITS:
            acc = summary[k][split]["accuracy"]
            lines.append(f"| {LABELS[k]} | {split} | " + " | ".join(_pct(acc[a]) for a in ACCURACY_KEYS) + " |")
    if "clusters" in summary:
        lines += ["", f"## Percept clusters (proposed, after all {summary['situations']} situations)", "",
                  "| modality | adjusted Rand index (mean ± sd) | clusters (mean) | noise points (mean) |",
                  "| --- | --- | --- | --- |"]
        for m, c in summary["clusters"].items():
            lines.append(f"| {m} | {c['ari_mean']:.3f} ± {c['ari_sd']:.3f} | {c['clusters_mean']:.1f} | {c['noise_mean']:.1f} |")
    lines += _scenes_markdown(summary)
    p = summary["perception"]
    lines += ["", "## Run", "",
              f"- objects found per situation (count: situations): {p['objects_per_situation']}",
              f"- median render time per frame {1000 * p['render_seconds_median']:.0f} ms, "
              f"median perception time per frame {1000 * p['perceive_seconds_median']:.0f} ms",
              f"- situations the clustering core failed on (not learned, as the service would skip them): "
              f"{summary['clustering_errors']['count']}"
              + "".join(f"\n  - {e}" for e in summary["clustering_errors"]["first"]),
              f"- wall time (s): " + ", ".join(f"{k} {v}" for k, v in summary["seconds"].items()),
              ""]
    return "\n".join(lines)
